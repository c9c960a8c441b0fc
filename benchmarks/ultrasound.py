"""Frame rate and peak memory of the B-mode simulator (issue 10 target: >= 30 frames/s, goal 100).

Simulates frames of a sweep along a volunteer's radial artery (default V1, elbow 140 deg, 5 N,
10 mm/s) at the default settings (256 x 256 output over 38.4 mm x 45 mm, a 512 x 512 simulation
grid, five elevation slices) and prints one JSON line:

    python benchmarks/ultrasound.py [--volunteer V1] [--frames 150] [--threads 2]

``frames_per_s`` counts the simulator alone (labels, scatterers, PSF, envelope, compression), the
way the closed loop calls it; ``frames_per_s_with_png`` adds writing the frame, mask and ids as
PNGs (the ``ultrasound simulate`` command). The first frame (numba's compiled-code cache load and
the PSF tables) is timed apart as ``setup_s``. ``cpu_ms_per_frame`` is the process's CPU time per
frame (all threads): with ``--threads 1`` it is what one free core takes, whatever else the
machine runs. Peak memory is the process's maximum resident set size. Wall-clock timings on a
shared 2-core machine are noisy: run it on an idle machine.
"""

from __future__ import annotations

import argparse
import json
import resource
import tempfile
import time


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--volunteer", default="V1")
    parser.add_argument("--elbow-deg", type=float, default=140.0)
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)

    from drake_us.atlas.anatomy import ArmModel
    from drake_us.imaging.bmode import BModeSimulator
    from drake_us.imaging.config import UltrasoundConfig
    from drake_us.imaging.frame_folder import FrameFolderWriter, ImageGeometry
    from drake_us.imaging.sweep import ArterySkinPath, SweepPoses
    from drake_us.imaging.tissue import AnalyticTissue

    model = ArmModel(args.volunteer, args.elbow_deg)
    config = UltrasoundConfig()
    config.simulator.threads = args.threads
    t, poses = SweepPoses(ArterySkinPath(model), speed_m_s=0.01, frame_rate_Hz=30.0,
                          press_depth_m=5.0 / config.tissue.contact_stiffness_N_m)
    poses = poses[:args.frames]
    t0 = time.perf_counter()
    sim = BModeSimulator(AnalyticTissue(model), config)
    sim.Simulate(poses[0], force_N=5.0)
    setup = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    visible = 0
    for k, X in enumerate(poses):
        visible += bool(sim.Simulate(X, force_N=5.0, noise_seed=k).mask.any())
    sim_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
    geometry = ImageGeometry(width_px=sim.W, height_px=sim.H, pixel_spacing_m=[sim.sx, sim.sy])
    n_png = min(len(poses), 60)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        with FrameFolderWriter(tmp, geometry, sim.X_PI) as w:
            for k in range(n_png):
                f = sim.Simulate(poses[k], force_N=5.0, noise_seed=k)
                w.Write(float(t[k]), poses[k], f.image, mask=f.mask, vessel_ids=f.vessel_ids)
        png_s = time.perf_counter() - t0
    peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({
        "volunteer": args.volunteer, "elbow_deg": args.elbow_deg, "frames": len(poses),
        "image_px": [sim.W, sim.H], "grid_px": [sim.nx, sim.nz], "threads": args.threads,
        "frames_per_s": round(len(poses) / sim_s, 1), "ms_per_frame": round(1e3 * sim_s / len(poses), 2),
        "cpu_ms_per_frame": round(1e3 * cpu_s / len(poses), 2),
        "frames_per_s_with_png": round(n_png / png_s, 1), "setup_s": round(setup, 2),
        "target_visible_fraction": round(visible / len(poses), 3),
        "target_frames_per_s": 30, "goal_frames_per_s": 100, "peak_rss_mib": round(peak_kib / 1024, 1),
    }))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
