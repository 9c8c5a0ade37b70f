"""Transition data from the equilibrium model: (X_t, a_dot) -> X_t+1 and Xdot, for many triangles.

Contact triangles come from grasps the hand can make: per-finger object widths around a base
width (objects that are not round or not centred give each finger its own width), the sphere
centres where the free fingers first touch, and a random squeeze past contact. From each grasp
the actuators take a random walk (uniform random actuation velocities held for `dt_s`, kept within
`max_excursion_rad` of the grasp command, restarted every `restart_every` steps; see DataConfig)
and every step is one equilibrium solve, warm-started from the previous one. Work is split into chunks (one triangle, CHUNK transitions, its own seed)
written as `chunk_TTT_CCC.npz`: an interrupted run resumes by skipping the chunks on disk.
"""
from __future__ import annotations

import multiprocessing as mp
import pathlib
import time
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from tightfit.handmodel.equilibrium import EquilibriumError, HandModel, first_contact_centres
from tightfit.handmodel.geometry import object_velocity
from tightfit.robot import openhand as oh


@dataclass(frozen=True)
class DataConfig:
    """All numbers of a data-generation run."""

    triangles: int = 50
    transitions: int = 200_000
    chunk: int = 1000
    seed: int = 0
    width_range_m: tuple[float, float] = (0.025, 0.065)  # base object width
    width_spread: float = 0.25  # per-finger widths: base * (1 +- spread)
    squeeze_range_rad: tuple[float, float] = (0.15, 0.35)
    dt_s: float = 0.1
    max_rate_rad_s: float = 0.5  # uniform a_dot in [-max, max]^3
    max_excursion_rad: float = 0.15
    restart_every: int = 25
    workers: int = 2


def sample_grasps(cfg: DataConfig) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(centres (n, 3, 3), grasp commands (n, 3)) of cfg.triangles random grasps."""
    rng = np.random.default_rng(cfg.seed)
    centres, commands = [], []
    while len(centres) < cfg.triangles:
        base = rng.uniform(*cfg.width_range_m)
        w = np.clip(base * (1.0 + rng.uniform(-cfg.width_spread, cfg.width_spread, 3)), *oh.GRASP_WIDTH_RANGE_M)
        squeeze = rng.uniform(*cfg.squeeze_range_rad)
        centres.append(first_contact_centres(w))
        commands.append(oh.grasp_command(w, squeeze))
    return np.asarray(centres), np.asarray(commands)


def _chunk_jobs(cfg: DataConfig) -> list[tuple[int, int, int]]:
    """(triangle, chunk index, size) for the whole run, triangles interleaved."""
    n_chunks = int(np.ceil(cfg.transitions / cfg.chunk))
    jobs = []
    for k in range(n_chunks):
        size = min(cfg.chunk, cfg.transitions - k * cfg.chunk)
        jobs.append((k % cfg.triangles, k // cfg.triangles, size))
    return jobs


def chunk_path(out_dir: pathlib.Path, tri: int, idx: int) -> pathlib.Path:
    return out_dir / f"chunk_{tri:03d}_{idx:03d}.npz"


def generate_chunk(cfg: DataConfig, centres: NDArray[np.float64], a0: NDArray[np.float64], tri: int, idx: int,
                   size: int) -> dict[str, NDArray]:
    """One chunk of `size` transitions for one grasp (deterministic for (cfg.seed, tri, idx))."""
    rng = np.random.default_rng([cfg.seed, tri, idx])
    model = HandModel.from_centres(centres)
    rec: dict[str, list] = {k: [] for k in ("a", "a_dot", "q_t", "q_t1", "X_t", "X_t1", "Xdot", "tension_t1")}
    eq = model.solve(a0)
    eq_start = eq
    steps = 0
    while len(rec["a"]) < size:
        if steps >= cfg.restart_every:
            eq, steps = eq_start, 0
        a_dot = rng.uniform(-cfg.max_rate_rad_s, cfg.max_rate_rad_s, 3)
        a1 = np.clip(eq.a + a_dot * cfg.dt_s, a0 - cfg.max_excursion_rad, a0 + cfg.max_excursion_rad)
        a1 = np.clip(a1, *oh.ACTUATOR_RANGE_RAD)
        a_dot = (a1 - eq.a) / cfg.dt_s
        try:
            eq1 = model.solve(a1, eq.q)
        except EquilibriumError:
            eq, steps = eq_start, 0
            continue
        rec["a"].append(eq.a)
        rec["a_dot"].append(a_dot)
        rec["q_t"].append(eq.q.ravel())
        rec["q_t1"].append(eq1.q.ravel())
        rec["X_t"].append(eq.X)
        rec["X_t1"].append(eq1.X)
        rec["Xdot"].append(object_velocity(eq.X, eq1.X, cfg.dt_s))
        rec["tension_t1"].append(eq1.tension_nm)
        eq = eq1
        steps += 1
    out = {k: np.asarray(v) for k, v in rec.items()}
    out["triangle"] = np.repeat(model.triangle[None], size, axis=0)
    out["centre_triangle"] = np.repeat(model.centre_triangle[None], size, axis=0)
    out["triangle_id"] = np.full(size, tri)
    return out


def _work(args) -> tuple[int, float]:
    cfg, centres, a0, tri, idx, size, out_dir = args
    t0 = time.perf_counter()
    data = generate_chunk(cfg, centres, a0, tri, idx, size)
    path = chunk_path(out_dir, tri, idx)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **data)
    tmp.replace(path)  # atomic: a killed run never leaves a half-written chunk
    return size, time.perf_counter() - t0


def generate(cfg: DataConfig, out_dir: pathlib.Path, progress: bool = True) -> dict:
    """Generate (or finish generating) the data set in out_dir; returns timing facts."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "config.json").write_text(__import__("json").dumps(asdict(cfg), indent=2))
    centres, commands = sample_grasps(cfg)
    todo = [(cfg, centres[t], commands[t], t, i, s, out_dir) for t, i, s in _chunk_jobs(cfg)
            if not chunk_path(out_dir, t, i).exists()]
    done = cfg.transitions - sum(j[5] for j in todo)
    t0 = time.perf_counter()
    made = 0
    from tqdm import tqdm

    bar = tqdm(total=cfg.transitions, initial=done, unit="tr", disable=not progress, smoothing=0.05)
    if todo:
        ctx = mp.get_context("fork")
        with ctx.Pool(cfg.workers) as pool:
            for n, _ in pool.imap_unordered(_work, todo):
                made += n
                bar.update(n)
    bar.close()
    seconds = time.perf_counter() - t0
    run = {"made_now": made, "resumed_from": done, "seconds": seconds,
           "transitions_per_s": made / seconds if made else None, "workers": cfg.workers}
    return _record_run(out_dir, cfg, run)


def _record_run(out_dir: pathlib.Path, cfg: DataConfig, run: dict) -> dict:
    """Append this run to out_dir/generation.json; totals over the runs that made data."""
    import json

    path = out_dir / "generation.json"
    old = json.loads(path.read_text()) if path.exists() else {}
    runs = old.get("runs", [old] if "made_now" in old else [])
    if run["made_now"]:
        runs.append(run)
    made = sum(r["made_now"] for r in runs)
    secs = sum(r["seconds"] for r in runs)
    record = {"transitions": cfg.transitions, "triangles": cfg.triangles, "seconds": secs,
              "transitions_per_s": made / secs if secs else None, "workers": cfg.workers, "runs": runs,
              "made_now": run["made_now"], "resumed_from": run["resumed_from"]}
    path.write_text(json.dumps(record, indent=2))
    return record


def load(data_dir: pathlib.Path) -> dict[str, NDArray]:
    """All chunks in data_dir concatenated (key -> array)."""
    files = sorted(pathlib.Path(data_dir).glob("chunk_*.npz"))
    files = [f for f in files if not f.name.endswith(".tmp.npz")]
    if not files:
        raise FileNotFoundError(f"no transition chunks in {data_dir}: run `tightfit hand generate` first")
    parts = [dict(np.load(f)) for f in files]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
