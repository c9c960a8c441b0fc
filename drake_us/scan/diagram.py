"""The one place that wires the stages: station + trajectory source + controller + supervisor.

Later stages (perception, registration, centering) plug in here. The diagram exports inputs
``estop`` (1,), ``lateral_correction`` (2,), ``state_timestamp`` / ``image_timestamp`` (1,) for
the supervisor's watchdogs, outputs ``phase`` (1,) and ``supervisor_status`` (4,), and logs every
control tick the command, the measured state, the beam-axis contact force, the supervisor's
status and the torque sent to the robot (``tick_log``, see ``TICK_LOG_FIELDS``).
"""

from __future__ import annotations

import dataclasses

from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, Multiplexer, VectorLogSink

from drake_us.control.controller_system import HybridImpedanceController
from drake_us.control.force_sensor import AddForceSensorModel, ForceSensorConfig
from drake_us.control.hybrid_impedance import ImpedanceConfig, ValidateImpedanceConfig
from drake_us.robot.model import MakeRobotModel, RobotModel
from drake_us.control.safety import SafetyConfig
from drake_us.control.supervisor_system import SafetySupervisor
from drake_us.errors import DrakeUsError
from drake_us.planning.scan_plan import ScanPlan
from drake_us.planning.trajectory_source import ScanTrajectorySource
from drake_us.station import MakeScanStation


@dataclasses.dataclass
class ScanDiagram:
    """The built diagram and handles to its parts (for simulation, tests and logs)."""

    diagram: Diagram
    station: Diagram
    source: ScanTrajectorySource
    controller: HybridImpedanceController
    supervisor: SafetySupervisor
    # One row per control tick: the fields of TICK_LOG_FIELDS side by side (one logger for all,
    # through a C++ Multiplexer: five loggers cost five publish events per millisecond).
    tick_log: VectorLogSink
    # The iiwa + probe model the controller computes with (for kinematics on the logs).
    robot: RobotModel = None
    # The force sensor model's noise source (None with an ideal sensor), for its seed.
    force_noise: object = None
    force_sensor: ForceSensorConfig = None
    # The station's own wrench and state ports (for the tick log).
    _true_wrench: object = None
    _state: object = None
    # The control period, s.
    period_s: float = 0.001

    def ExportAndLog(self, builder: DiagramBuilder) -> None:
        """Exports ``estop``, the watchdog timestamps and ``lateral_correction`` where nothing
        inside drives them, the station inputs left free, ``phase`` and ``supervisor_status``,
        and adds the tick log."""
        source, supervisor, station = self.source, self.supervisor, self.station
        for system, name in ((supervisor, "estop"), (supervisor, "state_timestamp"),
                             (supervisor, "image_timestamp"), (source, "lateral_correction")):
            port = system.GetInputPort(name)
            if not _IsConnected(builder, port):
                builder.ExportInput(port, name)
        # Station inputs the loop does not drive stay reachable under their own names.
        for i in range(station.num_input_ports()):
            port = station.get_input_port(i)
            if port.get_name() != "iiwa.torque" and not _IsConnected(builder, port):
                builder.ExportInput(port, port.get_name())
        builder.ExportOutput(source.GetOutputPort("phase"), "phase")
        builder.ExportOutput(supervisor.GetOutputPort("status"), "supervisor_status")
        mux = builder.AddSystem(Multiplexer([width for _, width in TICK_LOG_FIELDS]))
        mux.set_name("tick_log_fields")
        sources = dict(command=source.GetOutputPort("command"), state=self._state,
                       force=self.controller.GetOutputPort("measured_force"),
                       status=supervisor.GetOutputPort("status"),
                       torque=supervisor.GetOutputPort("iiwa_torque"), true_wrench=self._true_wrench)
        for i, (name, _) in enumerate(TICK_LOG_FIELDS):
            builder.Connect(sources[name], mux.get_input_port(i))
        self.tick_log = LogVectorOutput(mux.get_output_port(), builder, self.period_s)


def _IsConnected(builder: DiagramBuilder, port) -> bool:
    return builder.IsConnectedOrExported(port)


# Name, width and meaning of the tick log's fields, in order.
TICK_LOG_FIELDS = (
    ("command", 27),   # trajectory-source command (drake_us.planning.command)
    ("state", 14),     # iiwa.state_estimated
    ("force", 1),      # beam-axis force the controller saw (through the sensor model), N
    ("status", 4),     # supervisor status
    ("torque", 7),     # torque sent to the robot, N m
    ("true_wrench", 6),  # the station's probe.wrench itself, [tau; f] in W
)


def TickLogSlices() -> dict:
    """Field name -> row slice of the tick log."""
    out, start = {}, 0
    for name, width in TICK_LOG_FIELDS:
        out[name] = slice(start, start + width)
        start += width
    return out


def MakeScanDiagram(scenario, plan: ScanPlan, *, impedance: ImpedanceConfig | None = None,
                    safety: SafetyConfig | None = None, meshcat=None, lcm=None,
                    station: Diagram | None = None, add_gravity: bool | None = None,
                    with_camera: bool = False,
                    force_sensor: ForceSensorConfig | None = None) -> ScanDiagram:
    """Builds the closed loop for ``plan`` on the station of ``scenario`` (sim or hardware).

    The scenario must drive the iiwa in torque mode (``SimScan`` / ``HardwareScan``). ``station``
    may be given to use a station built elsewhere with the same exported ports (tests); it then
    needs ``add_gravity``, whether its torque input needs gravity compensation from the
    controller. ``MakeScanStation``'s stations never do: Drake's simulated iiwa driver and the
    real iiwa (FRI torque mode) both add gravity compensation to the commanded torque in every
    control mode, so ``add_gravity`` must then be False or left out. The simulated station is built
    without its RGB-D camera unless ``with_camera``: nothing in the scan loop reads it, and its
    renderer would cost the 1 kHz loop about 8 % (see ``MakeScanStation``).

    ``force_sensor`` (enabled) puts the model of the iiwa's joint-torque force estimate
    (``drake_us.control.force_sensor``) between ``probe.wrench`` and everything in the loop that
    reads it; the tick log keeps the station's wrench as ``true_wrench``. Simulation only: on
    hardware ``probe.wrench`` already is that estimate.
    """
    impedance = impedance or ImpedanceConfig(target_force_N=plan.config.target_force_N)
    safety = safety or SafetyConfig()
    ValidateImpedanceConfig(impedance, force_limit_N=safety.force_limit_N)
    if impedance.target_force_N != plan.config.target_force_N:
        raise DrakeUsError("the controller's and the plan's target forces differ")
    builder = DiagramBuilder()
    given_station = station is not None
    if station is None:
        station = MakeScanStation(scenario, meshcat, lcm=lcm, camera=with_camera)
    builder.AddSystem(station)
    if not station.HasInputPort("iiwa.torque"):
        raise DrakeUsError(
            f"scenario drives the iiwa in '{scenario.iiwa_driver.control_mode}' mode; the scan "
            "controller needs torque_only (use SimScan or HardwareScan)")
    if add_gravity is None:
        if given_station:
            raise DrakeUsError("a station given to MakeScanDiagram needs add_gravity: whether its "
                               "torque input needs gravity compensation")
        add_gravity = False
    elif add_gravity and not given_station:
        raise DrakeUsError("MakeScanStation's iiwa drivers compensate gravity; add_gravity=True "
                           "would add it twice")
    robot = MakeRobotModel(scenario)
    source = builder.AddSystem(ScanTrajectorySource(plan, period_s=impedance.period_s))
    scan = AddControlLoop(builder, scenario, station, source, robot, impedance=impedance,
                          safety=safety, force_sensor=force_sensor, add_gravity=add_gravity)
    scan.ExportAndLog(builder)
    scan.diagram = builder.Build()
    scan.diagram.set_name("ScanDiagram")
    return scan


def AddControlLoop(builder: DiagramBuilder, scenario, station: Diagram,
                   source: ScanTrajectorySource, robot: RobotModel, *, impedance: ImpedanceConfig,
                   safety: SafetyConfig, force_sensor: ForceSensorConfig | None,
                   add_gravity: bool) -> ScanDiagram:
    """Adds the controller, the supervisor and the force sensor model between ``source`` and
    ``station`` (both already in ``builder``) and connects them. Returns the handles with
    ``diagram`` None; ``ExportAndLog(builder)`` then exports the loop's ports and adds the
    tick log (after every other connection: it exports the station inputs left free)."""
    controller = builder.AddSystem(HybridImpedanceController(robot, impedance, add_gravity=add_gravity))
    supervisor = builder.AddSystem(SafetySupervisor(robot, safety, add_gravity=add_gravity))
    # Keep the plant alive as long as the systems that reference it.
    controller._drake_us_robot = robot
    supervisor._drake_us_robot = robot
    true_wrench = station.GetOutputPort("probe.wrench")
    wrench, noise = true_wrench, None
    if force_sensor is not None and force_sensor.enabled:
        if scenario.hardware:
            raise DrakeUsError("a force sensor model is for simulation; on hardware probe.wrench "
                               "is the robot's own joint-torque estimate")
        wrench, noise = AddForceSensorModel(builder, true_wrench, force_sensor,
                                            period_s=impedance.period_s)
    state = station.GetOutputPort("iiwa.state_estimated")
    builder.Connect(wrench, source.GetInputPort("probe_wrench"))
    builder.Connect(source.GetOutputPort("command"), controller.GetInputPort("command"))
    builder.Connect(state, controller.GetInputPort("iiwa_state"))
    builder.Connect(wrench, controller.GetInputPort("probe_wrench"))
    builder.Connect(controller.GetOutputPort("iiwa_torque"), supervisor.GetInputPort("torque_command"))
    builder.Connect(controller.GetOutputPort("command_timestamp"),
                    supervisor.GetInputPort("command_timestamp"))
    builder.Connect(state, supervisor.GetInputPort("iiwa_state"))
    builder.Connect(wrench, supervisor.GetInputPort("probe_wrench"))
    builder.Connect(supervisor.GetOutputPort("iiwa_torque"), station.GetInputPort("iiwa.torque"))
    return ScanDiagram(diagram=None, station=station, source=source, controller=controller,
                       supervisor=supervisor, tick_log=None, robot=robot, force_noise=noise,
                       force_sensor=force_sensor, _true_wrench=true_wrench, _state=state,
                       period_s=impedance.period_s)
