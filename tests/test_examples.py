"""The examples a user copies still run."""

import subprocess
import sys

from drake_us.paths import REPO_ROOT


def test_station_in_meshcat_runs():
    result = subprocess.run(
        [sys.executable, str(REPO_ROOT / "examples" / "station_in_meshcat.py"), "--duration", "0.5"],
        capture_output=True, text=True, timeout=300,
    )
    assert result.returncode == 0, result.stderr
    assert "Meshcat: http://localhost:" in result.stdout
