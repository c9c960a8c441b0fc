"""Benchmark of the whole autonomous scan: simulated time over wall time, imaging in the loop.

    python benchmarks/scan.py [--volunteer V1] [--elbow-deg 140] [--out DIR] [--replay]

Runs ``drake-us scan --volunteer`` 's case (``drake_us.scan.run.RunScanCase``: camera, arm
extraction, registration, planning, approach, the force-controlled scan with 30 frames/s of
simulated B-mode imaging, OF-UNet tracking and centering, lift-off, home, then the
reconstruction) and prints one JSON line:

- ``realtime_factor``: simulated / wall time of the whole simulation (look to home);
- ``scan_realtime_factor``: the same over the in-contact scan phase alone;
- ``cpu_s_per_sim_s``: process CPU seconds per simulated second (all threads: the plant on the
  main thread, the imaging and the segmentation on a worker thread each), and
  ``main_thread_cpu_s_per_sim_s`` (the plant's share: its inverse bounds the real-time factor
  on a machine with a free core for the workers);
- ``peak_memory_mb`` (maximum resident set), ``wall_s``, ``sim_s``, ``status`` and the scan's
  figures (cross-track, force, visible fraction, radius error).

Timings on a machine shared with other jobs are low by their load: read the CPU figures too.
Targets: ``realtime_factor`` >= 0.5 on 2 cores, goal 1.0.
"""

import argparse
import json
import resource
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--volunteer", default="V1")
    parser.add_argument("--elbow-deg", type=float, default=140.0)
    parser.add_argument("--out", default=None, help="run folder (default: a temporary one)")
    parser.add_argument("--replay", action="store_true", help="record the Meshcat replay too")
    args = parser.parse_args(argv)

    from drake_us.scan.run import RunScanCase

    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="drake_us_bench_scan_"))
    cpu0, main0 = time.process_time(), time.thread_time()
    report = RunScanCase(args.volunteer, args.elbow_deg, out, replay=args.replay, progress=False)
    cpu, main_cpu = time.process_time() - cpu0, time.thread_time() - main0
    sim_s = report.get("sim_s") or float("nan")
    figures = {
        "realtime_factor": report.get("realtime_factor"),
        "scan_realtime_factor": report.get("scan_realtime_factor"),
        # CPU of the whole run, reconstruction and setup included: an upper bound per sim second.
        "cpu_s_per_sim_s": cpu / sim_s,
        "main_thread_cpu_s_per_sim_s": main_cpu / sim_s,
        "peak_memory_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "threads_at_end": threading.active_count(),
    }
    for key in ("wall_s", "sim_s", "status", "cross_track_mean_mm", "cross_track_max_mm", "force_rms_N",
                "force_max_err_N", "visible_fraction", "radius_error_mean_mm", "radius_error_max_mm"):
        figures[key] = report.get(key)
    print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in figures.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
