"""Sweeps: grids of trials (tasks x conditions x seeds) run by a backend into a results store.

A sweep is data (`Sweep`: from a TOML file or from the CLI's flags). A condition names a tracker,
config overrides ("section.field" = value, as `tightfit run --set`) and a clearance. Each trial is
one (condition, task, seed); the same trial gives the same row on one machine whichever backend
runs it, since every trial runs in a fresh process (OMPL's random generator is process-wide).

The store (`RunStore`) is one folder per sweep run under runs/: `sweep.json` (the definition, with
the commit and machine that started it) and `trials.jsonl`, one self-describing row per finished
trial, appended and flushed to disk as each trial ends. JSON lines because a kill can only cut the
line being written, which the reader drops (and a resume then runs that trial again); every line
before it is whole. A rerun of the same sweep resumes where it stopped; a changed definition, a
trial whose settings hash differs from its row's, or rows from another commit or machine are
refused (they would mix silently) unless the caller says so.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import pathlib
import re
import time
import tomllib
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Iterator

from tightfit.errors import ConfigError
from tightfit.geometry.profiles import PEG_PROFILES

RUNS = pathlib.Path("runs")
EXTRA_TASKS = ("hexagon",)  # the benchmark's unseen outline (sim.tracking_models.hexagon_profile)
DEV_SEEDS = "1000-1011"  # development and A/B runs; the benchmark's test seeds are 0-11 (report, never tune)


@dataclass(frozen=True)
class Condition:
    """What a trial runs with besides its task and seed."""

    name: str
    tracker: str = "learned"
    overrides: dict = field(default_factory=dict)  # {"section.field": value}
    clearance_mm: float = 0.25
    sensing: str = "ideal"  # or "realistic" (WorkcellConfig.sensing)
    camera: str = "default"  # a camera placement (WorkcellConfig.camera)

    def __post_init__(self) -> None:
        if not re.fullmatch(r"[A-Za-z0-9_.+-]+", self.name):
            raise ConfigError(f"condition name {self.name!r}: use letters, digits and _ . + - only")
        from tightfit.experiments.trial import TRACKERS

        if self.tracker not in TRACKERS:
            raise ConfigError(f"condition {self.name!r}: unknown tracker {self.tracker!r}; choose from {', '.join(TRACKERS)}")
        if not 0.0 < self.clearance_mm < 5.0:
            raise ConfigError(f"condition {self.name!r}: clearance_mm = {self.clearance_mm}: allowed range is (0, 5)")
        from tightfit.sim.workcell import CAMERA_PLACEMENTS, SENSING

        if self.sensing not in SENSING:
            raise ConfigError(f"condition {self.name!r}: unknown sensing {self.sensing!r}; choose from {', '.join(SENSING)}")
        if self.camera not in CAMERA_PLACEMENTS:
            raise ConfigError(f"condition {self.name!r}: unknown camera placement {self.camera!r}; choose from "
                              f"{', '.join(CAMERA_PLACEMENTS)}")
        from tightfit.control.config import InsertionConfig

        InsertionConfig().with_overrides(self.overrides)  # a bad key or value is refused now, not in a worker


@dataclass(frozen=True)
class TrialSpec:
    """One trial of a sweep."""

    condition: str
    task: str
    seed: int
    tracker: str
    overrides: dict
    clearance_m: float
    sensing: str = "ideal"
    camera: str = "default"

    @property
    def key(self) -> str:
        return f"{self.condition}/{self.task}/{self.seed}"

    def settings_hash(self) -> str:
        """A hash of everything that decides the trial besides the code: the controller's resolved
        settings, the tracker, the clearance (a changed default shows up here as well)."""
        from tightfit.tasks.insertion import default_config

        cfg = default_config(self.task, user_outline=self.task in EXTRA_TASKS).with_overrides(self.overrides)
        decides = {"config": cfg.to_dict(), "tracker": self.tracker, "clearance_m": self.clearance_m,
                   "task": self.task, "seed": self.seed}
        if self.sensing != "ideal":  # (so that the hashes of the runs before these stay as they were)
            decides["sensing"] = self.sensing
        if self.camera != "default":
            decides["camera"] = self.camera
        blob = json.dumps(decides, sort_keys=True, default=repr)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Sweep:
    name: str
    tasks: tuple[str, ...]
    conditions: tuple[Condition, ...]
    seeds: tuple[int, ...]

    def __post_init__(self) -> None:
        if not re.fullmatch(r"[A-Za-z0-9_.+-]+", self.name):
            raise ConfigError(f"sweep name {self.name!r}: use letters, digits and _ . + - only")
        unknown = [t for t in self.tasks if t not in PEG_PROFILES and t not in EXTRA_TASKS]
        if unknown:
            raise ConfigError(f"unknown task(s) {', '.join(map(repr, unknown))}: choose from "
                              f"{', '.join((*PEG_PROFILES, *EXTRA_TASKS))}")
        if not self.tasks or not self.conditions or not self.seeds:
            raise ConfigError("a sweep needs at least one task, one condition and one seed")
        names = [c.name for c in self.conditions]
        if len(set(names)) != len(names):
            raise ConfigError(f"condition names must differ: {names}")

    def trials(self) -> list[TrialSpec]:
        """Seed by seed across tasks and conditions, so that a sweep cut short covers them all."""
        return [TrialSpec(c.name, task, seed, c.tracker, dict(c.overrides), round(c.clearance_mm * 1e-3, 9), c.sensing,
                          c.camera)
                for seed in self.seeds for c in self.conditions for task in self.tasks]

    def to_dict(self) -> dict:
        return {"name": self.name, "tasks": list(self.tasks), "seeds": list(self.seeds),
                "conditions": [dataclasses.asdict(c) for c in self.conditions]}

    @classmethod
    def from_dict(cls, d: dict, name: str | None = None) -> Sweep:
        known = {"name", "tasks", "seeds", "conditions", "tracker", "trackers", "clearance_mm", "set", "sensing", "camera"}
        extra = sorted(set(d) - known)
        if extra:
            raise ConfigError(f"unknown sweep field(s) {', '.join(extra)}; known: {', '.join(sorted(known))}")
        conditions = d.get("conditions")
        if conditions is None:  # the flag form: one condition per tracker, the same overrides
            trackers = d.get("trackers") or [d.get("tracker", "learned")]
            conditions = [{"name": t, "tracker": t, "overrides": d.get("set", {}),
                           "clearance_mm": d.get("clearance_mm", 0.25), "sensing": d.get("sensing", "ideal"),
                           "camera": d.get("camera", "default")}
                          for t in trackers]
        elif isinstance(conditions, dict):  # TOML: [conditions.NAME] tables
            conditions = [{"name": k, **v} for k, v in conditions.items()]
        conds = []
        for c in conditions:
            # a sweep's sensing and camera, unless the condition names its own
            c = {"sensing": d.get("sensing", "ideal"), "camera": d.get("camera", "default"), **c}
            bad = sorted(set(c) - {"name", "tracker", "overrides", "set", "clearance_mm", "sensing", "camera"})
            if bad:
                raise ConfigError(f"condition {c.get('name')!r}: unknown field(s) {', '.join(bad)}")
            overrides = {**c.pop("overrides", {}), **c.pop("set", {})}
            conds.append(Condition(overrides=overrides, **c))
        seeds = d.get("seeds", DEV_SEEDS)
        return cls(name=name or d.get("name") or "sweep", tasks=tuple(_as_list(d.get("tasks", ["large_circle"]))),
                   conditions=tuple(conds), seeds=tuple(parse_seeds(seeds)))

    @classmethod
    def from_toml(cls, path: pathlib.Path, name: str | None = None) -> Sweep:
        try:
            d = tomllib.loads(pathlib.Path(path).read_text())
        except tomllib.TOMLDecodeError as err:
            raise ConfigError(f"{path}: not valid TOML: {err}") from err
        return cls.from_dict(d, name=name or d.get("name") or pathlib.Path(path).stem)


def _as_list(v: Any) -> list:
    return [s.strip() for s in v.split(",") if s.strip()] if isinstance(v, str) else list(v)


def parse_seeds(spec: str | int | Iterable[int]) -> list[int]:
    """'0-11', '1000-1023', '1,5,9', '0-3,10' (or a list of ints) as a sorted list without repeats."""
    if isinstance(spec, int):
        return [spec]
    if not isinstance(spec, str):
        return sorted({int(s) for s in spec})
    seeds: set[int] = set()
    for part in spec.split(","):
        part = part.strip()
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not m:
            raise ConfigError(f"seeds {spec!r}: expected e.g. 0-11 or 1000-1023 or 1,5,9")
        lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
        if hi < lo:
            raise ConfigError(f"seeds {part!r}: the range runs backwards")
        seeds.update(range(lo, hi + 1))
    return sorted(seeds)


# --- running one trial (in a worker process) -------------------------------------------------------
def run_spec(spec: TrialSpec) -> dict:
    """Run one trial and return its row (everything but the provenance, which the store adds)."""
    import tightfit  # noqa: F401  (sets MUJOCO_GL in a fresh worker)
    from tightfit.experiments.trial import run_trial

    profile = None
    if spec.task == "hexagon":
        from tightfit.sim.tracking_models import hexagon_profile

        profile = hexagon_profile()
    t0 = time.perf_counter()
    try:
        r = run_trial(spec.task, spec.seed, tracker=spec.tracker, profile=profile, clearance_m=spec.clearance_m,
                      overrides=spec.overrides, sensing=spec.sensing, camera=spec.camera).to_dict()
    except Exception as err:  # never lose the sweep to one trial
        r = {"success": False, "outcome": "error", "reason": f"error: {type(err).__name__}: {err}",
             "planning_s": 0.0, "total_s": 0.0, "wall_s": round(time.perf_counter() - t0, 2), "hand_actions": 0,
             "phases": []}
    phases = [[name, round(float(t), 2)] for name, t in r.get("phases", [])]
    return {"key": spec.key, "condition": spec.condition, "task": spec.task, "seed": spec.seed,
            "tracker": spec.tracker, "overrides": spec.overrides, "clearance_m": spec.clearance_m,
            "sensing": spec.sensing, "camera": spec.camera, "success": r["success"], "outcome": r["outcome"], "reason": r["reason"],
            "planning_s": r["planning_s"], "total_s": r["total_s"], "wall_s": r["wall_s"],
            "hand_actions": r["hand_actions"], "recoveries": sum(1 for n, _ in phases if n == "recover"),
            "phases": phases, "settings_hash": spec.settings_hash(), "max_rss_mb": _max_rss_mb()}


def _max_rss_mb() -> float:
    """The peak resident memory of this (worker) process so far, MB: a worker's memory need."""
    import resource

    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1)  # Linux: kB


# --- backends --------------------------------------------------------------------------------------
# What the fork server imports once, so that each trial's fresh process starts in milliseconds
# instead of importing MuJoCo, PyTorch and Open3D again (~4 s a trial). Importing them starts no
# thread and draws no random number (OMPL's generator is seeded at import and first drawn in a
# trial), so a forked process starts as a spawned one would.
PRELOAD = ["tightfit.experiments.sweep", "tightfit.experiments.trial", "tightfit.perception.learned",
           "tightfit.perception.icp", "tightfit.perception.init_pose", "tightfit.sim.oracle_tracker"]


def local_backend(specs: list[TrialSpec], workers: int, start: str = "forkserver") -> Iterator[dict]:
    """A process pool on this machine, one fresh process per trial (start: "forkserver" with the
    package preloaded, or "spawn")."""
    import multiprocessing as mp

    if workers == 1 and os.environ.get("TIGHTFIT_INPROCESS") == "1":  # tests: no pool at all
        yield from map(run_spec, specs)
        return
    ctx = mp.get_context(start)
    if start == "forkserver":
        ctx.set_forkserver_preload(PRELOAD)
    with ctx.Pool(workers, maxtasksperchild=1) as pool:
        yield from pool.imap_unordered(run_spec, specs)


def run_spec_forked(spec: TrialSpec) -> dict:
    """run_spec in a fresh process forked from this process's fork server, which imports the
    package once (PRELOAD): a Ray worker runs trial after trial so, each as fresh as the local
    backend's, without paying the ~4 s of imports a fresh Ray worker did for every trial."""
    import multiprocessing as mp

    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(PRELOAD)
    with ctx.Pool(1, maxtasksperchild=1) as pool:
        return pool.apply(run_spec, (spec,))


def ray_backend(specs: list[TrialSpec], workers: int, address: str | None = None) -> Iterator[dict]:
    """Ray: a local instance with `workers` CPUs, or the cluster at address ("auto" or host:port).
    Each trial is a task run in a fresh process forked from its worker (run_spec_forked)."""
    try:
        import ray
    except ImportError as err:
        raise ConfigError("the ray backend needs Ray: pip install 'tightfit[ray]' (or pip install ray)") from err
    started = not ray.is_initialized()
    if started:
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    try:
        remote = ray.remote(num_cpus=1)(run_spec_forked)
        pending = [remote.remote(s) for s in specs]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        if started:
            ray.shutdown()


# --- the store -------------------------------------------------------------------------------------
class SweepMismatch(ConfigError):
    """The store holds a different sweep, or rows that this checkout would not reproduce."""


class RunStore:
    """runs/NAME/: sweep.json and trials.jsonl (see the module's docstring)."""

    def __init__(self, path: pathlib.Path):
        self.path = pathlib.Path(path)
        self.rows_path = self.path / "trials.jsonl"
        self.meta_path = self.path / "sweep.json"

    def rows(self) -> list[dict]:
        """Every whole row; a cut last line (a kill while writing) is dropped."""
        if not self.rows_path.exists():
            return []
        rows = []
        for line in self.rows_path.read_text().splitlines():
            if not line.strip():
                continue
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue  # only the line a kill cut can be half written
        return rows

    def meta(self) -> dict | None:
        return json.loads(self.meta_path.read_text()) if self.meta_path.exists() else None

    def open(self, sweep: Sweep, provenance: dict, force: bool = False) -> None:
        """Start the run, or check that it continues the same sweep."""
        self.path.mkdir(parents=True, exist_ok=True)
        meta = self.meta()
        if meta is None:
            _write_atomic(self.meta_path, json.dumps({"sweep": sweep.to_dict(), **provenance}, indent=2) + "\n")
            return
        if meta["sweep"] != sweep.to_dict() and not force:
            raise SweepMismatch(f"{self.path} holds another sweep (its sweep.json differs from this one); "
                                "give the run another --name, or --force to add to it")
        self._drop_cut_line()

    def _drop_cut_line(self) -> None:
        # A kill while writing leaves a last line without its newline: cut it off before appending.
        if self.rows_path.exists():
            text = self.rows_path.read_text()
            if text and not text.endswith("\n"):
                _write_atomic(self.rows_path, text[:text.rfind("\n") + 1])

    def append(self, row: dict) -> None:
        with self.rows_path.open("a") as f:
            f.write(json.dumps(row, default=str) + "\n")
            f.flush()
            os.fsync(f.fileno())


def _write_atomic(path: pathlib.Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def provenance() -> dict:
    """What a row needs to say where it came from: commit, dirty flag, machine, package versions."""
    from tightfit.provenance import git_commit, machine, versions

    commit, dirty = git_commit()
    return {"commit": commit, "dirty": dirty, "machine": machine(), "versions": versions()}


def run_sweep(sweep: Sweep, store: RunStore, backend: str = "local", workers: int | None = None,
              address: str | None = None, force: bool = False, progress: bool = True,
              on_row: Callable[[dict], None] | None = None) -> list[dict]:
    """Run every trial of the sweep not yet in the store; return all its rows (old and new).

    Refuses (SweepMismatch) where the store's rows would not be reproduced by this checkout: rows
    of another commit or machine, or whose settings hash differs from the trial's now, unless force."""
    workers = workers or os.cpu_count() or 1
    if workers < 1:
        raise ConfigError(f"workers = {workers}: at least 1")
    if backend not in ("local", "ray"):
        raise ConfigError(f"unknown backend {backend!r}: choose local or ray")
    prov = provenance()
    store.open(sweep, prov, force=force)
    specs = sweep.trials()
    done = {r["key"]: r for r in store.rows()}
    wanted = {s.key for s in specs}
    if not force:
        foreign = sorted({(r["commit"], r["dirty"], r["machine"]) for r in done.values() if r["key"] in wanted}
                         - {(prov["commit"], prov["dirty"], prov["machine"])})
        if foreign:
            raise SweepMismatch(f"{store.rows_path} has rows of {foreign}, this checkout is "
                                f"{(prov['commit'], prov['dirty'], prov['machine'])}: they would mix; a new --name "
                                "starts afresh, --force mixes them")
        stale = [s.key for s in specs if s.key in done and done[s.key].get("settings_hash") != s.settings_hash()]
        if stale:
            raise SweepMismatch(f"the settings of {len(stale)} recorded trial(s) changed since their rows "
                                f"({', '.join(stale[:3])}...): a new --name starts afresh, --force mixes them")
    todo = [s for s in specs if s.key not in done]
    if todo:
        rows_iter = (ray_backend(todo, workers, address) if backend == "ray" else local_backend(todo, workers))
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(specs), initial=len(specs) - len(todo), unit="trial", desc=sweep.name)
        for row in rows_iter:
            row = {**row, **prov, "backend": backend, "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
            store.append(row)
            done[row["key"]] = row
            if on_row is not None:
                on_row(row)
            if bar is not None:
                bar.set_postfix_str(f"{row['key']}: {row['outcome']}")
                bar.update(1)
        if bar is not None:
            bar.close()
    return [done[s.key] for s in specs if s.key in done]
