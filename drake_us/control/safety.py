"""Safety supervisor logic (plain functions): which limit is violated, and what to do about it.

Modes: NOMINAL passes the controller's torque through; HOLD keeps the arm where it was when the
intervention started; RETRACT moves the probe back along its beam axis and then STOPPED holds it;
an e-stop goes straight to STOPPED. Interventions latch: leaving them is an operator decision.
"""

# No `from __future__ import annotations`: yaml_load_typed needs real field types.

import dataclasses
import enum
import math
import typing

import numpy as np

from drake_us.errors import DrakeUsError


class Mode(enum.IntEnum):
    NOMINAL = 0
    HOLD = 1
    RETRACT = 2
    STOPPED = 3


class Reason(enum.IntEnum):
    NONE = 0
    ESTOP = 1
    FORCE_LIMIT = 2
    STALE_STATE = 3
    STALE_COMMAND = 4
    STALE_IMAGE = 5
    SPEED_LIMIT = 6
    WORKSPACE = 7
    JOINT_LIMIT = 8
    BAD_COMMAND = 9
    RETRACT_DONE = 10


REASON_TEXT = {
    Reason.NONE: "none",
    Reason.ESTOP: "e-stop pressed",
    Reason.FORCE_LIMIT: "contact force above (or about to pass) the limit",
    Reason.STALE_STATE: "robot state not updated within the deadline",
    Reason.STALE_COMMAND: "controller command not updated within the deadline",
    Reason.STALE_IMAGE: "camera/ultrasound image not updated within the deadline",
    Reason.SPEED_LIMIT: "probe speed above the limit",
    Reason.WORKSPACE: "probe outside the workspace box",
    Reason.JOINT_LIMIT: "joint within the margin of its limit",
    Reason.BAD_COMMAND: "controller command not finite",
    Reason.RETRACT_DONE: "retract finished",
}


@dataclasses.dataclass
class SafetyConfig:
    """Limits the supervisor enforces."""

    # Largest allowed pressing force along the beam, N; above it the probe retracts.
    force_limit_N: float = 15.0
    # The retract also starts when the force, extrapolated this far ahead at its current rate
    # of rise, would pass the limit (s): a retract takes a few ms to get going, a fast-rising
    # force (the patient moving into the probe) would overshoot the limit meanwhile.
    force_lookahead_s: float = 0.02
    # Time constant of the force-rate filter, s.
    force_rate_filter_s: float = 0.005
    # Time constant of a low-pass on the force before its rate is taken, s (0: none). With a
    # noisy force estimate (the real iiwa's joint-torque estimate, ~0.5 N per tick) the raw
    # tick-to-tick rate is hundreds of N/s of noise; the limit itself is always checked on the
    # unfiltered force.
    force_filter_s: float = 0.0
    # Largest allowed probe-tip speed, m/s.
    speed_limit_m_s: float = 0.12
    # Workspace box of the probe tip in W (around the patient and above the table), m.
    workspace_lower_m: typing.List[float] = dataclasses.field(
        default_factory=lambda: [0.20, -0.80, 0.02])
    workspace_upper_m: typing.List[float] = dataclasses.field(
        default_factory=lambda: [1.00, 0.50, 0.90])
    # Joints may not come closer than this to their limits, rad.
    joint_margin_rad: float = 0.035
    # Deadlines of the watchdogs, s (inputs whose timestamp port is not connected are not watched).
    state_deadline_s: float = 0.02
    command_deadline_s: float = 0.02
    image_deadline_s: float = 0.5
    # Retract distance along the beam axis, m, and its duration, s (minimum-jerk profile; fast,
    # since moving away from the patient is the safe direction).
    retract_distance_m: float = 0.03
    retract_duration_s: float = 0.06
    # Hold/retract joint-space gains (computed torque, per unit inertia): stiffness 1/s^2 and
    # damping 1/s. Overdamped so that a stop is fast and does not oscillate.
    hold_stiffness_1_s2: float = 4000.0
    hold_damping_1_s: float = 400.0
    # Update period, s.
    period_s: float = 0.001


def ValidateSafetyConfig(config: SafetyConfig) -> None:
    lower = np.asarray(config.workspace_lower_m, float)
    upper = np.asarray(config.workspace_upper_m, float)
    if lower.shape != (3,) or upper.shape != (3,) or not np.all(lower < upper):
        raise DrakeUsError("the workspace box needs 3 lower bounds below 3 upper bounds (m)")
    for name in ("force_limit_N", "speed_limit_m_s", "state_deadline_s", "command_deadline_s",
                 "image_deadline_s", "retract_duration_s", "period_s"):
        value = getattr(config, name)
        if not (np.isfinite(value) and value > 0):
            raise DrakeUsError(f"safety setting {name} must be a positive number")
    if not (np.isfinite(config.force_filter_s) and config.force_filter_s >= 0):
        raise DrakeUsError("safety setting force_filter_s must be a number >= 0")


def CheckLimits(config: SafetyConfig, *, t: float, force_N: float, p_WP: np.ndarray,
                force_rate_N_s: float = 0.0,
                speed_m_s: float, q: np.ndarray, q_lower: np.ndarray, q_upper: np.ndarray,
                tau_command: np.ndarray, estop: bool, state_stamp: float | None,
                command_stamp: float | None, image_stamp: float | None,
                workspace: tuple[np.ndarray, np.ndarray] | None = None,
                joint_bounds: tuple[np.ndarray, np.ndarray] | None = None) -> Reason:
    """The most urgent violated limit (NONE if all is well); order = priority.

    ``workspace`` (lower, upper) and ``joint_bounds`` = (q_lower + margin, q_upper - margin), as
    arrays or lists, may be passed precomputed (the supervisor calls this every millisecond).
    """
    if estop:
        return Reason.ESTOP
    if force_N > config.force_limit_N or (
            force_N + config.force_lookahead_s * max(force_rate_N_s, 0.0) > config.force_limit_N):
        return Reason.FORCE_LIMIT
    if state_stamp is not None and t - state_stamp > config.state_deadline_s:
        return Reason.STALE_STATE
    if command_stamp is not None and t - command_stamp > config.command_deadline_s:
        return Reason.STALE_COMMAND
    if image_stamp is not None and t - image_stamp > config.image_deadline_s:
        return Reason.STALE_IMAGE
    # The vector checks compare plain floats: on 3- and 7-vectors, once per millisecond, that is
    # cheaper than numpy's reductions (and NaN fails every comparison, so it is caught too).
    if not all(map(math.isfinite, np.asarray(tau_command, dtype=float).tolist())):
        return Reason.BAD_COMMAND
    if speed_m_s > config.speed_limit_m_s:
        return Reason.SPEED_LIMIT
    lower, upper = workspace if workspace is not None else (
        config.workspace_lower_m, config.workspace_upper_m)
    if not _Within(p_WP, lower, upper):
        return Reason.WORKSPACE
    if joint_bounds is None:
        margin = config.joint_margin_rad
        joint_bounds = (np.asarray(q_lower) + margin, np.asarray(q_upper) - margin)
    if not _Within(q, *joint_bounds):
        return Reason.JOINT_LIMIT
    return Reason.NONE


def _Within(x, lower, upper) -> bool:
    """lower <= x <= upper elementwise (False for NaN); the bounds as arrays or lists."""
    lower = lower.tolist() if isinstance(lower, np.ndarray) else lower
    upper = upper.tolist() if isinstance(upper, np.ndarray) else upper
    return all(lo <= xi <= hi for xi, lo, hi in zip(
        np.asarray(x, dtype=float).tolist(), lower, upper))


def NextMode(mode: Mode, reason: Reason) -> Mode:
    """Where a violation takes each mode (interventions only escalate)."""
    if reason == Reason.ESTOP:
        return Mode.STOPPED
    if mode in (Mode.RETRACT, Mode.STOPPED):
        return mode
    if reason == Reason.FORCE_LIMIT:
        return Mode.RETRACT
    if reason != Reason.NONE:
        return Mode.HOLD
    return mode


def RetractJointStep(J_WP_W: np.ndarray, R_WP: np.ndarray, distance_m: float) -> np.ndarray:
    """Joint displacement (7,) that moves the tip ``distance_m`` back along -z_P, orientation kept.

    A damped least-squares step: exact to first order, a few 0.1 mm off over 3 cm.
    """
    dX = np.zeros(6)
    dX[3:] = -distance_m * R_WP[:, 2]
    JJt = J_WP_W @ J_WP_W.T + 1e-6 * np.eye(6)
    return J_WP_W.T @ np.linalg.solve(JJt, dX)


def MinJerk(s: float) -> tuple[float, float, float]:
    """Minimum-jerk 0 -> 1 for s in [0, 1]: value, first and second derivative w.r.t. s."""
    s = min(max(s, 0.0), 1.0)
    return (s**3 * (10 - 15 * s + 6 * s * s), 30 * s * s * (1 - s) ** 2,
            60 * s * (1 - s) * (1 - 2 * s))


def HoldTorque(config: SafetyConfig, M: np.ndarray, q: np.ndarray, v: np.ndarray,
               q_target: np.ndarray, v_target: np.ndarray, a_target: np.ndarray) -> np.ndarray:
    """Computed-torque tracking of a joint target (gravity excluded), N m."""
    a = a_target + config.hold_stiffness_1_s2 * (q_target - q) + config.hold_damping_1_s * (v_target - v)
    return M @ a
