"""Every configuration the README names loads from YAML through ``yaml_load_typed``.

Each case writes a file with some fields changed (a nested one where the class nests), loads it
with the stage's loader and checks that exactly those values arrived and the rest kept their
defaults. A module with ``from __future__ import annotations`` fails here (string field types).
"""

import dataclasses
import importlib

import pytest

from drake_us.errors import DrakeUsError

# (module, loader, class, YAML text, {dotted field: expected value})
CASES = [
    ("drake_us.registration.config", "LoadRegistrationConfig", "RegistrationConfig",
     "nonrigid:\n  knn: 11\ninput:\n  source_up: [0.0, 1.0, 0.0]\n",
     {"nonrigid.knn": 11, "input.source_up": [0.0, 1.0, 0.0]}),
    ("drake_us.perception.config", "LoadPerceptionConfig", "PerceptionConfig",
     "extraction:\n  forearm_step_mm: 7.5\ndetector:\n  kind: openpose\n",
     {"extraction.forearm_step_mm": 7.5, "detector.kind": "openpose"}),
    ("drake_us.atlas.pipeline", "LoadAtlasPipelineConfig", "AtlasPipelineConfig",
     "skin_smooth_iterations: 3\nseed: 7\n",
     {"skin_smooth_iterations": 3, "seed": 7}),
    ("drake_us.control.config", "LoadScanRunConfig", "ScanRunConfig",
     "scan:\n  target_force_N: 4.0\n  timing:\n    scan_speed_m_s: 0.02\n"
     "impedance:\n  compliant_stiffness_N_m: 200.0\n"
     "safety:\n  workspace_lower_m: [0.1, -0.5, 0.0]\n"
     "force_sensor:\n  enabled: true\n  bias_force_W_N: [0.0, 0.0, -0.2]\n",
     {"scan.target_force_N": 4.0, "scan.timing.scan_speed_m_s": 0.02,
      "impedance.compliant_stiffness_N_m": 200.0, "safety.workspace_lower_m": [0.1, -0.5, 0.0],
      "force_sensor.enabled": True, "force_sensor.bias_force_W_N": [0.0, 0.0, -0.2]}),
    ("drake_us.reconstruction.config", "LoadReconstructionConfig", "ReconstructionConfig",
     "latency_s: 0.033\n", {"latency_s": 0.033}),
    ("drake_us.imaging.config", "LoadUltrasoundConfig", "UltrasoundConfig",
     "probe:\n  num_elements: 96\ntarget_vessel: ulnar_artery\n",
     {"probe.num_elements": 96, "target_vessel": "ulnar_artery"}),
]


def _Get(obj, dotted):
    for name in dotted.split("."):
        obj = getattr(obj, name)
    return obj


@pytest.mark.parametrize("module, loader, cls, text, changed", CASES,
                         ids=[c[2] for c in CASES])
def test_config_class_round_trips_through_yaml(tmp_path, module, loader, cls, text, changed):
    mod = importlib.import_module(module)
    path = tmp_path / "config.yaml"
    path.write_text(text)
    config = getattr(mod, loader)(path)
    default = getattr(mod, cls)()
    assert type(config) is type(default)
    for dotted, value in changed.items():
        assert _Get(default, dotted) != value, f"{dotted} is not a change"
        assert _Get(config, dotted) == value, dotted
    # Untouched fields keep their defaults (a changed field of a nested class leaves its siblings).
    flat_default = dataclasses.asdict(default)
    flat = dataclasses.asdict(config)
    for key in flat_default:
        if not any(d == key or d.startswith(key + ".") for d in changed):
            assert flat[key] == flat_default[key], key


# The classes the scan config nests, each loaded alone (the README names them one by one).
@pytest.mark.parametrize("module, cls, text, field, value", [
    ("drake_us.planning.scan_plan", "ScanConfig", "hover_distance_m: 0.05\n",
     "hover_distance_m", 0.05),
    ("drake_us.control.hybrid_impedance", "ImpedanceConfig", "damping_ratio: 0.7\n",
     "damping_ratio", 0.7),
    ("drake_us.control.safety", "SafetyConfig", "workspace_upper_m: [0.9, 0.4, 0.8]\n",
     "workspace_upper_m", [0.9, 0.4, 0.8]),
], ids=["ScanConfig", "ImpedanceConfig", "SafetyConfig"])
def test_scan_stage_classes_load_alone(tmp_path, module, cls, text, field, value):
    from drake_us.yaml_config import LoadConfigFile

    schema = getattr(importlib.import_module(module), cls)
    path = tmp_path / "c.yaml"
    path.write_text(text)
    config = LoadConfigFile(schema, path, what="test config")
    assert getattr(schema(), field) != value
    assert getattr(config, field) == value


def test_a_bad_key_is_one_line(tmp_path):
    from drake_us.control.config import LoadScanRunConfig

    path = tmp_path / "c.yaml"
    path.write_text("scan:\n  target_force: 4.0\n")  # the field is target_force_N
    with pytest.raises(DrakeUsError, match="not valid"):
        LoadScanRunConfig(path)
    with pytest.raises(DrakeUsError, match="does not exist"):
        LoadScanRunConfig(tmp_path / "missing.yaml")
