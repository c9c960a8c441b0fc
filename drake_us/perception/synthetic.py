"""Synthetic RGB-D scenes of a bent arm on a table, rendered in numpy (tests and benchmarks).

Not a renderer replacement: the simulated station renders with Drake's ``RgbdSensor``. This
module exists so that the extraction can be tested with known ground truth on scenes a real room
offers and the station may not: a camera tilted up to 30 deg, boxes, bottles and a towel beside
the arm, a folded towel under the forearm, a sleeve over part of the upper arm, a torso block at
the shoulder, the hand beyond the wrist.

Geometry, in table frame T (origin on the table top below the shoulder joint centre, +z up, +x
from the shoulder towards the elbow, i.e. T = arm frame A): the upper arm and forearm are tapered
cylinders joined by spheres at the shoulder and elbow; their axes sit ``(1 - sink_fraction) r``
above the table, so each segment is flattened where it rests (soft tissue), and the flank meets the table at an
angle instead of a tangent. Surfaces are sampled densely (``sample_spacing_m``, finer than a
pixel's footprint) and z-buffered into the image; the table top and the floor are intersected
exactly per pixel. The forearm ends ``wrist_margin_m`` past the wrist with a flat cut (the hand is
optional, labelled apart). Segment labels follow the elbow bisector plane, the same split the
patient model's ``upperarm``/``forearm`` links use.

A folded towel under the forearm (``towel_under_m`` thick) lifts the wrist and hand by its
thickness (the elbow stays on the table, so the forearm slopes up); the skin inside the towel is
hidden (soft tissue on a soft fold). A sleeve (``sleeve_fraction``) is a cloth tube
``sleeve_thickness_m`` wider than the skin from the shoulder (and over it) to a hem part way to
the elbow. Its pixels are labelled ``LABEL_SLEEVE``, not upper arm: a clinician's arm surface is
skin the probe can be put on, and a probe cannot scan through a sleeve, nor should the
registration fit the atlas's skin to cloth that stands off it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from drake_us.perception.camera import CameraIntrinsics, DepthNoiseModel, KinectNfovUnbinned

# Label values of the synthetic label image.
LABEL_BACKGROUND = 0
LABEL_FOREARM = 1
LABEL_UPPERARM = 2
LABEL_HAND = 3
LABEL_TORSO = 4
LABEL_CLUTTER = 5
LABEL_SLEEVE = 6


@dataclasses.dataclass
class SyntheticArmScene:
    """A bent arm on a table seen by a camera; SI units, frame T (see the module docstring)."""

    # Elbow angle, degrees (180 = straight); the forearm bends towards +y.
    elbow_deg: float = 140.0
    # Shoulder-to-elbow joint distance, m.
    upperarm_length_m: float = 0.30
    # Elbow-to-wrist joint distance, m.
    forearm_length_m: float = 0.26
    # Skin radius at the shoulder, m.
    radius_shoulder_m: float = 0.045
    # Skin radius at the elbow, m.
    radius_elbow_m: float = 0.037
    # Skin radius at the wrist, m.
    radius_wrist_m: float = 0.026
    # How much of each radius is flattened against the table (0 = a cylinder touching it).
    sink_fraction: float = 0.2
    # Camera distance from the point it looks at, m.
    camera_distance_m: float = 0.95
    # Angle between the optical axis and the table normal, degrees.
    camera_tilt_deg: float = 0.0
    # Azimuth of the tilt about the table normal, degrees.
    camera_azimuth_deg: float = 90.0
    # The forearm's skin ends this far past the wrist joint centre with a flat cut, m (the patient
    # model's wrist_margin); a hand, when added, starts there.
    wrist_margin_m: float = 0.02
    # Add the hand beyond the wrist.
    hand: bool = False
    # Add a torso block at the shoulder.
    torso: bool = False
    # Thickness of a folded towel under the forearm, m (0 = none; a folded hand towel is
    # 10-30 mm). It reaches from towel_start_fraction of the forearm (from the elbow) to past
    # the hand.
    towel_under_m: float = 0.0
    # Where along the forearm the towel under it starts, as a fraction from the elbow.
    towel_start_fraction: float = 0.3
    # A sleeve covers the upper arm from the shoulder to this fraction of the way to the elbow
    # (0 = none; a pushed-up sleeve ends part way down the upper arm).
    sleeve_fraction: float = 0.0
    # How much wider than the skin the sleeve is, radially, m (cloth and the air under it).
    sleeve_thickness_m: float = 0.006
    # Number of clutter objects (boxes, bottles, a towel) beside the arm.
    num_clutter: int = 0
    # Smallest horizontal gap between clutter and the arm's skin, m.
    clutter_gap_m: float = 0.012
    # Random seed for clutter placement.
    seed: int = 0
    # Surface sampling spacing for the z-buffer, m (well below a pixel's ~1.9 mm footprint).
    sample_spacing_m: float = 0.0008


@dataclasses.dataclass
class SyntheticFrame:
    """A rendered scene: depth (H, W) float32 metres (NaN invalid), labels (H, W) uint8,
    joints_px: name -> (2,) pixel (u, v), p_CJ: name -> (3,) joint centres in camera C, metres,
    X_CT: (4, 4) table frame T in camera C."""

    depth_m: np.ndarray
    labels: np.ndarray
    joints_px: dict
    p_CJ: dict
    X_CT: np.ndarray
    intrinsics: CameraIntrinsics


def _Unit(v):
    return v / np.linalg.norm(v)


def _Basis(axis):
    """Two unit vectors orthogonal to ``axis``."""
    helper = np.array([0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = _Unit(np.cross(axis, helper))
    return u, np.cross(axis, u)


def _TaperedCylinder(a, b, ra, rb, ds):
    axis = b - a
    length = np.linalg.norm(axis)
    axis = axis / length
    u, v = _Basis(axis)
    t = np.linspace(0.0, 1.0, max(2, int(length / ds)))
    phi = np.linspace(0.0, 2 * np.pi, max(8, int(2 * np.pi * max(ra, rb) / ds)), endpoint=False)
    T, PHI = np.meshgrid(t, phi, indexing="ij")
    r = ra + (rb - ra) * T
    return (a + (length * T)[..., None] * axis + r[..., None] * (
        np.cos(PHI)[..., None] * u + np.sin(PHI)[..., None] * v)).reshape(-1, 3)


def _Sphere(c, r, ds, scale=(1.0, 1.0, 1.0), R=np.eye(3)):
    reach = r * max(scale)
    n = max(50, int(4 * np.pi * reach * reach / ds / ds))
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    theta = np.pi * (1 + 5 ** 0.5) * i
    rho = np.sqrt(1 - z * z)
    unit = np.stack([rho * np.cos(theta), rho * np.sin(theta), z], axis=1)
    return c + (unit * r * np.asarray(scale)) @ R.T


def _Disc(c, normal, r, ds):
    u, v = _Basis(normal)
    rr = np.sqrt(np.linspace(0, 1, max(3, int(r / ds))))[:, None] * r
    phi = np.linspace(0, 2 * np.pi, max(8, int(2 * np.pi * r / ds)), endpoint=False)[None]
    return c + (rr * np.cos(phi)).reshape(-1, 1) * u + (rr * np.sin(phi)).reshape(-1, 1) * v


def _Box(lo, hi, ds):
    """Top and four side faces of an axis-aligned box [lo, hi]."""
    pts = []
    xs = np.arange(lo[0], hi[0] + ds, ds)
    ys = np.arange(lo[1], hi[1] + ds, ds)
    zs = np.arange(lo[2], hi[2] + ds, ds)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    pts.append(np.stack([X.ravel(), Y.ravel(), np.full(X.size, hi[2])], 1))
    for x in (lo[0], hi[0]):
        Y, Z = np.meshgrid(ys, zs, indexing="ij")
        pts.append(np.stack([np.full(Y.size, x), Y.ravel(), Z.ravel()], 1))
    for y in (lo[1], hi[1]):
        X, Z = np.meshgrid(xs, zs, indexing="ij")
        pts.append(np.stack([X.ravel(), np.full(X.size, y), Z.ravel()], 1))
    return np.concatenate(pts)


def _Bottle(c_xy, r, h, ds):
    side = _TaperedCylinder(np.array([c_xy[0], c_xy[1], 0.0]), np.array([c_xy[0], c_xy[1], h]),
                            r, r, ds)
    rr = np.sqrt(np.linspace(0, 1, max(3, int(r / ds))))[:, None] * r
    phi = np.linspace(0, 2 * np.pi, max(8, int(2 * np.pi * r / ds)), endpoint=False)[None]
    top = np.stack([c_xy[0] + (rr * np.cos(phi)).ravel(), c_xy[1] + (rr * np.sin(phi)).ravel(),
                    np.full(rr.size * phi.size, h)], 1)
    return np.concatenate([side, top])


def _OrientedBox(c, R, half, ds):
    """Top and four side faces of a box centred at ``c`` (3,), axes ``R`` (3, 3) columns, half
    extents ``half`` (3,), bottom face left out (it rests on the table)."""
    lo, hi = -np.asarray(half), np.asarray(half)
    return _Box(lo, hi, ds) @ R.T + c


def _InOrientedBox(p, c, R, half):
    q = (p - c) @ R
    return np.all(np.abs(q) <= np.asarray(half), axis=1)


def _ArmJoints(scene):
    s = scene
    beta = np.radians(180.0 - s.elbow_deg)
    c = 1.0 - s.sink_fraction
    shoulder = np.array([0.0, 0.0, c * s.radius_shoulder_m])
    elbow = np.array([s.upperarm_length_m, 0.0, c * s.radius_elbow_m])
    d = np.array([np.cos(beta), np.sin(beta), 0.0])
    wrist = elbow + s.forearm_length_m * d
    wrist[2] = c * s.radius_wrist_m + s.towel_under_m
    return shoulder, elbow, wrist


def _SegmentDistanceXY(p_xy, a, b):
    ab = b[:2] - a[:2]
    t = np.clip(((p_xy - a[:2]) @ ab) / (ab @ ab), 0, 1)
    return np.linalg.norm(p_xy - (a[:2] + t[..., None] * ab), axis=-1)


def ArmSurfacePoints(scene: SyntheticArmScene):
    """Samples every surface of the scene: (p_TS (N, 3), labels (N,) uint8)."""
    s, ds = scene, scene.sample_spacing_m
    shoulder, elbow, wrist = _ArmJoints(s)
    wrist_end = wrist + s.wrist_margin_m * _Unit(wrist - elbow)
    arm = np.concatenate([
        _TaperedCylinder(shoulder, elbow, s.radius_shoulder_m, s.radius_elbow_m, ds),
        _TaperedCylinder(elbow, wrist, s.radius_elbow_m, s.radius_wrist_m, ds),
        _TaperedCylinder(wrist, wrist_end, s.radius_wrist_m, s.radius_wrist_m, ds),
        _Disc(wrist_end, _Unit(wrist_end - wrist), s.radius_wrist_m, ds),
        _Sphere(shoulder, s.radius_shoulder_m, ds), _Sphere(elbow, s.radius_elbow_m, ds)])
    u_w, u_s = _Unit(wrist - elbow), _Unit(shoulder - elbow)
    arm_labels = np.where((arm - elbow) @ (u_w - u_s) > 0, LABEL_FOREARM, LABEL_UPPERARM)
    d = _Unit(np.array([wrist[0] - elbow[0], wrist[1] - elbow[1], 0.0]))
    R_TD = np.column_stack([d, np.cross([0, 0, 1.0], d), [0, 0, 1.0]])  # along the forearm
    extra_points, extra_labels = [], []
    towel_box = None
    if s.towel_under_m > 0:
        # From towel_start_fraction of the forearm to 0.22 m past the wrist (under the hand),
        # 0.16 m across (a hand towel folded in four).
        x0 = s.towel_start_fraction * s.forearm_length_m
        x1 = s.forearm_length_m + 0.22
        half = np.array([0.5 * (x1 - x0), 0.08, 0.5 * s.towel_under_m])
        c = elbow.copy()
        c[2] = 0.0
        c = c + (0.5 * (x0 + x1)) * d + np.array([0, 0, half[2]])
        towel = _OrientedBox(c, R_TD, half, ds)
        towel_box = (c, R_TD, half)
        inside = _InOrientedBox(arm, c, R_TD, half)
        arm, arm_labels = arm[~inside], arm_labels[~inside]
        extra_points.append(towel)
        extra_labels.append(np.full(len(towel), LABEL_CLUTTER, np.uint8))
    if s.sleeve_fraction > 0:
        hem = shoulder + s.sleeve_fraction * (elbow - shoulder)
        r_hem = s.radius_shoulder_m + s.sleeve_fraction * (s.radius_elbow_m - s.radius_shoulder_m)
        t = s.sleeve_thickness_m
        sleeve = np.concatenate([
            _TaperedCylinder(shoulder, hem, s.radius_shoulder_m + t, r_hem + t, ds),
            _Sphere(shoulder, s.radius_shoulder_m + t, ds)])
        # The hem's end face: the annulus between the skin and the cloth.
        hem_face = _Disc(hem, _Unit(elbow - shoulder), r_hem + t, ds)
        hem_face = hem_face[np.linalg.norm(hem_face - hem, axis=1) >= r_hem]
        sleeve = np.concatenate([sleeve, hem_face])
        # The skin inside the sleeve is hidden by it from every camera; drop it so that no
        # sample leaks through the sampling gaps.
        covered = ((arm - shoulder) @ _Unit(elbow - shoulder)
                   < s.sleeve_fraction * np.linalg.norm(elbow - shoulder))
        arm, arm_labels = arm[~covered], arm_labels[~covered]
        extra_points.append(sleeve)
        extra_labels.append(np.full(len(sleeve), LABEL_SLEEVE, np.uint8))
    points = [arm, *extra_points]
    labels = [arm_labels.astype(np.uint8), *extra_labels]
    if s.hand:
        R = R_TD
        hand_c = wrist_end + 0.075 * d
        hand_c[2] = 0.016 + s.towel_under_m
        hand = _Sphere(hand_c, 1.0, ds, scale=(0.085, 0.042, 0.02), R=R)
        if towel_box is not None:  # the palm sinks into the fold as the forearm does
            hand = hand[~_InOrientedBox(hand, *towel_box)]
        points.append(hand)
        labels.append(np.full(len(hand), LABEL_HAND, np.uint8))
    if s.torso:
        torso = _Box(np.array([-0.36, -0.22, 0.0]), np.array([-0.035, 0.22, 0.17]), ds * 1.5)
        points.append(torso)
        labels.append(np.full(len(torso), LABEL_TORSO, np.uint8))
    rng = np.random.default_rng(s.seed)
    placed = 0
    attempts = 0
    while placed < s.num_clutter and attempts < 500:
        attempts += 1
        kind = ("box", "bottle", "towel")[placed % 3]
        c_xy = np.array([rng.uniform(-0.05, 0.62), rng.uniform(-0.25, 0.40)])
        if kind == "box":
            half = rng.uniform(0.025, 0.06, size=2)
            height = rng.uniform(0.03, 0.10)
        elif kind == "bottle":
            half = np.full(2, rng.uniform(0.025, 0.04))
            height = rng.uniform(0.12, 0.22)
        else:
            half = np.array([rng.uniform(0.08, 0.12), rng.uniform(0.05, 0.08)])
            height = rng.uniform(0.012, 0.025)
        reach = np.linalg.norm(half) if kind != "bottle" else half[0]
        gap = min(_SegmentDistanceXY(c_xy, shoulder, elbow) - s.radius_shoulder_m,
                  _SegmentDistanceXY(c_xy, elbow, wrist + 0.17 * d) - s.radius_elbow_m) - reach
        if gap < s.clutter_gap_m or c_xy[0] - reach < -0.03:
            continue
        if towel_box is not None:
            # Clear of the towel under the forearm too (an object on its fold would stand on it,
            # not on the table).
            q = np.abs((np.array([*c_xy, 0.0]) - towel_box[0]) @ towel_box[1])[:2]
            outside = np.linalg.norm(np.maximum(q - towel_box[2][:2], 0.0))
            if outside - reach < s.clutter_gap_m:
                continue
        if kind == "bottle":
            pts = _Bottle(c_xy, half[0], height, ds)
        else:
            pts = _Box(np.array([*(c_xy - half), 0.0]), np.array([*(c_xy + half), height]), ds)
        points.append(pts)
        labels.append(np.full(len(pts), LABEL_CLUTTER, np.uint8))
        placed += 1
    p = np.concatenate(points)
    lab = np.concatenate(labels)
    keep = p[:, 2] >= 0.0
    return p[keep], lab[keep]


def CameraPose(scene: SyntheticArmScene) -> np.ndarray:
    """(4, 4) X_TC: the camera looking at the arm's middle from the scene's distance and tilt."""
    shoulder, elbow, wrist = _ArmJoints(scene)
    target = np.array([(shoulder[0] + elbow[0] + wrist[0]) / 3, (elbow[1] + wrist[1]) / 3, 0.0])
    th, ps = np.radians(scene.camera_tilt_deg), np.radians(scene.camera_azimuth_deg)
    p_TC = target + scene.camera_distance_m * np.array(
        [np.sin(th) * np.cos(ps), np.sin(th) * np.sin(ps), np.cos(th)])
    z = _Unit(target - p_TC)
    hint = np.array([0.0, 1.0, 0.0])
    y = _Unit(hint - (hint @ z) * z) if abs(hint @ z) < 0.99 else _Unit(np.cross(z, [1.0, 0, 0]))
    x = np.cross(y, z)
    X = np.eye(4)
    X[:3, :3] = np.column_stack([x, y, z])
    X[:3, 3] = p_TC
    return X


def RenderSyntheticArm(scene: SyntheticArmScene, *, intrinsics: CameraIntrinsics | None = None,
                       noise: DepthNoiseModel | None = None,
                       rng: np.random.Generator | None = None) -> SyntheticFrame:
    """Renders the scene's ideal depth and labels, then applies ``noise`` when given."""
    K = intrinsics or KinectNfovUnbinned()
    X_TC = CameraPose(scene)
    X_CT = np.linalg.inv(X_TC)
    H, W = K.height, K.width
    # Table top (a finite rectangle) and the floor 0.75 m below, exact per pixel ray.
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    ray_C = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], -1)
    ray_T = ray_C @ X_TC[:3, :3].T
    o = X_TC[:3, 3]
    depth = np.full((H, W), np.inf)
    for height, table in ((0.0, True), (-0.75, False)):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (height - o[2]) / ray_T[..., 2]
        hit = o + t[..., None] * ray_T
        ok = t > 0
        if table:
            ok &= (hit[..., 0] > -0.55) & (hit[..., 0] < 0.85) & (hit[..., 1] > -0.45) & (
                hit[..., 1] < 0.65)
        depth = np.where(ok & (t < depth), t, depth)  # ray_C has z = 1, so t is the depth
    labels = np.zeros((H, W), np.uint8)
    p_TS, lab = ArmSurfacePoints(scene)
    p_CS = p_TS @ X_CT[:3, :3].T + X_CT[:3, 3]
    z = p_CS[:, 2]
    front = z > 0.05
    p_CS, z, lab = p_CS[front], z[front], lab[front]
    uu = np.round(K.fx * p_CS[:, 0] / z + K.cx).astype(np.int64)
    vv = np.round(K.fy * p_CS[:, 1] / z + K.cy).astype(np.int64)
    inside = (uu >= 0) & (uu < W) & (vv >= 0) & (vv < H)
    flat = vv[inside] * W + uu[inside]
    z, lab = z[inside], lab[inside]
    order = np.lexsort((z, flat))
    flat, z, lab = flat[order], z[order], lab[order]
    first = np.ones(len(flat), bool)
    first[1:] = flat[1:] != flat[:-1]
    flat, z, lab = flat[first], z[first], lab[first]
    closer = z < depth.ravel()[flat]
    depth.ravel()[flat[closer]] = z[closer]
    labels.ravel()[flat[closer]] = lab[closer]
    shoulder, elbow, wrist = _ArmJoints(scene)
    joints_px, p_CJ = {}, {}
    for name, p in (("shoulder", shoulder), ("elbow", elbow), ("wrist", wrist)):
        pc = X_CT[:3, :3] @ p + X_CT[:3, 3]
        p_CJ[name] = pc
        joints_px[name] = np.array([K.fx * pc[0] / pc[2] + K.cx, K.fy * pc[1] / pc[2] + K.cy])
    depth = depth.astype(np.float32)
    depth[~np.isfinite(depth)] = np.nan
    if noise is not None:
        depth = noise.Apply(depth, rng if rng is not None else np.random.default_rng(scene.seed))
    return SyntheticFrame(depth_m=depth, labels=labels, joints_px=joints_px, p_CJ=p_CJ,
                          X_CT=X_CT, intrinsics=K)
