"""Vessel geometry from a compounded lumen: surface, centerline, cross-sections, sub-segments.

The lumen wall is the ``level`` iso-surface (marching cubes) of the compounded mask fraction,
restricted to its largest connected component. The centerline starts from the per-frame mask
centroids, is smoothed and resampled by arc length, and is then moved onto the centroids of its
own cross-sections: the surface cut by the plane normal to the centerline at each sample. The
area A of that cut gives the area-equivalent radius sqrt(A / pi). A cut that meets the surface
where it borders unobserved space (the ends of the sweep, a gap left by lost frames) is not a
cross-section of the vessel and is marked invalid.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from drake_us.errors import DrakeUsError
from drake_us.reconstruction.compounding import OrientedGrid


@dataclasses.dataclass
class LumenMesh:
    """Triangle mesh of the lumen wall in B: ``vertices`` (V, 3) m, ``faces`` (F, 3) int with
    outward winding, ``normals`` (V, 3) outward unit normals, ``wall`` (V,) bool: False where the
    surface closes the lumen against unobserved space (caps)."""

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    wall: np.ndarray


def LumenSurface(fraction: np.ndarray, grid: OrientedGrid, *, level: float = 0.5,
                 smoothing_sigma_m: float = 0.0) -> LumenMesh:
    """Marching cubes of the (n0, n1, n2) mask fraction (NaN = unobserved) on ``grid``.

    Raises DrakeUsError when no voxel reaches ``level`` (no vessel in the masks).
    """
    from skimage.measure import marching_cubes

    unobserved = np.isnan(fraction)
    F = np.where(unobserved, 0.0, fraction).astype(np.float32)
    if smoothing_sigma_m > 0:
        F = ndimage.gaussian_filter(F, smoothing_sigma_m / grid.h_m).astype(np.float32)
    inside = F > level
    labels, count = ndimage.label(inside)
    if count == 0:
        raise DrakeUsError("no vessel found: the compounded masks never reach the lumen level.")
    sizes = np.bincount(labels.ravel())[1:]
    largest = labels == (1 + int(np.argmax(sizes)))
    # Keep the largest component and its immediate surroundings (so its iso-surface is intact).
    keep = ndimage.binary_dilation(largest, iterations=2)
    F[~keep] = 0.0
    # A zero border, so that the surface is closed even where the lumen touches the grid's edge.
    F[[0, -1], :, :] = 0.0
    F[:, [0, -1], :] = 0.0
    F[:, :, [0, -1]] = 0.0
    verts, faces, normals, _ = marching_cubes(F, level=level, allow_degenerate=False)
    faces = faces.astype(np.int64)
    # skimage's normals point down the gradient, i.e. out of the lumen; make the winding agree.
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    n_face = np.cross(b - a, c - a)
    if np.sum(n_face * normals[faces].sum(axis=1)) < 0:
        faces = faces[:, [0, 2, 1]]
    cap_zone = ndimage.binary_dilation(unobserved, iterations=2)
    ijk = np.clip(np.rint(verts).astype(int), 0, np.array(F.shape) - 1)
    wall = ~cap_zone[ijk[:, 0], ijk[:, 1], ijk[:, 2]]
    n_B = normals @ grid.R_BV.T
    n_B /= np.maximum(np.linalg.norm(n_B, axis=1, keepdims=True), 1e-12)
    return LumenMesh(vertices=grid.IndexToB(verts), faces=faces, normals=n_B, wall=wall)


def PlaneBasis(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (e1, e2) with e1 x e2 = t for a unit (3,) t."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(t[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(helper, t)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(t, e1)


class CrossSectioner:
    """Cuts a LumenMesh with planes: area and centroid of the cut, from its oriented segments
    (Green's theorem, so the segments need not be chained into loops)."""

    def __init__(self, mesh: LumenMesh):
        self.mesh = mesh
        v, f = mesh.vertices, mesh.faces
        self._P = v[f]  # (F, 3, 3)
        self._n = np.cross(self._P[:, 1] - self._P[:, 0], self._P[:, 2] - self._P[:, 0])
        self._cap = ~np.all(mesh.wall[f], axis=1)
        self._tree = cKDTree(self._P.mean(axis=1))

    def Cut(self, c: np.ndarray, t: np.ndarray, ball_m: float) -> tuple[float, np.ndarray, bool]:
        """(area m^2, centroid (3,) in B, valid) of the cut by the plane through c (3,) with unit
        normal t (3,), using the triangles within ball_m of c. Invalid: nothing cut, an open cut
        (the ball too small) or a cut through a cap."""
        idx = np.asarray(self._tree.query_ball_point(c, ball_m), dtype=int)
        if len(idx) == 0:
            return 0.0, c.copy(), False
        P = self._P[idx]
        d = (P - c) @ t
        d[d == 0] = 1e-15
        pos = d > 0
        npos = pos.sum(axis=1)
        cross = (npos == 1) | (npos == 2)
        if not cross.any():
            return 0.0, c.copy(), False
        P, d, pos, npos = P[cross], d[cross], pos[cross], npos[cross]
        n_tri, cap = self._n[idx][cross], self._cap[idx][cross]
        # The vertex alone on its side; the cut runs across its two edges.
        odd = np.where(npos == 1, np.argmax(pos, axis=1), np.argmin(pos, axis=1))
        rows = np.arange(len(P))
        o, o1, o2 = odd, (odd + 1) % 3, (odd + 2) % 3

        def Edge(a, b):
            w = d[rows, a] / (d[rows, a] - d[rows, b])
            return P[rows, a] + w[:, None] * (P[rows, b] - P[rows, a])

        q1, q2 = Edge(o, o1), Edge(o, o2)
        # Orient every segment along t x n (counter-clockwise about t for an outward surface).
        flip = np.sum((q2 - q1) * np.cross(t, n_tri), axis=1) < 0
        q1[flip], q2[flip] = q2[flip].copy(), q1[flip].copy()
        e1, e2 = PlaneBasis(t)
        x1, y1 = (q1 - c) @ e1, (q1 - c) @ e2
        x2, y2 = (q2 - c) @ e1, (q2 - c) @ e2
        w = x1 * y2 - x2 * y1
        # Positive for outward winding; the sign is the same for every segment of a consistently
        # wound mesh, so either winding gives the area and centroid.
        area = 0.5 * w.sum()
        perimeter = np.linalg.norm(q2 - q1, axis=1).sum()
        gap = np.linalg.norm((q2 - q1).sum(axis=0))
        if abs(area) <= 1e-18:
            return 0.0, c.copy(), False
        valid = bool(gap < 1e-3 * perimeter + 1e-9 and not cap.any())
        cx = np.sum((x1 + x2) * w) / (6 * area)
        cy = np.sum((y1 + y2) * w) / (6 * area)
        return float(abs(area)), c + cx * e1 + cy * e2, valid


def ResampleCurve(p: np.ndarray, spacing_m: float, smoothing_m: float = 0.0) -> np.ndarray:
    """(N, 3) ordered points -> (M, 3) points ``spacing_m`` apart along their polyline, smoothed
    first by a Gaussian of ``smoothing_m`` (one sigma) in arc length."""
    p = np.asarray(p, dtype=float)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-9])
    p = p[keep]
    if len(p) < 2:
        raise DrakeUsError("the vessel's centerline is a single point (the sweep did not move along it).")
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    fine = min(spacing_m, 0.1e-3)
    sf = np.linspace(0.0, s[-1], max(2, int(np.ceil(s[-1] / fine)) + 1))
    q = np.stack([np.interp(sf, s, p[:, a]) for a in range(3)], axis=1)
    if smoothing_m > 0 and len(sf) > 2:
        q = ndimage.gaussian_filter1d(q, smoothing_m / (sf[1] - sf[0]), axis=0, mode="nearest")
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(q, axis=0), axis=1))])
    so = np.arange(0.0, s[-1] + 1e-12, spacing_m)
    return np.stack([np.interp(so, s, q[:, a]) for a in range(3)], axis=1)


def Tangents(p: np.ndarray) -> np.ndarray:
    """Unit tangents (N, 3) of an ordered polyline (N, 3)."""
    t = np.gradient(p, axis=0)
    return t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-15)


@dataclasses.dataclass
class Centerline:
    """Samples along the vessel: ``p_B`` (N, 3) m, ``s_m`` (N,) arc length, ``radius_m`` (N,)
    area-equivalent radius, ``valid`` (N,) bool (a complete cross-section of the vessel)."""

    p_B: np.ndarray
    s_m: np.ndarray
    radius_m: np.ndarray
    valid: np.ndarray


def ExtractCenterline(mesh: LumenMesh, seed_B: np.ndarray, *, spacing_m: float, smoothing_m: float,
                      iterations: int, ball_m: float) -> Centerline:
    """Centerline of the lumen from ordered seed points (N, 3) (e.g. per-frame mask centroids).

    Each round moves every sample onto the centroid of its cross-section, then smooths and
    resamples; the radius is taken from the last round's cuts.
    """
    cutter = CrossSectioner(mesh)
    p = ResampleCurve(seed_B, spacing_m, smoothing_m)
    for _ in range(max(0, iterations)):
        t = Tangents(p)
        moved = p.copy()
        for i in range(len(p)):
            area, centroid, valid = cutter.Cut(p[i], t[i], ball_m)
            if valid:
                moved[i] = centroid
        p = ResampleCurve(moved, spacing_m, smoothing_m)
    t = Tangents(p)
    area = np.zeros(len(p))
    valid = np.zeros(len(p), bool)
    for i in range(len(p)):
        area[i], _, valid[i] = cutter.Cut(p[i], t[i], ball_m)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    return Centerline(p_B=p, s_m=s, radius_m=np.sqrt(area / np.pi), valid=valid)


@dataclasses.dataclass
class Subsegments:
    """Equal sub-segments of the measurable stretch: ``s_lo_m``/``s_hi_m`` (K,) arc-length ranges,
    ``p_B`` (K, 3) centres, ``radius_m`` (K,) mean radius, ``radius_sd_m`` (K,) its spread."""

    s_lo_m: np.ndarray
    s_hi_m: np.ndarray
    p_B: np.ndarray
    radius_m: np.ndarray
    radius_sd_m: np.ndarray


def MeasurableStretch(centerline: Centerline, end_trim_m: float) -> tuple[float, float]:
    """Arc-length range [s0, s1] from the first to the last valid sample, trimmed at both ends."""
    s = centerline.s_m[centerline.valid]
    if len(s) < 2:
        raise DrakeUsError("no vessel found: the lumen has no complete cross-section (masks that do "
                           "not form a tube, or frames farther apart than gap_fill_max_m).")
    return float(s[0] + end_trim_m), float(s[-1] - end_trim_m)


def SplitSubsegments(centerline: Centerline, length_m: float, end_trim_m: float) -> Subsegments:
    """Splits the measurable stretch into as many ``length_m`` pieces as fit, centred in it.

    Raises DrakeUsError when not even one fits.
    """
    s0, s1 = MeasurableStretch(centerline, end_trim_m)
    count = int(np.floor((s1 - s0) / length_m + 1e-9))
    if count < 1:
        raise DrakeUsError(f"the reconstructed vessel is only {max(0.0, s1 - s0) * 1e3:.1f} mm long, "
                           f"shorter than one {length_m * 1e3:g} mm sub-segment.")
    start = s0 + 0.5 * ((s1 - s0) - count * length_m)
    lo = start + length_m * np.arange(count)
    hi = lo + length_m
    p = np.stack([np.interp(0.5 * (lo + hi), centerline.s_m, centerline.p_B[:, a]) for a in range(3)], axis=1)
    radius, sd = np.zeros(count), np.zeros(count)
    for k in range(count):
        inside = (centerline.s_m >= lo[k]) & (centerline.s_m < hi[k]) & centerline.valid
        r = centerline.radius_m[inside]
        radius[k] = r.mean() if len(r) else np.nan
        sd[k] = r.std() if len(r) else np.nan
    return Subsegments(s_lo_m=lo, s_hi_m=hi, p_B=p, radius_m=radius, radius_sd_m=sd)
