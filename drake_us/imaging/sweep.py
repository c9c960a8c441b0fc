"""Probe sweeps over a volunteer: the paper's skin path over an artery, and simulating it to a folder.

``ArterySkinPath`` is the paper's scan trajectory (Sec. IV-A): for each centreline point of the
artery, the nearest skin point, the probe's beam along the inward skin normal and its array across
the scan direction (``drake_us.registration.probe_poses.ProbePoses``). ``SweepPoses`` spaces poses
along a path at the probe's speed and frame rate and presses them into the skin by the depth a
force needs; ``SimulateSweep`` runs the simulator on each and writes a frame folder.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.trajectories import PiecewiseQuaternionSlerp

from drake_us.atlas.pipeline.trajectory import NearestSkinPoints
from drake_us.errors import DrakeUsError
from drake_us.imaging.frame_folder import FrameFolderWriter, ImageGeometry
from drake_us.planning.path import PosesFromArray
from drake_us.registration.probe_poses import ProbePoses


def ArterySkinPath(model, vessel: str = "radial_artery", *, start_m: float = 0.010, end_m: float = 0.005,
                   spacing_m: float = 1.0e-3, smoothing_sigma_m: float = 5.0e-3) -> list[RigidTransform]:
    """Probe poses X_AP on the skin over ``vessel`` of an ArmModel, proximal -> distal (elbow -> wrist).

    ``start_m`` / ``end_m``: how far inside the vessel's ends the path starts and stops (its ends
    run into the elbow crease and past the wrist); ``spacing_m``: centreline sampling.
    """
    centre = model.VesselCenterline(vessel, spacing_m=spacing_m)[::-1, :3]  # proximal -> distal
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(centre, axis=0), axis=1))])
    keep = (arc >= start_m) & (arc <= arc[-1] - end_m)
    if keep.sum() < 2:
        raise DrakeUsError(f"the {vessel} is too short for a sweep.")
    p_AS, n_AS = model.SampleSkin(0.5e-3)
    traj, _ = NearestSkinPoints(centre[keep], p_AS, n_AS)
    # Consecutive centreline points can share a nearest skin point: keep each once.
    p, n = traj[:, :3], traj[:, 3:]
    step = np.concatenate([[1.0], np.linalg.norm(np.diff(p, axis=0), axis=1)])
    p, n = p[step > 1e-6], n[step > 1e-6]
    return PosesFromArray(ProbePoses(p, n, smoothing_sigma_m))


def ReadPosePathCsv(path) -> list[RigidTransform]:
    """A probe-pose path CSV with the header ``x,y,z,qw,qx,qy,qz`` (as ``drake-us register`` writes)."""
    path = Path(path)
    expected = ["x", "y", "z", "qw", "qx", "qy", "qz"]
    try:
        with open(path, newline="") as f:
            rows = [r for r in csv.reader(f) if r]
    except OSError as e:
        raise DrakeUsError(f"cannot read the path {path}: {e.strerror}.") from None
    if not rows or [c.strip().lower() for c in rows[0]] != expected:
        raise DrakeUsError(f"the path {path} must have the header {','.join(expected)}.")
    try:
        data = np.array([[float(v) for v in r] for r in rows[1:]], float)
    except ValueError:
        raise DrakeUsError(f"the path {path} has a row that is not 7 numbers.") from None
    if data.ndim != 2 or data.shape[1] != 7 or len(data) < 2:
        raise DrakeUsError(f"the path {path} needs at least two rows of 7 numbers.")
    if not np.all(np.isfinite(data)) or np.any(np.abs(np.linalg.norm(data[:, 3:], axis=1) - 1) > 1e-3):
        raise DrakeUsError(f"the path {path} has non-finite values or non-unit quaternions.")
    return PosesFromArray(data)


def SweepPoses(path: list[RigidTransform], *, speed_m_s: float, frame_rate_Hz: float,
               press_depth_m: float = 0.0) -> tuple[np.ndarray, list[RigidTransform]]:
    """Frame times t (N,) and poses along ``path`` at ``speed_m_s``, one per frame.

    Positions are interpolated linearly and rotations by slerp along the path's arc length; each
    pose is moved ``press_depth_m`` along its beam (+z of P) into the tissue.
    """
    if not (math.isfinite(speed_m_s) and speed_m_s > 0 and math.isfinite(frame_rate_Hz) and frame_rate_Hz > 0):
        raise DrakeUsError("the sweep speed and frame rate must be positive numbers.")
    p = np.array([X.translation() for X in path])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    if arc[-1] <= 0:
        raise DrakeUsError("the sweep path does not move.")
    n = int(math.floor(arc[-1] / (speed_m_s / frame_rate_Hz))) + 1
    t = np.arange(n) / frame_rate_Hz
    s = np.minimum(t * speed_m_s, arc[-1])
    # Rotations along arc length; repeated arc values (a pure rotation) get a tiny step.
    knots = arc + np.arange(len(arc)) * 1e-12
    slerp = PiecewiseQuaternionSlerp(list(knots), [X.rotation() for X in path])
    out = []
    for si in s:
        R = RotationMatrix(slerp.orientation(float(np.clip(si, knots[0], knots[-1]))))
        pos = np.array([np.interp(si, arc, p[:, k]) for k in range(3)])
        out.append(RigidTransform(R, pos + press_depth_m * R.matrix()[:, 2]))
    return t, out


def SimulateSweep(simulator, times: np.ndarray, poses_A: list[RigidTransform], out_dir, *,
                  X_BA: RigidTransform = RigidTransform(), forces_N=None, progress: bool = True) -> Path:
    """Simulates a frame per pose (X_AP) and writes a frame folder with poses X_BP = X_BA X_AP.

    ``forces_N``: contact force per frame (scalar or (N,)), N; default: from the penetration.
    Writes frames/, masks/ (the target vessel), vessel_ids/, frames.csv, image.json, X_PI.yaml.
    """
    from tqdm import tqdm

    if len(times) != len(poses_A) or len(poses_A) == 0:
        raise DrakeUsError("a sweep needs one time per pose and at least one pose.")
    forces = np.broadcast_to(np.asarray(forces_N if forces_N is not None else np.nan, float), (len(poses_A),))
    geometry = ImageGeometry(width_px=simulator.W, height_px=simulator.H, pixel_spacing_m=[simulator.sx, simulator.sy])
    with FrameFolderWriter(out_dir, geometry, simulator.X_PI) as writer:
        for k in tqdm(range(len(poses_A)), desc="ultrasound", unit="frame", disable=not progress):
            f = forces[k]
            frame = simulator.Simulate(poses_A[k], force_N=None if math.isnan(f) else float(f), noise_seed=k)
            writer.Write(float(times[k]), X_BA @ poses_A[k], frame.image, mask=frame.mask, vessel_ids=frame.vessel_ids)
    return Path(out_dir)
