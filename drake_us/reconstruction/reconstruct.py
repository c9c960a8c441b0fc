"""The reconstruction pipeline: frame folder -> lumen surface, centerline, sub-segment radii.

``ReconstructVessel(folder, config)`` is the functional core behind ``drake-us reconstruct``;
:func:`drake_us.reconstruction.comparison.CompareWithTruth` and
:mod:`drake_us.reconstruction.report` add the truth comparison and the output files.
"""

from __future__ import annotations

import dataclasses
import logging
import time

import cv2
import numpy as np

from drake_us.errors import DrakeUsError
from drake_us.imaging.frame_folder import FrameFolder
from drake_us.reconstruction import compounding, geometry
from drake_us.reconstruction.config import ReconstructionConfig
from drake_us.reconstruction.poses import InterpolatePoseRows, RowsToMatrices

_log = logging.getLogger(__name__)


@dataclasses.dataclass
class Reconstruction:
    """What a reconstruction found (all in the robot base B, metres).

    ``frames_used`` indices of the frames whose masks were compounded (on the pose track, vessel
    in the mask); ``frames_posed`` (M,) indices of every frame on the pose track and ``X_BI``
    (M, 4, 4) their image poses;
    ``lumen_grid`` / ``lumen_fraction`` the compounded mask fraction (NaN = unobserved);
    ``mesh`` the lumen wall; ``centerline`` and ``subsegments`` as in :mod:`geometry`;
    ``seconds`` wall time per step.
    """

    frames_used: np.ndarray
    frames_posed: np.ndarray
    X_BI: np.ndarray
    lumen_grid: compounding.OrientedGrid
    lumen_fraction: np.ndarray
    mesh: geometry.LumenMesh
    centerline: geometry.Centerline
    subsegments: geometry.Subsegments
    seconds: dict


def ImagePoses(folder: FrameFolder, latency_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(indices (M,) of the frames whose corrected time t - latency_s lies on the pose track,
    X_BI (M, 4, 4) = X_BP(t - latency_s) X_PI)."""
    valid, rows = InterpolatePoseRows(folder.t_s, folder.pose_rows, folder.t_s - latency_s)
    used = np.flatnonzero(valid)
    X_PI = folder.X_PI.GetAsMatrix4()
    return used, RowsToMatrices(rows[used]) @ X_PI


def MaskStatistics(masks: np.ndarray, margin_px: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """ROIs (N, 4) u0, u1, v0, v1 (mask bounding box grown by ``margin_px`` (mu, mv), empty for an
    empty mask) and centroids (N, 2) u, v in pixel centres (NaN for an empty mask) of the largest
    blob, for (N, H, W) bool masks."""
    n, H, W = masks.shape
    rois = np.zeros((n, 4), int)
    centroids = np.full((n, 2), np.nan)
    mu, mv = margin_px
    for k in range(n):
        count, labels, stats, cents = cv2.connectedComponentsWithStats(masks[k].view(np.uint8), connectivity=8)
        if count < 2:
            continue
        rows = np.any(masks[k], axis=1)
        cols = np.any(masks[k], axis=0)
        v = np.flatnonzero(rows)
        u = np.flatnonzero(cols)
        rois[k] = [max(0, u[0] - mu), min(W, u[-1] + 1 + mu), max(0, v[0] - mv), min(H, v[-1] + 1 + mv)]
        best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        centroids[k] = cents[best]
    return rois, centroids


def ReconstructVessel(folder: FrameFolder, config: ReconstructionConfig) -> Reconstruction:
    """Compounds the folder's masks and measures the vessel (see the module docstring).

    Raises DrakeUsError for a folder without masks, frames outside the pose track, or masks in
    which no vessel is found.
    """
    seconds = {}
    tic = time.perf_counter()
    if len(folder) < 2:
        raise DrakeUsError(f"the frame folder {folder.root} holds {len(folder)} frame(s); a sweep needs at least 2.")
    if folder.mask_paths is None:
        raise DrakeUsError(f"the frame folder {folder.root} has no masks/ (pass --masks DIR).")
    used, X_BI = ImagePoses(folder, config.latency_s)
    if len(used) < 2:
        raise DrakeUsError(f"with a latency of {config.latency_s} s fewer than 2 frames fall within the "
                           "pose track; check latency_s.")
    masks = np.stack([folder.Mask(i) for i in used])
    seconds["read"] = time.perf_counter() - tic
    sx, sy = folder.geometry.pixel_spacing_m
    margin = (int(np.ceil(config.roi_margin_m / sx)), int(np.ceil(config.roi_margin_m / sy)))
    rois, centroids = MaskStatistics(masks, margin)
    has_vessel = np.isfinite(centroids[:, 0])
    if not has_vessel.any():
        raise DrakeUsError(f"no vessel found: every mask of {folder.root} is empty.")
    if has_vessel.sum() < 2:
        raise DrakeUsError("no vessel found: only one frame's mask is not empty.")

    tic = time.perf_counter()
    width_m, height_m = folder.geometry.width_px * sx, folder.geometry.height_px * sy
    R_BV = compounding.SweepAxes(X_BI[has_vessel], width_m, height_m)
    corners = compounding.RectangleCorners_B(X_BI[has_vessel], (sx, sy), rois[has_vessel])
    grid = compounding.GridAround(corners, R_BV, config.voxel_size_m)
    acc, cnt = compounding.CompoundFrames(lambda k: masks[k], X_BI, (sx, sy), grid, rois=rois,
                                          subsample=compounding.SubsamplingFor((sx, sy), grid.h_m))
    seconds["compound"] = time.perf_counter() - tic
    tic = time.perf_counter()
    fraction = compounding.FillHoles(acc, cnt, grid.h_m, config.gap_fill_max_m, stick=True)
    del acc, cnt
    seconds["fill"] = time.perf_counter() - tic

    tic = time.perf_counter()
    mesh = geometry.LumenSurface(fraction, grid, level=config.lumen_level,
                                 smoothing_sigma_m=config.smoothing_sigma_m)
    seconds["surface"] = time.perf_counter() - tic
    tic = time.perf_counter()
    c = centroids[has_vessel]
    seed_I = np.column_stack([(c[:, 0] + 0.5) * sx, (c[:, 1] + 0.5) * sy, np.zeros(len(c)), np.ones(len(c))])
    seed_B = np.einsum("nij,nj->ni", X_BI[has_vessel], seed_I)[:, :3]
    # Mask areas bound the radius; the ball of triangles per cut must hold the whole cut.
    area_px = masks[has_vessel].sum(axis=(1, 2))
    r_max = np.sqrt(np.percentile(area_px, 95) * sx * sy / np.pi)
    ball = 2.5 * r_max + 1e-3
    centerline = geometry.ExtractCenterline(
        mesh, seed_B, spacing_m=config.centerline_spacing_m, smoothing_m=config.centerline_smoothing_m,
        iterations=config.centerline_iterations, ball_m=ball)
    subsegments = geometry.SplitSubsegments(centerline, config.subsegment_length_m, config.end_trim_m)
    seconds["centerline"] = time.perf_counter() - tic
    frames_used = used[has_vessel]
    _log.info("reconstructed %d frames: %d sub-segments, %s", len(frames_used), len(subsegments.radius_m),
              {k: round(v, 2) for k, v in seconds.items()})
    return Reconstruction(frames_used=frames_used, frames_posed=used, X_BI=X_BI, lumen_grid=grid, lumen_fraction=fraction,
                          mesh=mesh, centerline=centerline, subsegments=subsegments, seconds=seconds)


def IntensityVolume(folder: FrameFolder, X_BI: np.ndarray, used: np.ndarray,
                    config: ReconstructionConfig) -> tuple[np.ndarray, compounding.OrientedGrid]:
    """(n0, n1, n2) uint8 mean intensity of the whole frames ``used`` (indices into the folder,
    poses X_BI (M, 4, 4)) on a grid of ``intensity_voxel_size_m``; 0 where unobserved."""
    geo = folder.geometry
    sx, sy = geo.pixel_spacing_m
    R_BV = compounding.SweepAxes(X_BI, geo.width_px * sx, geo.height_px * sy)
    full = np.tile([0, geo.width_px, 0, geo.height_px], (len(used), 1))
    grid = compounding.GridAround(compounding.RectangleCorners_B(X_BI, (sx, sy), full), R_BV,
                                  config.intensity_voxel_size_m, pad_voxels=1)
    acc, cnt = compounding.CompoundFrames(lambda k: folder.Frame(int(used[k])), X_BI, (sx, sy), grid)
    value = compounding.FillHoles(acc, cnt, grid.h_m, config.gap_fill_max_m)
    return np.clip(np.nan_to_num(value, nan=0.0) + 0.5, 0, 255).astype(np.uint8), grid


def SelectFrames(folder: FrameFolder, select) -> FrameFolder:
    """The frames of ``folder`` where ``select`` (N,) bool is true, as a folder of their own."""
    select = np.asarray(select, bool)
    if select.shape != (len(folder.t_s),):
        raise DrakeUsError(f"a frame selection needs one flag per frame ({len(folder.t_s)}), got "
                           f"{select.shape}.")
    if not select.any():
        raise DrakeUsError("no frame selected for the reconstruction.")
    keep = np.flatnonzero(select)
    return dataclasses.replace(
        folder, t_s=folder.t_s[keep], pose_rows=folder.pose_rows[keep],
        frame_paths=[folder.frame_paths[i] for i in keep],
        mask_paths=None if folder.mask_paths is None else [folder.mask_paths[i] for i in keep])


def RunReconstruction(frames_dir, out_dir, *, config: ReconstructionConfig, masks_dir=None,
                      truth_path=None, truth_pose_path=None, select=None) -> dict:
    """Everything ``drake-us reconstruct`` does: reads, reconstructs, compares, writes ``out_dir``
    (see the package docstring); returns the report.json dictionary.

    ``select``: (N,) bool over the folder's frames, those to use (e.g. a scan's frames over the
    stretch of artery it measures); None = all.

    Every input is checked before anything is written.
    """
    from pathlib import Path

    from drake_us.calibration import LoadCalibration
    from drake_us.imaging.frame_folder import LoadFrameFolder
    from drake_us.reconstruction import report
    from drake_us.reconstruction.comparison import CompareWithTruth, LoadTruthVessel

    folder = LoadFrameFolder(frames_dir, masks=masks_dir)
    if select is not None:
        folder = SelectFrames(folder, select)
    truth = None
    if truth_pose_path is not None and truth_path is None:
        raise DrakeUsError("--truth-pose needs --truth.")
    if truth_path is not None:
        X_BA = None
        if truth_pose_path is not None:
            X_BA = LoadCalibration(truth_pose_path).X.GetAsMatrix4()
        truth = LoadTruthVessel(truth_path, X_BA)
    rec = ReconstructVessel(folder, config)
    comparison = None
    if truth is not None:
        comparison = CompareWithTruth(truth, rec.mesh, rec.centerline, rec.subsegments,
                                      tolerance_m=config.surface_tolerance_m,
                                      icp_max_distance_m=config.icp_max_distance_m,
                                      icp_iterations=config.icp_iterations)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    report.WriteMeshPly(out / "vessel.ply", rec.mesh)
    c = rec.centerline
    report.WriteCsv(out / "centerline.csv", ("x", "y", "z", "radius"),
                    np.column_stack([c.p_B, c.radius_m])[c.valid])
    sub = rec.subsegments
    columns = ("x", "y", "z", "radius") + (("truth_radius",) if comparison else ())
    data = np.column_stack([sub.p_B, sub.radius_m]
                           + ([comparison.as_reconstructed.truth_radius_m] if comparison else []))
    report.WriteCsv(out / "subsegments.csv", columns, data)
    if config.write_volume:
        tic = time.perf_counter()
        volume, grid = IntensityVolume(folder, rec.X_BI, rec.frames_posed, config)
        report.WriteVolume(out / "volume.nii.gz", volume, grid)
        rec.seconds["volume"] = time.perf_counter() - tic
    figures = report.ReportFigures(c, sub, len(rec.frames_used), latency_s=config.latency_s,
                                   voxel_size_m=config.voxel_size_m, comparison=comparison)
    figures["seconds"] = {k: round(v, 3) for k, v in rec.seconds.items()}
    if config.write_figures:
        report.PlotSurface(out / "surface_error.png", rec.mesh, c, comparison,
                           tolerance_m=config.surface_tolerance_m)
        report.PlotRadii(out / "radii.png", c, sub, comparison)
    report.SaveJson(out / "report.json", figures)
    return figures
