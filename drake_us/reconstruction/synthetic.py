"""Synthetic tubes and tracked sweeps over them, with exact masks: test and benchmark data.

A tube is a dense centerline ``p_BC`` (N, 3) with a radius (N,) per sample (metres, base B): a
point lies inside when its distance to the nearest sample is below that sample's radius. In a
plane normal to the centerline this is a disc of the local radius, which is what the
reconstruction measures. A sweep moves the probe along the tube at a given speed and frame rate,
the image plane across it (probe +y along the tube, +z the beam down into the tissue, +x along the
array), with a slow tilt about the array, a yaw about the beam and a lateral wobble.
"""

# No `from __future__ import annotations`: SweepSettings keeps real field types.
import dataclasses
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from drake_us.calibration import LoadCalibration
from drake_us.imaging.frame_folder import FrameFolderWriter, ImageGeometry
from drake_us.paths import SYSTEMS_DIR


def DefaultX_PI() -> np.ndarray:
    """(4, 4) X_PI of the station (systems/calibration/X_PI.yaml)."""
    return LoadCalibration(SYSTEMS_DIR / "calibration" / "X_PI.yaml").X.GetAsMatrix4()


@dataclasses.dataclass
class Tube:
    """Dense centerline samples ``p_BC`` (N, 3) and radii ``radius_m`` (N,), metres, in B."""

    p_BC: np.ndarray
    radius_m: np.ndarray

    def __post_init__(self):
        seg = np.linalg.norm(np.diff(self.p_BC, axis=0), axis=1)
        self.s_m = np.concatenate([[0.0], np.cumsum(seg)])
        self._tree = cKDTree(self.p_BC)

    @property
    def length_m(self) -> float:
        return float(self.s_m[-1])

    def At(self, s_m) -> tuple[np.ndarray, np.ndarray]:
        """Position (M, 3) and unit tangent (M, 3) at arc lengths s_m (M,)."""
        s = np.clip(np.atleast_1d(np.asarray(s_m, dtype=float)), 0.0, self.length_m)
        p = np.stack([np.interp(s, self.s_m, self.p_BC[:, a]) for a in range(3)], axis=1)
        g = np.gradient(self.p_BC, self.s_m, axis=0)
        t = np.stack([np.interp(s, self.s_m, g[:, a]) for a in range(3)], axis=1)
        return p, t / np.linalg.norm(t, axis=1, keepdims=True)

    def Inside(self, p_B: np.ndarray) -> np.ndarray:
        """(M,) bool: points (M, 3) inside the tube."""
        d, i = self._tree.query(np.asarray(p_B, dtype=float).reshape(-1, 3))
        return d < self.radius_m[i]

    def Rows(self) -> np.ndarray:
        """(N, 4) ``x, y, z, radius`` as in an atlas ``radial.csv``."""
        return np.column_stack([self.p_BC, self.radius_m])


def StraightTube(p_start, direction, length_m: float, radius_m: float, step_m: float = 2e-5) -> Tube:
    n = int(np.ceil(length_m / step_m)) + 1
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    s = np.linspace(0.0, length_m, n)
    return Tube(np.asarray(p_start, dtype=float) + s[:, None] * d, np.full(n, float(radius_m)))


def CurvedTube(p_start, length_m: float, bend_radius_m: float, radius_fn, step_m: float = 2e-5) -> Tube:
    """An arc of a circle in the horizontal plane of B (bending towards +y), radius ``radius_fn(s)``
    of the arc length s (m, vectorised)."""
    n = int(np.ceil(length_m / step_m)) + 1
    s = np.linspace(0.0, length_m, n)
    phi = s / bend_radius_m
    p = np.stack([bend_radius_m * np.sin(phi), bend_radius_m * (1 - np.cos(phi)), 0.02 * s], axis=1)
    return Tube(np.asarray(p_start, dtype=float) + p, np.asarray(radius_fn(s), dtype=float))


@dataclasses.dataclass
class SweepSettings:
    """How the synthetic probe moves (defaults: a hand-like 10 mm/s sweep at 30 fps)."""

    # Frame rate, Hz.
    fps: float = 30.0
    # Mean probe speed along the tube, m/s (varies by +-speed_variation).
    speed_m_s: float = 0.010
    speed_variation: float = 0.2
    # Depth of the tube's centre along the beam below the probe tip, m.
    depth_m: float = 0.012
    # Tilt about the array (+x of P, the image leans along the tube): amplitude (deg), period (s).
    tilt_deg: float = 8.0
    tilt_period_s: float = 2.3
    # Yaw about the beam: amplitude (deg), period (s).
    yaw_deg: float = 5.0
    yaw_period_s: float = 3.1
    # Lateral wobble of the tube in the image along the array: amplitude (m), period (s).
    wobble_m: float = 1.0e-3
    wobble_period_s: float = 1.7
    # Margin (m) left at each end of the tube before the sweep starts and after it stops.
    end_margin_m: float = 1.0e-3


def SweepPoses(tube: Tube, settings: SweepSettings | None = None, *,
               t_query_s: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Acquisition times (N,) s and probe-tip poses X_BP (N, 4, 4) of a sweep along the tube.

    The probe's +z (beam) points down (-z of B) turned perpendicular to the tube, +y along the
    tube. ``t_query_s`` evaluates the same motion at other times (for latency tests).
    """
    st = settings or SweepSettings()
    length = tube.length_m - 2 * st.end_margin_m
    # Arc length s(t) = v t + the integral of a speed modulation of period 4 s.
    w_s = 2 * np.pi / 4.0

    def S(t):
        return st.end_margin_m + st.speed_m_s * (t + st.speed_variation * (1 - np.cos(w_s * t)) / w_s)

    duration = 0.0
    while S(duration) < st.end_margin_m + length:
        duration += 1.0 / st.fps
    t = np.arange(0.0, duration, 1.0 / st.fps) if t_query_s is None else np.asarray(t_query_s, dtype=float)
    p_C, T = tube.At(S(t))
    down = np.array([0.0, 0.0, -1.0])
    z = down - (T @ down)[:, None] * T
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    y = T
    x = np.cross(y, z)
    R = np.stack([x, y, z], axis=2)  # columns: axes of P in B, before tilt and yaw
    tilt = np.radians(st.tilt_deg) * np.sin(2 * np.pi * t / st.tilt_period_s)
    yaw = np.radians(st.yaw_deg) * np.sin(2 * np.pi * t / st.yaw_period_s + 1.0)
    c, s = np.cos(tilt), np.sin(tilt)
    Rx = np.zeros((len(t), 3, 3))
    Rx[:, 0, 0] = 1
    Rx[:, 1, 1], Rx[:, 1, 2], Rx[:, 2, 1], Rx[:, 2, 2] = c, -s, s, c
    c, s = np.cos(yaw), np.sin(yaw)
    Rz = np.zeros((len(t), 3, 3))
    Rz[:, 2, 2] = 1
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1] = c, -s, s, c
    R_BP = R @ Rz @ Rx
    wobble = st.wobble_m * np.sin(2 * np.pi * t / st.wobble_period_s)
    # The tube centre sits at (wobble, 0, depth) in P.
    p_BP = p_C - np.einsum("nij,nj->ni", R_BP, np.stack([wobble, 0 * t, st.depth_m + 0 * t], axis=1))
    X = np.tile(np.eye(4), (len(t), 1, 1))
    X[:, :3, :3] = R_BP
    X[:, :3, 3] = p_BP
    return t, X


def TubeMask(tube: Tube, X_BI: np.ndarray, geometry: ImageGeometry, *, margin_m: float = 1e-3) -> np.ndarray:
    """(H, W) bool exact mask of the tube in the image at X_BI (4, 4): a pixel is set when its
    centre is inside. Only pixels near the plane's crossing of the tube are tested."""
    H, W = geometry.height_px, geometry.width_px
    sx, sy = geometry.pixel_spacing_m
    mask = np.zeros((H, W), bool)
    R, p = X_BI[:3, :3], X_BI[:3, 3]
    r_max = float(tube.radius_m.max())
    d_plane = (tube.p_BC - p) @ R[:, 2]
    near = np.abs(d_plane) < r_max + margin_m
    if not near.any():
        return mask
    q_I = (tube.p_BC[near] - p) @ R[:, :2]
    # A tilted plane cuts the tube in an ellipse; the near samples span it along the tube.
    lo = q_I.min(0) - (r_max + margin_m)
    hi = q_I.max(0) + (r_max + margin_m)
    u0, u1 = max(0, int(lo[0] / sx)), min(W, int(np.ceil(hi[0] / sx)) + 1)
    v0, v1 = max(0, int(lo[1] / sy)), min(H, int(np.ceil(hi[1] / sy)) + 1)
    if u1 <= u0 or v1 <= v0:
        return mask
    uu, vv = np.meshgrid((np.arange(u0, u1) + 0.5) * sx, (np.arange(v0, v1) + 0.5) * sy)
    p_B = p + uu.reshape(-1, 1) * R[:, 0] + vv.reshape(-1, 1) * R[:, 1]
    mask[v0:v1, u0:u1] = tube.Inside(p_B).reshape(uu.shape)
    return mask


def SpeckleFrame(mask: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A B-mode-like (H, W) uint8 frame: Rayleigh speckle, a dark lumen where ``mask``."""
    frame = rng.rayleigh(60.0, mask.shape)
    frame[mask] *= 0.15
    return np.clip(frame, 0, 255).astype(np.uint8)


def WriteTubeSweep(out_dir, tube: Tube, settings: SweepSettings | None = None, *,
                   geometry: ImageGeometry | None = None, X_PI: np.ndarray | None = None,
                   pose_time_shift_s: float = 0.0, seed: int = 0) -> Path:
    """Writes a frame folder of a sweep over ``tube`` with exact masks; returns its path.

    ``pose_time_shift_s`` = L models an image-to-pose latency: frame k (acquired at t_k) is
    time-stamped t_k + L and listed with the probe's pose at t_k + L, as a tracker would record it
    with images that arrive L late. Reconstructing with ``latency_s = L`` undoes it.
    """
    from pydrake.math import RigidTransform

    geometry = geometry or ImageGeometry()
    X_PI = DefaultX_PI() if X_PI is None else np.asarray(X_PI, dtype=float)
    t, X_BP = SweepPoses(tube, settings)
    _, X_BP_stamp = SweepPoses(tube, settings, t_query_s=t + pose_time_shift_s)
    rng = np.random.default_rng(seed)
    with FrameFolderWriter(out_dir, geometry, RigidTransform(X_PI)) as writer:
        for k in range(len(t)):
            mask = TubeMask(tube, X_BP[k] @ X_PI, geometry)
            writer.Write(float(t[k] + pose_time_shift_s), RigidTransform(X_BP_stamp[k]),
                         SpeckleFrame(mask, rng), mask=mask)
    return Path(out_dir)
