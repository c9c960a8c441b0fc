"""The drake-us command: `sim` runs; mistakes are one line and exit code 2; Meshcat serves the scene."""

import base64
import re
import subprocess
import sys
import time
import urllib.request

import pytest

from drake_us.cli import main


def _Run(capsys, argv):
    code = main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_sim_runs(capsys, scenario_file):
    code, out, err = _Run(capsys, ["sim", "--scenario-file", str(scenario_file), "--duration", "0.2"])
    assert code == 0, err
    assert "simulated 0.200 s of 'Sim'" in out


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda t: t.replace("home_position_rad:", "home_positon_rad:"), "home_positon_rad"),
        (lambda t: t.replace("scene/table.sdf", "scene/no_such_table.sdf"), "no_such_table.sdf"),
        (lambda t: t.replace("calibration/X_BC.yaml", "calibration/missing.yaml"), "missing.yaml"),
        (lambda t: t + "\nbroken: [\n", "not valid YAML"),
    ],
)
def test_scenario_mistakes_are_one_line(capsys, tmp_path, scenario_file, edit, message):
    (tmp_path / "calibration").mkdir()
    for f in (scenario_file.parent / "calibration").glob("*.yaml"):
        (tmp_path / "calibration" / f.name).write_text(f.read_text())
    path = tmp_path / "scenario.yaml"
    path.write_text(edit(scenario_file.read_text()))
    code, out, err = _Run(capsys, ["sim", "--scenario-file", str(path), "--duration", "0.01"])
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("drake-us: error:"), err
    assert message in lines[0]
    assert "Traceback" not in err


def test_unknown_variant_and_hardware_refused(capsys, scenario_file):
    code, _, err = _Run(capsys, ["sim", "--scenario-file", str(scenario_file), "--scenario-name", "Sm"])
    assert code == 2 and "variants there: Hardware, HardwareScan, Sim, SimScan" in err
    code, _, err = _Run(capsys, ["sim", "--scenario-file", str(scenario_file), "--scenario-name", "Hardware"])
    assert code == 2 and "real robot" in err


def test_console_script_exit_code(scenario_file):
    result = subprocess.run(
        [sys.executable, "-m", "drake_us.cli", "sim", "--scenario-file", str(scenario_file),
         "--scenario-name", "Nope"],
        capture_output=True, text=True, timeout=120,
    )
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0
    assert "Traceback" not in result.stderr


def test_meshcat_page_shows_the_iiwa(scenario_file):
    """`drake-us sim --meshcat` serves a page whose scene tree holds the iiwa links."""
    process = subprocess.Popen(
        [sys.executable, "-m", "drake_us.cli", "sim", "--scenario-file", str(scenario_file),
         "--duration", "30", "--meshcat"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    try:
        url = None
        deadline = time.monotonic() + 60
        while url is None and time.monotonic() < deadline:
            line = process.stdout.readline()
            match = re.search(r"Meshcat: (http://\S+)", line)
            if match:
                url = match.group(1)
        assert url, "no Meshcat URL printed"
        assert url.startswith("http://localhost:")
        # The interactive page loads the scene over a websocket; /download is the same scene as
        # a self-contained page, its messages base64-encoded.
        html = ""
        scene_paths = set()
        while time.monotonic() < deadline and not any("iiwa_link_7" in p for p in scene_paths):
            time.sleep(0.5)
            with urllib.request.urlopen(f"{url}/download", timeout=10) as response:
                html = response.read().decode()
            for blob in re.findall(r"base64,([A-Za-z0-9+/=]+)", html):
                decoded = base64.b64decode(blob + "=" * (-len(blob) % 4))
                scene_paths.update(m.decode() for m in re.findall(rb"/drake/[A-Za-z0-9_/]+", decoded))
        with urllib.request.urlopen(url, timeout=10) as response:
            assert "MeshCat" in response.read().decode()
        assert any(p.startswith("/drake/illustration/iiwa/iiwa_link_0") for p in scene_paths)
        assert any("/iiwa/iiwa_link_7" in p for p in scene_paths)
        assert any("/probe/" in p for p in scene_paths)
    finally:
        process.kill()
        process.wait(timeout=30)
