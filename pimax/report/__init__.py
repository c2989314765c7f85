"""Reports: figures, tables and tested findings from a results directory."""
