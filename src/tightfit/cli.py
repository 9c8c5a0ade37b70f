"""The `tightfit` command."""
from __future__ import annotations

import typer

app = typer.Typer(add_completion=False, help="tightfit: vision-driven precision insertion.")


@app.command()
def version() -> None:
    """Print the package version."""
    from tightfit import __version__

    typer.echo(__version__)
