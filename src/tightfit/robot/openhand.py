"""Constants and kinematics of the underactuated 3-finger hand (a Yale OpenHand Model O).

This module is the single source of the hand's numbers: the MuJoCo model (`tightfit.sim.hand`)
is built from them, and the energy-based equilibrium model (`tightfit.handmodel`) and the
controller reason with them. No MuJoCo here.

The Model O's link lengths, pulley radii and spring constants are not published; every number
below is our choice (docs/facts.md), sized like the real hand and tuned in simulation so that the
hand holds the paper's five pegs at the fingertips (no measurable creep) and rolls them about
palm x and y by more than 20 deg each way before a fingertip lets go (the real Model O's
in-hand workspace is about 20 deg: the simulated hand is somewhat more dexterous).

Frames
------
Palm frame: origin at the centre of the palm's front face (the face the fingers stand on);
z out of the palm along the fingers' approach direction (toward the object); x from the thumb
toward the two fingers; y = z cross x. The hand mounts on the arm flange with palm z = flange z
and its back face on the flange: the palm frame is the flange frame moved PALM_THICKNESS_M
along z.

Fingers: finger 0 is the thumb (at -x), finger 1 the finger at +y, finger 2 the finger at -y
(both at +x). The spread of the two fingers is fixed (as in the paper) in the tri-radial
position: the three proximal joints lie on a circle of radius BASE_RADIUS_M around the palm
origin, 120 deg apart, and each finger closes toward the palm's z axis.

Finger frame i: origin on the proximal joint axis; x the closing direction (horizontal, toward
the palm's z axis); z = palm z; y = z cross x is the direction of both joint axes. A positive
joint angle closes the finger (turns it from +z toward +x). At q = 0 (the open hard stops, which
are also the springs' rest angles) the straight finger leans outward by PROXIMAL_SPLAY_RAD.

Model (paper, section III-B), with q measured from the open stops:
  tendon:  r_a * a = r_p * q_p + r_d * q_d   (a: actuator pulley angle; the tendon only pulls,
           so a finger pushed further closed than a allows goes slack)
  springs: E = 1/2 k_p (q_p - q_p0)^2 + 1/2 k_d (q_d - q_d0)^2   with q_p0 = q_d0 = 0.
"""
from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

N_FINGERS = 3
THUMB, FINGER_POS_Y, FINGER_NEG_Y = 0, 1, 2

# --- palm -----------------------------------------------------------------------------------
PALM_HALF_SIZE_M = (0.065, 0.060)  # half extents along palm x and y (a 130 x 120 mm base)
PALM_THICKNESS_M = 0.030  # flange to palm front face, along palm z
# The proximal joint axes stand this far in front of the palm face (knuckle blocks), so that a
# finger closing from its splayed rest clears the palm.
KNUCKLE_HEIGHT_M = 0.015

# --- finger bases (palm frame) ----------------------------------------------------------------
BASE_RADIUS_M = 0.056  # proximal joints on a circle of this radius around palm z
# Angle of the two fingers' bases from palm +x (the thumb is at 180 deg): 60 deg = tri-radial.
FINGER_SPREAD_RAD = np.pi / 3
_BASE_ANGLES_RAD = np.array([np.pi, FINGER_SPREAD_RAD, -FINGER_SPREAD_RAD])
FINGER_BASE_POS_M: NDArray[np.float64] = np.stack([
    BASE_RADIUS_M * np.cos(_BASE_ANGLES_RAD),
    BASE_RADIUS_M * np.sin(_BASE_ANGLES_RAD),
    np.full(N_FINGERS, KNUCKLE_HEIGHT_M),
], axis=1)
# Yaw of each finger frame about palm z (the angle of its closing direction from palm +x): every
# finger closes toward the palm axis.
FINGER_BASE_YAW_RAD: NDArray[np.float64] = _BASE_ANGLES_RAD + np.pi
# Straight fingers at their open stops lean outward this much from palm z (a wide approach, and
# the distal links curl far in at a fingertip grasp, which is what makes in-hand rolling work).
PROXIMAL_SPLAY_RAD = 0.35

# --- links ----------------------------------------------------------------------------------
PROXIMAL_LENGTH_M = 0.065  # proximal joint axis to distal joint axis
DISTAL_LENGTH_M = 0.045  # distal joint axis to the fingertip sphere's centre
FINGERTIP_RADIUS_M = 0.010  # rounded fingertips (the paper's change to the open-source design)
DISTAL_LINK_LENGTH_M = DISTAL_LENGTH_M + FINGERTIP_RADIUS_M  # overall: 55 mm
PROXIMAL_LINK_RADIUS_M = 0.009  # capsule radii: fingers ~18 mm wide
DISTAL_LINK_RADIUS_M = 0.008
PALM_MASS_KG = 0.36  # base, four motors and electronics
PROXIMAL_MASS_KG = 0.045
DISTAL_MASS_KG = 0.035  # including the fingertip pad
HAND_MASS_KG = PALM_MASS_KG + N_FINGERS * (PROXIMAL_MASS_KG + DISTAL_MASS_KG)  # 0.60 kg

# --- transmission and springs -----------------------------------------------------------------
R_A_M = 0.008  # actuator pulley radius
R_P_M = 0.008  # proximal joint pulley radius
R_D_M = 0.005  # distal joint pulley radius
K_P_NM_RAD = 0.15  # proximal joint spring
K_D_NM_RAD = 0.08  # distal joint spring (softer: a free finger curls its fingertip in)
Q_P_REST_RAD = 0.0  # spring rest angles = the open hard stops (no preload)
Q_D_REST_RAD = 0.0
Q_P_RANGE_RAD = (0.0, 1.9)  # joint limits (open stop, fully closed)
Q_D_RANGE_RAD = (0.0, 1.7)
JOINT_DAMPING_NMS_RAD = 0.01
JOINT_ARMATURE_KG_M2 = 5e-4  # reflected bearing/pulley inertia: keeps the light links stable
# Actuator range: from slack to the fully closed free finger.
ACTUATOR_RANGE_RAD = (0.0, (R_P_M * Q_P_RANGE_RAD[1] + R_D_M * Q_D_RANGE_RAD[1]) / R_A_M)
MOTOR_TORQUE_LIMIT_NM = 0.6  # a current-limited Dynamixel: at most 75 N of tendon tension
# Position servo of the actuator pulley: Dynamixel P gain and tendon stretch lumped together.
# Free fingers keep the tendon constraint within ~0.05 rad; in a grasp the servo error is what
# sets the grip force (torque = stiffness * error).
SERVO_STIFFNESS_NM_RAD = 3.0
SERVO_DAMPING_NMS_RAD = 0.075

# --- contact ----------------------------------------------------------------------------------
FINGERTIP_FRICTION = (1.2, 0.005, 0.0001)  # rubber pads: sliding, torsional (m), rolling (m)


# --- kinematics ---------------------------------------------------------------------------------
def finger_frame(i: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Origin and rotation (columns: finger x, y, z in the palm frame) of finger i's frame."""
    c, s = np.cos(FINGER_BASE_YAW_RAD[i]), np.sin(FINGER_BASE_YAW_RAD[i])
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return FINGER_BASE_POS_M[i].copy(), R


def fingertip_in_finger_frame(q_p: ArrayLike, q_d: ArrayLike) -> NDArray[np.float64]:
    """Fingertip sphere centre in the finger frame, shape (..., 3), for joint angles (rad)."""
    t_p = np.asarray(q_p, dtype=float) - PROXIMAL_SPLAY_RAD  # proximal link angle from palm z
    t_d = t_p + np.asarray(q_d, dtype=float)  # distal link angle from palm z
    x = PROXIMAL_LENGTH_M * np.sin(t_p) + DISTAL_LENGTH_M * np.sin(t_d)
    z = PROXIMAL_LENGTH_M * np.cos(t_p) + DISTAL_LENGTH_M * np.cos(t_d)
    return np.stack([x, np.zeros_like(x), z], axis=-1)


def fingertip_position(i: int, q_p: ArrayLike, q_d: ArrayLike) -> NDArray[np.float64]:
    """Fingertip sphere centre of finger i in the palm frame (m), shape (..., 3), vectorised."""
    o, R = finger_frame(i)
    return fingertip_in_finger_frame(q_p, q_d) @ R.T + o


def distal_joint_position(i: int, q_p: ArrayLike) -> NDArray[np.float64]:
    """A point on finger i's distal joint axis in the palm frame (m), shape (..., 3)."""
    t_p = np.asarray(q_p, dtype=float) - PROXIMAL_SPLAY_RAD
    o, R = finger_frame(i)
    p = np.stack([PROXIMAL_LENGTH_M * np.sin(t_p), np.zeros_like(t_p), PROXIMAL_LENGTH_M * np.cos(t_p)], axis=-1)
    return p @ R.T + o


def tendon_actuator_angle(q_p: ArrayLike, q_d: ArrayLike) -> NDArray[np.float64]:
    """Actuator angle a (rad) at which the tendon is just taut at joint angles (q_p, q_d)."""
    return (R_P_M * np.asarray(q_p, dtype=float) + R_D_M * np.asarray(q_d, dtype=float)) / R_A_M


def spring_energy(q_p: ArrayLike, q_d: ArrayLike) -> NDArray[np.float64]:
    """Potential energy (J) of one finger's two joint springs (paper eq. 4)."""
    q_p = np.asarray(q_p, dtype=float)
    q_d = np.asarray(q_d, dtype=float)
    return 0.5 * (K_P_NM_RAD * (q_p - Q_P_REST_RAD) ** 2 + K_D_NM_RAD * (q_d - Q_D_REST_RAD) ** 2)


def free_finger_angles(a: float) -> tuple[float, float]:
    """Joint angles (q_p, q_d) of a finger touching nothing at actuator angle a (no gravity).

    Minimises the spring energy on the tendon constraint within the joint limits: a 1-D convex
    problem, so the unconstrained optimum, then moved along the constraint line into the box.
    """
    s = R_A_M * float(a)
    # Lagrange conditions: k_p (q_p - q_p0) = lam r_p and k_d (q_d - q_d0) = lam r_d.
    lam = (s - R_P_M * Q_P_REST_RAD - R_D_M * Q_D_REST_RAD) / (R_P_M**2 / K_P_NM_RAD + R_D_M**2 / K_D_NM_RAD)
    q_p = float(np.clip(Q_P_REST_RAD + lam * R_P_M / K_P_NM_RAD, *Q_P_RANGE_RAD))
    q_d = (s - R_P_M * q_p) / R_D_M
    if not (Q_D_RANGE_RAD[0] <= q_d <= Q_D_RANGE_RAD[1]):
        q_d = float(np.clip(q_d, *Q_D_RANGE_RAD))
        q_p = float(np.clip((s - R_D_M * q_d) / R_P_M, *Q_P_RANGE_RAD))
    return q_p, float(q_d)


# --- commands ---------------------------------------------------------------------------------
OPEN_COMMAND: NDArray[np.float64] = np.zeros(N_FINGERS)  # tendons slack, fingers on their stops
# Actuator angle past first contact. It sets the grip force (servo torque ~ stiffness * squeeze,
# ~2-3 N at each fingertip) and leaves room for the differential rotation commands.
GRASP_SQUEEZE_RAD = 0.25
# Object widths the fingertips can close on from the open hand (sphere centres reach the axis).
GRASP_WIDTH_RANGE_M = (0.010, 0.090)


def contact_command(width_m: float, i: int = THUMB) -> float:
    """Actuator angle at which free finger i first touches an object surface width_m/2 from
    the palm's z axis, measured along the finger's closing direction."""
    o, R = finger_frame(i)
    reach = float(-(o @ R[:, 0])) - width_m / 2 - FINGERTIP_RADIUS_M  # base to contact, along x_i
    lo, hi = ACTUATOR_RANGE_RAD
    if fingertip_in_finger_frame(*free_finger_angles(lo))[0] >= reach:
        return float(lo)
    for _ in range(50):  # bisection: the free fingertip moves monotonically inward as a grows
        mid = 0.5 * (lo + hi)
        if fingertip_in_finger_frame(*free_finger_angles(mid))[0] < reach:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def fingertip_at_contact(width_m: float, i: int = THUMB) -> NDArray[np.float64]:
    """Palm-frame fingertip centre of free finger i where it first touches (see contact_command):
    tells a grasp planner how far from the palm the contacts will be (palm z of the result)."""
    return fingertip_position(i, *free_finger_angles(contact_command(width_m, i)))


def grasp_widths(outline_xy_m: ArrayLike) -> NDArray[np.float64]:
    """The three per-finger widths for grasp_command from an object's outline in the palm xy
    plane (N x 2, m, relative to the palm axis): twice the outline's support along each
    finger's outward direction."""
    v = np.asarray(outline_xy_m, dtype=float).reshape(-1, 2)
    out = np.empty(N_FINGERS)
    for i in range(N_FINGERS):
        u = finger_frame(i)[1][:2, 0]  # closing direction in the palm plane
        out[i] = 2.0 * float(np.max(v @ -u))
    return out


def grasp_command(width_m: float | ArrayLike, squeeze_rad: float | None = None) -> NDArray[np.float64]:
    """Actuator angles (rad) for a fingertip grasp of an object of nominal width width_m.

    The hand is sensorless, so a grasp is a commanded position: for each finger, the angle at
    which the free finger would first touch the object (centred on the palm axis), plus a
    squeeze that sets the grip force. width_m is a diameter for round objects; for others pass
    three widths, each twice the distance from the object's centre to its surface along that
    finger's closing direction (e.g. 2 x inradius for a triangle with a face on each finger).
    """
    w = np.broadcast_to(np.asarray(width_m, dtype=float), (N_FINGERS,))
    if np.any(w < GRASP_WIDTH_RANGE_M[0]) or np.any(w > GRASP_WIDTH_RANGE_M[1]):
        raise ValueError(f"grasp width {width_m} m outside {GRASP_WIDTH_RANGE_M} m (metres expected)")
    squeeze = GRASP_SQUEEZE_RAD if squeeze_rad is None else float(squeeze_rad)
    a = np.array([contact_command(float(w[i]), i) for i in range(N_FINGERS)]) + squeeze
    return np.clip(a, *ACTUATOR_RANGE_RAD)


# Differential command patterns: actuator offsets per unit amount (rad).
ROTATION_PATTERNS: dict[str, NDArray[np.float64]] = {
    # The two fingers close while the thumb opens: the fingers' contacts rise toward the palm and
    # the thumb's drops, so the object turns about the axis parallel to the finger pair's line
    # (palm y), positively for a positive amount. Negative: the thumb closes, the fingers open.
    "y": np.array([-1.0, 1.0, 1.0]),
    # The two fingers move opposite ways (thumb still): the closing finger's contact (finger 2,
    # at -y, for a positive amount) rises, the opening one's drops, so the object turns about
    # palm x, positively for a positive amount.
    "x": np.array([0.0, -1.0, 1.0]),
}


def rotation_command(base: ArrayLike, axis: Literal["x", "y"], amount_rad: float) -> NDArray[np.float64]:
    """Actuator angles that roll a grasped object about palm x or y away from grasp `base`.

    amount_rad scales ROTATION_PATTERNS[axis]; the sign follows the right-hand rule about the
    palm axis. With the default squeeze, 0.05-0.075 rad turns the paper's pegs by about 10 deg
    and 0.1 rad by 15-30 deg; the response differs per object and direction, is coupled a
    little into the other axis (x commands tilt ~5-10 deg about y at the extremes), and has
    hysteresis: going back to `base` leaves the object 1-12 deg from where it started, which is
    why the controller servoes on the tracked pose. The result is clipped to the range.
    """
    try:
        pattern = ROTATION_PATTERNS[axis]
    except KeyError:
        raise ValueError(f"rotation axis must be 'x' or 'y', got {axis!r}") from None
    a = np.asarray(base, dtype=float) + float(amount_rad) * pattern
    return np.clip(a, *ACTUATOR_RANGE_RAD)


def flange_height_above_contacts(width_m: float) -> float:
    """How far the flange sits above the fingertip contacts in a palm-down grasp of this width
    (where each free finger first touches, see contact_command): a grasp planner's offset."""
    tips = [fingertip_at_contact(width_m, i) for i in range(N_FINGERS)]
    return float(np.mean([t[2] for t in tips])) + PALM_THICKNESS_M
