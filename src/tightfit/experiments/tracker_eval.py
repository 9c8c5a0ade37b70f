"""Held-out tracking sequences in the workcell and the tracker metrics.

A sequence: the peg stands on the table, its hole too; at t=0 the initial pose estimate starts
the trackers; the scripted hand then grasps the peg (fingers close over it), lifts it, carries
it over the hole, tilts and lowers it as for an insertion, circles and lifts again. The hole
stays put. The "in_hand" sequence instead holds the lifted peg above its hole and turns it in
the fingers, as Algorithm 2 does: slowly about each palm axis and back, then a sudden turn of
the kind a peg makes when it snaps free of a jam. Every camera frame (30 Hz of simulated time)
each tracker under test updates, and the ground truth is recorded next to its estimates.
Once the fingers close, each tracker is told the peg is carried by the hand (the flange pose
from the encoders through the arm's nominal model), as the controller tells it in a trial.
Ground truth is read here only to score.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from tightfit.geometry.profiles import Profile
from tightfit.perception.init_pose import InitialPoseEstimator
from tightfit.perception.models import ObjectModel
from tightfit.perception.se3 import pose_error, so3_exp, yaw_error_rad
from tightfit.perception.tracker import Tracker
from tightfit.robot import openhand
from tightfit.sim.scripted import scripted_grasp
from tightfit.sim.tracking_models import workcell_models
from tightfit.sim.workcell import Workcell, WorkcellConfig


@dataclass
class Recording:
    """Per-frame ground truth and estimates of one sequence."""

    times_s: list[float] = field(default_factory=list)
    truth: dict[str, list[np.ndarray]] = field(default_factory=dict)
    est: dict[str, dict[str, list[np.ndarray]]] = field(default_factory=dict)  # tracker -> obj -> poses
    lost: dict[str, dict[str, list[bool]]] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)  # tracker -> wall time in updates
    frames: dict[str, int] = field(default_factory=dict)

    @staticmethod
    def joined(recordings: list[Recording]) -> Recording:
        """Several sequences' recordings (the same trackers and objects) end to end, so that the
        metrics average over all their frames."""
        first = recordings[0]
        if any(set(r.est) != set(first.est) or set(r.truth) != set(first.truth) for r in recordings):
            raise ValueError("recordings to join must hold the same trackers and objects")
        return Recording(times_s=[t for r in recordings for t in r.times_s],
                         truth={n: [T for r in recordings for T in r.truth[n]] for n in first.truth},
                         est={k: {n: [T for r in recordings for T in r.est[k][n]] for n in first.truth}
                              for k in first.est},
                         lost={k: {n: [x for r in recordings for x in r.lost[k][n]] for n in first.truth}
                               for k in first.est},
                         seconds={k: sum(r.seconds.get(k, 0.0) for r in recordings) for k in first.est},
                         frames={k: sum(r.frames.get(k, 0) for r in recordings) for k in first.est})


def init_errors(est: dict, truth: dict, models: dict[str, ObjectModel]) -> dict[str, dict]:
    out = {}
    for name, r in est.items():
        m = models[name]
        t, rot = pose_error(r.T_world_obj, truth[name], list(m.symmetries), m.axis_symmetric)
        out[name] = {"trans_mm": round(t * 1e3, 3), "rot_deg": round(float(np.degrees(rot)), 3),
                     "fitness": round(r.fitness, 3), "success": bool(r.success)}
    return out


SEQUENCES = ("carry", "in_hand")


def run_sequence(peg: str | Profile, trackers: dict[str, type], seed: int, duration_s: float = 20.0,
                 tracker_kwargs: dict | None = None, motion: str = "carry") -> tuple[Recording, dict]:
    """Run one held-out sequence with each tracker class (given the same initial estimate).
    Each is told that the hole is static, as in the insertion trials. motion: one of SEQUENCES."""
    if motion not in SEQUENCES:
        raise ValueError(f"unknown sequence motion {motion!r}; choose from {', '.join(SEQUENCES)}")
    profile = peg if isinstance(peg, Profile) else None
    cfg = WorkcellConfig(peg=peg if isinstance(peg, str) else "large_circle", profile=profile, seed=seed)
    wc = Workcell(cfg)
    peg_m, hole_m = workcell_models(cfg.peg_profile)
    models = {peg_m.name: peg_m, hole_m.name: hole_m}
    cam, clock = wc.robot.camera, wc.robot.clock
    gt = wc.ground_truth()
    t0 = time.perf_counter()
    est = InitialPoseEstimator([peg_m, hole_m]).estimate(cam.latest_frame(), cam.intrinsics, cam.T_world_cam)
    init_s = time.perf_counter() - t0
    truth0 = {peg_m.name: gt.T_world_peg(), hole_m.name: gt.T_world_hole()}
    info = {"init_pose": init_errors(est, truth0, models), "init_seconds": round(init_s, 2)}
    start = {n: r.T_world_obj for n, r in est.items()}
    inst: dict[str, Tracker] = {}
    for tname, cls in trackers.items():
        tr = cls(cam, clock, [peg_m, hole_m], static=(hole_m.name,), **(tracker_kwargs or {}).get(tname, {}))
        tr.initialize(start)
        inst[tname] = tr
    rec = Recording(truth={n: [] for n in models}, est={t: {n: [] for n in models} for t in inst},
                    lost={t: {n: [] for n in models} for t in inst}, seconds={t: 0.0 for t in inst},
                    frames={t: 0 for t in inst})
    last_tick = [-1]

    def observe(_wc):
        frame = cam.latest_frame()
        tick = int(round(frame.time_s * cam.frame_rate_hz))
        if tick == last_tick[0] or clock.now() > duration_s:
            return
        last_tick[0] = tick
        rec.times_s.append(frame.time_s)
        rec.truth[peg_m.name].append(gt.T_world_peg())
        rec.truth[hole_m.name].append(gt.T_world_hole())
        for tname, tr in inst.items():
            a = time.perf_counter()
            tr.update()
            rec.seconds[tname] += time.perf_counter() - a
            rec.frames[tname] += 1
            for n, p in tr.get_poses().items():
                rec.est[tname][n].append(p.T_world_obj)
                rec.lost[tname][n].append(p.lost)

    def grasped(flange_fk) -> None:
        # As the controller does from its grasp on: the peg now moves with the hand, whose pose
        # the encoders give through the arm's nominal model.
        for tr in inst.values():
            tr.carry(peg_m.name, flange_fk)

    wc.add_observer(observe, wc.model.opt.timestep)
    observe(wc)
    (_carry_motion if motion == "carry" else _in_hand_motion)(wc, duration_s, grasped)
    info["frames"] = len(rec.times_s)
    info["sim_seconds"] = round(clock.now(), 2)
    wc.close()
    return rec, info


def _grasp(wc: Workcell, grasped: Callable) -> tuple:
    mover, at, R = scripted_grasp(wc)
    grasped(lambda: mover.kin.fk(wc.arm.joint_positions()))
    return mover, at, R


def _carry_motion(wc: Workcell, duration_s: float, grasped: Callable) -> None:
    """Grasp, lift, carry over the hole, tilt and lower, circle, lift; then wait to duration_s.
    grasped(flange_fk) is called once the fingers have closed."""
    clock = wc.robot.clock
    mover, at, R = _grasp(wc, grasped)
    gt = wc.ground_truth()
    peg_at_grasp = gt.T_world_peg()[:3, 3]
    off = at - peg_at_grasp  # flange relative to the peg's base, world axes
    hole = gt.T_world_hole()[:3, 3]
    steps = [
        (at + [0, 0, 0.12], R, 2.0),
        (hole + off + [0, 0, 0.06], R, 2.5),
        (hole + off + [0, 0, 0.035], so3_exp([np.radians(10), 0, 0]) @ R, 1.5),
        (hole + off + [0.01, 0.0, 0.03], so3_exp([np.radians(10), np.radians(5), 0]) @ R, 1.0),
        (hole + off + [0.0, 0.01, 0.03], so3_exp([0, np.radians(8), 0]) @ R, 1.0),
        (hole + off + [0, 0, 0.08], R, 1.5),
    ]
    for p, Rg, d in steps:
        if clock.now() >= duration_s:
            return
        mover.move_to(p, Rg, duration_s=d, n=4)
    if clock.now() < duration_s:
        clock.sleep(duration_s - clock.now())


def _in_hand_motion(wc: Workcell, duration_s: float, grasped: Callable) -> None:
    """Grasp, lift over the hole, then turn the peg in the fingers (palm y, palm x, each out and
    back over 1-1.5 s, as the rotation servo does) and once suddenly (0.15 s); wait to duration_s.
    The grasp closes at about 10 s and the turns run from about 15 s to 23 s."""
    clock = wc.robot.clock
    mover, at, R = _grasp(wc, grasped)
    gt = wc.ground_truth()
    off = at - gt.T_world_peg()[:3, 3]
    mover.move_to(at + [0, 0, 0.12], R, duration_s=2.0, n=4)
    mover.move_to(gt.T_world_hole()[:3, 3] + off + [0, 0, 0.06], R, duration_s=2.0, n=4)
    base = wc.hand.commanded()
    turns = [("y", 0.07, 1.5), ("y", 0.0, 1.5), ("x", 0.06, 1.0), ("x", 0.0, 1.0),
             ("y", -0.07, 0.15), ("y", -0.07, 1.0), ("y", 0.0, 1.0)]
    for axis, amount, d in turns:
        if clock.now() >= duration_s:
            return
        wc.hand.set_actuators(openhand.rotation_command(base, axis, amount), d)
    if clock.now() < duration_s:
        clock.sleep(duration_s - clock.now())


# --- metrics -----------------------------------------------------------------------------------
def _auc(dist_m: np.ndarray, max_m: float = 0.1) -> float:
    """Area under the accuracy-threshold curve on [0, max_m], in percent (YCB-Video style).

    Integrated exactly: the curve is the fraction of frames within each threshold, so its area is
    the mean of max(0, 1 - d / max_m). A grid of thresholds 0.1 mm apart scored every error under
    0.1 mm alike, and the trackers here are that close."""
    return float(np.mean(np.clip(1.0 - np.asarray(dist_m) / max_m, 0.0, 1.0)) * 100.0)


# Beyond this tangential offset from its nearest true-surface sample, a point's ADD-S distance is
# the Euclidean one (past an edge, or far off): twice the samples' spacing on a peg.
ADDS_PLANE_MAX_OFFSET_M = 0.001


def _distance_to_surface(points: np.ndarray, surface: cKDTree, normals: np.ndarray) -> np.ndarray:
    """Each point's distance to the surface sampled by surface (with the samples' normals): to the
    tangent plane of the nearest sample, which takes out the samples' spacing (~0.5 mm apart, the
    nearest of them alone is ~0.2 mm off a point right on the surface)."""
    d, i = surface.query(points)
    offset = points - surface.data[i]
    along = np.abs(np.einsum("ij,ij->i", offset, normals[i]))
    tangential = np.sqrt(np.maximum(d ** 2 - along ** 2, 0.0))
    return np.where(tangential < ADDS_PLANE_MAX_OFFSET_M, along, d)


def sequence_metrics(rec: Recording, tracker: str, model: ObjectModel, n_points: int = 500,
                     n_surface: int = 100_000) -> dict:
    """Errors of one tracker on one object over a recording.

    ADD and ADD-S average over n_points surface samples at the estimate. ADD-S takes each one's
    distance to the true surface, represented by n_surface samples (about 0.5 mm apart on a peg)
    and their tangent planes: against the same 500 samples, a round peg's turn about its own axis,
    which no view can see, cost a mean of ~2 mm (half their ~4 mm spacing)."""
    rng = np.random.default_rng(0)
    pts, _ = model.sample_surface(n_points, rng)
    surface_pts, surface_normals = model.sample_surface(n_surface, rng)
    surface = cKDTree(surface_pts)
    truth = rec.truth[model.name]
    est = rec.est[tracker][model.name]
    te, re, ye, add, adds = [], [], [], [], []
    for Te, Tt in zip(est, truth):
        t, r = pose_error(Te, Tt, list(model.symmetries), model.axis_symmetric)
        te.append(t)
        re.append(np.degrees(r))
        ye.append(0.0 if model.axis_symmetric else np.degrees(yaw_error_rad(Te, Tt, list(model.symmetries))))
        pe = pts @ Te[:3, :3].T + Te[:3, 3]
        pt = pts @ Tt[:3, :3].T + Tt[:3, 3]
        add.append(np.linalg.norm(pe - pt, axis=1).mean())
        # the estimate's points in the true object frame, against the true surface
        adds.append(_distance_to_surface((pe - Tt[:3, 3]) @ Tt[:3, :3], surface, surface_normals).mean())
    te, re = np.array(te) * 1e3, np.array(re)
    lost = np.array(rec.lost[tracker][model.name])
    return {"trans_mean_mm": round(float(te.mean()), 3), "trans_p95_mm": round(float(np.percentile(te, 95)), 3),
            "rot_mean_deg": round(float(re.mean()), 3), "rot_p95_deg": round(float(np.percentile(re, 95)), 3),
            # the turn about the object's own axis alone (None for a body of revolution)
            "yaw_mean_deg": None if model.axis_symmetric else round(float(np.mean(ye)), 3),
            "yaw_p95_deg": None if model.axis_symmetric else round(float(np.percentile(ye, 95)), 3),
            "add_auc": round(_auc(np.array(add)), 3), "adds_auc": round(_auc(np.array(adds)), 3),
            "lost": int(lost.any()), "lost_frames": int(lost.sum()), "frames": int(len(te))}
