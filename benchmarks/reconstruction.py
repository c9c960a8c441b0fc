"""Reconstruction benchmark: 2000 tracked frames compounded into the voxel grids.

A synthetic straight tube (radius 1.2 mm) is swept over the paper's 70 mm stretch with 2000
frames (a slow, 1 mm/s pass at 30 fps: the frame count of ten 10 mm/s sweeps, in one grid) with
exact masks and speckle frames held in memory (no PNG reading). Timed: the masks compounded into
the 0.1 mm lumen grid (pixel nearest-neighbour within each mask's ROI, 3 x 3 samples per pixel)
and its gap filling; the 2000 whole 256 x 256 frames compounded into the intensity grid (default
0.2 mm) and its gap filling; then the lumen surface, centerline and sub-segments. Prints one JSON
line (seconds, peak resident memory in MiB, figures of the reconstruction).

    .venv/bin/python benchmarks/reconstruction.py [--frames 2000] [--intensity-voxel-m 0.0002]
"""

import argparse
import json
import resource
import time

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--length-m", type=float, default=0.072)
    parser.add_argument("--intensity-voxel-m", type=float, default=None)
    args = parser.parse_args()

    from drake_us.imaging.frame_folder import ImageGeometry
    from drake_us.reconstruction import compounding, geometry, synthetic
    from drake_us.reconstruction.config import ReconstructionConfig
    from drake_us.reconstruction.reconstruct import MaskStatistics

    config = ReconstructionConfig()
    if args.intensity_voxel_m is not None:
        config.intensity_voxel_size_m = args.intensity_voxel_m
    geo = ImageGeometry()
    sx, sy = geo.pixel_spacing_m
    tube = synthetic.StraightTube([0.5, -0.05, 0.06], [1.0, 0.3, 0.05], args.length_m, 1.2e-3)
    fps = 30.0
    speed = 0.97 * (args.length_m - 2e-3) * fps / args.frames  # a few frames spare, then cut to --frames
    settings = synthetic.SweepSettings(speed_m_s=speed, tilt_period_s=2.3 * 0.01 / speed,
                                       yaw_period_s=3.1 * 0.01 / speed, wobble_period_s=1.7 * 0.01 / speed)
    t, X_BP = synthetic.SweepPoses(tube, settings)
    t, X_BP = t[:args.frames], X_BP[:args.frames]
    X_BI = X_BP @ synthetic.DefaultX_PI()
    rng = np.random.default_rng(0)
    masks = np.stack([synthetic.TubeMask(tube, X, geo) for X in X_BI])
    frames = np.stack([synthetic.SpeckleFrame(m, rng) for m in masks])
    base_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    seconds = {}

    tic = time.perf_counter()
    margin = (int(np.ceil(config.roi_margin_m / sx)), int(np.ceil(config.roi_margin_m / sy)))
    rois, centroids = MaskStatistics(masks, margin)
    R_BV = compounding.SweepAxes(X_BI, geo.width_px * sx, geo.height_px * sy)
    grid = compounding.GridAround(compounding.RectangleCorners_B(X_BI, (sx, sy), rois), R_BV, config.voxel_size_m)
    acc, cnt = compounding.CompoundFrames(lambda k: masks[k], X_BI, (sx, sy), grid, rois=rois,
                                          subsample=compounding.SubsamplingFor((sx, sy), grid.h_m))
    seconds["lumen_compound_s"] = time.perf_counter() - tic
    tic = time.perf_counter()
    fraction = compounding.FillHoles(acc, cnt, grid.h_m, config.gap_fill_max_m, stick=True)
    seconds["lumen_fill_s"] = time.perf_counter() - tic
    del acc, cnt

    tic = time.perf_counter()
    full = np.tile([0, geo.width_px, 0, geo.height_px], (len(X_BI), 1))
    igrid = compounding.GridAround(compounding.RectangleCorners_B(X_BI, (sx, sy), full), R_BV,
                                   config.intensity_voxel_size_m, pad_voxels=1)
    iacc, icnt = compounding.CompoundFrames(lambda k: frames[k], X_BI, (sx, sy), igrid)
    seconds["intensity_compound_s"] = time.perf_counter() - tic
    tic = time.perf_counter()
    compounding.FillHoles(iacc, icnt, igrid.h_m, config.gap_fill_max_m)
    seconds["intensity_fill_s"] = time.perf_counter() - tic
    del iacc, icnt

    tic = time.perf_counter()
    mesh = geometry.LumenSurface(fraction, grid, level=config.lumen_level)
    c = centroids
    seed_I = np.column_stack([(c[:, 0] + 0.5) * sx, (c[:, 1] + 0.5) * sy, np.zeros(len(c)), np.ones(len(c))])
    seed_B = np.einsum("nij,nj->ni", X_BI, seed_I)[:, :3]
    centerline = geometry.ExtractCenterline(mesh, seed_B, spacing_m=config.centerline_spacing_m,
                                            smoothing_m=config.centerline_smoothing_m,
                                            iterations=config.centerline_iterations, ball_m=4e-3)
    sub = geometry.SplitSubsegments(centerline, config.subsegment_length_m, config.end_trim_m)
    seconds["geometry_s"] = time.perf_counter() - tic
    compounding_s = sum(v for k, v in seconds.items() if k != "geometry_s")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({
        "frames": int(len(X_BI)),
        "frame_px": [geo.width_px, geo.height_px],
        "sweep_mm": round(float(np.linalg.norm(X_BP[-1, :3, 3] - X_BP[0, :3, 3]) * 1e3), 1),
        "lumen_voxel_mm": config.voxel_size_m * 1e3,
        "lumen_grid": list(grid.shape),
        "intensity_voxel_mm": config.intensity_voxel_size_m * 1e3,
        "intensity_grid": list(igrid.shape),
        **{k: round(v, 3) for k, v in seconds.items()},
        "compounding_total_s": round(compounding_s, 3),
        "target_s": 10.0,
        "peak_rss_mib": round(peak, 1),
        "peak_rss_above_inputs_mib": round(peak - base_mib, 1),
        "subsegments": int(len(sub.radius_m)),
        "radius_mean_mm": round(float(np.nanmean(sub.radius_m) * 1e3), 4),
        "radius_max_error_mm": round(float(np.nanmax(np.abs(sub.radius_m - 1.2e-3)) * 1e3), 4),
    }))


if __name__ == "__main__":
    main()
