"""The top layer: the command line (`cli`, its engine commands; `cli_results`, the results'
commands; `cli_args`, the parser), the signal watch (`stopper`), `migrate` and `optimum`.
Nothing below imports it."""
