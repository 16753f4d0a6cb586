"""The `fgloc` command line (typer)."""
