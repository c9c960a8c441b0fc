"""Snapping transferred path points onto the target surface, and probe poses along the path.

Probe frame P (CONTRIBUTING.md): +z along the beam into tissue, +x along the transducer array. The
beam follows the inward surface normal and the array lies across the scan direction, as the paper
(Sec. IV-C.2); normals and scan directions are Gaussian-smoothed over arc length so noise in the
camera's surface does not make the probe wobble.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from drake_us.errors import DrakeUsError
from drake_us.registration.clouds import ClosestPointOnJointLine, LocalPlanes


def SnapToSurface(p: np.ndarray, surface: np.ndarray, joints: dict, k: int,
                  tree: cKDTree | None = None):
    """Projects each point of ``p`` (K, 3) onto the local plane of its k nearest ``surface`` points.

    Returns ``(p_snapped (K, 3), n_out (K, 3))``; normals point out of the arm (away from the
    joint line), metres, same frame as the inputs.
    """
    c, n = LocalPlanes(surface, p, k, tree)
    q = p - np.einsum("ij,ij->i", p - c, n)[:, None] * n
    axis = ClosestPointOnJointLine(q, joints)
    sign = np.sign(np.einsum("ij,ij->i", q - axis, n))
    sign[sign == 0] = 1.0
    return q, n * sign[:, None]


def _GaussianAlong(values: np.ndarray, s: np.ndarray, sigma: float) -> np.ndarray:
    if sigma <= 0 or len(s) < 2:
        return values
    K = np.exp(-0.5 * ((s[:, None] - s[None, :]) / sigma) ** 2)
    return (K @ values) / K.sum(axis=1, keepdims=True)


def ProbePoses(p: np.ndarray, n_out: np.ndarray, smoothing_sigma_m: float) -> np.ndarray:
    """Probe poses along a path.

    Args:
        p: (K, 3) contact points on the surface, ordered along the scan, m (any frame F).
        n_out: (K, 3) outward unit surface normals at p.
        smoothing_sigma_m: Gaussian sigma over arc length for normals and scan directions.
    Returns:
        (K, 7) ``x, y, z, qw, qx, qy, qz``: X_FP, with consecutive quaternions in one hemisphere.
    """
    p = np.asarray(p, float)
    if len(p) < 2:
        raise DrakeUsError("a scan path needs at least two points.")
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = _GaussianAlong(n_out, s, smoothing_sigma_m)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    t = np.gradient(p, axis=0)
    t = _GaussianAlong(t, s, smoothing_sigma_m)
    z = -n
    t = t - np.einsum("ij,ij->i", t, z)[:, None] * z
    tn = np.linalg.norm(t, axis=1)
    if np.any(tn < 1e-9):
        raise DrakeUsError("the scan path has repeated points or runs along the surface normal.")
    t /= tn[:, None]
    x = np.cross(t, z)  # across the scan direction, in the tangent plane
    y = np.cross(z, x)  # = t
    R = np.stack([x, y, z], axis=2)
    q = Rotation.from_matrix(R).as_quat()  # x, y, z, w
    q = np.concatenate([q[:, 3:], q[:, :3]], axis=1)
    flip = np.concatenate([[False], np.einsum("ij,ij->i", q[1:], q[:-1]) < 0])
    # Keep each quaternion in the hemisphere of its predecessor.
    sgn = np.where(np.cumsum(flip) % 2 == 1, -1.0, 1.0)
    q *= sgn[:, None]
    return np.concatenate([p, q], axis=1)


def PosesToRigidTransforms(poses: np.ndarray):
    """``(K, 7)`` x,y,z,qw,qx,qy,qz -> list of pydrake RigidTransform."""
    from pydrake.common.eigen_geometry import Quaternion
    from pydrake.math import RigidTransform, RotationMatrix

    out = []
    for row in poses:
        qv = row[3:7] / np.linalg.norm(row[3:7])
        out.append(RigidTransform(RotationMatrix(Quaternion(qv)), row[:3]))
    return out
