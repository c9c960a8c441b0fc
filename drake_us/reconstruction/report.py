"""Output files of ``drake-us reconstruct`` (see :mod:`drake_us.reconstruction`) and the figures."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from drake_us.errors import DrakeUsError
from drake_us.reconstruction.comparison import TruthComparison
from drake_us.reconstruction.compounding import OrientedGrid
from drake_us.reconstruction.geometry import Centerline, LumenMesh, Subsegments


def WriteCsv(path, columns: tuple[str, ...], data: np.ndarray) -> None:
    """An (N, len(columns)) float array with a header line (NaN written as ``nan``)."""
    data = np.asarray(data, dtype=float).reshape(-1, len(columns))
    np.savetxt(str(path), data, delimiter=",", header=",".join(columns), comments="", fmt="%.9g")


def WriteMeshPly(path, mesh: LumenMesh) -> None:
    """The lumen wall as a binary PLY triangle mesh with vertex normals (B, metres)."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(mesh.vertices),
                                  o3d.utility.Vector3iVector(mesh.faces.astype(np.int32)))
    m.vertex_normals = o3d.utility.Vector3dVector(mesh.normals)
    if not o3d.io.write_triangle_mesh(str(path), m, write_ascii=False):
        raise DrakeUsError(f"could not write {path}.")


def WriteVolume(path, volume: np.ndarray, grid: OrientedGrid) -> None:
    """(n0, n1, n2) uint8 intensity volume as NIfTI, affine voxel -> B in millimetres."""
    import nibabel as nib

    affine = grid.Affine_mm()
    img = nib.Nifti1Image(np.asarray(volume, dtype=np.uint8), affine)
    img.header.set_xyzt_units("mm")
    img.set_qform(affine, code=1)
    img.set_sform(affine, code=1)
    nib.save(img, str(path))


def ReportFigures(centerline: Centerline, subsegments: Subsegments, frames_used: int, *,
                  latency_s: float, voxel_size_m: float, comparison: TruthComparison | None) -> dict:
    """The report.json dictionary (lengths in mm)."""
    r = subsegments.radius_m[np.isfinite(subsegments.radius_m)]
    valid_s = centerline.s_m[centerline.valid]
    report = {
        "radius_mean_mm": float(r.mean() * 1e3),
        "radius_sd_mm": float(r.std(ddof=1) * 1e3) if len(r) > 1 else 0.0,
        "length_mm": float((valid_s[-1] - valid_s[0]) * 1e3),
        "frames_used": int(frames_used),
        "subsegments": int(len(subsegments.radius_m)),
        "subsegment_length_mm": float((subsegments.s_hi_m[0] - subsegments.s_lo_m[0]) * 1e3),
        "latency_s": float(latency_s),
        "voxel_size_mm": float(voxel_size_m * 1e3),
    }
    if comparison is not None:
        report.update(comparison.as_reconstructed.figures)
        X = comparison.X_icp
        angle = math.degrees(math.acos(np.clip((np.trace(X[:3, :3]) - 1) / 2, -1.0, 1.0)))
        p = centerline.p_B[centerline.valid]
        shift = np.linalg.norm(p @ X[:3, :3].T + X[:3, 3] - p, axis=1)
        report["after_icp"] = dict(comparison.after_icp.figures,
                                   icp_shift_mean_mm=float(shift.mean() * 1e3),
                                   icp_rotation_deg=float(angle), X_icp=X.tolist())
    return report


def _VesselFrame(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and principal axes (3, 3) of points (N, 3), the first axis along the vessel."""
    mean = p.mean(0)
    _, _, Vt = np.linalg.svd(p - mean, full_matrices=False)
    if np.linalg.det(Vt) < 0:
        Vt[2] *= -1
    return mean, Vt


def PlotSurface(path, mesh: LumenMesh, centerline: Centerline, comparison: TruthComparison | None, *,
                tolerance_m: float, max_points: int = 40000, seed: int = 0) -> None:
    """The lumen wall in the vessel's principal axes (mm), coloured by the signed distance to the
    truth surface (without a truth: by the distance to the centerline, the local radius)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy.spatial import cKDTree

    v = mesh.vertices
    if comparison is not None:
        value = comparison.as_reconstructed.distance_m * 1e3
        label = "distance to truth surface (mm)"
        lim = max(tolerance_m * 1e3, float(np.nanpercentile(np.abs(value), 99)) if np.isfinite(value).any() else 0)
        cmap, vmin, vmax = "coolwarm", -lim, lim
    else:
        d, _ = cKDTree(centerline.p_B).query(v)
        value = np.where(mesh.wall, d * 1e3, np.nan)
        label = "distance to centerline (mm)"
        cmap, vmin, vmax = "viridis", np.nanpercentile(value, 1), np.nanpercentile(value, 99)
    keep = np.flatnonzero(np.isfinite(value))
    rng = np.random.default_rng(seed)
    if len(keep) > max_points:
        keep = rng.choice(keep, max_points, replace=False)
    mean, axes = _VesselFrame(centerline.p_B)
    q = (v[keep] - mean) @ axes.T * 1e3
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(12, 7.5), gridspec_kw={"height_ratios": [1, 1.3]})
    # A view from above the vessel's second principal axis: points drawn far to near (painter's
    # order), so the visible half of the wall is on top.
    order = np.argsort(q[:, 2])
    sc = ax.scatter(q[order, 0], q[order, 1], c=value[keep][order], s=2.0, cmap=cmap, vmin=vmin,
                    vmax=vmax, rasterized=True)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("along the vessel (mm)")
    ax.set_ylabel("across (mm)")
    fig.colorbar(sc, ax=ax, label=label)
    # The wall unrolled: arc length of the nearest centerline sample against the angle about it.
    _, nearest = cKDTree(centerline.p_B).query(v[keep])
    rel = (v[keep] - centerline.p_B[nearest]) @ axes.T
    angle = np.degrees(np.arctan2(rel[:, 2], rel[:, 1]))
    sc2 = ax2.scatter(centerline.s_m[nearest] * 1e3, angle, c=value[keep], s=2.0, cmap=cmap, vmin=vmin,
                      vmax=vmax, rasterized=True)
    ax2.set_xlabel("arc length along the centerline (mm)")
    ax2.set_ylabel("angle about the centerline (deg)")
    ax2.set_ylim(-180, 180)
    fig.colorbar(sc2, ax=ax2, label=label)
    title = "reconstructed lumen"
    if comparison is not None:
        f = comparison.as_reconstructed.figures
        title += (f": {100 * f['surface_within_0_4mm']:.0f} % within {tolerance_m * 1e3:g} mm, "
                  f"mean |d| {f['surface_distance_mean_mm']:.3f} mm")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(str(path), dpi=100)
    plt.close(fig)


def PlotRadii(path, centerline: Centerline, subsegments: Subsegments,
              comparison: TruthComparison | None) -> None:
    """Sub-segment radii along the vessel: ultrasound (mean +- sd) against truth, and the radius
    of every centerline sample (mm)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4.5))
    s0 = subsegments.s_lo_m[0]
    ok = centerline.valid
    ax.plot((centerline.s_m[ok] - s0) * 1e3, centerline.radius_m[ok] * 1e3, ".", ms=2, color="0.7",
            label="US, per cross-section")
    mid = (0.5 * (subsegments.s_lo_m + subsegments.s_hi_m) - s0) * 1e3
    ax.errorbar(mid, subsegments.radius_m * 1e3, yerr=subsegments.radius_sd_m * 1e3, fmt="o-",
                color="tab:blue", capsize=3, label="US, per sub-segment")
    title = f"radius over {len(mid)} sub-segments"
    if comparison is not None:
        for c, name, style in ((comparison.as_reconstructed, "truth", "s-"),
                               (comparison.after_icp, "truth (after ICP)", "x:")):
            ax.plot(mid, c.truth_radius_m * 1e3, style, color="tab:red" if name == "truth" else "tab:orange",
                    label=name)
        f = comparison.as_reconstructed.figures
        title += (f": error mean {f['radius_error_mean_mm']:.3f} mm, max {f['radius_error_max_mm']:.3f} mm")
    for lo in subsegments.s_lo_m:
        ax.axvline((lo - s0) * 1e3, color="0.9", lw=0.8, zorder=0)
    ax.set_xlabel("arc length along the centerline (mm)")
    ax.set_ylabel("radius (mm)")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(str(path), dpi=110)
    plt.close(fig)


def SaveJson(path, data: dict) -> None:
    Path(path).write_text(json.dumps(data, indent=2) + "\n")
