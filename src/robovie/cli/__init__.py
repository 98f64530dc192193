"""The ``robovie`` command and its subcommands (argument parsing and terminal output
only: each calls the cores, stages and bus helpers it needs)."""
