"""Shoulder, elbow and wrist pixels with confidences, from several detectors behind one interface.

Every detector returns :class:`JointKeypoints`. Detectors:

- :class:`OpenPoseDetector`: OpenPose's own COCO or BODY_25 Caffe models run by OpenCV's
  ``cv2.dnn`` (the user gives the ``.prototxt`` and ``.caffemodel``; nothing is downloaded), part
  heatmaps decoded to peaks by :func:`DecodeHeatmaps`;
- :class:`SimulatedKeypointDetector`: a *sensor model* for simulation: it projects the volunteer's
  true joint centres and adds Gaussian pixel noise and random misses; it is not a detector;
- :func:`LoadJointsJson`: recorded keypoints ``{"shoulder": [u, v], "elbow": ..., "wrist": ...}``;
- :class:`MedialAxisKeypoints`: detector-free: the arm is the largest blob above what it rests
  on (the table, or a towel under the forearm); its medial axis (skeleton) runs wrist to
  shoulder, the elbow is the break point of the best two-line fit to it, and the thicker part is
  the upper arm; the ends are slid onto their segment's fitted axis, and a hand past the wrist
  is found by the forearm's narrowest point beyond its widest.
"""

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np

from drake_us.errors import DrakeUsError
from drake_us.perception.camera import CameraIntrinsics, CleanDepth
from drake_us.perception.extraction import (JOINT_NAMES, ArmExtractionConfig, BackProject,
                                            FitTablePlane, SupportHeight)

# Heatmap channels (OpenPose COCO and BODY_25 share them for the arms).
OPENPOSE_PARTS = {
    "COCO": {"right": (2, 3, 4), "left": (5, 6, 7), "channels": 19},
    "BODY_25": {"right": (2, 3, 4), "left": (5, 6, 7), "channels": 26},
}


@dataclasses.dataclass
class JointKeypoints:
    """pixels: name -> (2,) (u, v) or None when missed; confidence: name -> [0, 1]."""

    pixels: dict
    confidence: dict

    def Require(self, min_confidence: float = 0.0) -> dict:
        """name -> (2,) pixels; DrakeUsError when a joint is missing or below ``min_confidence``."""
        out = {}
        for name in JOINT_NAMES:
            p = self.pixels.get(name)
            c = float(self.confidence.get(name, 0.0 if p is None else 1.0))
            if p is None or c < min_confidence:
                raise DrakeUsError(f"The {name} was not detected (confidence {c:.2f}).")
            out[name] = np.asarray(p, dtype=np.float64)
        return out


def DecodeHeatmaps(heatmaps: np.ndarray, channels: tuple, image_size: tuple, *,
                   threshold: float = 0.1) -> JointKeypoints:
    """Part heatmaps (C, h, w) -> the joints' peaks in image pixels.

    channels: heatmap index of (shoulder, elbow, wrist); image_size: (width, height) of the image
    the network saw (heatmap pixel centres map linearly onto it). Each peak is the heatmap's
    maximum refined by a parabola through the log of it and its two neighbours per axis
    (exact for a Gaussian blob, the shape OpenPose's heatmaps are trained to); below
    ``threshold`` the joint is missed.
    """
    heatmaps = np.asarray(heatmaps, dtype=np.float64)
    if heatmaps.ndim != 3 or max(channels) >= heatmaps.shape[0]:
        raise DrakeUsError(f"Heatmaps of shape {heatmaps.shape} do not hold channels {channels}.")
    _, h, w = heatmaps.shape
    W, H = image_size
    pixels, confidence = {}, {}
    for name, c in zip(("shoulder", "elbow", "wrist"), channels):
        m = heatmaps[c]
        r, q = np.unravel_index(int(np.argmax(m)), m.shape)
        peak = float(m[r, q])
        confidence[name] = max(0.0, min(1.0, peak))
        if peak < threshold:
            pixels[name] = None
            continue
        y, x = r + _PeakOffset(m, r, q, 0), q + _PeakOffset(m, r, q, 1)
        pixels[name] = np.array([(x + 0.5) * W / w - 0.5, (y + 0.5) * H / h - 0.5])
    return JointKeypoints(pixels=pixels, confidence=confidence)


def _PeakOffset(m, r, q, axis):
    n = m.shape[axis]
    i = r if axis == 0 else q
    if i == 0 or i == n - 1:
        return 0.0
    at = (lambda k: m[k, q]) if axis == 0 else (lambda k: m[r, k])
    a, b, c = (np.log(max(at(k), 1e-9)) for k in (i - 1, i, i + 1))
    den = a - 2 * b + c
    return float(np.clip(0.5 * (a - c) / den, -0.5, 0.5)) if den < 0 else 0.0


class OpenPoseDetector:
    """OpenPose COCO/BODY_25 Caffe models through ``cv2.dnn`` (weights from the user)."""

    def __init__(self, prototxt: "str | Path", caffemodel: "str | Path", *, model: str = "COCO",
                 side: str = "left", input_height: int = 368, threshold: float = 0.1):
        if model not in OPENPOSE_PARTS:
            raise DrakeUsError(f"Unknown OpenPose model '{model}' (COCO or BODY_25).")
        if side not in ("left", "right"):
            raise DrakeUsError(f"The arm side must be left or right, not '{side}'.")
        for path in (prototxt, caffemodel):
            if not Path(path).is_file():
                raise DrakeUsError(f"The OpenPose model file {path} does not exist.")
        try:
            self._net = cv2.dnn.readNetFromCaffe(str(prototxt), str(caffemodel))
        except cv2.error as e:
            raise DrakeUsError(f"OpenCV could not load the OpenPose model: "
                               f"{str(e).strip().splitlines()[-1]}") from None
        self._channels = OPENPOSE_PARTS[model][side]
        self._input_height = input_height
        self._threshold = threshold

    def Detect(self, color: np.ndarray) -> JointKeypoints:
        """color: (H, W, 3) uint8 RGB -> keypoints in its pixels."""
        H, W = color.shape[:2]
        in_h = self._input_height
        in_w = int(round(in_h * W / H / 8.0)) * 8
        blob = cv2.dnn.blobFromImage(cv2.cvtColor(color, cv2.COLOR_RGB2BGR), 1.0 / 255,
                                     (in_w, in_h), (0, 0, 0), swapRB=False, crop=False)
        self._net.setInput(blob)
        out = self._net.forward()[0]
        return DecodeHeatmaps(out, self._channels, (W, H), threshold=self._threshold)


def ProjectPoints(p_CJ: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """(N, 3) points in camera C (metres, z > 0) -> (N, 2) pixels (u, v)."""
    p = np.atleast_2d(np.asarray(p_CJ, dtype=np.float64))
    return np.stack([intrinsics.fx * p[:, 0] / p[:, 2] + intrinsics.cx,
                     intrinsics.fy * p[:, 1] / p[:, 2] + intrinsics.cy], axis=1)


@dataclasses.dataclass
class SimulatedKeypointConfig:
    """The simulated detector's error model (a sensor model, not a detector)."""

    # Standard deviation of the Gaussian pixel error, per axis, pixels.
    pixel_noise_px: float = 2.0
    # Probability that a joint is missed (pixels None, confidence 0).
    miss_probability: float = 0.0
    # Confidence reported for a detected joint.
    confidence: float = 0.9


class SimulatedKeypointDetector:
    """Projects true joint centres p_CJ (camera C, metres) with pixel noise and misses."""

    def __init__(self, intrinsics: CameraIntrinsics, config: SimulatedKeypointConfig | None = None):
        self._intrinsics = intrinsics
        self._config = config or SimulatedKeypointConfig()

    def Detect(self, p_CJ: dict, rng: np.random.Generator) -> JointKeypoints:
        """p_CJ: name -> (3,) true joint centre in C -> noisy pixels."""
        pixels, confidence = {}, {}
        for name in JOINT_NAMES:
            uv = ProjectPoints(p_CJ[name], self._intrinsics)[0]
            uv = uv + rng.standard_normal(2) * self._config.pixel_noise_px
            missed = rng.random() < self._config.miss_probability
            pixels[name] = None if missed else uv
            confidence[name] = 0.0 if missed else self._config.confidence
        return JointKeypoints(pixels=pixels, confidence=confidence)


def LoadJointsJson(path: "str | Path") -> JointKeypoints:
    """Reads ``{"shoulder": [u, v], "elbow": [u, v], "wrist": [u, v]}`` (+ optional
    ``"confidence": {name: c}``)."""
    path = Path(path)
    try:
        raw = json.loads(path.read_text())
    except FileNotFoundError:
        raise DrakeUsError(f"The joints file {path} does not exist.") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DrakeUsError(f"The joints file {path} is not valid JSON ({e}).") from None
    if not isinstance(raw, dict):
        raise DrakeUsError(f"The joints file {path} must hold an object of joint pixels.")
    pixels = {}
    for name in JOINT_NAMES:
        value = raw.get(name)
        try:
            p = None if value is None else np.asarray(value, dtype=np.float64).reshape(2)
        except (TypeError, ValueError):
            raise DrakeUsError(f"The joint '{name}' in {path} must be [u, v].") from None
        pixels[name] = p
    conf = raw.get("confidence", {})
    confidence = {n: float(conf.get(n, 0.0 if pixels[n] is None else 1.0)) for n in JOINT_NAMES}
    return JointKeypoints(pixels=pixels, confidence=confidence)


def SaveJointsJson(path: "str | Path", keypoints: JointKeypoints) -> None:
    """Writes keypoints in the format :func:`LoadJointsJson` reads."""
    raw = {n: (None if p is None else [float(p[0]), float(p[1])])
           for n, p in keypoints.pixels.items()}
    raw["confidence"] = {n: float(c) for n, c in keypoints.confidence.items()}
    Path(path).write_text(json.dumps(raw, indent=2) + "\n")


@dataclasses.dataclass
class MedialAxisConfig:
    """The detector-free fallback's settings."""

    # Pixels higher than this above the table plane belong to objects, metres.
    min_height_m: float = 0.012
    # Pixels higher than this are not arm (a torso, a bottle), metres.
    max_height_m: float = 0.14
    # Heights are taken above the support under the arm (extraction.SupportHeight): its
    # opening disc's diameter, m (wider than a limb, narrower than a folded towel).
    support_width_m: float = 0.13
    # A support lower than this is the table itself, m.
    support_min_height_m: float = 0.006
    # Pixels whose height changes faster than this per pixel are walls, not arm top, metres.
    max_slope_m_per_px: float = 0.0025
    # The elbow is searched at least this fraction of the axis length away from either end.
    end_fraction: float = 0.15
    # A part beyond the forearm's narrowest point wider than this many times that width is a
    # hand: the wrist is put at the narrowest point.
    hand_width_ratio: float = 1.3


class MedialAxisKeypoints:
    """Elbow at the bend of the depth-segmented arm's medial axis; ends = wrist and shoulder.

    The arm is the largest object on the table within the height band; its skeleton's longest
    path is the medial axis; the elbow is where two straight lines fit the axis best; the thicker
    (higher above the table) of the two parts is the upper arm. The axis ends lie about one radius inside the blob's
    ends. Confidence: 0.5 for every joint (a heuristic, not a detector).
    """

    def __init__(self, intrinsics: CameraIntrinsics, config: MedialAxisConfig | None = None):
        self._intrinsics = intrinsics
        self._config = config or MedialAxisConfig()

    def Detect(self, depth_m: np.ndarray) -> JointKeypoints:
        from scipy import ndimage
        from skimage.morphology import skeletonize

        depth = CleanDepth(depth_m)
        self._intrinsics.CheckImage(depth, "depth image")
        plane = FitTablePlane(depth, self._intrinsics)
        h = BackProject(depth, self._intrinsics) @ plane[:3] + plane[3]
        c = self._config
        # Heights above what the arm rests on: a folded towel under the forearm is wider than
        # the arm and as high as the arm's lowest flank, and would join the arm's blob (and a
        # torso's top or a wide box leave it too).
        px_per_m = self._intrinsics.fx / float(np.nanmedian(depth))
        h_table = h
        h = h_table - SupportHeight(h_table, px_per_m, ArmExtractionConfig(
            support_width_m=c.support_width_m, support_min_height_m=c.support_min_height_m),
            plane[:3])
        blob = (h > c.min_height_m) & (h < c.max_height_m)
        # Walls (a torso's, a box's side seen by a tilted camera) are steep everywhere; an arm
        # only at its rim. Dropping steep pixels parts the arm from whatever it touches. The
        # slope of the height above the table, not above the support: the support steps where
        # the arm crosses a towel's edge, the arm's skin does not.
        gy, gx = np.gradient(h_table)
        with np.errstate(invalid="ignore"):
            blob &= ~(np.hypot(gx, gy) > c.max_slope_m_per_px)  # NaN (dropout) is no wall
        blob = ndimage.binary_fill_holes(blob)
        blob = cv2.morphologyEx(blob.astype(np.uint8), cv2.MORPH_OPEN, np.ones((5, 5), np.uint8))
        n, comp = cv2.connectedComponents(blob)
        if n < 2:
            raise DrakeUsError("No object above the table to find an arm in.")
        sizes = np.bincount(comp.ravel())[1:]
        # The arm is the longest of the few largest objects (boxes and bottles are compact):
        # compare the longest skeleton paths of the four largest.
        best = None
        for label in 1 + np.argsort(sizes)[::-1][:4]:
            if sizes[label - 1] < 0.1 * sizes.max():
                break
            region = ndimage.binary_fill_holes(comp == label)
            pts = np.argwhere(skeletonize(region))  # (row, col)
            if len(pts) < 10:
                continue
            candidate = _LongestPath(pts).astype(np.float64)
            if best is None or len(candidate) > len(best[1]):
                best = (region, candidate)
        if best is None:
            raise DrakeUsError("The objects above the table are too small to be an arm.")
        arm, path = best
        if len(path) < 20:
            raise DrakeUsError("The object above the table is too short to be a bent arm.")
        dist = ndimage.distance_transform_edt(arm)
        width = dist[path[:, 0].astype(int), path[:, 1].astype(int)]
        # The skeleton's last half-width at each end forks towards the blob's corners (and bends
        # where an occluder cuts the blob): leave it out of the line fit.
        trim = int(np.median(width))
        core = slice(trim, len(path) - trim) if len(path) > 4 * trim + 20 else slice(None)
        k = core.start or 0
        k += _BestBend(path[core], max(5, int(c.end_fraction * len(path[core]))))
        # The upper arm is the thicker segment: compare the median skin height along each part
        # (not the widths, which dropout and occluders eat into, nor the ends, which a torso or
        # an occluder may cut).
        top = h[path[:, 0].astype(int), path[:, 1].astype(int)]
        if np.nanmedian(top[:k]) > np.nanmedian(top[k:]):
            path, k = path[::-1], len(path) - 1 - k
        elbow = path[k]
        i_wrist = 0
        # A hand beyond the wrist continues the blob, and the axis's end lies on it: the wrist
        # is where the forearm is narrowest, with the hand widening again past it. Search the
        # distal half of the forearm part, between its widest point and the elbow's end, for the
        # narrowest (smoothed) width; take it when the widest point is clearly wider (a flat
        # hand is about 1.5 times the wrist's width). Not the narrowest point of the whole
        # half: the width tapers to the blob's tip at the axis's very end, with or without a
        # hand, and that tip would always win.
        w_fore = ndimage.uniform_filter1d(dist[path[:k, 0].astype(int),
                                               path[:k, 1].astype(int)], 9)
        half = max(2, k // 2)
        widest = int(np.argmax(w_fore[:half]))
        i = widest + int(np.argmin(w_fore[widest:half]))
        if i > widest and w_fore[widest] > c.hand_width_ratio * w_fore[i]:
            # The narrowest point is the neck where the hand's flank meets the forearm's end;
            # the wrist joint centre lies about one wrist radius inside that end, as the axis's
            # ends lie one radius inside the blob's.
            i_wrist = min(k - 1, i + int(round(w_fore[i])))
        # The skeleton forks towards the corners of a flat-cut end (and an occluder's edge bends
        # it), so an end pixel may lie a radius off the segment's axis, which turns the search
        # path and leaves one flank of the segment's end out: slide each end onto the straight
        # line fitted to its segment's axis (the trimmed core, clear of the bend and the ends).
        wrist = _OntoLine(path[i_wrist], path[i_wrist:k], trim)
        shoulder = _OntoLine(path[-1], path[k:], trim)
        uv = lambda rc: np.array([rc[1], rc[0]])  # noqa: E731
        return JointKeypoints(pixels={"wrist": uv(wrist), "elbow": uv(elbow),
                                      "shoulder": uv(shoulder)},
                              confidence={n: 0.5 for n in JOINT_NAMES})


def _OntoLine(p: np.ndarray, pts: np.ndarray, trim: int) -> np.ndarray:
    """``p`` (2,) projected onto the total-least-squares line of ``pts`` (N, 2) without their
    first and last ``trim`` points (all of them when too few would be left)."""
    core = pts[trim:len(pts) - trim] if len(pts) > 2 * trim + 10 else pts
    if len(core) < 3:
        return p
    c = core.mean(0)
    d = np.linalg.svd(core - c, full_matrices=False)[2][0]
    return c + ((p - c) @ d) * d


def _BestBend(path: np.ndarray, margin: int) -> int:
    """Index splitting ``path`` (N, 2) into the two straight lines that fit it best.

    Total least squares per side from prefix/suffix sums of the moments; the residual of a set is
    its count times the smaller eigenvalue of its 2 x 2 covariance.
    """
    x, y = path[:, 0], path[:, 1]
    m = np.stack([np.ones_like(x), x, y, x * x, y * y, x * y], 1)
    pre = np.cumsum(m, 0)
    suf = np.cumsum(m[::-1], 0)[::-1]

    def Residual(s):
        n = s[:, 0]
        cxx = s[:, 3] / n - (s[:, 1] / n) ** 2
        cyy = s[:, 4] / n - (s[:, 2] / n) ** 2
        cxy = s[:, 5] / n - s[:, 1] * s[:, 2] / n ** 2
        lam = 0.5 * (cxx + cyy) - np.sqrt(0.25 * (cxx - cyy) ** 2 + cxy ** 2)
        return n * np.maximum(lam, 0.0)

    ks = np.arange(margin, len(path) - margin)
    cost = Residual(pre[ks]) + Residual(suf[ks])
    return int(ks[np.argmin(cost)])


def _LongestPath(pts: np.ndarray) -> np.ndarray:
    """Longest shortest path through a skeleton's 8-connected pixels (two BFS sweeps)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import breadth_first_order, shortest_path

    H, W = pts.max(0) + 2
    index = np.full((H + 1, W + 1), -1, np.int64)
    index[pts[:, 0], pts[:, 1]] = np.arange(len(pts))
    rows, cols = [], []
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            if dr == 0 and dc == 0:
                continue
            j = index[pts[:, 0] + dr, pts[:, 1] + dc]  # -1 wraps to the padded border: empty
            ok = j >= 0
            rows.append(np.flatnonzero(ok))
            cols.append(j[ok])
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    g = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(pts), len(pts))).tocsr()
    order = breadth_first_order(g, 0, directed=False, return_predecessors=False)
    d0 = shortest_path(g, indices=order[0], unweighted=True, directed=False)
    a = int(np.argmax(np.where(np.isfinite(d0), d0, -1)))
    da, pred = shortest_path(g, indices=a, unweighted=True, directed=False,
                             return_predecessors=True)
    b = int(np.argmax(np.where(np.isfinite(da), da, -1)))
    chain = [b]
    while chain[-1] != a:
        chain.append(int(pred[chain[-1]]))
    return pts[np.array(chain[::-1])]
