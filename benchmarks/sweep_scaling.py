"""Scaling of the sweep harness: the wall time of one 24-trial sweep on 1 and 2 local workers and
on a local Ray instance with 2 CPUs, the harness's overhead per trial, and the memory per worker.

    .venv/bin/python benchmarks/sweep_scaling.py [--trials 24] [--timeout-s 10]

The trials are oracle trials of the five pegs on development seeds, cut at --timeout-s of simulated
time so the measurement takes minutes, not hours; overhead is what a trial costs beyond its own wall
time (process start, imports, the store), so it is also given as a fraction of a full learned
trial's median wall time (from insertion.json). Writes benchmarks/results/sweep_scaling.json.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, os.path.dirname(__file__))

from _common import RESULTS, write_result  # noqa: E402

from tightfit.experiments.sweep import RunStore, Sweep, run_sweep  # noqa: E402

TASKS = ("small_circle", "large_circle", "pear", "triangle", "rectangle")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=24)
    ap.add_argument("--timeout-s", type=float, default=10.0, help="each trial's task timeout (simulated s)")
    ap.add_argument("--no-ray", action="store_true")
    args = ap.parse_args()
    n_seeds = -(-args.trials // len(TASKS))
    sweep = Sweep.from_dict({"tasks": list(TASKS), "trackers": ["oracle"], "seeds": f"2000-{2000 + n_seeds - 1}",
                             "set": {"timeout_s": str(args.timeout_s)}}, name="scaling")
    specs = sweep.trials()[:args.trials]
    configs = [("local_1", "local", 1), ("local_2", "local", 2)] + ([] if args.no_ray else [("ray_2", "ray", 2)])
    result = {"trials": len(specs), "trial": f"oracle, five pegs, seeds 2000+, cut at {args.timeout_s:g} s simulated"}
    reference = None
    for label, backend, workers in configs:
        with tempfile.TemporaryDirectory() as tmp:
            store = RunStore(pathlib.Path(tmp) / "scaling")
            keys = {s.key for s in specs}
            t0 = time.perf_counter()
            rows = run_sweep(_limited(sweep, keys), store, backend=backend, workers=workers, progress=True)
            wall = time.perf_counter() - t0
        trial_wall = sum(r["wall_s"] for r in rows)
        # What the trials themselves cost is their wall time on the in-process-imported local run
        # (a fresh Ray worker imports the trial's modules inside the trial's own clock); all the
        # rest, per trial in worker-seconds, is the harness's overhead.
        reference_wall = trial_wall if reference is None else result["local_1"]["trial_wall_s_sum"]
        overhead = (wall * workers - reference_wall) / len(rows)
        same = [{k: r[k] for k in ("key", "outcome", "total_s", "hand_actions", "phases")} for r in rows]
        if reference is None:
            reference = same
        result[label] = {"backend": backend, "workers": workers, "wall_s": round(wall, 1),
                         "trial_wall_s_sum": round(trial_wall, 1), "overhead_s_per_trial": round(overhead, 2),
                         "overhead_fraction": round(overhead / (reference_wall / len(rows)), 4),
                         "max_rss_mb_per_worker": max(r["max_rss_mb"] for r in rows),
                         "rows_equal_local_1": sorted(same, key=str) == sorted(reference, key=str)}
        print(label, json.dumps(result[label]), flush=True)
    ins = RESULTS / "insertion.json"
    if ins.exists():  # a full learned trial's mean wall time, from the Table I run
        d = json.loads(ins.read_text())
        n = sum(v["trials"] for v in d["learned"].values())
        mean = d["wall_min_of_the_trials_on_workers"]["learned"] * 60 * d["workers"] / n
        result["learned_trial_wall_s_mean"] = round(mean, 1)
        result["overhead_fraction_of_a_learned_trial"] = {
            k: round(result[k]["overhead_s_per_trial"] / mean, 4) for k, *_ in configs}
    result["overhead_fraction"] = {"local": result["local_2"]["overhead_fraction"],
                                   **({"ray": result["ray_2"]["overhead_fraction"]} if "ray_2" in result else {})}
    print(f"wrote {write_result('sweep_scaling', result)}")


def _limited(sweep: Sweep, keys: set[str]) -> Sweep:
    """The sweep's first trials only (a sweep is a full grid; --trials may cut its last seed)."""
    class Limited(Sweep):
        def trials(self):
            return [s for s in super().trials() if s.key in keys]
    return Limited(name=sweep.name, tasks=sweep.tasks, conditions=sweep.conditions, seeds=sweep.seeds)


if __name__ == "__main__":
    main()
