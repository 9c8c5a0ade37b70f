"""Pegs (extruded convex profiles) and holes (thin box walls around the offset profile).

Frames: a peg's body frame has its origin at the centroid of its bottom face, z along the
extrusion. A hole's body frame has its origin at the centre of the hole floor's top surface,
z up, so a fully seated peg has the hole's frame. MuJoCo collides meshes by their convex hull,
which is why the hole is made of one box per edge instead of a mesh with a cavity.
"""
from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from tightfit.errors import TightfitError
from tightfit.geometry.profiles import Profile
from tightfit.sim.physics import stiffen_geom

DEFAULT_CLEARANCE_M = 0.25e-3  # total: hole width minus peg width (paper: < 0.25 mm)
PEG_HEIGHT_M = 0.070
HOLE_DEPTH_M = 0.025
HOLE_WALL_THICKNESS_M = 0.010
HOLE_FLOOR_THICKNESS_M = 0.010
PEG_DENSITY_KG_M3 = 700.0  # 3-D printed PLA at partial infill (choice)
PEG_FRICTION = 0.4  # PLA on PLA (choice)
# Contact parameters for peg, walls and floor, tuned on the tests in tests/test_objects.py (10 N
# side push on a seated peg, 12-24 directions, step and ramped loads, 2 ms implicitfast).
# A contact's static penetration is about (1 - d) a0 / (d^2 k n), a0 = free acceleration
# (130-290 m/s^2 for these 35-80 g pegs at 10 N), k = 1 / (tc dampratio)^2, n = contact points.
# - physics.stiffen_geom alone (d 0.95-0.99, dampratio 1): the triangle and rectangle, with 2-4
#   points per face, sank 0.05-0.09 mm into a wall and 0.03-0.06 mm into the floor.
# - d 0.99-0.999 with dampratio 1: 0.01-0.03 mm, but a peg tipping against the rim rebounded
#   off the spring term, rattled between opposite walls and climbed up to 10 mm out of the hole
#   (contact forces of 10^4 N); d up to 0.9995 made it worse.
# - d 0.993-0.998 with dampratio 1.5: the spring (k) is 2.25x softer, so less rebound; the higher
#   impedance makes up the static stiffness. Ramped loads: 0.007-0.035 mm; step loads: up to
#   0.051 mm and the peg rises at most ~1.3 mm while it rattles, then settles.
# The time constant stays at 4 ms: MuJoCo clamps it to at least two 2 ms steps anyway.
PEG_HOLE_SOLREF = (0.004, 1.5)
PEG_HOLE_SOLIMP = (0.993, 0.998, 0.0002, 0.5, 2.0)
HOLE_WALLS_MASS_KG = 0.2  # shared by all wall boxes, so the block's mass does not depend on the edge count
HOLE_FLOOR_MASS_KG = 0.3
# Compliant mount ("box-mounted hole"): the hole block rides on springs in x, y and yaw.
COMPLIANT_MOUNT_STIFFNESS_N_M = 2000.0
COMPLIANT_MOUNT_DAMPING_NS_M = 20.0
COMPLIANT_MOUNT_YAW_STIFFNESS_NM_RAD = 5.0
COMPLIANT_MOUNT_YAW_DAMPING_NMS_RAD = 0.05
COMPLIANT_MOUNT_RANGE_M = 0.01
# The compliant block's floor stops this far above its nominal underside: the springs carry it,
# and a floor resting on the table would add table friction that holds it off centre.
COMPLIANT_FLOOR_LIFT_M = 0.001

PEG_COLOURS = {
    "small_circle": (0.85, 0.25, 0.2, 1.0),
    "large_circle": (0.2, 0.45, 0.85, 1.0),
    "pear": (0.3, 0.7, 0.3, 1.0),
    "triangle": (0.9, 0.7, 0.15, 1.0),
    "rectangle": (0.6, 0.3, 0.75, 1.0),
}
HOLE_RGBA = (0.55, 0.55, 0.58, 1.0)


class GeometryError(TightfitError, ValueError):
    """Bad peg or hole parameters (clearance <= 0, non-positive depth...)."""


@dataclass(frozen=True)
class PegSpec:
    """What is needed to build one peg."""

    profile: Profile
    height_m: float = PEG_HEIGHT_M
    textured: bool = True
    density_kg_m3: float = PEG_DENSITY_KG_M3

    def __post_init__(self) -> None:
        if not (0.01 <= self.height_m <= 0.3):
            raise GeometryError(f"peg height {self.height_m} m outside 0.01-0.3 m (metres expected)")
        if not (50.0 <= self.density_kg_m3 <= 20000.0):
            raise GeometryError(f"peg density {self.density_kg_m3} kg/m^3 outside 50-20000 (kg/m^3 expected)")


@dataclass(frozen=True)
class HoleSpec:
    """What is needed to build one hole for a profile."""

    profile: Profile
    clearance_m: float = DEFAULT_CLEARANCE_M
    depth_m: float = HOLE_DEPTH_M
    wall_thickness_m: float = HOLE_WALL_THICKNESS_M
    mount: str = "rigid"  # or "compliant"

    def __post_init__(self) -> None:
        if not np.isfinite(self.clearance_m) or self.clearance_m <= 0:
            raise GeometryError(f"hole clearance must be > 0 m, got {self.clearance_m}")
        if self.clearance_m > 0.005:
            raise GeometryError(f"hole clearance {self.clearance_m} m is over 5 mm: metres expected")
        # `not (x >= lo)` also catches NaN.
        if not (self.depth_m >= 0.02):
            raise GeometryError(f"hole depth {self.depth_m} m is under the 20 mm minimum")
        if self.depth_m > 0.3:
            raise GeometryError(f"hole depth {self.depth_m} m is over 0.3 m: metres expected")
        if not (0.001 <= self.wall_thickness_m <= 0.1):
            raise GeometryError(f"hole wall thickness {self.wall_thickness_m} m outside 1-100 mm")
        if self.mount not in ("rigid", "compliant"):
            raise GeometryError(f"unknown hole mount {self.mount!r}; use 'rigid' or 'compliant'")


def prism_mesh(profile: Profile, height_m: float) -> tuple[NDArray, NDArray, NDArray]:
    """Vertices, faces and per-vertex texture coordinates of the extruded profile.

    Side vertices are duplicated from the cap vertices so the sides can carry a wrap-around
    texture (u along the perimeter, v up the height).
    """
    v2 = profile.vertices
    n = len(v2)
    perim = np.concatenate([[0.0], np.cumsum(profile.edge_lengths)])
    u = perim / perim[-1]
    ring = np.vstack([v2, v2[:1]])  # n+1 points, seam duplicated
    bottom_side = np.column_stack([ring, np.zeros(n + 1)])
    top_side = np.column_stack([ring, np.full(n + 1, height_m)])
    bottom_cap = np.column_stack([v2, np.zeros(n)])
    top_cap = np.column_stack([v2, np.full(n, height_m)])
    verts = np.vstack([bottom_side, top_side, bottom_cap, top_cap])
    span = float(np.max(np.ptp(v2, axis=0)))
    tex = np.vstack([
        np.column_stack([u, np.zeros(n + 1)]),
        np.column_stack([u, np.ones(n + 1)]),
        (v2 - v2.min(axis=0)) / span,
        (v2 - v2.min(axis=0)) / span,
    ])
    faces = []
    for i in range(n):
        b0, b1, t0, t1 = i, i + 1, n + 1 + i, n + 2 + i
        faces += [(b0, b1, t1), (b0, t1, t0)]
    base_b, base_t = 2 * (n + 1), 2 * (n + 1) + n
    for i in range(1, n - 1):
        faces.append((base_b, base_b + i + 1, base_b + i))  # bottom faces down
        faces.append((base_t, base_t + i, base_t + i + 1))
    return verts, np.asarray(faces, dtype=int), tex


def add_peg(spec: mujoco.MjSpec, peg: PegSpec, name: str, pos_m=(0.0, 0.0, 0.0),
            quat=(1.0, 0.0, 0.0, 0.0), free: bool = True) -> mujoco.MjsBody:
    """Add a peg body (with a free joint unless free=False) under the world body."""
    verts, faces, tex = prism_mesh(peg.profile, peg.height_m)
    mesh = spec.add_mesh(name=f"{name}_mesh")
    mesh.uservert = verts.ravel().tolist()
    mesh.userface = faces.ravel().tolist()
    mesh.usertexcoord = tex.ravel().tolist()
    rgba = PEG_COLOURS.get(peg.profile.name, (0.8, 0.5, 0.2, 1.0))
    mat = spec.add_material(name=f"{name}_mat")
    if peg.textured:
        texture = spec.add_texture(name=f"{name}_tex", type=mujoco.mjtTexture.mjTEXTURE_2D,
                                   builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, width=256, height=256,
                                   rgb1=rgba[:3], rgb2=[0.95, 0.95, 0.95])
        mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = texture.name
        mat.texrepeat = [4, 2]
    else:
        mat.rgba = list(rgba)
    body = spec.worldbody.add_body(name=name, pos=list(pos_m), quat=list(quat))
    if free:
        body.add_freejoint(name=f"{name}_free")
    # MuJoCo recentres a mesh on its centre of mass and principal axes and moves the geom frame
    # to match, so the body frame stays at the bottom-face centroid (checked by the tests).
    geom = body.add_geom(name=f"{name}_geom", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh.name,
                         material=mat.name, density=peg.density_kg_m3,
                         friction=[PEG_FRICTION, 0.005, 0.0001])
    _stiffen(geom)
    return body


def add_hole(spec: mujoco.MjSpec, hole: HoleSpec, name: str, pos_m=(0.0, 0.0, 0.0),
             yaw_rad: float = 0.0) -> mujoco.MjsBody:
    """Add a hole block whose frame (floor centre, z up) is at pos_m with the given yaw.

    Each edge of the profile offset outward by clearance/2 gets one wall box whose inner face
    lies exactly on that edge; boxes run past the vertices so corners close (for a convex
    outline the overrun stays outside the neighbouring wall's line).
    """
    quat = [np.cos(yaw_rad / 2), 0.0, 0.0, np.sin(yaw_rad / 2)]
    body = spec.worldbody.add_body(name=name, pos=list(pos_m), quat=quat)
    if hole.mount == "compliant":
        _add_compliant_mount(body, name)
    t = hole.wall_thickness_m
    inner = hole.profile.offset(wall_offset_m(hole.profile, hole.clearance_m))
    normals = hole.profile.edge_normals
    wall_mass = HOLE_WALLS_MASS_KG / len(normals)
    for i, n in enumerate(normals):
        p0, p1 = inner[i], inner[(i + 1) % len(inner)]
        tangent = (p1 - p0) / np.linalg.norm(p1 - p0)
        half_len = np.linalg.norm(p1 - p0) / 2 + t
        centre = (p0 + p1) / 2 + n * t / 2
        ang = np.arctan2(tangent[1], tangent[0])
        g = body.add_geom(name=f"{name}_wall{i}", type=mujoco.mjtGeom.mjGEOM_BOX,
                          size=[half_len, t / 2, hole.depth_m / 2],
                          pos=[centre[0], centre[1], hole.depth_m / 2],
                          quat=[np.cos(ang / 2), 0.0, 0.0, np.sin(ang / 2)],
                          rgba=list(HOLE_RGBA), friction=[PEG_FRICTION, 0.005, 0.0001], mass=wall_mass)
        _stiffen(g)
    reach = float(np.max(np.linalg.norm(inner, axis=1))) + 2 * t
    floor_t = HOLE_FLOOR_THICKNESS_M - (COMPLIANT_FLOOR_LIFT_M if hole.mount == "compliant" else 0.0)
    floor = body.add_geom(name=f"{name}_floor", type=mujoco.mjtGeom.mjGEOM_BOX,
                          size=[reach, reach, floor_t / 2], pos=[0.0, 0.0, -floor_t / 2],
                          rgba=list(HOLE_RGBA), friction=[PEG_FRICTION, 0.005, 0.0001],
                          mass=HOLE_FLOOR_MASS_KG)
    _stiffen(floor)
    return body


def _stiffen(geom: mujoco.MjsGeom) -> None:
    """The contact parameters pegs and holes need (stiffer than physics.stiffen_geom's).

    MuJoCo averages solref/solimp of the two geoms in a contact, so a peg touching a
    fingertip or the table gets a mix of these and the other geom's values.
    """
    stiffen_geom(geom)
    geom.solref = list(PEG_HOLE_SOLREF)
    geom.solimp = list(PEG_HOLE_SOLIMP)


def wall_offset_m(profile: Profile, clearance_m: float) -> float:
    """How far each wall moves out from the peg's edge so that hole width minus peg width,
    the smallest over the wall normals, equals clearance_m.

    Widths grow linearly with the edge offset: by 2x for parallel opposite walls, by 3x across
    an equilateral triangle (wall to opposite corner), so the offset is clearance / growth.
    """
    probe = 1e-4
    grown = Profile(profile.name, profile.offset(probe))
    growth = min(grown.width(n) - profile.width(n) for n in profile.edge_normals) / probe
    return clearance_m / growth


def _add_compliant_mount(body: mujoco.MjsBody, name: str) -> None:
    """Springs in x, y and yaw under the hole block, like a hole mounted on a soft box."""
    for axis, label in (((1, 0, 0), "x"), ((0, 1, 0), "y")):
        body.add_joint(name=f"{name}_mount_{label}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=list(axis),
                       stiffness=COMPLIANT_MOUNT_STIFFNESS_N_M, damping=COMPLIANT_MOUNT_DAMPING_NS_M,
                       range=[-COMPLIANT_MOUNT_RANGE_M, COMPLIANT_MOUNT_RANGE_M], limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                       armature=0.01)
    body.add_joint(name=f"{name}_mount_yaw", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1],
                   stiffness=COMPLIANT_MOUNT_YAW_STIFFNESS_NM_RAD, damping=COMPLIANT_MOUNT_YAW_DAMPING_NMS_RAD,
                   armature=0.001)


# --- measurements on the compiled model (used by `tightfit describe` and the tests) ---------
def _geom_pose_in_body(model: mujoco.MjModel, gid: int) -> tuple[NDArray, NDArray]:
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, model.geom_quat[gid])
    return model.geom_pos[gid].copy(), R.reshape(3, 3)


def hole_inner_polygon(model: mujoco.MjModel, hole_name: str) -> NDArray[np.float64]:
    """The hole's inner outline in its body frame, intersected from the compiled wall boxes."""
    lines = []
    i = 0
    while (gid := mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{hole_name}_wall{i}")) >= 0:
        pos, R = _geom_pose_in_body(model, gid)
        n_out = -R[:2, 1]  # box local y points inward (tangent turned left on a CCW outline)
        half_t = model.geom_size[gid][1]
        inner_face = pos[:2] - n_out * half_t
        lines.append((n_out, float(n_out @ inner_face)))
        i += 1
    if not lines:
        raise KeyError(f"no hole named {hole_name!r} in the model")
    verts = []
    for k in range(len(lines)):
        (n0, c0), (n1, c1) = lines[k - 1], lines[k]
        verts.append(np.linalg.solve(np.array([n0, n1]), np.array([c0, c1])))
    return np.asarray(verts)


def peg_hull_vertices(model: mujoco.MjModel, peg_name: str) -> NDArray[np.float64]:
    """The peg's compiled collision vertices in its body frame."""
    gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{peg_name}_geom")
    if gid < 0:
        raise KeyError(f"no peg named {peg_name!r} in the model")
    mid = model.geom_dataid[gid]
    start, count = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
    v = model.mesh_vert[start:start + count]
    pos, R = _geom_pose_in_body(model, gid)
    return v @ R.T + pos


def measure_clearance_m(model: mujoco.MjModel, hole_name: str, peg_name: str) -> float:
    """Hole width minus peg width, the smallest over the wall normals, from the compiled model."""
    hole = hole_inner_polygon(model, hole_name)
    peg = peg_hull_vertices(model, peg_name)[:, :2]
    # Widths (extent along a direction) do not depend on where the peg sits, only on its yaw,
    # which both outlines share here since each is taken in its own body frame.
    best = np.inf
    for k in range(len(hole)):
        e = hole[(k + 1) % len(hole)] - hole[k]
        u = np.array([e[1], -e[0]]) / np.linalg.norm(e)
        w_hole = np.ptp(hole @ u)
        w_peg = np.ptp(peg @ u)
        best = min(best, w_hole - w_peg)
    return float(best)


def measure_hole_depth_m(model: mujoco.MjModel, hole_name: str) -> float:
    """Height of the hole's walls above its floor, from the compiled model."""
    gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{hole_name}_wall0")
    return float(2 * model.geom_size[gid][2])
