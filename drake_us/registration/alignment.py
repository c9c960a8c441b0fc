"""Initial alignment per arm segment (the paper's Sec. IV-C.1), vectorised numpy.

For each segment (upper arm, forearm) the source is carried onto the target by an affine map
``x -> c_T + F_T diag(s) F_S^T (x - c_S)``: ``F_S`` / ``F_T`` are the segments' PCA axes (the
first along the segment, signed proximal to distal; the third is the cross-section's thin axis,
signed towards the camera-facing side from the surface's own bulge), ``c`` the segment's
landmark (joint) midpoint, and ``s`` the ratio of the target's to the source's extents along the
axes. The atlas arm is straight, so its joints fix no roll about the arm axis; the roll comes from
the surface. An optional rigid point-to-plane ICP then removes the joint-detection error.
"""

from __future__ import annotations

import dataclasses as dc
import logging

import numpy as np
from scipy.spatial import cKDTree

from drake_us.errors import DrakeUsError
from drake_us.registration.clouds import (SEGMENTS, EstimateNormals, SegmentLabels, SplitPlane,
                                          VoxelDown)
from drake_us.registration.config import AlignmentConfig

_log = logging.getLogger(__name__)

_SEGMENT_JOINTS = {"upperarm": ("shoulder", "elbow"), "forearm": ("elbow", "wrist")}


@dc.dataclass
class SegmentAlignment:
    """Affine map of one segment: ``x_T = M[:3, :3] @ x_S + M[:3, 3]``; axes and scales for reports."""

    name: str
    M: np.ndarray  # (4, 4) affine, source frame -> target frame
    scales: np.ndarray  # (3,) along the source's PCA axes
    F_S: np.ndarray  # (3, 3) source PCA axes (columns)
    F_T: np.ndarray  # (3, 3) target PCA axes (columns)


def _SurfaceAxes(p: np.ndarray, p_prox: np.ndarray, p_dist: np.ndarray) -> np.ndarray:
    """PCA frame (columns) of a one-sided segment surface: along, across, towards the seen side."""
    c = p.mean(axis=0)
    d = p - c
    _, vec = np.linalg.eigh(d.T @ d)
    a1 = vec[:, 2]
    if a1 @ (p_dist - p_prox) < 0:
        a1 = -a1
    a3 = vec[:, 0]
    # The seen side bulges towards the camera: in (across, thin) coordinates the surface is
    # h ~ a + c w^2 with c < 0 when a3 points at the camera. Fit c by least squares.
    a2 = np.cross(a3, a1)
    w = d @ a2
    h = d @ a3
    A = np.stack([np.ones_like(w), w, w * w], axis=1)
    coef, *_ = np.linalg.lstsq(A, h, rcond=None)
    if coef[2] > 0:
        a3 = -a3
    a2 = np.cross(a3, a1)
    return np.stack([a1, a2, a3], axis=1)


def _Core(p: np.ndarray, joints: dict, seg: str, config: AlignmentConfig,
          exclusion_m: float | None = None) -> np.ndarray:
    """The segment's points farther than elbow_exclusion_m from the elbow along its own axis.

    The cut is perpendicular to the segment (an oblique cut, like the elbow's bisector plane of a
    bent arm, would remove more of one side and tilt the PCA axes), then voxel-averaged.
    """
    e = joints["elbow"]
    x = config.elbow_exclusion_m if exclusion_m is None else exclusion_m
    if seg == "upperarm":
        d = e - joints["shoulder"]
        keep = (p - e) @ (d / np.linalg.norm(d)) < -x
    else:
        d = joints["wrist"] - e
        keep = (p - e) @ (d / np.linalg.norm(d)) > x
    core = p[keep] if keep.sum() >= 50 else p
    return VoxelDown(core, config.axes_voxel_m)[0]


def _Extents(p: np.ndarray, F: np.ndarray, percentile: float) -> np.ndarray:
    q = p @ F
    lo = np.percentile(q, percentile, axis=0)
    hi = np.percentile(q, 100.0 - percentile, axis=0)
    return np.maximum(hi - lo, 1e-6)


def _RigidIcp(src: np.ndarray, tgt: np.ndarray, tgt_n: np.ndarray, tree: cKDTree,
              iterations: int, max_d: float):
    """Point-to-plane rigid ICP (damped Gauss-Newton); returns (R, t) applied after src."""
    # Rotations are taken about the source centroid so the normal equations stay well scaled.
    c0 = src.mean(axis=0)
    R = np.eye(3)
    t = c0.copy()  # x = R (src - c0) + t
    src0 = src - c0
    for _ in range(iterations):
        x = src0 @ R.T + t
        d, j = tree.query(x, distance_upper_bound=max_d)
        ok = np.isfinite(d)
        if ok.sum() < 30:
            break
        xs, q, n = x[ok], tgt[j[ok]], tgt_n[j[ok]]
        r = np.einsum("ij,ij->i", xs - q, n)
        J = np.concatenate([np.cross(xs - t, n), n], axis=1)
        H = J.T @ J
        H += 1e-6 * np.trace(H) * np.eye(6)
        delta = -np.linalg.solve(H, J.T @ r)
        w, dt = delta[:3], delta[3:]
        th = np.linalg.norm(w)
        if th > 1e-12:
            k = w / th
            K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
            dR = np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K
        else:
            dR = np.eye(3)
        R = dR @ R
        t = t + dt
        if th < 1e-5 and np.linalg.norm(dt) < 1e-6:
            break
    # x = R src + (t - R c0)
    return R, t - R @ c0


@dc.dataclass
class JointPlacement:
    """The target's joints after weighing the detected ones against the cloud's own evidence
    (PlaceJointsFromSurface); positions in the target frame, metres."""

    joints: dict  # shoulder/elbow/wrist -> (3,), the placed joints
    detected: dict  # the joints as given
    # Along-axis shifts (m) applied to each joint and which evidence moved it.
    shift_m: dict
    evidence: dict
    # Along-axis coordinates of the target cloud's ends relative to the placed joints (m, > 0
    # beyond the joint): how far the visible surface reaches past the shoulder and the wrist.
    visible_past_wrist_m: float
    visible_past_shoulder_m: float


def _LineFit(p: np.ndarray, toward: np.ndarray):
    """(centroid, unit direction signed along ``toward``) of the points' principal axis."""
    c = p.mean(axis=0)
    d = p - c
    _, vec = np.linalg.eigh(d.T @ d)
    a = vec[:, 2]
    return c, (a if a @ toward >= 0 else -a)


def _OutlineAxis(p: np.ndarray, a: np.ndarray, up: np.ndarray, slice_m: float = 0.01):
    """``(point, direction)`` of a segment's axis in the arm's plane from its outline: the
    midpoint between the seen surface's two sides (2nd and 98th percentiles across the axis) in
    slices along ``a``. Unlike the surface's centroid it does not move towards whichever flank
    the camera sees more of. None when fewer than three slices hold enough points."""
    w = np.cross(up, a)
    w /= np.linalg.norm(w)
    t = p @ a
    k = np.floor((t - t.min()) / slice_m).astype(int)
    centres = []
    for i in np.unique(k):
        s = k == i
        if s.sum() < 20:
            continue
        q = p[s]
        lo, hi = np.percentile(q @ w, [2.0, 98.0])
        centres.append((q @ a).mean() * a + 0.5 * (lo + hi) * w + (q @ up).mean() * up)
    if len(centres) < 3:
        return None
    return _LineFit(np.asarray(centres), a)


def _Fuse(detected: float, evidence: float | None, sigma_joint: float, sigma_ev: float):
    """Inverse-variance mean of a detected coordinate and the cloud's evidence (None: none)."""
    if evidence is None or not np.isfinite(evidence):
        return detected
    w = sigma_joint ** 2 / (sigma_joint ** 2 + sigma_ev ** 2)
    return detected + w * (evidence - detected)


def _VisibleEnd(p: np.ndarray, origin: np.ndarray, a: np.ndarray, bin_m: float = 2e-3) -> float:
    """Along ``a`` from ``origin``, where the surface ``p`` ends (m): the far edge of the last
    ``bin_m`` slice that still holds a quarter of the typical slice count of the outer 6 cm (a
    density edge, so an end cap, a few stray points or how densely a cloud was sampled move it
    by no more than a slice)."""
    t = (p - origin) @ a
    hi = float(t.max())
    edges = np.arange(hi - 0.06, hi + bin_m, bin_m)
    if len(edges) < 4:
        return hi
    counts, _ = np.histogram(t, edges)
    ref = np.median(counts[counts > 0]) if np.any(counts > 0) else 0
    full = np.flatnonzero(counts >= 0.25 * ref)
    return float(edges[full[-1] + 1]) if len(full) else hi


def PlaceJointsFromSurface(p_S: np.ndarray, joints_S: dict, p_T: np.ndarray, joints_T: dict,
                           config: AlignmentConfig, *, rounds: int = 3) -> JointPlacement:
    """Places the target's joints along the arm from the cloud's evidence, weighed against the
    detected joints (about a centimetre off).

    * Elbow: where the two segments' surface axes (principal axes of their parts away from the
      elbow, cut perpendicular to the fitted axes themselves, re-fitted ``rounds`` times: a cut
      square to a detected joint line that is off by a degree or two would tilt the fit) cross;
      its along-axis uncertainty is ``joint_line_sigma_m / sin(bend)``, so a nearly straight arm
      keeps the detected elbow.
    * Wrist and shoulder: the visible surface's end along the segment axis (_VisibleEnd) minus
      the source's own end-to-joint distance (the atlas's skin reaches as far past its joints),
      uncertainty ``joint_end_sigma_m``; an end that would move the joint by more than
      ``joint_end_gate_m`` is taken as a cut (the view or an occluder), not the arm's end.

    Each estimate is fused with the detected coordinate by inverse variance
    (``joint_detection_sigma_m``); across the arm the joints stay (the surface already places the
    segments there). ``p_S``, ``joints_S``: the one-sided source (straight atlas), exact joints.
    """
    sj = config.joint_detection_sigma_m
    det = {k: np.asarray(v, float) for k, v in joints_T.items()}
    jT = {k: v.copy() for k, v in det.items()}
    evidence = {"shoulder": "detected", "elbow": "detected", "wrist": "detected"}
    shift = {k: 0.0 for k in jT}
    a_u = det["elbow"] - det["shoulder"]
    a_f = det["wrist"] - det["elbow"]
    a_u, a_f = a_u / np.linalg.norm(a_u), a_f / np.linalg.norm(a_f)
    x = config.elbow_exclusion_m
    up_T = fo_T = None
    last = None  # the last round's crossing from the detected elbow (upper arm, forearm), m
    for _ in range(max(1, rounds)):
        e = jT["elbow"]
        b = a_u + a_f  # bisector plane normal through the elbow: < 0 upper arm, > 0 forearm
        side = (p_T - e) @ b
        up_T, fo_T = p_T[side <= 0], p_T[side > 0]
        cu = up_T[(up_T - e) @ a_u < -x]
        cf = fo_T[(fo_T - e) @ a_f > x]
        if len(cu) < 50 or len(cf) < 50:
            break
        cu, cf = VoxelDown(cu, config.axes_voxel_m)[0], VoxelDown(cf, config.axes_voxel_m)[0]
        m_u, a_u = _LineFit(cu, a_u)
        m_f, a_f = _LineFit(cf, a_f)
        # The crossing in the plane the arm lies in (normal: the seen side's bulge direction,
        # the thin axis of both cores): the upper arm's surface lies higher than the forearm's,
        # and a 3D closest point of the two tilted lines would mix that height into the
        # along-axis position.
        up = (_SurfaceAxes(cu, det["shoulder"], det["elbow"])[:, 2]
              + _SurfaceAxes(cf, det["elbow"], det["wrist"])[:, 2])
        up /= np.linalg.norm(up)
        P = np.eye(3) - np.outer(up, up)
        for which, pts in (("u", cu), ("f", cf)):
            fit = _OutlineAxis(pts, a_u if which == "u" else a_f, up)
            if fit is not None:
                if which == "u":
                    m_u, a_u = fit
                else:
                    m_f, a_f = fit
        pu, pf = P @ a_u, P @ a_f
        pu, pf = pu / np.linalg.norm(pu), pf / np.linalg.norm(pf)
        cp = float(pu @ pf)
        # The bend in that plane (the segments' tilts towards the table, from their taper, are
        # no bend); below joint_min_bend_deg the crossing says little and the detected elbow
        # stays.
        sin_b = np.sqrt(max(0.0, 1.0 - cp * cp))
        if sin_b <= np.sin(np.deg2rad(config.joint_min_bend_deg)):
            break
        # m_u + s pu ~ m_f + t pf within the plane. The detected elbow is compared in that
        # plane too: the joint lies below the seen surface that the lines run on, and along
        # a segment that tilts towards the table (the forearm, by about 10 deg as it tapers)
        # that depth would read as a slide along the 3D axis (3-4 mm at the elbow).
        w0 = P @ (m_u - m_f)
        s_b, t_b = np.linalg.solve(np.array([[1.0, -cp], [cp, -1.0]]), [-(w0 @ pu), -(w0 @ pf)])
        s_d = (P @ (det["elbow"] - m_u)) @ pu
        t_d = (P @ (det["elbow"] - m_f)) @ pf
        off = np.array([s_b - s_d, t_b - t_d])  # the crossing from the detected elbow
        _log.debug("elbow crossing %.1f / %.1f mm from the detected elbow along the upper arm / "
                   "forearm (bend %.0f deg)", *(1e3 * off), np.rad2deg(np.arcsin(sin_b)))
        if np.abs(off).max() > config.joint_bend_gate_m:
            break  # the crossing is far from the detected elbow: a bad fit, not the elbow
        if last is not None and np.abs(off - last).max() > config.joint_round_gate_m:
            # Re-cut at the new elbow, a good fit moves by a millimetre or so; one that runs
            # off (a cut or short segment whose core changes with the cut) keeps the last.
            break
        last = off
        sb = config.joint_line_sigma_m / sin_b
        ds = _Fuse(s_d, s_b, sj, sb) - s_d
        dt = _Fuse(t_d, t_b, sj, sb) - t_d
        # The move d within the plane with d . pu = ds and d . pf = dt; the elbow's depth
        # stays as detected.
        xy = np.linalg.solve(np.array([[1.0, cp], [cp, 1.0]]), [ds, dt])
        d = xy[0] * pu + xy[1] * pf
        jT["elbow"] = det["elbow"] + d
        shift["elbow"] = float(np.linalg.norm(d))
        evidence["elbow"] = f"bend ({np.rad2deg(np.arcsin(sin_b)):.0f} deg)"
    if up_T is None or len(up_T) < 50 or len(fo_T) < 50:
        return JointPlacement(jT, det, shift, evidence, np.nan, np.nan)
    lab_S = SegmentLabels(p_S, joints_S)
    past = {}
    for name, pts_T, a_T, seg in (("wrist", fo_T, a_f, 1), ("shoulder", up_T, -a_u, 0)):
        e_S = joints_S["elbow"]
        b_S = joints_S[name] - e_S
        L_S = np.linalg.norm(b_S)
        end_S = _VisibleEnd(p_S[lab_S == seg], e_S, b_S / L_S) - L_S
        end_T = _VisibleEnd(pts_T, jT["elbow"], a_T)
        L_det = (det[name] - jT["elbow"]) @ a_T
        L_end = end_T - end_S
        L = L_det
        if abs(L_end - L_det) <= config.joint_end_gate_m:
            L = _Fuse(L_det, L_end, sj, config.joint_end_sigma_m)
            evidence[name] = "visible end"
        jT[name] = det[name] + (L - L_det) * a_T
        shift[name] = float(L - L_det)
        past[name] = float(end_T - L)
    if evidence["elbow"] == "detected":
        # No bend to read the elbow from. On a (nearly) straight arm a detector's elbow has
        # nothing to go on either (joint_straight_elbow_sigma_m); the atlas's own proportion
        # of the shoulder -> wrist length is the better prior there (joint_ratio_sigma_m).
        S, W = jT["shoulder"], jT["wrist"]
        d = W - S
        L = np.linalg.norm(d)
        d /= L
        l_u = np.linalg.norm(joints_S["elbow"] - joints_S["shoulder"])
        l_f = np.linalg.norm(joints_S["wrist"] - joints_S["elbow"])
        t_det = (det["elbow"] - S) @ d
        bent = np.sqrt(max(0.0, 1.0 - float(a_u @ a_f) ** 2)) > np.sin(
            np.deg2rad(config.joint_min_bend_deg))
        s_det = sj if bent else config.joint_straight_elbow_sigma_m
        w = config.joint_ratio_sigma_m ** 2 / (config.joint_ratio_sigma_m ** 2 + s_det ** 2)
        t = t_det + (1.0 - w) * (L * l_u / (l_u + l_f) - t_det)
        jT["elbow"] = det["elbow"] + (t - t_det) * d
        shift["elbow"] = float(t - t_det)
        evidence["elbow"] = "proportion" if not bent else "detected + proportion"
    return JointPlacement(jT, det, shift, evidence, past["wrist"], past["shoulder"])


def AlignSegments(p_S: np.ndarray, joints_S: dict, p_T: np.ndarray, joints_T: dict,
                  config: AlignmentConfig, *, n_T: np.ndarray | None = None
                  ) -> dict[str, SegmentAlignment]:
    """Per-segment initial alignment of a one-sided source onto a one-sided target.

    Args:
        p_S: (N, 3) source points (camera-facing part), source frame, m.
        joints_S: source joints (shoulder, elbow, wrist), source frame.
        p_T: (M, 3) target points, target frame, m.
        joints_T: target joints, target frame.
        n_T: optional (M, 3) target normals (for the ICP; estimated if None).
    Returns:
        ``{"upperarm": SegmentAlignment, "forearm": SegmentAlignment}``.
    """
    lab_S = SegmentLabels(p_S, joints_S)
    lab_T = SegmentLabels(p_T, joints_T)
    geo = {}
    for k, seg in enumerate(SEGMENTS):
        prox, dist = _SEGMENT_JOINTS[seg]
        s_pts = p_S[lab_S == k]
        t_pts = p_T[lab_T == k]
        if len(s_pts) < 50 or len(t_pts) < 50:
            raise DrakeUsError(
                f"the {seg} has too few points ({len(s_pts)} source, {len(t_pts)} target) between "
                "its joints: check the joints and the cloud.")
        # Axes and centroids from the segment's part away from the elbow (where the bent target
        # and the straight source differ), on a coarse voxel grid so that the sampling density
        # of either cloud does not tilt the axes.
        s_core = _Core(s_pts, joints_S, seg, config)
        t_core = _Core(t_pts, joints_T, seg, config)
        F_S = _SurfaceAxes(s_core, joints_S[prox], joints_S[dist])
        F_T = _SurfaceAxes(t_core, joints_T[prox], joints_T[dist])
        c_S = 0.5 * (joints_S[prox] + joints_S[dist])
        c_T = 0.5 * (joints_T[prox] + joints_T[dist])
        m_S, m_T = s_core.mean(axis=0), t_core.mean(axis=0)
        if config.centre_across_from_surface:
            # Detected joints are off by about a centimetre; across the segment the surface
            # fixes the position better: overlay the one-sided segments' centroids across the
            # axis, keep the landmarks' overlay along it.
            a_S, a_T = F_S[:, 0], F_T[:, 0]
            c_S = m_S + ((c_S - m_S) @ a_S) * a_S
            c_T = m_T + ((c_T - m_T) @ a_T) * a_T
        if config.scale_by_bounding_box:
            # Across the segment: extents of the cores. Along it: of the whole segment up to a
            # cut through the elbow perpendicular to the segment (not the oblique bisector).
            pct = config.extent_percentile
            sc = _Extents(t_core, F_T, pct) / _Extents(s_core, F_S, pct)
            if config.along_axis_from_joints:
                # Along the segment: the joints' distance along the axes (joints placed from
                # the cloud's evidence, PlaceJointsFromSurface), so that path points land at
                # the atlas's fraction of the segment.
                sc[0] = (((joints_T[dist] - joints_T[prox]) @ F_T[:, 0])
                         / ((joints_S[dist] - joints_S[prox]) @ F_S[:, 0]))
            else:
                sc[0] = (_Extents(_Core(t_pts, joints_T, seg, config, 0.0), F_T, pct)[0]
                         / _Extents(_Core(s_pts, joints_S, seg, config, 0.0), F_S, pct)[0])
            if config.thin_axis_like_wide_axis:
                sc[2] = sc[1]
            sc = np.clip(sc, config.min_scale, config.max_scale)
        else:
            sc = np.ones(3)
        geo[seg] = dict(k=k, s_pts=s_pts, t_pts=t_pts, F_S=F_S, F_T=F_T, c_S=c_S, c_T=c_T,
                        m_S=m_S, m_T=m_T, s=sc)
    out = {}
    for seg, g in geo.items():
        F_S, F_T, sc = g["F_S"], g["F_T"], g["s"]
        L = F_T @ np.diag(sc) @ F_S.T
        M = np.eye(4)
        M[:3, :3] = L
        M[:3, 3] = g["c_T"] - L @ g["c_S"]
        if config.icp_iterations > 0:
            t_pts = g["t_pts"]
            tree = cKDTree(t_pts)
            tn = EstimateNormals(t_pts, 16, tree) if n_T is None else n_T[lab_T == g["k"]]
            x = g["s_pts"] @ L.T + M[:3, 3]
            R, t = _RigidIcp(x, t_pts, tn, tree, config.icp_iterations, config.icp_max_distance_m)
            M2 = np.eye(4)
            M2[:3, :3] = R
            M2[:3, 3] = t
            M = M2 @ M
        _log.debug("segment %s scales %s", seg, sc)
        out[seg] = SegmentAlignment(seg, M, sc, F_S, F_T)
    return out


def RefineElbowAlongAxes(alignments: dict[str, SegmentAlignment], p_S: np.ndarray,
                         joints_S: dict, tree_T: cKDTree, config: AlignmentConfig
                         ) -> dict[str, SegmentAlignment]:
    """Slides each segment along its own target axis so that the bent elbow fits the surface.

    The landmark overlay places the segments along their axes by the detected joints, which are
    off by about a centimetre; where the arm bends, such a slide shows as a misfit of the elbow
    region's surface. Searches a grid of slides (coarse, then fine around the best) of the upper
    arm and forearm maps along their axes, scoring the mean clipped distance of the source's
    elbow region (within elbow_search_region_m of the elbow, mapped with the fillet) to the
    target. Returns updated copies; a straight target or a zero range leaves them unchanged.
    """
    half = config.elbow_search_m
    if half <= 0:
        return alignments
    Mu, Mf = alignments["upperarm"].M, alignments["forearm"].M
    d = joints_S["wrist"] - joints_S["shoulder"]
    d /= np.linalg.norm(d)
    a_u = Mu[:3, :3] @ d
    a_f = Mf[:3, :3] @ d
    a_u /= np.linalg.norm(a_u)
    a_f /= np.linalg.norm(a_f)
    if abs(a_u @ a_f) > np.cos(np.deg2rad(config.elbow_search_min_bend_deg)):
        return alignments  # nearly straight: a slide hardly changes the fit, noise would decide
    sigma = (p_S - joints_S["elbow"]) @ d
    pts = p_S[np.abs(sigma) < config.elbow_search_region_m]
    if len(pts) < 100:
        return alignments
    clip = 0.01

    def Score(du, df):
        Mu2, Mf2 = Mu.copy(), Mf.copy()
        Mu2[:3, 3] += du * a_u
        Mf2[:3, 3] += df * a_f
        q = _FilletMap(pts, joints_S, Mu2, Mf2, config.elbow_bend_radius_m)
        if q is None:
            q = np.where((((pts - joints_S["elbow"]) @ d) <= 0)[:, None],
                         pts @ Mu2[:3, :3].T + Mu2[:3, 3], pts @ Mf2[:3, :3].T + Mf2[:3, 3])
        dist, _ = tree_T.query(q, distance_upper_bound=clip)
        return float(np.mean(np.minimum(dist, clip)))

    best = (0.0, 0.0)
    for step, span in ((half / 2, half), (half / 8, half / 4)):
        grid = np.arange(-span, span + 1e-12, step)
        cands = [(best[0] + x, best[1] + y) for x in grid for y in grid]
        scores = [Score(*c) for c in cands]
        best = cands[int(np.argmin(scores))]
    out = {}
    for seg, shift, a in (("upperarm", best[0], a_u), ("forearm", best[1], a_f)):
        al = alignments[seg]
        M = al.M.copy()
        M[:3, 3] += shift * a
        out[seg] = SegmentAlignment(seg, M, al.scales, al.F_S, al.F_T)
    _log.debug("elbow slides %.1f mm (upper arm), %.1f mm (forearm)", best[0] * 1e3, best[1] * 1e3)
    return out


def _Rotate(v: np.ndarray, k: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues: rotates rows of v (N, 3) about unit axis k by angle (N,)."""
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    return v * c + np.cross(k, v) * s + np.outer(v @ k, k) * (1 - c)


def _FilletMap(points, joints_S, Mu, Mf, bend_radius_m):
    """Positions of source points mapped through a bent elbow, or None if it does not apply.

    The straight source's axis (shoulder -> wrist) is bent onto the target's two segment axes
    joined by a circular fillet of radius ``bend_radius_m`` tangent to both (soft tissue bends
    round the elbow rather than folding at a point). A point at axial distance sigma from the
    elbow inside the fillet's span |sigma| <= t = r tan(phi / 2) is slid to the span's end along
    the axis, mapped by that segment's affine, and rotated about the fillet's centre by its share
    of the bend angle phi; the two ends' results are blended by a smoothstep so the map is
    continuous even when the two segment maps disagree at the elbow.
    """
    S, E, W = joints_S["shoulder"], joints_S["elbow"], joints_S["wrist"]
    d = W - S
    d /= np.linalg.norm(d)
    du = (E - S) / np.linalg.norm(E - S)
    if du @ d < np.cos(np.deg2rad(10.0)):
        return None  # the source itself is bent: blend skinning instead
    u_dir = Mu[:3, :3] @ d
    f_dir = Mf[:3, :3] @ d
    u_dir /= np.linalg.norm(u_dir)
    f_dir /= np.linalg.norm(f_dir)
    k = np.cross(u_dir, f_dir)
    sphi = np.linalg.norm(k)
    phi = float(np.arctan2(sphi, u_dir @ f_dir))
    if phi < np.deg2rad(2.0):
        return None
    k /= sphi
    t = bend_radius_m * np.tan(0.5 * phi)
    t = min(t, 0.4 * min(np.linalg.norm(E - S), np.linalg.norm(W - E)))
    sigma = (points - E) @ d
    out = np.where((sigma <= 0)[:, None], points @ Mu[:3, :3].T + Mu[:3, 3],
                   points @ Mf[:3, :3].T + Mf[:3, 3])
    arc = np.abs(sigma) < t
    if not np.any(arc):
        return out
    p, sg = points[arc], sigma[arc]
    lam = (sg + t) / (2 * t)
    n_u = f_dir - (f_dir @ u_dir) * u_dir
    n_u /= np.linalg.norm(n_u)
    n_f = -u_dir + (u_dir @ f_dir) * f_dir
    n_f /= np.linalg.norm(n_f)
    q_u = (p - (sg + t)[:, None] * d) @ Mu[:3, :3].T + Mu[:3, 3]
    O_u = (E - t * d) @ Mu[:3, :3].T + Mu[:3, 3] + bend_radius_m * n_u
    from_u = O_u + _Rotate(q_u - O_u, k, lam * phi)
    q_f = (p + (t - sg)[:, None] * d) @ Mf[:3, :3].T + Mf[:3, 3]
    O_f = (E + t * d) @ Mf[:3, :3].T + Mf[:3, 3] + bend_radius_m * n_f
    from_f = O_f + _Rotate(q_f - O_f, k, -(1.0 - lam) * phi)
    w = lam * lam * (3 - 2 * lam)
    out[arc] = (1 - w)[:, None] * from_u + w[:, None] * from_f
    return out


def ApplyAlignment(points: np.ndarray, joints_S: dict, alignments: dict[str, SegmentAlignment],
                   normals: np.ndarray | None = None, *, blend_m: float = 0.0,
                   bend_radius_m: float = 0.0):
    """Maps source points (and normals) by their segments' affines; returns ``(p, n or None)``.

    With ``bend_radius_m`` > 0 and a straight source, positions near the elbow follow a circular
    fillet (see _FilletMap). Otherwise, within ``blend_m`` of the source's elbow bisector plane
    the two maps are blended linearly (smoothstep weight on the signed distance), as linear
    blend skinning bends a limb. Normals are always blended that way, then re-estimated by the
    caller where it matters.
    """
    e, b = SplitPlane(joints_S)
    sd = (points - e) @ b  # > 0 on the upper arm
    if blend_m > 0:
        x = np.clip(0.5 + 0.5 * sd / blend_m, 0.0, 1.0)
        w_up = x * x * (3 - 2 * x)
    else:
        w_up = (sd > 0).astype(float)
    Mu, Mf = alignments["upperarm"].M, alignments["forearm"].M
    p = None
    if bend_radius_m > 0:
        p = _FilletMap(points, joints_S, Mu, Mf, bend_radius_m)
    if p is None:
        pu = points @ Mu[:3, :3].T + Mu[:3, 3]
        pf = points @ Mf[:3, :3].T + Mf[:3, 3]
        p = w_up[:, None] * pu + (1 - w_up[:, None]) * pf
    n = None
    if normals is not None:
        nu = normals @ np.linalg.inv(Mu[:3, :3])  # inverse transpose for normals
        nf = normals @ np.linalg.inv(Mf[:3, :3])
        nu /= np.linalg.norm(nu, axis=1, keepdims=True)
        nf /= np.linalg.norm(nf, axis=1, keepdims=True)
        n = w_up[:, None] * nu + (1 - w_up[:, None]) * nf
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return p, n
