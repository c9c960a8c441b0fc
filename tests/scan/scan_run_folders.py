"""Run folders of a scan built by hand for the report tests (a helper module with a tree-unique name).

``WriteRunFolder`` writes what ``drake-us scan`` leaves in RUN: report.json, force_log.csv, the
camera frame, the ultrasound frame folder (a synthetic tube sweep with exact masks, its
``masks_truth/``) and the real reconstruction of that sweep against the tube's truth.
"""

import csv
import dataclasses
import json
import shutil
from pathlib import Path

import cv2
import numpy as np

from drake_us.reconstruction import synthetic
from drake_us.reconstruction.config import ReconstructionConfig
from drake_us.reconstruction.reconstruct import RunReconstruction
from drake_us.reconstruction.report import WriteCsv

# Phases of a scan as the supervisor names them, with their durations (s).
PHASES = (("approach", 1.0), ("descend", 0.5), ("scan", 3.0), ("liftoff", 0.5), ("home", 1.0))
TARGET_N = 5.0

REPORT = {
    "cross_track_mean_mm": 0.91, "cross_track_max_mm": 2.4, "along_track_mean_mm": float("nan"),
    "force_rms_N": 0.21, "force_max_err_N": 0.8, "visible_fraction": 0.987,
    "radius_error_mean_mm": None, "radius_error_max_mm": None, "realtime_factor": 0.62,
    "status": "completed", "volunteer": "V1", "elbow_deg": 140.0,
}


def WriteForceLog(path: Path, *, rate_hz: float = 100.0) -> None:
    rows, t = [], 0.0
    rng = np.random.default_rng(0)
    for phase, duration in PHASES:
        for _ in range(int(duration * rate_hz)):
            target = TARGET_N if phase == "scan" else 0.0
            force = target + (0.2 * rng.standard_normal() if phase == "scan" else 0.0)
            rows.append((f"{t:.3f}", phase, f"{force:.4f}", f"{target:.1f}", f"{force + 0.05:.4f}"))
            t += 1.0 / rate_hz
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(("t", "phase", "force_N", "target_N", "true_force_N"))
        w.writerows(rows)


def WriteCamera(folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    color = np.full((120, 160, 3), (200, 200, 200), np.uint8)
    cv2.ellipse(color, (80, 60), (60, 15), 10, 0, 360, (145, 173, 222), -1)  # the arm (BGR skin)
    cv2.imwrite(str(folder / "color.png"), color)
    depth = np.full((120, 160), 900, np.uint16)
    depth[40:80, 20:140] = 850
    depth[:5] = 0
    cv2.imwrite(str(folder / "depth.png"), depth)


def WriteRunFolder(run: Path, *, reconstruction: bool = True, report: dict | None = None) -> Path:
    """A complete run folder (``reconstruction=False``: as left by a scan stopped before it)."""
    run.mkdir(parents=True, exist_ok=True)
    tube = synthetic.StraightTube([0.5, -0.05, 0.06], [1.0, 0.3, 0.05], 0.022, 1.2e-3)
    us = run / "ultrasound"
    synthetic.WriteTubeSweep(us, tube)
    shutil.copytree(us / "masks", us / "masks_truth")
    WriteForceLog(run / "force_log.csv")
    WriteCamera(run / "camera")
    figures = dict(REPORT if report is None else report)
    if reconstruction:
        WriteCsv(run / "truth.csv", ("x", "y", "z", "radius"), tube.Rows()[::25])
        config = dataclasses.replace(ReconstructionConfig(), write_volume=False)
        rec = RunReconstruction(us, run / "reconstruction", config=config, truth_path=run / "truth.csv")
        figures["radius_error_mean_mm"] = rec["radius_error_mean_mm"]
        figures["radius_error_max_mm"] = rec["radius_error_max_mm"]
    (run / "report.json").write_text(json.dumps(figures))
    return run
