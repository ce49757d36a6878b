"""The application layer: what a user runs (``wavehil`` subcommands) on top of the three sides."""
