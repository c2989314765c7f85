"""Tabular worlds: the rule on a known transition tensor, with its exact PI (`worlds`), and the
`pimax tabular` job (`job`)."""
