"""Pegs and holes: geometry of the compiled model, and the contact physics that tight insertion needs.

Physics scenes use the shared options (physics.apply_default_options: 2 ms, implicitfast,
elliptic cones, impratio 10, noslip 10), a table, and a hole whose floor rests on the table the
way the workcell places it. Numbers seen when these tests were written (MuJoCo 4.0.1) are in the
comments; the asserted bounds are the requirements.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import mujoco
import numpy as np
import pytest
from numpy.typing import NDArray
from shapely.geometry import MultiPoint

from tightfit.geometry.profiles import PEG_PROFILES, Profile
from tightfit.sim.objects import (
    COMPLIANT_MOUNT_STIFFNESS_N_M,
    DEFAULT_CLEARANCE_M,
    HOLE_DEPTH_M,
    HOLE_FLOOR_THICKNESS_M,
    PEG_HEIGHT_M,
    GeometryError,
    HoleSpec,
    PegSpec,
    add_hole,
    add_peg,
    hole_inner_polygon,
    measure_clearance_m,
    measure_hole_depth_m,
    peg_hull_vertices,
)
from tightfit.sim.hole_physics import (
    MAX_WALL_PENETRATION_M,
    PushResult,
    max_penetration_m as _max_penetration_m,
    peg_in_hole as _peg_in_hole,
    push_against_wall as _push_against_wall,
)
from tightfit.sim.physics import apply_default_options

PEGS = list(PEG_PROFILES)
PUSH_N = 10.0


# --- scenes -------------------------------------------------------------------------------------
def _spec(with_table: bool = True) -> mujoco.MjSpec:
    spec = mujoco.MjSpec()
    apply_default_options(spec)
    if with_table:
        # Table top at z = 0, like the workcell's (same friction and solref).
        table = spec.worldbody.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.3, 0.3, 0.02],
                                        pos=[0.0, 0.0, -0.02], friction=[0.6, 0.005, 0.0001])
        table.solref = [0.004, 1.0]
    return spec


def _steps(model: mujoco.MjModel, seconds: float) -> int:
    return int(round(seconds / model.opt.timestep))


@dataclass
class InsertResult:
    bottom_z_m: float  # final peg bottom height above the hole floor
    min_bottom_z_m: float  # lowest over the run
    push_n: float  # downward force of the carriage at the end
    floor_penetration_m: float


def _insert_on_carriage(name: str, offset_m: tuple[float, float], force_n: float = PUSH_N,
                        speed_m_s: float = 0.04, duration_s: float = 1.0) -> InsertResult:
    """Push a peg straight down into its hole on a translation-only carriage.

    x and y are held by stiff position servos at the offset; z is a position servo whose target
    descends at speed_m_s to well below the floor, with its force limited to force_n, so once
    the peg is stopped (rim or floor) it is pushed down with a constant force_n. Why not a bare
    10 N force: a 35-80 g carriage would hit the floor at 2-4 m/s; and z damping above ~m/dt
    makes MuJoCo's implicit damping and the stiff contact chatter (a limit cycle of ~0.3 mm
    was seen with 200 N s/m on the 73 g rectangle).
    """
    prof = PEG_PROFILES[name]
    spec = _spec()
    hole = HoleSpec(prof)
    add_hole(spec, hole, "hole", pos_m=(0.0, 0.0, HOLE_FLOOR_THICKNESS_M))
    start_z = HOLE_FLOOR_THICKNESS_M + hole.depth_m + 0.5e-3  # bottom 0.5 mm above the rim
    body = add_peg(spec, PegSpec(prof), "peg", pos_m=(0.0, 0.0, start_z), free=False)
    for axis, label in (((1, 0, 0), "x"), ((0, 1, 0), "y"), ((0, 0, 1), "z")):
        body.add_joint(name=f"slide_{label}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=list(axis))
    for label in "xy":
        act = spec.add_actuator(name=f"servo_{label}", target=f"slide_{label}", trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=5000.0, dampratio=1.0)  # 5 N per mm: a stiff arm
    z = spec.add_actuator(name="servo_z", target="slide_z", trntype=mujoco.mjtTrn.mjTRN_JOINT)
    z.set_to_position(kp=2000.0, kv=2.0)
    z.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    z.forcerange = [-force_n, force_n]
    model = spec.compile()
    data = mujoco.MjData(model)
    for label, value in zip("xy", offset_m):
        data.qpos[model.joint(f"slide_{label}").qposadr[0]] = value
        data.ctrl[model.actuator(f"servo_{label}").id] = value
    peg, iz = model.body("peg").id, model.actuator("servo_z").id
    lowest_target = -(hole.depth_m + 0.5e-3 + 0.01)  # 10 mm below the floor: saturates at force_n
    lowest = np.inf
    for k in range(_steps(model, duration_s)):
        data.ctrl[iz] = max(lowest_target, -speed_m_s * k * model.opt.timestep)
        mujoco.mj_step(model, data)
        lowest = min(lowest, data.xpos[peg][2] - HOLE_FLOOR_THICKNESS_M)
    floor_pen = 0.0
    for c in data.contact[: data.ncon]:
        if "hole_floor" in (model.geom(int(c.geom[0])).name, model.geom(int(c.geom[1])).name):
            floor_pen = max(floor_pen, -c.dist)
    return InsertResult(float(data.xpos[peg][2] - HOLE_FLOOR_THICKNESS_M), float(lowest),
                        float(-data.actuator_force[iz]), floor_pen)


def _world_clearance_m(model: mujoco.MjModel, data: mujoco.MjData, hole: str, peg: str) -> float:
    """Hole width minus peg width over the wall normals, all in the world frame (after mj_forward)."""
    i = 0
    faces: list[tuple[NDArray, float]] = []
    while (gid := mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{hole}_wall{i}")) >= 0:
        R = data.geom_xmat[gid].reshape(3, 3)
        inward = R[:, 1]  # wall box local y points into the hole
        inner_face = data.geom_xpos[gid] + inward * model.geom_size[gid][1]
        faces.append((-inward[:2], float(-inward[:2] @ inner_face[:2])))
        i += 1
    gid = model.geom(f"{peg}_geom").id
    mid = model.geom_dataid[gid]
    v = model.mesh_vert[model.mesh_vertadr[mid]: model.mesh_vertadr[mid] + model.mesh_vertnum[mid]]
    peg_xy = (v @ data.geom_xmat[gid].reshape(3, 3).T + data.geom_xpos[gid])[:, :2]
    # Hole corners: consecutive wall planes intersected (the outline is convex).
    hole_xy = np.array([np.linalg.solve(np.array([faces[k - 1][0], faces[k][0]]),
                                        np.array([faces[k - 1][1], faces[k][1]])) for k in range(len(faces))])
    return float(min(np.ptp(hole_xy @ n) - np.ptp(peg_xy @ n) for n, _ in faces))


# --- specs ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(clearance_m=0.0), "clearance must be > 0"),
        (dict(clearance_m=-1e-4), "clearance must be > 0"),
        (dict(clearance_m=float("nan")), "clearance must be > 0"),
        (dict(clearance_m=0.25), "metres expected"),  # 0.25 mm given as 0.25
        (dict(clearance_m=0.0051), "metres expected"),
        (dict(depth_m=0.0199), "20 mm minimum"),
        (dict(depth_m=float("nan")), "20 mm minimum"),
        (dict(depth_m=25.0), "metres expected"),
        (dict(wall_thickness_m=0.0), "wall thickness"),
        (dict(mount="springy"), "unknown hole mount"),
    ],
)
def test_hole_spec_refuses_bad_values(kwargs: dict, match: str) -> None:
    with pytest.raises(GeometryError, match=match):
        HoleSpec(PEG_PROFILES["large_circle"], **kwargs)


def test_specs_accept_good_values() -> None:
    prof = PEG_PROFILES["large_circle"]
    assert HoleSpec(prof).clearance_m == DEFAULT_CLEARANCE_M == 0.25e-3
    HoleSpec(prof, clearance_m=0.005, depth_m=0.02, mount="compliant")
    assert PegSpec(prof).height_m == PEG_HEIGHT_M
    for bad in (0.005, 70.0, float("nan")):
        with pytest.raises(GeometryError, match="peg height"):
            PegSpec(prof, height_m=bad)
    with pytest.raises(GeometryError, match="density"):
        PegSpec(prof, density_kg_m3=0.7)  # g/cm^3 by mistake
    # Specs hold a profile and stay comparable and hashable.
    assert HoleSpec(prof) == HoleSpec(prof) and len({PegSpec(prof), PegSpec(prof)}) == 1


# --- geometry of the compiled model -----------------------------------------------------------
@pytest.mark.parametrize("clearance_m", [0.25e-3, 0.1e-3, 0.5e-3])
@pytest.mark.parametrize("name", PEGS)
def test_measured_clearance_equals_requested(name: str, clearance_m: float) -> None:
    prof = PEG_PROFILES[name]
    spec = _spec(with_table=False)
    add_hole(spec, HoleSpec(prof, clearance_m=clearance_m), "hole")
    add_peg(spec, PegSpec(prof), "peg", pos_m=(0.2, 0.0, 0.0))
    model = spec.compile()
    # Seen: within 2.6 nm (float32 mesh vertices).
    assert measure_clearance_m(model, "hole", "peg") == pytest.approx(clearance_m, abs=1e-6)


@pytest.mark.parametrize("name", PEGS)
def test_clearance_with_yaw_in_world_frame(name: str) -> None:
    """A yawed hole and a peg given the same yaw: clearance from world-frame geoms, and it fits."""
    prof = PEG_PROFILES[name]
    yaw = 0.7
    spec = _spec(with_table=False)
    pos = (0.31, -0.12, 0.05)
    add_hole(spec, HoleSpec(prof), "hole", pos_m=pos, yaw_rad=yaw)
    add_peg(spec, PegSpec(prof), "peg", pos_m=pos, quat=(np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)), free=False)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    assert measure_clearance_m(model, "hole", "peg") == pytest.approx(DEFAULT_CLEARANCE_M, abs=1e-6)
    assert _world_clearance_m(model, data, "hole", "peg") == pytest.approx(DEFAULT_CLEARANCE_M, abs=1e-6)
    # The seated peg touches nothing: every wall stands off, no contacts.
    assert data.ncon == 0
    inner = hole_inner_polygon(model, "hole")
    assert len(inner) == len(prof.vertices)


@pytest.mark.parametrize("name", PEGS)
def test_hole_depth_and_frame(name: str) -> None:
    spec = _spec(with_table=False)
    add_hole(spec, HoleSpec(PEG_PROFILES[name]), "hole")
    model = spec.compile()
    depth = measure_hole_depth_m(model, "hole")
    assert depth >= 0.020 and depth == pytest.approx(HOLE_DEPTH_M)
    # Frame at the floor's top surface: walls stand on it, the floor lies below it.
    floor = model.geom("hole_floor").id
    assert model.geom_pos[floor][2] + model.geom_size[floor][2] == pytest.approx(0.0, abs=1e-12)
    wall = model.geom("hole_wall0").id
    assert model.geom_pos[wall][2] - model.geom_size[wall][2] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("name", PEGS)
def test_peg_hull_matches_profile_and_frame(name: str) -> None:
    """MuJoCo recentres meshes on their centre of mass; the body frame must stay at the
    bottom-face centroid, and the compiled hull must be the extruded profile."""
    prof = PEG_PROFILES[name]
    spec = _spec(with_table=False)
    add_peg(spec, PegSpec(prof), "peg", pos_m=(0.1, 0.2, 0.3))
    model = spec.compile()
    v = peg_hull_vertices(model, "peg")
    assert v[:, 2].min() == pytest.approx(0.0, abs=1e-7)
    assert v[:, 2].max() == pytest.approx(PEG_HEIGHT_M, abs=1e-7)
    hull = MultiPoint([tuple(p) for p in v[:, :2]]).convex_hull
    np.testing.assert_allclose(hull.centroid.coords[0], (0.0, 0.0), atol=1e-7)
    assert hull.area == pytest.approx(prof.area_m2, rel=1e-6)
    # Same outline: every profile vertex is a hull vertex and vice versa (float32: 0.1 um).
    hv = np.array(hull.exterior.coords)[:-1]
    d = np.linalg.norm(hv[:, None, :] - prof.vertices[None, :, :], axis=-1)
    assert d.min(axis=0).max() < 1e-7 and d.min(axis=1).max() < 1e-7
    # And the peg's centre of mass sits on the axis, half way up.
    np.testing.assert_allclose(model.body_ipos[model.body("peg").id], (0, 0, PEG_HEIGHT_M / 2), atol=1e-7)


@pytest.mark.parametrize("textured", [True, False])
def test_pegs_build_with_and_without_texture_and_plausible_mass(textured: bool) -> None:
    for name, prof in PEG_PROFILES.items():
        spec = _spec(with_table=False)
        add_peg(spec, PegSpec(prof, textured=textured), "peg")
        model = spec.compile()
        mat = model.geom_matid[model.geom("peg_geom").id]
        tex = model.mat_texid[mat][int(mujoco.mjtTextureRole.mjTEXROLE_RGB)]
        assert (tex >= 0) == textured, name
        if textured:
            assert model.tex_height[tex] == 256 and model.mesh_texcoordnum[0] > 0
        mass = model.body_mass[model.body("peg").id]
        # Seen: 35 g (small circle) to 78 g (large circle).
        assert 0.020 <= mass <= 0.200, (name, mass)
        assert mass == pytest.approx(700.0 * prof.area_m2 * PEG_HEIGHT_M, rel=1e-5)


def test_user_profile_builds() -> None:
    t = np.linspace(0.0, 2 * np.pi, 6, endpoint=False)
    hexagon = Profile.from_outline("hexagon", 0.02 * np.stack([np.cos(t), np.sin(t)], axis=1)[::-1])
    spec = _spec(with_table=False)
    add_hole(spec, HoleSpec(hexagon), "hole")
    add_peg(spec, PegSpec(hexagon, textured=False), "peg")
    model = spec.compile()
    assert measure_clearance_m(model, "hole", "peg") == pytest.approx(DEFAULT_CLEARANCE_M, abs=1e-6)


# --- physics: wall penetration under a side load ----------------------------------------------
# Seen (0.05 s ramp, 12 directions): small circle 0.012 mm, large circle 0.008 mm, pear 0.012 mm,
# triangle 0.025 mm, rectangle 0.032 mm. The triangle and rectangle make the fewest contact
# points, hence the deepest; with physics.stiffen_geom's impedance alone they reached 0.05-0.09 mm.
@pytest.mark.parametrize("name", PEGS)
def test_wall_penetration_under_10n_side_load(name: str) -> None:
    worst = 0.0
    for angle_deg in range(0, 360, 30):
        r = _push_against_wall(name, angle_deg)
        assert r.wall_force_n > 0.8 * PUSH_N, f"{name} at {angle_deg} deg: the peg must press on the walls"
        assert r.penetration_m < MAX_WALL_PENETRATION_M, f"{name} at {angle_deg} deg: {r.penetration_m * 1e3:.4f} mm"
        # A pushed peg tilts in the clearance (its bottom centre lifts 0.2-0.5 mm) but must not
        # rattle its way up the walls.
        assert r.max_peg_z_m < 1e-3, f"{name} at {angle_deg} deg: climbed to {r.max_peg_z_m * 1e3:.2f} mm"
        worst = max(worst, r.penetration_m)
    print(f"\n{name}: deepest penetration at {PUSH_N:.0f} N = {worst * 1e3:.4f} mm")


@pytest.mark.slow
@pytest.mark.parametrize("name", PEGS)
def test_wall_penetration_other_load_rates(name: str) -> None:
    """Slower and faster load ramps and 24 directions: no wedged or chattering outlier."""
    for ramp_s in (0.02, 0.1, 0.3):
        for angle_deg in range(0, 360, 15):
            r = _push_against_wall(name, angle_deg, ramp_s=ramp_s)
            assert r.penetration_m < MAX_WALL_PENETRATION_M, (ramp_s, angle_deg, r.penetration_m)
            assert r.max_peg_z_m < 1e-3, (ramp_s, angle_deg, r.max_peg_z_m)


@pytest.mark.slow
@pytest.mark.parametrize("name", PEGS)
def test_wall_penetration_step_load(name: str) -> None:
    """10 N applied at once: harsher than any arm, a known weak spot at 2 ms steps.

    Seen: settled penetration 0.008-0.051 mm (rectangle worst), and while the peg rattles
    between opposite walls it rises up to 1.3 mm before settling back. These looser bounds
    guard against the 10 mm climbs and 10^4 N forces that stiffer contact settings gave.
    """
    for angle_deg in range(0, 360, 15):
        r = _push_against_wall(name, angle_deg, ramp_s=0.0)
        assert r.penetration_m < 2 * MAX_WALL_PENETRATION_M, (angle_deg, r.penetration_m)
        assert r.max_peg_z_m < 2e-3, (angle_deg, r.max_peg_z_m)


# --- physics: straight-down insertion seats when aligned, jams on the rim when 1 mm off ---------
# Seen: aligned pegs end 0.009-0.019 mm into the floor; 1 mm off they stay on the rim, at most
# 0.009 mm below it at the end and 0.052 mm below it during the landing.
@pytest.mark.parametrize("name", PEGS)
def test_aligned_peg_seats_and_off_centre_peg_stays_on_the_rim(name: str) -> None:
    r = _insert_on_carriage(name, (0.0, 0.0))
    assert r.push_n == pytest.approx(PUSH_N, rel=1e-6), "the carriage must end pushing with the full force"
    assert abs(r.bottom_z_m) < 0.5e-3, f"aligned {name} did not seat: bottom at {r.bottom_z_m * 1e3:.3f} mm"
    assert r.floor_penetration_m < MAX_WALL_PENETRATION_M
    for a in np.deg2rad(np.arange(0, 360, 45)):
        off = _insert_on_carriage(name, (1e-3 * np.cos(a), 1e-3 * np.sin(a)))
        assert off.push_n == pytest.approx(PUSH_N, rel=1e-6)
        assert off.min_bottom_z_m > HOLE_DEPTH_M - 1e-3, f"{name} 1 mm off at {np.degrees(a):.0f} deg went in"
        assert off.bottom_z_m > HOLE_DEPTH_M - 0.1e-3


# --- physics: a peg let go deep in the hole drops to the floor (the spiral's let_go) ----------
@pytest.mark.parametrize("name", PEGS)
@pytest.mark.parametrize("tilt_deg", [0.0, 0.5])
def test_a_peg_let_go_12mm_inside_its_hole_drops_to_the_floor(name: str, tilt_deg: float) -> None:
    """Free 12 mm inside its hole, upright or leaning as far as 0.25 mm of clearance lets it
    there (0.5 deg), it falls to the floor within 1.5 s: nothing in the hole holds a peg that
    the fingers no longer press against a wall."""
    model, data = _peg_in_hole(name)
    adr = model.joint(model.body("peg").jntadr[0]).qposadr[0]
    z_seated = float(data.qpos[adr + 2])
    data.qpos[adr + 2] += HOLE_DEPTH_M - 0.012
    half = np.radians(tilt_deg) / 2
    data.qpos[adr + 3:adr + 7] = [np.cos(half), np.sin(half), 0.0, 0.0]
    mujoco.mj_forward(model, data)
    for _ in range(_steps(model, 1.5)):
        mujoco.mj_step(model, data)
    assert data.qpos[adr + 2] - z_seated < 0.3e-3, f"{name} stayed {(data.qpos[adr + 2] - z_seated) * 1e3:.2f} mm up"


# --- physics: mounts ----------------------------------------------------------------------------
def _hole_under_side_force(mount: str, force_n: float) -> tuple[float, float, int]:
    """Displacement of the hole block under force_n along x, after release, and table contacts."""
    model, data = _peg_in_hole("large_circle", mount=mount)
    hole = model.body("hole").id
    for _ in range(_steps(model, 0.1)):
        mujoco.mj_step(model, data)
    x0 = data.xpos[hole][0]
    data.xfrc_applied[hole, 0] = force_n
    for _ in range(_steps(model, 1.0)):
        mujoco.mj_step(model, data)
    loaded = data.xpos[hole][0] - x0
    table = model.geom("table").id
    table_contacts = sum(1 for c in data.contact[: data.ncon] if table in (c.geom[0], c.geom[1]))
    data.xfrc_applied[hole, 0] = 0.0
    for _ in range(_steps(model, 1.0)):
        mujoco.mj_step(model, data)
    return float(loaded), float(data.xpos[hole][0] - x0), table_contacts


def test_compliant_mount_is_a_spring_and_rigid_mount_does_not_move() -> None:
    force = 4.0
    loaded, released, table_contacts = _hole_under_side_force("compliant", force)
    # The block carries the peg along; only the spring resists (no table friction).
    assert table_contacts == 0
    assert loaded == pytest.approx(force / COMPLIANT_MOUNT_STIFFNESS_N_M, rel=0.1)
    assert abs(released) < 0.05e-3
    loaded, released, _ = _hole_under_side_force("rigid", force)
    assert loaded == 0.0 and released == 0.0


# --- cost --------------------------------------------------------------------------------------
def _resting_cost_s_per_s(name: str, seconds: float = 1.0) -> float:
    model, data = _peg_in_hole(name)
    for _ in range(_steps(model, 0.1)):
        mujoco.mj_step(model, data)
    n = _steps(model, seconds)
    t0 = time.process_time()
    for _ in range(n):
        mujoco.mj_step(model, data)
    return (time.process_time() - t0) / seconds


@pytest.mark.parametrize("name", PEGS)
def test_resting_peg_is_cheap(name: str) -> None:
    # Seen on one core: 0.04 s per simulated second with 64 walls (circles, pear), 0.012 s with
    # the triangle's 15 and 0.004 s with the rectangle's 4: broad phase lets every wall box
    # through to a mesh-box test, ~1.2 us each per 2 ms step.
    cost = _resting_cost_s_per_s(name, 1.0)
    print(f"\n{name}: {cost:.3f} s per simulated second ({len(PEG_PROFILES[name].vertices)} walls)")
    assert cost < 0.5
