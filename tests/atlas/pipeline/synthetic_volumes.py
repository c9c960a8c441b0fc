"""Synthetic label volumes for the atlas-pipeline tests, made with numpy/scipy only (no project code).

A horizontal cylinder "arm" along x with a bent tube "vessel" of known radius a few millimetres
below its top, labelled like our anatomy model (skin=1 for the whole arm, radial_artery=8,
brachial_artery=7). Everything is in millimetres here; the tests convert.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

LABEL_MAP = {"background": 0, "skin": 1, "brachial_artery": 7, "radial_artery": 8}


def VesselCurve_mm(x_mm: np.ndarray, *, arm_radius_mm: float, depth_mm: float) -> np.ndarray:
    """(N, 3) analytic vessel centre at the given x (mm): a gentle S-bend below the arm's top."""
    x = np.asarray(x_mm, dtype=float)
    y = 4.0 * np.sin(x / 18.0)
    z = arm_radius_mm - depth_mm - 2.0 * np.cos(x / 25.0) - 0.01 * (x - 30.0) ** 2 / 10.0
    return np.stack([x, y, z], axis=1)


def MakeArmVolume(*, length_mm: float = 60.0, arm_radius_mm: float = 14.0, voxel_mm: float = 0.5,
                  vessel_radius_mm: float = 1.2, depth_mm: float = 5.0, split_x_mm: float | None = 30.0,
                  R: np.ndarray | None = None, origin_mm=(-20.0, -20.0, -20.0)):
    """Returns (labels (I,J,K) uint8, affine_mm (4,4), curve (N,3) mm in world, info dict).

    The arm spans x in [0, length], its axis at y = z = 0 in the "arm" frame; the volume's world
    frame is the arm frame rotated by ``R`` (identity by default) about the origin. Voxels with
    x < split_x belong to the radial artery, the others to the brachial artery (None: all radial).
    """
    R = np.eye(3) if R is None else np.asarray(R, dtype=float)
    pad = 3.0
    lo = np.array([-pad, -arm_radius_mm - pad, -arm_radius_mm - pad])
    hi = np.array([length_mm + pad, arm_radius_mm + pad, arm_radius_mm + pad])
    shape = np.ceil((hi - lo) / voxel_mm).astype(int) + 1
    ii, jj, kk = np.meshgrid(*[np.arange(n) for n in shape], indexing="ij")
    p_arm = lo + voxel_mm * np.stack([ii, jj, kk], axis=-1).reshape(-1, 3).astype(float)

    labels = np.zeros(len(p_arm), dtype=np.uint8)
    inside_arm = ((p_arm[:, 1] ** 2 + p_arm[:, 2] ** 2 <= arm_radius_mm ** 2)
                  & (p_arm[:, 0] >= 0.0) & (p_arm[:, 0] <= length_mm))
    labels[inside_arm] = 1

    x_dense = np.arange(-5.0, length_mm + 5.0, 0.005)
    curve = VesselCurve_mm(x_dense, arm_radius_mm=arm_radius_mm, depth_mm=depth_mm)
    near = inside_arm & (np.abs(p_arm[:, 2] - np.interp(p_arm[:, 0], x_dense, curve[:, 2])) < 6)
    d, _ = cKDTree(curve).query(p_arm[near])
    in_vessel = np.zeros(len(p_arm), dtype=bool)
    in_vessel[np.flatnonzero(near)[d <= vessel_radius_mm]] = True
    # Vessels are cut where the arm ends (x in [2, length - 2]) so that the lumen has end caps.
    in_vessel &= (p_arm[:, 0] >= 2.0) & (p_arm[:, 0] <= length_mm - 2.0)
    if split_x_mm is None:
        labels[in_vessel] = LABEL_MAP["radial_artery"]
    else:
        labels[in_vessel & (p_arm[:, 0] < split_x_mm)] = LABEL_MAP["radial_artery"]
        labels[in_vessel & (p_arm[:, 0] >= split_x_mm)] = LABEL_MAP["brachial_artery"]
    labels = labels.reshape(tuple(shape))

    # Voxel (i,j,k) sits at p_arm = lo + h*ijk; the world is R @ p_arm + origin.
    affine = np.eye(4)
    affine[:3, :3] = R * voxel_mm
    affine[:3, 3] = R @ lo + np.asarray(origin_mm, dtype=float)
    x_c = np.arange(2.0, length_mm - 2.0, 0.05)
    curve_arm = VesselCurve_mm(x_c, arm_radius_mm=arm_radius_mm, depth_mm=depth_mm)
    curve_W = curve_arm @ R.T + np.asarray(origin_mm, dtype=float)
    landmarks_mm = {
        "wrist": np.array([0.0, 0.0, 0.0]),
        "elbow": np.array([split_x_mm if split_x_mm is not None else length_mm / 2, 0.0, 0.0]),
        "shoulder": np.array([length_mm, 0.0, 0.0]),
    }
    landmarks_W_m = {k: (R @ v + np.asarray(origin_mm)) * 1e-3 for k, v in landmarks_mm.items()}
    info = dict(R=R, origin_mm=np.asarray(origin_mm, dtype=float), arm_radius_mm=arm_radius_mm,
                vessel_radius_mm=vessel_radius_mm, length_mm=length_mm,
                split_x_mm=split_x_mm, landmarks_m=landmarks_W_m)
    return labels, affine, curve_W, info
