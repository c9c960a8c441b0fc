"""Volume compounding of tracked 2-D frames: pixel nearest-neighbour + hole filling (as PLUS).

Every pixel (u, v) of frame k lies at ``p_B = X_BI[k] @ ((u + 0.5) sx, (v + 0.5) sy, 0)``; it is
added into the voxel whose centre is nearest (the accumulators keep the sum of the values and the
number of pixels per voxel), and an empty voxel is then filled from the observed voxels around it
(PLUS ``vtkPlusFillHolesInVolume`` with a box kernel of growing size). Grids are oriented along
the sweep (an "oriented grid" V with axes in B) so that a diagonal sweep does not fill a box of
empty voxels. Everything is vectorised over the pixels of a frame; frames are looped over.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from drake_us.errors import DrakeUsError


@dataclasses.dataclass(frozen=True)
class OrientedGrid:
    """A voxel grid in the robot base B: voxel (i, j, k) has its centre at p_BV + R_BV h (i, j, k).

    ``R_BV`` (3, 3) rotation (axes of V in B), ``p_BV`` (3,) centre of voxel (0, 0, 0), metres,
    ``h_m`` voxel edge, metres, ``shape`` (n0, n1, n2).
    """

    R_BV: np.ndarray
    p_BV: np.ndarray
    h_m: float
    shape: tuple

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    def IndexToB(self, ijk: np.ndarray) -> np.ndarray:
        """(N, 3) fractional voxel indices -> (N, 3) positions in B, metres."""
        return np.asarray(ijk, dtype=float) * self.h_m @ self.R_BV.T + self.p_BV

    def BToIndex(self, p_B: np.ndarray) -> np.ndarray:
        """(N, 3) positions in B (m) -> (N, 3) fractional voxel indices."""
        return (np.asarray(p_B, dtype=float) - self.p_BV) @ self.R_BV / self.h_m

    def Affine_mm(self) -> np.ndarray:
        """(4, 4) voxel index -> B in millimetres (the NIfTI affine)."""
        A = np.eye(4)
        A[:3, :3] = self.R_BV * (self.h_m * 1e3)
        A[:3, 3] = self.p_BV * 1e3
        return A


def SweepAxes(X_BI: np.ndarray, width_m: float, height_m: float) -> np.ndarray:
    """R_BV (3, 3) for a sweep of (N, 4, 4) image poses: axis 0 along the sweep (principal
    direction of the image centres, from the first frame to the last; the mean image normal for
    a probe that did not travel), axis 2 along the mean beam (+y of I), axis 1 completing."""
    X_BI = np.asarray(X_BI, dtype=float)
    centre_I = np.array([width_m / 2, height_m / 2, 0.0, 1.0])
    c = (X_BI @ centre_I)[:, :3]
    d = c[-1] - c[0]
    if len(c) >= 2 and np.linalg.norm(c.max(0) - c.min(0)) > 1e-3:
        _, _, Vt = np.linalg.svd(c - c.mean(0), full_matrices=False)
        e0 = Vt[0] * (1.0 if Vt[0] @ d >= 0 else -1.0)
    else:
        e0 = X_BI[:, :3, 2].mean(0)
    e0 /= np.linalg.norm(e0)
    beam = X_BI[:, :3, 1].mean(0)
    e2 = beam - (beam @ e0) * e0
    if np.linalg.norm(e2) < 1e-6:  # the beam along the sweep: any perpendicular will do
        e2 = np.cross(e0, [1.0, 0.0, 0.0] if abs(e0[0]) < 0.9 else [0.0, 1.0, 0.0])
    e2 /= np.linalg.norm(e2)
    e1 = np.cross(e2, e0)
    return np.column_stack([e0, e1, e2])


def RectangleCorners_B(X_BI: np.ndarray, spacing_m, rois: np.ndarray) -> np.ndarray:
    """(4N, 3) positions in B of the corner pixel centres of each frame's ROI (N, 4) u0, u1, v0, v1
    (half-open pixel ranges)."""
    sx, sy = spacing_m
    rois = np.asarray(rois, dtype=float)
    us = np.stack([rois[:, 0] + 0.5, rois[:, 1] - 0.5], axis=1) * sx
    vs = np.stack([rois[:, 2] + 0.5, rois[:, 3] - 0.5], axis=1) * sy
    pts = []
    for a in range(2):
        for b in range(2):
            p_I = np.stack([us[:, a], vs[:, b], np.zeros(len(rois)), np.ones(len(rois))], axis=1)
            pts.append(np.einsum("nij,nj->ni", X_BI, p_I)[:, :3])
    return np.concatenate(pts)


def GridAround(p_B: np.ndarray, R_BV: np.ndarray, h_m: float, *, pad_voxels: int = 3,
               max_voxels: int = 400_000_000) -> OrientedGrid:
    """The smallest grid with axes R_BV and edge h_m holding every (N, 3) point, plus a border."""
    p_V = np.asarray(p_B, dtype=float) @ R_BV
    lo = np.floor(p_V.min(0) / h_m) - pad_voxels
    hi = np.ceil(p_V.max(0) / h_m) + pad_voxels
    shape = tuple(int(n) for n in hi - lo + 1)
    if math.prod(shape) > max_voxels:
        raise DrakeUsError(f"the swept volume needs {math.prod(shape) / 1e6:.0f} M voxels of {h_m * 1e3:g} mm "
                           f"(grid {shape}); use larger voxels or a shorter sweep.")
    return OrientedGrid(R_BV=np.asarray(R_BV, dtype=float), p_BV=R_BV @ (lo * h_m), h_m=float(h_m),
                        shape=shape)


def SubsamplingFor(spacing_m, h_m: float) -> tuple[int, int]:
    """Samples per pixel (along columns, along rows) that leave no voxel of edge h_m empty in a
    frame's plane, however it is tilted (sample pitch <= 0.7 h)."""
    return tuple(max(1, int(np.ceil(s / (0.7 * h_m) - 1e-9))) for s in spacing_m)


def CompoundFrames(get_frame, X_BI: np.ndarray, spacing_m, grid: OrientedGrid, *,
                   rois: np.ndarray | None = None, subsample: tuple[int, int] = (1, 1)
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Pixel nearest-neighbour compounding of N frames into ``grid``.

    Args:
        get_frame: k -> (H, W) array of pixel values (uint8 intensity, or a bool mask) of frame k.
        X_BI: (N, 4, 4) pose of each frame's image frame I in B (metres).
        spacing_m: (sx, sy) pixel spacing, metres.
        grid: the target grid; every compounded pixel must lie inside it (GridAround).
        rois: optional (N, 4) int pixel ranges u0, u1, v0, v1 (half-open) compounded per frame;
            a frame with an empty range is skipped.
        subsample: (fu, fv) samples per pixel along columns and rows, each taking the pixel's
            value (the frame as a piecewise-constant image): with pixels coarser than the voxels,
            (1, 1) leaves holes in the frame's own plane, which hole filling would blur.
    Returns:
        (sum (n0, n1, n2) float32 of the pixel values per voxel, count (n0, n1, n2) float32 of
        pixels per voxel).
    """
    sx, sy = float(spacing_m[0]), float(spacing_m[1])
    n0, n1, n2 = grid.shape
    acc = np.zeros(grid.size, np.float32)
    cnt = np.zeros(grid.size, np.float32)
    index_dtype = np.int32 if grid.size < 2**31 - 1 else np.int64
    strides = (n1 * n2, n2, 1)
    upper = np.array(grid.shape) - 1
    X_VB = np.eye(4)
    X_VB[:3, :3] = grid.R_BV.T
    X_VB[:3, 3] = -grid.R_BV.T @ grid.p_BV
    for k in range(len(X_BI)):
        frame = get_frame(k)
        H, W = frame.shape
        u0, u1, v0, v1 = (0, W, 0, H) if rois is None else (int(r) for r in rois[k])
        if u1 <= u0 or v1 <= v0:
            continue
        X_VI = X_VB @ X_BI[k]
        fu, fv = subsample
        x_I = (np.arange(u0 * fu, u1 * fu) + 0.5) * (sx / fu) / grid.h_m
        y_I = (np.arange(v0 * fv, v1 * fv) + 0.5) * (sy / fv) / grid.h_m
        lin = None
        for a in range(3):
            # Index along axis a = offset + column term + row term; +0.5 so truncation rounds.
            col = (X_VI[a, 3] / grid.h_m + 0.5 + X_VI[a, 0] * x_I).astype(np.float32)
            row = (X_VI[a, 1] * y_I).astype(np.float32)
            idx = (row[:, None] + col[None, :]).astype(index_dtype)
            np.clip(idx, 0, upper[a], out=idx)
            if lin is None:
                lin = idx * index_dtype(strides[a])
            else:
                if strides[a] != 1:
                    idx *= index_dtype(strides[a])
                lin += idx
        lin = lin.ravel()
        values = frame[v0:v1, u0:u1].astype(np.float32)
        if fu > 1 or fv > 1:
            values = np.repeat(np.repeat(values, fv, axis=0), fu, axis=1)
        np.add.at(acc, lin, values.ravel())
        np.add.at(cnt, lin, np.float32(1.0))
    return acc.reshape(grid.shape), cnt.reshape(grid.shape)


def _BoxSum(volume: np.ndarray, size: int, out: np.ndarray, tmp: np.ndarray, *,
            stick: bool = False) -> np.ndarray:
    """Sum of (n0, n1, n2) float32 ``volume`` over a size^3 cube around each voxel (zeros outside),
    or over a size x 1 x 1 stick along axis 0."""
    r = size // 2
    if stick:
        tmp[...] = volume
    else:
        for k in range(volume.shape[0]):
            # OpenCV's box filter is SIMD and several times faster than scipy's on these slices.
            cv2.boxFilter(volume[k], -1, (size, size), dst=tmp[k], normalize=False,
                          borderType=cv2.BORDER_CONSTANT)
    out[...] = tmp
    for d in range(1, r + 1):
        out[d:] += tmp[:-d]
        out[:-d] += tmp[d:]
    return out


def FillHoles(acc: np.ndarray, cnt: np.ndarray, h_m: float, max_edge_m: float, *,
              stick: bool = False) -> np.ndarray:
    """Mean value per voxel with holes filled; NaN where nothing was observed near enough.

    An observed voxel keeps sum / count; an empty one takes sum / count of the observed voxels in
    the smallest cube of 3, 5, 7, ... voxels (edge <= max_edge_m, at least 3) holding any. With
    ``stick`` the kernel is a line of 3, 5, 7, ... voxels along axis 0 (the sweep) instead: it
    interpolates between neighbouring frames without blurring within them (a cube's in-plane
    blur moves the iso-line of a curved wall inwards by ~sigma^2 / (2 r), 0.01 mm for a 1.2 mm
    artery and a 5-voxel cube). Args/returns: (n0, n1, n2) float32 arrays.
    """
    value = np.full(acc.shape, np.nan, np.float32)
    observed = cnt > 0
    np.divide(acc, cnt, out=value, where=observed)
    holes = ~observed
    max_size = max(3, 2 * int(round(max_edge_m / h_m / 2.0)) + 1)
    tmp = np.empty_like(acc)
    box_acc = np.empty_like(acc)
    box_cnt = np.empty_like(acc)
    for size in range(3, max_size + 1, 2):
        if not holes.any():
            break
        _BoxSum(acc, size, box_acc, tmp, stick=stick)
        _BoxSum(cnt, size, box_cnt, tmp, stick=stick)
        fill = holes & (box_cnt > 0.5)
        np.divide(box_acc, box_cnt, out=value, where=fill)
        holes &= ~fill
    return value
