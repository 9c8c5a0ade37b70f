"""Tracker benchmark: learned tracker vs ICP baseline on held-out workcell sequences.

Each of the five pegs (and one unseen outline, a regular hexagon never in training) is
grasped by the scripted hand from the table, lifted, carried over its static hole, tilted and
lowered as for an insertion, circled and lifted again, while the workcell camera (its own noise
model, not the training renderer) runs at 30 Hz of simulated time; three such sequences per peg
(--carry-seeds), its figures over all their frames together. A second kind of sequence per peg
("in_hand") holds it over the hole and turns it in the fingers as Algorithm 2 does, once
suddenly; its yaw error (about the peg's own axis) is reported apart. Both trackers start from
the same initial pose estimate and see the same frames. A full run (the default options) writes the
canonical benchmarks/results/tracker.json.

    .venv/bin/python benchmarks/tracker.py [--duration 20] [--pegs pear,triangle] [--trackers learned,icp]

A run with any part left out writes runs/tracker/tracker_partial.json instead (or --name:
runs/tracker/NAME.json); runs/ is git-ignored, benchmarks/results/ holds the canonical file only.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

import tightfit  # noqa: E402,F401
from _common import RESULTS, RUNS, SENSING, write_result  # noqa: E402
from tightfit.experiments.tracker_eval import Recording, run_sequence, sequence_metrics  # noqa: E402
from tightfit.perception.icp import ICPTracker  # noqa: E402
from tightfit.perception.learned import DEFAULT_WEIGHTS, DEFAULTS, DEPTH_WEIGHTS, LearnedTracker  # noqa: E402
from tightfit.sim.tracking_models import TRAINING_PEGS, hexagon_profile, workcell_models  # noqa: E402

STATIC_WINDOW = 100  # the static_window option's columns: the hole's running mean, then of the last ~100
CANONICAL_TRACKERS = "learned,icp"  # the columns of the canonical tracker.json; the others are options' A/B columns
WEAK_SLIDE_RATIO = 0.02  # the weak_slide_ratio option's column (tried in the insertion trials at this value)
SEED_BASE = 9000  # held-out seeds: object placement and camera noise never used in training
# choice: carry sequences per object. With one, the pear's comparison hung on the ICP baseline's
# luck in that sequence (its free yaw 0.13 deg off on the carry seed, 26 deg in the in-hand one).
CARRY_SEEDS = 3


def carry_seed(i: int, k: int) -> int:
    """The seed of object i's k-th carry sequence: k = 0 is the one every run before 2026-12-24 had
    (SEED_BASE + i); the in-hand sequences take SEED_BASE + 100 + i."""
    return SEED_BASE + 200 * k + i


def _manifest(weights: pathlib.Path) -> dict | None:
    """The manifest beside a weights file (how it was made), if there is one."""
    path = pathlib.Path(weights).with_name("manifest.json")
    return json.loads(path.read_text()) if path.exists() else None


def _note_worst_init(worst: dict, errors: dict) -> None:
    """Keep in worst, per object, the largest initial-estimate errors seen so far."""
    for name, e in errors.items():
        w = worst.setdefault(name, {"trans_mm": 0.0, "rot_deg": 0.0, "success": True})
        w.update(trans_mm=max(w["trans_mm"], e["trans_mm"]), rot_deg=max(w["rot_deg"], e["rot_deg"]),
                 success=w["success"] and e["success"])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=20.0, help="seconds of simulated time per sequence")
    ap.add_argument("--pegs", default=",".join(TRAINING_PEGS))
    ap.add_argument("--carry-seeds", type=int, default=CARRY_SEEDS,
                    help="carry sequences per object (seeds 9000+i, 9200+i, ...); the figures are over all of them")
    ap.add_argument("--no-unseen", action="store_true")
    ap.add_argument("--no-in-hand", action="store_true", help="skip the in-hand turning sequences")
    ap.add_argument("--in-hand-duration", type=float, default=25.0,
                    help="seconds of the in-hand sequence (its turns end at about 23 s)")
    ap.add_argument("--iterations", type=int, default=2, help="network steps of the network-only variant")
    ap.add_argument("--depth-weights", type=pathlib.Path, default=DEPTH_WEIGHTS,
                    help="the depth-only network, run beside the default as learned_depth (the default's "
                         "translation step, then its rotation, then the polish) and learned_depth_network_only, "
                         "where the file exists")
    ap.add_argument("--trackers", default=CANONICAL_TRACKERS,
                    help=f"comma-separated columns (default: {CANONICAL_TRACKERS}, the canonical tracker.json's); "
                         "the option columns are A/B runs (written to runs/tracker/)")
    ap.add_argument("--name", default="",
                    help="results file name without .json, written to runs/tracker/ (default: tracker, the "
                         "canonical benchmarks/results/tracker.json, for a full run; tracker_partial when any "
                         "option leaves part of it out, so that a quick check never overwrites it)")
    args = ap.parse_args()
    trackers = {"learned": LearnedTracker, "learned_unsmoothed": LearnedTracker, "learned_smoothed": LearnedTracker,
                "learned_network_only": LearnedTracker, "icp": ICPTracker,
                "learned_static_mean": LearnedTracker, "icp_static_mean": ICPTracker,
                "learned_static_aligned": LearnedTracker, "icp_static_aligned": ICPTracker,
                "learned_resampled": LearnedTracker, "icp_pixel_aligned": ICPTracker,
                "learned_weak_slide": LearnedTracker, "polish": LearnedTracker}
    kwargs = {"learned": {}, "learned_unsmoothed": {"smooth_gain": 1.0}, "learned_smoothed": {"smooth_gain": DEFAULTS.round_smooth_gain},
              "learned_network_only": {"iterations": args.iterations, "icp_polish": False}, "icp": {},
              "learned_static_mean": {"static_window": STATIC_WINDOW}, "icp_static_mean": {"static_window": STATIC_WINDOW},
              "learned_static_aligned": {"pixel_aligned": False, "static_pixel_aligned": True},
              "icp_static_aligned": {"static_pixel_aligned": True},
              "learned_resampled": {"pixel_aligned": False}, "icp_pixel_aligned": {"pixel_aligned": True},
              "learned_weak_slide": {"weak_slide_ratio": WEAK_SLIDE_RATIO},
              "polish": {"network": False}}  # the network bypassed, every other mechanism kept (issue 54)
    if args.depth_weights.exists():
        trackers.update(learned_depth=LearnedTracker, learned_depth_network_only=LearnedTracker)
        kwargs.update(learned_depth={"rotation_weights": args.depth_weights},
                      learned_depth_network_only={"weights": args.depth_weights, "iterations": args.iterations,
                                                  "icp_polish": False})
    if args.trackers:
        wanted = [t for t in args.trackers.split(",") if t]
        unknown = sorted(set(wanted) - set(trackers))
        if unknown:
            ap.error(f"unknown tracker column(s) {', '.join(unknown)}; choose from {', '.join(trackers)}")
        trackers = {t: trackers[t] for t in wanted}
        kwargs = {t: kwargs[t] for t in wanted}
    if args.carry_seeds < 1:
        ap.error(f"--carry-seeds must be at least 1, got {args.carry_seeds}")
    partial = (args.trackers != CANONICAL_TRACKERS or args.no_unseen or args.no_in_hand or args.duration < 20.0
               or set(args.pegs.split(",")) != set(TRAINING_PEGS) or args.carry_seeds != CARRY_SEEDS)
    name = args.name or ("tracker_partial" if partial else "tracker")
    if name == "tracker" and partial:
        ap.error("a run with part of the benchmark left out cannot be the canonical tracker.json: drop --name tracker")
    out_dir = RESULTS if name == "tracker" else RUNS / "tracker"
    result = {"sensing": SENSING, "sequences": {}, "carry_by_seed": {}, "in_hand": {}, "init_pose": {},
              "init_pose_worst": {}, "rate_hz": {}, "per_sequence": {}}
    seconds = {t: 0.0 for t in trackers}
    frames = {t: 0 for t in trackers}
    t_all = time.time()
    jobs = [(p, p) for p in args.pegs.split(",") if p]
    unknown = [label for label, _ in jobs if label not in TRAINING_PEGS]
    if unknown:
        raise SystemExit(f"unknown peg(s) {', '.join(unknown)}: choose from {', '.join(TRAINING_PEGS)}")
    if not args.no_unseen:
        jobs.append(("hexagon", hexagon_profile()))
    # Each sequence's seed is fixed by its label, not by its place in this run's list, so that a
    # partial run (--pegs pear, --no-unseen) replays the full run's sequences.
    seed_index = {label: k for k, label in enumerate([*TRAINING_PEGS, "hexagon"])}
    for label, peg in jobs:
        i = seed_index[label]
        models = workcell_models(peg)
        if not args.no_in_hand:
            # The peg held over its hole and turned in the fingers (Alg. 2), once suddenly.
            t0 = time.time()
            rec, info = run_sequence(peg, trackers, seed=SEED_BASE + 100 + i, duration_s=args.in_hand_duration,
                                     tracker_kwargs=kwargs, motion="in_hand")
            peg_m = models[0]
            result["in_hand"][peg_m.name] = {t: sequence_metrics(rec, t, peg_m) for t in trackers}
            info["wall_seconds"] = round(time.time() - t0, 1)
            result["per_sequence"][f"{label}/in_hand"] = info
            _note_worst_init(result["init_pose_worst"], info["init_pose"])
            summary = {t: (v["trans_mean_mm"], v["rot_mean_deg"], v["yaw_mean_deg"], v["lost"])
                       for t, v in result["in_hand"][peg_m.name].items()}
            print(json.dumps({f"{label}/in_hand": summary}), flush=True)
        # The carry sequences: the peg's figures are over all their frames together (one
        # sequence's luck, e.g. an ICP yaw that happens to land right, decided a comparison).
        recs = []
        for k in range(args.carry_seeds):
            seed = carry_seed(i, k)
            t0 = time.time()
            rec, info = run_sequence(peg, trackers, seed=seed, duration_s=args.duration, tracker_kwargs=kwargs)
            recs.append(rec)
            for t in trackers:
                seconds[t] += rec.seconds[t]
                frames[t] += rec.frames[t]
            info["seed"] = seed
            info["wall_seconds"] = round(time.time() - t0, 1)
            info["rate_hz"] = {t: round(rec.frames[t] / max(rec.seconds[t], 1e-9), 1) for t in trackers}
            result["per_sequence"][label if k == 0 else f"{label}/seed{seed}"] = info
            one = {m.name: {t: sequence_metrics(rec, t, m) for t in trackers} for m in models}
            result["carry_by_seed"].setdefault(label, {})[str(seed)] = one
            _note_worst_init(result["init_pose_worst"], info["init_pose"])
            if k == 0 and label != "hexagon":
                result["init_pose"].update(info["init_pose"])
            print(json.dumps({f"{label}/seed{seed}": {n: {t: (v[t]["trans_mean_mm"], v[t]["rot_mean_deg"], v[t]["adds_auc"],
                                                               v[t]["lost"]) for t in trackers} for n, v in one.items()},
                              "info": info}), flush=True)
        joined = Recording.joined(recs)
        per = {m.name: {t: sequence_metrics(joined, t, m) for t in trackers} for m in models}
        if label == "hexagon":
            result["unseen"] = {"name": "hexagon", "note": "regular hexagon, 40 mm across flats: not in training",
                                **{t: per["hexagon"][t] for t in trackers},
                                "hole": {t: per["hexagon_hole"][t] for t in trackers},
                                "init_pose": result["per_sequence"]["hexagon"]["init_pose"]}
        else:
            result["sequences"].update(per)
        print(json.dumps({label: {k: {t: (v[t]["trans_mean_mm"], v[t]["rot_mean_deg"], v[t]["adds_auc"], v[t]["lost"])
                                       for t in trackers} for k, v in per.items()}}), flush=True)
    result["rate_hz"] = {f"{t}_peg_and_hole": round(frames[t] / max(seconds[t], 1e-9), 1) for t in trackers}
    result["settings"] = {
        "duration_s": args.duration, "in_hand_duration_s": args.in_hand_duration, "frame_rate_hz": 30.0,
        "network_only_iterations": args.iterations,
        "shortened": args.duration < 20.0,
        "partial": partial,
        "rotation_error": "modulo the shape's rotational symmetry (circles: tilt of z only)",
        "auc": ("ADD and ADD-S AUC over thresholds 0-10 cm, percent, integrated exactly (mean of 1 - d / 10 cm); both"
                " average over 500 surface samples at the estimate, ADD-S to the true surface (the tangent plane of"
                " the nearest of 100k samples of it); before 2026-12-17 on 0.1 mm threshold steps and to the nearest"
                " sample alone, which put a floor of ~0.2 mm (AUC ~99.75-99.85) under every error"),
        "lost": "1 if the tracker declared the object lost in the sequence (lost_frames: how many frames)",
        "rate": "frames / wall time inside tracker.update (crops, renders, network or ICP), both objects; "
                "the trackers run one after the other in one process on the 2-core machine",
        "start": "both trackers start from the initial pose estimate at t=0 (object on the table)",
        "carry_seeds": {"per_object": args.carry_seeds,
                        "seeds": f"{SEED_BASE} + 200 k + i for object i ({', '.join([*TRAINING_PEGS, 'hexagon'])}), "
                                 f"k = 0 .. {args.carry_seeds - 1}",
                        "figures": "sequences and unseen: over the frames of all of an object's carry sequences "
                                   "together; carry_by_seed: each alone (the first seed's is the one sequence "
                                   "per object of the runs before 2026-12-24); init_pose: the first seed's; "
                                   "init_pose_worst: the largest errors over all sequences, in_hand ones too"},
        "in_hand": "the peg only (its hole is static): grasped, lifted over the hole and turned in the fingers "
                   "about palm y (0.07 rad of tendon pattern over 1.5 s) and palm x (0.06 over 1 s), each out and "
                   "back, then suddenly (0.07 in 0.15 s); yaw_*: the turn about the peg's own axis alone",
        "trackers": {"learned": "the default LearnedTracker: one network step, then a gated point-to-plane ICP "
                                "polish (kept only if the depth agrees better at 2 mm and the pose moved under "
                                "8 mm / 6 deg since the previous frame), its model rendered on the camera's own "
                                "pixel grid (pixel_aligned); on a round peg and the pear a noise-sized move "
                                f"from the prediction (under 0.4 mm / 0.4 deg) is taken {DEFAULTS.round_smooth_gain} of the way "
                                "(smoothing); the pear's weakly seen own turn is held at the prediction but for "
                                f"{DEFAULTS.weak_turn_gain} of ICP's turn each frame, within "
                                f"{np.degrees(DEFAULTS.weak_turn_room_rad):.0f} deg (weak_turn_gain)",
                     "learned_unsmoothed": "as learned, with smooth_gain=1.0: no smoothing on any peg",
                     "learned_smoothed": f"as learned, with smooth_gain={DEFAULTS.round_smooth_gain}: every peg smoothed, not only "
                                         "the round ones",
                     "learned_network_only": f"the network alone, {args.iterations} refinement steps",
                     "learned_depth": "as learned, with a rotation step of the depth-only network (--depth-weights, "
                                      "re-rendered at the pose after the translation step) before the polish",
                     "learned_depth_network_only": f"the depth-only network alone, {args.iterations} refinement steps",
                     "icp": "depth-only point-to-plane ICP baseline (point-to-point fallback when it diverges)",
                     "learned_static_mean": f"as learned, with static_window={STATIC_WINDOW}: the static hole's pose is "
                                            "the running mean of its refinements, then of about the last "
                                            f"{STATIC_WINDOW} refinements (an option, off by default)",
                     "icp_static_mean": f"as icp, with static_window={STATIC_WINDOW}",
                     "learned_static_aligned": "as learned, with pixel_aligned=False and static_pixel_aligned=True: "
                                               "the static hole's polish renders on the camera's own pixel grid, the "
                                               "peg's resampled (an option)",
                     "icp_static_aligned": "as icp, with static_pixel_aligned=True",
                     "learned_resampled": "as learned, with pixel_aligned=False: the polish renders every model "
                                          "resampled to 96 px instead of on the camera's own pixel grid (the default "
                                          "before 2026-12-25)",
                     "icp_pixel_aligned": "as icp, with pixel_aligned=True",
                     "learned_weak_slide": f"as learned, with weak_slide_ratio={WEAK_SLIDE_RATIO}: a held peg's "
                                           "poorly seen slides pulled toward the carried prediction (an option, off)"},
        "priors": "the hole is declared static (refined at 6 Hz, each refinement moves its pose 15 % of the way); once the fingers close "
                  "the peg is marked carried by the hand (the flange from the encoders through the arm's nominal "
                  "model), as the controller marks it in a trial; "
                  "poorly constrained ICP directions stay at the prediction; each object's ICP leaves out "
                  "the points the other object's model explains",
        "weights_manifest": _manifest(DEFAULT_WEIGHTS),
        "depth_weights_manifest": _manifest(args.depth_weights),
    }
    result["wall_seconds"] = round(time.time() - t_all, 1)
    path = write_result(name, result, out_dir)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
