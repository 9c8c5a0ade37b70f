"""Energy-based equilibrium model of the underactuated hand holding a rigid object (paper III-B).

For actuator angles a (3) and a contact triangle held constant (the object is rigid), the
equilibrium joint configuration q* (3 fingers x (proximal, distal)) minimises the stored energy

    E(q) = sum_i 1/2 (k_p q_p,i^2 + k_d q_d,i^2) + sum_i U_servo(a_i - (r_p q_p,i + r_d q_d,i) / r_a)

subject to |c_i(q) - c_j(q)| = T_c,ij (the fingertip sphere centres keep their triangle) and the
joint limits. Every constant comes from `tightfit.robot.openhand`, the source the simulated hand
is built from.

Modelling choices (and why):
* Tendon. The paper writes the tendon as a rigid constraint r_a a = r_p q_p + r_d q_d. On the
  hand (real and simulated) the actuator holds its pulley with a position servo: the tendon
  tension is the servo torque SERVO_STIFFNESS_NM_RAD * (a - a_tendon) / r_a, and a fingertip
  grasp is exactly a commanded a past first contact. U_servo is that servo's potential: zero when
  the finger is closed further than the tendon allows (slack: a tendon only pulls), quadratic up
  to MOTOR_TORQUE_LIMIT_NM, linear beyond (the current limit). The rigid constraint is the limit
  of infinite servo stiffness; with it, three tendons and three triangle sides would fix q without
  any energy to minimise.
* Rolling. The rubber pads are treated as sticking (no sliding, no rolling relative to the
  object): the sphere centres are then points fixed to the object, so their triangle T_c is held
  constant. The contact points reported are on the sphere surfaces along the in-plane normal
  (see `tightfit.handmodel.geometry`), and the contact triangle T maps one-to-one onto T_c.
* Ignored: gravity and inertia of the object (pegs of 35-80 g against ~30 N of tendon tension),
  the links' masses, and friction limits (a grasp that would slip is not detected).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares, minimize

from tightfit.errors import TightfitError
from tightfit.handmodel.geometry import (ContactTriangleError, centre_triangle, check_triangle, contact_points,
                                         contact_triangle, object_frame)
from tightfit.robot import openhand as oh

_PAIRS = ((0, 1), (1, 2), (2, 0))  # the order of T's sides
_LOWER = np.array([oh.Q_P_RANGE_RAD[0], oh.Q_D_RANGE_RAD[0]] * 3)
_UPPER = np.array([oh.Q_P_RANGE_RAD[1], oh.Q_D_RANGE_RAD[1]] * 3)
_FRAMES = [oh.finger_frame(i) for i in range(oh.N_FINGERS)]


class UnreachableTriangleError(ContactTriangleError):
    """The fingertips cannot be placed on this contact triangle within the joint limits."""


class EquilibriumError(TightfitError, RuntimeError):
    """The energy minimisation did not converge to a point on the contact triangle."""


@dataclass(frozen=True)
class EquilibriumConfig:
    """The numbers of the equilibrium model (defaults: the simulated hand's)."""

    servo_stiffness_nm_rad: float = oh.SERVO_STIFFNESS_NM_RAD
    torque_limit_nm: float = oh.MOTOR_TORQUE_LIMIT_NM
    triangle_tol_m: float = 2e-5  # accepted violation of a triangle side at the solution
    reach_tol_m: float = 2e-4  # a triangle is unreachable if no q gets closer than this
    max_iter: int = 200


@dataclass(frozen=True)
class Equilibrium:
    """One equilibrium: joint angles, fingertips, contacts, object frame, tendon state."""

    a: NDArray[np.float64]  # actuator angles (rad), (3,)
    q: NDArray[np.float64]  # (3, 2): (q_p, q_d) per finger
    centres: NDArray[np.float64]  # fingertip sphere centres, palm frame (3, 3)
    contacts: NDArray[np.float64]  # contact points, palm frame (3, 3)
    X: NDArray[np.float64]  # object frame (4x4, palm frame)
    energy_j: float
    tension_nm: NDArray[np.float64]  # servo torque per actuator (Nm); 0 = slack tendon
    iterations: int = 0
    slack: NDArray[np.bool_] = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        object.__setattr__(self, "slack", self.tension_nm <= 0.0)


def fingertip_centres(q: ArrayLike) -> NDArray[np.float64]:
    """Sphere centres (3, 3) in the palm frame for q of shape (3, 2) or (6,)."""
    q = np.asarray(q, dtype=float).reshape(3, 2)
    return np.stack([oh.fingertip_position(i, q[i, 0], q[i, 1]) for i in range(oh.N_FINGERS)])


def _centres_and_jacobians(q6: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Centres (3, 3) and d centre_i / d (q_p,i, q_d,i) as (3, 3, 2)."""
    qp, qd = q6[0::2], q6[1::2]
    tp = qp - oh.PROXIMAL_SPLAY_RAD
    td = tp + qd
    L1, L2 = oh.PROXIMAL_LENGTH_M, oh.DISTAL_LENGTH_M
    c = np.empty((3, 3))
    J = np.empty((3, 3, 2))
    for i in range(3):
        o, R = _FRAMES[i]
        local = np.array([L1 * np.sin(tp[i]) + L2 * np.sin(td[i]), 0.0, L1 * np.cos(tp[i]) + L2 * np.cos(td[i])])
        dp = np.array([L1 * np.cos(tp[i]) + L2 * np.cos(td[i]), 0.0, -L1 * np.sin(tp[i]) - L2 * np.sin(td[i])])
        dd = np.array([L2 * np.cos(td[i]), 0.0, -L2 * np.sin(td[i])])
        c[i] = R @ local + o
        J[i, :, 0] = R @ dp
        J[i, :, 1] = R @ dd
    return c, J


def _sides(q6: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Centre triangle sides (3,) and their Jacobian (3, 6)."""
    c, J = _centres_and_jacobians(q6)
    s = np.empty(3)
    Js = np.zeros((3, 6))
    for k, (i, j) in enumerate(_PAIRS):
        d = c[i] - c[j]
        n = np.linalg.norm(d)
        s[k] = n
        u = d / n
        Js[k, 2 * i:2 * i + 2] += u @ J[i]
        Js[k, 2 * j:2 * j + 2] -= u @ J[j]
    return s, Js


class HandModel:
    """The equilibrium model of the hand for one contact triangle (one grasped object)."""

    def __init__(self, triangle_m: ArrayLike, config: EquilibriumConfig | None = None,
                 centre_triangle_m: ArrayLike | None = None) -> None:
        """Args:
            triangle_m: contact triangle T (m), paper eq. 1.
            centre_triangle_m: give the sphere-centre triangle instead (then triangle_m is ignored
                and may be None).
        """
        self.config = config or EquilibriumConfig()
        if centre_triangle_m is not None:
            self.centre_triangle = check_triangle(centre_triangle_m)
        else:
            self.centre_triangle = centre_triangle(triangle_m)
        if np.any(self.centre_triangle < 2.0 * oh.FINGERTIP_RADIUS_M):
            raise UnreachableTriangleError(
                f"centre triangle {np.round(self.centre_triangle * 1e3, 2).tolist()} mm: the fingertip spheres "
                f"(radius {oh.FINGERTIP_RADIUS_M * 1e3:.0f} mm) would overlap")
        c0 = self.reach()  # raises UnreachableTriangleError
        self.triangle = contact_triangle(contact_points(fingertip_centres(c0)))
        self._q_reach = c0

    @classmethod
    def from_centres(cls, centres: ArrayLike, config: EquilibriumConfig | None = None) -> "HandModel":
        """The model for the triangle of three measured fingertip sphere centres (3, 3)."""
        c = np.asarray(centres, dtype=float).reshape(3, 3)
        return cls(None, config, centre_triangle_m=[np.linalg.norm(c[i] - c[j]) for i, j in _PAIRS])

    # --- energy --------------------------------------------------------------------------------
    def _servo(self, a: NDArray[np.float64], q6: NDArray[np.float64]):
        """Servo potential (J), its torque (Nm, >= 0) per actuator, for a and q."""
        k = self.config.servo_stiffness_nm_rad
        tmax = self.config.torque_limit_nm
        e = a - (oh.R_P_M * q6[0::2] + oh.R_D_M * q6[1::2]) / oh.R_A_M
        emax = tmax / k
        e_pos = np.maximum(e, 0.0)
        quad = e_pos <= emax
        U = np.where(quad, 0.5 * k * e_pos**2, tmax * (e_pos - 0.5 * emax))
        tau = np.minimum(k * e_pos, tmax)
        return U, tau

    def energy(self, a: ArrayLike, q: ArrayLike) -> float:
        """E(q) at actuator angles a (J): springs plus servo potential."""
        q6 = np.asarray(q, dtype=float).reshape(6)
        U, _ = self._servo(np.asarray(a, dtype=float), q6)
        return float(np.sum(oh.spring_energy(q6[0::2], q6[1::2])) + U.sum())

    def _energy_grad(self, q6: NDArray[np.float64], a: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
        U, tau = self._servo(a, q6)
        E = 0.5 * (oh.K_P_NM_RAD * q6[0::2] ** 2 + oh.K_D_NM_RAD * q6[1::2] ** 2).sum() + U.sum()
        g = np.empty(6)
        g[0::2] = oh.K_P_NM_RAD * q6[0::2] - tau * oh.R_P_M / oh.R_A_M
        g[1::2] = oh.K_D_NM_RAD * q6[1::2] - tau * oh.R_D_M / oh.R_A_M
        return float(E), g

    # --- solves --------------------------------------------------------------------------------
    def reach(self, q_ref: ArrayLike | None = None) -> NDArray[np.float64]:
        """Some q (6,) within the joint limits that puts the centres on the triangle (near q_ref)."""
        T = self.centre_triangle
        ref = np.full(6, 0.5) if q_ref is None else np.clip(np.asarray(q_ref, dtype=float).reshape(6), _LOWER, _UPPER)

        def res(q6):
            s, _ = _sides(q6)
            return np.concatenate([(s - T) / 1e-3, 1e-3 * (q6 - ref)])

        def jac(q6):
            _, Js = _sides(q6)
            return np.vstack([Js / 1e-3, 1e-3 * np.eye(6)])

        best = None
        for start in (ref, np.array([0.2, 1.0] * 3), np.array([0.6, 0.6] * 3), np.array([1.0, 0.3] * 3)):
            sol = least_squares(res, np.clip(start, _LOWER, _UPPER), jac=jac, bounds=(_LOWER, _UPPER), xtol=1e-12,
                                ftol=1e-12, gtol=1e-12)
            err = np.max(np.abs(_sides(sol.x)[0] - T))
            if best is None or err < best[0]:
                best = (err, sol.x)
            if err < self.config.triangle_tol_m:
                break
        if best[0] > self.config.reach_tol_m:
            raise UnreachableTriangleError(
                f"the fingertips cannot form the centre triangle {np.round(T * 1e3, 2).tolist()} mm within the joint "
                f"limits (closest: {best[0] * 1e3:.2f} mm off); the hand holds objects about "
                f"{oh.GRASP_WIDTH_RANGE_M[0] * 1e3:.0f}-{oh.GRASP_WIDTH_RANGE_M[1] * 1e3:.0f} mm wide")
        return best[1]

    def solve(self, a: ArrayLike, q0: ArrayLike | None = None) -> Equilibrium:
        """The equilibrium q* for actuator angles a (rad), starting the search from q0 (3, 2)."""
        a = np.asarray(a, dtype=float).reshape(-1)
        if a.shape != (3,) or not np.all(np.isfinite(a)):
            raise ValueError(f"actuator angles must be 3 finite numbers (rad), got {a!r}")
        T = self.centre_triangle
        x0 = self._q_reach if q0 is None else np.clip(np.asarray(q0, dtype=float).reshape(6), _LOWER, _UPPER)
        cons = {"type": "eq", "fun": lambda q6: _sides(q6)[0] - T, "jac": lambda q6: _sides(q6)[1]}
        sol = minimize(self._energy_grad, x0, args=(a,), jac=True, method="SLSQP", bounds=list(zip(_LOWER, _UPPER)),
                       constraints=[cons], options={"maxiter": self.config.max_iter, "ftol": 1e-12})
        q6 = np.clip(sol.x, _LOWER, _UPPER)
        viol = float(np.max(np.abs(_sides(q6)[0] - T)))
        if not np.all(np.isfinite(q6)) or viol > self.config.triangle_tol_m or (not sol.success and sol.status != 9):
            raise EquilibriumError(f"equilibrium at a={np.round(a, 4).tolist()} did not converge "
                                   f"({sol.message}; triangle off by {viol * 1e3:.3f} mm)")
        return self._result(a, q6, int(sol.nit))

    def _result(self, a: NDArray[np.float64], q6: NDArray[np.float64], nit: int) -> Equilibrium:
        c = fingertip_centres(q6)
        p = contact_points(c)
        E, _ = self._energy_grad(q6, a)
        _, tau = self._servo(a, q6)
        return Equilibrium(a=a.copy(), q=q6.reshape(3, 2), centres=c, contacts=p, X=object_frame(p), energy_j=E,
                           tension_nm=tau, iterations=nit)


def first_contact_centres(widths_m: ArrayLike) -> NDArray[np.float64]:
    """Sphere centres where the free fingers first touch an object of per-finger widths (m)."""
    w = np.broadcast_to(np.asarray(widths_m, dtype=float), (3,))
    return np.stack([oh.fingertip_at_contact(float(w[i]), i) for i in range(3)])


def grasp_model(widths_m: ArrayLike, config: EquilibriumConfig | None = None) -> HandModel:
    """The model of a grasp of an object with per-finger widths (as `openhand.grasp_command`)."""
    return HandModel.from_centres(first_contact_centres(widths_m), config)
