"""Speed: where a trial's wall time goes, per camera frame, and the wall/simulated ratio of a fixed
set of trials (oracle and learned, the five pegs, development seeds), each on one core.

    .venv/bin/python benchmarks/speed.py [--baseline REV] [--seeds 1000] [--no-profile]

Each trial runs in a child process pinned to one CPU core (llvmpipe's and Open3D's threads with
it). The child times, exclusively (a component's nested components are not counted in it): the
workcell camera's render, its noise model, the tracker's prior renders, the network, the ICP
polish, the tracker's other work, physics (mj_step); the rest is the controller and the
simulation's bookkeeping. --baseline REV measures the code of another commit the same way, in
the same run (a git worktree of REV; the two run side by side, one core each), and compares the
two trial by trial: equal rows show that the optimisations left what is computed unchanged.
Writes benchmarks/results/speed.json (with a baseline) or runs/speed/speed.json.
"""
from __future__ import annotations

import argparse
import cProfile
import json
import os
import pathlib
import pstats
import subprocess
import sys
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, os.path.dirname(__file__))

from _common import RESULTS, RUNS, provenance, write_result  # noqa: E402

TASKS = ("small_circle", "large_circle", "pear", "triangle", "rectangle")
TRACKERS = ("oracle", "learned")
ROOT = pathlib.Path(__file__).resolve().parent.parent
# The fields of a trial that the optimisations must leave as they were (wall time aside).
SAME = ("outcome", "total_s", "hand_actions", "depth_mm", "tilt_deg", "phases")  # planning_s is wall time
COMPONENTS = ("camera_render", "noise_model", "prior_render", "network", "polish", "tracker_other", "physics")
PARTS = (*COMPONENTS, "controller_and_rest")


class ExclusiveTimer:
    """Wall time per component, each net of the components called inside it."""

    def __init__(self) -> None:
        self.seconds = {c: 0.0 for c in COMPONENTS}
        self.calls = {c: 0 for c in COMPONENTS}
        self._stack: list[list[float]] = []  # [start, time spent in nested components]

    def wrap(self, owner, attr: str, component: str) -> None:
        fn = getattr(owner, attr)

        def timed(*args, **kwargs):
            self._stack.append([time.perf_counter(), 0.0])
            try:
                return fn(*args, **kwargs)
            finally:
                start, nested = self._stack.pop()
                spent = time.perf_counter() - start
                self.seconds[component] += spent - nested
                self.calls[component] += 1
                if self._stack:
                    self._stack[-1][1] += spent

        setattr(owner, attr, timed)


def instrument() -> ExclusiveTimer:
    import mujoco

    from tightfit.perception import icp, learned, network, render, tracker
    from tightfit.sim import camera

    t = ExclusiveTimer()
    t.wrap(camera.SimCamera, "render_rgbd", "camera_render")
    t.wrap(camera.DepthNoiseModel, "apply", "noise_model")
    t.wrap(camera.RgbNoiseModel, "apply", "noise_model")
    t.wrap(render.PriorRenderer, "render", "prior_render")
    t.wrap(network.TrackNet, "forward", "network")
    t.wrap(icp, "icp_step", "polish")
    learned.icp_step = icp.icp_step  # imported by name there
    t.wrap(tracker.Tracker, "_process", "tracker_other")
    t.wrap(mujoco, "mj_step", "physics")
    return t


def measure_trial(task: str, seed: int, tracker: str, core: int | None, profile_to: str | None) -> dict:
    """One trial in this process, instrumented: its row, and its time per component."""
    if core is not None:
        os.sched_setaffinity(0, {core})
    timer = instrument()
    from tightfit.experiments.trial import run_trial

    prof = cProfile.Profile() if profile_to else None
    t0 = time.perf_counter()
    if prof:
        prof.enable()
    r = run_trial(task, seed, tracker=tracker)
    if prof:
        prof.disable()
        prof.dump_stats(profile_to)
    wall = time.perf_counter() - t0
    frames = timer.calls["camera_render"]
    seconds = {c: round(timer.seconds[c], 3) for c in COMPONENTS}
    seconds["controller_and_rest"] = round(wall - sum(timer.seconds.values()), 3)
    tracker_s = sum(timer.seconds[c] for c in ("prior_render", "network", "polish", "tracker_other"))
    return {"task": task, "seed": seed, "tracker": tracker, "wall_s": round(wall, 2), "sim_s": r.total_s,
            "wall_per_sim": round(wall / max(r.total_s, 1e-9), 3), "camera_frames": frames,
            "prior_renders_per_frame": round(timer.calls["prior_render"] / max(frames, 1), 2),
            "tracker_hz": round(timer.calls["tracker_other"] / tracker_s, 1) if tracker_s > 0 else None,
            "seconds": seconds, **{k: getattr(r, k) for k in SAME if k != "outcome"},
            "outcome": r.outcome.value}


def run_children(src: pathlib.Path, trials: list[tuple[str, int, str]], core: int, out: pathlib.Path,
                 profile_to: str | None) -> subprocess.Popen:
    """Measure trials one after another in a child process on `core`, with the code under src."""
    env = {**os.environ, "PYTHONPATH": str(src)}
    script = "; ".join([
        "import json, sys", f"sys.path.insert(0, {str(pathlib.Path(__file__).parent)!r})",
        "from speed import measure_trial",
        f"trials = {trials!r}",
        f"rows = [measure_trial(t, s, k, {core}, {profile_to!r} if (t, k) == ('small_circle', 'learned') else None)"
        " for t, s, k in trials]",
        f"open({str(out)!r}, 'w').write(json.dumps(rows))"])
    return subprocess.Popen([sys.executable, "-c", script], env=env)


def summarise(rows: list[dict]) -> dict:
    import numpy as np

    out = {}
    for trk in TRACKERS:
        mine = [r for r in rows if r["tracker"] == trk]
        if not mine:
            continue
        frames = sum(r["camera_frames"] for r in mine)
        sim_s = sum(r["sim_s"] for r in mine)
        spent = {c: sum(r["seconds"][c] for r in mine) for c in PARTS}
        hz = [r["tracker_hz"] for r in mine if r["tracker_hz"]]
        out[trk] = {"median_wall_per_sim": round(float(np.median([r["wall_per_sim"] for r in mine])), 3),
                    "wall_s_sum": round(sum(r["wall_s"] for r in mine), 1), "sim_s_sum": round(sim_s, 1),
                    "camera_frames": frames,
                    "ms_per_sim_s": {c: round(v / sim_s * 1e3, 1) for c, v in spent.items()},
                    "tracker_hz_in_trial_median": round(float(np.median(hz)), 1) if hz else None}
        if frames:  # the oracle's trials render no camera frame
            out[trk]["ms_per_camera_frame"] = {c: round(v / frames * 1e3, 2) for c, v in spent.items()}
            out[trk]["ms_per_camera_frame_total"] = round(sum(spent.values()) / frames * 1e3, 2)
    return out


def top_entries(path: str, n: int = 15) -> list[dict]:
    st = pstats.Stats(path)
    rows = sorted(st.stats.items(), key=lambda kv: -kv[1][2])[:n]
    return [{"function": f"{pathlib.Path(f).name}:{line}({name})", "calls": cc, "tottime_s": round(tt, 2),
             "cumtime_s": round(ct, 2)} for (f, line, name), (cc, nc, tt, ct, _) in rows]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--baseline", help="a commit to measure beside this checkout, in the same run")
    ap.add_argument("--seeds", default="1000", help="development seeds, comma-separated (default 1000)")
    ap.add_argument("--tasks", default=",".join(TASKS))
    ap.add_argument("--trackers", default=",".join(TRACKERS))
    ap.add_argument("--no-profile", action="store_true", help="skip the profile of small_circle, learned")
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    if min(seeds) < 1000:
        sys.exit("speed is measured on development seeds (>= 1000), not on the benchmark's test seeds")
    trials = [(t, s, k) for k in args.trackers.split(",") for t in args.tasks.split(",") for s in seeds]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        versions = {"current": ROOT / "src"}
        if args.baseline:
            wt = tmp / "baseline"
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(wt), args.baseline],
                           check=True, capture_output=True)
            versions["baseline"] = wt / "src"
        profiles = {v: None if args.no_profile else str(tmp / f"{v}.prof") for v in versions}
        t0 = time.perf_counter()
        procs = {v: run_children(src, trials, core % os.cpu_count(), tmp / f"{v}.json", profiles[v])
                 for core, (v, src) in enumerate(versions.items())}
        for v, p in procs.items():
            if p.wait() != 0:
                sys.exit(f"the {v} measurement failed (exit {p.returncode})")
        rows = {v: json.loads((tmp / f"{v}.json").read_text()) for v in versions}
        result = {"trials": f"{len(trials)} a version: {args.trackers} x {args.tasks}, seeds {args.seeds}",
                  "one_core": "each trial pinned to one core; versions side by side, one core each",
                  "measured_in_s": round(time.perf_counter() - t0)}
        for v in versions:
            result[v] = {"summary": summarise(rows[v]), "trials": rows[v]}
            if profiles[v]:
                result[v]["profile_small_circle_learned_top"] = top_entries(profiles[v])
        if args.baseline:
            result["baseline"]["commit"] = subprocess.run(
                ["git", "-C", str(ROOT), "rev-parse", "--short", args.baseline],
                capture_output=True, text=True, check=True).stdout.strip()
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(wt)], check=False)
            same = [all(a[k] == b[k] for k in SAME) for a, b in zip(rows["current"], rows["baseline"])]
            result["rows_equal"] = f"{sum(same)}/{len(same)}"
            # What each component gained, in ms per simulated second (the trials are the same ones).
            result["saved_ms_per_sim_s"] = {
                trk: {c: round(result["baseline"]["summary"][trk]["ms_per_sim_s"][c]
                               - result["current"]["summary"][trk]["ms_per_sim_s"][c], 1) for c in PARTS}
                for trk in result["current"]["summary"]}
    path = write_result("speed", result, directory=RESULTS if args.baseline else RUNS / "speed")
    for v in versions:
        for trk, s in result[v]["summary"].items():
            print(f"{v:8s} {trk:8s} wall/sim {s['median_wall_per_sim']:.3f}  ms per sim s {s['ms_per_sim_s']}"
                  f"  tracker {s['tracker_hz_in_trial_median']} Hz")
    if args.baseline:
        print("rows equal:", result["rows_equal"])
    print("wrote", path, provenance()["commit"])


if __name__ == "__main__":
    main()
