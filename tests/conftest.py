"""Shared test fixtures."""

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
SCENARIO_FILE = REPO_ROOT / "systems" / "scan_station.scenarios.yaml"


@pytest.fixture
def scenario_file() -> Path:
    return SCENARIO_FILE
