"""Contact-physics measurements of a peg in its hole (penetration under a side load).

Used by the tests and by benchmarks/workcell.py, so both measure the same thing.
"""
from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from tightfit.geometry.profiles import PEG_PROFILES
from tightfit.sim.objects import HOLE_FLOOR_THICKNESS_M, HoleSpec, PegSpec, add_hole, add_peg
from tightfit.sim.physics import apply_default_options

MAX_WALL_PENETRATION_M = 0.05e-3  # the requirement (issue 2)


def _steps(model: mujoco.MjModel, seconds: float) -> int:
    return int(round(seconds / model.opt.timestep))


def _table_spec() -> mujoco.MjSpec:
    spec = mujoco.MjSpec()
    apply_default_options(spec)
    # Table top at z = 0, like the workcell's (same friction and solref).
    table = spec.worldbody.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.3, 0.3, 0.02],
                                    pos=[0.0, 0.0, -0.02], friction=[0.6, 0.005, 0.0001])
    table.solref = [0.004, 1.0]
    return spec


def peg_in_hole(name: str, mount: str = "rigid") -> tuple[mujoco.MjModel, mujoco.MjData]:
    """A free peg standing on the floor of its hole (the hole frame is the seated peg frame)."""
    prof = PEG_PROFILES[name]
    spec = _table_spec()
    add_hole(spec, HoleSpec(prof, mount=mount), "hole", pos_m=(0.0, 0.0, HOLE_FLOOR_THICKNESS_M))
    add_peg(spec, PegSpec(prof), "peg", pos_m=(0.0, 0.0, HOLE_FLOOR_THICKNESS_M))
    model = spec.compile()
    return model, mujoco.MjData(model)


def max_penetration_m(data: mujoco.MjData) -> float:
    return max([-c.dist for c in data.contact[: data.ncon]] + [0.0])


@dataclass
class PushResult:
    penetration_m: float  # deepest contact over the last 0.2 s of the hold
    wall_force_n: float  # sum of wall contact normal forces at the end
    max_peg_z_m: float  # highest the peg's bottom-centre got above the hole floor while pushed


def push_against_wall(name: str, angle_deg: float, force_n: float = 10.0, ramp_s: float = 0.05,
                       hold_s: float = 0.5) -> PushResult:
    """Settle a seated peg, then push its centre of mass sideways with force_n.

    The force rises over ramp_s, as a hand or arm would load it. Applied as a step (ramp_s=0)
    the peg (35-80 g, so 130-290 m/s^2) arrives at the wall at ~0.1-0.5 m/s and moves v*dt into
    it within one 2 ms step before the contact acts; see test_wall_penetration_step_load.
    """
    model, data = peg_in_hole(name)
    peg = model.body("peg").id
    for _ in range(_steps(model, 0.2)):
        mujoco.mj_step(model, data)
    direction = np.array([np.cos(np.deg2rad(angle_deg)), np.sin(np.deg2rad(angle_deg)), 0.0])
    n_ramp, n_hold = _steps(model, ramp_s), _steps(model, hold_s)
    deepest, highest = 0.0, -np.inf
    for k in range(n_ramp + n_hold):
        data.xfrc_applied[peg, :3] = force_n * min(1.0, k / max(n_ramp, 1)) * direction
        mujoco.mj_step(model, data)
        highest = max(highest, data.xpos[peg][2] - HOLE_FLOOR_THICKNESS_M)
        if k >= n_ramp + n_hold - _steps(model, 0.2):
            deepest = max(deepest, max_penetration_m(data))
    wall_force = 0.0
    f = np.zeros(6)
    for i in range(data.ncon):
        g = data.contact[i].geom
        if any(model.geom(int(x)).name.startswith("hole_wall") for x in g):
            mujoco.mj_contactForce(model, data, i, f)
            wall_force += f[0]
    return PushResult(deepest, wall_force, float(highest))




def measure_wall_penetration_m(name: str, side_force_n: float = 10.0, n_directions: int = 12) -> float:
    """Deepest contact penetration of a seated peg pushed sideways, over n_directions pushes."""
    if name not in PEG_PROFILES:
        raise KeyError(f"unknown peg {name!r}")
    return max(push_against_wall(name, a, side_force_n).penetration_m
               for a in np.linspace(0.0, 360.0, n_directions, endpoint=False))
