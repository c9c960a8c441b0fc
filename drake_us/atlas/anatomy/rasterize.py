"""Rasterising the arm model into an MRI-like uint8 label volume (isotropic voxels, frame A).

Fast and memory-lean because the axis curve lies in the table plane: tube coordinates (sigma, u)
depend on (x, y) only, so each tissue of an elliptic or circular cross-section is one z interval
per (x, y) column. Columns are processed in slabs of x; only columns inside the limb are touched.
Vessel lumens are decided by the exact 3D distance to densely sampled analytic centrelines (a
KD-tree query on candidate voxels), so the rasterised lumen reproduces the analytic radius.

One set of labelling rules serves the volume (``RasterizeArm``, per voxel centre) and point
queries (``LabelPoints``, e.g. per ultrasound frame): the tissue ellipses and their paint order
(``_TissueEllipses``), the vessel paint order and the vessel candidate margins
(``_VesselMargins``; candidates only decide which points get the exact distance test, the
label is ``distance < radius`` in both). Only the model's public tissue layout is used.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from drake_us.atlas.anatomy.labels import LABELS
from drake_us.errors import DrakeUsError

# Order in which vessels are painted: later ones win where lumens touch. Arteries go over veins;
# the brachial artery goes last so that its daughters emerge from it at the bifurcation instead of
# cutting slivers off its rounded end.
_VESSEL_PAINT_ORDER = ("brachial_vein", "ulnar_vein", "radial_vein", "ulnar_artery", "radial_artery",
                       "brachial_artery")
_SLAB_COLUMNS = 60_000  # (x, y) columns per slab; bounds the temporary (columns, K) arrays
# Cross-section slack of the vessel candidate rule beyond the lumen radius, m.
_VESSEL_CANDIDATE_SLACK_M = 1.0e-3


def _TissueEllipses(model, sg, a, b):
    """The layered tissues at cross-sections sigma = sg (skin half-axes a, b), in paint order
    (later ones win): (label value, half-axis along u, half-axis along w, centre u, centre w,
    present?) arrays; a point at (u, w) is inside when |u - cu| < ea and
    |w - cw| <= eb sqrt(1 - ((u - cu) / ea)^2), with w measured from the cross-section's centre
    height b."""
    ts = model.subject.skin_thickness
    fat = model.FatThickness(sg)
    zero = np.zeros(len(sg))
    every = np.ones(len(sg), dtype=bool)
    layers = [(LABELS["skin"], a, b, zero, zero, every),
              (LABELS["fat"], a - ts, b - ts, zero, zero, every),
              (LABELS["muscle"], a - ts - fat, b - ts - fat, zero, zero, every)]
    for name, (r, cu, cw, valid) in model.BoneSections(sg, a, b).items():
        layers.append((LABELS[name], r, r, cu, cw, valid))
    return layers


def _VesselMargins(radius: float, slack: float = 0.0) -> tuple[float, float]:
    """(sigma margin, cross-section margin), m, of a vessel's candidates: points within the
    sigma margin of the vessel's sigma range and within the cross-section margin of its centre
    (in u and in w) get the exact distance test. ``slack``: the voxel size for the rasteriser,
    whose candidate rows are whole voxels around the rounded centre height."""
    return (max(2.0 * radius, radius + _VESSEL_CANDIDATE_SLACK_M) + slack,
            radius + _VESSEL_CANDIDATE_SLACK_M + slack)


def _Bounds(model, vs: float):
    V, _ = model.SkinMesh(step_m=4e-3, num_theta=96)
    lo = np.floor(V.min(axis=0) / vs) - 3
    hi = np.ceil(V.max(axis=0) / vs) + 3
    return lo.astype(int), hi.astype(int)


def RasterizeArm(model, voxel_size_m: float = 0.5e-3):
    """Label volume (I, J, K) uint8 and affine (4, 4) mapping voxel indices to mm in A.

    Args:
        model: an ArmModel.
        voxel_size_m: isotropic voxel edge, metres (0.1-5 mm).
    """
    vs = float(voxel_size_m)
    if not (math.isfinite(vs) and 1e-4 <= vs <= 5e-3):
        raise DrakeUsError(f"The voxel size must be 0.1-5 mm, got {voxel_size_m} m.")
    lo, hi = _Bounds(model, vs)
    shape = tuple(int(n) for n in (hi - lo + 1))
    labels = np.zeros(shape, dtype=np.uint8)
    x_axis = (lo[0] + np.arange(shape[0])) * vs
    y_axis = (lo[1] + np.arange(shape[1])) * vs
    z_axis = (lo[2] + np.arange(shape[2])) * vs
    vessel_trees = VesselTrees(model, min(0.1e-3, 0.25 * vs))

    rows_per_slab = max(1, _SLAB_COLUMNS // shape[1])
    K = shape[2]
    for i0 in range(0, shape[0], rows_per_slab):
        i1 = min(shape[0], i0 + rows_per_slab)
        X, Y = np.meshgrid(x_axis[i0:i1], y_axis, indexing="ij")
        sigma, u = model.TubeFromXY(X.ravel(), Y.ravel())
        a, b = model.CrossSection(sigma)
        inside = (sigma >= model.sigma_min) & (sigma <= model.sigma_max) & (np.abs(u) < a)
        cols = np.flatnonzero(inside)
        if cols.size == 0:
            continue
        sg, uu, a, b = sigma[cols], u[cols], a[cols], b[cols]
        out = np.zeros((cols.size, K), dtype=np.uint8)

        def PaintInterval(value, z_lo, z_hi, valid):
            k_lo = np.ceil((z_lo - z_axis[0]) / vs - 1e-9)
            k_hi = np.floor((z_hi - z_axis[0]) / vs + 1e-9)
            k = np.arange(K)[None, :]
            m = valid[:, None] & (k >= k_lo[:, None]) & (k <= k_hi[:, None])
            out[m] = value

        def PaintEllipse(value, ea, eb, cu, cw, valid):
            q = np.clip(1.0 - ((uu - cu) / ea) ** 2, 0.0, None)
            valid = valid & (np.abs(uu - cu) < ea)
            half = eb * np.sqrt(q)
            PaintInterval(value, b + cw - half, b + cw + half, valid)

        for layer in _TissueEllipses(model, sg, a, b):
            PaintEllipse(*layer)

        # Vessels: candidate voxels from tube coordinates, decided by exact 3D distance.
        for name, (tree, radius, sigma_lo, sigma_hi) in vessel_trees.items():
            sigma_margin, margin = _VesselMargins(radius, vs)
            near = (sg >= sigma_lo - sigma_margin) & (sg <= sigma_hi + sigma_margin)
            if not np.any(near):
                continue
            cu, cw = model.VesselCentreUW(name, sg[near])
            near_idx = np.flatnonzero(near)
            close = np.abs(uu[near] - cu) < margin
            near_idx, cw = near_idx[close], cw[close]
            if near_idx.size == 0:
                continue
            kc = np.round((b[near_idx] + cw - z_axis[0]) / vs).astype(int)
            half = int(math.ceil(margin / vs))
            dk = np.arange(-half, half + 1)
            kk = kc[:, None] + dk[None, :]
            ok = (kk >= 0) & (kk < K)
            rows = np.broadcast_to(near_idx[:, None], kk.shape)[ok]
            kk = kk[ok]
            col_global = cols[rows]
            px = X.ravel()[col_global]
            py = Y.ravel()[col_global]
            pts = np.column_stack([px, py, z_axis[kk]])
            dist, _ = tree.query(pts, distance_upper_bound=radius + vs)
            lumen = dist < radius
            out[rows[lumen], kk[lumen]] = LABELS[name]

        flat = labels[i0:i1].reshape(-1, K)
        flat[cols] = out
    affine_mm = np.eye(4)
    affine_mm[:3, :3] *= vs * 1e3
    affine_mm[:3, 3] = lo * vs * 1e3
    return labels, affine_mm


def VesselTrees(model, step_m: float = 0.1e-3) -> dict:
    """name -> (KD-tree of centreline samples, lumen radius m, sigma_lo, sigma_hi), in paint
    order."""
    trees = {}
    for name in _VESSEL_PAINT_ORDER:
        p, r = model.VesselSamples(name, step_m)
        sigma_lo, sigma_hi, _ = model.VesselExtent(name)
        trees[name] = (cKDTree(p), float(r[0]), sigma_lo, sigma_hi)
    return trees


def LabelPoints(model, p_A: np.ndarray, trees: dict) -> np.ndarray:
    """Labels (N,) uint8 of points p_A (N, 3) in A, metres, by the same rules as RasterizeArm."""
    p_A = np.asarray(p_A, dtype=float)
    if p_A.ndim != 2 or p_A.shape[1] != 3:
        raise DrakeUsError(f"Label queries need points of shape (N, 3), got {p_A.shape}.")
    if not np.all(np.isfinite(p_A)):
        raise DrakeUsError("Label queries need finite points (got NaN or infinity).")
    out = np.zeros(len(p_A), dtype=np.uint8)
    sigma, u = model.TubeFromXY(p_A[:, 0], p_A[:, 1])
    a, b = model.CrossSection(sigma)
    inside = (sigma >= model.sigma_min) & (sigma <= model.sigma_max) & (np.abs(u) < a)
    idx = np.flatnonzero(inside)
    if idx.size == 0:
        return out
    sg, uu, a, b = sigma[idx], u[idx], a[idx], b[idx]
    w = p_A[idx, 2] - b
    sub = np.zeros(idx.size, dtype=np.uint8)

    def Paint(value, ea, eb, cu, cw, valid):
        m = valid & (np.abs(uu - cu) < ea)
        half = eb * np.sqrt(np.clip(1.0 - ((uu - cu) / ea) ** 2, 0.0, None))
        m &= np.abs(w - cw) <= half
        sub[m] = value

    for layer in _TissueEllipses(model, sg, a, b):
        Paint(*layer)
    for name, (tree, radius, sigma_lo, sigma_hi) in trees.items():
        sigma_margin, margin = _VesselMargins(radius)
        near = (sg >= sigma_lo - sigma_margin) & (sg <= sigma_hi + sigma_margin)
        if not np.any(near):
            continue
        j = np.flatnonzero(near)
        # Only points near the vessel's centre in the cross-section go to the exact 3D distance
        # query (the rasteriser's candidate rule): the query is what costs per ultrasound frame.
        # The centre is a smooth function of sigma, tabulated every 0.1 mm for large batches: its
        # error (nanometres) is nothing against the 1 mm candidate margin, so labels are unchanged.
        sj = sg[j]
        lo, hi = float(sj.min()), float(sj.max())
        n_tab = int((hi - lo) / 1.0e-4) + 2
        if n_tab < j.size // 4:
            s_tab = np.linspace(lo, hi, n_tab)
            cu_t, cw_t = model.VesselCentreUW(name, s_tab)
            cu, cw = np.interp(sj, s_tab, cu_t), np.interp(sj, s_tab, cw_t)
        else:
            cu, cw = model.VesselCentreUW(name, sj)
        j = j[(np.abs(uu[j] - cu) < margin) & (np.abs(w[j] - cw) < margin)]
        if j.size == 0:
            continue
        dist, _ = tree.query(p_A[idx[j]], distance_upper_bound=radius + 1e-6)
        sub[j[dist < radius]] = LABELS[name]
    out[idx] = sub
    return out
