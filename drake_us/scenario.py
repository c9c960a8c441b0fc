"""The scan station's description: a ``Scenario`` dataclass loaded from YAML the Drake way.

A scenario file holds named variants (``Sim``, ``Hardware``, ...) that share settings through YAML
anchors; ``LoadScenario`` reads one of them with ``yaml_load_typed``. Paths to models may be
``package://drake_us/...`` URLs (``models/``) or file paths; relative file paths (models and
calibration files) are resolved against the scenario file's folder.
"""

# No `from __future__ import annotations`: yaml_load_typed needs real (not string) field types.
import dataclasses
import typing
from pathlib import Path

import yaml
from pydrake.common.schema import Transform
from pydrake.common.yaml import yaml_load_typed
from pydrake.lcm import DrakeLcmParams
from pydrake.manipulation import IiwaDriver
from pydrake.multibody.plant import MultibodyPlantConfig
from pydrake.systems.analysis import SimulatorConfig
from pydrake.systems.sensors import CameraConfig

from drake_us.errors import DrakeUsError


def _DefaultPlantConfig() -> MultibodyPlantConfig:
    # 1 kHz discrete plant; hydroelastic contact between the rigid probe and the soft patient.
    return MultibodyPlantConfig(
        time_step=0.001,
        contact_model="hydroelastic_with_fallback",
        discrete_contact_approximation="lagged",
    )


@dataclasses.dataclass
class ProbeConfig:
    """The ultrasound probe on the flange."""

    # Model file of the probe (its model frame is the mounting face).
    model: str = "package://drake_us/probe/linear_probe.sdf"
    # Frame of the probe model at the lens contact centre (+z beam, +x array).
    tip_frame: str = "probe_tip"
    # Calibration file with X_FP, the probe tip in the flange frame F (iiwa_link_7).
    mount_calibration: str = "calibration/X_FP.yaml"
    # Calibration file with X_PI, the ultrasound image frame in the probe tip frame.
    image_calibration: str = "calibration/X_PI.yaml"


@dataclasses.dataclass
class PatientConfig:
    """The patient's arm lying on the table."""

    # Model file of the arm; its model frame is the arm frame A (see README, frames).
    model: str = "package://drake_us/scene/placeholder_arm.sdf"
    # Pose of the arm frame A in the world W.
    X_WA: Transform = dataclasses.field(default_factory=Transform)
    # Simulation only: mount the arm on a prismatic joint whose travel (m, along lift_axis_W,
    # from X_WA) follows the station input `patient.lift_height`, to test what the robot does
    # when the patient moves under the probe. False welds the arm to the world.
    lift_joint: bool = False
    # Direction of that joint in the world W (normalised; default straight up: a rising arm;
    # [1, 0, 0] slides the arm across the table, sideways to an arm lying along W's y).
    lift_axis_W: typing.List[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 1.0])
    # Bandwidth of the lift servo, Hz (stiff enough that contact forces barely deflect it).
    lift_servo_hz: float = 30.0


@dataclasses.dataclass
class CameraSetup:
    """The RGB-D camera looking at the table."""

    # Intrinsics, image sizes, clipping, frame rate and which images to render (Drake's schema;
    # its X_PB/X_BC/X_BD poses are not used: the pose is the hand-eye calibration below).
    config: CameraConfig = dataclasses.field(default_factory=CameraConfig)
    # Calibration file with X_BC, the camera in the robot base (W = B in this station).
    calibration: str = "calibration/X_BC.yaml"
    # LCM channel of the camera driver's lcmt_image_array on hardware.
    lcm_channel: str = "DRAKE_RGBD_CAMERA_IMAGES"


@dataclasses.dataclass
class Scenario:
    """Everything that says which station to build and how it is driven."""

    # True: the real robot and camera over LCM (Drake's iiwa driver messages); False: simulated.
    hardware: bool = False
    # Model file of the robot arm.
    iiwa_model: str = "package://drake_us/iiwa14/iiwa14.urdf"
    # Joint positions (rad) the robot holds when nothing else commands it.
    home_position_rad: typing.List[float] = dataclasses.field(
        default_factory=lambda: [0.0, 0.3, 0.0, -1.6, 0.0, 1.2, 0.0]
    )
    # Drake's iiwa driver settings (control mode, status period, LCM bus).
    iiwa_driver: IiwaDriver = dataclasses.field(default_factory=IiwaDriver)
    # The probe, its mount and image calibrations.
    probe: ProbeConfig = dataclasses.field(default_factory=ProbeConfig)
    # Model file of the table; its top surface is placed at z = 0 in the world.
    table_model: str = "package://drake_us/scene/table.sdf"
    # Pose of the table-top frame T in the world.
    X_WT: Transform = dataclasses.field(default_factory=Transform)
    # The patient.
    patient: PatientConfig = dataclasses.field(default_factory=PatientConfig)
    # The RGB-D camera.
    camera: CameraSetup = dataclasses.field(default_factory=CameraSetup)
    # Plant time step and contact model.
    plant_config: MultibodyPlantConfig = dataclasses.field(default_factory=_DefaultPlantConfig)
    # Integrator settings for simulation.
    simulator_config: SimulatorConfig = dataclasses.field(default_factory=SimulatorConfig)
    # LCM buses by name; the iiwa driver's `lcm_bus` names one of them.
    lcm_buses: typing.Dict[str, DrakeLcmParams] = dataclasses.field(
        default_factory=lambda: {"default": DrakeLcmParams()}
    )
    # Folder that relative paths in this scenario are resolved against (set by LoadScenario).
    base_dir: str = ""

    def ResolvePath(self, path: str) -> str:
        """A model URL stays as is; a relative file path is taken from the scenario's folder."""
        if "://" in path or Path(path).is_absolute() or not self.base_dir:
            return path
        return str(Path(self.base_dir) / path)


def LoadScenario(*, filename: "str | Path", scenario_name: str) -> Scenario:
    """Reads variant ``scenario_name`` of a scenario file into a :class:`Scenario`.

    A missing file, a YAML or schema error (a typo in a key) and an unknown variant name each
    become one DrakeUsError that says which.
    """
    path = Path(filename)
    if not path.is_file():
        raise DrakeUsError(f"scenario file not found: {path}")
    try:
        top = yaml.load(path.read_text(), Loader=_AnchorsOnlyLoader)
    except Exception as e:  # the YAML itself is broken
        raise DrakeUsError(f"scenario file {path} is not valid YAML: {_FirstLine(e)}") from None
    # Keys starting with '_' hold shared anchors, not variants.
    variants = sorted(k for k in top if not str(k).startswith("_")) if isinstance(top, dict) else []
    if scenario_name not in variants:
        names = ", ".join(variants) or "none"
        raise DrakeUsError(
            f"scenario '{scenario_name}' is not in {path} (variants there: {names})"
        )
    try:
        scenario = yaml_load_typed(
            schema=Scenario, filename=str(path), child_name=scenario_name, defaults=Scenario()
        )
    except (RuntimeError, ValueError, TypeError, KeyError) as e:
        raise DrakeUsError(
            f"scenario '{scenario_name}' in {path} is not valid: {_FirstLine(e)}"
        ) from None
    scenario.base_dir = str(path.resolve().parent)
    return scenario


class _AnchorsOnlyLoader(yaml.SafeLoader):
    """Reads the top-level variant names; Drake's tags (!Rpy, ...) are accepted as plain data."""


def _AcceptTag(loader, tag_suffix, node):
    if isinstance(node, yaml.MappingNode):
        return loader.construct_mapping(node)
    if isinstance(node, yaml.SequenceNode):
        return loader.construct_sequence(node)
    return loader.construct_scalar(node)


_AnchorsOnlyLoader.add_multi_constructor("!", _AcceptTag)


def _FirstLine(error: Exception) -> str:
    text = str(error).strip()
    return text.splitlines()[0] if text else type(error).__name__
