"""drake-us evaluate: cases in spawned processes and on a local Dask cluster, with a fake case."""

import argparse
import json
import os

import pytest
from fake_scan_case import FakeScanCase

from drake_us.errors import DrakeUsError
from drake_us.scan.evaluate import CaseName, ResolveCaseFunction, RunEvaluation
from drake_us.scan.evaluate_command import AddEvaluateCommand, ParseCaseOptions

FAKE = "fake_scan_case:FakeScanCase"


def _Check(entries, out, volunteers, elbows, *, force_N=5.0):
    summary = json.loads((out / "summary.json").read_text())
    assert [(e["volunteer"], e["elbow_deg"]) for e in summary] == [(v, float(a)) for v in volunteers for a in elbows]
    for e in summary:
        if e["status"] != "completed":
            continue
        k = int(e["volunteer"][1:])
        assert e["cross_track_mean_mm"] == pytest.approx(0.1 * k + e["elbow_deg"] / 1000)
        assert e["force_rms_N"] == pytest.approx(force_N / 50)
        assert e["force_max_err_N"] is None  # NaN written as null: strict JSON
        assert e["meets_acceptance"] == (k != 2)
        assert (out / CaseName(e["volunteer"], e["elbow_deg"]) / "report.json").is_file()
    # Every case's folder is named relative to the summary's folder (which can then be moved).
    assert all(e["run_dir"] == CaseName(e["volunteer"], e["elbow_deg"]) for e in summary)
    md = (out / "summary.md").read_text()
    assert md.count("\n| V") == sum(1 for e in summary if e["volunteer"].startswith("V"))
    assert "n/a" in md  # the NaN figure
    assert (out / "summary.png").stat().st_size > 5000
    return summary


def test_evaluate_in_spawned_processes_survives_failing_and_crashing_cases(tmp_path):
    volunteers, elbows = ["V1", "BAD", "V2", "CRASH"], [120, 160]
    entries = RunEvaluation(volunteers, elbows, tmp_path, case_function=FAKE, jobs=2,
                            options={"force_N": 4.0})
    summary = _Check(entries, tmp_path, volunteers, elbows, force_N=4.0)
    status = {(e["volunteer"], e["elbow_deg"]): e["status"] for e in summary}
    assert status[("V1", 120.0)] == status[("V2", 160.0)] == "completed"
    assert status[("BAD", 120.0)] == "failed: DrakeUsError: no such volunteer: BAD"
    assert status[("CRASH", 160.0)] == "failed: the worker process died"
    # The cases ran in worker processes, not in this one.
    pids = {e["pid"] for e in summary if "pid" in e}
    assert pids and os.getpid() not in pids


def test_evaluate_on_a_local_dask_cluster(tmp_path):
    distributed = pytest.importorskip("distributed", reason="the 'dask' extra is not installed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster:
        volunteers, elbows = ["V1", "V3", "BAD"], [140]
        entries = RunEvaluation(volunteers, elbows, tmp_path, case_function=FAKE,
                                scheduler=cluster.scheduler_address)
    summary = _Check(entries, tmp_path, volunteers, elbows)
    assert [e["status"] for e in summary][:2] == ["completed", "completed"]
    assert summary[2]["status"].startswith("failed: DrakeUsError")


def test_evaluate_in_this_process_with_a_callable(tmp_path):
    entries = RunEvaluation(["V1"], [140, 140, 120], tmp_path, case_function=FakeScanCase)
    assert [e["elbow_deg"] for e in entries] == [140.0, 120.0]  # a repeated case runs once
    assert all(e["pid"] == os.getpid() for e in entries)


def test_evaluate_refuses_bad_arguments(tmp_path):
    with pytest.raises(DrakeUsError, match="at least one"):
        RunEvaluation([], [140], tmp_path, case_function=FAKE)
    with pytest.raises(DrakeUsError, match="--jobs"):
        RunEvaluation(["V1"], [140], tmp_path, case_function=FAKE, jobs=0)
    with pytest.raises(DrakeUsError, match="no function"):
        ResolveCaseFunction("fake_scan_case:Nope")
    with pytest.raises(DrakeUsError, match="cannot reach"):
        RunEvaluation(["V1"], [140], tmp_path, case_function=FAKE, scheduler="tcp://127.0.0.1:1",
                      scheduler_timeout_s=1.0)
    # A case function that cannot be imported fails each case, not the run.
    (entry,) = RunEvaluation(["V1"], [140], tmp_path, case_function="no_such_module:F")
    assert entry["status"].startswith("failed: DrakeUsError: cannot import")
    assert not entry["meets_acceptance"] and entry["wall_s"] >= 0


def test_evaluate_command_line(tmp_path, capsys):
    parser = argparse.ArgumentParser(prog="drake-us")
    AddEvaluateCommand(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["evaluate", "--volunteers", "V1", "V3", "--elbow-deg", "130", "--out", str(tmp_path),
                              "--case-function", FAKE, "--case-option", "force_N=2.5"])
    assert args.func(args) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [e["force_rms_N"] for e in summary] == [pytest.approx(0.05)] * 2
    err = capsys.readouterr().err
    assert "[2/2]" in err and "V3_130deg: completed" in err
    args = parser.parse_args(["evaluate", "--volunteers", "BAD", "--elbow-deg", "130", "--out", str(tmp_path),
                              "--case-function", FAKE])
    assert args.func(args) == 1
    assert ParseCaseOptions(["a=1", "b=x", "c=true"]) == {"a": 1, "b": "x", "c": True}
    with pytest.raises(DrakeUsError):
        ParseCaseOptions(["1a=2"])


def _Children(pid: int) -> list[int]:
    out = []
    for task in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{task}/children") as f:
            out += [int(c) for c in f.read().split()]
    return out


def _Alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not os.path.exists("/proc/self/task"), reason="needs Linux's /proc")
def test_evaluate_workers_end_when_the_evaluation_is_killed(tmp_path):
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    here = Path(__file__).resolve().parent
    script = ("import sys; sys.path.insert(0, %r)\n"
              "from drake_us.scan.evaluate import RunEvaluation\n"
              "RunEvaluation(['V1', 'V2'], [120], %r, case_function=%r, jobs=2, options={'sleep_s': 300})\n"
              % (str(here), str(tmp_path), FAKE))
    parent = subprocess.Popen([sys.executable, "-c", script])
    try:
        workers, deadline = [], time.monotonic() + 60
        while time.monotonic() < deadline and len(workers) < 2:
            time.sleep(0.5)
            workers = [c for c in _Children(parent.pid)
                       if "resource_tracker" not in open(f"/proc/{c}/cmdline").read()]
        assert len(workers) == 2, "the evaluation never started its two workers"
        time.sleep(2.0)  # the workers are in their cases now
        parent.send_signal(signal.SIGKILL)
        parent.wait()
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and any(_Alive(w) for w in workers):
            time.sleep(0.2)
        assert not any(_Alive(w) for w in workers), "a worker outlived the killed evaluation"
    finally:
        if parent.poll() is None:
            parent.kill()


def test_a_case_option_sets_a_scan_config_field_and_an_unknown_one_is_refused(tmp_path):
    """``--case-option patient_shift_W=[...]`` used to be dropped without a word (the case
    function swallowed every keyword it did not know): the reach line's slid scans ran unslid."""
    from drake_us.scan.config import ScanPipelineConfig
    from drake_us.scan.run import RunScanCase, _WithFields

    config = _WithFields(ScanPipelineConfig(), ParseCaseOptions(["patient_shift_W=[0.14, 0.01, 0]"]))
    assert config.patient_shift_W == [0.14, 0.01, 0.0]
    assert ScanPipelineConfig().patient_shift_W == [0.0, 0.0, 0.0]
    with pytest.raises(DrakeUsError, match="unknown scan option.*patient_shift:"):
        RunScanCase("V1", 140.0, tmp_path / "run", patient_shift=[0.1, 0.0, 0.0])
    with pytest.raises(DrakeUsError, match="patient_shift_W"):
        RunScanCase("V1", 140.0, tmp_path / "run", patient_shift_W="far")
    with pytest.raises(DrakeUsError, match="unknown scan option.*elbow_deg"):
        _WithFields(ScanPipelineConfig(), {"elbow_deg": 120.0})  # the case's own argument
    assert not (tmp_path / "run").exists()
