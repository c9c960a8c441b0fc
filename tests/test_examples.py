"""The examples a user copies still run."""

import json
import subprocess
import sys

import pytest

from drake_us.paths import REPO_ROOT


def test_station_in_meshcat_runs():
    result = subprocess.run(
        [sys.executable, str(REPO_ROOT / "examples" / "station_in_meshcat.py"), "--duration", "0.5"],
        capture_output=True, text=True, timeout=300,
    )
    assert result.returncode == 0, result.stderr
    assert "Meshcat: http://localhost:" in result.stdout


def _RunAtlasToScan(tmp_path, *extra):
    # A relative --out, as `make demo` passes it, run from another folder.
    result = subprocess.run(
        [sys.executable, str(REPO_ROOT / "examples" / "atlas_to_scan.py"), "--out", "run", *extra],
        capture_output=True, text=True, timeout=900, cwd=tmp_path,
    )
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.strip().splitlines()[-1])


def test_atlas_to_scan_registers_from_the_rendered_camera(tmp_path):
    """Camera frame of V3 at 140 deg -> arm extraction -> atlas registration, within issue 5's bound."""
    figures = _RunAtlasToScan(tmp_path, "--no-scan")
    assert figures["registration_converged"]
    assert figures["cross_track_mean_mm"] <= 2.0
    assert figures["cross_track_max_mm"] <= 5.0
    assert (tmp_path / "run" / "poses.csv").is_file()


@pytest.mark.slow
def test_atlas_to_scan_scans_the_volunteer(tmp_path):
    figures = _RunAtlasToScan(tmp_path)
    assert figures["force_rms_N"] <= 0.5
    assert figures["force_max_err_N"] <= 2.0
    assert figures["tangential_rms_mm"] <= 1.0
    assert figures["orientation_rms_deg"] <= 1.0
    assert (tmp_path / "run" / "force_log.csv").is_file()


@pytest.mark.slow
def test_ultrasound_to_vessel_measures_the_radius(tmp_path, capsys):
    """The imaging half end to end: simulated sweep, shipped OF-UNet masks, vessel against truth."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("ultrasound_to_vessel", REPO_ROOT / "examples" / "ultrasound_to_vessel.py")
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    assert example.main(["--length-mm", "40", "--out", str(tmp_path)]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["radius_error_mean_mm"] <= 0.06 and report["radius_error_max_mm"] <= 0.13
    assert report["after_icp"]["surface_within_0_4mm"] >= 0.8
