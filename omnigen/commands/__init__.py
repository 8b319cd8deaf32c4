"""One module per omnigen subcommand."""
