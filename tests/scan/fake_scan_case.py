"""A light stand-in for the scan's case function (``RunCase(volunteer, elbow_deg, out_dir, **options)``)."""

import json
import os
import time

from drake_us.errors import DrakeUsError


def FakeScanCase(volunteer, elbow_deg, out_dir, *, force_N=5.0, sleep_s=0.0):
    """A report whose figures encode the case (so a mix-up of cases shows), written to
    out_dir/report.json. ``BAD`` raises like a scan that cannot start; ``CRASH`` kills its process."""
    if volunteer == "BAD":
        raise DrakeUsError("no such volunteer: BAD\nsecond line not shown")
    if volunteer == "CRASH":
        os._exit(3)
    time.sleep(sleep_s)
    k = int(volunteer.lstrip("V"))
    report = {
        "cross_track_mean_mm": 0.1 * k + elbow_deg / 1000.0,
        "cross_track_max_mm": 1.0 + 0.1 * k,
        "force_rms_N": force_N / 50.0,
        "force_max_err_N": float("nan"),  # a figure a stage did not produce
        "visible_fraction": 0.99 if k != 2 else 0.5,
        "radius_error_mean_mm": 0.02,
        "radius_error_max_mm": 0.05,
        "realtime_factor": 0.7,
        "status": "completed",
        "pid": os.getpid(),
    }
    (out_dir / "report.json").write_text(json.dumps(report))
    return report
