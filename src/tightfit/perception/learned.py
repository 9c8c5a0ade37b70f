"""The learned tracker: se(3)-TrackNet-style refinement of each object's pose every frame.

Per frame and object: the crop window comes from the previous pose, the observed crop is cut
from the frame, the model is rendered at the previous pose in the same window and the network
predicts the relative motion; `iterations` > 1 re-renders the prior at the new pose and refines
again against the same observed crop. All objects go through the network as one batch.
Confidence is the depth agreement of the model rendered at the new pose with the frame; an
optional gated ICP polish is kept only where it improves that agreement (DESIGN.md).
"""
from __future__ import annotations

import pathlib
from collections import deque

import numpy as np
import torch
from numpy.typing import NDArray

from tightfit.perception.icp import TurnLeak, icp_step
from tightfit.perception.models import ObjectModel, PerceptionError
from tightfit.perception.network import MAX_ROT_RAD, MAX_TRANS_M, to_input
from tightfit.perception.render import PriorRenderer, crop_observed, crop_window_for
from tightfit.perception.se3 import apply_delta, delta_between
from tightfit.perception.synthetic import _rel
from tightfit.perception.tracker import Tracker, depth_agreement, occluded_fraction
from tightfit.robot.interfaces import Camera, Clock, RGBDFrame

DEFAULT_WEIGHTS = pathlib.Path(__file__).resolve().parents[3] / "weights" / "tracker" / "tracknet.pt"
# The depth-only network (network.TrackNet inputs="depth"), an option beside the default.
DEPTH_WEIGHTS = DEFAULT_WEIGHTS.parents[1] / "tracker_depth" / "tracknet.pt"
MIN_AGREEMENT = 0.3  # choice: below this fraction of confirmed model pixels the frame is "bad"
# The ICP polish renders each model pixel-aligned, at one render pixel per camera pixel (PIXEL_ALIGNED,
# the default since 2026-12-25), or resampled to ICP_RENDER_PX (pixel_aligned=False). Resampled, a
# silhouette aliases against the camera's pixels, and a direction only the silhouette fixes settled
# a fraction of a pixel off: rectangle seed 9's hole 0.33 mm on a noiseless view; aligned, 0.000
# (tests/test_perception.py). In the insertion loop, paired by seed: worse on the benchmark's seeds
# 0-11, which the controller was tuned on with the resampled polish (54/60 against 57/60), better on
# fresh seeds 12-17 (28/28 against 25/28), level over all 88 (README, Insertion status).
PIXEL_ALIGNED = True
ICP_RENDER_PX = 96
POLISH_TOL_M = 0.002  # choice: the tight tolerance the ICP gate compares depth agreement at
# choice: the network's answer is kept over ICP's only if the depth agrees with it better by this
# much (tracker benchmark, carried small circle: 0.94 mm with no margin, 0.56 with 0.05; the
# triangle, whose gross ICP failures the gate is there for, 1.11 -> 1.30 mm, 1.81 with no gate).
POLISH_START_MARGIN = 0.05
# choice: an ICP pose that moved more than this since the previous frame (1/30 s) is the gross
# failure the gate is there for (seen when the fingers close over a peg: ICP turned it by
# ~100 deg in one frame); the carried peg moves under ~3 mm and ~1 deg a frame.
POLISH_MAX_STEP_M = 0.008
POLISH_MAX_STEP_RAD = float(np.radians(6.0))
# choice: a peg's turn about its own axis stays at the prediction (the hand's motion, or for a
# peg on the table its last pose) where the view constrains it less than this (see icp_step;
# measured in hand from the workcell camera: pear 0.01-0.04, rectangle 0.06-0.12, triangle 0.09;
# round pegs ~0). Held on the table too: there ICP walked the pear's yaw 4-13 deg off in the
# seconds before the grasp, which then carried the error into the hand (tracker benchmark,
# in-hand pear, first 12 s: 4.8 -> 1.5 deg mean; the start's error, 0.4 deg on the carry seed,
# is kept instead of ICP's 0.15).
HOLD_WEAK_TURN = 0.05
# ...but only for an outline whose sides fix that turn poorly at best (ObjectModel.
# own_turn_observability: pear 0.11, hexagon 0.17, rectangle 0.29, triangle 0.40, circles ~0).
# A rectangle held by its long faces shows little of them, and its view fell to 0.036-0.041 in the
# hand: its yaw was held there while the rim turned it 10 deg in the fingers, unseen, and the
# spiral timed out (traced, learned rectangle seed 6). The hexagon's sides fix it well enough
# in the hand: held, its in-hand yaw was 0.64 deg off against ICP's 0.16; not held, 0.16 (tracker
# benchmark, hexagon alone, one machine; ADD-S 99.928 -> 99.956, ICP 99.953). Of the outlines whose
# sides fix the turn at all, only the pear is held; the circles' (~0.002) is held too, which changes
# nothing seen, but own_turn_scan_applies then holds for them and the controller rescans them.
HOLD_WEAK_TURN_OUTLINE_BELOW = 0.14
# The hold leaks (weak_turn_gain): WEAK_TURN_GAIN of ICP's turn about the held own axis is kept each
# frame, a low-pass of what ICP sees there, but no more than WEAK_TURN_ROOM_RAD in all either way
# since the object was (re)initialised or a rescan pinned its turn down. A carried pear's held turn
# follows the hand's motion through the arm's nominal model, and that model's own turn error walked
# it 0.1 -> 1.0 deg off over 10 s of carrying, while ICP's answer each frame was minus that error
# to within 0.1-0.3 deg (sd) (traced, tracker benchmark carry seed 9202; its view of that turn,
# icp._own_turn_view, 0.034). Only where the view fixes the turn at WEAK_TURN_VIEW_ABOVE or more:
# turned in the fingers (in-hand sequence, seed 9102) the view fell to 0.012-0.013, ICP's turn
# there scattered 2-7 deg (sd) frame to frame and pulled away from the truth, and leaking it took
# the held turn's mean error from 3.0 to 3.9 deg. The room bounds what a walking ICP (30 deg in a
# second, see icp_step) can take it to.
WEAK_TURN_GAIN = 0.05
WEAK_TURN_ROOM_RAD = float(np.radians(2.0))
WEAK_TURN_VIEW_ABOVE = 0.02
# Where the turn is held, a scan on request (rescan_own_turn, which the controller calls with the
# hand still) looks for it: each candidate turn about the own axis, its other directions refined by
# held-turn ICP, is scored by the mean depth residual (clipped at RESIDUAL_CLIP_M). Traced, learned
# pear seed 1: the grasp had turned it 2.0 deg unseen, the scan's best was 2 deg; over the hole 7.3
# deg, best 6 deg; where the view leaves a broad valley (7.4 deg, best 19, -20..-6 within 0.04 mm)
# the scan says nothing. It answers only for a clear dip (_clear_dip): the run of candidates within
# SCAN_NEAR_M of the best spans at most SCAN_SHARP_RAD, away from the scan's ends, and beats the
# held turn by SCAN_GAIN_M.
SCAN_SPAN_RAD = float(np.radians(20.0))
SCAN_STEP_RAD = float(np.radians(1.0))
SCAN_NEAR_M = 0.00003
SCAN_SHARP_RAD = float(np.radians(4.0))
SCAN_GAIN_M = 0.00002
# ...and the dip stands out of the curve's own roughness: the mean of the candidates 2-4 steps to
# either side lies SCAN_ROUGH_FACTOR times the median |second difference| of the curve within
# SCAN_ROUGH_WINDOW steps of it above it. Seen near the rim the per-candidate ICP jumps between
# basins and the curve is jagged (traced, learned pear seed 3: median 40-115 um, a one-candidate
# "dip" in it) where a clear view gives a smooth one (seed 1: 9-12 um). The roughness is the dip's
# own neighbourhood's: pear seed 11 before the spiral, 3.0 deg off, had a jagged half (a "dip" at
# -15 taken, 18 deg off after it) and a smooth half with the true dip; the whole curve's median hid it.
SCAN_ROUGH_FACTOR = 3.0
SCAN_ROUGH_WINDOW = 5
# A sharp dip within SCAN_NEAR_TURN_RAD of the held turn is taken without SCAN_GAIN_M: near its
# bottom the curve rises slowly (traced, learned pear seeds 2 and 4: held 1.3 deg off, the dip at
# 1 deg beat the held turn by 6-10 um), and a turn that near is what the fingers and the rim give
# a held pear unseen; a far one still needs the gain.
SCAN_NEAR_TURN_RAD = float(np.radians(3.0))
RESIDUAL_CLIP_M = 0.004
# A held peg that is not round, whose own turn the view does fix (so it is not held: the triangle,
# the rectangle), is scanned the same way on request where its depth agreement has stayed low: the
# mean of its last RESCAN_AGREEMENT_FRAMES carried frames under RESCAN_BELOW_AGREEMENT. A pose
# turned off the real one still agrees with most of its pixels, and ICP stays in that basin.
# Traced, learned triangle seed 4: the closing fingers turned the peg 17 deg in a frame, the
# bounded step leaves out such a turn about the own axis, and the tracker held it 12.6 deg off at
# 0.91-0.94 agreement (0.5 s means) until the end of its 120 s spiral on the rim. Not 0.97: held
# pegs that were right agreed at 0.95 after the lift (learned rectangle seed 9), and each scan
# there, though it found nothing, holds the hand still and changes the trial (insertion benchmark
# at ca24a4c: rectangle 9 then failed, rectangle 6 took 130.7 s instead of 39.4). A triangle in
# full view 16 deg off agrees at 0.88 (tests/test_tracker.py), 12 deg off at 0.96.
RESCAN_BELOW_AGREEMENT = 0.94
RESCAN_AGREEMENT_FRAMES = 15
# Smoothing (smooth_gain): a polished pose that moved less than SMOOTH_WITHIN_* from the frame's
# prediction is moved only that fraction of the way there. Within it the motion is mostly the depth
# noise (a small circle standing on the table: 0.056 mm per axis from frame to frame, 0.01 mm of
# bias); beyond it the tracker follows at once. Tracker benchmark at 2a17dcd, carried pegs, every
# peg smoothed: 0.047-0.072 mm / 0.04-0.42 deg against 0.053-0.094 / 0.06-0.43 off, ADD-S up by up
# to 0.009. By default only the near-round outlines are smoothed (round pegs, and those whose own
# turn is held: the pear): the servo loops close on the carried peg's pose, and smoothing every peg
# inserted 17 of the insertion benchmark's first 21 learned trials against 19 without (the
# rectangles failed), while the round pegs alone, all 24 seeds, inserted 24/24 as without, medians
# 56.6 / 50.8 s against 58.8 / 53.3 (README). The pear smoothed, with the leak of its held turn
# (weak_turn_gain), 16/16 on seeds 0-15, median 43.6 s, against the default's 15/16, 52.9 s on the
# same machine; the leak alone 14/16, 50.4 s (README, Insertion status).
SMOOTH_GAIN = 0.5
SMOOTH_WITHIN_M = 0.0004
SMOOTH_WITHIN_RAD = float(np.radians(0.4))


class LearnedTracker(Tracker):
    """Tracks several objects with one network for all (the rendered prior carries the object)."""

    # choice: a peg tracked in the hand agrees at 0.96-1.0 (dips to 0.88 for a few frames while
    # it turns in the fingers). Traced, learned triangle seed 1: a pose 20-40 mm off, behind the
    # real peg as it hung over the hole's mouth, agreed at 0.64-0.89 for 100 s, and the spiral's
    # upright servo tipped the peg over on it. Under 0.9 for 20 frames in a row (Tracker.
    # weak_lost_after_frames) it is lost 0.7 s after it went wrong. Not 10: a triangle going in,
    # 11 mm deep, read 5 mm off along its axis at 0.83-0.89 for 10 frames, and was pulled out
    # (learned seed 5; it inserts when left alone).
    weak_below = 0.9

    def __init__(self, camera: Camera, clock: Clock, models: list[ObjectModel],
                 weights: str | pathlib.Path | None = None, iterations: int = 1, threads: int = 1,
                 icp_polish: bool = True, network_rotation: bool | None = None,
                 static: tuple[str, ...] = (), rotation_weights: str | pathlib.Path | None = None,
                 smooth_gain: float | None = None, static_window: int | None = None,
                 pixel_aligned: bool = PIXEL_ALIGNED, weak_slide_ratio: float = 0.0,
                 static_pixel_aligned: bool = False, weak_turn_gain: float = WEAK_TURN_GAIN) -> None:
        """The default is the hybrid: one network step for the translation, then the gated ICP
        polish. The network alone (icp_polish=False; iterations=2 re-renders and refines once
        more) is 5-7 mm and 5-8 deg off on a carried peg (benchmarks/results/tracker.json), too
        coarse to insert. network_rotation (default: only without the polish) applies the
        network's rotation too: the shipped weights have not learned it (its output correlates
        0.02-0.05 with the true rotation), so with the polish it would only add noise for ICP to
        undo every frame. rotation_weights (e.g. DEPTH_WEIGHTS): after those steps a second
        network, re-rendered at the new pose, gives the rotation (its translation is not used).
        smooth_gain: None (default) smooths noise-sized moves of the round (axis-symmetric) objects
        and of those whose own turn is held (HOLD_WEAK_TURN_OUTLINE_BELOW: the pear) with
        SMOOTH_GAIN; a number in (0, 1] applies that gain to every non-static object (1: none).
        pixel_aligned (default PIXEL_ALIGNED): the polish of every object renders on the camera's own
        pixel grid; False resamples it to ICP_RENDER_PX. static_pixel_aligned (an option, off): with
        pixel_aligned=False, that of the static objects only.
        weak_slide_ratio (an option, 0: off): on a held peg that is not round, the slides the visible
        surface fixes poorly (under 10 % of the best one) are pulled toward the carried prediction, a
        prior of this weight beside ICP's measurement (icp._weak_slides_damped). At 0.02 the carried
        triangle's frame-to-frame jitter fell from 0.58 to 0.12 mm, but it cost insertions (README).
        weak_turn_gain (default WEAK_TURN_GAIN; 0: the held turn stays at the prediction): on an
        object that is not round whose own turn is held (the pear), keep this fraction of ICP's turn
        about that axis each frame where the view fixes it at WEAK_TURN_VIEW_ABOVE or more, within
        WEAK_TURN_ROOM_RAD in all."""
        if not 0.0 <= weak_turn_gain <= 1.0:
            raise ValueError(f"weak_turn_gain must be in [0, 1] (0: off), got {weak_turn_gain}")
        if weak_slide_ratio < 0:
            raise ValueError(f"weak_slide_ratio must be >= 0 (0: off), got {weak_slide_ratio}")
        if smooth_gain is not None and not 0.0 < smooth_gain <= 1.0:
            raise ValueError(f"smooth_gain must be None or in (0, 1] (1: no smoothing), got {smooth_gain}")
        network_rotation = (not icp_polish) if network_rotation is None else network_rotation
        if rotation_weights is not None and not pathlib.Path(rotation_weights).exists():
            raise PerceptionError(f"no rotation network weights at {rotation_weights}: see weights/tracker_depth")
        super().__init__(camera, clock, models, static, static_window)
        from tightfit.perception.train import load_network

        path = pathlib.Path(weights) if weights is not None else DEFAULT_WEIGHTS
        if not path.exists():
            raise PerceptionError(f"no tracker weights at {path}: train with `tightfit tracker train`")
        # One thread: batch-2 inference is ~3 ms on one core, while two OpenMP threads on a
        # busy 2-core machine spin against other work and took ~400 ms (measured).
        torch.set_num_threads(threads)
        self.net = load_network(path)
        self.rotation_net = None if rotation_weights is None else load_network(rotation_weights)
        self.last_own_turn_scan: tuple[NDArray, NDArray] | None = None  # (turns rad, residuals m)
        # Whether the last rescan_own_turn pinned the turn down: a clear dip taken, or a sharp one
        # within a step of the held turn (which then stands). A broad or jagged curve is not: the
        # view there hardly fixes the turn (the controller then looks from other wrist turns: insert's
        # _look_for_own_turn).
        self.last_own_turn_sure = False
        self.iterations = iterations
        self.icp_polish = icp_polish
        self.network_rotation = network_rotation
        self.polish_kept = 0
        self.turns_found = 0  # carried objects kept from a weak-evidence loss by _found_turned
        self.weak_slide_ratio = weak_slide_ratio
        self._hold_weak_turn = {m.name: HOLD_WEAK_TURN if m.name not in static
                                and m.own_turn_observability < HOLD_WEAK_TURN_OUTLINE_BELOW else 0.0
                                for m in models}
        self.smooth_gain = {m.name: (smooth_gain if smooth_gain is not None
                                     else SMOOTH_GAIN if m.axis_symmetric or self._hold_weak_turn[m.name] > 0
                                     else 1.0)
                            for m in models if m.name not in static}  # a static one's are averaged already
        self.renderer = PriorRenderer(models)
        self._icp_renderer = (PriorRenderer(models, crop_px=ICP_RENDER_PX, pixel_aligned=pixel_aligned)
                              if icp_polish else None)
        self._static_icp_renderer = (self._icp_renderer.aligned_for_static(static, static_pixel_aligned)
                                     if icp_polish else None)
        # The depth agreement of each held object's last frames (see RESCAN_BELOW_AGREEMENT).
        self._held_agreement = {m.name: deque(maxlen=RESCAN_AGREEMENT_FRAMES) for m in models}
        self.weak_turn_gain = weak_turn_gain
        self._turn_leaked = {m.name: 0.0 for m in models}  # rad, against WEAK_TURN_ROOM_RAD

    def _on_initialized(self, names: list[str]) -> None:
        for n in names:
            self._turn_leaked[n] = 0.0

    def _turn_leak(self, name: str) -> TurnLeak | None:
        """The leak of a held own turn for this frame's polish, or None (see weak_turn_gain)."""
        if self.weak_turn_gain <= 0 or self._hold_weak_turn[name] <= 0 or self.models[name].axis_symmetric:
            return None
        spent = self._turn_leaked[name]
        return TurnLeak(self.weak_turn_gain, -WEAK_TURN_ROOM_RAD - spent, WEAK_TURN_ROOM_RAD - spent,
                        view_above=WEAK_TURN_VIEW_ABOVE)

    def _track(self, frame: RGBDFrame, T_cam_prev: dict[str, NDArray]) -> dict:
        K = self.camera.intrinsics
        out, items = {}, []
        for name, T in T_cam_prev.items():
            m = self.models[name]
            try:
                win = crop_window_for(T, m, K)
            except ValueError:
                out[name] = (T, 0.0, False)
                continue
            if not (0 <= win.u < K.width and 0 <= win.v < K.height):
                out[name] = (T, 0.0, False)  # out of view: nothing to track it with
                continue
            o_rgb, o_d = crop_observed(frame.rgb, frame.depth_m, win)
            z0 = float((T[:3, :3] @ m.centre + T[:3, 3])[2])
            items.append([name, T, win, z0, o_rgb, o_d])
        if not items:
            return out
        obs = to_input(np.stack([it[4] for it in items]), np.stack([_rel(it[5], it[3]) for it in items]))
        steps = [(self.net, 1.0, float(self.network_rotation))] * self.iterations
        if self.rotation_net is not None:
            steps.append((self.rotation_net, 0.0, 1.0))
        for net, use_t, use_r in steps:
            rgbs, deps = [], []
            for it in items:
                p_rgb, p_d, _ = self.renderer.render(it[0], it[1], K, it[2])
                rgbs.append(p_rgb)
                deps.append(_rel(p_d, it[3]))
            with torch.inference_mode():
                pt, pr = net(to_input(np.stack(rgbs), np.stack(deps)), obs)
            pt, pr = pt.numpy() * MAX_TRANS_M * use_t, pr.numpy() * MAX_ROT_RAD * use_r
            for k, it in enumerate(items):
                it[1] = apply_delta(it[1], pt[k], pr[k], self.models[it[0]].centre)
        for it in items:
            name, T, win, _, _, o_d = it
            T_pred = T_cam_prev[name]
            if self.icp_polish:
                if _moved_too_far(T_pred, T, self.models[name]):
                    # A network jump no object makes in a frame (fingers closing beside it). Only
                    # beside the polish: the network alone must be free to catch up after lagging.
                    T = T_pred
                # Gate (DESIGN.md): ICP is precise when it converges and gross when it does not,
                # so keep its answer only if the depth agrees better at a tight tolerance. The
                # frame's prediction competes with the network's answer as ICP's start: the
                # network is millimetres off, a carried peg's prediction (the hand's motion) is
                # often closer, and an unchecked network step (a peg half inside its hole reads
                # as a shorter one) slid a peg 6 mm down its axis and lost it.
                others = [(n, T_o) for n, T_o in T_cam_prev.items() if n != name]
                leak = self._turn_leak(name)
                # Poorly constrained directions stay at the carried prediction only for a round
                # peg (its side under the palm does not fix its slide along its axis; without
                # this, large and small circle seed 0 failed). On a prism the frozen directions
                # included the tilt the fingers gave it, which the prediction does not know (a
                # triangle seen at 8 deg of 25; insertion triangle 1/12 with it, 7/12 without).
                T_icp, _, _ = icp_step(self._static_icp_renderer if name in self.static else self._icp_renderer,
                                       self.models[name], T, frame, K,
                                       tol_m=POLISH_TOL_M, others=others, keep_start=True,
                                       remap_degenerate=self.is_carried(name) and self.models[name].axis_symmetric,
                                       rivals=[] if T is T_pred else [T_pred],
                                       start_margin=POLISH_START_MARGIN,
                                       hold_weak_turn=self._hold_weak_turn[name],
                                       weak_slide_anchor=(T_pred if self.is_carried(name)
                                                          and not self.models[name].axis_symmetric else None),
                                       weak_slide_ratio=self.weak_slide_ratio, turn_leak=leak)
                # The bound is on the motion since the previous frame, not on the correction of
                # the network's answer: the network's own rotation noise must be undoable.
                if T_icp is not T and _moved_too_far(T_pred, T_icp, self.models[name]):
                    # Only a held peg is followed a bounded step (it snaps in the fingers); a free
                    # one jumps only when knocked, and stepping after such ICP answers on the table
                    # walked the tracked peg 14-35 mm off during a put-down (traced, small circle
                    # seeds 7 and 11: the re-grasp then knocked the peg over).
                    T_icp = (self._bounded_step(name, T_pred, T_icp, T, win, o_d)
                             if self.is_carried(name) else T)
                    if leak is not None:
                        leak.kept = 0.0  # the bounded step leaves out the own turn
                if T_icp is not T:
                    T = T_icp
                    self.polish_kept += 1
                    if leak is not None:
                        self._turn_leaked[name] += leak.kept
                if self.smooth_gain.get(name, 1.0) < 1.0:
                    T = _smoothed(T_pred, T, self.models[name], self.smooth_gain[name])
            _, d_new, _ = self.renderer.render(name, T, K, win)
            agree, _ = depth_agreement(d_new, o_d)
            ok = agree >= MIN_AGREEMENT
            if (name in self.static and self.static_hold_hidden is not None
                    and occluded_fraction(d_new, o_d) > self.static_hold_hidden):
                ok = False  # partly hidden: the static pose holds (see Tracker.static_hold_hidden)
            out[name] = (T, float(agree), ok)
            if self.is_carried(name):
                self._held_agreement[name].append(float(agree))
            else:
                self._held_agreement[name].clear()
        return out

    def own_turn_scan_applies(self, name: str) -> bool:
        """Whether rescan_own_turn can look at this object: tracked, and either its own turn is
        held (the pear) or it is a held peg that is not round and has agreed poorly with the
        depth for a while (see RESCAN_BELOW_AGREEMENT)."""
        s = self._state.get(name)
        if self._icp_renderer is None or s is None or s.lost:
            return False
        if self._hold_weak_turn.get(name, 0.0) > 0:
            return True
        recent = self._held_agreement.get(name, ())
        return (not self.models[name].axis_symmetric and self.is_carried(name)
                and len(recent) == RESCAN_AGREEMENT_FRAMES and float(np.mean(recent)) < RESCAN_BELOW_AGREEMENT)

    def rescan_own_turn(self, name: str) -> float:
        """Scan the held object's turn about its own axis on the newest frame (see SCAN_SPAN_RAD)
        and take the best turn where the depth shows a clear dip: the turn applied (rad; 0 where
        none). Call it with the object still: the scan is one frame's."""
        self.last_own_turn_sure = False
        if not self.own_turn_scan_applies(name):
            return 0.0
        m, K, s = self.models[name], self.camera.intrinsics, self._state[name]
        frame = self._latest_frame()
        others = [(n, o.T_cam_obj) for n, o in self._state.items() if n != name]
        turns = np.arange(-SCAN_SPAN_RAD, SCAN_SPAN_RAD + 1e-9, SCAN_STEP_RAD)

        def turned_and_refined(T: NDArray, angle_rad: float) -> NDArray:
            T = _turned(T, m, angle_rad)
            for _ in range(2):  # the other directions follow the candidate turn (held: ratio 1.0)
                T, _, _ = icp_step(self._icp_renderer, m, T, frame, K, tol_m=POLISH_TOL_M, others=others,
                                   hold_weak_turn=1.0)
            return T

        poses, residuals = [], []
        for a in turns:
            T = turned_and_refined(s.T_cam_obj, float(a))
            _, d, win = self._icp_renderer.render(name, T, K)
            _, d_obs = crop_observed(frame.rgb, frame.depth_m, win, n=d.shape[0])
            poses.append(T)
            residuals.append(depth_residual(d, d_obs))
        r = np.asarray(residuals)
        self.last_own_turn_scan = (turns, r)  # kept for diagnosis: the residual over the scan
        k = _clear_dip(turns, r)
        best, held = int(np.argmin(r)), len(r) // 2
        self.last_own_turn_sure = k is not None or (abs(best - held) <= 1 and bool(np.isfinite(r[best]))
                                                    and _sharp_dip(turns, r, best))
        if self.last_own_turn_sure:
            self._turn_leaked[name] = 0.0  # pinned down: the leak's room starts afresh
        if k is None:
            return 0.0
        # Between the candidates: the bottom of the parabola through the dip and its neighbours
        # (traced, the six scans of learned pear seeds 2 and 4: 0.35 deg off on average at the
        # best candidate, 0.26 at the parabola's bottom).
        frac = _vertex_offset(r, k) * SCAN_STEP_RAD
        s.T_cam_obj = turned_and_refined(poses[k], frac)
        s.velocity_m_s = None
        return float(turns[k] + frac)

    def _found_turned(self, name: str) -> bool:
        """Before a held peg that is not round is lost for weak evidence, scan its own turn on
        this frame (rescan_own_turn) and keep it where a clear dip brings the depth agreement back
        to weak_below. The bounded step leaves out a sudden turn about the own axis, so a peg the
        fingers snapped round read weak until lost: traced, learned rectangle seed 15, the peg
        tipped back from 18 to 1 deg in the spiral, its own turn went 12 deg off at 0.85 agreement
        with 0.1 mm of translation error, and the put-down after the loss let go of it 18 deg off
        upright, unseen: it fell over. Round pegs are left to the loss: their turn shows nothing."""
        if self.models[name].axis_symmetric or not self.own_turn_scan_applies(name):
            return False
        s = self._state[name]
        T_before, sure, leaked = s.T_cam_obj.copy(), self.last_own_turn_sure, self._turn_leaked[name]
        turned = self.rescan_own_turn(name) != 0.0
        self.last_own_turn_sure = sure  # the controller's own scans set it; this one is the tracker's
        if turned:
            frame, K = self._latest_frame(), self.camera.intrinsics
            win = crop_window_for(s.T_cam_obj, self.models[name], K)
            _, o_d = crop_observed(frame.rgb, frame.depth_m, win)
            agree, _ = depth_agreement(self.renderer.render(name, s.T_cam_obj, K, win)[1], o_d)
            if agree >= self.weak_below:
                s.confidence = float(agree)
                self.turns_found += 1
                return True
        s.T_cam_obj, self._turn_leaked[name] = T_before, leaked
        return False

    def _bounded_step(self, name: str, T_pred: NDArray, T_icp: NDArray, T_start: NDArray, win, o_d: NDArray) -> NDArray:
        """ICP's answer moved further than an object moves in a frame: go the bounded step toward
        it, if the depth agrees with that better than with ICP's start (else the start). A step
        that only rejected such answers locked the tracker out for good once the peg was more
        than a step away from it (traced: a peg snapping 13 deg in the fingers was then seen
        frozen, at 0.3 confidence, until lost); a gross ICP failure (the fingers closing) agrees
        worse than the start even a step of the way. The step leaves out any turn about the
        object's own axis: neither the hand nor the table turns a peg that way at once, and where
        the view hardly fixes that turn (the pear's near-round outline), stepping it let the
        tracked yaw walk 150 deg in a few seconds (traced, pear seed 11)."""
        centre = self.models[name].centre
        dt, dw = delta_between(T_pred, T_icp, centre)
        dw = dw - _own_turn(dw, T_pred)
        f = min(1.0, 0.99 * POLISH_MAX_STEP_M / max(float(np.linalg.norm(dt)), 1e-12),
                0.99 * POLISH_MAX_STEP_RAD / max(float(np.linalg.norm(dw)), 1e-12))
        T_step = apply_delta(T_pred, f * dt, f * dw, centre)
        K = self.camera.intrinsics
        scores = [depth_agreement(self.renderer.render(name, T_, K, win)[1], o_d, POLISH_TOL_M)[0]
                  for T_ in (T_start, T_step)]
        return T_step if scores[1] > scores[0] else T_start


def depth_residual(rendered_depth: NDArray, observed_depth: NDArray, clip_m: float = RESIDUAL_CLIP_M) -> float:
    """Mean depth difference (clipped to clip_m) over the rendered model's pixels that have an
    observed depth not in front of them (occluders, e.g. fingers, do not count); inf if none."""
    judged = (rendered_depth > 0) & (observed_depth > 0) & (observed_depth - rendered_depth > -0.006)
    if judged.sum() < 10:
        return float("inf")
    return float(np.mean(np.minimum(np.abs(observed_depth - rendered_depth)[judged], clip_m)))


def _clear_dip(turns: NDArray, residuals: NDArray) -> int | None:
    """The index of a scan's best turn where it is a clear dip, else None: the run of candidates
    around the best that stay within SCAN_NEAR_M of it spans at most SCAN_SHARP_RAD and touches
    neither end of the scan, the best beats the held turn (the middle) by SCAN_GAIN_M (unless it
    lies within SCAN_NEAR_TURN_RAD of it) and stands out of the curve's roughness
    (SCAN_ROUGH_FACTOR), and no other candidate as good, and standing
    out of its own roughness too, lies nearer the held turn (the hand turns a peg a few degrees, so
    the nearer of two dips is the likelier; the farther alone is no reason to doubt the nearer:
    traced, learned pear seed 1 over the hole, 5.0 deg off, a sharp dip at 5 and a second basin at
    the scan's end from a candidate whose ICP slid elsewhere). A value of a jagged stretch is no
    rival: traced, learned pear seed 11 on the rim, 13.4 deg off, a smooth valley at +13 beside a
    jagged half from -20 to -1 whose values came within 30 um of it; taken, it said 13 and 9 deg
    where the truth was 13.4 and 8.7 (it had said nothing, and the spiral timed out twice)."""
    r = np.asarray(residuals, dtype=float)
    k, k0 = int(np.argmin(r)), len(r) // 2
    if k == k0 or not np.isfinite(r[k]):
        return None
    if r[k0] - r[k] < SCAN_GAIN_M and abs(turns[k]) > SCAN_NEAR_TURN_RAD + 1e-9:
        return None
    if not _sharp_dip(turns, r, k):
        return None
    near, (lo, hi) = r <= r[k] + SCAN_NEAR_M, _near_run(r, k)
    elsewhere = np.flatnonzero(near)
    elsewhere = elsewhere[(elsewhere < lo) | (elsewhere > hi)]
    if any(abs(turns[j]) < abs(turns[k]) and _stands_out(r, int(j)) for j in elsewhere):
        return None
    return k


def _vertex_offset(r: NDArray, k: int) -> float:
    """Where the parabola through candidates k-1, k, k+1 has its bottom, in steps from k (within
    half a step; 0 where a neighbour is missing or the three are not convex)."""
    if k == 0 or k == len(r) - 1 or not np.all(np.isfinite(r[k - 1:k + 2])):
        return 0.0
    curve = r[k - 1] - 2 * r[k] + r[k + 1]
    if curve <= 0:
        return 0.0
    return float(np.clip(0.5 * (r[k - 1] - r[k + 1]) / curve, -0.5, 0.5))


def _near_run(r: NDArray, k: int) -> tuple[int, int]:
    """The first and last index of the run of candidates around k within SCAN_NEAR_M of r[k]."""
    near = r <= r[k] + SCAN_NEAR_M
    lo, hi = k, k
    while lo > 0 and near[lo - 1]:
        lo -= 1
    while hi < len(r) - 1 and near[hi + 1]:
        hi += 1
    return lo, hi


def _sharp_dip(turns: NDArray, r: NDArray, k: int) -> bool:
    """Whether candidate k of a scan is a sharp dip: its run within SCAN_NEAR_M spans at most
    SCAN_SHARP_RAD, away from the scan's ends, and it stands out of the curve's roughness."""
    lo, hi = _near_run(r, k)
    if lo == 0 or hi == len(r) - 1 or turns[hi] - turns[lo] > SCAN_SHARP_RAD + 1e-9:
        return False
    return _stands_out(r, k)


def _stands_out(r: NDArray, k: int) -> bool:
    """Whether candidate k of a scan is a dip out of its own neighbourhood's roughness (see
    SCAN_ROUGH_FACTOR), not one more value of a curve whose ICP jumps between basins. A
    neighbourhood with a candidate that could not be judged (inf: too little of it seen) is not."""
    window = r[max(k - SCAN_ROUGH_WINDOW, 0):k + SCAN_ROUGH_WINDOW + 1]
    if not np.all(np.isfinite(window)):
        return False
    rough = float(np.median(np.abs(np.diff(window, 2))))
    sides = [r[max(k - 4, 0):max(k - 1, 0)], r[k + 2:k + 5]]
    return all(len(x) > 0 for x in sides) and min(float(x.mean()) for x in sides) - r[k] >= SCAN_ROUGH_FACTOR * rough


def _turned(T: NDArray, m: ObjectModel, angle_rad: float) -> NDArray:
    """T turned by angle about the object's own z axis through its centre (camera frame)."""
    return apply_delta(T, np.zeros(3), T[:3, 2] * angle_rad, m.centre)


def _own_turn(dw: NDArray, T: NDArray) -> NDArray:
    """The part of the turn dw (camera axes) about the own z axis of the object posed at T."""
    axis = T[:3, 2]
    return (dw @ axis) * axis


def _seen_motion(T_from: NDArray, T_to: NDArray, m: ObjectModel) -> tuple[NDArray, NDArray]:
    """(dt, dw) from T_from to T_to, less any turn about a round object's own axis: that turn
    changes nothing the camera sees, and ICP drifts that way freely (counted as motion, it
    rejected nearly every polish of a round peg on the table: tracker benchmark, small circle
    before the grasp, 0.4-0.7 mm instead of ICP's 0.08)."""
    dt, dw = delta_between(T_from, T_to, m.centre)
    if m.axis_symmetric:
        dw = dw - _own_turn(dw, T_from)
    return dt, dw


def _moved_too_far(T_from: NDArray, T_to: NDArray, m: ObjectModel) -> bool:
    dt, dw = _seen_motion(T_from, T_to, m)
    return bool(np.linalg.norm(dt) >= POLISH_MAX_STEP_M or np.linalg.norm(dw) >= POLISH_MAX_STEP_RAD)


def _smoothed(T_pred: NDArray, T_new: NDArray, m: ObjectModel, gain: float) -> NDArray:
    """T_new, or where it moved from the prediction by no more than the depth noise, the fraction
    gain of the way there from T_pred. The turn about the object's own axis is not smoothed: a
    round object's is unseen, and where the view hardly fixes it (the pear) the polish holds it at
    the prediction already, but for a low-passed leak (HOLD_WEAK_TURN, weak_turn_gain)."""
    dt, dw = delta_between(T_pred, T_new, m.centre)
    dw_own = _own_turn(dw, T_pred)
    dw_seen = dw - dw_own
    if gain >= 1.0 or np.linalg.norm(dt) > SMOOTH_WITHIN_M or np.linalg.norm(dw_seen) > SMOOTH_WITHIN_RAD:
        return T_new
    return apply_delta(T_pred, gain * dt, gain * dw_seen + dw_own, m.centre)
