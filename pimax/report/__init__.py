"""Reports: figures, tables and tested findings from results directories; an animation."""
