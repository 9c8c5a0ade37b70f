"""Depth-only ICP tracker (Open3D point-to-plane): the peer baseline.

Each frame the model is rendered at the previous pose (so only its visible surface takes part);
the observed points near the object are registered onto that surface. The object is lost when
too few observed points fit it (fitness) or the depth image no longer agrees with the model.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from tightfit.perception.models import ObjectModel
from tightfit.perception.pointcloud import backproject, open3d, to_o3d, transform
from tightfit.perception.render import CropWindow, PriorRenderer, crop_observed, crop_window_for
from tightfit.perception.se3 import cross, inv, make_T, so3_exp, so3_log
from tightfit.perception.tracker import Tracker, depth_agreement
from tightfit.robot.interfaces import Camera, Clock, RGBDFrame

ICP_MAX_CORRESPONDENCE_M = 0.01
ICP_ITERATIONS = 20
MIN_FITNESS = 0.3
MIN_AGREEMENT = 0.3


class ICPTracker(Tracker):
    """Frame-to-model point-to-plane ICP on depth alone.

    pixel_aligned: every model is rendered on the camera's own pixel grid (see PriorRenderer)
    instead of at render_px across the window, resampled (an option, off by default);
    static_pixel_aligned (an option, off): the static ones only, as in LearnedTracker."""

    def __init__(self, camera: Camera, clock: Clock, models: list[ObjectModel], render_px: int = 96,
                 stride: int = 2, static: tuple[str, ...] = (), static_window: int | None = None,
                 pixel_aligned: bool = False, static_pixel_aligned: bool = False) -> None:
        super().__init__(camera, clock, models, static, static_window)
        self.renderer = PriorRenderer(models, crop_px=render_px, pixel_aligned=pixel_aligned)
        self._static_renderer = self.renderer.aligned_for_static(static, static_pixel_aligned)
        self.stride = stride

    def _track(self, frame: RGBDFrame, T_cam_prev: dict[str, NDArray]) -> dict:
        K = self.camera.intrinsics
        out = {}
        for name, T_prev in T_cam_prev.items():
            others = [(n, T) for n, T in T_cam_prev.items() if n != name]
            renderer = self._static_renderer if name in self.static else self.renderer
            T_new, fitness, agree = icp_step(renderer, self.models[name], T_prev, frame, K, self.stride,
                                             others=others, remap_degenerate=self.is_carried(name))
            ok = bool(fitness >= MIN_FITNESS and agree >= MIN_AGREEMENT)
            out[name] = (T_new, agree, ok)
        return out


def icp_step(renderer: PriorRenderer, m: ObjectModel, T_prev: NDArray, frame: RGBDFrame, K,
             stride: int = 2, tol_m: float = 0.006,
             others: list[tuple[str, NDArray]] = (), keep_start: bool = False,
             remap_degenerate: bool = False, rivals: list[NDArray] = (),
             start_margin: float = 0.0, hold_weak_turn: float = 0.0,
             weak_slide_anchor: NDArray | None = None, weak_slide_ratio: float = 0.0,
             turn_leak: TurnLeak | None = None) -> tuple[NDArray, float, float]:
    """One frame of point-to-plane ICP from T_prev: (new pose, ICP fitness, depth agreement).

    The model is rendered at T_prev (its visible surface only); observed points inside the
    object's bounding sphere (+2 cm) are registered onto it with a robust (Tukey) loss.
    others: the other tracked objects' (name, camera-frame pose); observed points that their
    models explain are left out (a peg coming down onto its hole must not fit the hole's top).
    keep_start: T_prev itself competes too, so ICP's answer is kept only where the depth image
    agrees with it better (the gate of a polish after another estimator); then the returned
    pose is T_prev itself (the same object) when it won. start_margin: by how much more the
    start must agree to win over ICP's answer (depth agreement hardly tells a converged ICP
    from a start a millimetre or two off, and the converged ICP is the better of the two).
    remap_degenerate: keep the motion directions the visible surface does not constrain at
    T_prev (worth it only where T_prev is an informed prediction, e.g. from a carrier: a prism
    seen on two faces does not constrain its slide along their common edge either, and without
    a prediction ICP's edge effects track that slide better than a frozen guess; measured on
    the triangle, 1.6 -> 9.7 mm).
    rivals: other starting poses (e.g. the carrier's prediction beside a network's estimate);
    ICP starts from whichever of T_prev and these the depth image agrees with best.
    weak_slide_anchor, weak_slide_ratio (an option, off: 0): the slides the visible surface fixes
    poorly are pulled toward the anchor's (a held object's carried prediction) with a prior of
    weight weak_slide_ratio (see _weak_slides_damped).
    hold_weak_turn (for a held object, whose start the hand's motion predicts): where the visible
    surface constrains a turn about the object's own axis less than this fraction of its best
    constrained direction, that turn stays at the start. The pear's near-round outline (0.01-0.04
    from the camera; rectangle 0.06-0.12, triangle ~0.09) let ICP walk its yaw 30 deg in a
    second while the fingers held it fast (traced, pear seed 3: truth minus flange yaw constant
    to 0.1 deg). turn_leak: where that turn is held, a fraction of it is kept all the same (see
    TurnLeak; its `kept` is set to what the returned pose kept).
    """
    if turn_leak is not None:
        turn_leak.kept = 0.0
    o3d = open3d()
    view = _render_in_view(renderer, m, T_prev, K)
    if view is None:
        return T_prev, 0.0, 0.0
    win, d_model = view
    d_obs = None
    if len(rivals):
        # Every start is scored in T_prev's window; T_prev's render serves ICP if it wins.
        _, d_obs = crop_observed(frame.rgb, frame.depth_m, win, n=d_model.shape[0])
        depths = [d_model] + [renderer.render(m.name, T, K, win)[1] for T in rivals]
        k = int(np.argmax([depth_agreement(d, d_obs, tol_m)[0] for d in depths]))
        if k:
            T_prev = rivals[k - 1]
            view = _render_in_view(renderer, m, T_prev, K)
            if view is None:
                return T_prev, 0.0, 0.0
            win, d_model = view
            d_obs = None  # another window
    model_pts, normals = _surface_with_normals(d_model, win, K)
    half = win.side_px / 2
    obs = backproject(frame.depth_m, K, stride, (win.u - half, win.v - half, win.u + half + 1, win.v + half + 1))
    c = transform(T_prev, m.centre[None])[0]
    if len(obs):
        obs = obs[np.linalg.norm(obs - c, axis=1) < m.radius_m + 0.02]
        obs = obs[_in_silhouette(obs, d_model > 0, win, K)]
        obs = _drop_explained_by(obs, others, renderer, m, c, win, K)
    if len(model_pts) < 30 or len(obs) < 30:
        return T_prev, 0.0, 0.0
    target = to_o3d(model_pts, normals)
    source = to_o3d(obs)
    reg = _register(source, target, o3d.pipelines.registration.TransformationEstimationPointToPlane(
        o3d.pipelines.registration.TukeyLoss(k=0.005)))
    candidates, best = [reg], None
    if d_obs is None:
        _, d_obs = crop_observed(frame.rgb, frame.depth_m, win, n=d_model.shape[0])
    if keep_start:
        best = (T_prev, 0.0, float(depth_agreement(d_model, d_obs, tol_m)[0]))
    diverged = _step_too_large(np.asarray(reg.transformation))
    if reg.fitness < MIN_FITNESS or diverged:
        # Point-to-plane is ill-conditioned where the visible surface is one cylinder side (a
        # round peg under the palm): it slides along the axis and diverges in a frame.
        # Point-to-point has no gradient there instead, so it stays put. A poor fit competes
        # with it on the depth image; a step further than any object moves in a frame is not
        # scored at all (on the round pegs that is 3 frames in 4, and scoring it, a refinement
        # and a render, was a fifth of the learned tracker's time there).
        p2p = _register(source, target, o3d.pipelines.registration.TransformationEstimationPointToPoint())
        candidates = [p2p] if diverged else [reg, p2p]
    held_axis, leak = None, None
    if hold_weak_turn > 0:
        turn_view = _own_turn_view(T_prev, model_pts, normals, c, m.radius_m)
        held_axis = T_prev[:3, 2] if turn_view < hold_weak_turn else None
        leak = turn_leak if turn_leak is not None and turn_view >= turn_leak.view_above else None
    for r in candidates:
        # r maps observed points onto the model at T_prev: the object moved by its inverse.
        motion, kept = inv(np.asarray(r.transformation)), 0.0
        if PROJECTIVE_REFINE_ITERATIONS:
            motion = _projective_refine(motion, model_pts, normals, frame.depth_m, K, c, m.radius_m)
        if remap_degenerate:
            motion = _well_constrained_part(motion, r, model_pts, normals, c, m.radius_m)
        if held_axis is not None:
            motion, kept = _without_turn_about(motion, held_axis, c, leak)
        if weak_slide_anchor is not None and weak_slide_ratio > 0:
            motion = _weak_slides_damped(motion, normals, c, weak_slide_anchor, m.centre, weak_slide_ratio)
        T_new = motion @ T_prev
        _, d_new, _ = renderer.render(m.name, T_new, K, win)
        agree, _ = depth_agreement(d_new, d_obs, tol_m)
        if best is None or agree > best[2] - (start_margin if best[0] is T_prev else 0.0):
            best = (T_new, float(r.fitness), float(agree))
            if turn_leak is not None:
                turn_leak.kept = kept
    return best


# choice: neighbouring render pixels further apart in depth than this many times their spacing lie
# on different surfaces (a face seen 79 deg off its normal still counts as one)
NORMAL_MAX_SLOPE = 5.0


def _surface_with_normals(d_model: NDArray, win: CropWindow, K) -> tuple[NDArray, NDArray]:
    """The rendered surface's points (camera frame) and their normals, facing the camera.

    A render is an organised grid, so the normal is the cross product of the surface's steps to
    the neighbouring pixels along the row and the column (both sides summed where both lie on the
    same surface: a central difference; else the one side that does). That is 2-3x faster than
    Open3D's k-nearest-neighbour fit, a few percent of a learned trial's wall time, and blurs
    less across the edges between faces. Pixels with no neighbour on their surface along a row
    or a column are left out."""
    n = d_model.shape[0]
    uu, vv = win.sample_grid(n)
    z = d_model.astype(np.float64)
    P = np.stack([(uu - K.cx) / K.fx * z, (vv - K.cy) / K.fy * z, z], axis=-1)
    valid = z > 0
    max_jump = NORMAL_MAX_SLOPE * (win.side_px / n) * z / K.fx  # that many pixel spacings on the surface
    tangents, has = [], valid.copy()
    for a, b in ((np.s_[:, :-1], np.s_[:, 1:]), (np.s_[:-1, :], np.s_[1:, :])):  # along rows, then columns
        step = P[b] - P[a]
        same = valid[a] & valid[b] & (np.abs(step[..., 2]) < np.minimum(max_jump[a], max_jump[b]))
        step *= same[..., None]
        t = np.zeros_like(P)
        t[a] += step  # each pixel's step to its next neighbour...
        t[b] += step  # ...and from its previous one
        reached = np.zeros_like(valid)
        reached[a] |= same
        reached[b] |= same
        tangents.append(t)
        has &= reached
    nrm = cross(tangents[0], tangents[1])
    norm = np.linalg.norm(nrm, axis=-1)
    keep = has & (norm > 0)
    pts, nrm = P[keep], nrm[keep] / norm[keep][:, None]
    nrm[np.einsum("ij,ij->i", nrm, pts) > 0] *= -1.0  # towards the camera at the origin
    return pts, nrm


def _render_in_view(renderer: PriorRenderer, m: ObjectModel, T: NDArray, K):
    """(crop window, model depth rendered in it) at pose T, or None where T is out of view."""
    try:
        win = crop_window_for(T, m, K)
    except ValueError:
        return None
    if not (0 <= win.u < K.width and 0 <= win.v < K.height):
        return None
    _, d, win = renderer.render(m.name, T, K, win)
    return win, d


# choice: a motion direction the visible surface constrains less than this fraction of the best
# one is left at the prediction (a round peg's side under the palm does not fix its axial slide)
DEGENERATE_RATIO = 0.02


def _well_constrained_part(motion: NDArray, reg, model_pts: NDArray, normals: NDArray, centre: NDArray,
                           radius_m: float) -> NDArray:
    """The ICP motion with its poorly constrained directions removed (solution remapping).

    The point-to-plane information matrix of the final correspondences, for a motion about the
    object's centre (rotation scaled by its radius, so both parts are in metres), says which
    directions the data fix; the motion is projected onto those, the rest stays as predicted.
    """
    corr = np.asarray(reg.correspondence_set)
    if len(corr) < 6:
        return motion
    q, n = model_pts[corr[:, 1]] - centre, normals[corr[:, 1]]
    J = np.hstack([cross(q, n) / radius_m, n])
    w, V = np.linalg.eigh(J.T @ J)
    good = V[:, w > DEGENERATE_RATIO * w[-1]]
    if good.shape[1] == 6:
        return motion
    R, t = motion[:3, :3], motion[:3, 3]
    xi = np.concatenate([so3_log(R) * radius_m, R @ centre + t - centre])
    xi = good @ (good.T @ xi)
    R2 = so3_exp(xi[:3] / radius_m)
    return make_T(R2, xi[3:] + centre - R2 @ centre)


def _own_turn_view(T_prev: NDArray, model_pts: NDArray, normals: NDArray, centre: NDArray, radius_m: float) -> float:
    """How well the visible surface constrains a turn about the object's own axis: its
    point-to-plane information as a fraction of the best constrained direction's."""
    J = np.hstack([cross(model_pts - centre, normals) / radius_m, normals])
    H = J.T @ J
    e = np.concatenate([T_prev[:3, 2], np.zeros(3)])
    return float(e @ H @ e / max(float(np.linalg.eigvalsh(H)[-1]), 1e-300))


WEAK_SLIDE_BELOW = 0.1  # choice: only a slide fixed less than this fraction of the best one is damped


def _weak_slides_damped(motion: NDArray, normals: NDArray, c: NDArray, T_anchor: NDArray, centre_obj: NDArray,
                        ratio0: float) -> NDArray:
    """The motion with the slides that the visible surface fixes poorly pulled toward the anchor
    (a held object's prediction from its carrier). Along each eigen-direction of the translation
    information (the sum of n n^T over the visible surface) whose eigenvalue is the fraction r
    (under WEAK_SLIDE_BELOW) of the largest, the centre goes r / (r + ratio0) of the way from the
    anchor to ICP's answer: a prior of weight ratio0 beside the measurement's, as a Kalman gain.
    A triangle held with one side face toward the camera fixes its slide along that face only by
    its edges (r ~0.005): its tracked centre jumped along it by 0.9 mm (sd) frame to frame, with
    the depth noise, while the hand held it still (traced, learned triangle seed 1, spiral)."""
    w, V = np.linalg.eigh(normals.T @ normals)
    r = np.maximum(w, 0.0) / max(float(w[-1]), 1e-12)
    gain = np.where(r < WEAK_SLIDE_BELOW, r / (r + ratio0), 1.0)
    c_new = motion[:3, :3] @ c + motion[:3, 3]
    c_anchor = T_anchor[:3, :3] @ centre_obj + T_anchor[:3, 3]
    d = V.T @ (c_new - c_anchor)
    out = motion.copy()
    out[:3, 3] += V @ ((gain - 1.0) * d)
    return out


@dataclass
class TurnLeak:
    """Where icp_step holds a weak own turn (hold_weak_turn) that the view still constrains at
    view_above or more (_own_turn_view), the fraction `gain` of ICP's turn about that axis is kept
    all the same, clipped to [lo_rad, hi_rad] (the room a caller's budget leaves); icp_step sets
    `kept` (rad) to the turn its returned pose kept (0: none, or the start won)."""

    gain: float
    lo_rad: float = -np.inf
    hi_rad: float = np.inf
    view_above: float = 0.0
    kept: float = 0.0


def _without_turn_about(motion: NDArray, axis: NDArray, centre: NDArray,
                        leak: TurnLeak | None = None) -> tuple[NDArray, float]:
    """The motion (camera frame) with its turn about axis through centre taken out, but for the
    part a leak keeps: (motion, the turn kept in rad)."""
    R = motion[:3, :3]
    w = so3_log(R)
    turn = float(w @ axis)
    kept = 0.0 if leak is None else float(np.clip(leak.gain * turn, leak.lo_rad, leak.hi_rad))
    R2 = so3_exp(w - (turn - kept) * axis)
    moved_centre = R @ centre + motion[:3, 3]
    return make_T(R2, moved_centre - R2 @ centre), kept


OTHER_OBJECT_TOL_M = 0.004  # choice: depth noise at ~0.7 m plus the other object's tracking error


SILHOUETTE_MARGIN_PX = 4  # choice: crop pixels (~5 mm at the workcell's range) the object may move in a frame


def _crop_pixels(pts: NDArray, win: CropWindow, K, n: int) -> tuple[NDArray, NDArray]:
    """Row and column of each camera-frame point in an n x n render of the window (clipped)."""
    half = win.side_px / 2
    iu = ((K.fx * pts[:, 0] / pts[:, 2] + K.cx - (win.u - half)) / win.side_px * n).astype(np.int64)
    iv = ((K.fy * pts[:, 1] / pts[:, 2] + K.cy - (win.v - half)) / win.side_px * n).astype(np.int64)
    return np.clip(iv, 0, n - 1), np.clip(iu, 0, n - 1)


def _in_silhouette(obs: NDArray, mask: NDArray, win: CropWindow, K) -> NDArray:
    """Which observed points fall on the model's rendered silhouette, grown by a margin: the
    fingers around a held peg and the table beside it are not the object and must not be fitted."""
    from scipy.ndimage import binary_dilation

    if not len(obs):
        return np.zeros(0, dtype=bool)
    grown = binary_dilation(mask, iterations=SILHOUETTE_MARGIN_PX)
    return grown[_crop_pixels(obs, win, K, mask.shape[0])]


def _drop_explained_by(obs: NDArray, others, renderer: PriorRenderer, m: ObjectModel, centre: NDArray,
                       win: CropWindow, K) -> NDArray:
    """obs without the points that lie on another tracked object's model surface (rendered at its
    tracked pose in the same window), unless this object's bounding sphere is far from it."""
    d_other = None
    for name, T in others:
        o = renderer.models[name]
        if np.linalg.norm(transform(T, o.centre[None])[0] - centre) > m.radius_m + o.radius_m + 0.02:
            continue
        _, d, _ = renderer.render(name, T, K, win)
        d_other = d if d_other is None else np.where((d > 0) & ((d_other == 0) | (d < d_other)), d, d_other)
    if d_other is None or not len(obs):
        return obs
    d = d_other[_crop_pixels(obs, win, K, d_other.shape[0])]
    return obs[~((d > 0) & (np.abs(obs[:, 2] - d) < OTHER_OBJECT_TOL_M))]


MAX_ICP_STEP_M = 0.015  # choice: more than any tracked object moves in one frame (1/30 s)
MAX_ICP_STEP_RAD = float(np.radians(10.0))


# choice: Gauss-Newton steps of the projective refinement (0: off) and its robust cut-off
PROJECTIVE_REFINE_ITERATIONS = 4
PROJECTIVE_TUKEY_M = 0.002


def _projective_refine(motion: NDArray, model_pts: NDArray, normals: NDArray, depth_m: NDArray, K,
                       centre: NDArray, radius_m: float) -> NDArray:
    """ICP's motion refined by point-to-plane steps against the observed pixel each moved model
    point projects to (projective association). Nearest-point pairs are biased where a face
    meets another: observed points beside a crease pair with the other face's model points, and
    the fit settled 0.2-0.5 mm off, toward the camera, on a noiseless view of a standing peg or
    a hole. Pairs along one camera ray meet on the same face; points hidden (fingers in front)
    or off the object (background behind) are cut off by the robust weight."""
    h, w = depth_m.shape
    for _ in range(PROJECTIVE_REFINE_ITERATIONS):
        R, t = motion[:3, :3], motion[:3, 3]
        p, n = model_pts @ R.T + t, normals @ R.T
        iu, iv = np.rint(K.fx * p[:, 0] / p[:, 2] + K.cx).astype(np.int64), np.rint(K.fy * p[:, 1] / p[:, 2] + K.cy).astype(np.int64)
        ok = (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
        p, n, iu, iv = p[ok], n[ok], iu[ok], iv[ok]
        z = depth_m[iv, iu].astype(np.float64)
        o = np.stack([(iu - K.cx) / K.fx * z, (iv - K.cy) / K.fy * z, z], axis=1)
        r = np.einsum("ij,ij->i", n, p - o)
        keep = (z > 0) & (np.abs(r) < PROJECTIVE_TUKEY_M)
        if keep.sum() < 30:
            return motion
        p, n, r = p[keep], n[keep], r[keep]
        wt = (1.0 - (r / PROJECTIVE_TUKEY_M) ** 2) ** 2
        c_now = R @ centre + t
        q = p - c_now  # about the object's centre, rotation scaled by its size
        J = np.hstack([cross(q, n) / radius_m, n])
        H = J.T @ (J * wt[:, None])
        H += 1e-6 * np.trace(H) * np.eye(6)  # directions the view does not fix stay where they are
        xi = -np.linalg.solve(H, J.T @ (wt * r))
        dR = so3_exp(xi[:3] / radius_m)
        step = make_T(dR, xi[3:] + c_now - dR @ c_now)
        motion = step @ motion
        if np.linalg.norm(xi) < 1e-6:
            break
    return motion


def _register(source, target, estimation):
    o3d = open3d()
    return o3d.pipelines.registration.registration_icp(
        source, target, ICP_MAX_CORRESPONDENCE_M, np.eye(4), estimation,
        o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=ICP_ITERATIONS))


def _step_too_large(T: NDArray) -> bool:
    angle = np.arccos(np.clip((np.trace(T[:3, :3]) - 1.0) / 2.0, -1.0, 1.0))
    return bool(np.linalg.norm(T[:3, 3]) > MAX_ICP_STEP_M or angle > MAX_ICP_STEP_RAD)
