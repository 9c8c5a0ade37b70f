"""The `tightfit` command."""
from __future__ import annotations

import json
import pathlib
from typing import Optional

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="tightfit: vision-driven, compliance-enabled precision insertion.")


def _weights(*parts: str) -> pathlib.Path:
    from tightfit.assets import weights_path

    return weights_path(*parts)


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
def run(
    object: str = typer.Option("large_circle", "--object", help="peg name (small_circle, large_circle, pear, triangle, "
                                                               "rectangle), or the name of an --outline peg"),
    outline: Optional[pathlib.Path] = typer.Option(None, help="JSON file with your own peg's outline [[x, y], ...] in "
                                                            "metres (any convex outline; the generic settings)"),
    seed: int = typer.Option(0),
    tracker: str = typer.Option("learned", help="learned | polish (learned without its network) | icp | oracle (ground truth, an upper bound) "
                                                     "| noise5 | noise10"),
    clearance_mm: float = typer.Option(0.25, help="total hole clearance (hole width minus peg width)"),
    sensing: str = typer.Option("ideal", help="ideal (white depth noise, exact calibration) | realistic (a D415's "
                                              "stereo depth errors, an imperfect calibration)"),
    camera: str = typer.Option("default", help="camera placement: default | side | low_oblique"),
    set_: list[str] = typer.Option([], "--set", help="override a controller setting, section.field=value "
                                                      "(repeatable; e.g. --set spiral.max_hover_s=5; "
                                                      "`tightfit settings` lists them)"),
    video: Optional[pathlib.Path] = typer.Option(None, help="write a video of the trial (.mp4 or .gif)"),
    trace: Optional[pathlib.Path] = typer.Option(
        None, help="write the trial's trace (.csv, every 0.1 s: true and tracked peg pose, phase, "
                   "hand) and its plot (.png beside it)"),
    as_json: bool = typer.Option(False, "--json"),
    quiet: bool = typer.Option(False, "--quiet", help="no live status line (for scripts)"),
) -> None:
    """Run one insertion trial (Algorithm 1) and print its result."""
    from tightfit.control.config import parse_assignments
    from tightfit.experiments.trial import run_trial

    try:
        overrides = parse_assignments(set_)
        profile = _load_profile(outline, object)
        task = profile.name if profile is not None else object
        with _status_line(quiet, f"{task} seed {seed}, {tracker} tracker") as progress:
            result = run_trial(task, seed, tracker=tracker, profile=profile, clearance_m=clearance_mm * 1e-3,
                               video=video, trace=trace, overrides=overrides, progress=progress, sensing=sensing,
                               camera=camera)
    except (ValueError, OSError) as err:  # ConfigError, ProfileError, a missing file: say what is wrong
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2)
    d = result.to_dict()
    if as_json:
        typer.echo(json.dumps(d, indent=2))
    else:
        for k in ("task", "seed", "tracker", "success", "reason", "planning_s", "total_s", "wall_s", "hand_actions",
                  "depth_mm", "tilt_deg", "overrides"):
            typer.echo(f"{k:>13}: {d[k]}")
    for path in (video, trace, trace and trace.with_suffix(".png")):
        if path is not None:
            typer.echo(f"wrote {path}", err=True)  # stderr: --json output stays one JSON document


class _status_line:
    """A live line on stderr while a trial runs: its phase, simulated and wall time (rich)."""

    def __init__(self, quiet: bool, what: str):
        self.quiet, self.what = quiet, what

    def __enter__(self):
        import time

        if self.quiet:
            return None
        from rich.console import Console

        self.t0 = time.perf_counter()
        self.status = Console(stderr=True).status(f"{self.what}: setting up the workcell and the tracker")
        self.status.start()

        def progress(phase: str, sim_s: float) -> None:
            wall = time.perf_counter() - self.t0
            self.status.update(f"{self.what}: [bold]{phase}[/bold]  sim {sim_s:6.1f} s  wall {wall:6.1f} s")
        return progress

    def __exit__(self, *exc) -> None:
        if not self.quiet:
            self.status.stop()


@app.command()
def settings(
    object: str = typer.Option("large_circle", "--object", help="whose defaults to show"),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """List every controller setting (section.field) with a task's default, for --set."""
    import dataclasses

    from tightfit.control.config import SECTIONS
    from tightfit.tasks.insertion import default_config

    try:
        cfg = default_config(object)
    except ValueError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2)
    rows = [("timeout_s", cfg.timeout_s, "")]
    for name in SECTIONS:
        sub = getattr(cfg, name)
        for f in dataclasses.fields(sub):
            allowed = f.metadata.get("choices") or f.metadata.get("range")
            rows.append((f"{name}.{f.name}", getattr(sub, f.name), str(allowed)))
    if as_json:
        typer.echo(json.dumps({k: v for k, v, _ in rows}, indent=2, default=float))
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"controller settings ({object})")
    for col in ("setting", "value", "allowed"):
        table.add_column(col)
    for key, value, allowed in rows:
        table.add_row(key, f"{value:.6g}" if isinstance(value, float) else str(value), allowed)
    Console().print(table)


@app.command()
def sweep(
    file: Optional[pathlib.Path] = typer.Argument(None, help="a sweep file (TOML: tasks, seeds, [conditions.NAME] "
                                                             "with tracker, set, clearance_mm); or use the flags"),
    tasks: str = typer.Option("large_circle", help="comma-separated tasks (the five pegs, hexagon)"),
    trackers: str = typer.Option("learned", help="comma-separated trackers: one condition each"),
    seeds: str = typer.Option("1000-1011", help="e.g. 1000-1023 (development; the benchmark reports 0-11)"),
    set_: list[str] = typer.Option([], "--set", help="override a controller setting in every condition"),
    clearance_mm: float = typer.Option(0.25),
    sensing: str = typer.Option("ideal", help="ideal | realistic (every condition)"),
    camera: str = typer.Option("default", help="camera placement: default | side | low_oblique (every condition)"),
    name: Optional[str] = typer.Option(None, help="the run's folder under runs/ (default: the file's name, "
                                                  "or 'sweep'); rerun with the same name to resume"),
    workers: Optional[int] = typer.Option(None, help="trials at once (default: the machine's cores)"),
    backend: str = typer.Option("local", help="local (a process pool) or ray"),
    address: Optional[str] = typer.Option(None, help="with --backend ray: a cluster's address ('auto', host:port)"),
    force: bool = typer.Option(False, help="add to a run whose definition, commit or settings differ"),
) -> None:
    """Run a grid of trials (tasks x conditions x seeds) into runs/NAME; a rerun resumes."""
    from tightfit.control.config import parse_assignments
    from tightfit.experiments.sweep import RUNS, RunStore, Sweep, run_sweep

    try:
        if file is not None:
            sw = Sweep.from_toml(file, name=name)
        else:
            sw = Sweep.from_dict({"tasks": tasks, "trackers": [t for t in trackers.split(",") if t], "seeds": seeds,
                                  "set": parse_assignments(set_), "clearance_mm": clearance_mm, "sensing": sensing,
                                  "camera": camera},
                                 name=name)
        store = RunStore(RUNS / sw.name)
        rows = run_sweep(sw, store, backend=backend, workers=workers, address=address, force=force)
    except (ValueError, OSError) as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2)
    ok = sum(r["success"] for r in rows)
    typer.echo(f"{len(rows)} trials in {store.path}: {ok} inserted. "
               f"Report: tightfit results table {store.path}")


results_app = typer.Typer(no_args_is_help=True, help="Tables, plots and paired comparisons of sweep runs.")
app.add_typer(results_app, name="results")


@results_app.command("table")
def results_table(
    run: pathlib.Path = typer.Argument(..., help="a run folder (runs/NAME) or its name"),
    fmt: str = typer.Option("rich", "--format", help="rich, markdown or csv"),
) -> None:
    """The paper's table layout for a run, the paper's numbers beside."""
    from tightfit.experiments import results

    try:
        typer.echo(results.table(results.load(run), fmt=fmt))
    except (ValueError, OSError) as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2)


@results_app.command("plot")
def results_plot(
    run: pathlib.Path = typer.Argument(...),
    out: Optional[pathlib.Path] = typer.Option(None, help="PNG path (default: RUN/summary.png)"),
) -> None:
    """Success per condition and task, and the task-time distributions (PNG)."""
    from tightfit.experiments import results

    try:
        rows = results.load(run)
        path = results.plot(rows, out or (pathlib.Path(run) if pathlib.Path(run).is_dir() else
                                          pathlib.Path("runs") / run) / "summary.png")
    except (ValueError, OSError) as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2)
    typer.echo(f"wrote {path}")


@results_app.command("compare")
def results_compare(
    run_a: pathlib.Path = typer.Argument(..., help="the baseline run"),
    run_b: pathlib.Path = typer.Argument(..., help="the run compared with it"),
    condition_a: Optional[str] = typer.Option(None, help="the condition of run A to compare (if it has several)"),
    condition_b: Optional[str] = typer.Option(None, help="the condition of run B"),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Pair the trials of two runs by (task, seed): success difference (exact McNemar, bootstrap
    interval) and paired median time difference; says when the difference is within noise."""
    import dataclasses

    from tightfit.experiments import results

    try:
        a, b = results.load(run_a), results.load(run_b)
        if condition_a:
            a = [r for r in a if r["condition"] == condition_a]
        if condition_b:
            b = [r for r in b if r["condition"] == condition_b]
        cmp = results.compare(a, b)
    except (ValueError, OSError) as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2)
    if as_json:
        typer.echo(json.dumps(dataclasses.asdict(cmp), indent=2))
    else:
        typer.echo(cmp.text(str(run_a), str(run_b)))


@app.command()
def version() -> None:
    """Print the package version."""
    from tightfit import __version__

    typer.echo(__version__)


# --- tracker: synthetic data, training, evaluation ----------------------------------------------
tracker_app = typer.Typer(no_args_is_help=True, help="RGB-D pose tracker: generate data, train, evaluate.")
app.add_typer(tracker_app, name="tracker")


@tracker_app.command("generate")
def tracker_generate(
    out: pathlib.Path = typer.Option(pathlib.Path("data/tracker"), help="shard folder (resumable)"),
    samples: int = typer.Option(24000, help="training pairs in all"),
    seed: int = typer.Option(0),
    shard_size: int = typer.Option(500),
    worker: int = typer.Option(0, help="this process's index (run several for several cores)"),
    workers: int = typer.Option(1, help="number of worker processes sharing the shards"),
    sigma_trans_mm: Optional[str] = typer.Option(
        None, help="the prior's translation offsets: comma-separated std devs (mm), one drawn per pair "
                   "with the rotation std of the same place [default: 1,3,6,10]"),
    sigma_rot_deg: Optional[str] = typer.Option(None, help="rotation std devs (deg) [default: 1,3,5,8]"),
    max_trans_mm: Optional[float] = typer.Option(None, help="translation offsets clipped to this [default: 20]"),
) -> None:
    """Render synthetic training pairs (never from the workcell) into data shards."""
    import dataclasses

    from tightfit.perception.synthetic import SyntheticConfig, generate
    from tightfit.sim.tracking_models import training_models

    cfg = SyntheticConfig()
    if sigma_trans_mm is not None:
        cfg = dataclasses.replace(cfg, sigma_trans_m=tuple(float(v) * 1e-3 for v in sigma_trans_mm.split(",")))
    if sigma_rot_deg is not None:
        cfg = dataclasses.replace(cfg, sigma_rot_deg=tuple(float(v) for v in sigma_rot_deg.split(",")))
    if max_trans_mm is not None:
        cfg = dataclasses.replace(cfg, max_trans_m=max_trans_mm * 1e-3)
    if len(cfg.sigma_trans_m) != len(cfg.sigma_rot_deg):
        raise typer.BadParameter(f"--sigma-trans-mm has {len(cfg.sigma_trans_m)} values and --sigma-rot-deg "
                                 f"{len(cfg.sigma_rot_deg)}: they pair up, so give as many of each")
    paths = generate(training_models(), out, samples, seed=seed, shard_size=shard_size,
                     worker=worker, n_workers=workers, config=cfg)
    typer.echo(f"{len(paths)} shards for worker {worker} in {out}")


@tracker_app.command("train")
def tracker_train(
    data: pathlib.Path = typer.Option(pathlib.Path("data/tracker")),
    out: pathlib.Path = typer.Option(pathlib.Path("data/tracker_run"), help="checkpoints and log (resumable)"),
    minutes: float = typer.Option(15.0, help="wall-clock budget; training stops and saves after it"),
    steps: int = typer.Option(100000, help="at most this many optimiser steps"),
    batch: int = typer.Option(64),
    seed: int = typer.Option(0),
    threads: int = typer.Option(2, help="torch threads (1 leaves a core of a 2-core machine free)"),
    export: Optional[pathlib.Path] = typer.Option(None, help="also write weights + manifest here"),
    inputs: str = typer.Option("rgbd", help="rgbd (4 channels a crop) or depth (depth alone)"),
    depth_scale_mm: float = typer.Option(50.0, help="the network's unit of relative depth (mm)"),
    depth_noise_mm: float = typer.Option(2.0, help="augmentation: depth noise std drawn from [0, this] (mm)"),
    depth_noise_ramp: float = typer.Option(0.0, help="the noise bound grows from 1/5 to all of it over this "
                                                     "fraction of the budget"),
) -> None:
    """Train the two-stream network on the shards; resumes from out/checkpoint.pt."""
    from tightfit.perception.train import TrainConfig, train

    summary = train(TrainConfig(data_dir=str(data), out_dir=str(out), max_minutes=minutes, max_steps=steps,
                                batch_size=batch, seed=seed, threads=threads, inputs=inputs,
                                depth_scale_m=depth_scale_mm * 1e-3, depth_noise_m=depth_noise_mm * 1e-3,
                                depth_noise_ramp=depth_noise_ramp),
                    export_dir=export)
    typer.echo(json.dumps(summary, indent=2))


@tracker_app.command("eval")
def tracker_eval(
    weights: pathlib.Path = typer.Option(_weights("tracker", "tracknet.pt")),
    data: pathlib.Path = typer.Option(pathlib.Path("data/tracker_val"), help="held-out synthetic shards"),
    iterations: int = typer.Option(2, help="refinement steps per pair (prior re-rendered each step)"),
    limit: int = typer.Option(1000, help="pairs to evaluate"),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Errors of the network on held-out synthetic pairs (one and several refinement steps)."""
    from tightfit.perception.train import evaluate_pairs
    from tightfit.sim.tracking_models import training_models

    result = evaluate_pairs(weights, data, training_models(), iterations=iterations, limit=limit)
    if as_json:
        typer.echo(json.dumps(result, indent=2))
    else:
        for k, v in result.items():
            typer.echo(f"{k}: {v}")


# --- the hand model (tightfit.handmodel) ------------------------------------------------------------
hand_app = typer.Typer(no_args_is_help=True, help="Object-agnostic within-hand manipulation model (paper III-B).")


@hand_app.command("generate")
def hand_generate(
    out: pathlib.Path = typer.Option(pathlib.Path("data/hand"), help="folder for the transition chunks"),
    transitions: int = typer.Option(200_000, help="total transitions"),
    triangles: int = typer.Option(50, help="contact triangles (grasps)"),
    workers: int = typer.Option(2, help="processes"),
    seed: int = typer.Option(0),
) -> None:
    """Generate transition data from the equilibrium model (resumable: rerun to finish)."""
    from tightfit.handmodel.datagen import DataConfig, generate

    cfg = DataConfig(triangles=triangles, transitions=transitions, workers=workers, seed=seed)
    result = generate(cfg, out)  # also appends the run to out/generation.json
    typer.echo(json.dumps(result, indent=2))


@hand_app.command("train")
def hand_train(
    data: pathlib.Path = typer.Option(pathlib.Path("data/hand"), help="folder of transition chunks"),
    out: pathlib.Path = typer.Option(_weights("handmodel", "g.pt"), help="weights file to write"),
    epochs: int = typer.Option(60),
    seed: int = typer.Option(0),
    evaluate: bool = typer.Option(True, help="record the transfer table on the simulated hand in the manifest"),
) -> None:
    """Train g on the transition data; writes the weights and manifest.json beside them."""
    from tightfit.handmodel.workflow import train_and_record

    try:
        manifest = train_and_record(data, out, epochs=epochs, seed=seed, evaluate=evaluate)
    except FileNotFoundError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2)
    typer.echo(json.dumps({k: v for k, v in manifest.items() if k != "evaluation"}, indent=2))


@hand_app.command("eval")
def hand_eval(
    weights: pathlib.Path = typer.Option(_weights("handmodel", "g.pt"), help="weights file"),
    equilibrium: bool = typer.Option(True, help="also check the equilibrium model against the simulated hand"),
    as_json: bool = typer.Option(False, "--json", help="print JSON instead of a table"),
) -> None:
    """Transfer of g to the simulated hand (5 pegs and an unseen outline x 8 directions x 3 rates)."""
    from tightfit.handmodel.workflow import evaluate_all

    try:
        result = evaluate_all(weights, equilibrium=equilibrium, progress=not as_json)
    except (FileNotFoundError, ValueError) as err:  # WeightsMismatchError is a ValueError
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2)
    if as_json:
        typer.echo(json.dumps(result, indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title="g on the simulated hand (cosine of achieved vs desired rotation direction)")
    for col in ["peg", "frac cos>=0.8", "mean cos", "min cos"] + [f"deg/s @ {r:.1f}" for r in result["transfer"]["rates_deg_s"]]:
        table.add_column(col)
    for name, row in result["transfer"]["table"].items():
        table.add_row(name, f"{row['fraction_cos_ge_0_8']:.2f}", f"{row['mean_cos']:.3f}", f"{row['min_cos']:.3f}",
                      *[f"{v['achieved_deg_s_mean']:.1f}" for v in row["per_rate_deg_s"].values()])
    Console().print(table)
    if "equilibrium_vs_sim" in result:
        e = result["equilibrium_vs_sim"]
        typer.echo(f"equilibrium vs sim: {e['grasps']} grasps, max fingertip error {e['max_fingertip_error_mm']:.2f} mm "
                   f"at the grasp command, {e['rotation_max_fingertip_error_mm']:.2f} mm at +-{e['rotation_command_rad']} rad")


app.add_typer(hand_app, name="hand")


if __name__ == "__main__":
    app()
