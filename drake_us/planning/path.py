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


def LimitBeamTilt(poses: list[RigidTransform], max_tilt_rad: float,
                  up_W=(0.0, 0.0, 1.0)) -> tuple[list[RigidTransform], int]:
    """Probe poses X_WP whose beam (+z of P) leans more than ``max_tilt_rad`` away from straight
    down (-``up_W``) turned back toward it about their own y axis, the smallest turn that does
    it; positions unchanged. Returns the poses and how many were turned.

    Why about y: y of P is the elevation direction (along the path), so the turn keeps the image
    plane (x, z of P) where it was: the artery the pose was aimed at stays in the image, moved
    sideways, which the centering takes up. Where the paper's rule (the skin point nearest the
    artery, beam along the skin normal) aims the beam at the arm's flank, as on the brachial
    artery high on the upper arm, the station's iiwa cannot reach the hover pose 10 cm out along
    the beam; this is the reach the rule gives up first.
    """
    up = np.asarray(up_W, float) / np.linalg.norm(up_W)
    cos_max = float(np.cos(max_tilt_rad))
    out, turned = [], 0
    for X in poses:
        R = X.rotation().matrix()
        # Beam after a turn a about y: z' = x sin a + z cos a; its downness f(a) = -(z' . up)
        # = A cos(a - phi).
        x_up, z_up = float(R[:, 0] @ up), float(R[:, 2] @ up)
        A, phi = float(np.hypot(x_up, z_up)), float(np.arctan2(-x_up, -z_up))
        if -z_up >= cos_max - 1e-12:
            out.append(X)
            continue
        if A <= cos_max:
            a = phi  # as far down as the plane allows
        else:
            d = float(np.arccos(cos_max / A))
            a = min((phi - d, phi + d), key=abs)
        c, s = np.cos(a), np.sin(a)
        R_turn = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
        out.append(RigidTransform(RotationMatrix(R @ R_turn), X.translation()))
        turned += 1
    return out, turned
