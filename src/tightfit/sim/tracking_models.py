"""Tracker object models (meshes in metres) of the workcell's pegs and hole blocks.

The perception code receives objects as meshes only; this module makes those meshes from the
same specs the workcell builds its bodies from (PegSpec, HoleSpec), so the model is what a CAD
file of the printed parts would give. It also finds each shape's rotational symmetries, which
the evaluation needs (a circle peg has no yaw, a rectangle is the same after a half turn).
"""
from __future__ import annotations

import numpy as np

from tightfit.geometry.insertion import fits_any_yaw, rotational_symmetry_order
from tightfit.geometry.profiles import Profile, get_profile
from tightfit.perception.models import CheckerTexture, ObjectModel, box_mesh, merge_meshes
from tightfit.robot.wam import rot_z
from tightfit.sim.objects import (HOLE_FLOOR_THICKNESS_M, HOLE_RGBA, PEG_COLOURS, PEG_HEIGHT_M,
                                  HoleSpec, PegSpec, prism_mesh, wall_offset_m)


def profile_symmetries(profile: Profile) -> tuple[list[np.ndarray], bool]:
    """Rotations about z that map the outline onto itself (and whether it is a circle)."""
    order = rotational_symmetry_order(profile)
    if fits_any_yaw(order):
        return [], True
    return [rot_z(2 * np.pi * k / order)[:3, :3] for k in range(1, order)], False


def peg_model(profile: Profile | str, height_m: float = PEG_HEIGHT_M, textured: bool = True) -> ObjectModel:
    """The peg's mesh (frame at the bottom-face centroid, z up) and its checker texture."""
    prof = get_profile(profile) if isinstance(profile, str) else profile
    spec = PegSpec(prof, height_m=height_m, textured=textured)
    verts, faces, tex = prism_mesh(spec.profile, spec.height_m)
    rgba = PEG_COLOURS.get(prof.name, (0.8, 0.5, 0.2, 1.0))
    syms, circ = profile_symmetries(prof)
    return ObjectModel(name=prof.name, vertices=verts, faces=faces, rgba=rgba, texcoords=tex,
                       texture=CheckerTexture(rgb1=tuple(rgba[:3])) if textured else None,
                       symmetries=tuple(syms), axis_symmetric=circ)


def hole_model(profile: Profile | str, clearance_m: float | None = None) -> ObjectModel:
    """The hole block's mesh: its wall boxes and floor, exactly as sim.objects.add_hole lays them."""
    prof = get_profile(profile) if isinstance(profile, str) else profile
    hole = HoleSpec(prof) if clearance_m is None else HoleSpec(prof, clearance_m=clearance_m)
    t = hole.wall_thickness_m
    inner = prof.offset(wall_offset_m(prof, hole.clearance_m))
    parts = []
    for i, n in enumerate(prof.edge_normals):
        p0, p1 = inner[i], inner[(i + 1) % len(inner)]
        tangent = (p1 - p0) / np.linalg.norm(p1 - p0)
        half_len = np.linalg.norm(p1 - p0) / 2 + t
        centre = (p0 + p1) / 2 + n * t / 2
        ang = np.arctan2(tangent[1], tangent[0])
        parts.append(box_mesh(np.array([half_len, t / 2, hole.depth_m / 2]),
                              np.array([centre[0], centre[1], hole.depth_m / 2]), rot_z(ang)[:3, :3]))
    reach = float(np.max(np.linalg.norm(inner, axis=1))) + 2 * t
    parts.append(box_mesh(np.array([reach, reach, HOLE_FLOOR_THICKNESS_M / 2]),
                          np.array([0.0, 0.0, -HOLE_FLOOR_THICKNESS_M / 2])))
    verts, faces = merge_meshes(parts)
    syms, circ = profile_symmetries(prof)
    # The square floor limits the block's symmetry to what the square shares with the outline.
    square = [rot_z(np.pi / 2 * k)[:3, :3] for k in (1, 2, 3)]
    if circ:
        syms = square
    else:
        syms = [S for S in syms if any(np.allclose(S, Q, atol=1e-6) for Q in square)]
    return ObjectModel(name=f"{prof.name}_hole", vertices=verts, faces=faces, rgba=tuple(HOLE_RGBA),
                       symmetries=tuple(syms), axis_symmetric=False)


def workcell_models(peg: Profile | str) -> tuple[ObjectModel, ObjectModel]:
    """(peg model, hole model) for one workcell task."""
    return peg_model(peg), hole_model(peg)


TRAINING_PEGS = ("small_circle", "large_circle", "pear", "triangle", "rectangle")


def random_outline(rng: np.random.Generator, name: str) -> Profile:
    """A random convex outline 25-60 mm across (irregular: never a regular polygon)."""
    from scipy.spatial import ConvexHull

    while True:
        n = int(rng.integers(6, 14))
        a, b = rng.uniform(0.012, 0.03, 2)
        th = rng.uniform(0, 2 * np.pi, n)
        pts = np.column_stack([a * np.cos(th), b * np.sin(th)]) * rng.uniform(0.8, 1.0, (n, 1))
        hull = pts[ConvexHull(pts).vertices]
        try:
            return Profile.from_outline(name, hull)
        except ValueError:
            continue


def hexagon_profile(across_flats_m: float = 0.04) -> Profile:
    """The unseen test object: a regular hexagon (no regular polygon is in the training set)."""
    r = across_flats_m / np.sqrt(3.0)
    th = np.arange(6) * np.pi / 3
    return Profile.from_outline("hexagon", np.column_stack([r * np.cos(th), r * np.sin(th)]))


def training_models(n_random: int = 8, seed: int = 0) -> list[ObjectModel]:
    """The objects the default network is trained on: the five pegs, their holes and a few
    random convex prisms (for generalisation to outlines it never saw)."""
    models = [m for p in TRAINING_PEGS for m in workcell_models(p)]
    rng = np.random.default_rng([seed, 77])
    for i in range(n_random):
        prof = random_outline(rng, f"random{i}")
        models.append(peg_model(prof, height_m=float(rng.uniform(0.04, 0.09))))
    return models
