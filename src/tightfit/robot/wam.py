"""Barrett WAM kinematics from its published DH table: the arm model the controller believes in.

No MuJoCo here (numpy/scipy only), so a real-robot binding can use it unchanged. The simulated
arm (tightfit.sim.arm) is built from a *different* set of WamParams (calibration errors), which
is what makes this model wrong on purpose.

Frames: standard DH, T_{i-1,i} = Rz(theta_i + offset_i) Tz(d_i) Tx(a_i) Rx(alpha_i). Frame 0 sits
at the shoulder, `base_height_m` above the arm base, which sits at `T_world_base` in the world.
The flange is frame 7 moved by `tool_offset_m` along its z axis.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from tightfit.errors import Outcome, TrialFailure

DOF = 7

# Published values (WAM User's Manual), see docs/facts.md "Hardware facts".
_NOMINAL_A_M = (0.0, 0.0, 0.045, -0.045, 0.0, 0.0, 0.0)
_NOMINAL_ALPHA_RAD = (-np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, 0.0)
_NOMINAL_D_M = (0.0, 0.0, 0.55, 0.0, 0.30, 0.0, 0.06)
_NOMINAL_LOWER_RAD = (-2.6, -2.0, -2.8, -0.9, -4.76, -1.6, -3.0)
_NOMINAL_UPPER_RAD = (2.6, 2.0, 2.8, 3.1, 1.24, 1.6, 3.0)
NOMINAL_BASE_MASS_KG = 9.97
_NOMINAL_LINK_MASSES_KG = (10.77, 3.88, 1.80, 2.40, 0.124, 0.418, 0.069)
NOMINAL_BASE_HEIGHT_M = 0.346

# IK acceptance tolerances: far below the arm's own error (centimetres), far above solver noise.
IK_POSITION_TOL_M = 1e-4
IK_ORIENTATION_TOL_RAD = 1e-3
# Metres of position error that one radian of orientation error counts as in the IK residual.
IK_ORIENTATION_WEIGHT_M_PER_RAD = 0.1
# A faint pull of every joint toward q_init (metres of residual per radian). Unpulled, the solver
# drifted along the arm's redundant direction near the flange-down wrist: waypoints 1 cm apart on
# a straight move came out up to 3 rad apart, and the arm swung the open hand through a small
# circle standing beside it (learned small circle seed 1, traced on 2026-12-22). It costs the
# target nothing measurable: the pull on a task direction of gain s is (w / s)^2 of the error.
IK_REST_WEIGHT_M_PER_RAD = 1e-3


def _arr(x: ArrayLike) -> NDArray[np.float64]:
    a = np.array(x, dtype=float)
    a.setflags(write=False)  # params are frozen: keep their arrays read-only too
    return a


@dataclass(frozen=True)
class WamParams:
    """Geometry and masses of one WAM: the nominal (published) one or a 'true' perturbed one."""

    a_m: NDArray[np.float64]
    alpha_rad: NDArray[np.float64]
    d_m: NDArray[np.float64]
    joint_offsets_rad: NDArray[np.float64]
    joint_lower_rad: NDArray[np.float64]
    joint_upper_rad: NDArray[np.float64]
    link_masses_kg: NDArray[np.float64]  # links 1..7 (the moving bodies)
    base_mass_kg: float = NOMINAL_BASE_MASS_KG
    base_height_m: float = NOMINAL_BASE_HEIGHT_M
    T_world_base: NDArray[np.float64] = field(default_factory=lambda: _arr(np.eye(4)))
    tool_offset_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("a_m", "alpha_rad", "d_m", "joint_offsets_rad", "joint_lower_rad",
                     "joint_upper_rad", "link_masses_kg"):
            v = _arr(getattr(self, name))
            if v.shape != (DOF,):
                raise ValueError(f"WamParams.{name}: expected {DOF} values, got shape {v.shape}")
            object.__setattr__(self, name, v)
        T = _arr(self.T_world_base)
        if T.shape != (4, 4):
            raise ValueError(f"WamParams.T_world_base: expected 4x4, got {T.shape}")
        object.__setattr__(self, "T_world_base", T)
        if np.any(self.joint_lower_rad >= self.joint_upper_rad):
            raise ValueError("WamParams: every joint lower limit must be below its upper limit")
        if np.any(self.link_masses_kg <= 0):
            raise ValueError("WamParams: link masses must be positive")

    @staticmethod
    def nominal(T_world_base: ArrayLike | None = None, tool_offset_m: float = 0.0) -> WamParams:
        """The published WAM values (DH, limits, masses) with the base at T_world_base."""
        return WamParams(
            a_m=_arr(_NOMINAL_A_M),
            alpha_rad=_arr(_NOMINAL_ALPHA_RAD),
            d_m=_arr(_NOMINAL_D_M),
            joint_offsets_rad=_arr(np.zeros(DOF)),
            joint_lower_rad=_arr(_NOMINAL_LOWER_RAD),
            joint_upper_rad=_arr(_NOMINAL_UPPER_RAD),
            link_masses_kg=_arr(_NOMINAL_LINK_MASSES_KG),
            T_world_base=_arr(np.eye(4) if T_world_base is None else T_world_base),
            tool_offset_m=float(tool_offset_m),
        )

    def replace(self, **changes) -> WamParams:
        """A copy with some fields changed (dataclasses.replace, re-validated)."""
        return replace(self, **changes)

    def fixed_transforms(self) -> list[NDArray[np.float64]]:
        """The joint-independent part Tz(d_i) Tx(a_i) Rx(alpha_i) of each DH link, i = 1..7."""
        return [_tz_tx_rx(self.d_m[i], self.a_m[i], self.alpha_rad[i]) for i in range(DOF)]

    def T_world_frame0(self) -> NDArray[np.float64]:
        """Pose of DH frame 0 (the shoulder) in the world."""
        T = np.eye(4)
        T[2, 3] = self.base_height_m
        return self.T_world_base @ T


def rot_z(theta: float) -> NDArray[np.float64]:
    """Homogeneous rotation about z (rad)."""
    c, s = np.cos(theta), np.sin(theta)
    T = np.eye(4)
    T[0, 0], T[0, 1], T[1, 0], T[1, 1] = c, -s, s, c
    return T


def _tz_tx_rx(d: float, a: float, alpha: float) -> NDArray[np.float64]:
    ca, sa = np.cos(alpha), np.sin(alpha)
    return np.array([[1.0, 0.0, 0.0, a],
                     [0.0, ca, -sa, 0.0],
                     [0.0, sa, ca, d],
                     [0.0, 0.0, 0.0, 1.0]])


def rotation_error(R_target: NDArray[np.float64], R: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation vector (rad, world frame) that turns R into R_target: log(R_target R^T)."""
    E = R_target @ R.T
    cos = np.clip((np.trace(E) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    v = np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
    s = np.sin(angle)
    if s < 1e-6:
        if cos > 0:  # near identity: first-order log
            return 0.5 * v
        # near pi: axis from the symmetric part (sign is irrelevant at exactly pi)
        B = (E + np.eye(3)) / 2.0
        axis = np.sqrt(np.clip(np.diag(B), 0.0, None))
        k = int(np.argmax(axis))
        axis = B[k] / max(axis[k], 1e-12)
        return angle * axis / np.linalg.norm(axis)
    return angle / (2.0 * s) * v


def _hat(v: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _right_jacobian_inv(phi: NDArray[np.float64]) -> NDArray[np.float64]:
    """Inverse right Jacobian of SO(3): d log(E exp(-w^)) / dw = -J_r^-1(log E)."""
    th = float(np.linalg.norm(phi))
    P = _hat(phi)
    if th < 1e-6:
        return np.eye(3) + 0.5 * P + (P @ P) / 12.0
    if np.pi - th < 1e-6:  # the log map is not smooth at pi; the first-order form will do there
        return np.eye(3) + 0.5 * P
    return np.eye(3) + 0.5 * P + (1.0 / th**2 - (1.0 + np.cos(th)) / (2.0 * th * np.sin(th))) * (P @ P)


class IKError(TrialFailure):
    """The IK target could not be reached within tolerance (out of reach or beyond joint limits)."""
    outcome = Outcome.UNREACHABLE

    def __init__(self, message: str, residual_mm: float, residual_mrad: float = 0.0):
        super().__init__(f"{message} (residual {residual_mm:.2f} mm, {residual_mrad:.2f} mrad)")
        self.residual_mm = residual_mm
        self.residual_mrad = residual_mrad


class WamKinematics:
    """Forward kinematics, Jacobian and IK of a WAM described by WamParams (numpy only)."""

    dof = DOF

    def __init__(self, params: WamParams):
        self.params = params
        self._T0 = params.T_world_frame0()
        self._fixed = params.fixed_transforms()
        self._offsets = np.array(params.joint_offsets_rad)
        self._T_tool = np.eye(4)
        self._T_tool[2, 3] = params.tool_offset_m
        self.lower = np.array(params.joint_lower_rad)
        self.upper = np.array(params.joint_upper_rad)

    def frames(self, q: ArrayLike) -> list[NDArray[np.float64]]:
        """World poses of DH frames 0..7 and the flange (9 matrices) at joint angles q."""
        q = np.asarray(q, dtype=float)
        if q.shape != (DOF,):
            raise ValueError(f"expected {DOF} joint angles, got shape {q.shape}")
        T = self._T0
        out = [T]
        for i in range(DOF):
            T = T @ rot_z(q[i] + self._offsets[i]) @ self._fixed[i]
            out.append(T)
        out.append(T @ self._T_tool)
        return out

    def fk(self, q: ArrayLike) -> NDArray[np.float64]:
        """4x4 pose of the flange in the world at joint angles q (rad)."""
        return self.frames(q)[-1]

    def jacobian(self, q: ArrayLike) -> NDArray[np.float64]:
        """6x7 geometric Jacobian of the flange, world frame: rows 0-2 linear, 3-5 angular."""
        return self._jacobian_from_frames(self.frames(q))

    @staticmethod
    def _jacobian_from_frames(F: list[NDArray[np.float64]]) -> NDArray[np.float64]:
        p = F[-1][:3, 3]
        J = np.empty((6, DOF))
        for i in range(DOF):
            z = F[i][:3, 2]  # joint i+1 turns about z of frame i (the offset does not move z)
            J[:3, i] = np.cross(z, p - F[i][:3, 3])
            J[3:, i] = z
        return J

    def within_limits(self, q: ArrayLike, tol_rad: float = 1e-9) -> bool:
        """Whether q lies inside the joint limits."""
        q = np.asarray(q, dtype=float)
        return bool(np.all(q >= self.lower - tol_rad) and np.all(q <= self.upper + tol_rad))

    def ik(
        self,
        T_world_target: ArrayLike,
        q_init: ArrayLike,
        position_only: bool = False,
        position_tol_m: float = IK_POSITION_TOL_M,
        orientation_tol_rad: float = IK_ORIENTATION_TOL_RAD,
        orientation_weight_m_per_rad: float = IK_ORIENTATION_WEIGHT_M_PER_RAD,
        max_nfev: int = 200,
    ) -> NDArray[np.float64]:
        """Joint angles (within limits) that put the flange at T_world_target; raises IKError.

        T_world_target is a 4x4 pose (or a 3-vector when position_only). Local solve from q_init
        (scipy least_squares, trust-region reflective, joint limits as bounds); the redundant
        DOF stays near q_init, held there by a faint pull (IK_REST_WEIGHT_M_PER_RAD).
        """
        T_t = np.asarray(T_world_target, dtype=float)
        p_t = T_t[:3, 3] if T_t.shape == (4, 4) else T_t.reshape(3)
        if not position_only and T_t.shape != (4, 4):
            raise ValueError("a full-pose IK target must be a 4x4 matrix")
        R_t = T_t[:3, :3] if not position_only else None
        w = orientation_weight_m_per_rad
        # Start strictly inside the bounds (least_squares requires it).
        eps = 1e-6
        x0 = np.clip(np.asarray(q_init, dtype=float), self.lower + eps, self.upper - eps)

        # One row a joint pulling it toward q_init (IK_REST_WEIGHT_M_PER_RAD) keeps the redundant
        # direction where it was, and makes the problem at least square: with fewer residuals than
        # joints, scipy's trf solver stalled at 200 evaluations on ~25 % of reachable targets.
        q_rest = x0

        def solve(x_start: NDArray[np.float64], rest_weight: float) -> NDArray[np.float64]:
            pad_jac = rest_weight * np.eye(DOF)

            def residual(q: NDArray[np.float64]) -> NDArray[np.float64]:
                T = self.fk(q)
                pad = rest_weight * (q - q_rest)
                r = p_t - T[:3, 3]
                if position_only:
                    return np.concatenate([r, pad])
                return np.concatenate([r, w * rotation_error(R_t, T[:3, :3]), pad])

            def jac(q: NDArray[np.float64]) -> NDArray[np.float64]:
                # d(p_t - p)/dq = -Jv; d log(R_t R^T)/dq = -J_r^-1(log(R_t R^T)) Jw (exact)
                F = self.frames(q)
                J = self._jacobian_from_frames(F)
                if position_only:
                    return np.vstack([-J[:3], pad_jac])
                Jr = _right_jacobian_inv(rotation_error(R_t, F[-1][:3, :3]))
                return np.vstack([-J[:3], -w * (Jr @ J[3:]), pad_jac])

            sol = least_squares(residual, x_start, jac=jac, bounds=(self.lower, self.upper), method="trf",
                                xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=max_nfev)
            return np.clip(sol.x, self.lower, self.upper)

        def errors(q: NDArray[np.float64]) -> tuple[float, float]:
            T = self.fk(q)
            rot = 0.0 if position_only else float(np.linalg.norm(rotation_error(R_t, T[:3, :3])))
            return float(np.linalg.norm(p_t - T[:3, 3])), rot

        q = x0
        # Near a singular direction the pull holds the target off by more than the tolerance:
        # then finish from there with a fainter pull, and at last none (short local steps).
        for rest_weight in (IK_REST_WEIGHT_M_PER_RAD, 0.1 * IK_REST_WEIGHT_M_PER_RAD, 0.0):
            q = solve(np.clip(q, self.lower + eps, self.upper - eps), rest_weight)
            pos_err, rot_err = errors(q)
            if pos_err <= position_tol_m and rot_err <= orientation_tol_rad:
                break
        if pos_err > position_tol_m or rot_err > orientation_tol_rad:
            raise IKError("IK target not reached", residual_mm=pos_err * 1e3, residual_mrad=rot_err * 1e3)
        return q
