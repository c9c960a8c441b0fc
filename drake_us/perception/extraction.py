"""The paper's adaptive-threshold arm surface extraction (Jiang et al. 2022, section IV-B).

For each segment (forearm: wrist -> elbow, upper arm: elbow -> shoulder) the search path joins the
two joint pixels; seeds sit on it every ``seed_spacing_px``; from each seed the search runs both
ways along the path normal, one pixel per step, sampling the image value ``I`` (millimetres) at
``P_0 (seed), P_1, ...``. The feature is the paper's Eq. (1),

    f(i) = I^2(P_i) - I^2(P_{i-k}),   k = 2,

and ``P_i`` is the edge once ``f(i) > T_d``. After the first line, the paper's second rule caps the
seed->edge distance: ``L^i <= L^{i-1} + T_l`` (the search stops there and that position is the
edge). All lines of a segment are sampled at once as one ``(seeds, 2, steps)`` array; the second
rule, sequential in ``i``, becomes a cumulative minimum: ``L^i - i T_l = min(e^i - i T_l,
L^{i-1} - (i-1) T_l)``.

Thresholds. The authors' code compared plain depth differences, ``I(P_i) - I(P_{i-k}) > Delta``
with ``Delta`` about 5 mm (forearm) and 9 mm (upper arm), and grew ``L`` by at most one pixel per
seed. The squared form is used here with the threshold that makes the two tests agree at the
line's seed depth ``I_0``: a step of exactly ``Delta`` from ``I_0`` gives
``(I_0 + Delta)^2 - I_0^2``, so ``T_d = 2 I_0 Delta + Delta^2`` (mm^2), per search line (about 9,500 mm^2 for 5 mm at 0.95 m).
``T_l`` = 1 pixel with seeds one pixel apart.

Invalid depth (NaN, 0) neither stops nor triggers the walk: each line is forward-filled with its
last valid sample, only valid samples may be edges, and an edge found just after a run of invalid
samples is placed in the middle of that run. Leaving the image ends the line.

Two modes:

- ``paper``: ``I`` is the depth image in mm, exactly as published. It needs the camera looking
  straight down: a tilted table changes depth across the image, and a flank that meets the table
  without a depth jump is not found.
- ``robust`` (default): a table plane ``n . p + d = 0`` is fitted to the depth cloud (seeded RANSAC
  with least-squares refits) and ``I`` is the *plane-rectified depth* ``-n . p`` (mm): the depth a
  virtual camera at the same place but looking along the table normal would measure, so the
  paper's feature and thresholds run unchanged on height above the table, whatever the tilt.
  The feature still decides where the surface starts to fall away (``f > T_d``), but with k = 2
  and Delta = 5 mm it fires on the arm's own steep flank one to several pixels inside the
  silhouette (worse under noise and tilt; this is what limits the paper mode's IoU). From there
  the walk goes on, up to ``edge_refine_px``, and the edge is the largest single-pixel jump of at
  least 2 Delta (the silhouette), else the first sample on the table (height below
  ``table_height_floor_m``: a flank that a tilted camera sees running down to the table without
  a jump), else the first *rise* of more than 2 Delta over k pixels (a wall: the walk meets a
  box, a bottle or the torso; the arm itself only climbs gently towards its crest). The walk
  never passes the first table sample or rise. Rises and table samples also end a line before
  the feature fires.

Cluttered mode (``cluttered``: for rooms where the arm lies on a towel or in a sleeve) is robust
mode that also takes the height above what the arm rests on, not above the table
(:func:`SupportHeight`: a folded towel under the forearm is "table" for the flank that runs down
onto it), runs the growth rule both ways along the path (one line stopped short no longer
notches the lines after it), ends the upper arm at a sleeve's hem (a step up of the crest along
the path: cloth is not skin) and splits the segments at the elbow's bisector plane in 3D (a
vertical plane through the joint centre estimated on the elbow pixel's ray: under a tilted
camera the skin above the elbow projects off the joint pixel). It is not the scan's default: with
it the 18-case scan table went from 18 completed / 16 within the limits to 16 / 14 (a pose out of
reach, an artery lost), while the registration's figures moved by about their round-off.

Segment masks are filled between the edge points of neighbouring seeds, split at the elbow by the
bisector of the two segment directions (the same split the patient model's links use); invalid
pixels inside stay in the mask (the clouds skip them). The forearm path is continued past the
elbow and the upper-arm path started before it by ``elbow_extension_m`` so that the elbow's outer
corner is covered, and the forearm path starts ``wrist_extension_m`` before the wrist joint centre
(the skin goes on past it). Those extra seeds count, in robust mode, where the seed itself is
above the table, in paper mode within the arm's half width of the joint.
"""

import dataclasses
import logging
import warnings

import cv2
import numpy as np

from drake_us.errors import DrakeUsError
from drake_us.perception.camera import CameraIntrinsics, CleanDepth

_log = logging.getLogger(__name__)

JOINT_NAMES = ("shoulder", "elbow", "wrist")
EXTRACTION_MODES = ("robust", "cluttered", "paper")


@dataclasses.dataclass
class ArmExtractionConfig:
    """Settings of :func:`ExtractArm` (defaults reproduce the authors' values)."""

    # "robust" (feature on plane-rectified depth, table/rise stops), "cluttered" (robust, and
    # what the arm rests on, the growth rule both ways, the sleeve's hem and the 3D elbow split:
    # the module docstring) or "paper" (raw depth).
    mode: str = "robust"
    # Pixel distance k between the two samples of the feature f(i) = I^2(P_i) - I^2(P_{i-k}).
    k: int = 2
    # Plain depth step Delta that marks the forearm's edge, mm (T_d derived from it per line).
    forearm_step_mm: float = 5.0
    # Plain depth step Delta that marks the upper arm's edge, mm.
    upperarm_step_mm: float = 9.0
    # Distance between consecutive seeds on the search path, pixels.
    seed_spacing_px: float = 1.0
    # T_l: the most the seed->edge distance may grow from one seed to the next, pixels.
    growth_limit_px: float = 1.0
    # The longest search from a seed, metres at the seed's depth (an arm is < 0.2 m wide).
    max_half_width_m: float = 0.10
    # How far the forearm path continues past the elbow (and the upper arm's starts before it), m.
    elbow_extension_m: float = 0.03
    # How far the forearm path starts before the wrist joint centre, m: the forearm's skin goes on
    # past the joint centre (the patient model's forearm ends 20 mm past it; a tilted camera sees
    # its end face); registration reads the wrist's position from where the skin ends. Not
    # further: past a real wrist lies the hand (5 cm cost 0.03 of forearm IoU on the cluttered
    # scenes with a hand).
    wrist_extension_m: float = 0.03
    # How far the upper-arm path continues past the shoulder joint pixel, m: a detector's
    # shoulder (the medial axis's end) lies a few centimetres inside the arm's end, and the
    # registration reads the shoulder's position from where the skin ends.
    shoulder_extension_m: float = 0.10
    # Robust mode: how far past the feature's first edge the walk may go on to the silhouette
    # jump, the table or a rise, pixels.
    edge_refine_px: int = 48
    # Cluttered mode: where a joint centre lies on its pixel's ray, as a fraction of the skin's
    # crest height above what it rests on near that pixel: a limb resting on a table has its
    # axis a little under half its top's height (flattened where it rests); used to split the
    # segments at the elbow's bisector plane in 3D.
    joint_height_fraction: float = 0.45
    # Cluttered mode: the crest above a joint is the highest skin this close to its pixel, m: less
    # than the thinnest limb's radius (about 2.5 cm at the wrist), so clutter 12 mm beyond the
    # skin stays out of it, more than a detector's usual offset from the crest.
    joint_crest_radius_m: float = 0.015
    # Cluttered mode: what the arm rests on (a towel under the forearm, the table) is the height's
    # grey opening with a disc this wide, m: wider than any limb seen from above (an upper
    # arm is about 0.1 m across, in a sleeve a little more), narrower than a folded towel.
    support_width_m: float = 0.13
    # Cluttered mode: a support lower than this is the table itself (noise and a slight sag), m.
    support_min_height_m: float = 0.006
    # Cluttered mode: a step up of the upper arm's height (the median across the middle of each
    # search line, hem_band_fraction) by this much along the search path is a sleeve's hem
    # (cloth a few millimetres off the skin), m; the upper arm ends there. Over the largest
    # step a bare arm made (2.0 mm on the 18 station volunteers, 2.8 mm on synthetic arms of
    # other sizes: noise and the skin's own shape); under a 6 mm sleeve's (5.9 mm at the
    # least). A false hem costs most of the upper arm, a missed one a few millimetres of cloth
    # taken for skin, hence nearer the sleeve's side. 0 disables.
    hem_step_m: float = 0.004
    # Cluttered mode: the hem test's height per seed is the median over the middle of its search
    # line, this fraction of the seed->edge distance on either side (the seed pixel alone, on
    # the crest or a flank, was noisy enough to fake a 3.5 mm step on two station volunteers).
    hem_band_fraction: float = 0.4
    # Cluttered mode: the hem test compares the medians of this much path before and after, m.
    hem_window_m: float = 0.012
    # Cluttered mode: no hem is looked for closer than this to the elbow pixel, m (the elbow's
    # rounding into the upper arm, and the detector's elbow may sit a few centimetres off).
    hem_start_m: float = 0.04
    # Robust mode: a sample this close to the table plane is table, metres.
    table_height_floor_m: float = 0.003
    # Robust mode: RANSAC inlier distance of the table plane fit, metres.
    plane_distance_m: float = 0.004
    # Robust mode: RANSAC hypotheses (three random pixels each); 100 find a plane holding a
    # third of the pixels with probability 1 - (1 - 1/27)^100 = 0.98, half of them 0.99999.
    plane_iterations: int = 100
    # Robust mode: pixels each hypothesis is scored on.
    plane_score_points: int = 2000
    # Robust mode: fit the plane to every n-th pixel in both directions.
    plane_stride_px: int = 4
    # Seed for RANSAC so that results repeat.
    plane_seed: int = 0


@dataclasses.dataclass
class SegmentSearch:
    """What the search found on one segment.

    seeds_px: (n, 2) seed pixels (u, v) in search order; t_px: (n,) their position along the path
    from the segment's first joint, pixels (negative before it); normal_px: (2,) unit normal of
    the path (side 0 runs along +normal, side 1 along -normal); half_width_px: (n, 2) seed->edge distance
    per side after both rules, pixels; edge_found: (n, 2) whether the feature (not the growth
    rule, image border or step limit) ended the line; kept: (n,) seeds used for the mask.
    """

    seeds_px: np.ndarray
    t_px: np.ndarray
    normal_px: np.ndarray
    half_width_px: np.ndarray
    edge_found: np.ndarray
    kept: np.ndarray


@dataclasses.dataclass
class ArmExtraction:
    """Result of :func:`ExtractArm`: (H, W) bool masks, per-segment searches, the table plane
    (4,) ``[n, d]`` with ``n . p_C + d = 0`` and ``n`` towards the camera (None in paper mode)."""

    forearm_mask: np.ndarray
    upperarm_mask: np.ndarray
    forearm: SegmentSearch
    upperarm: SegmentSearch
    table_plane_C: np.ndarray | None
    mode: str


def BackProject(depth_m: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """(H, W) depth (metres, NaN invalid) -> (H, W, 3) points p_C in camera C, metres."""
    H, W = depth_m.shape
    u = (np.arange(W, dtype=np.float32) - intrinsics.cx) / intrinsics.fx
    v = (np.arange(H, dtype=np.float32) - intrinsics.cy) / intrinsics.fy
    return np.stack([depth_m * u[None, :], depth_m * v[:, None], depth_m], axis=-1)


def FitTablePlane(depth_m: np.ndarray, intrinsics: CameraIntrinsics,
                  config: ArmExtractionConfig | None = None) -> np.ndarray:
    """RANSAC plane of the table: (4,) ``[n, d]``, ``n . p_C + d = 0``, ``n`` towards the camera.

    Uses every ``plane_stride_px``-th pixel; the table is the dominant plane in a view of an arm
    lying on it. Vectorised RANSAC with a seeded generator (Open3D's multithreaded
    ``segment_plane`` returns slightly different planes run to run, which would make a replayed
    frame give different clouds), then two least-squares refits on the inliers.
    """
    config = config or ArmExtractionConfig()
    s = max(1, config.plane_stride_px)
    p = BackProject(depth_m[::s, ::s], _Strided(intrinsics, s)).reshape(-1, 3)
    p = p[np.isfinite(p[:, 2])].astype(np.float64)
    if len(p) < 100:
        raise DrakeUsError("Too few valid depth pixels to find the table plane.")
    rng = np.random.default_rng(config.plane_seed)
    tri = p[rng.integers(0, len(p), size=(config.plane_iterations, 3))]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-12
    n = n[ok] / norm[ok, None]
    d = -np.einsum("ij,ij->i", n, tri[ok, 0])
    q = p[rng.integers(0, len(p), size=min(len(p), config.plane_score_points))]
    # Broadcast products, not a matrix product: BLAS threads fight on a busy machine.
    dist = q[:, :1] * n[:, 0] + q[:, 1:2] * n[:, 1] + q[:, 2:] * n[:, 2] + d
    scores = np.count_nonzero(np.abs(dist) < config.plane_distance_m, axis=0)
    best = int(np.argmax(scores))
    plane = np.append(n[best], d[best])

    def Distance(plane):
        return p[:, 0] * plane[0] + p[:, 1] * plane[1] + p[:, 2] * plane[2] + plane[3]

    for _ in range(2):
        inl = p[np.abs(Distance(plane)) < config.plane_distance_m]
        if len(inl) < 3:
            break
        c = inl.mean(0)
        normal = np.linalg.svd(inl - c, full_matrices=False)[2][2]
        plane = np.append(normal, -normal @ c)
    inliers = np.abs(Distance(plane)) < config.plane_distance_m
    if plane[3] < 0:  # the camera (origin) must be on the +n side
        plane = -plane
    if inliers.sum() < 0.2 * len(p):
        raise DrakeUsError("No table plane found: fewer than 20% of the depth pixels lie on one "
                           "plane.")
    return plane


def SupportHeight(height_m: np.ndarray, px_per_m: float,
                  config: "ArmExtractionConfig | None" = None,
                  n_C: "np.ndarray | None" = None) -> np.ndarray:
    """(H, W) height of what the arm rests on above the table plane, metres (0 on the table).

    height_m: (H, W) height of each pixel's point above the table plane, metres (NaN invalid);
    px_per_m: pixels per metre at the arm's depth. A folded towel under the forearm (or a board,
    a cushion) lifts the arm off the table, and then the arm's flank runs down onto the towel,
    not the table, and the towel's top is part of the "object above the table". The support is
    the grey opening of the height with a disc wider than any limb (``support_width_m``): a
    limb is narrower and vanishes from it, a towel, a torso or a box wider than the disc
    stays, edges and all (a wall seen obliquely, a ramp in the image, too). At half resolution
    with nearest sampling both ways: a coarser opening, or one brought back to size by
    interpolation, blurs the towel's edge, and the rim it leaves stands above the "support" and
    joins the arm. The disc is an octagon of 3 x 3 steps (a large
    elliptical kernel costs ten times more); the height is median-filtered first, since a
    minimum of noise is biased low. Supports under ``support_min_height_m`` are the table.
    n_C: (3,) the table's unit normal in camera C, when known: a tilted camera sees the table
    foreshortened by about |n_z| along the image direction (n_x, n_y), so a disc on the table
    is an ellipse in the image; the image is stretched back along it before the opening (a
    towel 0.16 m across looks 0.14 m wide at 30 deg).
    """
    config = config or ArmExtractionConfig()
    h = np.where(np.isfinite(height_m), height_m, np.inf).astype(np.float32)
    # Invalid pixels (+inf) neither create a minimum nor, once eroded away, spread.
    h = cv2.medianBlur(h, 5)
    H, W = h.shape
    # One affine warp takes the image to half size (the opening is 4 times cheaper there; the
    # towel's edge moves by a pixel at most, nearest sampling keeps it a step) and, when the
    # table's normal is known, stretches it back along the tilt.
    A = 0.5 * np.eye(2)
    if n_C is not None and np.hypot(n_C[0], n_C[1]) > 0.05:
        c_dir = np.array([n_C[0], n_C[1]]) / np.hypot(n_C[0], n_C[1])
        stretch = 1.0 / max(abs(float(n_C[2])), 0.5)
        A = A @ (np.eye(2) + (stretch - 1.0) * np.outer(c_dir, c_dir))
    corners = np.array([[0, 0], [W, 0], [0, H], [W, H]], float) @ A.T
    lo = corners.min(0)
    size = np.ceil(corners.max(0) - lo).astype(int)
    warp = np.hstack([A, -lo[:, None]]).astype(np.float32)
    # Nearest, not linear: a blurred towel edge would leave a rim above the "support".
    h = cv2.warpAffine(h, warp, (int(size[0]), int(size[1])), flags=cv2.INTER_NEAREST,
                       borderMode=cv2.BORDER_REPLICATE)
    radius = max(1, int(round(0.25 * config.support_width_m * px_per_m)))
    square = np.ones((3, 3), np.uint8)
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    opened = h
    for i in range(radius):
        opened = cv2.erode(opened, square if i % 2 else cross, borderType=cv2.BORDER_REPLICATE)
    for i in range(radius):
        opened = cv2.dilate(opened, square if i % 2 else cross, borderType=cv2.BORDER_REPLICATE)
    opened = cv2.warpAffine(opened, warp, (W, H), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                            borderMode=cv2.BORDER_REPLICATE)
    opened[~np.isfinite(opened)] = 0.0
    opened[opened < config.support_min_height_m] = 0.0
    return opened


def _Strided(intrinsics, s):
    return CameraIntrinsics(width=(intrinsics.width + s - 1) // s,
                            height=(intrinsics.height + s - 1) // s, fx=intrinsics.fx / s,
                            fy=intrinsics.fy / s, cx=intrinsics.cx / s, cy=intrinsics.cy / s)


def CheckJoints(joints_px: dict, intrinsics: CameraIntrinsics) -> dict:
    """Validates ``{"shoulder": (u, v), "elbow": ..., "wrist": ...}`` -> name -> (2,) float."""
    out = {}
    for name in JOINT_NAMES:
        if name not in joints_px or joints_px[name] is None:
            raise DrakeUsError(f"The joint '{name}' is missing; shoulder, elbow and wrist are "
                               "needed.")
        p = np.asarray(joints_px[name], dtype=np.float64).reshape(-1)
        if p.shape != (2,) or not np.all(np.isfinite(p)):
            raise DrakeUsError(f"The joint '{name}' must be a finite pixel [u, v]; got "
                               f"{joints_px[name]!r}.")
        if not (0 <= p[0] <= intrinsics.width - 1 and 0 <= p[1] <= intrinsics.height - 1):
            raise DrakeUsError(
                f"The joint '{name}' at pixel ({p[0]:.1f}, {p[1]:.1f}) is outside the "
                f"{intrinsics.width} x {intrinsics.height} image.")
        out[name] = p
    for a, b in (("wrist", "elbow"), ("elbow", "shoulder")):
        if np.linalg.norm(out[a] - out[b]) < 3.0:
            raise DrakeUsError(f"The {a} and {b} pixels coincide; no search path between them.")
    return out


def _Lines(image, seeds, normal, steps):
    """Samples ``image`` along both normals of every seed: (n, 2, steps) values, inside flags."""
    H, W = image.shape
    i = np.arange(steps, dtype=np.float64)
    signs = np.array([1.0, -1.0])
    P = (seeds[:, None, None, :]
         + (signs[None, :, None, None] * i[None, None, :, None]) * normal[None, None, None, :])
    u = np.rint(P[..., 0]).astype(np.int64)
    v = np.rint(P[..., 1]).astype(np.int64)
    inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    vals = image[np.clip(v, 0, H - 1), np.clip(u, 0, W - 1)]
    return np.where(inside, vals, np.nan), inside


def _EdgeDistances(vals, inside, *, k, step_mm, rise_stops, floor_mm, refine_px=0):
    """First edge per line: (distance e - 1/2 in steps, feature-found flag), both (n, 2)."""
    n, _, M = vals.shape
    valid = np.isfinite(vals)
    idx = np.where(valid, np.arange(M), -1)
    idx = np.maximum.accumulate(idx, axis=-1)
    first_valid = np.argmax(valid, axis=-1)
    idx = np.where(idx < 0, first_valid[..., None], idx)
    filled = np.take_along_axis(vals, idx, axis=-1)
    start = filled[..., 0]
    T = 2.0 * start * step_mm + step_mm * step_mm
    sq = filled * filled
    f = np.full(vals.shape, 0.0)
    f[..., k:] = sq[..., k:] - sq[..., :-k]
    with np.errstate(invalid="ignore"):
        drop = (f > T[..., None]) & valid
        # A rise must be a wall (2 Delta): under a tilted camera the seed lies off the crest and
        # the walk first climbs the arm itself.
        T_rise = 4.0 * start * step_mm + 4.0 * step_mm * step_mm
        rise = (-f > T_rise[..., None]) & valid if rise_stops else np.zeros_like(valid)
        floor = (filled > floor_mm) & valid if floor_mm is not None else np.zeros_like(valid)
    hit = drop | rise | floor
    hit[..., 0] = False
    border = ~inside
    any_hit = hit.any(-1)
    e_hit = np.where(any_hit, np.argmax(hit, -1), M)
    e_border = np.where(border.any(-1), np.argmax(border, -1), M)
    e = np.minimum(e_hit, e_border)
    found = any_hit & (e_hit <= e_border)
    if refine_px > 0:
        # The feature fires on a steep flank before the silhouette (the more so under a tilted
        # camera). A drop edge moves out, within refine_px and no further than the first sample
        # on the table or the first rise, to the largest increase of I when that is a jump of at
        # least 2 Delta (a silhouette; noisy steps on a steep flank reach Delta), else to the
        # first table sample (a flank running down to the table without a jump) or the first
        # rise (a flank running into a box).
        j = np.clip(e[..., None] + np.arange(refine_px + 1), 1, M - 1)
        step = (np.take_along_axis(filled, j, -1) - np.take_along_axis(filled, j - 1, -1))
        stop = np.take_along_axis(rise | floor | border, j, -1)
        before_stop = np.cumsum(stop, -1) - stop == 0
        ok = np.take_along_axis(valid & inside, j, -1) & before_stop
        step = np.where(ok, step, -np.inf)
        k_best = np.argmax(step, -1)[..., None]
        best = np.take_along_axis(j, k_best, -1)[..., 0]
        jump = np.take_along_axis(step, k_best, -1)[..., 0] >= 2.0 * step_mm
        at_stop = stop & before_stop
        first_stop = np.take_along_axis(j, np.argmax(at_stop, -1)[..., None], -1)[..., 0]
        moved = np.where(jump, best, np.where(at_stop.any(-1), first_stop, e))
        ec = np.clip(e, 0, M - 1)[..., None]
        at_e = np.take_along_axis(drop & ~floor & ~rise, ec, -1)[..., 0]
        e = np.where(found & at_e & (e < M), np.maximum(e, moved), e)
    # An edge right after invalid samples: the true edge lies somewhere in that run.
    last_valid = np.take_along_axis(idx, np.clip(e - 1, 0, M - 1)[..., None], -1)[..., 0]
    dist = np.where(found & (last_valid < e - 1), 0.5 * (last_valid + e), e - 0.5)
    no_data = ~valid.any(-1) | ~np.isfinite(start)
    dist = np.where(no_data, np.nan, dist)
    return np.maximum(dist, 0.0), found & ~no_data


def _Growth(dist, limit):
    """The paper's second rule along the seed order: L^i = min(e^i, L^{i-1} + T_l), (n, 2)."""
    d = dist.copy()
    if len(d) == 0:
        return d
    # Lines without data take their predecessor's value (the walk skips them).
    for side in range(2):
        col = d[:, side]
        ok = np.isfinite(col)
        if not ok.any():
            continue
        good = np.where(ok, np.arange(len(col)), -1)
        good = np.maximum.accumulate(good)
        good[good < 0] = np.argmax(ok)
        d[:, side] = col[good]
    ramp = limit * np.arange(len(d), dtype=np.float64)[:, None]
    return np.minimum.accumulate(d - ramp, axis=0) + ramp


def _SearchSegment(image, start, end, *, step_mm, config, px_per_m, before_px, after_px,
                   rise_stops, both_ways, floor_mm):
    """Runs one segment from ``start`` to ``end`` (pixels); extension seeds before/after."""
    path = end - start
    length = float(np.linalg.norm(path))
    d = path / length
    normal = np.array([-d[1], d[0]])
    sp = config.seed_spacing_px
    t_main = np.arange(0.0, length + 1e-9, sp)
    t_after = np.arange(length + sp, length + after_px + 1e-9, sp)
    t_before = -np.arange(sp, before_px + 1e-9, sp)
    steps = int(np.ceil(config.max_half_width_m * px_per_m)) + config.k + 1
    t_all = np.concatenate([t_main, t_after, t_before])
    seeds = start[None] + t_all[:, None] * d[None]
    vals, inside = _Lines(image, seeds, normal, steps)
    dist, found = _EdgeDistances(vals, inside, k=config.k, step_mm=step_mm,
                                 rise_stops=rise_stops, floor_mm=floor_mm,
                                 refine_px=config.edge_refine_px if rise_stops else 0)
    n_main, n_after = len(t_main), len(t_after)
    lim = config.growth_limit_px * sp
    main = _Growth(dist[:n_main + n_after], lim)
    if both_ways:
        # Cluttered mode runs the rule both ways along the path and keeps the wider: one line that
        # stops short (dropout at its edge, a towel's unsupported corner beside it) capped every
        # line after it, regrowing one pixel a seed (notches of 15 px along the forearm), while
        # a leak is still capped from both of its ends.
        back = _Growth(dist[:n_main + n_after][::-1], lim)[::-1]
        main = np.maximum(main, back)
    before = dist[n_main + n_after:]
    if len(before):
        # The extension before the start grows outwards from the first main line.
        before = _Growth(np.concatenate([main[:1], before]), lim)[1:]
    half = np.concatenate([main, before])
    half = np.where(np.isfinite(half), half, 0.0)
    if floor_mm is not None:
        seed_vals = vals[:, 0, 0]
        half[seed_vals >= floor_mm] = 0.0  # a seed on the table spans nothing (NaN: kept)
    # Extension seeds (past the segment's joints) count only while they stay on the arm: in
    # robust mode where the seed itself is above the table (checked above), in paper mode within
    # the arm's half width of the joint (beyond it a seed may lie on the table).
    kept = np.ones(len(t_all), bool)
    if floor_mm is None:
        for sel, ref, beyond in (
                (slice(n_main, n_main + n_after), slice(max(0, n_main - 5), n_main),
                 t_all[n_main:n_main + n_after] - length),
                (slice(n_main + n_after, None), slice(0, min(5, n_main)),
                 -t_all[n_main + n_after:])):
            w = float(np.mean(half[ref])) if half[ref].size else 0.0
            kept[sel] = beyond < 0.95 * w
    kept &= half.sum(1) > 0
    return SegmentSearch(seeds_px=seeds, t_px=t_all, normal_px=normal, half_width_px=half,
                         edge_found=found, kept=kept)


def _HemCut(search: SegmentSearch, height_mm: np.ndarray, *, step_mm: float, window_px: int,
            start_px: float, band_fraction: float) -> None:
    """Drops the seeds from the first hem on (in place): where the skin's height along the
    path, from the segment's first joint on, steps up by ``step_mm`` between the medians of
    the ``window_px`` seeds before and after. A seed's height is the median of height_mm
    ((H, W) height above the table plane, mm, NaN invalid) across the middle of its search
    line, ``band_fraction`` of its seed->edge distance either side. A sleeve is a tube of
    cloth standing off the skin; its hem is a step in the height across the whole limb that
    the skin itself never makes (an upper arm thickens by about a centimetre over its whole
    length)."""
    H, W = height_mm.shape
    reach = band_fraction * search.half_width_px.min(axis=1)  # (n,) pixels
    offsets = np.arange(-int(np.ceil(reach.max(initial=0.0))),
                        int(np.ceil(reach.max(initial=0.0))) + 1)
    q = np.rint(search.seeds_px[:, None, :]
                + offsets[None, :, None] * search.normal_px[None, None, :]).astype(np.int64)
    use = ((q[..., 0] >= 0) & (q[..., 0] < W) & (q[..., 1] >= 0) & (q[..., 1] < H)
           & (np.abs(offsets)[None, :] <= reach[:, None]))
    band = np.full(q.shape[:2], np.nan)
    band[use] = height_mm[q[..., 1][use], q[..., 0][use]]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a line without valid depth: NaN
        h = np.nanmedian(band, axis=1)
    order = np.argsort(search.t_px)
    order = order[search.t_px[order] >= 0.0]
    hs, ts = h[order], search.t_px[order]
    w = max(2, window_px)
    if len(hs) < 2 * w + 1:
        return
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        win = np.lib.stride_tricks.sliding_window_view(hs, w)
        med = np.nanmedian(win, axis=1)  # med[j]: median of hs[j:j + w]
    i = np.arange(w, len(hs) - w)
    jump = med[i + 1] - med[i - w]  # after (i+1 .. i+w) minus before (i-w .. i-1)
    hit = (jump > step_mm) & (ts[i] >= start_px)
    if hit.any():
        # The medians step a few seeds early; the hem is the largest single step near there.
        c = i[np.argmax(hit)]
        filled = np.where(np.isfinite(hs), hs, med[np.clip(np.arange(len(hs)) - w // 2, 0,
                                                            len(med) - 1)])
        j = np.arange(max(0, c - w), min(len(hs) - 1, c + w + 1))
        step = filled[j + 1] - filled[j]
        t_hem = ts[j[int(np.nanargmax(step))] + 1] if np.isfinite(step).any() else ts[c]
        search.kept &= search.t_px < t_hem


def _Polygon(search: SegmentSearch, shape) -> np.ndarray:
    """Fills the region between the left and right edge points of consecutive kept seeds."""
    mask = np.zeros(shape, np.uint8)
    s, n, h = search.seeds_px, search.normal_px, search.half_width_px
    left = s + h[:, :1] * n[None]
    right = s - h[:, 1:] * n[None]
    scale = 16.0  # cv2 fixed point, 4 fractional bits
    kept = np.flatnonzero(search.kept)
    if len(kept) < 2:
        return mask.astype(bool)
    order = kept[np.argsort(search.t_px[kept])]
    quads = np.stack([left[order[:-1]], left[order[1:]], right[order[1:]], right[order[:-1]]], 1)
    quads = np.rint(quads * scale).astype(np.int32)
    # One convex quad per pair of neighbouring seeds (a loop over seeds, not pixels): a single
    # fillPoly of all quads would cancel the pixels on edges that two quads share.
    gap = np.abs(np.diff(search.t_px[order])) <= 1.5 * np.median(np.abs(np.diff(search.t_px)))
    for quad in quads[gap]:
        cv2.fillConvexPoly(mask, quad, 1, lineType=cv2.LINE_8, shift=4)
    return mask.astype(bool)


def _SideOfBisector(shape, elbow, wrist, shoulder) -> np.ndarray:
    """(H, W) True on the forearm side of the elbow bisector."""
    H, W = shape
    u_w = (wrist - elbow) / np.linalg.norm(wrist - elbow)
    u_s = (shoulder - elbow) / np.linalg.norm(shoulder - elbow)
    m = u_w - u_s
    uu = np.arange(W, dtype=np.float32) - elbow[0]
    vv = np.arange(H, dtype=np.float32) - elbow[1]
    return (uu[None, :] * m[0] + vv[:, None] * m[1]) > 0


def _JointCentreC(q, height_m, intrinsics, plane, height_fraction, support_m, radius_px):
    """(3,) estimated joint centre in C for the joint pixel ``q`` (2,): on the pixel's ray, at
    ``height_fraction`` of the way from the support up to the crest of the skin near it (the
    90th percentile of the height above the table within ``radius_px``; None without depth).
    The pixel is the projection of the joint centre, not of the skin above it; a tilted camera
    sees the skin above the centre shifted along the tilt. The crest, not the skin at the pixel:
    a detector's pixel off the crest (on a flank) would put the centre too low."""
    H, W = height_m.shape
    u0, v0 = int(round(q[0])), int(round(q[1]))
    r = max(3, int(round(radius_px)))
    patch = height_m[max(0, v0 - r):v0 + r + 1, max(0, u0 - r):u0 + r + 1]
    patch = patch[np.isfinite(patch)]
    if patch.size == 0:
        return None
    crest = float(np.percentile(patch, 90))
    ray = np.array([(q[0] - intrinsics.cx) / intrinsics.fx, (q[1] - intrinsics.cy) / intrinsics.fy,
                    1.0])
    n, d = plane[:3], plane[3]
    base = 0.0 if support_m is None else float(support_m[min(max(v0, 0), H - 1),
                                                         min(max(u0, 0), W - 1)])
    if not crest > base or abs(n @ ray) < 1e-9:
        return None
    return ray * (base + height_fraction * (crest - base) - d) / (n @ ray)


def _SideOfBisectorPlane(depth_m, intrinsics, plane, joints, height_fraction, support_m,
                         height_m, radius_px):
    """(H, W) True on the forearm side of the elbow bisector plane in 3D, False on the upper
    arm's, None when the joints' depth is missing; pixels without depth: NaN-safe False (the
    caller falls back to the image bisector there, returned as the second value, (H, W) bool
    valid)."""
    p = {name: _JointCentreC(joints[name], height_m, intrinsics, plane, height_fraction,
                             support_m, radius_px)
         for name in JOINT_NAMES}
    if any(v is None for v in p.values()):
        return None, None
    u_w = (p["wrist"] - p["elbow"]) / np.linalg.norm(p["wrist"] - p["elbow"])
    u_s = (p["shoulder"] - p["elbow"]) / np.linalg.norm(p["shoulder"] - p["elbow"])
    m = u_w - u_s
    # A vertical plane (containing the table normal): the joint centres' heights are estimates,
    # and their difference would tilt the plane and shift the split where the skin is highest.
    n = plane[:3]
    m = (m - (m @ n) * n).astype(np.float32)
    P = BackProject(depth_m, intrinsics)
    e = p["elbow"].astype(np.float32)
    with np.errstate(invalid="ignore"):
        dot = (P[..., 0] - e[0]) * m[0] + (P[..., 1] - e[1]) * m[1] + (P[..., 2] - e[2]) * m[2]
    return dot > 0, np.isfinite(dot)


def ExtractArm(depth_m: np.ndarray, intrinsics: CameraIntrinsics, joints_px: dict,
               config: ArmExtractionConfig | None = None, *, clean: bool = True) -> ArmExtraction:
    """Finds the forearm and upper-arm surface in one depth image.

    depth_m: (H, W) metres along +z of camera C (NaN/0/inf invalid); joints_px: ``shoulder``,
    ``elbow``, ``wrist`` -> pixel (u, v). Raises DrakeUsError for input that cannot hold an arm.
    ``clean=False``: ``depth_m`` is already ``CleanDepth``'s output (float32, NaN = invalid).
    """
    config = config or ArmExtractionConfig()
    if config.mode not in EXTRACTION_MODES:
        raise DrakeUsError(f"Unknown extraction mode '{config.mode}' "
                           f"({', '.join(EXTRACTION_MODES)}).")
    robust = config.mode != "paper"
    cluttered = config.mode == "cluttered"
    depth = CleanDepth(depth_m) if clean else depth_m
    intrinsics.CheckImage(depth, "depth image")
    joints = CheckJoints(joints_px, intrinsics)
    valid = np.isfinite(depth)
    if valid.mean() < 0.01:
        raise DrakeUsError("The depth image has (almost) no valid pixels.")
    plane = None
    floor_mm = None
    if config.mode == "paper":
        image = depth * np.float32(1e3)
    else:
        plane = FitTablePlane(depth, intrinsics, config)
        # -n . p_C with p_C = z (x_n, y_n, 1): separable in u and v, one pass over the image.
        a = plane[0] * (np.arange(depth.shape[1]) - intrinsics.cx) / intrinsics.fx
        b = plane[1] * (np.arange(depth.shape[0]) - intrinsics.cy) / intrinsics.fy + plane[2]
        ray = -(a[None, :] + b[:, None]).astype(np.float32) * np.float32(1e3)
        image = depth * ray
        floor_mm = (plane[3] - config.table_height_floor_m) * 1e3
    w, e, s = joints["wrist"], joints["elbow"], joints["shoulder"]
    # Pixels per metre at the arm's depth, from the valid depth around the joints.
    zs = []
    for q in (w, e, s):
        u0, v0 = int(round(q[0])), int(round(q[1]))
        patch = depth[max(0, v0 - 3):v0 + 4, max(0, u0 - 3):u0 + 4]
        zs.append(patch[np.isfinite(patch)])
    zs = np.concatenate(zs)
    if zs.size == 0:
        raise DrakeUsError("No valid depth under the shoulder, elbow and wrist pixels.")
    px_per_m = intrinsics.fx / float(np.median(zs))
    support_m = None
    if cluttered:
        # The search runs on the height above what the arm rests on (a towel under the forearm
        # lifts it off the table): the support's top plays the table's part in the floor rule,
        # and the flank that runs down onto it ends there instead of walking on to its edge.
        height_table_mm = plane[3] * 1e3 - image
        support_m = SupportHeight(height_table_mm * np.float32(1e-3), px_per_m, config,
                                  plane[:3])
        image = image + support_m * np.float32(1e3)
    ext_px = config.elbow_extension_m * px_per_m
    common = dict(config=config, px_per_m=px_per_m, rise_stops=robust, both_ways=cluttered,
                  floor_mm=floor_mm)
    fore = _SearchSegment(image, w, e, step_mm=config.forearm_step_mm,
                          before_px=config.wrist_extension_m * px_per_m,
                          after_px=ext_px, **common)
    upper = _SearchSegment(image, e, s, step_mm=config.upperarm_step_mm, before_px=ext_px,
                           after_px=config.shoulder_extension_m * px_per_m, **common)
    if cluttered and config.hem_step_m > 0:
        # A sleeve on the upper arm is not skin (the probe cannot scan through it, and the
        # registration must not fit the atlas's skin to cloth standing off it): the upper arm
        # ends at the hem. The first centimetres from the elbow are left out: the elbow's
        # sphere rounds into the upper arm there.
        _HemCut(upper, height_table_mm, step_mm=config.hem_step_m * 1e3,
                window_px=int(round(config.hem_window_m * px_per_m)),
                start_px=config.hem_start_m * px_per_m,
                band_fraction=config.hem_band_fraction)
    side = _SideOfBisector(depth.shape, e, w, s)
    if cluttered:
        # The truth (the patient model's links) splits at the bisector plane through the joint
        # centre; under a tilted camera the skin above the elbow projects a centimetre or so off
        # the joint pixel, so the image bisector through it hands a band of upper arm to the
        # forearm (or back). Split in 3D where the depth allows.
        side_3d, known = _SideOfBisectorPlane(depth, intrinsics, plane, joints,
                                              config.joint_height_fraction, support_m,
                                              height_table_mm * np.float32(1e-3),
                                              config.joint_crest_radius_m * px_per_m)
        if side_3d is not None:
            side = np.where(known, side_3d, side)
    # Invalid pixels inside the outline stay in the masks (the clouds skip them).
    fore_mask = _Polygon(fore, depth.shape) & side
    upper_mask = _Polygon(upper, depth.shape) & ~side
    if robust:
        height = plane[3] * 1e3 - image
        on_arm = ~(height <= config.table_height_floor_m * 1e3)  # NaN (invalid) stays
        fore_mask &= on_arm
        upper_mask &= on_arm
    min_px = 0.02 * px_per_m * 0.02 * px_per_m  # a 2 cm x 2 cm patch
    for name, m, search in (("forearm", fore_mask, fore), ("upper arm", upper_mask, upper)):
        found = search.edge_found[search.kept].mean() if search.kept.any() else 0.0
        if found < 0.3:
            raise DrakeUsError(f"No {name} found under the joints: only {100 * found:.0f}% of "
                               "the search lines met an edge (is there an arm at those pixels?).")
        if m.sum() < min_px:
            raise DrakeUsError(f"No {name} found under the joints: the search found "
                               f"{int(m.sum())} pixels (is there an arm at those pixels?).")
    _log.debug("extract-arm %s: %d forearm / %d upper-arm pixels, %.0f px per m", config.mode,
               fore_mask.sum(), upper_mask.sum(), px_per_m)
    return ArmExtraction(forearm_mask=fore_mask, upperarm_mask=upper_mask, forearm=fore,
                         upperarm=upper, table_plane_C=plane, mode=config.mode)


def MaskIoU(mask: np.ndarray, truth: np.ndarray) -> float:
    """Intersection over union of two boolean masks (1.0 when both are empty)."""
    union = np.logical_or(mask, truth).sum()
    return 1.0 if union == 0 else float(np.logical_and(mask, truth).sum() / union)


def ElbowSideHalf(shape, elbow_px, shoulder_px) -> np.ndarray:
    """(H, W) True where a pixel projects onto the elbow->shoulder path at <= half its length."""
    H, W = shape
    d = np.asarray(shoulder_px, float) - np.asarray(elbow_px, float)
    uu = np.arange(W, dtype=np.float64)[None, :] - elbow_px[0]
    vv = np.arange(H, dtype=np.float64)[:, None] - elbow_px[1]
    return (uu * d[0] + vv * d[1]) / (d @ d) <= 0.5
