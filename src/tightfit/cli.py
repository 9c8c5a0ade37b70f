"""The `tightfit` command."""
from __future__ import annotations

import json
import pathlib
from typing import Optional

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="tightfit: vision-driven, compliance-enabled precision insertion.")


def _load_profile(outline: Optional[pathlib.Path], name: str):
    """A user outline file: JSON list of [x, y] points in metres (any convex outline)."""
    from tightfit.geometry.profiles import Profile

    if outline is None:
        return None
    points = json.loads(outline.read_text())
    return Profile.from_outline(outline.stem if name == "large_circle" else name, points)


@app.command()
def describe(
    object: str = typer.Option("large_circle", "--object", help="peg name (small_circle, large_circle, pear, triangle, rectangle)"),
    outline: Optional[pathlib.Path] = typer.Option(None, help="JSON file with a user outline [[x, y], ...] in metres"),
    clearance_mm: float = typer.Option(0.25, help="total hole clearance (hole width minus peg width)"),
    as_json: bool = typer.Option(False, "--json", help="print JSON instead of a table"),
) -> None:
    """Print the workcell's measured facts for one object (from the compiled model)."""
    from tightfit.sim.describe import describe_workcell
    from tightfit.sim.workcell import WorkcellConfig

    try:
        profile = _load_profile(outline, object)
        cfg = WorkcellConfig(peg=object, profile=profile, clearance_m=clearance_mm * 1e-3)
        facts = describe_workcell(cfg)
    except ValueError as err:  # ProfileError, GeometryError: say what is wrong, no traceback
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2)
    if as_json:
        typer.echo(json.dumps(facts, indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"tightfit workcell: {facts['object']}")
    table.add_column("fact")
    table.add_column("value")
    for key, value in _flatten(facts):
        table.add_row(key, f"{value:.4g}" if isinstance(value, float) else str(value))
    Console().print(table)


def _flatten(d: dict, prefix: str = ""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _flatten(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", v


@app.command()
def demo(
    out: pathlib.Path = typer.Option(pathlib.Path("out/demo.mp4"), help="video path (.mp4 or .gif)"),
    object: str = typer.Option("large_circle", "--object"),
    seed: int = typer.Option(0),
) -> None:
    """Workcell demo: carry the hand to a peg, grasp, lift, rotate it in the hand; write a video."""
    from tightfit.experiments.workcell_demo import run_workcell_demo

    summary = run_workcell_demo(object, seed, out)
    typer.echo(json.dumps(summary, indent=2))
    typer.echo(f"wrote {summary['video']}")


@app.command()
def version() -> None:
    """Print the package version."""
    from tightfit import __version__

    typer.echo(__version__)
