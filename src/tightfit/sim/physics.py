"""Physics options shared by every simulated scene (workcell and standalone test scenes).

The values were checked on this kind of machine (docs/workcell.md, "Stiff contacts"): elliptic cones with a high impratio
and stiff contacts keep wall penetration of a 0.25 mm clearance hole at hundredths of a
millimetre; noslip iterations stop a held peg from creeping in the grasp.
"""
from __future__ import annotations

import mujoco

TIMESTEP_S = 0.002
IMPRATIO = 10.0
NOSLIP_ITERATIONS = 10
# Stiff contacts for everything that touches the peg (solref timeconst, dampratio; solimp).
CONTACT_SOLREF = (0.004, 1.0)
CONTACT_SOLIMP = (0.95, 0.99, 0.0002, 0.5, 2.0)


def apply_default_options(spec: mujoco.MjSpec, timestep_s: float = TIMESTEP_S) -> None:
    """Set the solver, integrator and contact options every tightfit scene uses."""
    spec.compiler.degree = False  # all angles in radians, set explicitly (MjSpec default varies)
    spec.option.timestep = timestep_s
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = IMPRATIO
    spec.option.noslip_iterations = NOSLIP_ITERATIONS
    # Multi-contact convex collision is on by default in MuJoCo 4 (mjDSBL_MULTICCD unset): keep it.
    spec.option.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_MULTICCD)
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 960


def stiffen_geom(geom: mujoco.MjsGeom) -> None:
    """Give a geom the stiff contact parameters used for pegs, holes and fingertips."""
    geom.solref = list(CONTACT_SOLREF)
    geom.solimp = list(CONTACT_SOLIMP)
