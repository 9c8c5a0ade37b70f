"""Evaluation on the simulated hand: equilibrium model vs simulation, and transfer of g.

Ground truth (fingertip centres, peg pose) is read from the simulation here and only here; g is
given nothing but the desired rotation rate.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from tightfit.geometry.profiles import PEG_PROFILES, Profile
from tightfit.handmodel.equilibrium import HandModel
from tightfit.handmodel.geometry import contact_points, object_frame, rotation_log
from tightfit.handmodel.policy import HandPolicy
from tightfit.handmodel.simrig import PEG_YAW_RAD, GraspSetup, HandRig
from tightfit.robot import openhand as oh

CONTROL_DT_S = 0.05
DIRECTIONS = 8
RATES_RAD_S = (0.1, 0.2, 0.3)  # commanded |Xdot_xy|: about 6, 11 and 17 deg/s


def unseen_profiles() -> dict[str, Profile]:
    """Outlines that are none of the paper's pegs (the data holds no outlines at all)."""
    t6 = np.arange(6) * np.pi / 3 + np.pi / 6
    t5 = np.arange(5) * 2 * np.pi / 5
    t = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    return {
        "hexagon": Profile.from_outline("hexagon", 0.024 * np.c_[np.cos(t6), np.sin(t6)]),
        "pentagon": Profile.from_outline("pentagon", 0.022 * np.c_[np.cos(t5), np.sin(t5)]),
        "ellipse": Profile.from_outline("ellipse", np.c_[0.024 * np.cos(t), 0.017 * np.sin(t)]),
    }


def validation_setups() -> list[tuple[str, GraspSetup]]:
    """24 grasps: 5 pegs and 3 other outlines, each centred, 5 mm off centre, and squeezed less."""
    profiles = {**{k: (v, PEG_YAW_RAD[k]) for k, v in PEG_PROFILES.items()},
                **{k: (v, 0.0) for k, v in unseen_profiles().items()}}
    out = []
    for name, (prof, yaw) in profiles.items():
        out.append((f"{name}", GraspSetup(prof, yaw)))
        out.append((f"{name}+5mm_x", GraspSetup(prof, yaw, offset_m=(0.005, 0.0))))
        out.append((f"{name}_squeeze0.18", GraspSetup(prof, yaw, squeeze_rad=0.18)))
    return out


def equilibrium_vs_sim(setups: list[tuple[str, GraspSetup]] | None = None,
                       rotation_rad: float = 0.05) -> dict:
    """Fingertip centres: model vs simulation, at the grasp command and at +-rotation commands.

    The model is given the triangle the simulated fingertips formed at first settle and the
    same commands; it predicts where the fingertips are.
    """
    setups = setups or validation_setups()
    rows = []
    for name, setup in setups:
        rig = HandRig(setup)
        cmd = rig.grasp_and_lift()
        tips = rig.fingertips_in_palm()
        if not rig.holding():
            rows.append({"grasp": name, "held": False})
            continue
        model = HandModel.from_centres(tips)
        eq = model.solve(cmd)
        err_grasp = float(np.linalg.norm(eq.centres - tips, axis=1).max())
        errs = []
        for axis in "xy":
            for sign in (1.0, -1.0):
                a = oh.rotation_command(cmd, axis, sign * rotation_rad)
                rig.hand.set_actuators(a, 0.2)
                rig.step(100)
                sim = rig.fingertips_in_palm()
                errs.append(float(np.linalg.norm(model.solve(a, eq.q).centres - sim, axis=1).max()))
                rig.hand.set_actuators(cmd, 0.2)
                rig.step(100)
        rows.append({"grasp": name, "held": True, "grasp_error_mm": err_grasp * 1e3,
                     "rotation_error_mm_max": max(errs) * 1e3, "rotation_error_mm_mean": float(np.mean(errs)) * 1e3})
    held = [r for r in rows if r["held"]]
    return {"grasps": len(held), "max_fingertip_error_mm": max(r["grasp_error_mm"] for r in held),
            "mean_fingertip_error_mm": float(np.mean([r["grasp_error_mm"] for r in held])),
            "rotation_command_rad": rotation_rad,
            "rotation_max_fingertip_error_mm": max(r["rotation_error_mm_max"] for r in held),
            "rotation_mean_fingertip_error_mm": float(np.mean([r["rotation_error_mm_mean"] for r in held])),
            "rows": rows}


@dataclass(frozen=True)
class TransferTrial:
    peg: str
    direction_rad: float
    rate_rad_s: float
    achieved_xy_rad: NDArray[np.float64]  # rotation over the trial about X_0's x, y
    achieved_z_rad: float
    cosine: float
    held: bool


def transfer_trial(policy: HandPolicy, setup: GraspSetup, name: str, direction_rad: float, rate_rad_s: float,
                   duration_s: float = 1.0) -> TransferTrial:
    """Fresh grasp, then a_dot = g(desired) for duration_s; rotation measured from ground truth."""
    rig = HandRig(setup)
    rig.grasp_and_lift()
    X0 = object_frame(contact_points(rig.fingertips_in_palm()))
    _, R0 = rig.peg_in_palm()
    desired = rate_rad_s * np.array([np.cos(direction_rad), np.sin(direction_rad)])
    for _ in range(int(round(duration_s / CONTROL_DT_S))):
        rig.hand.actuate(policy(desired), CONTROL_DT_S)  # open loop: g sees only the desired rate
    _, R1 = rig.peg_in_palm()
    Rx = X0[:3, :3]
    w = rotation_log(Rx.T @ (R1 @ R0.T) @ Rx)
    u = desired / np.linalg.norm(desired)
    n = np.linalg.norm(w[:2])
    cos = float(w[:2] @ u / n) if n > 1e-9 else 0.0
    return TransferTrial(name, direction_rad, rate_rad_s, w[:2], float(w[2]), cos, rig.holding())


def transfer(policy: HandPolicy, pegs: dict[str, GraspSetup] | None = None, rates=RATES_RAD_S,
             directions: int = DIRECTIONS, progress: bool = False) -> dict:
    """The transfer table: per peg, cosine over `directions` directions and achieved rate per rate."""
    if pegs is None:
        pegs = {k: GraspSetup(v, PEG_YAW_RAD[k]) for k, v in PEG_PROFILES.items()}
        pegs["hexagon (unseen outline)"] = GraspSetup(unseen_profiles()["hexagon"])
    from tqdm import tqdm

    table: dict[str, dict] = {}
    jobs = [(n, s, d, r) for n, s in pegs.items() for r in rates for d in np.arange(directions) * 2 * np.pi / directions]
    trials = [transfer_trial(policy, s, n, d, r) for n, s, d, r in tqdm(jobs, disable=not progress, desc="transfer")]
    for name in pegs:
        mine = [t for t in trials if t.peg == name]
        cos = np.array([t.cosine for t in mine])
        per_rate = {}
        for r in rates:
            sel = [t for t in mine if t.rate_rad_s == r]
            per_rate[f"{np.degrees(r):.1f}"] = {
                "achieved_deg_s_mean": float(np.degrees(np.mean([np.linalg.norm(t.achieved_xy_rad) for t in sel]))),
                "mean_cos": float(np.mean([t.cosine for t in sel])),
                "fraction_cos_ge_0_8": float(np.mean([t.cosine >= 0.8 for t in sel])),
                "z_deg_mean_abs": float(np.degrees(np.mean([abs(t.achieved_z_rad) for t in sel])))}
        achieved = [per_rate[k]["achieved_deg_s_mean"] for k in per_rate]
        table[name] = {"directions": directions, "trials": len(mine), "fraction_cos_ge_0_8": float(np.mean(cos >= 0.8)),
                       "mean_cos": float(cos.mean()), "min_cos": float(cos.min()),
                       "held_all": bool(all(t.held for t in mine)),
                       "rate_grows_with_command": bool(np.all(np.diff(achieved) > 0)), "per_rate_deg_s": per_rate}
    all_cos = np.array([t.cosine for t in trials])
    return {"table": table, "rates_deg_s": [float(np.degrees(r)) for r in rates],
            "overall_fraction_cos_ge_0_8": float(np.mean(all_cos >= 0.8)), "overall_mean_cos": float(all_cos.mean()),
            "trials": [{"peg": t.peg, "direction_deg": float(np.degrees(t.direction_rad)),
                        "rate_deg_s": float(np.degrees(t.rate_rad_s)), "cos": t.cosine,
                        "achieved_xy_deg": np.degrees(t.achieved_xy_rad).round(3).tolist(),
                        "achieved_z_deg": float(np.degrees(t.achieved_z_rad)), "held": t.held} for t in trials]}
