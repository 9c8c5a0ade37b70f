"""One insertion trial: build the workcell for (task, seed), run Algorithm 1, judge from ground truth.

A trial never crashes the process: every failure (timeout, drop, simulation error, unreachable
hole, lost track) ends it with a reason.
"""
from __future__ import annotations

import dataclasses
import time
import traceback
from dataclasses import dataclass

import numpy as np

from tightfit.control.insert import PegModel, insert
from tightfit.control.servo import EventLog
from tightfit.errors import ConfigError, Outcome, TrialFailure
from tightfit.geometry.profiles import Profile
from tightfit.sim.objects import HOLE_DEPTH_M, PEG_HEIGHT_M
from tightfit.sim.workcell import Workcell, WorkcellConfig
from tightfit.tasks.insertion import InsertionConfig, default_config

SEATED_TOL_M = 1e-3
UPRIGHT_TOL_RAD = np.radians(2.0)
PROGRESS_PERIOD_S = 0.5  # how often run_trial's progress callback is called (simulated s)


class TrialTimeout(TrialFailure):
    outcome, with_message = Outcome.TIMEOUT, False


@dataclass
class TrialResult:
    task: str
    seed: int
    tracker: str
    success: bool
    outcome: Outcome
    detail: str  # what the failure said ("" for a success)
    planning_s: float
    total_s: float  # simulated task time
    wall_s: float
    hand_actions: int
    depth_mm: float  # how far the peg's bottom is below the rim at the end
    tilt_deg: float
    phases: list
    overrides: dict = dataclasses.field(default_factory=dict)  # the config overrides it ran with
    sensing: str = "ideal"  # WorkcellConfig.sensing
    camera: str = "default"  # WorkcellConfig.camera

    @property
    def reason(self) -> str:
        """The outcome and its detail as one line ("tracker_lost: ...")."""
        return f"{self.outcome.value}: {self.detail}" if self.detail else self.outcome.value

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["outcome"] = self.outcome.value
        d["reason"] = self.reason
        return d


# polish: the learned tracker with its network bypassed, every other mechanism kept (issue 54's
# fair baseline: the network's own contribution is learned minus polish)
TRACKERS = ("learned", "polish", "icp", "oracle", "noise5", "noise10")


class InitialPoseFailed(TrialFailure):
    outcome = Outcome.INIT_FAILED


def make_tracker(kind: str, wc: Workcell):
    """A tracker on the workcell camera and clock, started from the single-shot initial pose
    estimate of the objects on the table (the oracle starts from ground truth)."""
    if kind not in TRACKERS:
        raise ConfigError(f"unknown tracker {kind!r}; choose from {', '.join(TRACKERS)}")
    from tightfit.sim.oracle_tracker import OracleTracker

    if kind == "oracle":
        return OracleTracker(wc)
    if kind in ("noise5", "noise10"):  # the paper's ablation: uniform pose noise on the tracker
        from tightfit.perception.noise import NoisyTracker

        return NoisyTracker.level(OracleTracker(wc), kind, seed=wc.config.seed)
    from tightfit.perception.icp import ICPTracker
    from tightfit.perception.init_pose import InitialPoseEstimator
    from tightfit.perception.learned import LearnedTracker
    from tightfit.sim.tracking_models import workcell_models

    models = list(workcell_models(wc.config.peg_profile))
    cam = wc.robot.camera
    est = InitialPoseEstimator(models).estimate(cam.latest_frame(), cam.intrinsics, cam.T_world_cam)
    missing = [n for n, r in est.items() if not r.success]
    if missing or len(est) < len(models):
        raise InitialPoseFailed(f"initial pose estimation found no fit for {missing or 'some objects'}")
    # The hole is fixed to the table (a compliant mount moves it by millimetres at most).
    static = (wc.hole_name,) if wc.config.hole_mount == "rigid" else ()
    if kind in ("learned", "polish"):  # network + ICP polish, or the polish alone
        tracker = LearnedTracker(cam, wc.robot.clock, models, static=static, network=kind == "learned")
    else:
        tracker = ICPTracker(cam, wc.robot.clock, models, static=static)
    tracker.initialize({n: r.T_world_obj for n, r in est.items()})
    return tracker


def track_every_frame(wc: Workcell, tracker) -> None:
    """Let the tracker see every camera frame as it comes, as a real one runs in its own 30 Hz
    loop beside the controller. Without this it sees only the frames at which the controller
    asks for poses, and a blocking 2 s lift reaches it as one 10 cm jump."""
    update = getattr(tracker, "update", None)
    if update is not None:
        # Polled every few physics steps; update() does work only when a new frame has ticked.
        wc.add_observer(lambda _wc: update(), 0.25 / wc.robot.camera.frame_rate_hz)


def run_trial(task: str = "large_circle", seed: int = 0, tracker: str = "learned", profile: Profile | None = None,
              clearance_m: float = 0.25e-3, config: InsertionConfig | None = None, video=None,
              workcell_overrides: dict | None = None, tracker_factory=None, trace=None,
              overrides: dict | None = None, progress=None, sensing: str = "ideal",
              camera: str = "default") -> TrialResult:
    """Run one trial. config: the controller's settings (default: default_config(task));
    overrides: {"section.field": value} applied on top, and recorded in the result.
    workcell_overrides: extra WorkcellConfig fields (e.g. a fixed hole_pose);
    tracker_factory(wc) replaces the named tracker (tests use it for scripted failures).
    trace: a .csv path: write the trial's trace there, every 0.1 s of sim time, and its plot
    beside it (experiments/trace.py; a noise wrapper's trace shows the pose under the noise).
    progress(phase, sim_s): called every PROGRESS_PERIOD_S of simulated time (a status line).
    sensing: "ideal" or "realistic" (WorkcellConfig.sensing: a D415's depth errors, an imperfect calibration);
    camera: where the camera is (WorkcellConfig.camera, a CAMERA_PLACEMENTS name)."""
    t_wall = time.perf_counter()
    if trace is not None:
        from tightfit.experiments.trace import check_trace_path

        check_trace_path(trace)  # before the trial, not after minutes of it
    if tracker_factory is None and tracker not in TRACKERS:
        raise ConfigError(f"unknown tracker {tracker!r}; choose from {', '.join(TRACKERS)}")
    cfg = (config or default_config(task, user_outline=profile is not None)).with_overrides(overrides)
    wc = Workcell(WorkcellConfig(peg=task, profile=profile, seed=seed, clearance_m=clearance_m,
                                 **{"sensing": sensing, "camera": camera, **(workcell_overrides or {})}))
    gt = wc.ground_truth()

    def watchdog(w: Workcell) -> None:
        if w.clock.now() > cfg.timeout_s:
            raise TrialTimeout(f"no insertion within {cfg.timeout_s:.0f} s")

    wc.add_observer(watchdog, 0.5)
    try:
        trk = tracker_factory(wc) if tracker_factory else make_tracker(tracker, wc)
    except InitialPoseFailed as err:
        wc.close()
        return TrialResult(task=wc.peg_name, seed=seed, tracker=tracker, success=False, outcome=err.outcome,
                           detail=str(err), planning_s=0.0, total_s=0.0,
                           wall_s=round(time.perf_counter() - t_wall, 2), hand_actions=0, depth_mm=0.0,
                           tilt_deg=0.0, phases=[], overrides=dict(overrides or {}), sensing=wc.config.sensing,
                           camera=wc.config.camera)
    track_every_frame(wc, trk)
    writer = None
    if video is not None:
        from tightfit.experiments.render import attach_video

        writer = attach_video(wc, video, tracker=trk)
    peg = PegModel(profile=wc.config.peg_profile, height_m=PEG_HEIGHT_M, hole_depth_m=HOLE_DEPTH_M,
                   hole_clearance_m=clearance_m, peg_name=wc.peg_name, hole_name=wc.hole_name)
    log = EventLog()  # the log keeps what was done when a failure ends the trial
    recorder = None
    if trace is not None:
        from tightfit.experiments.trace import TRACE_PERIOD_S, TraceRecorder

        recorder = TraceRecorder(wc, trk, log)
        wc.add_observer(recorder, TRACE_PERIOD_S)
    if progress is not None:
        wc.add_observer(lambda w: progress(log.phases[-1][0] if log.phases else "start", w.clock.now()),
                        PROGRESS_PERIOD_S)
    detail = ""
    try:
        out = insert(wc.robot.arm, wc.robot.hand, wc.robot.clock, trk, peg, cfg, log=log)
        outcome = out.outcome
    except TrialFailure as err:
        outcome, detail = err.outcome, (str(err) if err.with_message else "")
    except Exception as err:  # a bug must not lose a sweep: record it
        outcome, detail = Outcome.ERROR, f"{type(err).__name__}: {err}"
        traceback.print_exc()
    planning_s = log.planning_s  # kept by the log when a failure ends the trial too
    T_hp = gt.T_hole_peg()
    depth_m = gt.insertion_depth_m()
    tilt = gt.peg_tilt_rad()
    success = bool(T_hp[2, 3] <= SEATED_TOL_M and tilt <= UPRIGHT_TOL_RAD
                   and np.hypot(T_hp[0, 3], T_hp[1, 3]) < 2e-3)
    if not success and outcome is Outcome.SEATED:
        outcome = Outcome.NOT_SEATED
    in_hand = any(c[1].startswith("hand/") for c in gt.contacts_of(wc.peg_name))
    if not success and not in_hand and depth_m < 0.005 and outcome in (
            Outcome.SPIRAL_TIMEOUT, Outcome.LOST_IN_HOLE, Outcome.NOT_SEATED, Outcome.TIMEOUT):
        outcome, detail = Outcome.DROP, ""
    if success:
        outcome, detail = Outcome.SUCCESS, ""
    if writer is not None:
        writer.close()
    if recorder is not None:
        from tightfit.experiments.trace import write_trace

        recorder()  # the final state
        write_trace(recorder.rows, trace)
    result = TrialResult(task=wc.peg_name, seed=seed, tracker=tracker, success=success, outcome=outcome,
                         detail=detail, planning_s=round(planning_s, 4), total_s=round(wc.clock.now(), 2),
                         wall_s=round(time.perf_counter() - t_wall, 2), hand_actions=log.hand_actions,
                         depth_mm=round(depth_m * 1e3, 2), tilt_deg=round(float(np.degrees(tilt)), 2),
                         phases=log.phases, overrides=dict(overrides or {}), sensing=wc.config.sensing,
                         camera=wc.config.camera)
    wc.close()
    return result
