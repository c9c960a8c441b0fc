"""Everything ``drake-us scan --config C.yaml`` can be told, one typed YAML file.

``LoadScanRunConfig(path)`` reads it through ``yaml_load_typed``; keys left out keep the defaults
of the dataclasses named here. Example (any subset)::

    scan:                    # ScanConfig, drake_us/planning/scan_plan.py
      target_force_N: 4.0
      timing: {scan_speed_m_s: 0.008}
    impedance:               # ImpedanceConfig, drake_us/control/hybrid_impedance.py
      compliant_stiffness_N_m: 250.0
    safety:                  # SafetyConfig, drake_us/control/safety.py
      force_limit_N: 12.0
    force_sensor:            # ForceSensorConfig, drake_us/control/force_sensor.py
      enabled: true          # the iiwa joint-torque estimate's noise, delay and bias

With a noisy force (``force_sensor.enabled``, or on hardware) give the supervisor a filtered force
rate too (``safety: {force_filter_s: 0.02}``, as ``benchmarks/control.py`` does): the raw
tick-to-tick rate of 0.5 N noise would trip its look-ahead.

The force target is ``scan.target_force_N`` (or ``--target-force``): the controller's
``impedance.target_force_N`` is set from it, so the plan and the controller cannot disagree.
"""

# No `from __future__ import annotations`: yaml_load_typed needs real field types.

import dataclasses
from pathlib import Path

from drake_us.control.force_sensor import ForceSensorConfig
from drake_us.control.hybrid_impedance import ImpedanceConfig
from drake_us.control.safety import SafetyConfig
from drake_us.planning.scan_plan import ScanConfig
from drake_us.yaml_config import LoadConfigFile


@dataclasses.dataclass
class ScanRunConfig:
    """The settings of one scan: plan, controller gains, safety limits."""

    # How the scan is planned and carried out (target force, speeds, IK, timing).
    scan: ScanConfig = dataclasses.field(default_factory=ScanConfig)
    # Gains of the hybrid impedance controller (its target force follows scan.target_force_N).
    impedance: ImpedanceConfig = dataclasses.field(default_factory=ImpedanceConfig)
    # Limits the safety supervisor enforces.
    safety: SafetyConfig = dataclasses.field(default_factory=SafetyConfig)
    # Simulation: what the loop's force signal is (default: the ideal contact result).
    force_sensor: ForceSensorConfig = dataclasses.field(default_factory=ForceSensorConfig)


def LoadScanRunConfig(path: "str | Path | None" = None) -> ScanRunConfig:
    """Reads a ScanRunConfig from YAML (None -> the defaults); bad files raise DrakeUsError."""
    return LoadConfigFile(ScanRunConfig, path, what="scan config")
