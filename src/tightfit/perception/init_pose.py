"""Initial pose estimation of objects standing on the table, as in the paper.

RANSAC plane fit and removal, Euclidean clustering of what stands on the plane, then for each
(cluster, model): FPFH + RANSAC global registration and an upright yaw sweep as candidates,
point-to-plane ICP refinement of each, and the best fit kept. Objects are assigned to clusters
greedily by fit quality. Only what stands on the table counts: a cluster with no table seen
around it, or a fit floating above the plane, is refused. With `upright=True` (objects stand on
the table) the result is snapped to stand on the fitted plane, which the paper's setting allows.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from tightfit.perception.models import ObjectModel, PerceptionError
from tightfit.perception.pointcloud import backproject, open3d, to_o3d, transform
from tightfit.perception.se3 import make_T
from tightfit.robot.interfaces import CameraIntrinsics, RGBDFrame


@dataclass(frozen=True)
class InitConfig:
    stride: int = 2
    plane_distance_m: float = 0.004
    max_height_m: float = 0.15  # points higher above the table are not objects on it (the hand)
    min_height_m: float = 0.004
    voxel_m: float = 0.003
    cluster_eps_m: float = 0.01
    cluster_min_points: int = 60
    yaw_candidates: int = 12
    icp_distance_m: float = 0.008
    fit_inlier_m: float = 0.003
    min_fitness: float = 0.5
    shift_m: float = 0.012
    size_tolerance: float = 0.5  # a cluster's extent must be within this fraction of the model's
    # An object on the table rests on it: a fit whose lowest point floats higher above the plane
    # is something else (traced: with the peg not on the table, part of the arm near its base
    # fitted the peg 0.4 m from where it was, at 2.5 cm up; the controller then reached for it).
    max_float_m: float = 0.012
    # An object stands on the table: table is seen around it, within this of its footprint (the
    # back wall's foot at the table's height is not one; traced: a pear "found" there, 0.9 m
    # behind the arm).
    table_margin_m: float = 0.03
    upright: bool = True
    # A fit is marked down by this much per unit of its see-through fraction (free_space_violation):
    # fitness alone cannot tell a partial view's right pose from one that fits the seen face with
    # a face the camera could not see (traced: a triangle seen edge-on past the open fingers, fitted
    # 60 deg and 13 mm off at fitness 1.0, three re-detections of four).
    free_space_weight: float = 1.0
    free_space_tol_m: float = 0.004  # depth noise at ~0.7 m plus the fit's own error
    behind_shift: float = 0.5  # upright starts also this many radii behind the seen points' centre
    seed: int = 0


@dataclass(frozen=True)
class InitResult:
    name: str
    T_world_obj: NDArray[np.float64]
    fitness: float  # fraction of the cluster's points within fit_inlier_m of the model
    rmse_m: float
    success: bool


class InitialPoseEstimator:
    def __init__(self, models: list[ObjectModel], config: InitConfig = InitConfig()) -> None:
        if not models:
            raise PerceptionError("no object models given")
        self.models = models
        self.config = config
        rng = np.random.default_rng(config.seed)
        self._model_clouds, self._exposed_clouds = {}, {}
        for m in models:
            # The search fits every face of the mesh, as it always has (fitted to the exposed
            # surface alone, the pear's and triangle's holes were found turned 20-180 deg on
            # some seeds); the last polish fits the exposed surface only (see sample_surface).
            pts, normals = m.sample_surface(6000, rng, exposed_only=False)
            self._model_clouds[m.name] = to_o3d(pts, normals).voxel_down_sample(config.voxel_m)
            pts, normals = m.sample_surface(6000, np.random.default_rng([config.seed, 1]))
            self._exposed_clouds[m.name] = to_o3d(pts, normals).voxel_down_sample(config.voxel_m)

    def estimate(self, frame: RGBDFrame, K: CameraIntrinsics, T_world_cam: NDArray,
                 near: dict[str, tuple[NDArray, float]] | None = None) -> dict[str, InitResult]:
        """World poses of the models found in this frame (success=False where none fits).
        near: per model name, (a world point, a radius m): that model is fitted only to clusters
        whose centre lies within the radius of the point in the table plane (a caller that knows
        where an object must be: the hand has just let go of it)."""
        o3d = open3d()
        cfg = self.config
        pts_cam = backproject(frame.depth_m, K, cfg.stride)
        if len(pts_cam) < 1000:
            raise PerceptionError(f"depth frame has only {len(pts_cam)} valid points: nothing to estimate from")
        T_world_cam = np.asarray(T_world_cam, dtype=float)
        pts = transform(T_world_cam, pts_cam)
        pc = to_o3d(pts).voxel_down_sample(cfg.voxel_m)
        o3d.utility.random.seed(cfg.seed)
        plane, inliers = pc.segment_plane(cfg.plane_distance_m, 3, 500)
        n = np.asarray(plane[:3], dtype=float)
        d0 = float(plane[3]) / np.linalg.norm(n)
        n /= np.linalg.norm(n)
        if n[2] < 0:
            n, d0 = -n, -d0
        P = np.asarray(pc.points)
        h = P @ n + d0
        T_cam_world = np.linalg.inv(T_world_cam)

        def see_through(name: str, T_world_obj: NDArray) -> float:
            return free_space_violation(np.asarray(self._exposed_clouds[name].points), T_cam_world @ T_world_obj,
                                        frame.depth_m, K, cfg.free_space_tol_m)

        keep = (h > cfg.min_height_m) & (h < cfg.max_height_m)
        objects = to_o3d(P[keep])
        labels = np.asarray(objects.cluster_dbscan(cfg.cluster_eps_m, 8))
        clusters = [np.asarray(objects.points)[labels == k] for k in range(labels.max() + 1)] if len(labels) else []
        table = P[np.asarray(inliers, dtype=np.int64)]
        clusters = [c for c in clusters if len(c) >= cfg.cluster_min_points
                    and stands_on_table(c, table, n, d0, cfg.table_margin_m)]
        fits = []  # (score, model name, cluster index, T, fitness, rmse)
        for ci, cl in enumerate(clusters):
            extent = float(np.linalg.norm(np.ptp(cl, axis=0)))
            for m in self.models:
                full = float(np.linalg.norm(np.ptp(m.vertices, axis=0)))
                if not (0.35 * full <= extent <= (1.0 + cfg.size_tolerance) * full):
                    continue  # not this object (the hand, another object)
                T, fit, rmse, lowest, score = self._fit(m, cl, n, d0, see_through, cl.mean(axis=0) - T_world_cam[:3, 3])
                if lowest > cfg.max_float_m:
                    continue
                if near and m.name in near:
                    # Judged after the fit, not before: skipping it would shift the random stream
                    # of the fits after it, and every other result with it.
                    off = cl.mean(axis=0) - np.asarray(near[m.name][0], dtype=float)
                    if np.linalg.norm(off - (off @ n) * n) > near[m.name][1]:
                        continue  # not where the object must be
                fits.append((score, m.name, ci, T, fit, rmse))
        fits.sort(key=lambda f: -f[0])
        out, used = {}, set()
        for score, name, ci, T, fit, rmse in fits:
            if name in out or ci in used:
                continue
            out[name] = InitResult(name, T, fit, rmse, fit >= cfg.min_fitness)
            used.add(ci)
        for m in self.models:
            if m.name not in out:
                out[m.name] = InitResult(m.name, np.eye(4), 0.0, np.inf, False)
        return out

    def _fit(self, m: ObjectModel, cluster: NDArray, n: NDArray, d0: float,
             see_through=None, view_dir: NDArray | None = None) -> tuple[NDArray, float, float, float, float]:
        """(world pose, fitness, rmse, height of the fit's lowest point above the plane, score: the
        fitness less penalties for the rmse and the see-through fraction).
        see_through(name, T_world_obj): the fraction of the posed model the camera sees past;
        view_dir: the camera's viewing direction at the cluster (world frame, any length)."""
        o3d = open3d()
        cfg = self.config
        reg = o3d.pipelines.registration
        src = to_o3d(cluster)
        src.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * cfg.voxel_m, max_nn=20))
        tgt = self._model_clouds[m.name]
        # Registration runs observed -> model; its inverse is the object's pose.
        candidates = []
        feat_r = 5 * cfg.voxel_m
        fs = reg.compute_fpfh_feature(src, o3d.geometry.KDTreeSearchParamHybrid(radius=feat_r, max_nn=60))
        ft = reg.compute_fpfh_feature(tgt, o3d.geometry.KDTreeSearchParamHybrid(radius=feat_r, max_nn=60))
        g = reg.registration_ransac_based_on_feature_matching(
            src, tgt, fs, ft, True, 1.5 * cfg.voxel_m, reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(1.5 * cfg.voxel_m)],
            reg.RANSACConvergenceCriteria(20000, 0.999))
        candidates.append(np.asarray(g.transformation))
        # Upright candidates: model standing on the plane under the cluster, yaw swept.
        R_up = _rotation_z_to(n)
        lowest = float(m.vertices[:, 2].min())
        xy_c = cluster.mean(axis=0)
        base = xy_c - n * (xy_c @ n + d0)  # cluster centre dropped onto the plane
        # The seen points are the object's near side: its centre lies further along the view.
        bases = [base]
        if view_dir is not None:
            away = view_dir - (view_dir @ n) * n
            away /= max(float(np.linalg.norm(away)), 1e-9)
            bases.append(base + away * cfg.behind_shift * m.radius_m)
        for b in bases:
            for yaw in np.linspace(0, 2 * np.pi, cfg.yaw_candidates, endpoint=False):
                R = R_up @ _rz(yaw)
                t = b - R @ np.array([m.centre[0], m.centre[1], lowest])
                candidates.append(np.linalg.inv(make_T(R, t)))
        def icp(T0, target, distances):
            # Point-to-plane ICP, coarse to fine: one stage per correspondence distance.
            for dist in distances:
                r = reg.registration_icp(src, target, dist, T0, reg.TransformationEstimationPointToPlane(),
                                         reg.ICPConvergenceCriteria(max_iteration=20))
                T0 = r.transformation
            return r

        def refine(T0):
            r = icp(T0, tgt, (2.5 * cfg.icp_distance_m, cfg.icp_distance_m, cfg.fit_inlier_m))
            score = r.fitness - r.inlier_rmse / cfg.fit_inlier_m * 0.1
            if see_through is not None:
                score -= cfg.free_space_weight * see_through(m.name, np.linalg.inv(r.transformation))
            return (score, np.asarray(r.transformation), r.fitness, r.inlier_rmse)

        results = sorted((refine(T0) for T0 in candidates), key=lambda x: -x[0])
        # ICP slides along long flat sides (a rectangular hole): restart the best few from
        # positions shifted along the object's own axes and keep whatever fits best.
        for res in results[:3]:
            T_wo = np.linalg.inv(res[1])
            for axis in (0, 1):
                for sgn in (-1.0, 1.0):
                    T_try = T_wo.copy()
                    T_try[:3, 3] += sgn * cfg.shift_m * T_wo[:3, axis]
                    results.append(refine(np.linalg.inv(T_try)))
        best = max(results, key=lambda x: x[0])
        score, T_model_world, fit, rmse = best
        T_model_world = np.asarray(icp(T_model_world, self._exposed_clouds[m.name],
                                       (cfg.icp_distance_m, cfg.fit_inlier_m)).transformation)
        T_world_obj = np.linalg.inv(T_model_world)
        lowest = float(np.min(transform(T_world_obj, m.vertices) @ n + d0))  # before any snap onto the plane
        if cfg.upright:
            T_world_obj = _snap_upright(T_world_obj, m, n, d0)
        return T_world_obj, float(fit), float(rmse), lowest, float(score)


def free_space_violation(pts_obj: NDArray, T_cam_obj: NDArray, depth_m: NDArray, K, tol_m: float) -> float:
    """The fraction of the object's surface points (posed by T_cam_obj) at whose pixel the camera
    sees a surface more than tol_m behind the point: there the camera sees through where the
    object would be, so it is not there. A point behind what the camera sees (its own far side,
    fingers in front) is no evidence either way; pixels with no depth do not count."""
    p = pts_obj @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]
    p = p[p[:, 2] > 1e-3]
    h, w = depth_m.shape
    iu = np.rint(K.fx * p[:, 0] / p[:, 2] + K.cx).astype(np.int64)
    iv = np.rint(K.fy * p[:, 1] / p[:, 2] + K.cy).astype(np.int64)
    inside = (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
    z = np.zeros(len(p))
    z[inside] = depth_m[iv[inside], iu[inside]]
    seen = z > 0
    if not seen.any():
        return 0.0
    return float(np.mean(z[seen] > p[seen, 2] + tol_m))


def stands_on_table(cluster: NDArray, table: NDArray, n: NDArray, d0: float, margin_m: float) -> bool:
    """Whether table (the plane's inliers) is seen around the cluster's footprint: within its own
    horizontal radius plus margin_m of its centre dropped onto the plane n.x + d0 = 0, and
    reaching past half that radius in at least three of four directions (the fourth may be the
    object's shadow). A wall's foot has inliers too, the strip of it at the table's height, but
    only along the wall."""
    from scipy.spatial import cKDTree

    if not len(table):
        return False
    c = cluster.mean(axis=0)
    foot = c - n * (c @ n + d0)
    flat = cluster - np.outer(cluster @ n + d0, n)
    radius = float(np.max(np.linalg.norm(flat - foot, axis=1)))
    near = table[cKDTree(table).query_ball_point(foot, radius + margin_m)] - foot
    if len(near) == 0:
        return False
    e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    reach = [np.max(near @ e) for e in (e1, -e1, e2, -e2)]
    return sum(r > radius / 2 for r in reach) >= 3


def _rz(a: float) -> NDArray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rotation_z_to(n: NDArray) -> NDArray:
    """A rotation taking the z axis onto n (minimal)."""
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(z, n)
    s, c = np.linalg.norm(v), float(z @ n)
    if s < 1e-9:
        return np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx * ((1 - c) / s**2)


def _snap_upright(T: NDArray, m: ObjectModel, n: NDArray, d0: float, max_tilt_deg: float = 20.0) -> NDArray:
    """Stand the object on the plane (z along n, lowest face on it) keeping its yaw and xy."""
    tilt = np.degrees(np.arccos(np.clip(T[:3, 2] @ n, -1, 1)))
    if tilt > 180.0 - max_tilt_deg:
        # Upside down: a prism fits its depth image as well flipped (a cylinder exactly), but
        # an object standing on the table is upright. Turn it over about its own centre.
        Rx = np.diag([1.0, -1.0, -1.0])
        T = T @ make_T(Rx, m.centre - Rx @ m.centre)
        tilt = 180.0 - tilt
    if tilt > max_tilt_deg:
        return T  # not standing: leave the registration's answer alone
    R_up = _rotation_z_to(n)
    x = R_up.T @ T[:3, 0]
    yaw = np.arctan2(x[1], x[0])
    R = R_up @ _rz(yaw)
    c_world = T[:3, :3] @ m.centre + T[:3, 3]
    lowest = float(m.vertices[:, 2].min())
    # Keep the centre's position along the plane, put the lowest face on the plane.
    foot = c_world - n * (c_world @ n + d0)
    t = foot - R @ np.array([m.centre[0], m.centre[1], lowest])
    return make_T(R, t)
