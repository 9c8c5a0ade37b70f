"""Insertion benchmark in the paper's Table I format: 12 seeds x 5 pegs per tracker, and for each
tracker the same seeds of a user's outline (a hexagon) and of the large circle at 0.1 mm clearance.

Run: `.venv/bin/python benchmarks/insertion.py [--trackers oracle,learned] [--seeds 12] [--first-seed 0]`.
The trials run through the sweep harness (tightfit.experiments.sweep; `tightfit sweep
sweeps/table1.toml` is the same grid): two sweeps, `insertion` (the five pegs and the hexagon) and
`insertion_0_1mm` (the large circle at 0.1 mm), stored under runs/ (git-ignored), one row per
trial as it ends, each with its commit, machine and settings hash. A rerun resumes; rows of another
commit, machine or settings are refused unless --force. Writes the canonical
benchmarks/results/insertion.json (with its compact per-trial rows, "trials") and insertion.png;
with --first-seed other than 0, runs/insertion/insertion_seedsA-B.json and .png instead.

    .venv/bin/python benchmarks/insertion.py --compare-with OLD.json [NEW.jsonl]

compares trial rows key by key (tracker, task, seed, clearance) instead of running anything: OLD
(an insertion.json with its "trials", a JSON list of rows or a JSONL file) against NEW, by default
the rows of the runs/ stores for the trials the other options name; exit 1 if any success, reason,
total_s or hand_actions differs or a trial is on one side only (planning_s, the planner's wall
time, is listed but cannot repeat to the bit).

Targets (issue 5): >= 11/12 per peg, median total <= 60 s simulated, planning <= 0.5 s a trial,
all 60 trials in <= 60 min wall on 2 cores.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time
from collections import Counter

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, os.path.dirname(__file__))

import numpy as np  # noqa: E402

from _common import RESULTS, RUNS, SENSING, write_result  # noqa: E402

TASKS = ["small_circle", "large_circle", "pear", "triangle", "rectangle"]
PAPER = {  # Table I of the paper
    "small_circle": {"success": 10, "planning_s_mean": 4.1, "total_s_mean": 94.8, "hand_actions_mean": 48.9},
    "large_circle": {"success": 11, "planning_s_mean": 3.5, "total_s_mean": 88.8, "hand_actions_mean": 44.9},
    "pear": {"success": 9, "planning_s_mean": 4.0, "total_s_mean": 77.9, "hand_actions_mean": 35.2},
    "triangle": {"success": 8, "planning_s_mean": 3.7, "total_s_mean": 90.9, "hand_actions_mean": 27.4},
    "rectangle": {"success": 9, "planning_s_mean": 6.2, "total_s_mean": 106.4, "hand_actions_mean": 40.9},
}

# The fields of the summary's compact per-trial rows: enough to compare two runs row by row.
ROW_FIELDS = ("tracker", "task", "seed", "clearance_m", "success", "reason", "planning_s", "total_s", "hand_actions")
# What a refactor must repeat to the bit (simulated time and outcomes); planning_s is the planner's
# wall time, compared and listed but not expected to repeat.
EXACT_FIELDS = ("success", "reason", "total_s", "hand_actions")
COMPARED_FIELDS = (*EXACT_FIELDS, "planning_s")


def _hexagon():
    from tightfit.geometry.profiles import Profile

    t = np.linspace(0, 2 * np.pi, 6, endpoint=False)
    return Profile.from_outline("hexagon", np.stack([0.022 * np.cos(t), 0.022 * np.sin(t)], axis=1))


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


def _origin(row: dict) -> tuple[str, str]:
    """(commit, machine) a row was recorded at; rows from before they were recorded: unknown."""
    return row.get("commit", "unknown"), row.get("machine", "unknown")


def _origins_text(rows: list[dict]) -> str:
    return "; ".join(f"{n} at {c} on {m}" for (c, m), n in sorted(Counter(map(_origin, rows)).items()))


def load_rows(path: pathlib.Path) -> list[dict]:
    """Trial rows from a JSONL file, a JSON list of rows, or a summary with a "trials" list."""
    text = path.read_text()
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        return [json.loads(line) for line in text.splitlines() if line.strip()]
    if isinstance(data, dict):  # a summary (insertion.json), or a one-row JSONL file
        if "trials" in data:
            return list(data["trials"])
        if "tracker" in data and "task" in data:
            return [data]
        raise SystemExit(f"{path}: a JSON object without a \"trials\" list (not an insertion.json of this script)")
    return list(data)


def compare_rows(old: list[dict], new: list[dict], old_name: str = "old", new_name: str = "new",
                 keys: set | None = None, out=print) -> bool:
    """Print, per (tracker, task, seed, clearance), whether the two runs' rows are identical in
    COMPARED_FIELDS, and each difference; only the keys in `keys` if given. True when every key
    is on both sides and EXACT_FIELDS agree to the bit."""
    a = {_key(r): r for r in old}
    b = {_key(r): r for r in new}
    if keys is not None:
        a = {k: v for k, v in a.items() if k in keys}
        b = {k: v for k, v in b.items() if k in keys}
    same = exact = 0
    only_a, only_b, planning_only = [], [], 0
    for k in sorted(set(a) | set(b), key=lambda k: (k[0], k[1], k[3], k[2])):
        label = f"{k[0]} {k[1]} seed {k[2]} clearance {k[3] / 1000:g} mm"
        if k not in b:
            only_a.append(k)
            out(f"{label}: only in {old_name}")
            continue
        if k not in a:
            only_b.append(k)
            out(f"{label}: only in {new_name}")
            continue
        diffs = [f"{f} {a[k].get(f)!r} -> {b[k].get(f)!r}" for f in COMPARED_FIELDS if a[k].get(f) != b[k].get(f)]
        exact_ok = all(a[k].get(f) == b[k].get(f) for f in EXACT_FIELDS)
        same += not diffs
        exact += exact_ok
        planning_only += bool(diffs) and exact_ok
        out(f"{label}: " + ("identical" if not diffs else
                            ("identical but planning_s (wall time): " if exact_ok else "DIFFERS: ") + "; ".join(diffs)))
    both = len(set(a) & set(b))
    out(f"{both} trials on both sides: {same} identical, {exact} identical in {', '.join(EXACT_FIELDS)} "
        f"({planning_only} of them differ in planning_s only), {both - exact} differ; "
        f"{len(only_a)} only in {old_name}, {len(only_b)} only in {new_name}")
    return exact == both and not only_a and not only_b


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trackers", default="oracle,learned",
                    help="each also runs the hexagon (a user's outline) and the large circle at 0.1 mm")
    ap.add_argument("--seeds", type=int, default=12)
    ap.add_argument("--first-seed", type=int, default=0,
                    help="seeds first-seed ... first-seed + seeds - 1; other than 0, the summary goes to "
                         "runs/insertion/insertion_seedsA-B.json (fresh seeds, to check a change against seeds it "
                         "was not tuned on), not to the canonical benchmarks/results/insertion.json")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--plot", action="store_true", help="only redraw the summary's .png from its .json")
    ap.add_argument("--summarise", action="store_true",
                    help="only summarise the trials already in the trials file (a run cut short)")
    ap.add_argument("--force", action="store_true",
                    help="take the rows in the run's store even where another commit, machine or settings recorded "
                         "them (the summary then lists them by origin in trial_commits / trial_machines)")
    ap.add_argument("--compare-with", nargs="+", metavar="FILE",
                    help="run nothing: compare OLD's rows with NEW's (default: runs/insertion/trials.jsonl, for "
                         "the trials the other options name) key by key; exit 1 on a difference")
    args = ap.parse_args()
    trackers = args.trackers.split(",")
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    canonical = args.first_seed == 0
    name = "insertion" if canonical else f"insertion_seeds{seeds[0]}-{seeds[-1]}"
    out_dir = RESULTS if canonical else RUNS / "insertion"
    if args.plot:
        result = json.loads((out_dir / f"{name}.json").read_text())
        print(f"wrote {plot_table(result, [t for t in trackers if t in result], out_dir / f'{name}.png')}")
        return
    # Seed by seed across the pegs, so that a run cut short still covers every peg.
    jobs = []
    for t in trackers:
        jobs += [{"tracker": t, "task": task, "seed": s, "clearance_m": 0.25e-3}
                 for s in seeds for task in TASKS]
        jobs += [{"tracker": t, "task": "hexagon", "seed": s, "clearance_m": 0.25e-3} for s in seeds]
        jobs += [{"tracker": t, "task": "large_circle", "seed": s, "clearance_m": 0.1e-3} for s in seeds]
    if args.compare_with:
        if len(args.compare_with) > 2:
            ap.error("--compare-with takes OLD [NEW]")
        old = pathlib.Path(args.compare_with[0])
        if len(args.compare_with) == 2:
            new = pathlib.Path(args.compare_with[1])
            ok = compare_rows(load_rows(old), load_rows(new), str(old), str(new))
        else:
            from tightfit.experiments.sweep import RUNS as SWEEP_RUNS
            from tightfit.experiments.sweep import RunStore

            new_rows = RunStore(SWEEP_RUNS / name).rows() + RunStore(SWEEP_RUNS / f"{name}_0_1mm").rows()
            ok = compare_rows(load_rows(old), new_rows, str(old), f"runs/{name}", keys={_key(j) for j in jobs})
        sys.exit(0 if ok else 1)
    # The trials run through the sweep harness (tightfit.experiments.sweep): its store under runs/
    # resumes a run cut short and refuses rows of another commit, machine or settings (--force).
    from tightfit.experiments.sweep import RUNS as SWEEP_RUNS
    from tightfit.experiments.sweep import Condition, RunStore, Sweep, run_sweep

    sweeps = [Sweep(name=name, tasks=(*TASKS, "hexagon"), seeds=tuple(seeds),
                    conditions=tuple(Condition(t, tracker=t) for t in trackers)),
              Sweep(name=f"{name}_0_1mm", tasks=("large_circle",), seeds=tuple(seeds),
                    conditions=tuple(Condition(t, tracker=t, clearance_mm=0.1) for t in trackers))]
    done, elapsed, trials_run = {}, {}, 0
    for sw in sweeps:
        store = RunStore(SWEEP_RUNS / sw.name)
        before = {r["key"] for r in store.rows()}
        t_start = time.perf_counter()
        if args.summarise:
            rows_sw = [r for r in store.rows() if r["key"] in {s.key for s in sw.trials()}]
        else:
            try:
                rows_sw = run_sweep(sw, store, workers=args.workers, force=args.force)
            except ValueError as err:
                raise SystemExit(f"error: {err}")
        ran = [r for r in rows_sw if r["key"] not in before]
        trials_run += len(ran)
        if ran:
            elapsed[sw.name] = {"trials": len(ran), "wall_s": round(time.perf_counter() - t_start, 1)}
        for r in rows_sw:
            done[_key(r)] = r
    rows = [done[_key(j)] for j in jobs if _key(j) in done]
    origins = Counter(map(_origin, rows))
    result = {"trials_per_object": args.seeds, "first_seed": args.first_seed, "sensing": SENSING,
              "trackers": trackers, "paper": PAPER,
              "complete": len(rows) == len(jobs), "trials_done": len(rows), "trials_planned": len(jobs),
              # wall_s: this run's wall clock, over the trials it ran (trials_resumed more were in the
              # file already, their time not in it)
              "wall_s": round(float(sum(e["wall_s"] for e in elapsed.values())), 1),
              "trials_run": trials_run, "trials_resumed": len(rows) - trials_run,
              "wall_s_sum_of_trials": round(sum(r["wall_s"] for r in rows), 1),
              "workers": args.workers, "wall_clock_by_tracker_this_run": elapsed,
              "trial_commits": dict(Counter(c for c, _ in map(_origin, rows))),
              "trial_machines": dict(Counter(m for _, m in map(_origin, rows)))}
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
    result["trials"] = [{k: r[k] for k in ROW_FIELDS} for r in rows]
    # The summary is stamped with its rows' commit and machine when they all share one (a run
    # summarised later), with this checkout's otherwise (trial_commits then names the mix).
    prov = dict(zip(("commit", "machine"), next(iter(origins)))) if len(origins) == 1 else None
    path = write_result(name, result, out_dir, prov)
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
