"""Vessel centerlines with the lumen's area-equivalent radius at every point, to sub-voxel accuracy.

What VMTK computes from the Voronoi diagram of a lumen surface, done here on a label mask:

1. keep the largest 26-connected component of the lumen mask;
2. find its two ends (farthest apart along the lumen) and the minimal path between them that
   stays on the medial axis (cost length / EDT^2 on the voxel graph), smooth it and resample it
   at a fixed arc-length spacing;
3. at every point cast rays in the plane normal to the path to the lumen boundary (the boundary
   of the nearest-voxel lumen, located to ~1/500 voxel by bisection), and fit the ray lengths
   r(theta) by Fourier modes 0..2; then smooth the fit along the vessel;
4. move each point onto its section's centre (mode 1 is the offset), re-smooth the path, repeat;
5. drop the points at either end whose inscribed sphere (a0 - |mode 2|) would reach through the
   vessel's end cap;
6. radius = the area-equivalent radius sqrt(area / pi) of the lumen section normal to the path,
   which is what an ultrasound reconstruction measures (``AreaEquivalentRadii``): a section shape
   (centre, radius, mode 2, centre drift along the vessel) is fitted to the labels of the voxels
   near the lumen boundary in a window along the vessel, each label being the test "voxel centre
   inside the lumen", then the radii are smoothed along the vessel weighted by how well the
   voxels determine each one.

Why not the ray fit's own size: the boundary of the nearest-voxel lumen is a staircase, and on
0.5 mm voxels its section area follows the sub-voxel position of the vessel on the grid: the
area-equivalent radius of a 1 mm lumen measured that way wanders by +-0.1 mm along the vessel
(0.97-1.04 mm over 5 mm stretches), and the inscribed circle a0 - |mode 2| is lower still, as the
grid adds a spurious mode 2 (0.90-1.03 mm where the lumen is a 1.00 mm tube; issue 13). The
voxel-label fit is not tied to the staircase: it places the boundary between the inside and the
outside voxel centres, which lie at many sub-voxel offsets along an oblique vessel.

Why not the distance to a marching-cubes surface: on 0.5 mm voxels the maximal inscribed sphere
of the faceted marching-cubes surface of a 1.2 mm tube is 0.15-0.2 mm too small (the sphere
stops at the deepest facet; Gaussian blur or Taubin smoothing before marching cubes leave
0.05-0.1 mm of that or inflate the tube).

All geometry here is in the scaled index frame V (millimetres, ``VoxelGrid`` maps it to the world).
"""

from __future__ import annotations

import logging

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from drake_us.atlas.pipeline.skin import BoundingBox
from drake_us.errors import DrakeUsError

_log = logging.getLogger(__name__)


def LargestComponent(mask: np.ndarray) -> np.ndarray:
    """The largest 26-connected component of a boolean (I, J, K) mask (same shape)."""
    lab, n = ndimage.label(mask, structure=np.ones((3, 3, 3), dtype=bool))
    if n <= 1:
        return lab > 0
    sizes = np.bincount(lab.ravel())
    sizes[0] = 0
    keep = int(np.argmax(sizes))
    _log.info("lumen mask has %d components; keeping the largest (%d of %d voxels)", n,
                  sizes[keep], int(sizes.sum()))
    return lab == keep


def _VoxelGraph(mask: np.ndarray):
    """26-neighbour graph of the True voxels: (ijk (N, 3), rows, cols, edge lengths in voxels),
    each undirected edge once."""
    ijk = np.argwhere(mask)
    index = -np.ones(mask.shape, dtype=np.int64)
    index[tuple(ijk.T)] = np.arange(len(ijk))
    padded = np.pad(index, 1, constant_values=-1)
    rows, cols, w = [], [], []
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            for dk in (-1, 0, 1):
                if (di, dj, dk) <= (0, 0, 0):
                    continue  # each undirected edge once
                nb = padded[tuple((ijk + 1 + (di, dj, dk)).T)]
                ok = nb >= 0
                rows.append(np.flatnonzero(ok))
                cols.append(nb[ok])
                w.append(np.full(ok.sum(), np.sqrt(di * di + dj * dj + dk * dk)))
    return ijk, np.concatenate(rows), np.concatenate(cols), np.concatenate(w)


def _CentralPath(mask: np.ndarray) -> np.ndarray:
    """(P, 3) voxel indices of a central path from one end of the lumen to the other.

    The ends are the two voxels farthest apart along the lumen (geodesic distance, found by two
    Dijkstra sweeps); the path between them minimises the sum of length / EDT^2, which keeps it
    on the medial axis (the minimal-path idea behind VMTK's centerlines). Unlike a thinning
    skeleton it has no spurs and does not collapse on short, wide or flat-ended lumens.
    """
    ijk, rows, cols, w = _VoxelGraph(mask)
    n = len(ijk)
    if n < 2 or len(rows) == 0:
        raise DrakeUsError("the vessel lumen is too small to have a centerline (under 2 voxels).")

    def Graph(weights):
        return coo_matrix((np.r_[weights, weights], (np.r_[rows, cols], np.r_[cols, rows])),
                          shape=(n, n)).tocsr()

    geo = Graph(w)
    d0 = dijkstra(geo, indices=0)
    a = int(np.argmax(np.where(np.isfinite(d0), d0, -1)))
    da = dijkstra(geo, indices=a)
    b = int(np.argmax(np.where(np.isfinite(da), da, -1)))
    edt = ndimage.distance_transform_edt(mask)[tuple(ijk.T)]
    cost = w * 0.5 * (1.0 / edt[rows] ** 2 + 1.0 / edt[cols] ** 2)
    _, pred = dijkstra(Graph(cost), indices=a, return_predecessors=True)
    path = [b]
    while path[-1] != a:
        path.append(int(pred[path[-1]]))
    path = np.array(path[::-1])
    # The ends sit on the rims of the end caps; the path bends from there to the axis within
    # about a radius: cut that off (1.5 median radii from each end).
    p = ijk[path].astype(float)
    reach = 1.5 * np.median(edt[path])
    keep = ((np.linalg.norm(p - p[0], axis=1) > reach)
            & (np.linalg.norm(p - p[-1], axis=1) > reach))
    if keep.sum() < 2:
        raise DrakeUsError("the vessel lumen is too short for its width to have a centerline.")
    first, last = np.flatnonzero(keep)[[0, -1]]
    return p[first:last + 1]


def _ResampleSmooth(p: np.ndarray, spacing_mm: float, smooth_mm: float) -> np.ndarray:
    """Smooths a polyline (P, 3) with a Gaussian along arc length and resamples it uniformly."""
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.r_[0.0, np.cumsum(seg)]
    length = s[-1]
    if length < 2 * spacing_mm:
        raise DrakeUsError(f"the vessel centerline is only {length:.2f} mm long.")
    fine_step = min(0.1, spacing_mm / 4)
    s_fine = np.linspace(0.0, length, int(np.ceil(length / fine_step)) + 1)
    q = np.stack([np.interp(s_fine, s, p[:, i]) for i in range(3)], axis=1)
    qq = _SmoothAlong(q, smooth_mm / (s_fine[1] - s_fine[0]), odd=True)
    seg = np.linalg.norm(np.diff(qq, axis=0), axis=1)
    s2 = np.r_[0.0, np.cumsum(seg)]
    n = int(np.floor(s2[-1] / spacing_mm)) + 1
    s_out = np.linspace(0.0, (n - 1) * spacing_mm, n) + 0.5 * (s2[-1] - (n - 1) * spacing_mm)
    return np.stack([np.interp(s_out, s2, qq[:, i]) for i in range(3)], axis=1)


def _Tangents(p: np.ndarray) -> np.ndarray:
    t = np.gradient(p, axis=0)
    return t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)


def _NormalPlaneBasis(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two (N, 3) unit vectors spanning the plane normal to each unit tangent t."""
    helper = np.where(np.abs(t[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    a = np.cross(t, helper)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(t, a)
    return a, b


class _LumenSampler:
    """Nearest-voxel lookups of a boolean mask at points of the scaled index frame V (mm)."""

    def __init__(self, mask: np.ndarray, h_mm: float):
        self._mask = mask
        self.h_mm = h_mm
        self._shape = np.array(mask.shape)

    def Inside(self, q: np.ndarray) -> np.ndarray:
        ijk = np.rint(q / self.h_mm).astype(np.int64)
        ok = np.all((ijk >= 0) & (ijk < self._shape), axis=-1)
        out = np.zeros(q.shape[:-1], dtype=bool)
        ii = ijk[ok]
        out[ok] = self._mask[ii[..., 0], ii[..., 1], ii[..., 2]]
        return out

    def RayExits(self, p: np.ndarray, d: np.ndarray, t_max_mm: float) -> np.ndarray:
        """Distance (mm) from each centre p (N, 3) along unit directions d (N, K, 3) to the first
        point outside the lumen; coarse march at h/4, then bisection to ~h/500."""
        step = self.h_mm / 4.0
        ts = np.arange(step, t_max_mm + step, step)
        q = p[:, None, None, :] + ts[None, None, :, None] * d[:, :, None, :]
        inside = self.Inside(q)  # (N, K, S)
        outside = ~inside
        first = np.where(outside.any(axis=-1), np.argmax(outside, axis=-1), len(ts) - 1)
        hi = ts[first]
        lo = hi - step
        for _ in range(7):
            mid = 0.5 * (lo + hi)
            ins = self.Inside(p[:, None, :] + mid[..., None] * d)
            lo = np.where(ins, mid, lo)
            hi = np.where(ins, hi, mid)
        return 0.5 * (lo + hi)


def _FitSections(p, t, sampler: _LumenSampler, t_max_mm: float, num_rays: int):
    """Ray radii r(theta) of each normal section, least-squares fitted by Fourier modes 0..2.

    Returns (coeffs (N, 5): a0, a1, b1, a2, b2 in mm, basis vectors a, b (N, 3) each, rms
    residual (N,) mm). Rays whose radius is far from the section's median (a side branch or a
    touching structure seen through the section) are dropped from the fit.
    """
    a, b = _NormalPlaneBasis(t)
    th = np.linspace(0.0, 2 * np.pi, num_rays, endpoint=False)
    d = np.cos(th)[None, :, None] * a[:, None, :] + np.sin(th)[None, :, None] * b[:, None, :]
    r = np.concatenate([sampler.RayExits(p[i:i + 128], d[i:i + 128], t_max_mm)
                        for i in range(0, len(p), 128)])
    B = np.stack([np.ones_like(th), np.cos(th), np.sin(th), np.cos(2 * th), np.sin(2 * th)], 1)
    med = np.median(r, axis=1, keepdims=True)
    w = (np.abs(r - med) < np.maximum(0.5 * med, 2 * sampler.h_mm)).astype(float)
    # Weighted normal equations, one 5 x 5 system per section.
    M = np.einsum("nk,ki,kj->nij", w, B, B) + 1e-9 * np.eye(5)
    coeffs = np.linalg.solve(M, np.einsum("nk,ki,nk->ni", w, B, r)[..., None])[..., 0]
    res = (r - coeffs @ B.T) * w
    rms = np.sqrt(np.sum(res ** 2, axis=1) / np.maximum(w.sum(axis=1), 1.0))
    return coeffs, a, b, rms


def _SmoothAlong(x: np.ndarray, sigma_pts: float, *, odd: bool = False) -> np.ndarray:
    """Gaussian smoothing of (N, D) samples along N. ``odd``: pad by point reflection about the
    end samples (keeps straight polylines straight and their ends in place)."""
    if sigma_pts <= 0 or len(x) < 3:
        return x
    if not odd:
        return ndimage.gaussian_filter1d(x, sigma_pts, axis=0, mode="nearest")
    npad = min(int(np.ceil(4 * sigma_pts)), len(x) - 1)
    xx = np.concatenate([2 * x[0] - x[1:npad + 1][::-1], x, 2 * x[-1] - x[-npad - 1:-1][::-1]])
    return ndimage.gaussian_filter1d(xx, sigma_pts, axis=0, mode="nearest")[npad:npad + len(x)]


def _TransportedFrames(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two (N, 3) unit vectors spanning the plane normal to each unit tangent t (N, 3), carried
    along by parallel transport, so that angles in the section mean the same all along."""
    a, _ = _NormalPlaneBasis(t[:1])
    a = np.repeat(a, len(t), axis=0)
    for i in range(1, len(t)):
        v = a[i - 1] - np.dot(a[i - 1], t[i]) * t[i]
        a[i] = v / np.linalg.norm(v)
    return a, np.cross(t, a)


# Section model of the voxel-label fit: r(theta) = R + c2 cos(2 theta) + s2 sin(2 theta) around a
# centre (cu + du s, cv + dv s) that may drift linearly along the window (s: arc length from the
# window's centre). Parameters x = (R, cu, cv, du, dv, c2, s2), mm.
def _SectionResidual(x, u, v, s):
    du = u - x[1] - x[3] * s
    dv = v - x[2] - x[4] * s
    rho = np.maximum(np.hypot(du, dv), 1e-9)
    th = np.arctan2(dv, du)
    f = x[0] + x[5] * np.cos(2 * th) + x[6] * np.sin(2 * th) - rho  # > 0 inside
    J = np.stack([np.ones_like(f), du / rho, dv / rho, du / rho * s, dv / rho * s,
                  np.cos(2 * th), np.sin(2 * th)], axis=1)
    return f, J


def _FitSectionToLabels(u, v, s, y, r0: float, tau: float, iterations: int = 30):
    """Soft maximum-margin fit of the section model to voxel labels y (+1 inside, -1 outside) at
    section coordinates (u, v) and arc-length offsets s (mm): minimises sum softplus(-y f / tau)
    by damped Newton steps. Returns (parameters (7,), variance of R (mm^2) from the curvature of
    the loss: large where the voxels leave the boundary free, as on a grid-aligned vessel)."""
    from scipy.special import expit

    x = np.array([r0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])

    def Loss(x):
        return float(np.sum(np.logaddexp(0.0, -y * _SectionResidual(x, u, v, s)[0] / tau)))

    loss, lam = Loss(x), 1e-3
    for _ in range(iterations):
        f, J = _SectionResidual(x, u, v, s)
        q = expit(-y * f / tau)
        g = -(y * q) @ J / tau
        H = (J * (q * (1 - q))[:, None]).T @ J / tau ** 2
        for _ in range(12):
            step = np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-6), -g)
            trial = Loss(x + step)
            if trial < loss:
                x, loss, lam = x + step, trial, lam * 0.3
                break
            lam *= 10.0
        else:
            break
        if np.abs(step).max() < 1e-5:
            break
    f, J = _SectionResidual(x, u, v, s)
    q = expit(-y * f / tau)
    H = (J * (q * (1 - q))[:, None]).T @ J / tau ** 2
    var = float(np.linalg.inv(H + 1e-6 * np.eye(7))[0, 0])
    return x, var


def _RandomWalkSmooth(r: np.ndarray, var: np.ndarray, scale_pts: float) -> np.ndarray:
    """argmin_x sum (x - r)^2 / var + sum (x[i+1] - x[i])^2 / q, q = median(var) / scale_pts^2:
    a smoothing of scale ``scale_pts`` samples where the samples are typically determined, and
    longer where they are poorly determined, which then borrow from their neighbours."""
    from scipy.linalg import solve_banded

    n = len(r)
    w = np.where(np.isfinite(var) & (var > 0), 1.0 / np.maximum(var, 1e-300), 0.0)
    if n < 2 or not np.any(w > 0):
        return r.copy()
    q = float(np.median(var[w > 0])) / max(scale_pts, 1e-6) ** 2
    rr = np.where(w > 0, r, 0.0)
    diag = w + np.r_[0.0, np.ones(n - 1)] / q + np.r_[np.ones(n - 1), 0.0] / q
    off = -np.ones(n - 1) / q
    ab = np.zeros((3, n))
    ab[0, 1:], ab[1], ab[2, :-1] = off, diag, off
    return solve_banded((1, 1), ab, w * rr)


def AreaEquivalentRadii(mask: np.ndarray, h_mm: float, centerline_mm: np.ndarray,
                        radius_mm: np.ndarray, *, window_mm: float = 5.0, smooth_mm: float = 5.0,
                        tau_mm: float | None = None) -> np.ndarray:
    """Area-equivalent radius sqrt(area / pi) (mm) of the lumen section normal to the centerline
    at each of its points, to sub-voxel accuracy.

    ``mask`` (I, J, K bool): voxel (i, j, k) is lumen when its centre h*(i, j, k) is inside;
    ``centerline_mm`` (M, 3) ordered points in the scaled index frame V (mm), ``radius_mm`` (M,)
    rough radii (start values and the reach of the voxel search). Around each point the section
    model (a circle with a mode-2 ellipticity, its centre drifting linearly) is fitted to the
    labels of the voxels within two voxels of the lumen boundary whose projection on the
    centerline falls within ``window_mm`` along it (a soft maximum margin of width ``tau_mm``,
    default h/25); the radii are then smoothed along the vessel on the scale ``smooth_mm``,
    weighted by how well the voxels fix each one. On a 1.0-1.3 mm tube rasterised at 0.5 mm the
    result is within 0.02 mm of the tube's radius where the vessel is oblique to the grid; along a
    grid axis the labels leave the radius free by up to half a voxel, and those points borrow
    from the oblique parts.
    """
    p = np.asarray(centerline_mm, dtype=float)[:, :3]
    r0 = np.asarray(radius_mm, dtype=float)
    tau = h_mm / 25.0 if tau_mm is None else float(tau_mm)
    if len(p) < 2:
        return r0.copy()
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.r_[0.0, np.cumsum(seg)]
    step = min(0.1, h_mm / 5.0)
    sf = np.linspace(0.0, s[-1], max(2, int(np.ceil(s[-1] / step)) + 1))
    pf = np.stack([np.interp(sf, s, p[:, i]) for i in range(3)], axis=1)
    tf = _Tangents(pf)
    af, bf = _TransportedFrames(tf)
    rf = np.interp(sf, s, r0)
    # Voxels within two voxels of the boundary, inside or out, in the box around the centerline.
    reach = float(np.max(r0)) + 3.0 * h_mm
    lo = np.maximum(np.floor((p.min(axis=0) - reach) / h_mm).astype(int) - 2, 0)
    hi = np.minimum(np.ceil((p.max(axis=0) + reach) / h_mm).astype(int) + 3, mask.shape)
    box = mask[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
    shell = (ndimage.binary_dilation(box, iterations=2) & ~ndimage.binary_erosion(
        box, iterations=2, border_value=1))
    ijk = np.argwhere(shell)
    q = (ijk + lo) * h_mm
    dist, j = cKDTree(pf).query(q, distance_upper_bound=reach)
    ok = np.isfinite(dist)
    ijk, q, j = ijk[ok], q[ok], j[ok]
    rel = q - pf[j]
    along = sf[j] + np.einsum("ij,ij->i", rel, tf[j])
    u = np.einsum("ij,ij->i", rel, af[j])
    v = np.einsum("ij,ij->i", rel, bf[j])
    # Only the vessel's own wall (not a far loop of the shell), and nothing past its ends.
    ok = (np.hypot(u, v) < 2.0 * rf[j] + 2.0 * h_mm) & (along >= 0.0) & (along <= s[-1])
    y = np.where(box[tuple(ijk[ok].T)], 1.0, -1.0)
    along, u, v = along[ok], u[ok], v[ok]
    order = np.argsort(along)
    along, u, v, y = along[order], u[order], v[order], y[order]
    r_eq = r0.copy()
    var = np.full(len(p), np.inf)
    for m in range(len(p)):
        i0, i1 = np.searchsorted(along, [s[m] - 0.5 * window_mm, s[m] + 0.5 * window_mm])
        if i1 - i0 < 12 or np.all(y[i0:i1] > 0) or np.all(y[i0:i1] < 0):
            continue
        x, var[m] = _FitSectionToLabels(u[i0:i1], v[i0:i1], along[i0:i1] - s[m], y[i0:i1],
                                        r0[m], tau)
        # Area of r(theta) = R + c2 cos 2theta + s2 sin 2theta is pi (R^2 + (c2^2 + s2^2) / 2).
        r_eq[m] = np.sqrt(x[0] ** 2 + 0.5 * (x[5] ** 2 + x[6] ** 2))
    spacing = s[-1] / (len(p) - 1)
    return _RandomWalkSmooth(r_eq, var, smooth_mm / max(spacing, 1e-9))


def ExtractCenterline(mask: np.ndarray, h_mm: float, *, spacing_mm: float = 1.0,
                      smooth_mm: float = 1.5, ellipse_smooth_mm: float = 6.0, num_rays: int = 72,
                      iterations: int = 4, radius_window_mm: float = 5.0,
                      radius_smooth_mm: float = 5.0, name: str = "vessel") -> np.ndarray:
    """Centerline of the lumen ``mask`` (I, J, K bool, isotropic voxels of ``h_mm``).

    Returns (M, 4): x, y, z in the scaled index frame V (mm; voxel (i,j,k) sits at h*(i,j,k))
    and the area-equivalent radius (mm) of the lumen section normal to it (``AreaEquivalentRadii``
    with ``radius_window_mm``, ``radius_smooth_mm``), one point every ``spacing_mm`` of arc
    length, ordered from one end of the vessel to the other (the caller orients it).
    ``smooth_mm`` is the Gaussian scale of the surface and path smoothing along the vessel,
    ``ellipse_smooth_mm`` that of the section's ellipticity (mode 2) in the end-cap test;
    ``num_rays`` rays per section; ``iterations`` re-centring passes. ``name`` is for messages.
    Raises DrakeUsError for an empty lumen or one too short for its width.
    """
    if not mask.any():
        raise DrakeUsError(f"the {name} label has no voxels.")
    lo, hi = BoundingBox(mask, pad=3)
    crop = LargestComponent(mask[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]])
    offset = lo * h_mm
    sampler = _LumenSampler(crop, h_mm)

    path = _CentralPath(crop) * h_mm
    p = _ResampleSmooth(path, spacing_mm, smooth_mm)
    # Search rays out to a few times the largest inscribed ball of the voxel mask.
    edt_max = float(ndimage.distance_transform_edt(crop).max()) * h_mm
    t_max = 3.0 * edt_max + 2.0 * h_mm
    sigma_pts = smooth_mm / spacing_mm
    for _ in range(iterations):
        t = _Tangents(p)
        coeffs, a, b, _ = _FitSections(p, t, sampler, t_max, num_rays)
        # Mode 1 of r(theta) is the offset of the section's centre from p: move onto it.
        shift = coeffs[:, 1:2] * a + coeffs[:, 2:3] * b
        p = _SmoothAlong(p + shift, sigma_pts, odd=True)
    t = _Tangents(p)
    coeffs, a, b, rms = _FitSections(p, t, sampler, t_max, num_rays)
    c = _SmoothAlong(coeffs, sigma_pts)
    # The voxel grid adds a spurious mode 2 (a digitised circle is not round) that changes
    # every voxel or so along the vessel, while a real lumen's ellipticity changes over
    # centimetres: average mode 2 over a longer scale before it lowers the radius.
    c[:, 3:] = _SmoothAlong(coeffs[:, 3:], ellipse_smooth_mm / spacing_mm)
    # The largest circle inside r(theta) = a0 + c2 cos(2 theta - phi), centred on the axis (the
    # sphere inscribed in a slowly varying tube is its section's inscribed circle): only for
    # telling which end points' spheres reach through an end cap.
    radius = c[:, 0] - np.hypot(c[:, 3], c[:, 4])
    _log.debug("%s: mean section radius %.4f mm, ellipticity %.4f mm, ray rms residual %.4f mm",
               name, c[:, 0].mean(), np.hypot(c[:, 3], c[:, 4]).mean(), rms.mean())

    # Drop the points near the vessel's ends, whose sphere would reach through the end cap.
    ahead = sampler.Inside(p + radius[:, None] * t) & sampler.Inside(p - radius[:, None] * t)
    ok = ahead & sampler.Inside(p) & (radius > 0)
    if not ok.any():
        raise DrakeUsError(f"the {name} lumen is too short for a centerline.")
    first, last = np.flatnonzero(ok)[[0, -1]]
    keep = slice(first, last + 1)
    if last - first + 1 < 2:
        raise DrakeUsError(f"the {name} centerline has fewer than 2 points.")
    r_eq = AreaEquivalentRadii(crop, h_mm, p[keep], c[keep, 0], window_mm=radius_window_mm,
                               smooth_mm=radius_smooth_mm)
    _log.debug("%s: area-equivalent radius %.4f mm (%.4f-%.4f), inscribed %.4f mm", name,
               r_eq.mean(), r_eq.min(), r_eq.max(), radius[keep].mean())
    return np.column_stack([p[keep] + offset, r_eq])


def MeasureCrossSectionRadii(mask: np.ndarray, h_mm: float, centerline_mm: np.ndarray, *,
                             half_width_mm: float | None = None, step_mm: float = 0.04) -> np.ndarray:
    """Area-equivalent lumen radius (mm) of the cross-section at every centerline point.

    ``mask`` (I, J, K bool) is sampled by nearest voxel on a fine grid (``step_mm``) in the plane
    normal to the centerline (tangent from neighbouring points); the area of the lumen region
    connected to the centre point gives r = sqrt(area / pi). ``centerline_mm``: (M, >=3) positions
    in the scaled index frame V (mm), optionally radii (mm) in column 3, which size the sampled
    square (default half width max(4 mm, 2.5 r_max + 2 h)). Returns (M,) radii (mm), NaN where
    the centre is outside the lumen.
    """
    p = np.asarray(centerline_mm, dtype=float)[:, :3]
    t = _Tangents(p)
    a, b = _NormalPlaneBasis(t)
    if half_width_mm is None:
        r_max = float(np.max(centerline_mm[:, 3])) if np.shape(centerline_mm)[1] > 3 else 2.0
        half_width_mm = max(4.0, 2.5 * r_max + 2.0 * h_mm)
    g = np.arange(-half_width_mm, half_width_mm + step_mm / 2, step_mm)
    uu, vv = np.meshgrid(g, g, indexing="ij")
    centre = (len(g) // 2, len(g) // 2)
    out = np.full(len(p), np.nan)
    for m in range(len(p)):
        q = p[m] + uu[..., None] * a[m] + vv[..., None] * b[m]
        ijk = np.rint(q / h_mm).astype(np.int64)
        inside = np.all((ijk >= 0) & (ijk < np.array(mask.shape)), axis=-1)
        vals = np.zeros(uu.shape, dtype=bool)
        ii = ijk[inside]
        vals[inside] = mask[ii[:, 0], ii[:, 1], ii[:, 2]]
        if not vals[centre]:
            continue
        lab, _ = ndimage.label(vals)
        area = np.count_nonzero(lab == lab[centre]) * step_mm ** 2
        out[m] = np.sqrt(area / np.pi)
    return out
