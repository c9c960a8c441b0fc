"""Point-cloud checks and small vectorised helpers (voxel reduction, normals, segment split).

All arrays are ``(N, 3)`` float64 in one frame, metres. Joints are a dict with keys ``shoulder``,
``elbow``, ``wrist`` mapping to ``(3,)`` positions in the cloud's frame.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from drake_us.errors import DrakeUsError

JOINT_NAMES = ("shoulder", "elbow", "wrist")
SEGMENTS = ("upperarm", "forearm")


def CheckCloud(points, name: str, *, min_points: int = 100, normals=None):
    """Returns ``(p (N,3), n (N,3) or None)`` with non-finite rows removed; refuses bad clouds.

    Raises DrakeUsError for an empty cloud, a wrong shape, or fewer than ``min_points`` finite points.
    """
    p = np.asarray(points, dtype=float) if points is not None else np.zeros((0, 3))
    if p.ndim != 2 or p.shape[1] != 3:
        raise DrakeUsError(f"{name} cloud must be an (N, 3) array of points, got shape {p.shape}.")
    if len(p) == 0:
        raise DrakeUsError(f"{name} cloud is empty.")
    keep = np.all(np.isfinite(p), axis=1)
    n = None
    if normals is not None:
        n = np.asarray(normals, dtype=float)
        if n.shape != p.shape:
            raise DrakeUsError(f"{name} normals have shape {n.shape}, points {p.shape}.")
        keep &= np.all(np.isfinite(n), axis=1) & (np.linalg.norm(n, axis=1) > 1e-9)
    if not np.any(keep):
        raise DrakeUsError(f"{name} cloud has no finite points (all NaN or inf).")
    if keep.sum() < min_points:
        raise DrakeUsError(
            f"{name} cloud has {int(keep.sum())} finite points; at least {min_points} are needed.")
    p = p[keep]
    if n is not None:
        n = n[keep] / np.linalg.norm(n[keep], axis=1, keepdims=True)
    return p, n


def CheckJoints(joints, name: str, points: np.ndarray, *, max_distance_m: float) -> dict:
    """Returns the joints as ``{name: (3,) float array}``; refuses missing or far-off joints."""
    if not isinstance(joints, dict):
        raise DrakeUsError(f"{name} joints must be a mapping shoulder/elbow/wrist -> [x, y, z].")
    out = {}
    for j in JOINT_NAMES:
        if j not in joints or joints[j] is None:
            raise DrakeUsError(f"{name} joints lack '{j}' (need shoulder, elbow and wrist).")
        v = np.asarray(joints[j], dtype=float).reshape(-1)
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise DrakeUsError(f"{name} joint '{j}' must be three finite numbers, got {joints[j]}.")
        out[j] = v
    d, _ = cKDTree(points).query(np.stack([out[j] for j in JOINT_NAMES]))
    for j, dj in zip(JOINT_NAMES, d):
        if dj > max_distance_m:
            raise DrakeUsError(
                f"{name} joint '{j}' is {dj * 1e3:.0f} mm from the nearest cloud point "
                f"(limit {max_distance_m * 1e3:.0f} mm): the joints do not belong to this cloud.")
    if np.linalg.norm(out["shoulder"] - out["elbow"]) < 1e-2 or np.linalg.norm(
            out["wrist"] - out["elbow"]) < 1e-2:
        raise DrakeUsError(f"{name} joints coincide (a segment shorter than 1 cm).")
    return out


def VoxelKeys(p: np.ndarray, voxel_m: float) -> np.ndarray:
    """One int64 per point naming its voxel, ordered as the voxels' (i, j, k) rows sort.

    A 1-D ``np.unique`` on these is several times faster than ``np.unique(axis=0)`` on the rows
    and gives the same order, so the reduced cloud's rows come out the same.
    """
    ijk = np.floor((p - p.min(axis=0)) / voxel_m).astype(np.int64)
    dims = ijk.max(axis=0) + 1
    return (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]


def VoxelDown(p: np.ndarray, voxel_m: float, n: np.ndarray | None = None):
    """Mean of the points (and normals) in each voxel; returns ``(p, n or None, inverse)``.

    ``inverse[i]`` is the output row input point i went to.
    """
    if voxel_m <= 0:
        return p, n, np.arange(len(p))
    _, first, inverse = np.unique(VoxelKeys(p, voxel_m), return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    m = len(first)
    count = np.bincount(inverse, minlength=m).astype(float)
    out = np.stack([np.bincount(inverse, weights=p[:, k], minlength=m) for k in range(3)], 1)
    out /= count[:, None]
    nout = None
    if n is not None:
        nout = np.stack([np.bincount(inverse, weights=n[:, k], minlength=m) for k in range(3)], 1)
        norm = np.linalg.norm(nout, axis=1, keepdims=True)
        nout = nout / np.maximum(norm, 1e-12)
    return out, nout, inverse


def LocalPlanes(points: np.ndarray, queries: np.ndarray, k: int, tree: cKDTree | None = None):
    """Least-squares plane of the k nearest ``points`` of each query.

    Returns ``(centroids (M,3), normals (M,3) unit, unoriented)``.
    """
    tree = tree if tree is not None else cKDTree(points)
    k = int(min(k, len(points)))
    _, idx = tree.query(queries, k=k)
    idx = idx.reshape(len(queries), k)
    nb = points[idx]
    c = nb.mean(axis=1)
    d = nb - c[:, None, :]
    cov = np.einsum("mki,mkj->mij", d, d)
    _, vec = np.linalg.eigh(cov)
    return c, vec[:, :, 0]


def EstimateNormals(points: np.ndarray, k: int = 16, tree: cKDTree | None = None) -> np.ndarray:
    """Unoriented unit normals ``(N, 3)`` from the k nearest neighbours' plane."""
    _, n = LocalPlanes(points, points, k, tree)
    return n


def DistanceToPolyline(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Distance (N,) of each point to the polyline ``(M, 3)`` (its segments), vectorised in chunks."""
    a, b = polyline[:-1], polyline[1:]
    ab = b - a
    L2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    out = np.empty(len(points))
    for s in range(0, len(points), 256):
        q = points[s:s + 256, None, :]
        t = np.clip(np.einsum("qmj,mj->qm", q - a[None], ab) / L2, 0.0, 1.0)
        proj = a[None] + t[..., None] * ab[None]
        out[s:s + 256] = np.linalg.norm(q - proj, axis=2).min(axis=1)
    return out


def SplitPlane(joints: dict):
    """The plane through the elbow bisecting the arm's two segment directions: ``(e, b)``.

    A point p belongs to the upper arm where ``(p - e) . b > 0`` and to the forearm otherwise.
    """
    e = joints["elbow"]
    u = joints["shoulder"] - e
    f = joints["wrist"] - e
    u /= np.linalg.norm(u)
    f /= np.linalg.norm(f)
    b = u - f
    nb = np.linalg.norm(b)
    if nb < 1e-6:  # fully folded arm: fall back to the upper-arm direction
        b = u
    else:
        b /= nb
    return e, b


def SegmentLabels(points: np.ndarray, joints: dict) -> np.ndarray:
    """``(N,)`` int: 0 = upper arm (shoulder side of the elbow bisector plane), 1 = forearm."""
    e, b = SplitPlane(joints)
    return np.where((points - e) @ b > 0.0, 0, 1)


def ClosestPointOnJointLine(points: np.ndarray, joints: dict) -> np.ndarray:
    """For each point, the nearest point on the shoulder-elbow-wrist polyline ``(N, 3)``."""
    best = None
    bestd = None
    for a, b in ((joints["shoulder"], joints["elbow"]), (joints["elbow"], joints["wrist"])):
        ab = b - a
        t = np.clip((points - a) @ ab / (ab @ ab), 0.0, 1.0)
        q = a + t[:, None] * ab
        d = np.linalg.norm(points - q, axis=1)
        if best is None:
            best, bestd = q, d
        else:
            m = d < bestd
            best[m] = q[m]
            bestd[m] = d[m]
    return best
