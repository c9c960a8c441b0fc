"""The autonomous scan's Diagram on a volunteer: faults that must never move the robot (default
suite) and the whole scan with its faults (slow)."""

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from drake_us.planning.command import Phase


def _Run(tmp_path, **faults_and_limits):
    from drake_us.scan.config import ScanPipelineConfig
    from drake_us.scan.run import RunScanCase

    config = ScanPipelineConfig()
    for key, value in faults_and_limits.items():
        if hasattr(config.faults, key):
            setattr(config.faults, key, value)
        else:
            setattr(config, key, value)
    report = RunScanCase("V1", 140.0, tmp_path / "run", config=config, progress=False)
    return report, tmp_path / "run"


def _ForceLog(run):
    rows = np.genfromtxt(run / "force_log.csv", delimiter=",", names=True, dtype=None, encoding=None)
    return rows


@pytest.mark.parametrize("fault, expected", [
    ("registration_fails", "registration failed"),
    ("camera_missing", "registration failed"),
])
def test_a_failed_look_or_registration_never_moves_the_robot(tmp_path, fault, expected):
    report, run = _Run(tmp_path, **{fault: True})
    assert report["status"].startswith(expected), report["status"]
    assert report["robot_moved"] is False
    log = _ForceLog(run)
    assert set(log["phase"]) == {"wait"}
    assert np.all(np.abs(log["force_N"]) < 1e-6)
    saved = json.loads((run / "report.json").read_text())
    assert saved["status"] == report["status"]
    assert (run / "config.yaml").is_file() and (run / "camera" / "color.png").is_file()


def test_an_unreachable_plan_is_refused_before_anything_moves(tmp_path):
    # A target force above the safety limit: the planner refuses; the robot holds at home.
    from drake_us.scan.config import ScanPipelineConfig
    from drake_us.scan.run import RunScanCase

    config = ScanPipelineConfig()
    config.safety.force_limit_N = 4.0
    report = RunScanCase("V1", 140.0, tmp_path / "run", config=config, progress=False)
    assert report["status"].startswith("planning refused"), report["status"]
    assert "force" in report["status"]
    assert report["robot_moved"] is False


@pytest.mark.slow
def test_the_default_scan_completes_and_measures_the_artery(tmp_path):
    report, run = _Run(tmp_path)
    assert report["status"] == "completed", report
    assert report["cross_track_mean_mm"] <= 2.0 and report["cross_track_max_mm"] <= 5.0
    assert report["force_rms_N"] <= 0.5
    assert report["visible_fraction"] >= 0.95
    assert report["radius_error_mean_mm"] <= 0.06 and report["radius_error_max_mm"] <= 0.13
    # The motion monitor watched the still arm all the way, far from its alarm.
    from drake_us.perception.motion import MotionMonitorConfig

    assert report["patient_motion_max_fraction"] < 0.5 * MotionMonitorConfig().moved_fraction
    for name in ("config.yaml", "camera/color.png", "registration/poses.csv", "ultrasound/frames.csv",
                 "ultrasound/image.json", "ultrasound/X_PI.yaml", "force_log.csv",
                 "reconstruction/report.json", "report.json", "report.html"):
        assert (run / name).is_file(), name
    frames = sorted((run / "ultrasound" / "frames").glob("*.png"))
    assert len(frames) == len(sorted((run / "ultrasound" / "masks").glob("*.png")))
    assert len(frames) == len(sorted((run / "ultrasound" / "masks_truth").glob("*.png")))
    assert len(frames) == len(sorted((run / "ultrasound" / "vessel_ids").glob("*.png")))


@pytest.mark.slow
def test_a_dry_run_flies_the_whole_scan_and_never_touches(tmp_path):
    """The hardware dry run, rehearsed in simulation (`drake-us scan --volunteer V1 --dry-run`):
    every phase runs to the end, the probe passes the scan's stretch above the skin, and the
    patient feels nothing."""
    from drake_us.scan.config import ScanPipelineConfig
    from drake_us.scan.run import RunScanCase

    run = tmp_path / "run"
    config = ScanPipelineConfig()
    # 3 cm above the skin, V1@140's path near the shoulder is out of the iiwa's reach where the
    # path on the skin is not; the dry run's own refusal asks for this slide.
    config.patient_shift_W = [0.02, -0.01, 0.0]
    report = RunScanCase("V1", 140.0, run, config=config, progress=False, dry_run=True)
    assert report["status"] == "completed", report
    assert report["dry_run"] is True and report["robot_moved"] is True
    log = _ForceLog(run)
    assert {"approach", "scan", "liftoff", "home"} <= set(log["phase"])
    assert np.max(np.abs(log["true_force_N"])) == 0.0  # no contact at any tick
    assert np.max(np.abs(log["target_N"])) == 0.0
    # The scan phase took about as long as planned: the path was followed, not skipped.
    scan_t = log["t"][log["phase"] == "scan"]
    assert scan_t[-1] - scan_t[0] >= 0.95 * report["planned_scan_s"]
    saved = json.loads((run / "report.json").read_text())
    assert saved["dry_run"] is True
    assert saved["radius_error_mean_mm"] is None  # nothing to reconstruct in the air
    assert (run / "registration" / "poses.csv").is_file()


@pytest.mark.slow
def test_frames_that_stop_for_half_a_second_hold_the_scan_then_it_goes_on(tmp_path):
    report, run = _Run(tmp_path, ultrasound_drop_start_s=4.0, ultrasound_drop_s=0.5)
    assert report["status"] == "completed", report
    log = _ForceLog(run)
    scan = log["phase"] == "scan"
    t = log["t"][scan]
    # The path's clock stood still while the frames were missing: the scan phase took longer than
    # planned by the drop, less the watchdog's timeout before it noticed.
    from drake_us.scan.config import ScanPipelineConfig

    timeout = ScanPipelineConfig().frame_timeout_s
    reference = json.loads((run / "report.json").read_text())
    extra = (t[-1] - t[0]) - reference["planned_scan_s"]
    assert 0.5 - timeout - 0.05 <= extra <= 0.5 + 0.05, extra
    # Pressing the whole time, never near the limit.
    assert np.max(log["true_force_N"][scan]) < 10.0 and np.min(log["true_force_N"][scan]) > 2.0
    # No frame was recorded inside the gap: the folder keeps the real acquisition times.
    times = np.genfromtxt(run / "ultrasound" / "frames.csv", delimiter=",", names=True)["t"]
    assert np.max(np.diff(times)) >= 0.45
    assert reference["visible_fraction"] >= 0.95


@pytest.mark.slow
def test_ctrl_c_mid_scan_lifts_off_stops_and_keeps_the_recording(tmp_path):
    run = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "drake_us.cli", "scan", "--volunteer", "V1",
                             "--out", str(run), "--no-replay"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # Wait until the scan phase shows on the progress line, plus a few seconds of scanning.
    buffer, start = "", time.time()
    while time.time() - start < 900:
        chunk = proc.stderr.read(200)
        if not chunk:
            break
        buffer += chunk
        if "scan     " in buffer.split("\r")[-1] or buffer.count(": scan ") > 8:
            break
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 3, err[-2000:]
    report = json.loads((run / "report.json").read_text())
    assert report["status"] == "stopped by the operator"
    log = _ForceLog(run)
    # It lifted off: the last second has no contact, and it never went home through the arm.
    last = log["t"] > log["t"][-1] - 0.5
    assert np.all(log["true_force_N"][last] < 0.05)
    assert "home" not in set(log["phase"])
    from drake_us.imaging.frame_folder import LoadFrameFolder

    folder = LoadFrameFolder(run / "ultrasound", require_masks=True)
    assert len(folder.t_s) > 30


@pytest.mark.slow
def test_an_arm_that_slides_2_cm_mid_scan_stops_the_scan_below_the_force_limit(tmp_path):
    from drake_us.control.safety import SafetyConfig

    report, run = _Run(tmp_path, arm_move_m=0.02, arm_move_start_s=3.0, arm_move_duration_s=0.5)
    assert report["status"].startswith("patient moved"), report["status"]
    log = _ForceLog(run)
    scan = np.flatnonzero(log["phase"] == "scan")
    t_moves = log["t"][scan[0]] + 3.0
    # The camera saw it within a second of the arm starting to move (0.5 s of travel, checks
    # every 0.25 s, two in a row), and the scan ended there: lift-off along the beam, then done.
    t_stop = log["t"][scan[-1]]
    assert t_moves < t_stop < t_moves + 1.0, (t_moves, t_stop)
    assert "home" not in set(log["phase"])
    # The patient never felt more than the supervisor's limit (nor even twice the target).
    assert np.max(log["true_force_N"]) < SafetyConfig().force_limit_N
    assert report["true_force_max_N"] < 10.0
    last = log["t"] > log["t"][-1] - 0.3
    assert np.all(log["true_force_N"][last] < 0.05)
    # It stopped for the motion, not before it (t_stop > t_moves above): a quarter of the arm
    # seen at planning was vacated.
    assert json.loads((run / "report.json").read_text())["patient_motion_max_fraction"] > 0.1
    from drake_us.imaging.frame_folder import LoadFrameFolder

    folder = LoadFrameFolder(run / "ultrasound", require_masks=True)
    assert len(folder.t_s) > 30 and folder.t_s[-1] > t_moves


def _ArteryOffsets(run):
    """(t, lateral offset of the followed artery's centroid from the image centre, m, the radial
    artery in the frame) over the scan phase's frames, from the simulator's artery labels (the
    truth, not the network's): the brachial artery down to the bifurcation, then the radial (not
    the ulnar)."""
    import cv2

    from drake_us.imaging.frame_folder import LoadFrameFolder
    from drake_us.imaging.tissue import LABEL_VALUES

    followed = [LABEL_VALUES["radial_artery"], LABEL_VALUES["brachial_artery"]]

    folder = LoadFrameFolder(run / "ultrasound")
    log = _ForceLog(run)
    scan_t = log["t"][log["phase"] == "scan"]
    sx = folder.geometry.pixel_spacing_m[0]
    t, off, radial = [], [], []
    for k, time_s in enumerate(folder.t_s):
        if not (scan_t[0] <= time_s <= scan_t[-1]):
            continue
        ids = cv2.imread(str(run / "ultrasound" / "vessel_ids" / folder.frame_paths[k].name), cv2.IMREAD_UNCHANGED)
        m = cv2.moments(np.isin(ids, followed).astype(np.uint8), binaryImage=True)
        if m["m00"] == 0:
            continue
        t.append(time_s - scan_t[0])
        off.append((m["m10"] / m["m00"] + 0.5 - folder.geometry.width_px / 2) * sx)
        radial.append(bool((ids == followed[0]).any()))
    return np.array(t), np.array(off), np.array(radial)


@pytest.mark.slow
def test_centering_brings_an_artery_4_mm_off_to_the_image_centre_in_the_station(tmp_path):
    """The closed loop in the station sim: the registered path moved 4 mm across the artery."""
    results = {}
    for sigma in (0.8, 1.0):
        from drake_us.scan.config import ScanPipelineConfig
        from drake_us.scan.run import RunScanCase

        config = ScanPipelineConfig(max_sim_s=24.0)
        # The scan from the elbow down (the simulator's target is the radial artery), the
        # registered path moved 4 mm across it.
        config.registration.probe.upper_arm_start_fraction = 1.0
        config.faults.path_lateral_offset_m = 0.004
        config.centering.sigma = sigma
        run = tmp_path / f"sigma_{sigma:g}"
        RunScanCase("V1", 140.0, run, config=config, progress=False)
        results[sigma] = _ArteryOffsets(run)
    t, off, radial = results[0.8]
    # Measured from the scan's first frame: the path starts at the elbow crease, over the brachial
    # artery, which the networks mark (the artery the scan follows down to the bifurcation).
    assert abs(off[0]) > 0.003                       # it did start about 4 mm off
    reached = np.flatnonzero(np.abs(off) <= 0.5e-3)
    assert reached.size and t[reached[0]] - t[0] <= 2.0, (t[reached[:1]] - t[0], off[:40])
    # It stays there, on the radial artery within 0.5 mm in 95 % of the frames and never 1 mm off
    # (measured: 0.35 and 0.52 mm). Over the brachial's last centimetre before the bifurcation the
    # artery bends away from the plan at ~2 mm/s and the loop lags it by nearly 1 mm (measured
    # 0.96 mm), and where the radial branches off, the artery followed changes from the brachial
    # to the radial beside it: the loop takes the first 0.5 s of the radial to re-centre on it
    # (measured: up to 0.62 mm). Never 1 mm off there either.
    after = np.abs(off[reached[0]:])
    t_radial = t[radial][0] if radial.any() else np.inf
    on_radial = np.abs(off[radial & (np.arange(len(off)) >= reached[0]) & (t >= t_radial + 0.5)])
    assert on_radial.size > 100 and np.percentile(on_radial, 95) <= 0.5e-3 and on_radial.max() <= 1.0e-3, (
        np.percentile(on_radial, 95), on_radial.max())
    assert after.max() <= 1.0e-3, after.max()
    # Without the decay the correction overshoots the centre: past zero, the other way, in the
    # 0.8 s after the reach (measured 0.86 mm, where the artery's truth centroid is good to
    # ~0.01 mm; later the artery's own course moves it either way); the paper's sigma = 0.8 does
    # not cross it. The law replays the trajectory source's blend, so only the robot's lag behind
    # it is unmodelled (the kinematic loop of tests/segmentation, a 20 rad/s robot: 0.53 against
    # 0.03 mm).
    sign = np.sign(off[0])
    overshoot = {}
    for s, (ts, o, _) in results.items():
        first = ts[np.flatnonzero(np.abs(o) <= 0.5e-3)[0]]
        overshoot[s] = max(0.0, float(np.max(-sign * o[(ts >= first) & (ts <= first + 0.8)])))
    assert overshoot[0.8] < 0.05e-3 and overshoot[1.0] > overshoot[0.8] + 0.2e-3, overshoot


@pytest.mark.parametrize("args, message", [
    (["--volunteer", "V9"], "--volunteer must be one of"),
    (["--volunteer", "V1", "--elbow-deg", "500"], "--elbow-deg must lie in"),
    (["--volunteer", "V1", "--config", "BAD"], "is not valid"),
    (["--volunteer", "V1", "--path", "p.csv"], "--path and --scenario-name are for"),
])
def test_scan_command_refuses_bad_input_in_one_line(tmp_path, capsys, args, message):
    from drake_us.cli import main

    (tmp_path / "BAD").write_text("scan: [1, 2\n")
    args = [str(tmp_path / "BAD") if a == "BAD" else a for a in args]
    assert main(["scan", *args, "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "run" / "force_log.csv").exists()


def _PlanOnly(tmp_path, elbow_deg, shift_W=(0.0, 0.0, 0.0)):
    """The pipeline up to its plan (look, register, plan: 0.06 s of simulated time)."""
    from pydrake.systems.analysis import Simulator

    from drake_us.paths import DEFAULT_SCENARIO_FILE
    from drake_us.planning.reach import ShiftedScenario
    from drake_us.scan.config import ScanPipelineConfig
    from drake_us.scan.pipeline import MakeScanPipeline, MakeSimulatedPatient
    from drake_us.scenario import LoadScenario

    config = ScanPipelineConfig()
    config.elbow_deg = elbow_deg
    scenario = ShiftedScenario(LoadScenario(filename=str(DEFAULT_SCENARIO_FILE), scenario_name="SimScan"),
                               shift_W)
    patient = MakeSimulatedPatient(config, scenario, tmp_path / "patient")
    pipe = MakeScanPipeline(scenario, config, patient, ultrasound_dir=tmp_path / "ultrasound")
    simulator = Simulator(pipe.diagram)
    context = simulator.get_mutable_context()
    pipe.diagram.GetInputPort("stop_request").FixValue(context, [0.0])
    pipe.diagram.GetInputPort("estop").FixValue(context, [0.0])
    simulator.AdvanceTo(0.06)
    return pipe.planner.Held(pipe.planner.GetMyContextFromRoot(context))


@pytest.mark.slow
def test_a_bent_elbow_out_of_reach_is_refused_with_the_slide_that_makes_it_plan(tmp_path):
    from drake_us.planning.planner_system import PlanStatus

    refused = _PlanOnly(tmp_path / "as_is", 100.0)
    assert refused.status == PlanStatus.FAILED
    assert "unreachable" in refused.message and "slide the arm" in refused.message
    shift = refused.suggested_shift_W
    assert shift is not None and 0.02 <= shift[0] <= 0.2
    # Following it: the same volunteer, lying where the refusal asked, is planned.
    followed = _PlanOnly(tmp_path / "moved", 100.0, shift)
    assert followed.status == PlanStatus.PLANNED, followed.message
