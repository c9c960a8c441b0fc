"""The atlas skin: a dense point cloud with outward normals from a body mask.

The paper's MeshLab recipe, done with scikit-image, Open3D and numpy:

1. marching cubes (scikit-image) of the body mask (union of all non-background labels) at 0.5;
2. Laplacian smoothing of the mesh: Taubin's lambda/mu variant (Open3D), which removes the
   voxel staircase without shrinking the surface the way plain Laplacian smoothing does;
3. least-squares upsampling: dense uniform sampling of the smoothed mesh, thinned on a grid of
   ``spacing_mm`` (one point per cell, so the cloud is about ``spacing_mm`` apart without holes),
   then a moving-least-squares (MLS) projection of every point onto the quadric fitted to the
   nearby mesh vertices; the normal is that quadric's, oriented outwards.

All geometry is in the scaled index frame V (mm; voxel (i,j,k) sits at h*(i,j,k)).
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.spatial import cKDTree

from drake_us.errors import DrakeUsError

_log = logging.getLogger(__name__)


def SkinMeshFromMask(body: np.ndarray, h_mm: float, *, smooth_iterations: int = 10):
    """Smoothed skin mesh of a boolean (I, J, K) body mask.

    Returns (vertices (V, 3) mm in V, triangles (T, 3), vertex normals (V, 3) unit, outward).
    """
    import open3d as o3d
    from skimage.measure import marching_cubes

    if not body.any():
        raise DrakeUsError("the label volume has no non-background voxels (no body to image).")
    lo, hi = BoundingBox(body, pad=1)
    crop = body[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
    # Pad so that a body touching the volume's border still gets a closed surface.
    vol = np.pad(crop, 1).astype(np.float32)
    verts, faces, normals, _ = marching_cubes(vol, level=0.5, spacing=(h_mm,) * 3,
                                              allow_degenerate=False)
    del vol
    verts += (lo - 1) * h_mm
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(verts.astype(np.float64)),
                                     o3d.utility.Vector3iVector(faces.astype(np.int32)))
    if smooth_iterations > 0:
        mesh = mesh.filter_smooth_taubin(number_of_iterations=smooth_iterations)
    mesh.compute_vertex_normals()
    v = np.asarray(mesh.vertices).copy()
    n = np.asarray(mesh.vertex_normals).copy()
    # scikit-image's gradient normals point down the mask (outwards); the smoothed mesh's
    # winding-based normals may be the other way round: agree with scikit-image.
    if np.sum(np.einsum("ij,ij->i", n, normals)) < 0:
        n = -n
    return v, faces.astype(np.int64), n


def BoundingBox(mask: np.ndarray, *, pad: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Index box (lo, hi), hi exclusive, of the True voxels of an (I, J, K) mask, padded."""
    lo, hi = [], []
    for axis in range(3):
        hit = np.flatnonzero(mask.any(axis=tuple(a for a in range(3) if a != axis)))
        lo.append(max(hit[0] - pad, 0))
        hi.append(min(hit[-1] + 1 + pad, mask.shape[axis]))
    return np.array(lo), np.array(hi)


def _GridThin(p: np.ndarray, cell: float) -> np.ndarray:
    """Indices of one point (the first) per occupied cube of edge ``cell``."""
    c = np.floor((p - p.min(axis=0)) / cell).astype(np.int64)
    dims = c.max(axis=0) + 1
    key = (c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2]
    _, first = np.unique(key, return_index=True)
    return np.sort(first)


def _SampleMesh(v, f, spacing_mm: float, seed: int) -> np.ndarray:
    """Points about ``spacing_mm`` apart covering the mesh: uniform area sampling at ~5 points
    per cell, then one point (the first) per ``spacing_mm`` grid cell."""
    rng = np.random.default_rng(seed)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    total = float(area.sum())
    n = int(np.ceil(5.0 * total / spacing_mm ** 2))
    tri = rng.choice(len(f), size=n, p=area / total)
    u, w = rng.random(n), rng.random(n)
    flip = u + w > 1
    u[flip], w[flip] = 1 - u[flip], 1 - w[flip]
    p = a[tri] + u[:, None] * (b[tri] - a[tri]) + w[:, None] * (c[tri] - a[tri])
    return p[_GridThin(p, spacing_mm)]


def MlsProject(q: np.ndarray, v: np.ndarray, n_v: np.ndarray, *, radius_mm: float = 2.0,
               k: int = 64, chunk: int = 20000) -> tuple[np.ndarray, np.ndarray]:
    """Moving-least-squares projection of points q (N, 3) onto the surface sampled by mesh
    vertices v (V, 3) with oriented normals n_v (V, 3).

    Around each q: Gaussian weights (scale ``radius_mm``) on its k nearest vertices; local frame
    from the weighted mean normal; weighted least-squares quadric height field over that frame;
    q goes to the quadric above its foot point. Returns (points (N, 3), unit normals (N, 3)),
    normals on the side of the vertex normals. The vertices are first thinned to one per
    ``radius_mm / 3`` cube, so that k neighbours span the Gaussian's support.
    """
    keep = _GridThin(v, radius_mm / 3.0)
    v, n_v = v[keep], n_v[keep]
    tree = cKDTree(v)
    k = min(k, len(v))
    out_p = np.empty_like(q)
    out_n = np.empty_like(q)
    for s in range(0, len(q), chunk):
        qq = q[s:s + chunk]
        d, idx = tree.query(qq, k=k)
        w = np.exp(-(d / radius_mm) ** 2)
        w /= w.sum(axis=1, keepdims=True)
        nb = v[idx]
        c = np.einsum("nk,nkd->nd", w, nb)
        nz = np.einsum("nk,nkd->nd", w, n_v[idx])
        nz /= np.maximum(np.linalg.norm(nz, axis=1, keepdims=True), 1e-12)
        helper = np.where(np.abs(nz[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
        eu = np.cross(nz, helper)
        eu /= np.linalg.norm(eu, axis=1, keepdims=True)
        ev = np.cross(nz, eu)
        rel = nb - c[:, None, :]
        U = np.einsum("nkd,nd->nk", rel, eu)
        V = np.einsum("nkd,nd->nk", rel, ev)
        H = np.einsum("nkd,nd->nk", rel, nz)
        A = np.stack([np.ones_like(U), U, V, U * U, U * V, V * V], axis=-1)  # (n, k, 6)
        Aw = A * w[..., None]
        M = np.matmul(Aw.transpose(0, 2, 1), A) + 1e-9 * np.eye(6)
        rhs = np.matmul(Aw.transpose(0, 2, 1), H[..., None])[..., 0]
        coef = np.linalg.solve(M, rhs[..., None])[..., 0]
        rq = qq - c
        u0 = np.einsum("nd,nd->n", rq, eu)
        v0 = np.einsum("nd,nd->n", rq, ev)
        h0 = coef[:, 0] + coef[:, 1] * u0 + coef[:, 2] * v0 + coef[:, 3] * u0 ** 2 \
            + coef[:, 4] * u0 * v0 + coef[:, 5] * v0 ** 2
        fu = coef[:, 1] + 2 * coef[:, 3] * u0 + coef[:, 4] * v0
        fv = coef[:, 2] + coef[:, 4] * u0 + 2 * coef[:, 5] * v0
        out_p[s:s + chunk] = c + u0[:, None] * eu + v0[:, None] * ev + h0[:, None] * nz
        nn = nz - fu[:, None] * eu - fv[:, None] * ev
        out_n[s:s + chunk] = nn / np.linalg.norm(nn, axis=1, keepdims=True)
    return out_p, out_n


def DenseSkinCloud(body: np.ndarray, h_mm: float, *, spacing_mm: float = 1.0,
                   smooth_iterations: int = 10, mls_radius_mm: float = 2.0,
                   seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Dense skin cloud of a boolean (I, J, K) body mask with isotropic voxels of ``h_mm``.

    Returns (p_VS (N, 3) mm in the scaled index frame V, n_VS (N, 3) unit outward normals),
    points about ``spacing_mm`` apart (every cell of a ``spacing_mm`` grid that the surface
    crosses holds one point).
    """
    v, f, n_v = SkinMeshFromMask(body, h_mm, smooth_iterations=smooth_iterations)
    q = _SampleMesh(v, f, spacing_mm, seed)
    p, n = MlsProject(q, v, n_v, radius_mm=mls_radius_mm)
    ok = np.all(np.isfinite(p), axis=1) & np.all(np.isfinite(n), axis=1)
    if not ok.all():
        _log.warning("dropping %d skin points where the MLS fit failed", int((~ok).sum()))
    return p[ok], n[ok]
