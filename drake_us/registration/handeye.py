"""Hand-eye (camera to robot base) calibration from corresponding points, as the paper.

The same N >= 4 points (checkerboard corners touched with the probe tip) are known in the robot
base frame B and in the camera frame C; ``X_BC`` is the least-squares rigid transform with
``p_B ~= X_BC p_C`` (Kabsch/Umeyama without scale).
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np

from drake_us.errors import DrakeUsError


@dc.dataclass
class HandEyeResult:
    """``X_BC`` as (R (3,3), p (3,)), RMS residual (m) and the per-point residuals (m)."""

    R_BC: np.ndarray
    p_BC: np.ndarray
    residual_m: float
    residuals_m: np.ndarray
    num_points: int

    def RigidTransform(self):
        from pydrake.math import RigidTransform, RotationMatrix

        return RigidTransform(RotationMatrix(self.R_BC), self.p_BC)


def FitRigidTransform(p_B: np.ndarray, p_C: np.ndarray, *,
                      min_spread_m: float = 1e-3) -> HandEyeResult:
    """Least-squares ``X_BC`` from (N, 3) points in B and the same points in C, metres.

    Refuses fewer than 4 points, mismatched counts, non-finite values and (nearly) collinear
    points (second singular value of the centred points below ``min_spread_m`` RMS), which leave
    the rotation about their line free.
    """
    p_B = np.asarray(p_B, dtype=float)
    p_C = np.asarray(p_C, dtype=float)
    for name, p in (("robot", p_B), ("camera", p_C)):
        if p.ndim != 2 or p.shape[1] != 3:
            raise DrakeUsError(f"{name} points must be an (N, 3) array, got shape {p.shape}.")
        if not np.all(np.isfinite(p)):
            raise DrakeUsError(f"{name} points contain non-finite values.")
    if len(p_B) != len(p_C):
        raise DrakeUsError(
            f"robot and camera point counts differ ({len(p_B)} vs {len(p_C)}); they must pair up.")
    n = len(p_B)
    if n < 4:
        raise DrakeUsError(f"hand-eye calibration needs at least 4 point pairs, got {n}.")
    cB, cC = p_B.mean(axis=0), p_C.mean(axis=0)
    qB, qC = p_B - cB, p_C - cC
    for name, q in (("robot", qB), ("camera", qC)):
        sv = np.linalg.svd(q, compute_uv=False) / np.sqrt(n)
        if sv[1] < min_spread_m:
            raise DrakeUsError(
                f"the {name} points are (nearly) collinear (spread {sv[1] * 1e3:.2f} mm across "
                "their line): use points off one line, e.g. two checkerboards.")
    H = qC.T @ qB
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    p = cB - R @ cC
    res = np.linalg.norm(p_C @ R.T + p - p_B, axis=1)
    return HandEyeResult(R, p, float(np.sqrt(np.mean(res ** 2))), res, n)
