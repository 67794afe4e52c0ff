"""One module per ``softarm`` subcommand (see ``softarm.cli.COMMANDS``)."""
