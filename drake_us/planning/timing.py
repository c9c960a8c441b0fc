"""Time-optimal timing of a joint path under joint limits and a probe-speed limit (toppra).

The path is a sequence of joint configurations (from IK) and the probe-tip positions they reach.
toppra parameterises it as fast as the iiwa's joint velocity and acceleration limits allow, and a
probe speed limit along the path (10 mm/s by default, the scan speed) is imposed by adding the
probe's arc length as an eighth path coordinate whose "velocity limit" is that speed: its
derivative along the path is exactly the probe's speed.
"""

# No `from __future__ import annotations`: yaml_load_typed needs real field types.

import dataclasses
import typing

import numpy as np
import toppra
import toppra.algorithm
import toppra.constraint
from pydrake.trajectories import PiecewisePolynomial

from drake_us.robot.model import IIWA_VELOCITY_LIMIT_DEG_S
from drake_us.errors import DrakeUsError


@dataclasses.dataclass
class TimingConfig:
    """Limits the timed path respects."""

    # Joint speed limits, deg/s (KUKA's rated iiwa 14 speeds).
    velocity_limit_deg_s: typing.List[float] = dataclasses.field(
        default_factory=lambda: list(IIWA_VELOCITY_LIMIT_DEG_S))
    # Joint acceleration limits, deg/s^2. KUKA publishes none; 90 deg/s^2 on every joint reaches
    # the rated speeds in about 1 s, a gentle profile near a patient that is still far from the
    # motors' torque limits with the probe's payload (checked in the closed-loop tests).
    acceleration_limit_deg_s2: typing.List[float] = dataclasses.field(
        default_factory=lambda: [90.0] * 7)
    # Fraction of the velocity limits the timing may use (margin for the tracking controller).
    velocity_scale: float = 0.5
    # Probe-tip speed limit along the scan path, m/s.
    scan_speed_m_s: float = 0.010
    # Probe-tip acceleration limit along the path, m/s^2.
    scan_acceleration_m_s2: float = 0.05
    # Sample period of the returned trajectory's cubic-Hermite knots, s.
    sample_period_s: float = 0.02


@dataclasses.dataclass
class TimedPath:
    """A timed joint trajectory; ``q``/``q_dot`` evaluate it (clamped to [0, duration])."""

    # The trajectory of the 7 joint angles (rad) over t in [0, duration] (s).
    trajectory: PiecewisePolynomial
    duration: float
    # Time toppra took, s (for the benchmark).
    solve_time_s: float

    def q(self, t: float) -> np.ndarray:
        return self.trajectory.value(min(max(t, 0.0), self.duration))[:, 0]

    def q_dot(self, t: float) -> np.ndarray:
        if t <= 0.0 or t >= self.duration:
            return np.zeros(self.trajectory.rows())
        return self.trajectory.EvalDerivative(t, 1)[:, 0]


def TimeJointPath(q_path: np.ndarray, p_path: np.ndarray, config: TimingConfig, *,
                  speed_limit_m_s: float | None = None) -> TimedPath:
    """Parameterises a joint path in time.

    Args:
      q_path: (N, 7) joint configurations along the path, rad (N >= 2).
      p_path: (N, 3) probe-tip positions reached by them, metres (any frame).
      config: the limits.
      speed_limit_m_s: probe speed limit along this path; ``config.scan_speed_m_s`` if None.

    Returns:
      A :class:`TimedPath` starting and ending at rest.
    """
    import time

    q_path = np.asarray(q_path, dtype=float)
    p_path = np.asarray(p_path, dtype=float)
    if q_path.ndim != 2 or q_path.shape[0] < 2 or p_path.shape != (q_path.shape[0], 3):
        raise DrakeUsError("a joint path needs at least two (q, p) samples of matching length")
    if not (np.all(np.isfinite(q_path)) and np.all(np.isfinite(p_path))):
        raise DrakeUsError("the joint path contains NaN or infinite values")
    ndof = q_path.shape[1]
    speed = config.scan_speed_m_s if speed_limit_m_s is None else speed_limit_m_s
    if not speed > 0:
        raise DrakeUsError("the probe speed limit must be positive")
    vmax = np.radians(config.velocity_limit_deg_s) * config.velocity_scale
    amax = np.radians(config.acceleration_limit_deg_s2)
    if vmax.shape != (ndof,) or amax.shape != (ndof,):
        raise DrakeUsError(f"timing limits must have {ndof} entries")
    # Drop repeated samples: toppra needs a strictly increasing path parameter.
    dp = np.linalg.norm(np.diff(p_path, axis=0), axis=1)
    dq = np.linalg.norm(np.diff(q_path, axis=0), axis=1)
    keep = np.concatenate([[True], (dp > 1e-6) | (dq > 1e-6)])
    q_path, p_path = q_path[keep], p_path[keep]
    if len(q_path) < 2:
        raise DrakeUsError("the joint path does not move")
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p_path, axis=0), axis=1))])
    # Path parameter: arc length plus a joint-space term so pure rotations still advance it.
    s = np.concatenate([[0.0], np.cumsum(
        np.linalg.norm(np.diff(p_path, axis=0), axis=1)
        + 0.1 * np.linalg.norm(np.diff(q_path, axis=0), axis=1))])
    s = s / s[-1]
    waypoints = np.column_stack([q_path, arc])
    # Linear interpolation between dense samples keeps the spline from overshooting a joint
    # limit; a cubic through a few points (a straight joint-space move) is exact either way.
    if len(s) < 4:
        s_dense = np.linspace(0.0, 1.0, 4)
        waypoints = np.array([np.interp(s_dense, s, w) for w in waypoints.T]).T
        s = s_dense
    start = time.perf_counter()
    path = toppra.SplineInterpolator(s, waypoints)
    vlim = np.column_stack([-np.append(vmax, speed), np.append(vmax, speed)])
    alim = np.column_stack([-np.append(amax, config.scan_acceleration_m_s2),
                            np.append(amax, config.scan_acceleration_m_s2)])
    constraints = [toppra.constraint.JointVelocityConstraint(vlim),
                   toppra.constraint.JointAccelerationConstraint(alim)]
    gridpoints = np.linspace(0.0, 1.0, int(np.clip(len(s) * 2, 100, 400)))
    instance = toppra.algorithm.TOPPRA(constraints, path, gridpoints=gridpoints,
                                       parametrizer="ParametrizeConstAccel")
    trajectory = instance.compute_trajectory(0.0, 0.0)
    solve_time = time.perf_counter() - start
    if trajectory is None:
        raise DrakeUsError("toppra found no feasible timing for the path under the given limits")
    duration = float(trajectory.duration)
    num = max(int(np.ceil(duration / config.sample_period_s)), 2) + 1
    ts = np.linspace(0.0, duration, num)
    qs = trajectory(ts)[:, :ndof]
    qds = trajectory(ts, 1)[:, :ndof]
    qds[0] = 0.0
    qds[-1] = 0.0
    pp = PiecewisePolynomial.CubicHermite(ts, qs.T, qds.T)
    return TimedPath(trajectory=pp, duration=duration, solve_time_s=solve_time)
