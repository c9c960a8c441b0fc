"""Hybrid impedance/force control law in the probe frame (plain numpy, no Diagram needed).

Following the paper (Sec. III-E, after Hennersperger et al.): five DoF of the probe (rotation
about x, y, z and translation along the array x and across it y) follow the path through a stiff
Cartesian impedance (2000 N/m, 200 N m/rad); the sixth, translation along the beam axis z, is a
compliant spring (125-500 N/m) whose rest point is moved by an integral force loop so that the
contact force settles at the target (5 N). Damping follows from a damping ratio and the
task-space inertia; redundancy is resolved by a joint posture impedance projected into the
dynamically consistent null space. Torque and velocity limits are enforced by a small QP
(qpsolvers + OSQP) only on the ticks where the unconstrained torque would violate them.

Wrenches and twists in P are ordered ``[rx, ry, rz, x, y, z]``.
"""

# No `from __future__ import annotations`: yaml_load_typed needs real field types.

import dataclasses
import math

import numpy as np
from scipy.linalg import lapack

from drake_us.errors import DrakeUsError

_EYE6 = np.eye(6)


@dataclasses.dataclass
class ImpedanceConfig:
    """Gains of the hybrid controller."""

    # Stiffness of the two tangential translations (x, y of P), N/m.
    translational_stiffness_N_m: float = 2000.0
    # Stiffness of the three rotations, N m/rad.
    rotational_stiffness_Nm_rad: float = 200.0
    # Stiffness of the compliant beam axis (z of P), N/m; the paper uses 125-500.
    compliant_stiffness_N_m: float = 300.0
    # Damping ratio of every task-space axis (damping = 2 zeta sqrt(k Lambda)).
    damping_ratio: float = 1.0
    # Contact force target along the beam, N (positive = pressing into the tissue).
    target_force_N: float = 5.0
    # Integral gain of the force loop, 1/s: the spring's rest point moves by
    # gain * force_error / stiffness per second.
    force_integral_gain_1_s: float = 12.0
    # The rest point may move at most this far along the beam from the commanded pose, m.
    max_force_offset_m: float = 0.025
    # Null-space posture stiffness, N m/rad (damping from the same ratio, unit inertia).
    posture_stiffness_Nm_rad: float = 10.0
    # Null-space posture damping, N m s/rad.
    posture_damping_Nms_rad: float = 2.0
    # Fraction of the model's torque limits the controller may use.
    torque_limit_scale: float = 0.9
    # Control period, s (1 kHz in simulation; the paper's real controller ran at 100 Hz).
    period_s: float = 0.001
    # Delay the loop adds beyond one control period, s: from a measured state to its torque
    # acting on the robot (0 in simulation; a real arm over LCM adds a few periods: the driver's
    # status and command messages, the robot's own cycle). The gains are capped for stability
    # over period_s + loop_delay_s.
    loop_delay_s: float = 0.0


def ValidateImpedanceConfig(config: ImpedanceConfig, *, force_limit_N: float) -> None:
    """Refuses gains that cannot be run safely (before anything moves)."""
    values = dataclasses.asdict(config)
    if not all(np.isfinite(v) for v in values.values()):
        raise DrakeUsError("controller gains must be finite numbers")
    if not 125.0 <= config.compliant_stiffness_N_m <= 500.0:
        raise DrakeUsError("the compliant beam-axis stiffness must lie in [125, 500] N/m")
    if config.translational_stiffness_N_m <= 0 or config.rotational_stiffness_Nm_rad <= 0:
        raise DrakeUsError("the impedance stiffnesses must be positive")
    if not 0 < config.target_force_N < force_limit_N:
        raise DrakeUsError(
            f"the target force {config.target_force_N:g} N must be positive and below the "
            f"safety force limit of {force_limit_N:g} N")
    if config.period_s <= 0 or config.damping_ratio <= 0:
        raise DrakeUsError("the control period and damping ratio must be positive")
    if config.loop_delay_s < 0:
        raise DrakeUsError("the controller's loop_delay_s must not be negative")


def RotationError(R_WP: np.ndarray, R_WPd: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of R_PPd = R_WP^T R_WPd, expressed in P, rad."""
    return np.array(_RotationVector(R_WP.T @ R_WPd))


def _RotationVector(R: np.ndarray) -> tuple[float, float, float]:
    """Rotation vector of the rotation matrix R (3, 3), rad, as plain floats (the 1 kHz law
    writes it straight into its error vector)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    cos = min(max((r00 + r11 + r22 - 1.0) * 0.5, -1.0), 1.0)
    w0, w1, w2 = r21 - r12, r02 - r20, r10 - r01
    angle = math.acos(cos)
    if angle < 1e-9:
        return 0.5 * w0, 0.5 * w1, 0.5 * w2
    if math.pi - angle < 1e-6:
        # Near pi the antisymmetric part vanishes; take the axis from the symmetric part.
        axis = np.sqrt(np.maximum((np.diag(R) + 1.0) * 0.5, 0.0))
        axis = axis * np.where(np.array([w0, w1, w2]) >= 0, 1.0, -1.0)
        a0, a1, a2 = (angle * axis / max(np.linalg.norm(axis), 1e-12)).tolist()
        return a0, a1, a2
    scale = angle / (2.0 * math.sin(angle))
    return scale * w0, scale * w1, scale * w2


def ContactForceFromWrench(F_W: np.ndarray, R_WP: np.ndarray) -> float:
    """Beam-axis pressing force (N) from the contact wrench on the probe ``[tau; f]`` in W.

    The tissue pushes the probe back along -z of P, so the pressing force is ``-f . z_P``.
    """
    fx, fy, fz = F_W[3:].tolist()
    zx, zy, zz = R_WP[:, 2].tolist()
    return -(fx * zx + fy * zy + fz * zz)


@dataclasses.dataclass
class ControllerStep:
    """What one control update produced."""

    tau: np.ndarray           # (7,) joint torques to command, N m (gravity excluded if the
                              # driver compensates it)
    force_offset_m: float     # new rest-point offset of the compliant axis, m
    limited: bool             # True when the QP had to enforce a torque/velocity limit


class HybridImpedanceLaw:
    """The control law with everything that does not change between ticks precomputed."""

    def __init__(self, config: ImpedanceConfig, *, effort_limit: np.ndarray,
                 velocity_limit: np.ndarray):
        self.config = config
        c = config
        self._K = np.array([c.rotational_stiffness_Nm_rad] * 3
                           + [c.translational_stiffness_N_m] * 2 + [c.compliant_stiffness_N_m])
        self._K_stiff = self._K.copy()
        self._K_stiff[5] = c.translational_stiffness_N_m
        # Damping D = 2 zeta sqrt(K Lambda): the 2 zeta sqrt(K) factor per stiffness set.
        self._D_coeff = 2.0 * c.damping_ratio * np.sqrt(self._K)
        self._D_coeff_stiff = 2.0 * c.damping_ratio * np.sqrt(self._K_stiff)
        self._tau_max = np.asarray(effort_limit, float) * c.torque_limit_scale
        self._inv_tau_max = 1.0 / self._tau_max
        self._v_max = np.asarray(velocity_limit, float)
        self._inv_v_max = 1.0 / self._v_max
        self._RR = np.zeros((6, 6))
        self._n = len(self._tau_max)
        self._reg6 = 1e-9 * np.eye(6)
        self._eye6 = np.eye(6)
        # A sampled loop stays stable while omega dt <= 0.2 and D dt / m <= 0.4 on every axis;
        # as bounds on the axis inertia m: K / k_cap <= m and D / d_cap <= m.
        dt = c.period_s + c.loop_delay_s
        self._k_cap = (0.2 / dt) ** 2
        self._d_cap = 0.4 / dt
        self._K_over_cap = self._K / self._k_cap
        self._K_stiff_over_cap = self._K_stiff / self._k_cap
        # The force integrator's step per newton of error, m/N, for the compliant stiffness.
        self._offset_gain = c.period_s * c.force_integral_gain_1_s

    def Update(self, *, q: np.ndarray, v: np.ndarray, R_WP: np.ndarray, p_WP: np.ndarray,
               J_WP_W: np.ndarray, M: np.ndarray, R_WPd: np.ndarray, p_WPd: np.ndarray,
               V_WPd_W: np.ndarray, q_posture: np.ndarray, force_mode: bool, target_force_N: float,
               measured_force_N: float, force_offset_m: float, was_force_mode: bool,
               compliant_beam: bool, gravity_torque: np.ndarray | None) -> ControllerStep:
        """One tick of the control law.

        Args:
          q, v: (7,) measured joint positions (rad) and velocities (rad/s).
          R_WP, p_WP: measured probe-tip pose in W; J_WP_W: (6, 7) its Jacobian; M: (7, 7).
          R_WPd, p_WPd, V_WPd_W: commanded probe pose and spatial velocity ``[w; v]`` in W.
          q_posture: (7,) joint posture for the null space (the IK solution), rad.
          force_mode: True in contact (scan): the beam axis regulates ``target_force_N``.
          measured_force_N: beam-axis pressing force, N.
          force_offset_m: rest-point offset of the compliant axis from the last tick, m.
          was_force_mode: force_mode of the last tick; on entering force mode the offset is set
            so the beam-axis force command starts at the measured force (bumpless).
          compliant_beam: the beam axis uses the compliant stiffness (descend, scan, liftoff);
            otherwise it is as stiff as the other translations (free-space moves).
          gravity_torque: torque that cancels gravity (N m) if the controller must add it,
            None if the robot's driver already compensates gravity.
        """
        c = self.config
        RT = R_WP.T
        RR = self._RR
        RR[:3, :3] = RT
        RR[3:, 3:] = RT
        J = RR @ J_WP_W                       # Jacobian expressed in P
        V = J @ v                             # measured twist in P
        dV = RR @ V_WPd_W - V
        R = RT @ R_WPd
        e = np.empty(6)
        e[:3] = _RotationVector(R)
        e[3:] = RT @ (p_WPd - p_WP)
        if compliant_beam:
            K, D_coeff, K_over_cap = self._K, self._D_coeff, self._K_over_cap
        else:
            K, D_coeff, K_over_cap = self._K_stiff, self._D_coeff_stiff, self._K_stiff_over_cap
        # Cholesky solves straight through LAPACK: numpy's inv costs five times as much per call
        # on these small matrices, and the controller runs at 1 kHz.
        M_factor, MinvJt, info = lapack.dposv(M, J.T)
        if info != 0:
            raise DrakeUsError("the mass matrix is not positive definite (corrupt robot model)")
        Lambda_inv = J @ MinvJt + self._reg6
        _, Lambda, info = lapack.dposv(Lambda_inv, self._eye6)
        if info != 0:
            # At an exact singularity the regularised Lambda^-1 can still fail to factor.
            Lambda = np.linalg.pinv(Lambda_inv)
        # Lambda is symmetric positive definite, so its diagonal is positive.
        D = D_coeff * np.sqrt(Lambda.diagonal())
        # A sampled loop (one period of delay) stays stable only while omega*dt and D*dt/m are
        # small, m the inertia an axis's own force meets (1 / diag(Lambda^-1), which the other
        # axes' coupling makes lighter than diag(Lambda)). On light axes at slow rates the gains
        # are capped to that (at 1 kHz with the default gains they hardly ever bind).
        m = 1.0 / Lambda_inv.diagonal()
        # Six comparisons in plain Python: cheaper per tick than a numpy reduction.
        d_cap = self._d_cap
        if any(kc > mi or di > d_cap * mi
               for kc, di, mi in zip(K_over_cap.tolist(), D.tolist(), m.tolist())):
            K = np.minimum(K, self._k_cap * m)
            D = np.minimum(D, d_cap * m)
        F = K * e + D * dV
        offset = force_offset_m
        k_beam, e_beam = float(K[5]), float(e[5])
        if force_mode and not was_force_mode:
            offset = -e_beam + (measured_force_N - target_force_N) / k_beam
        if force_mode:
            offset += self._offset_gain * (target_force_N - measured_force_N) / k_beam
            offset = min(max(offset, -c.max_force_offset_m), c.max_force_offset_m)
            # Feed-forward of the target plus the compliant spring about the shifted rest point;
            # the beam axis has no velocity reference (the surface moves it).
            F[5] = target_force_N + k_beam * (e_beam + offset) - float(D[5]) * float(V[5])
        else:
            # Out of force mode the offset relaxes to zero (time constant 0.5 s).
            offset = offset * (1.0 - c.period_s / 0.5)
            F[5] += k_beam * offset
        # Task torque plus the posture impedance projected into the dynamically consistent null
        # space: tau = J^T (F - Jbar^T tau_0) + tau_0, Jbar^T = Lambda J M^-1.
        tau_0 = c.posture_stiffness_Nm_rad * (q_posture - q) - c.posture_damping_Nms_rad * v
        tau = J.T @ (F - Lambda @ (MinvJt.T @ tau_0)) + tau_0
        if gravity_torque is not None:
            tau = tau + gravity_torque
        tau, limited = self._Limit(tau, v, M, M_factor, gravity_torque)
        return ControllerStep(tau=tau, force_offset_m=offset, limited=limited)

    def _Limit(self, tau, v, M, M_factor, gravity_torque):
        """Keeps |tau| <= tau_max and the next-tick speed within the joint limits.

        ``M_factor`` is LAPACK's Cholesky factor of ``M`` (from ``dposv``).
        """
        h = self.config.period_s
        # Gravity (if present) is cancelled by its compensation, so the acceleration is that of
        # the remaining torque.
        tau_acc = tau if gravity_torque is None else tau - gravity_torque
        v_next = v + h * lapack.dpotrs(M_factor, tau_acc)[0]
        if all(-1.0 <= x <= 1.0 for x in (tau * self._inv_tau_max).tolist()) and all(
                -1.0 <= x <= 1.0 for x in (v_next * self._inv_v_max).tolist()):
            return tau, False
        import qpsolvers
        import scipy.sparse

        g = np.zeros(self._n) if gravity_torque is None else gravity_torque
        # min |tau - tau_des|^2  s.t.  -tau_max <= tau <= tau_max,
        #                              -v_max <= v + h Minv (tau - g) <= v_max
        A = h * np.linalg.inv(M)
        G = np.vstack([A, -A])
        b0 = v - A @ g
        hvec = np.concatenate([self._v_max - b0, self._v_max + b0])
        sol = qpsolvers.solve_qp(scipy.sparse.identity(self._n, format="csc"), -tau,
                                 scipy.sparse.csc_matrix(G), hvec, lb=-self._tau_max, ub=self._tau_max,
                                 solver="osqp", eps_abs=1e-7, eps_rel=1e-7, polishing=True,
                                 raise_error=False)
        if sol is None:
            # Infeasible (already over speed): brake as hard as the torque limits allow.
            sol = np.clip(g - np.sign(v) * self._tau_max, -self._tau_max, self._tau_max)
        return np.clip(sol, -self._tau_max, self._tau_max), True
