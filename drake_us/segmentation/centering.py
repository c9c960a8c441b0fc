"""Image-feedback centering of the tracked artery (paper Sec. IV-D): the functional core.

The artery's column v_x = M10 / M00 of the *tracked* component (the one that continues the
previous track, not any blob) gives the lateral error of the probe, ``e_I = ((v_x + 0.5) - W/2) s_x``
along +x of the image, i.e. ``dP = R_PI [e_I, 0, 0]`` in the probe (the paper's
``X_BI [(W/2 - v_x) s_x, 0, 0]`` with its image axis flipped). The paper's rule shifts the later
waypoints by ``P'_{i+k} = P_{i+k} + dP_i sigma^k``: what the plan expects at waypoint i is then
``plan_i = sigma * out_{i-1}`` (the earlier shifts, decayed), the new shift is
``dP_i = a_i - plan_i`` where ``a_i`` is where the artery is seen, and the output offset becomes
``out_i = plan_i + dP_i``.

*Lag.* The trajectory source blends a requested offset in with ruckig (10 mm/s), so a 4 mm
request takes ~0.7 s to execute, while frames come every 33 ms. Read against the image alone
(``lag_compensation: false``, the paper's literal form: ``a_i = plan_i + e_i``) each frame
re-counts the part still in flight, and the loop overshoots (sigma = 1) or, with sigma < 1,
settles at ``(2 - sigma)^-1`` of the offset (a bias of 0.67 mm for 4 mm at sigma 0.8). By default
the law therefore replays the same ruckig blend to know where the probe was when the frame was
taken, ``x_hat``, and sees the artery at ``a_i = x_hat + e_i``; then ``out_i = a_i`` whatever sigma,
without overshoot (sigma only weighs the extrapolation that the next frame replaces).

Dead band: an error below ``dead_band_m`` leaves the output as it is (no dithering). A lost
artery holds the output; ``max_lost_frames`` in a row raise the stop flag with a reason.
"""

from __future__ import annotations

import dataclasses as dc
import math

import cv2
import numpy as np

from drake_us.planning.blending import BlendingConfig, CorrectionBlender
from drake_us.segmentation.config import CenteringConfig

# State vector layout.
OUT = slice(0, 2)        # requested offset along +x, +y of P, m (the lateral_correction output)
BLEND_P = slice(2, 4)    # replayed ruckig blend: position, velocity, acceleration of the offset
BLEND_V = slice(4, 6)
BLEND_A = slice(6, 8)
LOST = 8                 # frames in a row without the tracked artery
TRACK_U = 9              # tracked centroid column, px (NaN: no track)
TRACK_V = 10             # tracked centroid row, px
STOPPED = 11             # 1 once the scan was stopped for a lost artery
LAST_T = 12              # time of the previous update, s (NaN before the first)
HISTORY = 13             # the blend's position at the last MAX_LATENCY updates, newest first, (2,) each
MAX_LATENCY = 4
SIZE = HISTORY + 2 * MAX_LATENCY


def InitialState() -> np.ndarray:
    x = np.zeros(SIZE)
    x[TRACK_U] = x[TRACK_V] = x[LAST_T] = np.nan
    return x


def TrackComponent(mask: np.ndarray, previous_uv, gate_px: float) -> np.ndarray | None:
    """The connected component of ``mask`` (H, W) that continues the track at ``previous_uv``
    (px, NaN: no track yet): the one containing it, else the nearest centroid within ``gate_px``;
    without a track the largest one. Returns its centroid (u, v) px or None."""
    if mask is None or not mask.any():
        return None
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return None
    areas = stats[1:, cv2.CC_STAT_AREA]
    cents = centroids[1:]
    u0, v0 = previous_uv
    if not (math.isfinite(u0) and math.isfinite(v0)):
        return cents[int(np.argmax(areas))]
    ui, vi = int(round(u0)), int(round(v0))
    if 0 <= vi < mask.shape[0] and 0 <= ui < mask.shape[1] and labels[vi, ui] > 0:
        return cents[labels[vi, ui] - 1]
    d = np.hypot(cents[:, 0] - u0, cents[:, 1] - v0)
    k = int(np.argmin(d))
    return cents[k] if d[k] <= gate_px else None


class CenteringLaw:
    """One update per frame of the centering state (see the module docstring).

    Args:
        config: the law's settings.
        R_PI: (3, 3) rotation of the image frame I in the probe tip P.
        image_width_px, pixel_spacing_x_m: the frames' width and column pitch (s_x).
        blending: the trajectory source's blending limits (replayed for the lag compensation).
        blend_period_s: the trajectory source's control period.
    """

    def __init__(self, config: CenteringConfig, R_PI: np.ndarray, image_width_px: int, pixel_spacing_x_m: float,
                 *, blending: BlendingConfig | None = None, blend_period_s: float = 0.001):
        self.config = config
        self.R_PI = np.asarray(R_PI, float)
        self.width = int(image_width_px)
        self.sx = float(pixel_spacing_x_m)
        self.blend_period = blend_period_s
        self.blending = blending or BlendingConfig()
        self._blender = CorrectionBlender(self.blending, blend_period_s)

    def ErrorInProbe(self, u_px: float) -> np.ndarray:
        """(2,) lateral error of the probe along +x, +y of P, m, for the artery at column u."""
        e_I = np.array([((u_px + 0.5) - self.width / 2.0) * self.sx, 0.0, 0.0])
        return (self.R_PI @ e_I)[:2]

    def _ReplayBlend(self, x: np.ndarray, t: float) -> None:
        """Advances the replayed blend from the previous update to t toward the held output."""
        if not math.isfinite(x[LAST_T]):
            return
        steps = int(round((t - x[LAST_T]) / self.blend_period))
        p, v, a = x[BLEND_P].copy(), x[BLEND_V].copy(), x[BLEND_A].copy()
        target = x[OUT].copy()
        for _ in range(max(0, steps)):
            if not (np.any(p != target) or np.any(v) or np.any(a)):
                break
            p, v, a = self._blender.Step(p, v, a, target)
        x[BLEND_P], x[BLEND_V], x[BLEND_A] = p, v, a

    def Update(self, x: np.ndarray, t: float, mask: np.ndarray | None, *, active: bool = True,
               centroid_uv=None) -> tuple[np.ndarray, str]:
        """The next state after the frame whose mask (H, W) bool (or ``centroid_uv``, px) arrived at
        time t; ``active``: the scan is running (otherwise the output blends back to zero and the
        track is kept). Returns (state, reason) with a non-empty reason once the scan must stop."""
        c = self.config
        x = x.copy()
        # Where the probe was when the frame now read was taken, ``image_latency_frames`` ago.
        # History slot j holds the blend's position at the update j + 1 ticks before this one.
        k = min(max(int(c.image_latency_frames), 0), MAX_LATENCY)
        x[HISTORY + 2:] = x[HISTORY:-2].copy()
        x[HISTORY:HISTORY + 2] = x[BLEND_P]
        self._ReplayBlend(x, t)
        x_hat = x[BLEND_P].copy() if k == 0 else x[HISTORY + 2 * (k - 1):HISTORY + 2 * k].copy()
        x[LAST_T] = t
        if not active or x[STOPPED] > 0.5:
            if not active:
                x[OUT] = 0.0
            return x, ""
        if centroid_uv is None:
            gate_px = c.track_gate_m / self.sx
            centroid_uv = TrackComponent(mask, (x[TRACK_U], x[TRACK_V]), gate_px)
        if centroid_uv is None or not np.all(np.isfinite(centroid_uv)):
            x[LOST] += 1
            if x[LOST] >= c.max_lost_frames:
                x[STOPPED] = 1.0
                return x, (f"the artery was lost for {int(x[LOST])} frames in a row (t = {t:.2f} s); "
                           "stopping the scan")
            return x, ""  # hold the path
        x[LOST] = 0
        x[TRACK_U], x[TRACK_V] = centroid_uv
        e = self.ErrorInProbe(float(centroid_uv[0]))
        if np.hypot(*e) <= c.dead_band_m:
            return x, ""
        plan = c.sigma * x[OUT]
        seen = (x_hat if c.lag_compensation else plan) + e
        dP = seen - plan
        out = plan + dP
        n = np.hypot(*out)
        if n > c.max_correction_m:
            out *= c.max_correction_m / n
        x[OUT] = out
        return x, ""
