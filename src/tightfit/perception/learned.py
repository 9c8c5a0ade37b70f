"""The learned tracker: se(3)-TrackNet-style refinement of each object's pose every frame.

Per frame and object: the crop window comes from the previous pose, the observed crop is cut
from the frame, the model is rendered at the previous pose in the same window and the network
predicts the relative motion; `iterations` > 1 re-renders the prior at the new pose and refines
again against the same observed crop. All objects go through the network as one batch.
Confidence is the depth agreement of the model rendered at the new pose with the frame; an
optional gated ICP polish is kept only where it improves that agreement (docs/tracker.md).
"""
from __future__ import annotations

import dataclasses
import pathlib
import typing
from collections import deque
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from tightfit.assets import weights_path
from tightfit.errors import ConfigError
from tightfit.perception.icp import TurnLeak, icp_step
from tightfit.perception.models import ObjectModel, PerceptionError
from tightfit.perception.network import MAX_ROT_RAD, MAX_TRANS_M, to_input
from tightfit.perception.render import PriorRenderer, crop_observed, crop_window_for
from tightfit.perception.se3 import apply_delta, delta_between
from tightfit.perception.synthetic import _rel
from tightfit.perception.tracker import Tracker, depth_agreement
from tightfit.robot.interfaces import Camera, Clock, RGBDFrame
from tightfit.settings import INF, Section, num

DEFAULT_WEIGHTS = weights_path("tracker", "tracknet.pt")
# The depth-only network (network.TrackNet inputs="depth"), an option beside the default.
DEPTH_WEIGHTS = weights_path("tracker_depth", "tracknet.pt")

@dataclass(frozen=True)
class LearnedTrackerConfig(Section):
    """Every setting of the learned tracker (why each is what it is: docs/tracker.md and the
    notes in docs/experiments/). Options are named so; the rest are tuned numbers."""

    SECTION: typing.ClassVar[str] = "tracker"
    iterations: int = num(1, lo=1, hi=10)  # network steps a frame (the prior re-rendered each)
    # option (False): bypass the network, every other mechanism kept: the polish starts from the
    # prediction ("polish only", the baseline that measures the network's own contribution)
    network: bool = num(True, choices=(True, False))
    icp_polish: bool = num(True, choices=(True, False))  # the gated ICP polish after the network
    # Apply the network's rotation (None: only without the polish; the shipped weights have not learned it).
    network_rotation: bool | None = num(None, choices=(True, False))
    # None: the round objects and those whose own turn is held (the pear) are smoothed with
    # round_smooth_gain; a number in (0, 1] smooths every moving object with it (1: none).
    smooth_gain: float | None = num(None, lo=1e-6, hi=1.0)
    static_window: int | None = num(None, lo=1, hi=100000)  # option: a static object's pose as a running mean
    pixel_aligned: bool = num(True, choices=(True, False))  # the polish renders on the camera's pixel grid
    static_pixel_aligned: bool = num(False, choices=(True, False))  # option: only the static objects' (with pixel_aligned off)
    # option (0: off): on a held peg that is not round, poorly fixed slides are pulled toward the
    # carried prediction with this weight (icp._weak_slides_damped)
    weak_slide_ratio: float = num(0.0, hi=INF)
    # Of ICP's turn about a held own axis (the pear's), keep this fraction a frame, where the view
    # fixes it at weak_turn_view_above or more, within weak_turn_room_rad in all (0: held at the prediction).
    weak_turn_gain: float = num(0.05, hi=1.0)
    weak_turn_room_rad: float = num(float(np.radians(2.0)), hi=np.pi)
    weak_turn_view_above: float = num(0.02, hi=1.0)
    min_agreement: float = num(0.3, hi=1.0)  # below this fraction of confirmed model pixels the frame is "bad"
    # A carried peg under this agreement for Tracker.weak_lost_after_frames in a row is lost.
    weak_below: float = num(0.9, hi=1.0)
    icp_render_px: int = num(96, lo=8, hi=2048)  # the resampled polish's render size (pixel_aligned off)
    polish_tol_m: float = num(0.002, lo=1e-5, hi=0.05)  # the tolerance the ICP gate compares depth agreement at
    polish_start_margin: float = num(0.05, hi=1.0)  # the network's answer beats ICP's start only by this much
    # An ICP pose that moved more than this since the previous frame is a gross failure.
    polish_max_step_m: float = num(0.008, lo=1e-5, hi=0.1)
    polish_max_step_rad: float = num(float(np.radians(6.0)), lo=1e-5, hi=np.pi)
    # A peg's own turn stays at the prediction where the view fixes it less than this (icp_step)...
    hold_weak_turn: float = num(0.05, hi=1.0)
    # ...only for an outline whose sides fix that turn poorly at best (ObjectModel.own_turn_observability).
    hold_weak_turn_outline_below: float = num(0.14, hi=1.0)
    # The own-turn scan (rescan_own_turn): candidates over +-scan_span_rad every scan_step_rad, each
    # scored by the mean depth residual clipped at residual_clip_m; it answers only for a clear dip.
    scan_span_rad: float = num(float(np.radians(20.0)), lo=1e-3, hi=np.pi)
    scan_step_rad: float = num(float(np.radians(1.0)), lo=1e-4, hi=np.pi)
    scan_near_m: float = num(0.00003, hi=0.01)
    scan_sharp_rad: float = num(float(np.radians(4.0)), hi=np.pi)
    scan_gain_m: float = num(0.00002, hi=0.01)
    scan_rough_factor: float = num(3.0, hi=100.0)
    scan_rough_window: int = num(5, lo=1, hi=100)
    scan_near_turn_rad: float = num(float(np.radians(3.0)), hi=np.pi)
    residual_clip_m: float = num(0.004, lo=1e-5, hi=0.1)
    # A held prism is scanned on request where its mean agreement over the last
    # rescan_agreement_frames carried frames is under rescan_below_agreement.
    rescan_below_agreement: float = num(0.94, hi=1.0)
    rescan_agreement_frames: int = num(15, lo=1, hi=1000)
    # Smoothing: a polished pose within smooth_within_* of the prediction moves only the gain's
    # fraction of the way there (the depth noise); beyond it the tracker follows at once.
    round_smooth_gain: float = num(0.5, lo=1e-6, hi=1.0)
    smooth_within_m: float = num(0.0004, hi=0.01)
    smooth_within_rad: float = num(float(np.radians(0.4)), hi=np.pi)


DEFAULTS = LearnedTrackerConfig()


class LearnedTracker(Tracker):
    """Tracks several objects with one network for all (the rendered prior carries the object)."""

    def __init__(self, camera: Camera, clock: Clock, models: list[ObjectModel],
                 weights: str | pathlib.Path | None = None, threads: int = 1, static: tuple[str, ...] = (),
                 rotation_weights: str | pathlib.Path | None = None, config: LearnedTrackerConfig | None = None,
                 **options) -> None:
        """The default is the hybrid: one network step for the translation, then the gated ICP
        polish. config (default DEFAULTS) holds every setting; options override its fields by
        name (e.g. smooth_gain=1.0). The network alone (icp_polish=False; iterations=2 re-renders
        and refines once more) is 5-7 mm and 5-8 deg off on a carried peg, too coarse to insert.
        rotation_weights (e.g. DEPTH_WEIGHTS): after those steps a second network, re-rendered at
        the new pose, gives the rotation (its translation is not used)."""
        config = config or DEFAULTS
        unknown = sorted(set(options) - {f.name for f in dataclasses.fields(config)})
        if unknown:
            raise ConfigError(f"unknown tracker option {', '.join(map(repr, unknown))}: see LearnedTrackerConfig")
        self.config = cfg = dataclasses.replace(config, **options)
        self.weak_below = cfg.weak_below
        iterations, icp_polish, smooth_gain = cfg.iterations, cfg.icp_polish, cfg.smooth_gain
        static_window, pixel_aligned, weak_slide_ratio = cfg.static_window, cfg.pixel_aligned, cfg.weak_slide_ratio
        static_pixel_aligned, weak_turn_gain = cfg.static_pixel_aligned, cfg.weak_turn_gain
        network_rotation = (not icp_polish) if cfg.network_rotation is None else cfg.network_rotation
        if rotation_weights is not None and not pathlib.Path(rotation_weights).exists():
            raise PerceptionError(f"no rotation network weights at {rotation_weights}: see tightfit/weights/tracker_depth")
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
        # view there hardly fixes the turn (the controller then looks from other wrist turns:
        # control.phases.align.look_for_own_turn).
        self.last_own_turn_sure = False
        self.iterations = iterations
        self.icp_polish = icp_polish
        self.network_rotation = network_rotation
        self.polish_kept = 0
        self.turns_found = 0  # carried objects kept from a weak-evidence loss by _found_turned
        self.weak_slide_ratio = weak_slide_ratio
        self._hold_weak_turn = {m.name: self.config.hold_weak_turn if m.name not in static
                                and m.own_turn_observability < self.config.hold_weak_turn_outline_below else 0.0
                                for m in models}
        self.smooth_gain = {m.name: (smooth_gain if smooth_gain is not None
                                     else self.config.round_smooth_gain if m.axis_symmetric or self._hold_weak_turn[m.name] > 0
                                     else 1.0)
                            for m in models if m.name not in static}  # a static one's are averaged already
        self.renderer = PriorRenderer(models)
        self._icp_renderer = (PriorRenderer(models, crop_px=self.config.icp_render_px, pixel_aligned=pixel_aligned)
                              if icp_polish else None)
        self._static_icp_renderer = (self._icp_renderer.aligned_for_static(static, static_pixel_aligned)
                                     if icp_polish else None)
        # The depth agreement of each held object's last frames (see rescan_below_agreement).
        self._held_agreement = {m.name: deque(maxlen=self.config.rescan_agreement_frames) for m in models}
        self.weak_turn_gain = weak_turn_gain
        self._turn_leaked = {m.name: 0.0 for m in models}  # rad, against weak_turn_room_rad

    def _on_initialized(self, names: list[str]) -> None:
        for n in names:
            self._turn_leaked[n] = 0.0

    def _turn_leak(self, name: str) -> TurnLeak | None:
        """The leak of a held own turn for this frame's polish, or None (see weak_turn_gain)."""
        if self.weak_turn_gain <= 0 or self._hold_weak_turn[name] <= 0 or self.models[name].axis_symmetric:
            return None
        spent = self._turn_leaked[name]
        return TurnLeak(self.weak_turn_gain, -self.config.weak_turn_room_rad - spent, self.config.weak_turn_room_rad - spent,
                        view_above=self.config.weak_turn_view_above)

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
        steps = []  # none for the polish alone (network=False)
        if self.config.network:
            steps = [(self.net, 1.0, float(self.network_rotation))] * self.iterations
            if self.rotation_net is not None:
                steps.append((self.rotation_net, 0.0, 1.0))
        obs = (to_input(np.stack([it[4] for it in items]), np.stack([_rel(it[5], it[3]) for it in items]))
               if steps else None)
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
                if _moved_too_far(T_pred, T, self.models[name], self.config):
                    # A network jump no object makes in a frame (fingers closing beside it). Only
                    # beside the polish: the network alone must be free to catch up after lagging.
                    T = T_pred
                # Gate (docs/tracker.md): ICP is precise when it converges and gross when it does not,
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
                                       tol_m=self.config.polish_tol_m, others=others, keep_start=True,
                                       remap_degenerate=self.is_carried(name) and self.models[name].axis_symmetric,
                                       rivals=[] if T is T_pred else [T_pred],
                                       start_margin=self.config.polish_start_margin,
                                       hold_weak_turn=self._hold_weak_turn[name],
                                       weak_slide_anchor=(T_pred if self.is_carried(name)
                                                          and not self.models[name].axis_symmetric else None),
                                       weak_slide_ratio=self.weak_slide_ratio, turn_leak=leak)
                # The bound is on the motion since the previous frame, not on the correction of
                # the network's answer: the network's own rotation noise must be undoable.
                if T_icp is not T and _moved_too_far(T_pred, T_icp, self.models[name], self.config):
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
                    T = _smoothed(T_pred, T, self.models[name], self.smooth_gain[name], self.config)
            _, d_new, _ = self.renderer.render(name, T, K, win)
            agree, _ = depth_agreement(d_new, o_d)
            ok = agree >= self.config.min_agreement
            out[name] = (T, float(agree), ok)
            if self.is_carried(name):
                self._held_agreement[name].append(float(agree))
            else:
                self._held_agreement[name].clear()
        return out

    def own_turn_scan_applies(self, name: str) -> bool:
        """Whether rescan_own_turn can look at this object: tracked, and either its own turn is
        held (the pear) or it is a held peg that is not round and has agreed poorly with the
        depth for a while (see rescan_below_agreement)."""
        s = self._state.get(name)
        if self._icp_renderer is None or s is None or s.lost:
            return False
        if self._hold_weak_turn.get(name, 0.0) > 0:
            return True
        recent = self._held_agreement.get(name, ())
        return (not self.models[name].axis_symmetric and self.is_carried(name)
                and len(recent) == self.config.rescan_agreement_frames and float(np.mean(recent)) < self.config.rescan_below_agreement)

    def rescan_own_turn(self, name: str) -> float:
        """Scan the held object's turn about its own axis on the newest frame (see scan_span_rad)
        and take the best turn where the depth shows a clear dip: the turn applied (rad; 0 where
        none). Call it with the object still: the scan is one frame's."""
        self.last_own_turn_sure = False
        if not self.own_turn_scan_applies(name):
            return 0.0
        m, K, s = self.models[name], self.camera.intrinsics, self._state[name]
        frame = self._latest_frame()
        others = [(n, o.T_cam_obj) for n, o in self._state.items() if n != name]
        turns = np.arange(-self.config.scan_span_rad, self.config.scan_span_rad + 1e-9, self.config.scan_step_rad)

        def turned_and_refined(T: NDArray, angle_rad: float) -> NDArray:
            T = _turned(T, m, angle_rad)
            for _ in range(2):  # the other directions follow the candidate turn (held: ratio 1.0)
                T, _, _ = icp_step(self._icp_renderer, m, T, frame, K, tol_m=self.config.polish_tol_m, others=others,
                                   hold_weak_turn=1.0)
            return T

        poses, residuals = [], []
        for a in turns:
            T = turned_and_refined(s.T_cam_obj, float(a))
            _, d, win = self._icp_renderer.render(name, T, K)
            _, d_obs = crop_observed(frame.rgb, frame.depth_m, win, n=d.shape[0])
            poses.append(T)
            residuals.append(depth_residual(d, d_obs, self.config.residual_clip_m))
        r = np.asarray(residuals)
        self.last_own_turn_scan = (turns, r)  # kept for diagnosis: the residual over the scan
        k = _clear_dip(turns, r, self.config)
        best, held = int(np.argmin(r)), len(r) // 2
        self.last_own_turn_sure = k is not None or (abs(best - held) <= 1 and bool(np.isfinite(r[best]))
                                                    and _sharp_dip(turns, r, best, self.config))
        if self.last_own_turn_sure:
            self._turn_leaked[name] = 0.0  # pinned down: the leak's room starts afresh
        if k is None:
            return 0.0
        # Between the candidates: the bottom of the parabola through the dip and its neighbours
        # (traced, the six scans of learned pear seeds 2 and 4: 0.35 deg off on average at the
        # best candidate, 0.26 at the parabola's bottom).
        frac = _vertex_offset(r, k) * self.config.scan_step_rad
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
        f = min(1.0, 0.99 * self.config.polish_max_step_m / max(float(np.linalg.norm(dt)), 1e-12),
                0.99 * self.config.polish_max_step_rad / max(float(np.linalg.norm(dw)), 1e-12))
        T_step = apply_delta(T_pred, f * dt, f * dw, centre)
        K = self.camera.intrinsics
        scores = [depth_agreement(self.renderer.render(name, T_, K, win)[1], o_d, self.config.polish_tol_m)[0]
                  for T_ in (T_start, T_step)]
        return T_step if scores[1] > scores[0] else T_start


def depth_residual(rendered_depth: NDArray, observed_depth: NDArray, clip_m: float = DEFAULTS.residual_clip_m) -> float:
    """Mean depth difference (clipped to clip_m) over the rendered model's pixels that have an
    observed depth not in front of them (occluders, e.g. fingers, do not count); inf if none."""
    judged = (rendered_depth > 0) & (observed_depth > 0) & (observed_depth - rendered_depth > -0.006)
    if judged.sum() < 10:
        return float("inf")
    return float(np.mean(np.minimum(np.abs(observed_depth - rendered_depth)[judged], clip_m)))


def _clear_dip(turns: NDArray, residuals: NDArray, cfg: LearnedTrackerConfig = DEFAULTS) -> int | None:
    """The index of a scan's best turn where it is a clear dip, else None: the run of candidates
    around the best that stay within scan_near_m of it spans at most scan_sharp_rad and touches
    neither end of the scan, the best beats the held turn (the middle) by scan_gain_m (unless it
    lies within scan_near_turn_rad of it) and stands out of the curve's roughness
    (scan_rough_factor), and no other candidate as good, and standing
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
    if r[k0] - r[k] < cfg.scan_gain_m and abs(turns[k]) > cfg.scan_near_turn_rad + 1e-9:
        return None
    if not _sharp_dip(turns, r, k, cfg):
        return None
    near, (lo, hi) = r <= r[k] + cfg.scan_near_m, _near_run(r, k, cfg)
    elsewhere = np.flatnonzero(near)
    elsewhere = elsewhere[(elsewhere < lo) | (elsewhere > hi)]
    if any(abs(turns[j]) < abs(turns[k]) and _stands_out(r, int(j), cfg) for j in elsewhere):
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


def _near_run(r: NDArray, k: int, cfg: LearnedTrackerConfig = DEFAULTS) -> tuple[int, int]:
    """The first and last index of the run of candidates around k within scan_near_m of r[k]."""
    near = r <= r[k] + cfg.scan_near_m
    lo, hi = k, k
    while lo > 0 and near[lo - 1]:
        lo -= 1
    while hi < len(r) - 1 and near[hi + 1]:
        hi += 1
    return lo, hi


def _sharp_dip(turns: NDArray, r: NDArray, k: int, cfg: LearnedTrackerConfig = DEFAULTS) -> bool:
    """Whether candidate k of a scan is a sharp dip: its run within scan_near_m spans at most
    scan_sharp_rad, away from the scan's ends, and it stands out of the curve's roughness."""
    lo, hi = _near_run(r, k, cfg)
    if lo == 0 or hi == len(r) - 1 or turns[hi] - turns[lo] > cfg.scan_sharp_rad + 1e-9:
        return False
    return _stands_out(r, k, cfg)


def _stands_out(r: NDArray, k: int, cfg: LearnedTrackerConfig = DEFAULTS) -> bool:
    """Whether candidate k of a scan is a dip out of its own neighbourhood's roughness (see
    scan_rough_factor), not one more value of a curve whose ICP jumps between basins. A
    neighbourhood with a candidate that could not be judged (inf: too little of it seen) is not."""
    window = r[max(k - cfg.scan_rough_window, 0):k + cfg.scan_rough_window + 1]
    if not np.all(np.isfinite(window)):
        return False
    rough = float(np.median(np.abs(np.diff(window, 2))))
    sides = [r[max(k - 4, 0):max(k - 1, 0)], r[k + 2:k + 5]]
    return all(len(x) > 0 for x in sides) and min(float(x.mean()) for x in sides) - r[k] >= cfg.scan_rough_factor * rough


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


def _moved_too_far(T_from: NDArray, T_to: NDArray, m: ObjectModel, cfg: LearnedTrackerConfig = DEFAULTS) -> bool:
    dt, dw = _seen_motion(T_from, T_to, m)
    return bool(np.linalg.norm(dt) >= cfg.polish_max_step_m or np.linalg.norm(dw) >= cfg.polish_max_step_rad)


def _smoothed(T_pred: NDArray, T_new: NDArray, m: ObjectModel, gain: float,
              cfg: LearnedTrackerConfig = DEFAULTS) -> NDArray:
    """T_new, or where it moved from the prediction by no more than the depth noise, the fraction
    gain of the way there from T_pred. The turn about the object's own axis is not smoothed: a
    round object's is unseen, and where the view hardly fixes it (the pear) the polish holds it at
    the prediction already, but for a low-passed leak (hold_weak_turn, weak_turn_gain)."""
    dt, dw = delta_between(T_pred, T_new, m.centre)
    dw_own = _own_turn(dw, T_pred)
    dw_seen = dw - dw_own
    if gain >= 1.0 or np.linalg.norm(dt) > cfg.smooth_within_m or np.linalg.norm(dw_seen) > cfg.smooth_within_rad:
        return T_new
    return apply_delta(T_pred, gain * dt, gain * dw_seen + dw_own, m.centre)
