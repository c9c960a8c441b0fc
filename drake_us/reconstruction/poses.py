"""Pose tracks: interpolation of X_BP to a frame's acquisition time, and pose-row conversions.

A pose row is ``x, y, z, qw, qx, qy, qz`` (metres, unit quaternion), as in ``frames.csv``.
Transforms are returned as (N, 4, 4) homogeneous matrices so the compounding can batch them.
"""

from __future__ import annotations

import numpy as np

from drake_us.errors import DrakeUsError


def QuaternionsToRotations(q: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions ``w, x, y, z`` (normalised here) -> (N, 3, 3) rotation matrices."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    R = np.empty((len(q), 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - w * z)
    R[:, 0, 2] = 2 * (x * z + w * y)
    R[:, 1, 0] = 2 * (x * y + w * z)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - w * x)
    R[:, 2, 0] = 2 * (x * z - w * y)
    R[:, 2, 1] = 2 * (y * z + w * x)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def RowsToMatrices(pose_rows: np.ndarray) -> np.ndarray:
    """(N, 7) pose rows -> (N, 4, 4) homogeneous transforms."""
    pose_rows = np.asarray(pose_rows, dtype=float).reshape(-1, 7)
    X = np.tile(np.eye(4), (len(pose_rows), 1, 1))
    X[:, :3, :3] = QuaternionsToRotations(pose_rows[:, 3:7])
    X[:, :3, 3] = pose_rows[:, :3]
    return X


def Slerp(q0: np.ndarray, q1: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation of (N, 4) unit quaternions at fractions a (N,) in [0, 1]."""
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float).copy()
    a = np.asarray(a, dtype=float)[:, None]
    dot = np.sum(q0 * q1, axis=1)
    q1[dot < 0] *= -1.0  # the shorter arc: q and -q are the same rotation
    dot = np.clip(np.abs(dot), 0.0, 1.0)[:, None]
    theta = np.arccos(dot)
    sin_theta = np.sin(theta)
    small = sin_theta < 1e-9
    safe = np.where(small, 1.0, sin_theta)
    w0 = np.where(small, 1.0 - a, np.sin((1.0 - a) * theta) / safe)
    w1 = np.where(small, a, np.sin(a * theta) / safe)
    q = w0 * q0 + w1 * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def InterpolatePoseRows(t_track_s: np.ndarray, pose_rows: np.ndarray,
                        t_query_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poses of a track at query times: slerp of the rotations, lerp of the translations.

    Args:
        t_track_s: (N,) non-decreasing sample times of the track, s (N >= 1).
        pose_rows: (N, 7) ``x, y, z, qw, qx, qy, qz`` at those times (X_BP, metres).
        t_query_s: (M,) query times, s.
    Returns:
        (valid (M,) bool: query within [t_0, t_N-1] (1 us slack), rows (M, 7); rows of invalid
        queries are the nearest end sample's).
    """
    t = np.asarray(t_track_s, dtype=float)
    rows = np.asarray(pose_rows, dtype=float).reshape(-1, 7)
    tq = np.asarray(t_query_s, dtype=float)
    if len(t) == 0 or len(t) != len(rows):
        raise DrakeUsError(f"a pose track needs as many times as poses (got {len(t)} and {len(rows)}).")
    q = rows[:, 3:7] / np.linalg.norm(rows[:, 3:7], axis=1, keepdims=True)
    valid = (tq >= t[0] - 1e-6) & (tq <= t[-1] + 1e-6)
    if len(t) == 1:
        return valid, np.repeat(np.concatenate([rows[:, :3], q], axis=1), len(tq), axis=0)
    i = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, len(t) - 2)
    dt = t[i + 1] - t[i]
    a = np.where(dt > 0, (tq - t[i]) / np.where(dt > 0, dt, 1.0), 1.0)
    a = np.clip(a, 0.0, 1.0)
    p = (1.0 - a)[:, None] * rows[i, :3] + a[:, None] * rows[i + 1, :3]
    return valid, np.concatenate([p, Slerp(q[i], q[i + 1], a)], axis=1)
