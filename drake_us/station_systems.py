"""Small LeafSystems the station uses to give sim and hardware the same ``probe.wrench`` port."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import SceneGraph
from pydrake.multibody.plant import ContactResults, MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable, ModelInstanceIndex
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer


def SumWrenchOnBodies(contact_results: ContactResults, body_indices: set,
                      geometry_ids: set, p_WQ: np.ndarray) -> np.ndarray:
    """Total contact wrench ``[tau; f]`` on a set of bodies about point Q, expressed in W.

    Args:
      contact_results: Drake's contact results (hydroelastic and point pairs).
      body_indices: the BodyIndex values that make up the probe (for point contacts).
      geometry_ids: the collision GeometryIds of those bodies (for hydroelastic contacts).
      p_WQ: (3,) the point the torque is taken about, world frame, metres.

    Runs every control tick: the few contacts are summed in plain Python, which for 3-vectors
    is several times faster than numpy's cross/concatenate.
    """
    tx = ty = tz = fx = fy = fz = 0.0
    qx, qy, qz = p_WQ.tolist()
    terms = []
    for i in range(contact_results.num_hydroelastic_contacts()):
        info = contact_results.hydroelastic_contact_info(i)
        surface = info.contact_surface()
        # F_Ac_W acts on the body of geometry M at the surface centroid; N's body gets -F.
        sign = (1.0 if surface.id_M() in geometry_ids else 0.0) - (
            1.0 if surface.id_N() in geometry_ids else 0.0)
        if sign != 0.0:
            spatial = info.F_Ac_W()
            terms.append((sign, surface.centroid(), spatial.translational(), spatial.rotational()))
    for i in range(contact_results.num_point_pair_contacts()):
        info = contact_results.point_pair_contact_info(i)
        # contact_force() acts on body B at the contact point; body A gets its negative.
        sign = (1.0 if info.bodyB_index() in body_indices else 0.0) - (
            1.0 if info.bodyA_index() in body_indices else 0.0
        )
        if sign != 0.0:
            terms.append((sign, info.contact_point(), info.contact_force(), None))
    for sign, p_WC, f_W, tau_W in terms:
        f0, f1, f2 = f_W.tolist()
        f0, f1, f2 = sign * f0, sign * f1, sign * f2
        c0, c1, c2 = p_WC.tolist()
        r0, r1, r2 = c0 - qx, c1 - qy, c2 - qz
        fx += f0
        fy += f1
        fz += f2
        tx += r1 * f2 - r2 * f1
        ty += r2 * f0 - r0 * f2
        tz += r0 * f1 - r1 * f0
        if tau_W is not None:
            t0, t1, t2 = tau_W.tolist()
            tx += sign * t0
            ty += sign * t1
            tz += sign * t2
    return np.array([tx, ty, tz, fx, fy, fz])


class ProbeWrenchFromContact(LeafSystem):
    """Contact wrench on the probe, from the simulated plant's contact results.

    .. pydrake_system::

        name: ProbeWrenchFromContact
        input_ports:
        - contact_results
        - query_object
        output_ports:
        - wrench

    ``contact_results``: the plant's. ``query_object``: the SceneGraph's, for the pose of the
    probe body (one frame, where the plant's ``body_poses`` would convert every body's pose to
    Python every tick). ``wrench``: (6,) ``[tau; f]`` on the probe about its tip frame's origin,
    expressed in W (N m, N). When the probe presses on the patient, ``f`` points out of the
    patient.
    """

    def __init__(self, plant: MultibodyPlant, scene_graph: SceneGraph,
                 probe_instance: ModelInstanceIndex, tip_frame_name: str):
        super().__init__()
        tip = plant.GetFrameByName(tip_frame_name, probe_instance)
        self._tip_body_frame_id = plant.GetBodyFrameIdOrThrow(tip.body().index())
        self._p_BodyTip = tip.GetFixedPoseInBodyFrame().translation()
        self._probe_bodies = set(plant.GetBodyIndices(probe_instance))
        self._probe_geometries = {
            geometry_id for index in self._probe_bodies
            for geometry_id in plant.GetCollisionGeometriesForBody(plant.get_body(index))}
        self._contact_port = self.DeclareAbstractInputPort(
            "contact_results", AbstractValue.Make(ContactResults())
        )
        self._query_input = self.DeclareAbstractInputPort(
            "query_object", scene_graph.get_query_output_port().Allocate())
        # Only the two inputs: by default a Python output depends on time and all state too, and
        # the tick log (a publish event, after the clock has moved) would sum the contacts a
        # second time every tick. SceneGraph's query port already depends on the poses it is fed.
        self._wrench_port = self.DeclareVectorOutputPort(
            "wrench", 6, self._CalcWrench,
            prerequisites_of_calc={self._contact_port.ticket(), self._query_input.ticket()})

    def get_contact_results_input_port(self):
        return self._contact_port

    def get_query_object_input_port(self):
        return self._query_input

    def get_wrench_output_port(self):
        return self._wrench_port

    def _CalcWrench(self, context, output: BasicVector):
        # [R | p] of the probe body in W in one pybind call (RigidTransform's multiply() and @ go
        # through a Python shape-matching wrapper, which at 1 kHz costs more than the product).
        X_WBody = self._query_input.Eval(context).GetPoseInWorld(
            self._tip_body_frame_id).GetAsMatrix34()
        p_WTip = X_WBody[:, :3] @ self._p_BodyTip + X_WBody[:, 3]
        contact_results = self._contact_port.Eval(context)
        output.SetFromVector(
            SumWrenchOnBodies(contact_results, self._probe_bodies, self._probe_geometries, p_WTip)
        )


class ProbeWrenchFromJointTorques(LeafSystem):
    """Probe wrench estimated from the iiwa's external joint torques (hardware).

    Solves ``tau_ext = J^T F`` in the least-squares sense, with ``J`` the (6, 7) spatial velocity
    Jacobian of the probe tip in W at the measured joint positions; the plant's Context lives in a
    cache entry of this system's Context, so the system holds no mutable state of its own.

    .. pydrake_system::

        name: ProbeWrenchFromJointTorques
        input_ports:
        - position_measured
        - torque_external
        output_ports:
        - wrench
    """

    def __init__(self, plant: MultibodyPlant, tip_frame_name: str, *, damping: float = 1e-3):
        super().__init__()
        self._plant = plant
        self._tip = plant.GetFrameByName(tip_frame_name)
        self._damping = damping
        n = plant.num_positions()
        self._position_port = self.DeclareVectorInputPort("position_measured", n)
        self._torque_port = self.DeclareVectorInputPort("torque_external", n)
        self._plant_context_cache = self.DeclareCacheEntry(
            "plant context at the measured positions",
            ValueProducer(
                allocate=lambda: AbstractValue.Make(plant.CreateDefaultContext()),
                calc=self._CalcPlantContext,
            ),
            {self._position_port.ticket()},
        )
        self._wrench_port = self.DeclareVectorOutputPort("wrench", 6, self._CalcWrench)

    def get_position_input_port(self):
        return self._position_port

    def get_torque_input_port(self):
        return self._torque_port

    def get_wrench_output_port(self):
        return self._wrench_port

    def _CalcPlantContext(self, context, value):
        self._plant.SetPositions(value.get_mutable_value(), self._position_port.Eval(context))

    def _CalcWrench(self, context, output: BasicVector):
        plant_context = self._plant_context_cache.Eval(context)
        world = self._plant.world_frame()
        J = self._plant.CalcJacobianSpatialVelocity(
            plant_context, JacobianWrtVariable.kQDot, self._tip, np.zeros(3), world, world
        )
        tau = self._torque_port.Eval(context)
        # Damped least squares: near singular poses the estimate stays bounded.
        A = J @ J.T + self._damping * np.eye(6)
        output.SetFromVector(np.linalg.solve(A, J @ tau))


class PatientLiftServo(LeafSystem):
    """Stiff PD servo (with gravity feed-forward) on the patient's vertical lift joint.

    .. pydrake_system::

        name: PatientLiftServo
        input_ports:
        - height
        - state
        output_ports:
        - force

    ``height``: desired lift (m, along W's z, 0 = the scenario's X_WA); ``state``: the joint's
    ``[z, zdot]``; ``force``: joint force (N). The gains put the closed loop at ``bandwidth_hz``,
    critically damped, for the patient's mass.
    """

    def __init__(self, *, mass_kg: float, bandwidth_hz: float, gravity_m_s2: float = 9.81):
        super().__init__()
        omega = 2.0 * np.pi * bandwidth_hz
        self._kp = mass_kg * omega**2
        self._kd = 2.0 * mass_kg * omega
        self._weight_N = mass_kg * gravity_m_s2
        self._height_port = self.DeclareVectorInputPort("height", 1)
        self._state_port = self.DeclareVectorInputPort("state", 2)
        self._force_port = self.DeclareVectorOutputPort("force", 1, self._CalcForce)

    def get_height_input_port(self):
        return self._height_port

    def get_state_input_port(self):
        return self._state_port

    def get_force_output_port(self):
        return self._force_port

    def _CalcForce(self, context, output: BasicVector):
        z, zdot = self._state_port.Eval(context)
        z_desired = self._height_port.Eval(context)[0]
        output.SetAtIndex(0, self._kp * (z_desired - z) - self._kd * zdot + self._weight_N)
