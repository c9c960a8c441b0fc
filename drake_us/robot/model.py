"""The controller's own model of the robot: the iiwa with the probe welded at its calibrated pose.

Controllers and planners never use the station's plant (which holds the table, the patient and
contact): they build this small arm-plus-probe plant from the same scenario, so their kinematics
is exactly the station's while their contexts stay private.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.math import RigidTransform
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import ValueProducer

from drake_us.calibration import LoadCalibration

IIWA_JOINT_NAMES = tuple(f"iiwa_joint_{i}" for i in range(1, 8))
# KUKA LBR iiwa 14 R820 rated joint speeds, deg/s (the URDF carries the same values).
IIWA_VELOCITY_LIMIT_DEG_S = (85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0)


@dataclasses.dataclass
class RobotModel:
    """A finalized arm-plus-probe plant and the handles planners and controllers use."""

    plant: MultibodyPlant
    # The probe tip frame P (+z along the beam, +x along the array).
    tip_frame: object
    # The flange frame F (iiwa_link_7).
    flange_frame: object
    # Joint limits from the model: (7,) rad, rad, rad/s, N m.
    position_lower: np.ndarray
    position_upper: np.ndarray
    velocity_limit: np.ndarray
    effort_limit: np.ndarray
    # Pose of the tip in the flange (from the mount calibration).
    X_FP: RigidTransform


def MakeRobotModel(scenario) -> RobotModel:
    """Builds the iiwa (base welded at the world origin, W = B) with the probe on its flange.

    Args:
      scenario: a :class:`drake_us.scenario.Scenario`; its ``iiwa_model``, ``probe.model``,
        ``probe.tip_frame`` and ``probe.mount_calibration`` (X_FP) are used.
    """
    from drake_us.station import AddStationModels  # the station's own model loading

    plant = MultibodyPlant(0.0)
    instances = AddStationModels(scenario, plant, with_scene=False)
    iiwa = instances["iiwa"]
    tip = plant.GetFrameByName(scenario.probe.tip_frame, instances["probe"])
    flange = plant.GetFrameByName("iiwa_link_7", iiwa)
    X_FP = LoadCalibration(scenario.ResolvePath(scenario.probe.mount_calibration)).X
    plant.Finalize()
    joints = [plant.GetJointByName(n, iiwa) for n in IIWA_JOINT_NAMES]
    effort = []
    for j in joints:
        limit = np.inf
        for a in plant.GetJointActuatorIndices(iiwa):
            act = plant.get_joint_actuator(a)
            if act.joint().index() == j.index():
                limit = act.effort_limit()
        effort.append(limit)
    return RobotModel(
        plant=plant, tip_frame=tip, flange_frame=flange,
        position_lower=np.array([j.position_lower_limits()[0] for j in joints]),
        position_upper=np.array([j.position_upper_limits()[0] for j in joints]),
        velocity_limit=np.radians(IIWA_VELOCITY_LIMIT_DEG_S),
        effort_limit=np.array(effort), X_FP=X_FP)



def DeclarePlantStateCache(system, plant: MultibodyPlant, state_port):
    """Declares on ``system`` a cache entry holding ``plant``'s Context at the (q, v) read from
    ``state_port`` (14,), recomputed only when that input changes. Controllers keep the plant's
    Context in their own Context this way, never in an attribute. Returns the CacheEntry
    (``entry.Eval(context)`` gives the plant Context).
    """
    plant_context = plant.CreateDefaultContext()

    def _Calc(context, value):
        plant.SetPositionsAndVelocities(value.get_mutable_value(), state_port.Eval(context))

    return system.DeclareCacheEntry(
        "plant_context",
        ValueProducer(allocate=lambda: AbstractValue.Make(plant_context.Clone()), calc=_Calc),
        prerequisites_of_calc={system.input_port_ticket(state_port.get_index())})
