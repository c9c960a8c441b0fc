"""Scenario files: every variant loads; mistakes are one clear error."""

import pytest

from drake_us.calibration import Calibration, LoadCalibration, SaveCalibration
from drake_us.errors import DrakeUsError
from drake_us.scenario import LoadScenario
from pydrake.math import RigidTransform, RollPitchYaw

import numpy as np


@pytest.mark.parametrize("name", ["Sim", "SimScan", "Hardware", "HardwareScan"])
def test_every_variant_loads(scenario_file, name):
    scenario = LoadScenario(filename=scenario_file, scenario_name=name)
    assert scenario.hardware == name.startswith("Hardware")
    assert scenario.iiwa_driver.control_mode == (
        "torque_only" if name.endswith("Scan") else "position_and_torque"
    )
    for path in (scenario.camera.calibration, scenario.probe.mount_calibration,
                 scenario.probe.image_calibration):
        LoadCalibration(scenario.ResolvePath(path))


def test_unknown_variant(scenario_file):
    with pytest.raises(DrakeUsError, match="variants there"):
        LoadScenario(filename=scenario_file, scenario_name="Simm")
    with pytest.raises(DrakeUsError, match="not in"):
        LoadScenario(filename=scenario_file, scenario_name="_common")


def test_typo_in_a_key(tmp_path, scenario_file):
    text = scenario_file.read_text().replace("home_position_rad:", "home_positon_rad:")
    path = tmp_path / "typo.yaml"
    path.write_text(text)
    with pytest.raises(DrakeUsError, match="home_positon_rad"):
        LoadScenario(filename=path, scenario_name="Sim")


def test_calibration_round_trip(tmp_path):
    X = RigidTransform(RollPitchYaw(0.3, -0.2, 1.0), [0.5, -0.1, 1.2])
    path = tmp_path / "X_BC.yaml"
    SaveCalibration(path, Calibration(X=X, parent="B", child="C", date="2026-12-12",
                                      residual_m=4e-4, num_points=6, method="test"))
    loaded = LoadCalibration(path)
    np.testing.assert_allclose(loaded.X.GetAsMatrix4(), X.GetAsMatrix4(), atol=1e-8)
    assert (loaded.parent, loaded.child, loaded.num_points) == ("B", "C", 6)


def test_bad_calibration_file(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("parent: B\nchild: C\nX_parent_child: {translation: [1, 2]}\n")
    with pytest.raises(DrakeUsError, match="not valid"):
        LoadCalibration(path)
    with pytest.raises(DrakeUsError, match="not found"):
        LoadCalibration(tmp_path / "missing.yaml")
