"""Jobs behind the CLI commands: plain functions that tests call directly."""
