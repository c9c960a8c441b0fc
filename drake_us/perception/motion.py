"""Did the patient's arm move since the plan was made? A depth-frame comparison.

The plan is made on one camera frame (the reference). During the scan the camera keeps looking;
where the arm was, the surface can only come *nearer* to the camera for harmless reasons (the
robot, the probe, an operator's hand between camera and arm) but it goes *away* from the camera
only when the arm itself has left (the table or the arm's lower flank shows through). So the
monitor counts the reference arm pixels whose depth grew by more than ``depth_change_m``:
occlusion never raises the count, a 2 cm sideways shift of a 7 cm wide forearm raises it to
about a quarter of the arm. Invalid pixels (Kinect dropouts, too near) in either frame are left
out of the count.

An arm lifted straight up only comes nearer, and one that slides along its own axis changes
little of its silhouette: those the force control and the image tracking catch (the
supervisor's force limit, the centering's lost-artery stop), not this monitor.
"""

# No `from __future__ import annotations`: yaml_load_typed needs real field types.

import dataclasses

import numpy as np

from drake_us.errors import DrakeUsError


@dataclasses.dataclass
class MotionMonitorConfig:
    """When the arm counts as moved (see the module docstring)."""

    # False: no monitoring (the camera is not read after the plan).
    enabled: bool = True
    # How often the camera frame is compared during approach, descend and scan, s.
    period_s: float = 0.25
    # A reference arm pixel counts as vacated when its depth grew by more than this, m.
    depth_change_m: float = 0.01
    # The arm moved when more than this fraction of the compared pixels is vacated ...
    moved_fraction: float = 0.04
    # ... in this many comparisons in a row (a single frame's glitch does not stop a scan).
    consecutive: int = 2
    # The reference mask is eroded by this many pixels first: silhouette pixels mix arm and
    # table depth and flicker between frames.
    erode_px: int = 4
    # Fewer valid compared pixels than this: the arm is not visible enough to judge (no verdict).
    min_pixels: int = 500


@dataclasses.dataclass
class SurfaceChange:
    """One comparison: of ``compared`` reference arm pixels valid in both frames, ``vacated``
    lie more than the threshold deeper now; ``median_vacated_m`` is their median depth growth
    (0 when none)."""

    compared: int
    vacated: int
    median_vacated_m: float

    @property
    def fraction(self) -> float:
        return self.vacated / self.compared if self.compared else 0.0


def _Erode(mask: np.ndarray, pixels: int) -> np.ndarray:
    if pixels <= 0:
        return mask
    import cv2

    kernel = np.ones((2 * pixels + 1, 2 * pixels + 1), np.uint8)
    return cv2.erode(mask.astype(np.uint8), kernel).astype(bool)


def CompareArmSurface(depth_ref_m: np.ndarray, arm_mask: np.ndarray, depth_now_m: np.ndarray,
                      config: "MotionMonitorConfig | None" = None) -> SurfaceChange:
    """Compares the current depth frame with the reference one over the reference arm mask.

    depth_ref_m, depth_now_m: (H, W) depth in metres along the camera's optical axis, invalid
    pixels 0, negative, inf or NaN; arm_mask: (H, W) bool, the arm in the reference frame.
    """
    c = config or MotionMonitorConfig()
    ref = np.asarray(depth_ref_m, dtype=np.float32).squeeze()
    now = np.asarray(depth_now_m, dtype=np.float32).squeeze()
    mask = np.asarray(arm_mask).astype(bool)
    if ref.ndim != 2 or ref.shape != now.shape or ref.shape != mask.shape:
        raise DrakeUsError(f"the motion monitor needs two depth frames and a mask of one size, got "
                           f"{ref.shape}, {now.shape} and {mask.shape}")
    valid = _Erode(mask, c.erode_px) & np.isfinite(ref) & (ref > 0) & np.isfinite(now) & (now > 0)
    growth = now[valid] - ref[valid]
    vacated = growth > c.depth_change_m
    median = float(np.median(growth[vacated])) if vacated.any() else 0.0
    return SurfaceChange(compared=int(valid.sum()), vacated=int(vacated.sum()), median_vacated_m=median)


@dataclasses.dataclass
class MotionVerdict:
    """The monitor's running state: ``moved`` once ``consecutive`` comparisons in a row saw the
    arm vacated; ``message`` says what was seen."""

    over: int = 0
    moved: bool = False
    message: str = ""
    last: SurfaceChange | None = None
    # The largest vacated fraction of any comparison so far (how close a still arm came).
    max_fraction: float = 0.0


def UpdateVerdict(verdict: MotionVerdict, change: SurfaceChange, t_s: float,
                  config: "MotionMonitorConfig | None" = None) -> MotionVerdict:
    """The verdict after one more comparison (a new object; a moved verdict stays moved)."""
    c = config or MotionMonitorConfig()
    if verdict.moved:
        return verdict
    if change.compared < c.min_pixels:
        return dataclasses.replace(verdict, last=change)
    over = verdict.over + 1 if change.fraction > c.moved_fraction else 0
    peak = max(verdict.max_fraction, change.fraction)
    if over >= c.consecutive:
        return MotionVerdict(over=over, moved=True, last=change, max_fraction=peak, message=(
            f"the patient's arm moved at t = {t_s:.2f} s: {100 * change.fraction:.0f} % of its "
            f"surface seen at planning now lies {100 * change.median_vacated_m:.1f} cm (median) "
            f"deeper; register and plan again"))
    return MotionVerdict(over=over, last=change, max_fraction=peak)
