"""Insertion benchmark in the paper's Table I format: 12 seeds x 5 pegs per tracker, and for each
tracker the same seeds of a user's outline (a hexagon) and of the large circle at 0.1 mm clearance.

Run: `.venv/bin/python benchmarks/insertion.py [--trackers oracle,learned] [--seeds 12] [--first-seed 0]`.
Trials run in 2 worker processes; every finished trial is appended to
benchmarks/results/insertion_trials.jsonl at once, and a rerun skips what is there (resumable,
and one crashed trial never loses the others). Writes benchmarks/results/insertion.json
(with --first-seed other than 0: insertion_seedsA-B.json and insertion_seedsA-B_trials.jsonl).
Targets (issue 5): >= 11/12 per peg, median total <= 60 s simulated, planning <= 0.5 s a trial,
all 60 trials in <= 60 min wall on 2 cores.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, os.path.dirname(__file__))

import numpy as np  # noqa: E402

from _common import RESULTS, write_result  # noqa: E402

TASKS = ["small_circle", "large_circle", "pear", "triangle", "rectangle"]
PAPER = {  # Table I of the paper (FACTS.md)
    "small_circle": {"success": 10, "planning_s_mean": 4.1, "total_s_mean": 94.8, "hand_actions_mean": 48.9},
    "large_circle": {"success": 11, "planning_s_mean": 3.5, "total_s_mean": 88.8, "hand_actions_mean": 44.9},
    "pear": {"success": 9, "planning_s_mean": 4.0, "total_s_mean": 77.9, "hand_actions_mean": 35.2},
    "triangle": {"success": 8, "planning_s_mean": 3.7, "total_s_mean": 90.9, "hand_actions_mean": 27.4},
    "rectangle": {"success": 9, "planning_s_mean": 6.2, "total_s_mean": 106.4, "hand_actions_mean": 40.9},
}


def _hexagon():
    from tightfit.geometry.profiles import Profile

    t = np.linspace(0, 2 * np.pi, 6, endpoint=False)
    return Profile.from_outline("hexagon", np.stack([0.022 * np.cos(t), 0.022 * np.sin(t)], axis=1))


def _run(job: dict) -> dict:
    import tightfit  # noqa: F401  (sets MUJOCO_GL in the worker)
    from tightfit.experiments.trial import run_trial

    profile = _hexagon() if job["task"] == "hexagon" else None
    try:
        r = run_trial(job["task"], job["seed"], tracker=job["tracker"], profile=profile,
                      clearance_m=job["clearance_m"]).to_dict()
    except Exception as err:  # never lose the sweep to one trial
        r = {"task": job["task"], "seed": job["seed"], "tracker": job["tracker"], "success": False,
             "reason": f"crash: {type(err).__name__}: {err}", "planning_s": 0.0, "total_s": 0.0, "wall_s": 0.0,
             "hand_actions": 0}
    row = {**job, **{k: r[k] for k in ("success", "reason", "planning_s", "total_s", "wall_s", "hand_actions")}}
    # How often the controller set the peg down and started over (lost, dropped, turned, out of time).
    row["recoveries"] = sum(1 for name, _ in r.get("phases", []) if name == "recover")
    row["phases"] = [[name, round(float(t), 2)] for name, t in r.get("phases", [])]  # (phase, start s)
    row["hand_fixes"] = r.get("hand_fixes", [])  # (s, agreement, offset mm) per look at the open hand
    return row


def phase_seconds(rows: list[dict]) -> dict[str, float]:
    """Median simulated seconds per phase over the given trials (a phase entered twice, after a
    recovery, counts its time in all); trials recorded without phases are left out."""
    per: dict[str, list[float]] = {}
    for r in rows:
        phases = r.get("phases") or []
        spent: dict[str, float] = {}
        for (name, start), (_, end) in zip(phases, phases[1:] + [["end", r["total_s"]]]):
            spent[name] = spent.get(name, 0.0) + max(0.0, end - start)
        for name, sec in spent.items():
            if name != "done":
                per.setdefault(name, []).append(sec)
    return {name: round(float(np.median(v)), 1) for name, v in per.items()}


def _key(j: dict) -> tuple:
    return (j["tracker"], j["task"], j["seed"], round(j["clearance_m"] * 1e6))


def summarise(rows: list[dict]) -> dict:
    out = {}
    for task in sorted({r["task"] for r in rows}):
        rs = [r for r in rows if r["task"] == task]
        ok = [r for r in rs if r["success"]]
        tot = np.array([r["total_s"] for r in ok]) if ok else np.array([np.nan])
        plan = np.array([r["planning_s"] for r in rs])
        acts = np.array([r["hand_actions"] for r in ok]) if ok else np.array([np.nan])
        fails: dict[str, int] = {}
        for r in rs:
            if not r["success"]:
                key = r["reason"].split(":")[0]
                fails[key] = fails.get(key, 0) + 1
        out[task] = {"success": len(ok), "trials": len(rs),
                     "planning_s_mean": round(float(plan.mean()), 3), "planning_s_std": round(float(plan.std()), 3),
                     "planning_s_max": round(float(plan.max()), 3),  # the target is a trial's
                     "total_s_mean": round(float(np.mean(tot)), 2), "total_s_std": round(float(np.std(tot)), 2),
                     "total_s_median": round(float(np.median(tot)), 2),
                     "hand_actions_mean": round(float(np.mean(acts)), 1), "hand_actions_std": round(float(np.std(acts)), 1),
                     "phase_s_median": phase_seconds(ok), "failures": fails}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trackers", default="oracle,learned",
                    help="each also runs the hexagon (a user's outline) and the large circle at 0.1 mm")
    ap.add_argument("--seeds", type=int, default=12)
    ap.add_argument("--first-seed", type=int, default=0,
                    help="seeds first-seed ... first-seed + seeds - 1; other than 0, the trials and the summary go to "
                         "insertion_seedsA-B_trials.jsonl / insertion_seedsA-B.json (fresh seeds, to check a change "
                         "against seeds it was not tuned on)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--plot", action="store_true", help="only redraw the summary's .png from its .json")
    ap.add_argument("--summarise", action="store_true",
                    help="only summarise the trials already in the trials file (a run cut short)")
    args = ap.parse_args()
    trackers = args.trackers.split(",")
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    name = "insertion" if args.first_seed == 0 else f"insertion_seeds{seeds[0]}-{seeds[-1]}"
    trials_file = RESULTS / f"{name}_trials.jsonl"
    if args.plot:
        result = json.loads((RESULTS / f"{name}.json").read_text())
        print(f"wrote {plot_table(result, [t for t in trackers if t in result], RESULTS / f'{name}.png')}")
        return
    # Seed by seed across the pegs, so that a run cut short still covers every peg.
    jobs = []
    for t in trackers:
        jobs += [{"tracker": t, "task": task, "seed": s, "clearance_m": 0.25e-3}
                 for s in seeds for task in TASKS]
        jobs += [{"tracker": t, "task": "hexagon", "seed": s, "clearance_m": 0.25e-3} for s in seeds]
        jobs += [{"tracker": t, "task": "large_circle", "seed": s, "clearance_m": 0.1e-3} for s in seeds]
    done = {}
    if trials_file.exists():
        for line in trials_file.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                done[_key(r)] = r
    todo = [] if args.summarise else [j for j in jobs if _key(j) not in done]
    print(f"{len(jobs)} trials, {len(done)} already done, {len(todo)} to run", flush=True)
    t0 = time.perf_counter()
    trials_file.parent.mkdir(parents=True, exist_ok=True)
    elapsed = {}  # wall clock per tracker, for the trials of it that this run did
    # One trial per worker process (maxtasksperchild=1): OMPL's random generator is process-wide,
    # so a long-lived worker would plan differently from `tightfit run` with the same seed.
    with mp.get_context("spawn").Pool(args.workers, maxtasksperchild=1) as pool, trials_file.open("a") as f:
        k = 0
        for t in trackers:
            batch, t_start = [j for j in todo if j["tracker"] == t], time.perf_counter()
            for r in pool.imap_unordered(_run, batch):
                k += 1
                f.write(json.dumps(r) + "\n")
                f.flush()
                done[_key(r)] = r
                print(f"[{k}/{len(todo)}] {r['tracker']} {r['task']} seed {r['seed']}: "
                      f"{'OK' if r['success'] else r['reason']} ({r['total_s']:.0f} s sim, {r['wall_s']:.0f} s wall)",
                      flush=True)
            if batch:
                elapsed[t] = {"trials": len(batch), "wall_s": round(time.perf_counter() - t_start, 1)}
    rows = [done[_key(j)] for j in jobs if _key(j) in done]
    result = {"trials_per_object": args.seeds, "first_seed": args.first_seed, "paper": PAPER,
              "complete": len(rows) == len(jobs), "trials_done": len(rows), "trials_planned": len(jobs),
              "wall_s_this_run": round(time.perf_counter() - t0, 1),
              "wall_s_sum_of_trials": round(sum(r["wall_s"] for r in rows), 1),
              "workers": args.workers, "wall_clock_by_tracker_this_run": elapsed}
    for t in trackers:
        main_rows = [r for r in rows if r["tracker"] == t and r["task"] in TASKS and r["clearance_m"] == 0.25e-3]
        result[t] = summarise(main_rows)
        # The 60-trial wall-time target, from the trials' own wall times spread over the workers
        # (the clock of this run also holds the other trackers' trials and any resumed ones).
        result.setdefault("wall_min_of_the_trials_on_workers", {})[t] = round(
            sum(r["wall_s"] for r in main_rows) / args.workers / 60, 1)
    # The first tracker's figures at the top (the fields of BENCHMARKS.md), every tracker's beside them.
    for key, label, task, clearance_m in (("user_outline", "name", "hexagon", 0.25e-3),
                                          ("clearance_0_1mm", "object", "large_circle", 0.1e-3)):
        by_tracker = {t: summarise([r for r in rows if r["tracker"] == t and r["task"] == task
                                    and r["clearance_m"] == clearance_m]).get(task, {"success": 0, "trials": 0})
                      for t in trackers}
        result[key] = {label: task, "tracker": trackers[0], "success": by_tracker[trackers[0]]["success"],
                       "trials": by_tracker[trackers[0]]["trials"], "by_tracker": by_tracker}
    path = write_result(name, result)
    print(f"wrote {path}")
    print(f"wrote {plot_table(result, trackers, path.with_suffix('.png'))}")


def plot_table(result: dict, trackers: list[str], path: pathlib.Path) -> pathlib.Path:
    """Bar chart of successes per peg (each tracker beside the paper) and median task times."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_s, ax_t) = plt.subplots(1, 2, figsize=(11, 4))
    series = [(t, {k: v["success"] for k, v in result[t].items()},
               {k: v["total_s_median"] for k, v in result[t].items()}) for t in trackers]
    series.append(("paper (Table I)", {k: v["success"] for k, v in PAPER.items()},
                   {k: v["total_s_mean"] for k, v in PAPER.items()}))
    x = np.arange(len(TASKS))
    w = 0.8 / len(series)
    for i, (name, succ, tot) in enumerate(series):
        bars = ax_s.bar(x + i * w, [succ.get(k, 0) for k in TASKS], w, label=name)
        ax_s.bar_label(bars, fontsize=7)  # a 0 must show too
        ax_t.bar(x + i * w, [tot.get(k, np.nan) for k in TASKS], w, label=name)
    n = result["trials_per_object"]
    ax_s.axhline(11, color="k", lw=0.8, ls="--")
    ax_s.set(ylabel=f"successes of {n}", ylim=(0, n + 0.5), title="success (target: 11 or more)")
    ax_t.axhline(60, color="k", lw=0.8, ls="--")
    ax_t.set(ylabel="s of simulated time", title="task time (ours: median of successes; paper: mean)")
    for ax in (ax_s, ax_t):
        ax.set_xticks(x + 0.4 - w / 2, [k.replace("_", " ") for k in TASKS])
    fig.legend(*ax_s.get_legend_handles_labels(), loc="lower center", ncol=len(series), fontsize=8)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


if __name__ == "__main__":
    main()
