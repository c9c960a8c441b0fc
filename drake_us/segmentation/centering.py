"""Image-feedback centering of the tracked artery (paper Sec. IV-D): the functional core.

The artery's column v_x = M10 / M00 of the *tracked* component (the one that continues the
previous track, not any blob) gives the lateral error of the probe, ``e_I = ((v_x + 0.5) - W/2) s_x``
along +x of the image, i.e. ``dP = R_PI [e_I, 0, 0]`` in the probe (the paper's
``X_BI [(W/2 - v_x) s_x, 0, 0]`` with its image axis flipped).

The paper's rule ``P'_{i+k} = P_{i+k} + dP_i sigma^k`` (k = 1, 2, ... waypoints after the i-th;
here a waypoint is a frame) can be read two ways (``rule``):

``cumulative`` (the literal form): every frame adds its decaying profile on top of the path as
earlier frames left it. The offset asked for the waypoint now being commanded then obeys
``out <- sigma out + sigma^k e_i``: a leaky integrator of the image error with DC gain
``sigma^k / (1 - sigma)``. Two faults follow. (1) The trajectory source blends a request in with
ruckig (10 mm/s, 0.05 m/s^2): a 4 mm correction takes ~0.6 s = 18 frames to execute, and every one
of those frames still sees most of the error and adds it again; the sum over the frames in flight
overshoots for sigma = 1 (4.9 mm past a 4 mm offset in the kinematic loop of the tests, 4.0 mm
without the robot's lag) and for sigma = 0.8 (1.6 mm; 1.0 mm), and never settles within 0.5 mm. (2) At rest the decay pulls the path back every frame, so sigma < 1 keeps a bias of
``(1 - sigma) / (1 - sigma + sigma^k)`` of the offset (1.1 mm of 4 mm at sigma = 0.8, k = 3).

``rebased`` (the default, the reading under which sigma does what the paper says): the paper's
dP comes from ``^b_I T``, the probe's *measured* pose when the frame was taken, so the remaining
path is re-planned each frame from where the probe was then, ``x_i``, not stacked on the old
plan: ``P'_{i+k} = x_i + dP_i sigma^k`` replaces the earlier profile. The request is that profile
at the waypoint now being commanded, ``k = image_latency_frames + 1`` after the frame's own:
``out = x_i + sigma^k e_i``. Nothing accumulates (no bias: at rest e = 0 is the only fixed point),
and sigma < 1 corrects a part of the error per frame, which leaves room for the lag of the robot
behind its command that this system cannot see (the impedance controller's ~0.1 s at 2000 N/m):
with sigma = 1 the request is the artery as seen from where the probe was *commanded* to be, it
runs ahead of the lagging probe, and the probe overshoots (0.53 mm in the kinematic loop with a
critically damped 20 rad/s robot; sigma = 0.8: 0.03 mm, within 0.5 mm after 0.8 s). With a probe
exactly at the blend neither overshoots: sigma only buys margin against lag the law does not model. The centering system has no pose input, so ``x_i`` is the
trajectory source's ruckig blend replayed here (``lag_compensation``); without it ``x_i`` is the
request of that time (the plan trusted as executed), which integrates the in-flight part again.

Dead band: an error below ``dead_band_m`` leaves the output as it is (no dithering). A lost
artery holds the output; ``max_lost_frames`` in a row raise the stop flag with a reason.
"""

from __future__ import annotations

import dataclasses as dc
import math

import cv2
import numpy as np

from drake_us.errors import DrakeUsError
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
REQUESTS = HISTORY + 2 * MAX_LATENCY  # the output at the last MAX_LATENCY updates, newest first
SIZE = REQUESTS + 2 * MAX_LATENCY
RULES = ("rebased", "cumulative")


def InitialState() -> np.ndarray:
    x = np.zeros(SIZE)
    x[TRACK_U] = x[TRACK_V] = x[LAST_T] = np.nan
    return x


@dc.dataclass(frozen=True)
class TrackRules:
    """How the tracked artery is told from the mask's other blobs (TrackedComponentMask):
    how far, px, its centroid may move between frames and still continue the track, and how far
    from the plan's column it may lie."""

    gate_px: float = 30.0
    leash_px: float = math.inf
    # Where arteries compete for the track, the side of the image the target lies on: -1 the
    # smaller columns, +1 the larger, 0 no preference (CenteringConfig.target_side), and the
    # frames in a row a rival on that side must hold to take a running track over.
    target_side: int = 0
    challenge_frames: int = 3

    @staticmethod
    def FromConfig(centering, pixel_spacing_x_m: float) -> "TrackRules":
        """The rules of a ``CenteringConfig`` (``track_gate_m``, ``plan_leash_m``, m;
        ``target_side``) for frames whose columns are ``pixel_spacing_x_m`` apart (the scan's and
        the centring law's)."""
        if centering.target_side not in (-1, 0, 1):
            raise DrakeUsError(f"centering.target_side must be -1, 0 or 1, got {centering.target_side!r}.")
        return TrackRules(gate_px=centering.track_gate_m / pixel_spacing_x_m,
                          leash_px=centering.plan_leash_m / pixel_spacing_x_m,
                          target_side=int(centering.target_side))


# A blob competes with the largest for the track when it has at least this share of its area.
COMPETING_AREA_RATIO = 0.3
# Longest-to-shortest axis (from the second moments, px) of a blob that can be the artery. A
# transverse section of an artery is round: the simulator's truth masks reach 1.84 at most over
# the test sets (compressed at 12 N, tilted 20 deg, merging at the bifurcation) and 1.73 over the
# training set. A strip along the image's edge that a network marked (washed look, V5: 8 mm
# tall, 1.5 mm wide) or a collapsed vein's slit is not, and must neither take nor hold the track.
MAX_ARTERY_ELONGATION = 3.0


def ComponentElongation(labels: np.ndarray, n: int) -> np.ndarray:
    """(n - 1,) longest-to-shortest axis ratio of components 1..n-1 of ``labels`` (H, W) int, from
    their second central moments in pixels (a single pixel: 1; a line L pixels long: L)."""
    v, u = np.nonzero(labels)
    k = labels[v, u]
    m = np.bincount(k, minlength=n)[1:].astype(float)
    su, sv = np.bincount(k, u, n)[1:] / m, np.bincount(k, v, n)[1:] / m
    # Second central moments; + 1/12 px^2 each: a pixel is a unit square, not a point. That also
    # keeps the smaller eigenvalue at 1/12 or more, so the ratio is always finite.
    a = np.bincount(k, u * u, n)[1:] / m - su ** 2 + 1 / 12
    c = np.bincount(k, v * v, n)[1:] / m - sv ** 2 + 1 / 12
    b = np.bincount(k, u * v, n)[1:] / m - su * sv
    t = np.sqrt(((a - c) / 2) ** 2 + b ** 2)
    return np.sqrt(((a + c) / 2 + t) / ((a + c) / 2 - t))


def TrackedComponentMask(mask: np.ndarray, previous_uv, gate_px: float, *, expected_u: float = math.nan,
                         expected_slope: float = 0.0, leash_px: float = math.inf, target_side: int = 0):
    """The connected component of ``mask`` (H, W) bool that is the tracked artery, as (its mask
    (H, W) bool, its centroid (u, v) px), or None.

    With a track at ``previous_uv`` (px; NaN: none) it is the component containing that point,
    else the one whose centroid is nearest within ``gate_px``. ``expected_u`` (px; NaN: unknown)
    is the column where the plan puts the artery (the path without the centring's correction:
    ``CenteringLaw.ExpectedColumn``). The registered path lies within a few millimetres of the
    artery, so a component more than ``leash_px`` from that column is another vessel: it neither
    continues a track (at the elbow the track can slide onto the branch the plan does not follow)
    nor starts one. Without a track the new one is the largest component within the leash (the
    largest, not the nearest: where the radial artery leaves the brachial, a small blob of the
    other branch can lie nearer the plan's column than the artery 5 mm off it; V1 at 140 deg with
    the path moved 4 mm); without ``expected_u`` (a recorded sweep, no plan) the largest anywhere.
    ``expected_slope`` (px of column per px of row) makes the plan's column a line through
    ``expected_u`` at the probe face (row -0.5): where the planner turned a pose within its image
    plane (``ExpectedSlope``), the artery the pose was aimed at lies on the aimed beam, which the
    image shows slanted, sideways by its depth times the turn's tangent. (The largest, unless
    ``target_side`` says otherwise.) A component longer than ``MAX_ARTERY_ELONGATION`` times its
    width is not an artery's section and is never taken.

    ``target_side`` (-1, 0, +1): the side of the image, in columns, on which the target lies where
    arteries compete (CenteringConfig.target_side). Where it is set, a new track starts on the
    blob farthest toward that side among those within the leash with at least
    ``COMPETING_AREA_RATIO`` of the largest one's area (segmenter.TrackFrame also hands a running
    track over to such a blob).
    """
    if mask is None or not mask.any():
        return None
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return None
    areas = stats[1:, cv2.CC_STAT_AREA]
    cents = centroids[1:]
    planned = math.isfinite(expected_u)
    if planned:
        allowed = np.abs(cents[:, 0] - (expected_u + expected_slope * (cents[:, 1] + 0.5))) <= leash_px
    else:
        allowed = np.ones(len(cents), bool)
    allowed &= ComponentElongation(labels, n) <= MAX_ARTERY_ELONGATION

    def Pick(idx: np.ndarray) -> int:
        """The component, among the competing ``idx``, that the track takes."""
        if target_side and len(idx) > 1:
            idx = idx[areas[idx] >= COMPETING_AREA_RATIO * areas[idx].max()]
            return int(idx[np.argmax(target_side * cents[idx, 0])])
        return int(idx[np.argmax(areas[idx])])

    u0, v0 = previous_uv
    if not (math.isfinite(u0) and math.isfinite(v0)):
        if not allowed.any():
            return None
        k = Pick(np.flatnonzero(allowed))
    else:
        ui, vi = int(round(u0)), int(round(v0))
        if 0 <= vi < mask.shape[0] and 0 <= ui < mask.shape[1] and labels[vi, ui] > 0:
            k = labels[vi, ui] - 1
        else:
            d = np.hypot(cents[:, 0] - u0, cents[:, 1] - v0)
            k = int(np.argmin(d))
            if d[k] > gate_px:
                return None
        if not allowed[k]:
            return None
    return labels == k + 1, cents[k]


class CenteringLaw:
    """One update per frame of the centering state (see the module docstring).

    Args:
        config: the law's settings.
        R_PI: (3, 3) rotation of the image frame I in the probe tip P.
        image_width_px, pixel_spacing_x_m: the frames' width and column pitch (s_x).
        pixel_spacing_y_m: their row pitch, m (only ``ExpectedSlope`` needs it).
        blending: the trajectory source's blending limits (replayed for the lag compensation).
        blend_period_s: the trajectory source's control period.
    """

    def __init__(self, config: CenteringConfig, R_PI: np.ndarray, image_width_px: int, pixel_spacing_x_m: float,
                 *, blending: BlendingConfig | None = None, blend_period_s: float = 0.001,
                 pixel_spacing_y_m: float | None = None):
        if config.rule not in RULES:
            raise DrakeUsError(f"centering.rule must be one of {', '.join(RULES)}, got {config.rule!r}.")
        self.config = config
        self.R_PI = np.asarray(R_PI, float)
        self.width = int(image_width_px)
        self.sx = float(pixel_spacing_x_m)
        self.sy = None if pixel_spacing_y_m is None else float(pixel_spacing_y_m)
        self._rules = TrackRules.FromConfig(config, self.sx)
        self.blend_period = blend_period_s
        self.blending = blending or BlendingConfig()
        self._blender = CorrectionBlender(self.blending, blend_period_s)

    def ErrorInProbe(self, u_px: float) -> np.ndarray:
        """(2,) lateral error of the probe along +x, +y of P, m, for the artery at column u."""
        e_I = np.array([((u_px + 0.5) - self.width / 2.0) * self.sx, 0.0, 0.0])
        return (self.R_PI @ e_I)[:2]

    def ExpectedColumn(self, x: np.ndarray) -> float:
        """The image column, px, where the path without the correction puts the artery, for the
        state x: the probe runs the blend's offset beside the plan, so the plan (within a few mm
        of the artery) lies that offset the other way."""
        a = self.R_PI[:2, 0] * self.sx  # offset in P per image column, m/px
        return self.width / 2.0 - 0.5 - float(a @ x[BLEND_P]) / float(a @ a)

    def ExpectedSlope(self, aimed_beam_P) -> float:
        """Column change per image row, px/px, of the plan's line in the image when the pose was
        aimed along ``aimed_beam_P`` (3,) (the aimed beam in the commanded probe frame P; +z: not
        turned). 0 for a beam more than 60 deg from the image's depth axis (+y of I): no turn
        within the image plane the planner makes, or one mostly out of it."""
        if self.sy is None:
            raise DrakeUsError("CenteringLaw.ExpectedSlope needs the row pitch (pixel_spacing_y_m)")
        b_I = self.R_PI.T @ np.asarray(aimed_beam_P, float)
        n = float(np.linalg.norm(b_I))
        if not (np.isfinite(n) and n > 0) or b_I[1] < 0.5 * n:
            return 0.0
        return float((b_I[0] / self.sx) / (b_I[1] / self.sy))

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
               centroid_uv=None, expected_slope: float = 0.0) -> tuple[np.ndarray, str]:
        """The next state after the frame whose mask (H, W) bool (or ``centroid_uv``, px) arrived at
        time t; ``expected_slope``: the plan's line in the image (``ExpectedSlope``); ``active``:
        the scan is running (otherwise the output blends back to zero and the track is kept). Returns (state, reason) with a non-empty reason once the scan must stop."""
        c = self.config
        x = x.copy()
        # Where the probe was when the frame now read was taken, ``image_latency_frames`` ago.
        # History slot j holds the blend's position (and the request) at the update j + 1 ticks
        # before this one.
        k = min(max(int(c.image_latency_frames), 0), MAX_LATENCY)
        x[HISTORY + 2:REQUESTS] = x[HISTORY:REQUESTS - 2].copy()
        x[HISTORY:HISTORY + 2] = x[BLEND_P]
        x[REQUESTS + 2:] = x[REQUESTS:-2].copy()
        x[REQUESTS:REQUESTS + 2] = x[OUT]
        self._ReplayBlend(x, t)
        slot = slice(2 * (k - 1), 2 * k)
        if c.lag_compensation:
            x_then = x[BLEND_P].copy() if k == 0 else x[HISTORY:REQUESTS][slot].copy()
        else:
            x_then = x[OUT].copy() if k == 0 else x[REQUESTS:][slot].copy()
        x[LAST_T] = t
        if not active or x[STOPPED] > 0.5:
            if not active:
                x[OUT] = 0.0
            return x, ""
        if centroid_uv is None:
            # The scan's segmenter's rules: the gate, and the plan's leash around the column the
            # uncorrected path puts the artery in.
            found = TrackedComponentMask(mask, (x[TRACK_U], x[TRACK_V]), self._rules.gate_px,
                                         expected_u=self.ExpectedColumn(x),
                                         expected_slope=expected_slope, leash_px=self._rules.leash_px, target_side=self._rules.target_side)
            centroid_uv = None if found is None else found[1]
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
        # The waypoint now being commanded is k + 1 frames after the frame's own.
        weight = c.sigma ** (k + 1)
        if c.rule == "cumulative":
            out = c.sigma * x[OUT] + weight * e
        else:
            out = x_then + weight * e
        n = np.hypot(*out)
        if n > c.max_correction_m:
            out *= c.max_correction_m / n
        x[OUT] = out
        return x, ""
