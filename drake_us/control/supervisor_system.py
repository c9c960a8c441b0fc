"""The safety supervisor as a discrete Drake system between the controller and the robot."""

from __future__ import annotations

import logging
import math

import numpy as np
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import LeafSystem

from drake_us.control.hybrid_impedance import ContactForceFromWrench
from drake_us.robot.model import DeclarePlantStateCache, RobotModel
from drake_us.control.safety import (
    REASON_TEXT, CheckLimits, HoldTorque, MinJerk, Mode, NextMode, Reason, RetractJointStep,
    SafetyConfig, ValidateSafetyConfig)

_log = logging.getLogger(__name__)

# The status group (also the ``status`` output).
_MODE = 0
_REASON = 1
_T_TRIGGER = 2
_FORCE = 3
_STATUS_SIZE = 4
# The memory group.
_TAU = slice(0, 7)
_Q_LATCH = slice(7, 14)
_DQ_RETRACT = slice(14, 21)
_FORCE_RATE = 21
_FORCE_FILTERED = 22   # the force low-passed by force_filter_s, whose rate is watched, N
_MEMORY_SIZE = 23


class SafetySupervisor(LeafSystem):
    """Checks every tick that the scan is safe and takes over the robot when it is not.

    .. pydrake_system::

        name: SafetySupervisor
        input_ports:
        - torque_command
        - iiwa_state
        - probe_wrench
        - estop (optional)
        - state_timestamp (optional)
        - command_timestamp (optional)
        - image_timestamp (optional)
        output_ports:
        - iiwa_torque
        - status

    ``torque_command``: (7,) the controller's torque, N m. ``iiwa_state``: (14,) measured q, v.
    ``probe_wrench``: (6,) contact wrench on the probe in W. ``estop``: (1,) > 0.5 = pressed.
    ``*_timestamp``: (1,) time at which that input was last refreshed, s; a watchdog holds the
    robot when one is older than its deadline (unconnected = not watched).
    ``iiwa_torque``: the controller's torque (clipped to the effort limits) in NOMINAL, the
    supervisor's own hold/retract torque otherwise. ``status``: (4,) mode, reason, time of the
    last intervention (s) and the measured pressing force (N).

    Every intervention is logged (``logging.WARNING``) with its time and reason, and stays in
    ``status``; :func:`Interventions` decodes a logged ``status`` history.
    """

    def __init__(self, robot: RobotModel, config: SafetyConfig, *, add_gravity: bool):
        super().__init__()
        ValidateSafetyConfig(config)
        self._config = config
        self._robot = robot
        self._plant = robot.plant
        self._add_gravity = add_gravity
        self._tau_max = robot.effort_limit
        self._neg_tau_max = -robot.effort_limit
        # Bounds as plain lists: CheckLimits compares floats (see safety.py).
        self._workspace = ([float(b) for b in config.workspace_lower_m],
                           [float(b) for b in config.workspace_upper_m])
        self._command_port = self.DeclareVectorInputPort("torque_command", 7)
        self._state_port = self.DeclareVectorInputPort("iiwa_state", 14)
        self._wrench_port = self.DeclareVectorInputPort("probe_wrench", 6)
        self._estop_port = self.DeclareVectorInputPort("estop", 1)
        self._state_stamp_port = self.DeclareVectorInputPort("state_timestamp", 1)
        self._command_stamp_port = self.DeclareVectorInputPort("command_timestamp", 1)
        self._image_stamp_port = self.DeclareVectorInputPort("image_timestamp", 1)
        # ``status`` is a discrete-state group read out by Drake's (C++) state output port, so
        # logging it costs no Python call per tick.
        self._status_index = self.DeclareDiscreteState(_STATUS_SIZE)
        self._memory_index = self.DeclareDiscreteState(_MEMORY_SIZE)
        self._plant_context_cache = DeclarePlantStateCache(self, self._plant, self._state_port)
        self.DeclarePeriodicDiscreteUpdateEvent(config.period_s, 0.0, self._Update)
        self._torque_port = self.DeclareVectorOutputPort(
            "iiwa_torque", 7, self._CalcTorque,
            prerequisites_of_calc={self.xd_ticket(),
                                   self.input_port_ticket(self._command_port.get_index())})
        self.DeclareStateOutputPort("status", self._status_index)
        self._world = self._plant.world_frame()
        self._tip = robot.tip_frame
        self._zero3 = np.zeros(3)
        margin = config.joint_margin_rad
        self._joint_bounds = ((robot.position_lower + margin).tolist(),
                              (robot.position_upper - margin).tolist())

    def _Optional(self, port, context):
        return float(port.Eval(context)[0]) if port.HasValue(context) else None

    def _Update(self, context, discrete_state):
        c = self._config
        t = context.get_time()
        status = context.get_discrete_state(self._status_index).get_value().copy()
        x = context.get_discrete_state(self._memory_index).get_value().copy()
        state = self._state_port.Eval(context)
        q, v = state[:7], state[7:]
        pc = self._plant_context_cache.Eval(context)
        plant = self._plant
        X_WP = plant.CalcRelativeTransform(pc, self._world, self._tip).GetAsMatrix34()
        J = plant.CalcJacobianSpatialVelocity(pc, JacobianWrtVariable.kV, self._tip, self._zero3,
                                              self._world, self._world)
        R_WP = X_WP[:, :3]
        force = ContactForceFromWrench(self._wrench_port.Eval(context), R_WP)
        tau_cmd = self._command_port.Eval(context)
        estop = self._estop_port.HasValue(context) and self._estop_port.Eval(context)[0] > 0.5
        mode = Mode(int(status[_MODE]))
        if t > 0.0:
            # The rate is that of the force low-passed by force_filter_s (0: the force itself);
            # a noisy estimate (the real iiwa's) differentiated raw would trip the look-ahead.
            beta = c.period_s / (c.force_filter_s + c.period_s)
            filtered = x[_FORCE_FILTERED] + beta * (force - x[_FORCE_FILTERED])
            alpha = min(c.period_s / c.force_rate_filter_s, 1.0)
            rate = (filtered - x[_FORCE_FILTERED]) / c.period_s
            x[_FORCE_RATE] += alpha * (rate - x[_FORCE_RATE])
            x[_FORCE_FILTERED] = filtered
        else:
            x[_FORCE_FILTERED] = force
        reason = CheckLimits(
            c, t=t, force_N=force, force_rate_N_s=x[_FORCE_RATE], p_WP=X_WP[:, 3],
            speed_m_s=math.sqrt(_SquaredNorm(J[3:] @ v)), q=q, q_lower=self._robot.position_lower,
            q_upper=self._robot.position_upper, tau_command=tau_cmd, estop=estop,
            state_stamp=self._Optional(self._state_stamp_port, context),
            command_stamp=self._Optional(self._command_stamp_port, context),
            image_stamp=self._Optional(self._image_stamp_port, context), workspace=self._workspace,
            joint_bounds=self._joint_bounds)
        new_mode = NextMode(mode, reason)
        if new_mode != mode:
            status[_T_TRIGGER] = t
            status[_REASON] = reason
            x[_Q_LATCH] = q
            x[_DQ_RETRACT] = (RetractJointStep(J, R_WP, c.retract_distance_m)
                              if new_mode == Mode.RETRACT else 0.0)
            _log.warning("t=%.3f s: safety supervisor %s -> %s: %s (force %.1f N)", t,
                         mode.name, new_mode.name, REASON_TEXT[reason], force)
        if new_mode == Mode.RETRACT and t - status[_T_TRIGGER] >= c.retract_duration_s:
            # Retract finished: hold where it ended.
            x[_Q_LATCH] = x[_Q_LATCH] + x[_DQ_RETRACT]
            x[_DQ_RETRACT] = 0.0
            status[_T_TRIGGER] = t
            status[_REASON] = Reason.RETRACT_DONE
            new_mode = Mode.STOPPED
            _log.warning("t=%.3f s: safety supervisor RETRACT -> STOPPED: %s", t,
                         REASON_TEXT[Reason.RETRACT_DONE])
        status[_MODE] = new_mode
        status[_FORCE] = force
        if new_mode == Mode.NOMINAL:
            x[_TAU] = 0.0
        else:
            M = plant.CalcMassMatrix(pc)
            dq = x[_DQ_RETRACT]
            if new_mode == Mode.RETRACT:
                T = c.retract_duration_s
                s, ds, dds = MinJerk((t - status[_T_TRIGGER]) / T)
                q_t, v_t, a_t = x[_Q_LATCH] + s * dq, ds / T * dq, dds / T**2 * dq
            else:
                q_t, v_t, a_t = x[_Q_LATCH], np.zeros(7), np.zeros(7)
            tau = HoldTorque(c, M, q, v, q_t, v_t, a_t)
            if self._add_gravity:
                tau = tau - plant.CalcGravityGeneralizedForces(pc)
            x[_TAU] = np.clip(tau, -self._tau_max, self._tau_max)
        discrete_state.set_value(self._status_index, status)
        discrete_state.set_value(self._memory_index, x)

    def _CalcTorque(self, context, output):
        mode = context.get_discrete_state(self._status_index).GetAtIndex(_MODE)
        if int(mode) == Mode.NOMINAL:
            # Pass-through without an extra tick of delay; never beyond the effort limits and
            # never a NaN (a non-finite command becomes zero here and a HOLD at the next tick).
            tau = self._command_port.Eval(context)
            # A sum is finite only if every entry is (torques are far from overflowing it).
            if not math.isfinite(float(tau.sum())):
                tau = np.zeros(7)
            output.SetFromVector(np.minimum(np.maximum(tau, self._neg_tau_max), self._tau_max))
        else:
            output.SetFromVector(context.get_discrete_state(self._memory_index).get_value()[_TAU])


def _SquaredNorm(a: np.ndarray) -> float:
    return float(a @ a)


def Interventions(times: np.ndarray, status: np.ndarray) -> list[tuple[float, str, str]]:
    """Decodes a logged ``status`` history (4, K) into (time, mode, reason) per intervention."""
    out = []
    last = (Mode.NOMINAL, None)
    for k in range(status.shape[1]):
        mode, reason = Mode(int(status[0, k])), Reason(int(status[1, k]))
        if mode != Mode.NOMINAL and (mode, reason) != last:
            out.append((float(status[2, k]), mode.name.lower(), REASON_TEXT[reason]))
        last = (mode, reason)
    return out
