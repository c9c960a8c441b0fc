"""Wall time and peak memory of building the V1 atlas (issue 3 target: < 60 s, < 4 GiB).

Rasterises V1 (straight arm, elbow 180 deg, 0.5 mm voxels) and runs the whole atlas pipeline
into a temporary directory (files written, no report). Prints one JSON line:

    python benchmarks/atlas.py [--voxel-mm 0.5] [--keep DIR]

Peak memory is the process's maximum resident set size (``resource.ru_maxrss``), which includes
the Python interpreter and the imported libraries. Timings on a shared machine are noisy.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--voxel-mm", type=float, default=0.5)
    parser.add_argument("--keep", help="write the atlas here instead of a temporary directory")
    args = parser.parse_args(argv)

    t_import = time.perf_counter()
    from drake_us.atlas.anatomy import LABELS, ArmModel
    from drake_us.atlas.pipeline import BuildAtlasFromLabels

    t0 = time.perf_counter()
    model = ArmModel("V1", 180.0)
    labels, affine = model.Rasterize(voxel_size_m=args.voxel_mm * 1e-3)
    t1 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        atlas = BuildAtlasFromLabels(labels, affine, dict(LABELS), model.landmarks_A,
                                     args.keep or tmp)
    t2 = time.perf_counter()
    peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    result = {
        "benchmark": "atlas_v1",
        "voxel_mm": args.voxel_mm,
        "volume_shape": list(labels.shape),
        "import_s": round(t0 - t_import, 2),
        "rasterize_s": round(t1 - t0, 2),
        "pipeline_s": round(t2 - t1, 2),
        "wall_s": round(t2 - t0, 2),
        "peak_rss_gib": round(peak_kib / 2 ** 20, 3),
        "num_skin_points": int(len(atlas.skin_points)),
        "num_trajectory_points": int(len(atlas.trajectory)),
        "target_wall_s": 60.0,
        "target_peak_gib": 4.0,
        "ok": bool((t2 - t0) < 60.0 and peak_kib / 2 ** 20 < 4.0),
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
