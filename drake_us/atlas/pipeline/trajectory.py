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
