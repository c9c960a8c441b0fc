"""The hybrid impedance controller as a discrete Drake system (1 kHz by default)."""

from __future__ import annotations

import numpy as np
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import LeafSystem

from drake_us.control.hybrid_impedance import (
    ContactForceFromWrench, HybridImpedanceLaw, ImpedanceConfig)
from drake_us.robot.model import DeclarePlantStateCache, RobotModel
from drake_us.planning import command as cmd

# Layout of the controller's memory (the discrete state group not exposed on a port).
_OFFSET = 0
_LIMITED = 1
_MODE = 2
_MEMORY_SIZE = 3
# Phases in which the beam axis is the compliant spring (contact may happen).
_COMPLIANT_PHASES = (cmd.Phase.DESCEND, cmd.Phase.SCAN, cmd.Phase.LIFTOFF)


class HybridImpedanceController(LeafSystem):
    """Task-space hybrid impedance/force control of the probe (see hybrid_impedance.py).

    .. pydrake_system::

        name: HybridImpedanceController
        input_ports:
        - command
        - iiwa_state
        - probe_wrench
        output_ports:
        - iiwa_torque
        - measured_force
        - command_timestamp

    ``command``: the trajectory source's vector (drake_us.planning.command). ``iiwa_state``: (14,)
    measured q and v. ``probe_wrench``: (6,) contact wrench on the probe ``[tau; f]`` in W (the
    station's ``probe.wrench``: contact results in sim, external torques on hardware).
    ``iiwa_torque``: (7,) torque command, N m, held between updates; gravity is added only when
    ``add_gravity`` (the driver does not compensate it). ``measured_force``: beam-axis pressing
    force used at the last update, N. ``command_timestamp``: time of the last update, s.
    """

    def __init__(self, robot: RobotModel, config: ImpedanceConfig, *, add_gravity: bool):
        super().__init__()
        self._robot = robot
        self._plant = robot.plant
        self._law = HybridImpedanceLaw(config, effort_limit=robot.effort_limit,
                                       velocity_limit=robot.velocity_limit)
        self._add_gravity = add_gravity
        self._command_port = self.DeclareVectorInputPort("command", cmd.SIZE)
        self._state_port = self.DeclareVectorInputPort("iiwa_state", 14)
        self._wrench_port = self.DeclareVectorInputPort("probe_wrench", 6)
        # Each output is a discrete-state group of its own, read out by Drake's (C++) state
        # output port: at 1 kHz, a Python output callback per port would cost more than the
        # control law.
        self._tau_index = self.DeclareDiscreteState(7)
        self._force_index = self.DeclareDiscreteState(1)
        self._stamp_index = self.DeclareDiscreteState(1)
        self._memory_index = self.DeclareDiscreteState(_MEMORY_SIZE)
        # The arm-plus-probe plant's context lives in this system's cache, keyed on the state
        # input, so kinematics and the mass matrix are computed once per tick and never shared.
        self._plant_context_cache = DeclarePlantStateCache(self, self._plant, self._state_port)
        self.DeclarePeriodicDiscreteUpdateEvent(config.period_s, 0.0, self._Update)
        self._torque_port = self.DeclareStateOutputPort("iiwa_torque", self._tau_index)
        self.DeclareStateOutputPort("measured_force", self._force_index)
        self.DeclareStateOutputPort("command_timestamp", self._stamp_index)
        self._zero3 = np.zeros(3)
        self._world = self._plant.world_frame()
        self._tip = robot.tip_frame

    def UpdateOnce(self, context, discrete_state) -> None:
        """One controller tick (also what the benchmark times)."""
        x = self._state_port.Eval(context)
        command = self._command_port.Eval(context)
        F_W = self._wrench_port.Eval(context)
        pc = self._plant_context_cache.Eval(context)
        plant = self._plant
        # [R_WP | p_WP] in one call: each pybind call counts at 1 kHz.
        X_WP = plant.CalcRelativeTransform(pc, self._world, self._tip).GetAsMatrix34()
        J = plant.CalcJacobianSpatialVelocity(pc, JacobianWrtVariable.kV, self._tip, self._zero3,
                                              self._world, self._world)
        M = plant.CalcMassMatrix(pc)
        gravity = -plant.CalcGravityGeneralizedForces(pc) if self._add_gravity else None
        R_WP = X_WP[:, :3]
        measured = ContactForceFromWrench(F_W, R_WP)
        old = context.get_discrete_state(self._memory_index).get_value()
        target = float(command[cmd.TARGET_FORCE])
        step = self._law.Update(
            q=x[:7], v=x[7:], R_WP=R_WP, p_WP=X_WP[:, 3], J_WP_W=J, M=M,
            R_WPd=command[cmd.R_WPD].reshape(3, 3), p_WPd=command[cmd.P_WPD],
            V_WPd_W=command[cmd.V_WPD], q_posture=command[cmd.Q_REF], force_mode=target > 0.0,
            target_force_N=target, measured_force_N=measured, force_offset_m=old[_OFFSET],
            was_force_mode=old[_MODE] > 0.5,
            compliant_beam=int(command[cmd.PHASE]) in _COMPLIANT_PHASES, gravity_torque=gravity)
        discrete_state.set_value(self._tau_index, step.tau)
        discrete_state.set_value(self._force_index, [measured])
        discrete_state.set_value(self._stamp_index, [context.get_time()])
        discrete_state.set_value(self._memory_index,
                                 [step.force_offset_m, float(step.limited), float(target > 0.0)])

    def _Update(self, context, discrete_state):
        self.UpdateOnce(context, discrete_state)
