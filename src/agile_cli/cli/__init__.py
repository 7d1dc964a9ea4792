"""The `agile` command line (typer)."""
