"""The template scan trajectory: the vessel centerline projected onto the dense skin cloud.

As in the paper (Sec. IV-A), each centerline point is paired with its nearest point of the dense
skin cloud S, and the probe will sit there along the skin normal. The cloud is dense (about 1 mm),
so the nearest point is on the skin right above the vessel.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from drake_us.errors import DrakeUsError


def NearestSkinPoints(p_AC: np.ndarray, p_AS: np.ndarray, n_AS: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For every centerline point, its nearest skin-cloud point and that point's normal.

    p_AC: (M, 3) centerline points; p_AS, n_AS: (N, 3) skin points and unit outward normals; all
    in the same frame, metres. Returns (trajectory (M, 6): x, y, z, nx, ny, nz; index (M,) into S).
    """
    p_AC = np.asarray(p_AC, dtype=float).reshape(-1, 3)
    p_AS = np.asarray(p_AS, dtype=float).reshape(-1, 3)
    if len(p_AS) == 0 or not np.all(np.isfinite(p_AS)):
        raise DrakeUsError("the skin cloud is empty or holds non-finite points.")
    if not np.all(np.isfinite(p_AC)):
        raise DrakeUsError("the vessel centerline holds non-finite points.")
    _, idx = cKDTree(p_AS).query(p_AC, k=1)
    return np.hstack([p_AS[idx], np.asarray(n_AS, dtype=float)[idx]]), idx


def SkinFeet(p_AC: np.ndarray, p_AS: np.ndarray, n_AS: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The nearest point of the skin *surface* to every centerline point, from a skin cloud.

    A cloud point is up to half its spacing from the surface point nearest the centerline point
    (the foot of its perpendicular), so a path of nearest cloud points steps sideways by that
    much from one point to the next. The foot on the tangent plane of the nearest cloud point is
    the surface's nearest point to first order. Same arguments and frame as NearestSkinPoints;
    returns ((M, 3) feet, (M, 3) the unit normals of their cloud points).
    """
    traj, idx = NearestSkinPoints(p_AC, p_AS, n_AS)
    p_AC = np.asarray(p_AC, dtype=float).reshape(-1, 3)
    n = traj[:, 3:]
    return p_AC + np.sum((traj[:, :3] - p_AC) * n, axis=1)[:, None] * n, n


def SmoothSkinPath(path: np.ndarray, p_AS: np.ndarray, n_AS: np.ndarray, sigma_m: float) -> tuple[np.ndarray, np.ndarray]:
    """A skin path smoothed along its arc length and put back on the skin.

    Where the skin arches around a deep vessel, its nearest point is ill-conditioned: small bumps
    of a reconstructed skin (marching cubes of a label volume) move it a few millimetres sideways
    between neighbouring centerline points (on our V1 atlas: a 3.5 mm sideways hop within 5 mm of
    path). A probe cannot follow that, and a registration carries it onto every patient. A
    Gaussian of ``sigma_m`` (m of arc length) over the points, each then moved along the normal of
    its nearest cloud point onto that point's tangent plane, removes it; the normals are smoothed
    alike. ``path``: (M, 3) ordered points, about evenly spaced; p_AS, n_AS: the skin cloud and
    its unit outward normals (same frame, metres). Returns ((M, 3) points, (M, 3) unit normals).
    """
    from scipy.ndimage import gaussian_filter1d

    path = np.asarray(path, dtype=float).reshape(-1, 3)
    if len(path) < 3 or sigma_m <= 0.0:
        traj, _ = NearestSkinPoints(path, p_AS, n_AS)
        return path, traj[:, 3:]
    # The mean step (repeated points, two centerline points with one nearest skin point, are
    # common).
    step = np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)) / (len(path) - 1)
    if not np.isfinite(step) or step <= 0.0:
        raise DrakeUsError("the skin path has no length to smooth along.")
    sigma = sigma_m / step
    q = gaussian_filter1d(path, sigma, axis=0, mode="nearest")
    feet, n = SkinFeet(q, p_AS, n_AS)
    normals = gaussian_filter1d(n, sigma, axis=0, mode="nearest")
    return feet, normals / np.linalg.norm(normals, axis=1, keepdims=True)
