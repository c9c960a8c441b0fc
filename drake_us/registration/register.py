"""The whole registration: atlas (source) path onto a patient's camera cloud (target).

``RegisterArm(source, target, path_S, config)`` checks the inputs, makes the source one-sided,
aligns each segment (alignment.py), deforms the source non-rigidly (nonrigid.py), carries every
path point with the deformation, snaps it onto the target surface and computes probe poses
(probe_poses.py). Source quantities are in the source frame S, everything returned in the
target frame T (the camera's, or the robot base if the cloud was expressed there).
"""

from __future__ import annotations

import dataclasses as dc
import hashlib
import logging
import time

import numpy as np
from scipy.spatial import cKDTree

from drake_us.errors import DrakeUsError
from drake_us.registration.alignment import (AlignSegments, ApplyAlignment, JointPlacement,
                                             PlaceJointsFromSurface, RefineElbowAlongAxes,
                                             SegmentAlignment)
from drake_us.registration.clouds import (CheckCloud, CheckJoints, ClosestPointOnJointLine,
                                          EstimateNormals, LocalPlanes, VoxelDown)
from drake_us.registration.config import RegistrationConfig
from drake_us.registration.nonrigid import (BuildDeformationGraph, DeformationGraph, NonRigidResult,
                                            RegisterNonRigid)
from drake_us.registration.probe_poses import ProbePoses, SnapToSurface

_log = logging.getLogger(__name__)


@dc.dataclass
class ArmCloud:
    """A surface point cloud of an arm with its joints, one frame, metres."""

    points: np.ndarray  # (N, 3)
    joints: dict  # shoulder/elbow/wrist -> (3,)
    normals: np.ndarray | None = None  # (N, 3) outward unit normals, optional


@dc.dataclass
class RegistrationResult:
    """Transferred path in the target frame T.

    Path points that land past the end of the target's visible arm surface are clipped: the
    arrays hold the kept rows only, in input order, and ``kept`` says which input rows they are.
    """

    path_T: np.ndarray  # (K', 3) path points on the target surface, input order, kept rows
    normals_T: np.ndarray  # (K, 3) outward surface normals there
    poses_T: np.ndarray  # (K, 7) X_TP as x, y, z, qw, qx, qy, qz
    initial_path_T: np.ndarray  # (K, 3) the path after the initial alignment only, snapped
    alignments: dict[str, SegmentAlignment]
    nonrigid: NonRigidResult
    converged: bool
    message: str
    seconds: float
    # (K',) indices of the kept input path rows; how many rows were clipped at either end.
    kept: np.ndarray | None = None
    clipped_wrist: int = 0
    clipped_shoulder: int = 0
    # The target joints used (placed from the cloud's evidence) and how they were placed.
    placement: JointPlacement | None = None


def _OrientOutward(p, n, joints):
    axis = ClosestPointOnJointLine(p, joints)
    sign = np.sign(np.einsum("ij,ij->i", p - axis, n))
    sign[sign == 0] = 1.0
    return n * sign[:, None]


def CheckPath(path_S: np.ndarray) -> np.ndarray:
    """Returns the path as a finite (K, 3) float array, K >= 2, or raises DrakeUsError."""
    path = np.asarray(path_S, dtype=float)
    if path.ndim != 2 or path.shape[1] != 3:
        raise DrakeUsError(f"the path must be (K, 3) points x, y, z, got shape {path.shape}.")
    if len(path) < 2:
        raise DrakeUsError("the path needs at least two points.")
    if not np.all(np.isfinite(path)):
        raise DrakeUsError("the path has non-finite coordinates.")
    return path


def PrepareSource(source: ArmCloud, config: RegistrationConfig):
    """Checked, reduced, one-sided source: ``(p (N,3), n (N,3), joints)`` in S."""
    ic = config.input
    p, n = CheckCloud(source.points, "source", min_points=ic.min_points, normals=source.normals)
    joints = CheckJoints(source.joints, "source", p, max_distance_m=ic.max_joint_distance_m)
    p, n, _ = VoxelDown(p, ic.source_voxel_m, n)
    if n is None:
        n = _OrientOutward(p, EstimateNormals(p, 16), joints)
    up = np.asarray(ic.source_up, float)
    if up.shape != (3,) or np.linalg.norm(up) < 1e-9:
        raise DrakeUsError("input.source_up must be a nonzero 3-vector.")
    up /= np.linalg.norm(up)
    keep = n @ up >= np.cos(np.deg2rad(ic.source_visible_max_angle_deg))
    if keep.sum() < ic.min_points:
        raise DrakeUsError(
            f"only {int(keep.sum())} source points face input.source_up {list(up)}: wrong up axis?")
    return p[keep], n[keep], joints


def PrepareTarget(target: ArmCloud, config: RegistrationConfig):
    """Checked, reduced target with outward normals: ``(p, n, joints)`` in T."""
    ic = config.input
    p, _ = CheckCloud(target.points, "target", min_points=ic.min_points)
    joints = CheckJoints(target.joints, "target", p, max_distance_m=ic.max_joint_distance_m)
    p, _, _ = VoxelDown(p, ic.target_voxel_m)
    if len(p) < ic.min_points:
        raise DrakeUsError(f"target cloud has only {len(p)} distinct points after reduction.")
    n = _OrientOutward(p, EstimateNormals(p, 16), joints)
    return p, n, joints


@dc.dataclass(frozen=True)
class PreparedSource:
    """What registration needs of the source and its path alone, in S (``PrepareSourceAndPath``).

    One atlas serves every patient, so this is computed once per atlas, path and config: the
    deformation graph and the source's reduction were about a sixth of a registration's time.
    """

    p: np.ndarray  # (N, 3) reduced, one-sided source points
    n: np.ndarray  # (N, 3) their outward normals
    joints: dict  # shoulder/elbow/wrist -> (3,)
    path: np.ndarray  # (K, 3) the checked path
    path_normals: np.ndarray  # (K, 3) outward source normals at the path points
    graph: DeformationGraph  # built on concat(p, path), the vertices the deformation carries


def PrepareSourceAndPath(source: ArmCloud, path_S: np.ndarray,
                         config: RegistrationConfig) -> PreparedSource:
    """Checks and reduces the source, checks the path lies on it, builds the deformation graph.

    Memoised on the inputs' content (the last few atlases), so RegisterArm on one atlas pays for
    this once per process; call it ahead (RegistrationSystem does, when it is built) to take it
    out of the first registration too. Raises DrakeUsError for bad input.
    """
    key = _SourceKey(source, path_S, config)
    hit = _PREPARED.get(key)
    if hit is not None:
        return hit
    path = CheckPath(path_S)
    pS, nS, jS = PrepareSource(source, config)
    d_path, _ = cKDTree(pS).query(path)
    if d_path.max() > config.input.max_path_distance_m:
        raise DrakeUsError(
            f"path point {int(d_path.argmax())} is {d_path.max() * 1e3:.0f} mm from the source's "
            f"camera-facing surface (limit {config.input.max_path_distance_m * 1e3:.0f} mm): the "
            "path must lie on the source surface, in its frame.")
    _, pn = LocalPlanes(pS, path, 16)
    pn = _OrientOutward(path, pn, jS)
    graph = BuildDeformationGraph(np.concatenate([pS, path]), config.nonrigid)
    # Copies, frozen: the memo shares them between calls, and they may be the caller's own
    # arrays (CheckPath and a zero voxel size pass their input through).
    pS, nS, path, pn = (np.array(a, float) for a in (pS, nS, path, pn))
    jS = {k: np.array(v, float) for k, v in jS.items()}
    for a in (pS, nS, path, pn, *jS.values()):
        a.flags.writeable = False
    prepared = PreparedSource(pS, nS, jS, path, pn, graph)
    if len(_PREPARED) >= _PREPARED_MAX:
        _PREPARED.pop(next(iter(_PREPARED)))
    _PREPARED[key] = prepared
    return prepared


_PREPARED: dict = {}
_PREPARED_MAX = 4


def _SourceKey(source: ArmCloud, path_S, config: RegistrationConfig) -> str:
    h = hashlib.sha1()
    for a in (source.points, source.normals, path_S,
              *(source.joints[k] for k in sorted(source.joints))):
        a = None if a is None else np.ascontiguousarray(a)
        h.update(b"none" if a is None else f"{a.dtype}{a.shape}".encode() + a.tobytes())
    h.update(repr((config.input, config.nonrigid)).encode())
    return h.hexdigest()


def RegisterArm(source: ArmCloud, target: ArmCloud, path_S: np.ndarray,
                config: RegistrationConfig | None = None) -> RegistrationResult:
    """Carries ``path_S`` (K, 3), points on the source surface in S, onto the target.

    Raises DrakeUsError for bad input; a registration that does not converge is returned with
    ``converged`` False and a ``message`` (callers that drive a robot must check it).
    """
    config = config or RegistrationConfig()
    t0 = time.perf_counter()
    src = PrepareSourceAndPath(source, path_S, config)
    pS, nS, jS, path = src.p, src.n, {k: v.copy() for k, v in src.joints.items()}, src.path
    pT, nT, jT = PrepareTarget(target, config)
    tree = cKDTree(pT)
    placement = None
    if config.alignment.place_joints_from_surface:
        placement = PlaceJointsFromSurface(pS, jS, pT, jT, config.alignment)
        jT = placement.joints
    alignments = AlignSegments(pS, jS, pT, jT, config.alignment, n_T=nT)
    alignments = RefineElbowAlongAxes(alignments, pS, jS, tree, config.alignment)
    # The path rides along as extra graph vertices that take no part in the alignment term.
    topo = np.concatenate([pS, path])
    v, vn = ApplyAlignment(topo, jS, alignments, np.concatenate([nS, src.path_normals]),
                           blend_m=config.alignment.elbow_blend_m,
                           bend_radius_m=config.alignment.elbow_bend_radius_m)
    data_mask = np.zeros(len(topo), bool)
    data_mask[: len(pS)] = True
    nr = RegisterNonRigid(v, topo, pT, config.nonrigid, data_mask=data_mask, v_normals=vn,
                          target_normals=nT, graph=src.graph)
    k = config.probe.snap_neighbours
    path_def = nr.deformed[len(pS):] if np.all(np.isfinite(nr.deformed)) else v[len(pS):]
    q, n = SnapToSurface(path_def, pT, jT, k, tree)
    q0, _ = SnapToSurface(v[len(pS):], pT, jT, k, tree)
    keep, c_w, c_s = _InsideVisibleArm(q, pT, jT, config.probe.clip_margin_m)
    message = nr.message
    if c_w or c_s:
        if keep.sum() < 2:
            raise DrakeUsError("the whole path lands past the end of the visible arm surface: "
                               "check the joints and the cloud.")
        where = " and ".join(x for x in (f"{c_w} past the wrist end" if c_w else "",
                                         f"{c_s} past the shoulder end" if c_s else "") if x)
        clip = (f"{c_w + c_s} of {len(q)} path points clipped ({where} of the visible arm "
                "surface)")
        _log.warning("registration: %s", clip)
        message = f"{message}; {clip}"
    q, n, q0 = q[keep], n[keep], q0[keep]
    poses = ProbePoses(q, n, config.probe.smoothing_sigma_m)
    dt = time.perf_counter() - t0
    _log.info("registration: %s (%d rounds, %d iterations, %.2f s)", message, nr.rounds,
              nr.iterations, dt)
    return RegistrationResult(q, n, poses, q0, alignments, nr, nr.converged, message, dt,
                              np.flatnonzero(keep), c_w, c_s, placement)


def _InsideVisibleArm(q: np.ndarray, p_T: np.ndarray, joints: dict, margin_m: float):
    """``(keep (K,) bool, clipped past the wrist, clipped past the shoulder)``: path points ``q``
    farther than ``margin_m`` inside the target surface's ends along the end segments' axes
    (the joint lines), only at the path's two ends (a path does not come back)."""
    keep = np.ones(len(q), bool)
    counts = []
    for far, near in (("wrist", "elbow"), ("shoulder", "elbow")):
        a = joints[far] - joints[near]
        a /= np.linalg.norm(a)
        end = np.percentile((p_T - joints[far]) @ a, 99.9)
        out = (q - joints[far]) @ a > end - margin_m
        # Only a run at the path's end on that side is clipped.
        order = np.arange(len(q)) if far == "shoulder" else np.arange(len(q))[::-1]
        run = np.cumprod(out[order]).astype(bool)
        keep[order[run]] = False
        counts.append(int(run.sum()))
    return keep, counts[0], counts[1]
