"""Synthetic training pairs for the tracker: physics-settled, domain-randomised scenes.

Each scene is a MuJoCo world of its own (never the workcell): a table and walls with textures
drawn from a random pool, three lights of random position, intensity and colour, the target
objects and primitive distractors dropped under a random gravity direction and settled; some
targets are then lifted into the air (as if held) among the distractors, and finger-like
capsules may press on a target from the camera's side (the hand's occlusion). A random camera looks
at a target; the prior pose is the true one moved by a Gaussian relative motion, the crop
window comes from the prior (as at run time), the observed crop from the scene render and the
prior crop from the PriorRenderer. Render settings differ from the workcell camera on purpose
(480x360, random field of view, 4x multisampling, other lights): the sim-to-real gap. The
relative motion (dt, dw) is about the model's centre (se3.apply_delta with centre).

Shards of `shard_size` pairs are written as .npz files; a shard that exists is skipped, so an
interrupted run resumes where it stopped.
"""
from __future__ import annotations

import json
import os
import pathlib
import time
from dataclasses import asdict, dataclass

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from tightfit.perception.models import ObjectModel  # noqa: E402
from tightfit.perception.render import (CROP_PX, ZFAR_M, ZNEAR_M, PriorRenderer, _metric_depth,  # noqa: E402
                                        add_model_to_spec, crop_observed, crop_window_for)
from tightfit.perception.se3 import apply_delta, delta_between  # noqa: E402
from tightfit.robot.interfaces import CameraIntrinsics  # noqa: E402

_R_MJ_CV = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class SyntheticConfig:
    """All tunable numbers of the generator (choices)."""

    width_px: int = 480  # the workcell camera is 640x480: different on purpose
    height_px: int = 360
    fovy_deg_range: tuple[float, float] = (42.0, 62.0)
    msaa_samples: int = 4  # the workcell renders without multisampling
    camera_distance_m: tuple[float, float] = (0.4, 1.0)
    camera_elevation_deg: tuple[float, float] = (15.0, 70.0)
    n_distractors: tuple[int, int] = (2, 7)
    targets_per_scene: int = 2
    lift_probability: float = 0.4  # a target taken off the table, as if carried
    views_per_scene: int = 3
    priors_per_view: int = 2
    # Gaussian relative motion of the prior: a mix of small (tracking) and large (recovery) steps.
    sigma_trans_m: tuple[float, ...] = (0.001, 0.003, 0.006, 0.010)
    sigma_rot_deg: tuple[float, ...] = (1.0, 3.0, 5.0, 8.0)
    max_trans_m: float = 0.02
    max_rot_deg: float = 15.0
    min_visible_fraction: float = 0.3
    settle_s: float = 0.5
    n_materials: int = 24
    n_occluders: int = 3  # finger-like capsules
    occluder_probability: float = 0.5  # per capsule and view: pressed on a target
    rotation_about: str = "centre"  # the labels' rotation point (recorded for the manifest)


class SceneGenerator:
    """One randomisable world holding every target model, distractors, table, walls and lights."""

    def __init__(self, models: list[ObjectModel], seed: int, config: SyntheticConfig = SyntheticConfig()):
        self.models = models
        self.config = config
        self.rng = np.random.default_rng(seed)
        self._build()
        self.prior = PriorRenderer(models)

    def _build(self) -> None:
        cfg, rng = self.config, self.rng
        spec = mujoco.MjSpec()
        spec.modelname = "tightfit_synthetic"
        spec.option.timestep = 0.002
        spec.stat.extent = 1.0
        spec.visual.map.znear = ZNEAR_M
        spec.visual.map.zfar = ZFAR_M
        spec.visual.quality.offsamples = cfg.msaa_samples
        spec.visual.global_.offwidth = cfg.width_px
        spec.visual.global_.offheight = cfg.height_px
        self.mat_names = []
        builtins = [mujoco.mjtBuiltin.mjBUILTIN_CHECKER, mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
                    mujoco.mjtBuiltin.mjBUILTIN_FLAT]
        for i in range(cfg.n_materials):
            tex = spec.add_texture(name=f"rt{i}", type=mujoco.mjtTexture.mjTEXTURE_2D,
                                   builtin=builtins[i % 3], width=128, height=128,
                                   rgb1=rng.random(3).tolist(), rgb2=rng.random(3).tolist(),
                                   random=float(rng.uniform(0, 0.3)), mark=mujoco.mjtMark.mjMARK_RANDOM,
                                   markrgb=rng.random(3).tolist())
            mat = spec.add_material(name=f"rm{i}")
            mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
            mat.texrepeat = [float(rng.uniform(1, 8))] * 2
            self.mat_names.append(mat.name)
        wb = spec.worldbody
        wb.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[1.0, 1.0, 0.02], pos=[0, 0, -0.02],
                    material=self.mat_names[0])
        for k, (pos, size) in enumerate([([-1.0, 0, 0.5], [0.02, 1.0, 0.6]), ([0, 1.0, 0.5], [1.0, 0.02, 0.6]),
                                         ([0, -1.0, 0.5], [1.0, 0.02, 0.6]), ([1.0, 0, 0.5], [0.02, 1.0, 0.6])]):
            wb.add_geom(name=f"wall{k}", type=mujoco.mjtGeom.mjGEOM_BOX, size=size, pos=pos,
                        material=self.mat_names[1], contype=0, conaffinity=0)
        for k in range(3):
            wb.add_light(name=f"light{k}", pos=[0, 0, 1.5], dir=[0, 0, -1], castshadow=False)
        wb.add_camera(name="cam", pos=[1, 0, 0.5], quat=[1, 0, 0, 0], fovy=50.0)
        for m in self.models:
            body = wb.add_body(name=f"t_{m.name}")
            body.add_freejoint()
            add_model_to_spec(spec, body, m, f"t_{m.name}")
        kinds = [mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_SPHERE,
                 mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_ELLIPSOID]
        self.n_dis = 10
        for k in range(self.n_dis):
            body = wb.add_body(name=f"d{k}")
            body.add_freejoint()
            body.add_geom(name=f"dg{k}", type=kinds[k % len(kinds)], size=rng.uniform(0.01, 0.04, 3).tolist(),
                          rgba=[0.5, 0.5, 0.5, 1], density=500)
        for k in range(cfg.n_occluders):
            body = wb.add_body(name=f"occ{k}", mocap=True, pos=[40.0 + k, 40.0, 0.0])
            body.add_geom(name=f"og{k}", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.01, 0.02, 0],
                          rgba=[0.2, 0.2, 0.2, 1], contype=0, conaffinity=0)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.renderer = mujoco.Renderer(self.model, height=cfg.height_px, width=cfg.width_px)
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                     mujoco.mjtRndFlag.mjRND_SKYBOX, mujoco.mjtRndFlag.mjRND_HAZE):
            self.renderer.scene.flags[flag] = 0
        self._rgb = np.empty((cfg.height_px, cfg.width_px, 3), dtype=np.uint8)
        self._zbuf = np.empty((cfg.height_px, cfg.width_px), dtype=np.float32)
        m = self.model
        self.mat_ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_MATERIAL, n) for n in self.mat_names]
        self.table_gid = m.geom("table").id
        self.wall_gids = [m.geom(f"wall{k}").id for k in range(4)]
        self.target_qadr = {mm.name: m.jnt_qposadr[m.body(f"t_{mm.name}").jntadr[0]] for mm in self.models}
        self.target_bid = {mm.name: m.body(f"t_{mm.name}").id for mm in self.models}
        self.dis_qadr = [m.jnt_qposadr[m.body(f"d{k}").jntadr[0]] for k in range(self.n_dis)]
        self.dis_gid = [m.geom(f"dg{k}").id for k in range(self.n_dis)]
        self.occ_mocap = [int(m.body(f"occ{k}").mocapid[0]) for k in range(cfg.n_occluders)]
        self.occ_gid = [m.geom(f"og{k}").id for k in range(cfg.n_occluders)]

    # --- one scene ----------------------------------------------------------------------
    def _randomise_scene(self) -> list[str]:
        cfg, rng, m, d = self.config, self.rng, self.model, self.data
        mujoco.mj_resetData(m, d)
        m.geom_matid[self.table_gid] = rng.choice(self.mat_ids)
        wall_mat = rng.choice(self.mat_ids)
        for g in self.wall_gids:
            m.geom_matid[g] = wall_mat
        for k in range(3):
            m.light_pos[k] = [rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.6, 2.0)]
            m.light_dir[k] = -m.light_pos[k] / np.linalg.norm(m.light_pos[k]) + rng.normal(0, 0.2, 3)
            colour = rng.uniform(0.6, 1.0, 3)
            m.light_diffuse[k] = colour * rng.uniform(0.1, 0.7)
            m.light_specular[k] = rng.uniform(0, 0.3, 3)
            m.light_active[k] = 1 if k == 0 or rng.random() < 0.7 else 0
        m.vis.headlight.ambient[:] = rng.uniform(0.05, 0.35)
        m.vis.headlight.diffuse[:] = rng.uniform(0.1, 0.5)
        names = list(rng.choice([mm.name for mm in self.models], size=cfg.targets_per_scene, replace=False))
        n_dis = int(rng.integers(cfg.n_distractors[0], cfg.n_distractors[1] + 1))
        active_dis = set(rng.choice(self.n_dis, size=n_dis, replace=False).tolist())
        park = 0
        def place(qadr, active):
            nonlocal park
            if active:
                d.qpos[qadr:qadr + 3] = [rng.uniform(-0.15, 0.15), rng.uniform(-0.15, 0.15), rng.uniform(0.04, 0.25)]
                q = rng.normal(size=4)
                d.qpos[qadr + 3:qadr + 7] = q / np.linalg.norm(q)
            else:
                park += 1
                d.qpos[qadr:qadr + 3] = [30.0 + 3 * park, 30.0, 0.0]
                d.qpos[qadr + 3:qadr + 7] = [1, 0, 0, 0]
        for mm in self.models:
            place(self.target_qadr[mm.name], mm.name in names)
        for k in range(self.n_dis):
            place(self.dis_qadr[k], k in active_dis)
            m.geom_rgba[self.dis_gid[k]] = list(rng.random(3)) + [1.0]
        g = rng.normal(size=3)
        g[2] = -abs(g[2]) - 1.0
        m.opt.gravity[:] = 9.81 * g / np.linalg.norm(g)
        mujoco.mj_forward(m, d)
        for _ in range(int(cfg.settle_s / m.opt.timestep)):
            mujoco.mj_step(m, d)
        d.qvel[:] = 0
        for name in names:
            if rng.random() < cfg.lift_probability:
                qadr = self.target_qadr[name]
                d.qpos[qadr:qadr + 3] = [rng.uniform(-0.12, 0.12), rng.uniform(-0.12, 0.12), rng.uniform(0.08, 0.3)]
                q = rng.normal(size=4)
                d.qpos[qadr + 3:qadr + 7] = q / np.linalg.norm(q)
        mujoco.mj_forward(m, d)
        return names

    def _place_occluders(self, names: list[str], by_name: dict, cam_pos: np.ndarray) -> None:
        """Finger-like capsules pressed on random targets from the camera's side, or parked."""
        cfg, rng, m, d = self.config, self.rng, self.model, self.data
        for k, i in enumerate(self.occ_mocap):
            if rng.random() >= cfg.occluder_probability:
                d.mocap_pos[i] = [40.0 + k, 40.0, 0.0]
                continue
            mm = by_name[names[int(rng.integers(len(names)))]]
            bid = self.target_bid[mm.name]
            c = self.data.xmat[bid].reshape(3, 3) @ mm.centre + self.data.xpos[bid]
            to_cam = (cam_pos - c) / np.linalg.norm(cam_pos - c)
            u = rng.normal(size=3)
            u = u / np.linalg.norm(u) + rng.uniform(0.0, 1.5) * to_cam
            u /= np.linalg.norm(u)
            d.mocap_pos[i] = c + u * mm.radius_m * rng.uniform(0.7, 1.1)
            q = rng.normal(size=4)
            d.mocap_quat[i] = q / np.linalg.norm(q)
            m.geom_size[self.occ_gid[k]][:2] = [rng.uniform(0.006, 0.012), rng.uniform(0.012, 0.03)]
            m.geom_rgba[self.occ_gid[k]] = list(rng.random(3)) + [1.0]
        mujoco.mj_kinematics(m, d)

    def _set_camera(self, lookat: np.ndarray) -> tuple[CameraIntrinsics, np.ndarray]:
        cfg, rng, m = self.config, self.rng, self.model
        dist = rng.uniform(*cfg.camera_distance_m)
        elev = np.radians(rng.uniform(*cfg.camera_elevation_deg))
        az = rng.uniform(-np.pi, np.pi)
        target = lookat + rng.normal(0, 0.02, 3)
        pos = target + dist * np.array([np.cos(elev) * np.cos(az), np.cos(elev) * np.sin(az), np.sin(elev)])
        fwd = (target - pos) / np.linalg.norm(target - pos)
        right = np.cross(fwd, [0, 0, 1.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, fwd)
        R_mj = np.column_stack([right, up, -fwd])
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, R_mj.flatten())
        m.cam_pos[0] = pos
        m.cam_quat[0] = q
        fovy = rng.uniform(*cfg.fovy_deg_range)
        m.cam_fovy[0] = fovy
        f = (cfg.height_px / 2) / np.tan(np.radians(fovy) / 2)
        K = CameraIntrinsics(cfg.width_px, cfg.height_px, f, f, (cfg.width_px - 1) / 2, (cfg.height_px - 1) / 2)
        T_world_cam = np.eye(4)
        T_world_cam[:3, :3] = R_mj @ _R_MJ_CV
        T_world_cam[:3, 3] = pos
        return K, T_world_cam

    def _render(self) -> tuple[np.ndarray, np.ndarray]:
        mujoco.mj_camlight(self.model, self.data)
        r = self.renderer
        r.update_scene(self.data, camera=0)
        if r._gl_context:
            r._gl_context.make_current()
        mujoco.mjr_render(r._rect, r.scene, r._mjr_context)
        mujoco.mjr_readPixels(self._rgb, self._zbuf, r._rect, r._mjr_context)
        return np.flipud(self._rgb).copy(), _metric_depth(np.flipud(self._zbuf))

    def samples(self):
        """Yield training pairs forever (dicts of arrays)."""
        cfg, rng = self.config, self.rng
        index = {mm.name: i for i, mm in enumerate(self.models)}
        by_name = {mm.name: mm for mm in self.models}
        while True:
            names = self._randomise_scene()
            for _ in range(cfg.views_per_scene):
                name0 = names[int(rng.integers(len(names)))]
                K, T_world_cam = self._set_camera(self.data.xpos[self.target_bid[name0]].copy())
                self._place_occluders(names, by_name, T_world_cam[:3, 3])
                rgb, depth = self._render()
                T_cam_world = np.linalg.inv(T_world_cam)
                for name in names:
                    mm = by_name[name]
                    bid = self.target_bid[name]
                    T_world_obj = np.eye(4)
                    T_world_obj[:3, :3] = self.data.xmat[bid].reshape(3, 3)
                    T_world_obj[:3, 3] = self.data.xpos[bid]
                    T_cam_obj = T_cam_world @ T_world_obj
                    try:
                        win = crop_window_for(T_cam_obj, mm, K)
                    except ValueError:
                        continue
                    if not (0 < win.u < K.width and 0 < win.v < K.height) or win.side_px < 12:
                        continue
                    # Visible enough? Compare the object alone with the scene at the true pose.
                    _, d_true, _ = self.prior.render(name, T_cam_obj, K, win)
                    _, d_obs = crop_observed(rgb, depth, win)
                    m_obj = d_true > 0
                    if m_obj.sum() < 30:
                        continue
                    vis = float((np.abs(d_obs - d_true)[m_obj] < 0.003).mean())
                    if vis < cfg.min_visible_fraction:
                        continue
                    for _ in range(cfg.priors_per_view):
                        k = int(rng.integers(len(cfg.sigma_trans_m)))
                        dt = np.clip(rng.normal(0, cfg.sigma_trans_m[k], 3), -cfg.max_trans_m, cfg.max_trans_m)
                        dw = rng.normal(0, np.radians(cfg.sigma_rot_deg[k]), 3)
                        ang = np.linalg.norm(dw)
                        if ang > np.radians(cfg.max_rot_deg):
                            dw *= np.radians(cfg.max_rot_deg) / ang
                        T_prior = apply_delta(T_cam_obj, dt, dw, mm.centre)
                        try:
                            win_p = crop_window_for(T_prior, mm, K)
                        except ValueError:
                            continue
                        p_rgb, p_d, _ = self.prior.render(name, T_prior, K, win_p)
                        o_rgb, o_d = crop_observed(rgb, depth, win_p)
                        z0 = float((T_prior[:3, :3] @ mm.centre + T_prior[:3, 3])[2])
                        ddt, ddw = delta_between(T_prior, T_cam_obj, mm.centre)
                        yield {
                            "obs_rgb": o_rgb, "obs_depth": _rel(o_d, z0),
                            "prior_rgb": p_rgb, "prior_depth": _rel(p_d, z0),
                            "dt": ddt.astype(np.float32), "dw": ddw.astype(np.float32),
                            "z0": np.float32(z0), "obj": np.int16(index[name]),
                            "centre": mm.centre.astype(np.float32),
                            "T_prior": T_prior.astype(np.float32),
                            "K": np.array([K.fx, K.fy, K.cx, K.cy, K.width, K.height], np.float32),
                            "win": np.array([win_p.u, win_p.v, win_p.side_px], np.float32),
                        }


def _rel(depth: np.ndarray, z0: float) -> np.ndarray:
    """Depth relative to the prior's centre depth, float16, NaN where there is none."""
    out = (depth - np.float32(z0)).astype(np.float16)
    out[depth <= 0] = np.nan
    return out


def write_shard(gen: SceneGenerator, path: pathlib.Path, n: int) -> None:
    keys = ("obs_rgb", "obs_depth", "prior_rgb", "prior_depth", "dt", "dw", "z0", "obj", "centre", "T_prior", "K",
            "win")
    buf = {k: [] for k in keys}
    it = gen.samples()
    for _ in range(n):
        s = next(it)
        for k in keys:
            buf[k].append(s[k])
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **{k: np.stack(v) for k, v in buf.items()})
    os.replace(tmp, path)


def generate(models: list[ObjectModel], out_dir: pathlib.Path, n_samples: int, seed: int = 0,
             shard_size: int = 500, worker: int = 0, n_workers: int = 1,
             config: SyntheticConfig = SyntheticConfig(), progress: bool = True) -> list[pathlib.Path]:
    """Write shards shard_<k>.npz until n_samples pairs exist; this worker makes shards k with
    k % n_workers == worker. Existing shards are kept (resume)."""
    from tqdm import tqdm

    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "objects.json").write_text(json.dumps({"objects": [m.name for m in models],
                                                      "config": asdict(config), "seed": seed}))
    n_shards = (n_samples + shard_size - 1) // shard_size
    mine = [k for k in range(n_shards) if k % n_workers == worker]
    todo = [k for k in mine if not (out_dir / f"shard_{k:05d}.npz").exists()]
    paths = [out_dir / f"shard_{k:05d}.npz" for k in mine]
    for k in tqdm(todo, desc=f"generate w{worker}", disable=not progress, unit="shard"):
        t0 = time.time()
        gen = SceneGenerator(models, seed=int(seed) * 100003 + k, config=config)  # one stream per shard
        write_shard(gen, out_dir / f"shard_{k:05d}.npz", shard_size)
        gen.renderer.close()
        gen.prior.close()
        if progress:
            tqdm.write(f"shard {k} done in {time.time() - t0:.1f} s")
    return paths
