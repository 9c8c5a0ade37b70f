"""The simulated workcell: table, imprecise WAM arm, underactuated hand, peg, hole, camera.

`Workcell(config)` builds the MuJoCo model with MjSpec, owns the physics stepping and hands the
controller only the robot interfaces (`workcell.robot`: arm, hand, camera, clock). Physics
advances inside the blocking interface calls, so a trial is deterministic for its config.
Ground truth is available from `workcell.ground_truth()` for the evaluator and the tests.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import mujoco
import numpy as np
from numpy.typing import NDArray

from tightfit.errors import Outcome, TrialFailure
from tightfit.geometry.profiles import Profile, get_profile
from tightfit.robot.interfaces import Arm, Camera, Clock, Hand, sealed
from tightfit.robot.wam import WamKinematics
from tightfit.sim import arm as sim_arm
from tightfit.sim import camera as sim_camera
from tightfit.sim import hand as sim_hand
from tightfit.sim.calibration import CalibrationError
from tightfit.sim.colour import CameraColourModel, lighting
from tightfit.sim.evaluation import GroundTruth
from tightfit.sim.objects import DEFAULT_CLEARANCE_M, HoleSpec, PegSpec, add_hole, add_peg
from tightfit.sim.physics import TIMESTEP_S, apply_default_options
from tightfit.sim.stereo_depth import StereoDepthModel

TABLE_SIZE_M = (0.7, 0.6, 0.02)  # half-sizes; top surface at z = 0
TABLE_CENTRE_XY_M = (0.45, 0.0)
# Where objects are placed (world frame, metres): in front of the arm, inside its reach.
PEG_REGION_M = ((0.45, 0.65), (-0.22, -0.05))
HOLE_REGION_M = ((0.45, 0.65), (0.08, 0.22))
# The static RGB-D camera, ~0.7 m from the workspace centre, looking down at it.
CAMERA_POSITION_M = (1.02, -0.32, 0.48)
CAMERA_LOOKAT_M = (0.55, 0.0, 0.04)
# Where a user may put the camera (position, look-at; issue 54): today's, from the side opposite
# the peg (the hole nearer, ~0.55-0.95 m), and low and oblique in front (17 deg above the table,
# where the hole's inside is hardly seen).
CAMERA_PLACEMENTS = {
    "default": (CAMERA_POSITION_M, CAMERA_LOOKAT_M),
    "side": ((0.55, 0.75, 0.45), (0.55, 0.0, 0.04)),
    "low_oblique": ((1.15, 0.05, 0.25), (0.55, 0.0, 0.06)),
}
# A second, wider view for videos (not used by the controller).
OVERVIEW_POSITION_M = (0.55, 1.25, 0.75)
OVERVIEW_LOOKAT_M = (0.45, 0.0, 0.15)
# Flange pose the arm starts in: above the workspace, hand pointing down. A yaw of pi (palm x
# toward the robot) puts the WAM's wrist joint J7 mid-range, so grasps of any yaw are reachable.
HOME_FLANGE_POSITION_M = (0.5, 0.0, 0.40)
HOME_FLANGE_YAW_RAD = np.pi
R_WORLD_FLANGE_DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


def flange_down(yaw_rad: float) -> NDArray[np.float64]:
    """Flange orientation with the hand pointing down (flange z = world -z), turned by yaw."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R_WORLD_FLANGE_DOWN


SENSING = ("ideal", "realistic")


@dataclass(frozen=True)
class WorkcellConfig:
    """Everything that defines a workcell instance; the same config gives the same trial."""

    peg: str = "large_circle"
    profile: Profile | None = None  # a user-defined outline; overrides `peg`
    textured: bool = True
    clearance_m: float = DEFAULT_CLEARANCE_M
    hole_mount: str = "rigid"  # or "compliant"
    seed: int = 0
    # (x, y, yaw) of the peg on the table and of the hole; drawn from the seed when None.
    peg_pose: tuple[float, float, float] | None = None
    hole_pose: tuple[float, float, float] | None = None
    camera_noise: bool = True
    # "ideal": white, zero-mean depth noise; "realistic": a D415's stereo errors (sim/stereo_depth.py).
    sensing: str = "ideal"
    camera: str = "default"  # a CAMERA_PLACEMENTS name
    peg_in_hole: bool = False  # start with the peg seated in its hole (benchmarks, tests)
    timestep_s: float = TIMESTEP_S

    @property
    def peg_profile(self) -> Profile:
        return self.profile if self.profile is not None else get_profile(self.peg)

    @property
    def peg_name(self) -> str:
        return self.peg_profile.name

    def with_(self, **changes) -> "WorkcellConfig":
        return replace(self, **changes)


@dataclass(frozen=True)
class RobotInterfaces:
    """What a controller gets: nothing else of the workcell."""

    arm: Arm
    hand: Hand
    camera: Camera
    clock: Clock


class SimClock(Clock):
    """Simulated time; sleeping steps physics."""

    def __init__(self, workcell: "Workcell"):
        self._wc = workcell

    def now(self) -> float:
        return float(self._wc.data.time)

    def sleep(self, duration_s: float) -> None:
        self._wc.step_for(duration_s)


def _sample_poses(config: WorkcellConfig) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    rng = np.random.default_rng([config.seed, 1])  # stream 1: object placement
    def draw(region):
        (x0, x1), (y0, y1) = region
        return (float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1)), float(rng.uniform(-np.pi, np.pi)))
    peg = draw(PEG_REGION_M)
    hole = draw(HOLE_REGION_M)
    return (config.peg_pose or peg), (config.hole_pose or hole)


class Workcell:
    """Builds and steps the simulated workcell; exposes robot interfaces and ground truth."""

    def __init__(self, config: WorkcellConfig = WorkcellConfig()):
        if config.sensing not in SENSING:
            raise ValueError(f"unknown sensing {config.sensing!r}; choose from {', '.join(SENSING)}")
        if config.camera not in CAMERA_PLACEMENTS:
            raise ValueError(f"unknown camera placement {config.camera!r}; choose from {', '.join(CAMERA_PLACEMENTS)}")
        self.config = config
        self.peg_name = config.peg_name
        self.hole_name = f"{self.peg_name}_hole"
        self.peg_pose, self.hole_pose = _sample_poses(config)
        self.true_arm_params, self.nominal_arm_params, self.payload_error = sim_arm.sample_arm_errors(config.seed)
        self.spec = self._build_spec()
        self.model = self.spec.compile()
        self.data = mujoco.MjData(self.model)
        self._observers: list[tuple[int, callable]] = []
        self._setup_drivers()
        self._go_home()

    # --- building -------------------------------------------------------------------------
    def _build_spec(self) -> mujoco.MjSpec:
        cfg = self.config
        spec = mujoco.MjSpec()
        spec.modelname = "tightfit_workcell"
        apply_default_options(spec, cfg.timestep_s)
        # Coarser tessellation of capsules and spheres: software GL rendering time is dominated
        # by triangles; 14x8 instead of 28x16 cuts a 640x480 RGB-D frame from ~12 to ~10 ms.
        spec.visual.quality.numslices = 14
        spec.visual.quality.numstacks = 8
        _add_room(spec, lighting(cfg.seed) if cfg.sensing == "realistic" else None)
        flange = sim_arm.add_wam(spec, self.true_arm_params, prefix="arm/")
        self.hand_info = sim_hand.add_hand(flange, prefix="hand/")
        hx, hy, hyaw = self.hole_pose
        if cfg.peg_in_hole:
            self.peg_pose = self.hole_pose
        px, py, pyaw = self.peg_pose
        pz = _hole_floor_height_m() if cfg.peg_in_hole else 0.0
        add_peg(spec, PegSpec(cfg.peg_profile, textured=cfg.textured), self.peg_name,
                pos_m=(px, py, pz), quat=(np.cos(pyaw / 2), 0.0, 0.0, np.sin(pyaw / 2)))
        add_hole(spec, HoleSpec(cfg.peg_profile, clearance_m=cfg.clearance_m, mount=cfg.hole_mount),
                 self.hole_name, pos_m=(hx, hy, _hole_floor_height_m()), yaw_rad=hyaw)
        sim_camera.add_camera(spec, "workcell_cam", *CAMERA_PLACEMENTS[self.config.camera])
        sim_camera.add_camera(spec, "overview", OVERVIEW_POSITION_M, OVERVIEW_LOOKAT_M)
        return spec

    def _setup_drivers(self) -> None:
        self.arm = sim_arm.ArmDriver(self.model, self.data, self.true_arm_params, self.nominal_arm_params,
                                     self.payload_error, step_fn=self.step, prefix="arm/", seed=self.config.seed)
        self.hand = sim_hand.SimHand(self.model, self.data, step_fn=self.step, prefix="hand/")
        self.clock = SimClock(self)
        # Realistic sensing: a D415's stereo depth errors and a calibration the controller does not
        # know the error of (sim/stereo_depth.py, sim/calibration.py); both drawn from the seed.
        realistic = self.config.sensing == "realistic"
        self.calibration_error = CalibrationError.draw(self.config.seed) if realistic else CalibrationError()
        self.camera = sim_camera.SimCamera(
            self.model, self.data, "workcell_cam", clock_fn=self.clock.now, seed=self.config.seed,
            noise=self.config.camera_noise, calibration=self.calibration_error if realistic else None,
            depth_noise=StereoDepthModel(camera_seed=self.config.seed) if realistic else None,
            rgb_noise=CameraColourModel(camera_seed=self.config.seed) if realistic else None)
        # The controller's view: the interfaces' members only (self.arm etc. stay for the evaluator).
        self.robot = RobotInterfaces(arm=sealed(self.arm, Arm), hand=sealed(self.hand, Hand),
                                     camera=sealed(self.camera, Camera), clock=sealed(self.clock, Clock))

    def _go_home(self) -> None:
        """Start at rest with the arm at the home pose and the hand open."""
        T = np.eye(4)
        T[:3, :3] = flange_down(HOME_FLANGE_YAW_RAD)
        T[:3, 3] = HOME_FLANGE_POSITION_M
        q = WamKinematics(self.true_arm_params).ik(T, q_init=sim_arm.HOME_GUESS_Q)
        self.arm.reset(q)
        mujoco.mj_forward(self.model, self.data)
        self.step_for(0.5)  # let the arm sag onto its (wrong) gravity compensation and the peg settle
        self.data.time = 0.0

    # --- stepping -------------------------------------------------------------------------
    def step(self, n_steps: int = 1) -> None:
        """Advance physics by n_steps, running the arm's joint controller every step."""
        m, d = self.model, self.data
        for _ in range(int(n_steps)):
            self.arm.apply_control(m, d)
            mujoco.mj_step(m, d)
            for every, fn in self._observers:
                if round(d.time / m.opt.timestep) % every == 0:
                    fn(self)
        if not np.all(np.isfinite(d.qpos)):
            raise SimulationError(f"simulation diverged at t={d.time:.3f} s (NaN in qpos)")

    def step_for(self, duration_s: float) -> None:
        self.step(max(0, int(round(duration_s / self.model.opt.timestep))))

    def add_observer(self, fn, period_s: float) -> None:
        """Call fn(workcell) every period_s of simulated time (video frames, logging)."""
        self._observers.append((max(1, int(round(period_s / self.model.opt.timestep))), fn))

    # --- evaluation and views -------------------------------------------------------------
    def ground_truth(self) -> GroundTruth:
        return GroundTruth(self.model, self.data, self.peg_name, self.hole_name)

    def render_view(self, camera: str = "overview", width: int = 640, height: int = 480) -> NDArray[np.uint8]:
        """A noise-free RGB picture from any camera, for videos."""
        if not hasattr(self, "_view_renderer") or self._view_renderer.width != width:
            self._view_renderer = mujoco.Renderer(self.model, height=height, width=width)
        self._view_renderer.update_scene(self.data, camera=camera)
        return self._view_renderer.render()

    def close(self) -> None:
        self.camera.close()
        if hasattr(self, "_view_renderer"):
            self._view_renderer.close()


class SimulationError(TrialFailure):
    """The physics diverged; a trial that hits this fails with reason 'sim_error'."""
    outcome, with_message = Outcome.SIM_ERROR, False


def _hole_floor_height_m() -> float:
    from tightfit.sim.objects import HOLE_FLOOR_THICKNESS_M

    return HOLE_FLOOR_THICKNESS_M  # the hole block's floor rests on the table


def _add_room(spec: mujoco.MjSpec, lights: dict | None = None) -> None:
    """Table, floor, a back wall and lights: what the camera sees around the task. lights: the
    key and fill lights' changes (colour.lighting, realistic sensing), else today's."""
    wb = spec.worldbody
    tex = spec.add_texture(name="table_tex", type=mujoco.mjtTexture.mjTEXTURE_2D,
                           builtin=mujoco.mjtBuiltin.mjBUILTIN_FLAT, width=256, height=256,
                           rgb1=[0.62, 0.52, 0.40], rgb2=[0.5, 0.42, 0.3], random=0.05,
                           mark=mujoco.mjtMark.mjMARK_RANDOM, markrgb=[0.45, 0.38, 0.28])
    mat = spec.add_material(name="table_mat")
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
    mat.texrepeat = [3, 3]
    sx, sy, sz = TABLE_SIZE_M
    table = wb.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[sx, sy, sz],
                        pos=[TABLE_CENTRE_XY_M[0], TABLE_CENTRE_XY_M[1], -sz], material=mat.name,
                        friction=[0.6, 0.005, 0.0001])
    table.solref = [0.004, 1.0]
    wb.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3, 3, 0.5], pos=[0, 0, -0.75],
                rgba=[0.35, 0.35, 0.38, 1], contype=0, conaffinity=0)
    wb.add_geom(name="back_wall", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.02, 2.0, 1.2], pos=[-0.9, 0, 0.3],
                rgba=[0.8, 0.8, 0.78, 1], contype=0, conaffinity=0)
    lights = lights or {}
    key = {"pos": [0.8, -0.6, 1.6], "dir": [-0.3, 0.4, -1.0], "diffuse": [0.7, 0.7, 0.7],
           "specular": [0.1, 0.1, 0.1], **lights.get("key", {})}
    fill = {"pos": [0.2, 0.8, 1.4], "dir": [0.2, -0.5, -1.0], "diffuse": [0.4, 0.4, 0.4],
            "specular": [0.0, 0.0, 0.0], **lights.get("fill", {})}
    wb.add_light(name="key", castshadow=False, **key)
    wb.add_light(name="fill", castshadow=False, **fill)
