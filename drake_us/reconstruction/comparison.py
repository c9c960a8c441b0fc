"""Comparison of a reconstruction with a truth vessel (the atlas's ``vessels/radial.csv``).

The truth is a centerline with a radius per sample (``x,y,z,radius``, metres); its surface is the
tube of those radii around it. Per surface point of the reconstruction the signed distance to the
truth surface is (distance to the truth centerline) - (truth radius there); per sub-segment the
truth radius is the mean of the truth radii at the truth centerline points nearest to the
sub-segment's centerline samples. The same figures are computed again after a rigid ICP of the
surface onto the truth surface (Open3D), so that a calibration or registration error shows as the
difference between the two.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from drake_us.errors import DrakeUsError
from drake_us.reconstruction.geometry import Centerline, LumenMesh, Subsegments

TRUTH_COLUMNS = ("x", "y", "z", "radius")


def LoadTruthVessel(path, X_BA: np.ndarray | None = None) -> np.ndarray:
    """(N, 4) ``x, y, z, radius`` in B (metres) from a truth CSV, mapped by X_BA (4, 4) when the
    file is in another frame A. One DrakeUsError line for a missing file, wrong columns,
    non-numeric, non-finite or non-positive values, or fewer than 2 rows."""
    path = Path(path)
    if not path.is_file():
        raise DrakeUsError(f"truth vessel file not found: {path}")
    try:
        with open(path) as f:
            header = f.readline().strip()
    except (OSError, UnicodeDecodeError) as e:
        raise DrakeUsError(f"cannot read the truth vessel {path} ({type(e).__name__}).") from None
    if header.replace(" ", "") != ",".join(TRUTH_COLUMNS):
        raise DrakeUsError(f"the truth vessel {path} must have the columns {','.join(TRUTH_COLUMNS)} "
                           f"(metres), got {header[:80]!r}.")
    try:
        data = np.loadtxt(str(path), delimiter=",", skiprows=1, ndmin=2)
    except ValueError:
        raise DrakeUsError(f"the truth vessel {path} must hold 4 numbers per row (x,y,z,radius).") from None
    if data.shape[0] < 2 or data.shape[1] != 4:
        raise DrakeUsError(f"the truth vessel {path} must hold at least 2 rows of 4 numbers (x,y,z,radius).")
    if not np.all(np.isfinite(data)) or np.any(data[:, 3] <= 0):
        raise DrakeUsError(f"the truth vessel {path} holds non-finite values or non-positive radii.")
    if np.max(data[:, 3]) > 0.05:
        raise DrakeUsError(f"the truth vessel {path} has radii up to {np.max(data[:, 3]):g}; radii are in "
                           "metres.")
    if X_BA is not None:
        X_BA = np.asarray(X_BA, dtype=float)
        data = data.copy()
        data[:, :3] = data[:, :3] @ X_BA[:3, :3].T + X_BA[:3, 3]
    return data


class TruthTube:
    """A truth vessel densified to 0.05 mm along its centerline, for nearest-point queries."""

    def __init__(self, rows: np.ndarray, step_m: float = 5e-5):
        rows = np.asarray(rows, dtype=float)
        seg = np.linalg.norm(np.diff(rows[:, :3], axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        sf = np.linspace(0.0, s[-1], max(2, int(np.ceil(s[-1] / step_m)) + 1))
        self.p = np.stack([np.interp(sf, s, rows[:, a]) for a in range(3)], axis=1)
        self.radius = np.interp(sf, s, rows[:, 3])
        self._tree = cKDTree(self.p)

    def Query(self, p_B: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(distance to the centerline (M,), truth radius there (M,), at an end of the truth (M,)
        bool) for (M, 3) points."""
        d, i = self._tree.query(np.asarray(p_B, dtype=float).reshape(-1, 3))
        return d, self.radius[i], (i == 0) | (i == len(self.p) - 1)

    def SurfaceSamples(self, near_B: np.ndarray, within_m: float, ring: int = 48,
                       step_m: float = 2e-4) -> np.ndarray:
        """(K, 3) points on the truth surface, rings every step_m along the stretch of the truth
        centerline within ``within_m`` of the points ``near_B`` (M, 3)."""
        d, _ = cKDTree(near_B).query(self.p)
        keep = np.flatnonzero(d < within_m)
        if len(keep) < 2:
            return np.zeros((0, 3))
        stride = max(1, int(round(step_m / max(1e-9, np.linalg.norm(self.p[1] - self.p[0])))))
        idx = keep[::stride]
        t = np.gradient(self.p, axis=0)[idx]
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        helper = np.where(np.abs(t[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        e1 = np.cross(helper, t)
        e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
        e2 = np.cross(t, e1)
        a = np.linspace(0, 2 * np.pi, ring, endpoint=False)
        r = self.radius[idx][:, None, None]
        pts = self.p[idx][:, None, :] + r * (np.cos(a)[None, :, None] * e1[:, None, :]
                                              + np.sin(a)[None, :, None] * e2[:, None, :])
        return pts.reshape(-1, 3)


@dataclasses.dataclass
class Comparison:
    """Figures against the truth (one alignment): ``distance_m`` (V,) signed surface distance per
    mesh vertex (NaN outside the measured stretch, caps or past the truth's ends),
    ``truth_radius_m`` (K,) per sub-segment (NaN without truth there), ``radius_error_m`` (K,)
    US minus truth, and the summary ``figures`` (report.json keys, mm)."""

    distance_m: np.ndarray
    truth_radius_m: np.ndarray
    radius_error_m: np.ndarray
    figures: dict


def _Compare(truth: TruthTube, vertices: np.ndarray, wall: np.ndarray, centerline_p: np.ndarray,
             centerline: Centerline, subsegments: Subsegments, tolerance_m: float) -> Comparison:
    # Vertices belong to the measured stretch when their nearest centerline sample does.
    _, nearest = cKDTree(centerline_p).query(vertices)
    s_v = centerline.s_m[nearest]
    measured = wall & (s_v >= subsegments.s_lo_m[0]) & (s_v <= subsegments.s_hi_m[-1])
    d, r, end = truth.Query(vertices)
    measured &= ~end
    distance = np.where(measured, d - r, np.nan)
    dc, rc, endc = truth.Query(centerline_p)
    truth_radius = np.full(len(subsegments.radius_m), np.nan)
    for k in range(len(truth_radius)):
        inside = ((centerline.s_m >= subsegments.s_lo_m[k]) & (centerline.s_m < subsegments.s_hi_m[k])
                  & centerline.valid & ~endc)
        if inside.any():
            truth_radius[k] = rc[inside].mean()
    error = subsegments.radius_m - truth_radius
    have = np.isfinite(error)
    if not have.any() or not np.isfinite(distance).any():
        raise DrakeUsError("the truth vessel does not overlap the reconstructed stretch (is it in the "
                           "robot base frame? pass --truth-pose X_BA.yaml for a truth in the arm frame).")
    dd = np.abs(distance[np.isfinite(distance)])
    figures = {
        "truth_radius_mean_mm": float(np.nanmean(truth_radius) * 1e3),
        "radius_error_mean_mm": float(np.mean(np.abs(error[have])) * 1e3),
        "radius_error_max_mm": float(np.max(np.abs(error[have])) * 1e3),
        "radius_bias_mm": float(np.mean(error[have]) * 1e3),
        "subsegments_compared": int(have.sum()),
        "surface_within_0_4mm": float(np.mean(dd <= tolerance_m)),
        "surface_distance_mean_mm": float(dd.mean() * 1e3),
        "surface_distance_max_mm": float(dd.max() * 1e3),
        "surface_points_compared": int(len(dd)),
        "centerline_distance_mean_mm": float(np.mean(dc[centerline.valid & ~endc]) * 1e3)
        if np.any(centerline.valid & ~endc) else float("nan"),
    }
    return Comparison(distance_m=distance, truth_radius_m=truth_radius, radius_error_m=error, figures=figures)


@dataclasses.dataclass
class TruthComparison:
    """``as_reconstructed`` (no alignment) and ``after_icp`` comparisons; ``X_icp`` (4, 4) the
    rigid correction found by ICP (applied to the reconstruction, in B)."""

    as_reconstructed: Comparison
    after_icp: Comparison
    X_icp: np.ndarray


def CompareWithTruth(truth_rows: np.ndarray, mesh: LumenMesh, centerline: Centerline,
                     subsegments: Subsegments, *, tolerance_m: float = 0.4e-3,
                     icp_max_distance_m: float = 3e-3, icp_iterations: int = 60) -> TruthComparison:
    """Compares the reconstruction with truth rows (N, 4) in B, as found and after rigid ICP."""
    import open3d as o3d

    truth = TruthTube(truth_rows)
    first = _Compare(truth, mesh.vertices, mesh.wall, centerline.p_B, centerline, subsegments, tolerance_m)
    X = np.eye(4)
    source_pts = mesh.vertices[np.isfinite(first.distance_m)]
    target_pts = truth.SurfaceSamples(centerline.p_B[centerline.valid], 3e-3)
    if icp_iterations > 0 and len(source_pts) >= 10 and len(target_pts) >= 10:
        source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(source_pts))
        target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(target_pts))
        result = o3d.pipelines.registration.registration_icp(
            source, target, icp_max_distance_m, np.eye(4),
            o3d.pipelines.registration.TransformationEstimationPointToPoint(),
            o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=int(icp_iterations)))
        X = np.asarray(result.transformation)
    moved = mesh.vertices @ X[:3, :3].T + X[:3, 3]
    moved_centerline = centerline.p_B @ X[:3, :3].T + X[:3, 3]
    second = _Compare(truth, moved, mesh.wall, moved_centerline, centerline, subsegments, tolerance_m)
    return TruthComparison(as_reconstructed=first, after_icp=second, X_icp=X)
