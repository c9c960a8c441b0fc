"""The scan station: iiwa + probe, table, patient and RGB-D camera, simulated or on hardware.

``MakeScanStation(scenario, meshcat)`` returns a Diagram whose exported ports have the same names
whether the robot is simulated or real (the Hardware variants talk to Drake's iiwa driver over
LCM); hardware quirks are handled inside, not by users of the station.

.. pydrake_system::

    name: ScanStation
    input_ports:
    - iiwa.position
    - iiwa.torque
    - patient.lift_height (simulation with patient.lift_joint only)
    output_ports:
    - iiwa.position_commanded
    - iiwa.position_measured
    - iiwa.velocity_estimated
    - iiwa.state_estimated
    - iiwa.torque_commanded
    - iiwa.torque_measured
    - iiwa.torque_external
    - probe.wrench
    - camera.rgb_image (not in simulation with camera=False)
    - camera.depth_image (idem)
    - camera.label_image (simulation only; idem)
    - camera.X_BC (idem)
    - query_object (simulation only)
    - contact_results (simulation only)
    - body_poses (simulation only)

``iiwa.position`` exists in position modes, ``iiwa.torque`` in torque modes (Drake's driver
convention). ``probe.wrench`` is the spatial force on the probe about ``probe_tip``, expressed in
the world, ``[tau; f]``: in simulation from Drake's contact results, on hardware estimated from the
iiwa's external joint torques through the probe Jacobian.
"""

from __future__ import annotations

import logging

import numpy as np
from pydrake.geometry import (
    CollisionFilterDeclaration,
    GeometrySet,
    MakeRenderEngineVtk,
    Meshcat,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    RenderEngineVtkParams,
    Role,
    SceneGraph,
)
from pydrake.lcm import DrakeLcmInterface
from pydrake.manipulation import (
    IiwaCommandSender,
    IiwaStatusReceiver,
    ParseIiwaControlMode,
    SimIiwaDriver,
    position_enabled,
    torque_enabled,
)
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant
from pydrake.multibody.tree import FixedOffsetFrame, PrismaticJoint
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.lcm import ApplyLcmBusConfig, LcmPublisherSystem, LcmSubscriberSystem
from pydrake.systems.primitives import ConstantValueSource, Multiplexer
from pydrake.systems.rendering import MultibodyPositionToGeometryPose
from pydrake.systems.sensors import LcmImageArrayToImages, RgbdSensor
from pydrake.common.value import AbstractValue
from drake import lcmt_iiwa_command, lcmt_iiwa_status, lcmt_image_array

from drake_us.calibration import LoadCalibration
from drake_us.errors import DrakeUsError
from drake_us.paths import AddDrakeUsPackage
from drake_us.scenario import Scenario
from drake_us.station_systems import (
    PatientLiftServo,
    ProbeWrenchFromContact,
    ProbeWrenchFromJointTorques,
)

_log = logging.getLogger(__name__)

IIWA_COMMAND_CHANNEL = "IIWA_COMMAND"
IIWA_STATUS_CHANNEL = "IIWA_STATUS"
NUM_IIWA_JOINTS = 7


def MakeScanStation(
    scenario: Scenario,
    meshcat: Meshcat | None = None,
    *,
    hardware: bool | None = None,
    lcm: DrakeLcmInterface | None = None,
    camera: bool = True,
) -> Diagram:
    """Builds the station Diagram for ``scenario``.

    Args:
      scenario: the station description (see drake_us.scenario).
      meshcat: if given, the scene is drawn there (illustration geometry).
      hardware: overrides ``scenario.hardware``: True talks to the real iiwa over LCM.
      lcm: hardware only: the LCM instance to use instead of ``scenario.lcm_buses`` (tests pass
        ``DrakeLcm("memq://")``).
      camera: simulation only: False leaves the RGB-D camera, its renderer and the ``camera.*``
        ports out. SceneGraph moves every renderer's geometry whenever the poses change, 1000
        times a simulated second in the scan loop, whether or not an image is ever read (about
        8 % of the scan loop's time); the scan diagram does not read the camera.

    Any problem with the scenario's files (missing model, bad calibration) is a DrakeUsError.
    """
    use_hardware = scenario.hardware if hardware is None else hardware
    try:
        if use_hardware:
            return _MakeHardwareStation(scenario, meshcat, lcm)
        return _MakeSimStation(scenario, meshcat, camera=camera)
    except RuntimeError as e:
        # Drake reports missing files and malformed models as RuntimeError with a long message.
        text = str(e).strip().splitlines()
        raise DrakeUsError(f"cannot build the station: {text[0] if text else e}") from None


def _ControlMode(scenario: Scenario):
    try:
        return ParseIiwaControlMode(scenario.iiwa_driver.control_mode)
    except RuntimeError:
        raise DrakeUsError(
            f"unknown iiwa control_mode '{scenario.iiwa_driver.control_mode}' (use position_only,"
            " position_and_torque or torque_only)"
        ) from None


def AddStationModels(scenario: Scenario, plant: MultibodyPlant, *, with_scene: bool,
                     lift_joint: bool | None = None) -> dict:
    """Parses the iiwa and probe (and, with_scene, table and patient) into ``plant``; welds them.

    The one place that turns a scenario into models, shared by the station, the controllers'
    robot model and the planners' IK plant, so all of them see the same kinematics. The probe
    body is welded so that its ``tip_frame`` lands at X_FP from the probe mount calibration,
    whatever the probe model's own design offset. ``lift_joint`` overrides
    ``scenario.patient.lift_joint`` (planners want the patient welded). Returns the model
    instances by name (``iiwa``, ``probe``, ``table``, ``patient``). A model that does not load or
    lacks a frame the scenario names is a DrakeUsError.
    """
    parser = Parser(plant)
    AddDrakeUsPackage(parser.package_map())
    instances = {}

    def _Add(name: str, path: str):
        location = scenario.ResolvePath(path)
        try:
            if "://" in location:
                (instance,) = parser.AddModels(url=location)
            else:
                (instance,) = parser.AddModels(file_name=location)
        except RuntimeError as e:
            text = str(e).strip().splitlines()
            raise DrakeUsError(
                f"cannot load the {name} model {location}: {text[0] if text else e}"
            ) from None
        plant.RenameModelInstance(instance, name)
        instances[name] = instance
        return instance

    iiwa = _Add("iiwa", scenario.iiwa_model)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("iiwa_link_0", iiwa))

    probe = _Add("probe", scenario.probe.model)
    if not plant.HasFrameNamed(scenario.probe.tip_frame, probe):
        raise DrakeUsError(f"the probe model has no frame named '{scenario.probe.tip_frame}'")
    X_FP = LoadCalibration(scenario.ResolvePath(scenario.probe.mount_calibration)).X
    probe_tip = plant.GetFrameByName(scenario.probe.tip_frame, probe)
    probe_body_frame = probe_tip.body().body_frame()
    X_BodyTip = probe_tip.GetFixedPoseInBodyFrame()
    plant.WeldFrames(
        plant.GetFrameByName("iiwa_link_7", iiwa), probe_body_frame, X_FP @ X_BodyTip.inverse()
    )

    if with_scene:
        table = _Add("table", scenario.table_model)
        plant.WeldFrames(
            plant.world_frame(),
            plant.GetFrameByName("__model__", table),
            scenario.X_WT.GetDeterministicValue(),
        )
        patient = _Add("patient", scenario.patient.model)
        X_WA = scenario.patient.X_WA.GetDeterministicValue()
        patient_frame = plant.GetFrameByName("__model__", patient)
        if scenario.patient.lift_joint if lift_joint is None else lift_joint:
            mount = plant.AddFrame(FixedOffsetFrame("patient_mount", plant.world_frame(), X_WA))
            lift = plant.AddJoint(PrismaticJoint(
                "patient_lift", mount, patient_frame, X_WA.rotation().inverse() @ _LiftAxis(scenario)))
            plant.AddJointActuator("patient_lift", lift)
        else:
            plant.WeldFrames(plant.world_frame(), patient_frame, X_WA)
    return instances


def _LiftAxis(scenario: Scenario) -> np.ndarray:
    """The patient lift joint's unit direction in W."""
    axis = np.asarray(scenario.patient.lift_axis_W, dtype=float)
    norm = np.linalg.norm(axis) if axis.shape == (3,) and np.all(np.isfinite(axis)) else 0.0
    if norm < 1e-9:
        raise DrakeUsError(f"patient.lift_axis_W must be a nonzero 3-vector, got {scenario.patient.lift_axis_W}")
    return axis / norm


def _FilterStaticCollisions(plant: MultibodyPlant, scene_graph: SceneGraph, instances) -> None:
    """Things that touch by design never collide: patient and robot base on the table, and the
    probe on the wrist it is bolted to (its housing sits against the last links' capsules)."""
    def _Geometries(*names):
        bodies = []
        for name in names:
            model_name, _, body_name = name.partition(":")
            if body_name:
                bodies.append(plant.GetBodyByName(body_name, instances[model_name]))
            else:
                bodies += [plant.get_body(i) for i in plant.GetBodyIndices(instances[model_name])]
        return plant.CollectRegisteredGeometries(bodies)

    manager = scene_graph.collision_filter_manager()
    manager.Apply(
        CollisionFilterDeclaration().ExcludeBetween(
            _Geometries("table"), _Geometries("patient", "iiwa:iiwa_link_0", "iiwa:iiwa_link_1")
        )
    )
    manager.Apply(
        CollisionFilterDeclaration().ExcludeBetween(_Geometries("probe"), _Geometries("iiwa"))
    )


def _MakeControllerPlant(scenario: Scenario) -> MultibodyPlant:
    """iiwa + probe only: the model Drake's driver (and our estimators) compute dynamics with."""
    plant = MultibodyPlant(time_step=scenario.plant_config.time_step)
    AddStationModels(scenario, plant, with_scene=False)
    plant.Finalize()
    return plant


def _AddMeshcat(builder: DiagramBuilder, scene_graph: SceneGraph, meshcat: Meshcat | None):
    if meshcat is None:
        return
    MeshcatVisualizer.AddToBuilder(
        builder,
        scene_graph,
        meshcat,
        MeshcatVisualizerParams(role=Role.kIllustration, prefix="illustration"),
    )


def _CameraPose(scenario: Scenario) -> RigidTransform:
    calibration = LoadCalibration(scenario.ResolvePath(scenario.camera.calibration))
    return calibration.X


def _MakeSimStation(scenario: Scenario, meshcat: Meshcat | None, *, camera: bool) -> Diagram:
    control_mode = _ControlMode(scenario)
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(scenario.plant_config, builder)
    plant.set_name("plant")
    instances = AddStationModels(scenario, plant, with_scene=True)
    plant.Finalize()
    _FilterStaticCollisions(plant, scene_graph, instances)

    iiwa = instances["iiwa"]
    home = np.asarray(scenario.home_position_rad, dtype=float)
    if home.shape != (NUM_IIWA_JOINTS,) or not np.all(np.isfinite(home)):
        raise DrakeUsError("home_position_rad must be 7 finite joint angles (rad)")
    plant.SetDefaultPositions(iiwa, home)

    controller_plant = _MakeControllerPlant(scenario)
    driver = SimIiwaDriver.AddToBuilder(
        builder, plant, iiwa, scenario.iiwa_driver, controller_plant
    )
    # The Diagram keeps only a reference to the controller plant; keep it alive with the driver.
    driver._drake_us_controller_plant = controller_plant
    if position_enabled(control_mode):
        builder.ExportInput(driver.GetInputPort("position"), "iiwa.position")
    if torque_enabled(control_mode):
        builder.ExportInput(driver.GetInputPort("torque"), "iiwa.torque")
    for name in (
        "position_commanded",
        "position_measured",
        "velocity_estimated",
        "state_estimated",
        "torque_commanded",
        "torque_measured",
        "torque_external",
    ):
        builder.ExportOutput(driver.GetOutputPort(name), f"iiwa.{name}")

    wrench = builder.AddSystem(
        ProbeWrenchFromContact(plant, scene_graph, instances["probe"], scenario.probe.tip_frame)
    )
    builder.Connect(plant.get_contact_results_output_port(), wrench.get_contact_results_input_port())
    builder.Connect(scene_graph.get_query_output_port(), wrench.get_query_object_input_port())
    builder.ExportOutput(wrench.get_wrench_output_port(), "probe.wrench")

    if scenario.patient.lift_joint:
        patient = instances["patient"]
        mass_kg = sum(plant.get_body(i).default_mass() for i in plant.GetBodyIndices(patient))
        servo = builder.AddSystem(
            # Gravity's pull along the joint is what the servo feeds forward (none sideways).
            PatientLiftServo(mass_kg=mass_kg, bandwidth_hz=scenario.patient.lift_servo_hz,
                             gravity_m_s2=-plant.gravity_field().gravity_vector() @ _LiftAxis(scenario))
        )
        builder.Connect(plant.get_state_output_port(patient), servo.get_state_input_port())
        builder.Connect(servo.get_force_output_port(), plant.get_actuation_input_port(patient))
        builder.ExportInput(servo.get_height_input_port(), "patient.lift_height")

    if camera:
        _AddSimCamera(scenario, builder, scene_graph)
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
    builder.ExportOutput(plant.get_contact_results_output_port(), "contact_results")
    builder.ExportOutput(plant.get_body_poses_output_port(), "body_poses")
    _AddMeshcat(builder, scene_graph, meshcat)

    diagram = builder.Build()
    diagram.set_name("ScanStation")
    return diagram


def _AddSimCamera(scenario: Scenario, builder: DiagramBuilder, scene_graph: SceneGraph) -> None:
    config = scenario.camera.config
    renderer = config.renderer_name
    if not scene_graph.HasRenderer(renderer):
        scene_graph.AddRenderer(renderer, MakeRenderEngineVtk(RenderEngineVtkParams()))
    color_camera, depth_camera = config.MakeCameras()
    X_WC = _CameraPose(scenario)
    # A plain (not discrete) RgbdSensor renders only when someone reads its images, so a
    # simulation that never looks at the camera does not pay for rendering.
    sensor = builder.AddSystem(
        RgbdSensor(scene_graph.world_frame_id(), X_WC, color_camera, depth_camera)
    )
    sensor.set_name("camera")
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    builder.ExportOutput(sensor.color_image_output_port(), "camera.rgb_image")
    builder.ExportOutput(sensor.depth_image_32F_output_port(), "camera.depth_image")
    builder.ExportOutput(sensor.label_image_output_port(), "camera.label_image")
    X_BC = builder.AddSystem(ConstantValueSource(AbstractValue.Make(X_WC)))
    X_BC.set_name("camera_calibration")
    builder.ExportOutput(X_BC.get_output_port(), "camera.X_BC")


def _MakeHardwareStation(
    scenario: Scenario, meshcat: Meshcat | None, lcm: DrakeLcmInterface | None
) -> Diagram:
    """The same ports, backed by Drake's iiwa LCM messages and the camera's LCM image channel."""
    control_mode = _ControlMode(scenario)
    builder = DiagramBuilder()
    if lcm is None:
        buses = ApplyLcmBusConfig(scenario.lcm_buses, builder)
        lcm = buses.Find("iiwa driver", scenario.iiwa_driver.lcm_bus)
    else:
        from pydrake.systems.lcm import LcmInterfaceSystem

        builder.AddSystem(LcmInterfaceSystem(lcm))

    # A plant only for kinematics and drawing: it is never simulated, its poses follow the
    # measured joint positions.
    scene_graph = builder.AddSystem(SceneGraph())
    plant = MultibodyPlant(time_step=0.0)
    plant.set_name("plant")
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    instances = AddStationModels(scenario, plant, with_scene=True)
    plant.Finalize()
    iiwa = instances["iiwa"]

    status_sub = builder.AddSystem(
        LcmSubscriberSystem.Make(
            IIWA_STATUS_CHANNEL, lcmt_iiwa_status, lcm, use_cpp_serializer=True
        )
    )
    status = builder.AddSystem(IiwaStatusReceiver(NUM_IIWA_JOINTS))
    builder.Connect(status_sub.get_output_port(), status.get_input_port())
    command = builder.AddSystem(IiwaCommandSender(NUM_IIWA_JOINTS, control_mode))
    command_pub = builder.AddSystem(
        LcmPublisherSystem.Make(
            IIWA_COMMAND_CHANNEL,
            lcmt_iiwa_command,
            lcm,
            publish_period=scenario.iiwa_driver.lcm_status_period,
            use_cpp_serializer=True,
        )
    )
    builder.Connect(command.get_output_port(), command_pub.get_input_port())
    if position_enabled(control_mode):
        builder.ExportInput(command.get_position_input_port(), "iiwa.position")
    if torque_enabled(control_mode):
        builder.ExportInput(command.get_torque_input_port(), "iiwa.torque")
    for name in (
        "position_commanded",
        "position_measured",
        "velocity_estimated",
        "torque_commanded",
        "torque_measured",
        "torque_external",
    ):
        builder.ExportOutput(status.GetOutputPort(name), f"iiwa.{name}")
    state = builder.AddSystem(Multiplexer([NUM_IIWA_JOINTS, NUM_IIWA_JOINTS]))
    builder.Connect(status.GetOutputPort("position_measured"), state.get_input_port(0))
    builder.Connect(status.GetOutputPort("velocity_estimated"), state.get_input_port(1))
    builder.ExportOutput(state.get_output_port(), "iiwa.state_estimated")

    to_pose = builder.AddSystem(MultibodyPositionToGeometryPose(plant, input_multibody_state=False))
    to_pose._drake_us_plant = plant  # the system keeps only a reference to the plant
    builder.Connect(status.GetOutputPort("position_measured"), to_pose.get_input_port())
    builder.Connect(to_pose.get_output_port(), scene_graph.get_source_pose_port(plant.get_source_id()))

    controller_plant = _MakeControllerPlant(scenario)
    wrench = builder.AddSystem(
        ProbeWrenchFromJointTorques(controller_plant, scenario.probe.tip_frame)
    )
    wrench._drake_us_plant = controller_plant
    builder.Connect(status.GetOutputPort("position_measured"), wrench.get_position_input_port())
    builder.Connect(status.GetOutputPort("torque_external"), wrench.get_torque_input_port())
    builder.ExportOutput(wrench.get_wrench_output_port(), "probe.wrench")

    images_sub = builder.AddSystem(
        LcmSubscriberSystem.Make(
            scenario.camera.lcm_channel, lcmt_image_array, lcm, use_cpp_serializer=True
        )
    )
    images = builder.AddSystem(LcmImageArrayToImages())
    builder.Connect(images_sub.get_output_port(), images.image_array_t_input_port())
    builder.ExportOutput(images.color_image_output_port(), "camera.rgb_image")
    builder.ExportOutput(images.depth_image_output_port(), "camera.depth_image")
    X_BC = builder.AddSystem(ConstantValueSource(AbstractValue.Make(_CameraPose(scenario))))
    builder.ExportOutput(X_BC.get_output_port(), "camera.X_BC")
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
    _AddMeshcat(builder, scene_graph, meshcat)

    diagram = builder.Build()
    diagram.set_name("ScanStation")
    _log.info("hardware station on LCM: command %s, status %s", IIWA_COMMAND_CHANNEL, IIWA_STATUS_CHANNEL)
    return diagram
