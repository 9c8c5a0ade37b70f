"""Constants and kinematics of the underactuated 3-finger hand (a Yale OpenHand Model O).

This module is the single source of the hand's numbers: the MuJoCo model (`tightfit.sim.hand`)
is built from them and the energy-based equilibrium model (`tightfit.handmodel`) reasons with
them. No MuJoCo here: the controller may import it.

The Model O's link lengths, pulley radii and spring constants are not published; every number
below is our choice (FACTS.md), sized from photos of the hand and tuned in simulation so that the
hand grasps the paper's five pegs at the fingertips and rolls them ~+-10-20 deg in the hand.

Frames
------
Palm frame: origin at the centre of the palm's front face (the face the fingers stand on),
z out of the palm along the fingers' approach direction (toward the object), x from the thumb
toward the two fingers, y = z x x. The hand mounts on the arm flange with palm z = flange z and
its back face on the flange, so the palm frame is the flange frame moved by PALM_THICKNESS_M
along z.

Finger frame i: origin on the proximal joint axis, z along the straight finger (= palm z),
x the closing direction (toward the palm's centre line), y = z x x the joint axes. A positive
joint angle turns the finger from +z toward +x (closes it). Finger 0 is the thumb (at -x),
finger 1 the finger at +y, finger 2 the finger at -y (both at +x).

Transmission (paper, eq. 2): r_a * a = r_p * q_p + r_d * q_d per finger, with a the actuator
pulley angle; the tendon only pulls, so a finger pushed closed beyond it goes slack.
Potential energy (paper, eq. 4): E = 1/2 (k_p (q_p - q_p0)^2 + k_d (q_d - q_d0)^2).
"""
from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

N_FINGERS = 3
THUMB, FINGER_POS_Y, FINGER_NEG_Y = 0, 1, 2

# --- palm -----------------------------------------------------------------------------------
PALM_HALF_SIZE_M = (0.060, 0.045)  # half extents along palm x and y (a 120 x 90 mm base)
PALM_THICKNESS_M = 0.030  # flange to palm front face, along palm z
# The proximal joint axes stand this far in front of the palm face (the knuckle blocks), so a
# closing finger clears the palm.
KNUCKLE_HEIGHT_M = 0.015

# --- finger bases (palm frame) ----------------------------------------------------------------
# Thumb alone at -x; the two fingers side by side at +x. The spread joint of the real hand is
# held fixed (paper): the two fingers' closing planes are parallel to palm x ("opposed" spread).
BASE_HALF_DISTANCE_M = 0.045  # |x| of the thumb's and the fingers' proximal joints
FINGER_HALF_SPACING_M = 0.020  # |y| of the two fingers
FINGER_SPREAD_RAD = 0.0  # extra yaw of the two fingers toward the centre line (0 = parallel)
FINGER_BASE_POS_M: NDArray[np.float64] = np.array([
    [-BASE_HALF_DISTANCE_M, 0.0, KNUCKLE_HEIGHT_M],
    [BASE_HALF_DISTANCE_M, FINGER_HALF_SPACING_M, KNUCKLE_HEIGHT_M],
    [BASE_HALF_DISTANCE_M, -FINGER_HALF_SPACING_M, KNUCKLE_HEIGHT_M],
])
# Yaw of each finger frame about palm z: the angle of its closing direction (finger x) from palm x.
FINGER_BASE_YAW_RAD: NDArray[np.float64] = np.array([
    0.0, np.pi + FINGER_SPREAD_RAD, np.pi - FINGER_SPREAD_RAD,
])

# --- links ----------------------------------------------------------------------------------
PROXIMAL_LENGTH_M = 0.065  # proximal joint axis to distal joint axis
DISTAL_LENGTH_M = 0.045  # distal joint axis to the fingertip sphere's centre
FINGERTIP_RADIUS_M = 0.010  # rounded fingertips (paper: changed from the open-source design)
DISTAL_LINK_LENGTH_M = DISTAL_LENGTH_M + FINGERTIP_RADIUS_M  # overall, 55 mm
PROXIMAL_LINK_RADIUS_M = 0.009  # capsule radii (fingers ~18 mm wide)
DISTAL_LINK_RADIUS_M = 0.008
PALM_MASS_KG = 0.36  # base, motors and electronics
PROXIMAL_MASS_KG = 0.045
DISTAL_MASS_KG = 0.035  # including the fingertip pad
HAND_MASS_KG = PALM_MASS_KG + N_FINGERS * (PROXIMAL_MASS_KG + DISTAL_MASS_KG)  # 0.60 kg

# --- transmission and springs -----------------------------------------------------------------
R_A_M = 0.008  # actuator pulley radius
R_P_M = 0.008  # proximal joint pulley radius
R_D_M = 0.005  # distal joint pulley radius
K_P_NM_RAD = 0.15  # proximal joint spring
K_D_NM_RAD = 0.05  # distal joint spring: soft, so fingertips curl over the object
Q_P_REST_RAD = 0.0  # spring rest angles: the fingers stand straight when the tendon is slack
Q_D_REST_RAD = 0.0
Q_P_RANGE_RAD = (0.0, 1.6)  # joint limits; the lower limits are the open hard stops
Q_D_RANGE_RAD = (0.0, 1.7)
JOINT_DAMPING_NMS_RAD = 0.01
JOINT_ARMATURE_KG_M2 = 5e-4  # reflected bearing/pulley inertia; keeps light links off their stops
# Fully closed free finger, in actuator angle: the upper end of the actuator range.
ACTUATOR_RANGE_RAD = (0.0, (R_P_M * Q_P_RANGE_RAD[1] + R_D_M * Q_D_RANGE_RAD[1]) / R_A_M)
MOTOR_TORQUE_LIMIT_NM = 0.6  # a current-limited Dynamixel: max tendon tension 75 N
# Position servo of the actuator pulley (Dynamixel P gain plus tendon stretch, lumped).
SERVO_STIFFNESS_NM_RAD = 2.0
SERVO_DAMPING_NMS_RAD = 0.05

# --- contact ----------------------------------------------------------------------------------
FINGERTIP_FRICTION = (1.2, 0.005, 0.0001)  # rubber pads: sliding, torsional (m), rolling (m)


def finger_frame(i: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Origin and rotation (columns = finger x, y, z in the palm frame) of finger i's frame."""
    c, s = np.cos(FINGER_BASE_YAW_RAD[i]), np.sin(FINGER_BASE_YAW_RAD[i])
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return FINGER_BASE_POS_M[i].copy(), R


def fingertip_in_finger_frame(q_p: ArrayLike, q_d: ArrayLike) -> NDArray[np.float64]:
    """Fingertip sphere centre in the finger frame, (..., 3), for joint angles (rad)."""
    q_p = np.asarray(q_p, dtype=float)
    q_d = np.asarray(q_d, dtype=float)
    x = PROXIMAL_LENGTH_M * np.sin(q_p) + DISTAL_LENGTH_M * np.sin(q_p + q_d)
    z = PROXIMAL_LENGTH_M * np.cos(q_p) + DISTAL_LENGTH_M * np.cos(q_p + q_d)
    return np.stack([x, np.zeros_like(x), z], axis=-1)


def fingertip_position(i: int, q_p: ArrayLike, q_d: ArrayLike) -> NDArray[np.float64]:
    """Fingertip sphere centre of finger i in the palm frame (m), (..., 3); vectorised over q."""
    o, R = finger_frame(i)
    return fingertip_in_finger_frame(q_p, q_d) @ R.T + o


def distal_joint_position(i: int, q_p: ArrayLike) -> NDArray[np.float64]:
    """Distal joint axis point of finger i in the palm frame (m), (..., 3)."""
    q_p = np.asarray(q_p, dtype=float)
    o, R = finger_frame(i)
    p = np.stack([PROXIMAL_LENGTH_M * np.sin(q_p), np.zeros_like(q_p), PROXIMAL_LENGTH_M * np.cos(q_p)], axis=-1)
    return p @ R.T + o


def tendon_actuator_angle(q_p: ArrayLike, q_d: ArrayLike) -> NDArray[np.float64]:
    """Actuator angle a (rad) that holds the tendon taut at joint angles (q_p, q_d)."""
    return (R_P_M * np.asarray(q_p, dtype=float) + R_D_M * np.asarray(q_d, dtype=float)) / R_A_M


def spring_energy(q_p: ArrayLike, q_d: ArrayLike) -> NDArray[np.float64]:
    """Potential energy of one finger's joint springs (J) (paper eq. 4, with rest angles)."""
    q_p = np.asarray(q_p, dtype=float)
    q_d = np.asarray(q_d, dtype=float)
    return 0.5 * (K_P_NM_RAD * (q_p - Q_P_REST_RAD) ** 2 + K_D_NM_RAD * (q_d - Q_D_REST_RAD) ** 2)


def free_finger_angles(a: float) -> tuple[float, float]:
    """Joint angles of a finger touching nothing at actuator angle a (gravity neglected).

    Minimises the spring energy on the tendon constraint r_a a = r_p q_p + r_d q_d within the
    joint limits (a 1-D convex problem: the unconstrained optimum, then clipped along the line).
    """
    s = R_A_M * float(a)
    # Lagrange: k_p (q_p - q_p0) = lam r_p, k_d (q_d - q_d0) = lam r_d.
    lam = (s - R_P_M * Q_P_REST_RAD - R_D_M * Q_D_REST_RAD) / (R_P_M**2 / K_P_NM_RAD + R_D_M**2 / K_D_NM_RAD)
    q_p = Q_P_REST_RAD + lam * R_P_M / K_P_NM_RAD
    q_p = float(np.clip(q_p, *Q_P_RANGE_RAD))
    q_d = (s - R_P_M * q_p) / R_D_M
    if not (Q_D_RANGE_RAD[0] <= q_d <= Q_D_RANGE_RAD[1]):
        q_d = float(np.clip(q_d, *Q_D_RANGE_RAD))
        q_p = float(np.clip((s - R_D_M * q_d) / R_P_M, *Q_P_RANGE_RAD))
    return q_p, float(q_d)


# --- commands ---------------------------------------------------------------------------------
OPEN_COMMAND: NDArray[np.float64] = np.zeros(N_FINGERS)  # tendons slack, fingers on their stops
# Extra actuator angle past first contact: sets the grip force through the servo stiffness
# (about SERVO_STIFFNESS * squeeze / R_A tendon tension) and leaves room for differential moves.
GRASP_SQUEEZE_RAD = 0.15
GRASP_WIDTH_RANGE_M = (0.020, 0.060)


def contact_command(width_m: float, i: int = THUMB) -> float:
    """Actuator angle at which free finger i first touches a flat side width_m/2 from the centre."""
    o, R = finger_frame(i)
    # Distance from the finger's base to the object side, measured along its closing direction.
    reach = float(-(o @ R[:, 0])) - width_m / 2 - FINGERTIP_RADIUS_M
    if reach <= 0:
        return 0.0
    lo, hi = ACTUATOR_RANGE_RAD
    for _ in range(60):  # bisection on the monotone free closing path
        mid = 0.5 * (lo + hi)
        if fingertip_in_finger_frame(*free_finger_angles(mid))[0] < reach:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def grasp_command(width_m: float, squeeze_rad: float | None = None) -> NDArray[np.float64]:
    """Actuator angles (rad) for a fingertip grasp of an object width_m wide along palm x.

    The hand is sensorless, so a grasp is a commanded position: the angle at which each free
    finger would touch an object of that nominal width centred between the fingers, plus a
    squeeze that sets the grip force.
    """
    if not (GRASP_WIDTH_RANGE_M[0] <= width_m <= GRASP_WIDTH_RANGE_M[1]):
        raise ValueError(f"grasp width {width_m} m outside {GRASP_WIDTH_RANGE_M} m (metres expected)")
    if squeeze_rad is None:
        squeeze_rad = GRASP_SQUEEZE_RAD
    a = np.array([contact_command(width_m, i) for i in range(N_FINGERS)]) + squeeze_rad
    return np.clip(a, *ACTUATOR_RANGE_RAD)


# Differential command patterns (per unit amount, rad of actuator angle).
ROTATION_PATTERNS: dict[str, NDArray[np.float64]] = {
    # Thumb closes while the two fingers open: the thumb's contact rises toward the palm and the
    # fingers' contacts drop, so the object turns about the axis parallel to the finger pair's
    # line (palm y). Positive amount turns the object positively about palm y.
    "y": np.array([-1.0, 1.0, 1.0]),
    # The two fingers move opposite ways (thumb still): the closing finger's contact rises, the
    # opening one's drops, so the object turns about palm x. Positive amount: +x rotation.
    "x": np.array([0.0, 1.0, -1.0]),
}


def rotation_command(base: ArrayLike, axis: Literal["x", "y"], amount_rad: float) -> NDArray[np.float64]:
    """Actuator angles that roll a grasped object about palm x or y away from a grasp `base`.

    amount_rad is the actuator offset of the pattern (about 0.1-0.3 rad gives ~10-20 deg of
    object rotation, depending on the object); its sign follows the right-hand rule about the
    palm axis. The result is clipped to the actuator range.
    """
    try:
        pattern = ROTATION_PATTERNS[axis]
    except KeyError:
        raise ValueError(f"rotation axis must be 'x' or 'y', got {axis!r}") from None
    a = np.asarray(base, dtype=float) + amount_rad * pattern
    return np.clip(a, *ACTUATOR_RANGE_RAD)
