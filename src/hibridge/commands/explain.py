"""CLI commands (filled in by its area)."""

import typer


def register(app: typer.Typer) -> None:
    """Add this area's commands to ``app``."""
    return None
