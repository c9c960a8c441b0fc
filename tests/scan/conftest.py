"""Pages shared by the scan tests: a Meshcat replay of the station and a report run folder."""

import pytest
from scan_replays import RecordStationReplay
from scan_run_folders import WriteRunFolder


@pytest.fixture(scope="session")
def station_replay(tmp_path_factory):
    """(replay.html path, its Meshcat, the ultrasound drawer)."""
    return RecordStationReplay(tmp_path_factory.mktemp("replay") / "replay.html")


@pytest.fixture(scope="session")
def report_run(tmp_path_factory):
    """A complete run folder (real reconstruction of a synthetic sweep) with its report.html."""
    from drake_us.scan.report import WriteReportHtml

    run = WriteRunFolder(tmp_path_factory.mktemp("run") / "RUN")
    WriteReportHtml(run)
    return run
