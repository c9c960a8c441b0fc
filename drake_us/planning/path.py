"""Probe-pose paths: validation, array form, densification, and a test path over the arm.

A probe-pose path (the registration stage's output) is a ``list[RigidTransform]`` of ``X_BP``,
the probe tip P in the robot base B (= world W), ordered along the scan; its array form is
``(N, 7)`` rows ``x, y, z, qw, qx, qy, qz`` (metres, unit quaternion).
"""

from __future__ import annotations

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.trajectories import PiecewiseQuaternionSlerp

from drake_us.errors import DrakeUsError


def PosesFromArray(array: np.ndarray) -> list[RigidTransform]:
    """(N, 7) ``x, y, z, qw, qx, qy, qz`` -> list of X_BP; refuses NaN and non-unit quaternions."""
    array = np.asarray(array, dtype=float)
    if array.ndim != 2 or array.shape[1] != 7:
        raise DrakeUsError(f"a probe-pose array must be (N, 7) x,y,z,qw,qx,qy,qz, not {array.shape}")
    if not np.all(np.isfinite(array)):
        raise DrakeUsError("the probe-pose path contains NaN or infinite values")
    norms = np.linalg.norm(array[:, 3:], axis=1)
    if np.any(np.abs(norms - 1.0) > 1e-3):
        raise DrakeUsError("the probe-pose path has quaternions that are not of unit length")
    return [RigidTransform(Quaternion(row[3:] / np.linalg.norm(row[3:])), row[:3]) for row in array]


def PosesToArray(poses: list[RigidTransform]) -> np.ndarray:
    """list of X_BP -> (N, 7) ``x, y, z, qw, qx, qy, qz``."""
    rows = []
    for X in poses:
        q = X.rotation().ToQuaternion()
        rows.append(np.concatenate([X.translation(), [q.w(), q.x(), q.y(), q.z()]]))
    return np.array(rows).reshape(-1, 7)


def ValidatePath(poses: list[RigidTransform]) -> None:
    """Raises DrakeUsError unless ``poses`` is a usable path (>= 2 finite poses that move)."""
    if poses is None or len(poses) < 2:
        raise DrakeUsError("a probe-pose path needs at least two poses")
    for i, X in enumerate(poses):
        if not isinstance(X, RigidTransform):
            raise DrakeUsError(f"probe pose {i} is not a RigidTransform")
        M = X.GetAsMatrix4()
        if not np.all(np.isfinite(M)):
            raise DrakeUsError(f"probe pose {i} of the path contains NaN or infinite values")
    p = np.array([X.translation() for X in poses])
    if np.linalg.norm(p[-1] - p[0]) < 1e-4 and np.max(np.linalg.norm(np.diff(p, axis=0), axis=1)) < 1e-4:
        raise DrakeUsError("the probe-pose path does not move")


def DensifyPath(poses: list[RigidTransform], max_step_m: float) -> list[RigidTransform]:
    """Inserts poses (linear in position, slerp in rotation) so no step exceeds ``max_step_m``."""
    out = [poses[0]]
    for A, B in zip(poses[:-1], poses[1:]):
        d = np.linalg.norm(B.translation() - A.translation())
        n = int(np.ceil(d / max_step_m))
        if n > 1:
            slerp = PiecewiseQuaternionSlerp([0.0, 1.0], [A.rotation(), B.rotation()])
            for k in range(1, n):
                s = k / n
                R = RotationMatrix(slerp.orientation(s))
                out.append(RigidTransform(R, (1 - s) * A.translation() + s * B.translation()))
        out.append(B)
    return out


def PlaceholderArmTopPath(X_WA: RigidTransform, *, start_x_m: float = 0.06,
                          end_x_m: float = 0.24, height_m: float = 0.09,
                          spacing_m: float = 0.005) -> list[RigidTransform]:
    """A straight probe path along the top of the placeholder arm's upper-arm capsule.

    The capsule (models/scene/placeholder_arm.sdf) lies along +x of the arm frame A with its top
    at ``height_m``; the path runs from ``start_x_m`` to ``end_x_m`` along it, beam axis z_P =
    the inward normal (-z_A), array x_P across the arm (+y_A) for cross-sectional images.

    Returns X_WP poses (world = robot base).
    """
    R_AP = RotationMatrix(np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]).T)
    # Columns of R_AP: x_P = +y_A, y_P = +x_A, z_P = -z_A (right-handed).
    n = max(int(round(abs(end_x_m - start_x_m) / spacing_m)), 1) + 1
    return [X_WA @ RigidTransform(R_AP, [x, 0.0, height_m])
            for x in np.linspace(start_x_m, end_x_m, n)]
