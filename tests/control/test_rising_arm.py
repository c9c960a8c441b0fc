"""The patient's arm rises 10 mm in 50 ms under the pressing probe: the force stays bounded and
the supervisor retracts. Uses its own station (the arm on a PD-driven vertical slider, the iiwa
on the raw plant actuation, so the controller also compensates gravity itself)."""

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant
from pydrake.multibody.tree import FixedOffsetFrame, PdControllerGains, PrismaticJoint
from pydrake.geometry import CollisionFilterDeclaration
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from drake_us.calibration import LoadCalibration
from drake_us.scan.simulate import CollectLogs
from drake_us.control.safety import Mode, Reason, SafetyConfig
from drake_us.paths import AddDrakeUsPackage
from drake_us.planning.command import Phase
from drake_us.scan.diagram import MakeScanDiagram
from drake_us.station_systems import ProbeWrenchFromContact
from tests.control.test_closed_loop import _Scenario, _ShortPlan

RISE_M = 0.010
RISE_S = 0.050


class _Lift(LeafSystem):
    """Desired [z, zdot] of the arm: rises RISE_M in RISE_S, 0.3 s after the scan starts."""

    def __init__(self):
        super().__init__()
        self._phase = self.DeclareVectorInputPort("phase", 1)
        self._start = self.DeclareDiscreteState([-1.0])
        self.DeclarePeriodicDiscreteUpdateEvent(0.001, 0.0, self._Update)
        self.DeclareVectorOutputPort("desired", 2, self._Calc)

    def _Update(self, context, state):
        if state.get_value()[0] < 0 and self._phase.Eval(context)[0] == Phase.SCAN:
            state.set_value([context.get_time() + 0.3])

    def _Calc(self, context, output):
        t0 = context.get_discrete_state(self._start).get_value()[0]
        s = 0.0 if t0 < 0 else np.clip((context.get_time() - t0) / RISE_S, 0.0, 1.0)
        moving = 0.0 < s < 1.0
        output.SetFromVector([RISE_M * s, RISE_M / RISE_S if moving else 0.0])


def _RisingArmStation(scenario):
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(scenario.plant_config, builder)
    parser = Parser(plant)
    AddDrakeUsPackage(parser.package_map())

    def _Add(url, name):
        (inst,) = parser.AddModels(url=url)
        plant.RenameModelInstance(inst, name)
        return inst

    iiwa = _Add(scenario.iiwa_model, "iiwa")
    probe = _Add(scenario.probe.model, "probe")
    table = _Add(scenario.table_model, "table")
    patient = _Add(scenario.patient.model, "patient")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("iiwa_link_0", iiwa))
    tip = plant.GetFrameByName(scenario.probe.tip_frame, probe)
    X_FP = LoadCalibration(scenario.ResolvePath(scenario.probe.mount_calibration)).X
    plant.WeldFrames(plant.GetFrameByName("iiwa_link_7", iiwa), tip.body().body_frame(),
                     X_FP @ tip.GetFixedPoseInBodyFrame().inverse())
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("__model__", table),
                     scenario.X_WT.GetDeterministicValue())
    base = plant.AddFrame(FixedOffsetFrame("lift_base", plant.world_frame(),
                                           scenario.patient.X_WA.GetDeterministicValue()))
    upper = plant.GetBodyByName("upperarm", patient)
    lift = plant.AddJoint(PrismaticJoint("patient_lift", base, upper.body_frame(), [0, 0, 1]))
    plant.AddJointActuator("lift", lift).set_controller_gains(PdControllerGains(p=4e5, d=4e3))
    plant.Finalize()
    plant.SetDefaultPositions(iiwa, scenario.home_position_rad)

    def _G(*instances):
        return plant.CollectRegisteredGeometries(
            [plant.get_body(b) for i in instances for b in plant.GetBodyIndices(i)])

    manager = scene_graph.collision_filter_manager()
    manager.Apply(CollisionFilterDeclaration().ExcludeBetween(_G(table), _G(patient, iiwa)))
    manager.Apply(CollisionFilterDeclaration().ExcludeBetween(_G(probe), _G(iiwa)))
    builder.ExportInput(plant.get_actuation_input_port(iiwa), "iiwa.torque")
    builder.ExportInput(plant.get_desired_state_input_port(patient), "patient.desired_state")
    builder.ExportOutput(plant.get_state_output_port(iiwa), "iiwa.state_estimated")
    builder.ExportOutput(plant.get_state_output_port(patient), "patient.state")
    wrench = builder.AddSystem(ProbeWrenchFromContact(plant, scene_graph, probe,
                                                      scenario.probe.tip_frame))
    builder.Connect(plant.get_contact_results_output_port(), wrench.get_contact_results_input_port())
    builder.Connect(scene_graph.get_query_output_port(), wrench.get_query_object_input_port())
    builder.ExportOutput(wrench.get_wrench_output_port(), "probe.wrench")
    return builder.Build()


def test_rising_arm_is_bounded_and_retracted():
    scenario = _Scenario()
    plan = _ShortPlan(scenario, length_m=0.03)
    station = _RisingArmStation(scenario)
    scan = MakeScanDiagram(scenario, plan, station=station, add_gravity=True)
    builder = DiagramBuilder()
    builder.AddSystem(scan.diagram)
    lift = builder.AddSystem(_Lift())
    builder.Connect(scan.diagram.GetOutputPort("phase"), lift.get_input_port())
    builder.Connect(lift.get_output_port(), scan.diagram.GetInputPort("patient.desired_state"))
    simulator = Simulator(builder.Build())
    context = simulator.get_mutable_context()
    lift_context = lift.GetMyContextFromRoot(context)
    while context.get_time() < 9.0:
        simulator.AdvanceTo(context.get_time() + 0.25)
        t0 = lift_context.get_discrete_state(0).get_value()[0]
        if t0 > 0 and context.get_time() > t0 + 0.6:
            break
    logs = CollectLogs(scan, context, 0.0)
    t0 = lift_context.get_discrete_state(0).get_value()[0]
    assert t0 > 0, "the scan phase was never reached"
    limit = SafetyConfig().force_limit_N
    assert np.max(logs.force_N) <= limit + 3.0
    retract = np.where(logs.status[0] == Mode.RETRACT)[0]
    assert len(retract) > 0 and logs.status[1, retract[0]] == Reason.FORCE_LIMIT
    assert logs.t[retract[0]] >= t0
    # It ends retracted and stopped, off the skin.
    assert logs.status[0, -1] == Mode.STOPPED
    assert logs.force_N[-1] < 0.5
