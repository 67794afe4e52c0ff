"""Command-line entry point of softarm."""
