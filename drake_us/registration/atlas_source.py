"""The default source: the atlas arm (volunteer V1, straight) and its scan path.

Built from the anatomical model (``drake_us.atlas.anatomy``) in well under a second, so nothing
is cached. The scan path is the paper's (Sec. IV-A): the skin point straight above each centreline
point of the brachial and radial arteries (the nearest upward-facing skin point in the table
plane), from ``upper_arm_start_fraction`` of the upper arm down across the elbow to the wrist.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from drake_us.errors import DrakeUsError
from drake_us.registration.clouds import SegmentLabels
from drake_us.registration.config import RegistrationConfig
from drake_us.registration.register import ArmCloud

ATLAS_SUBJECT = "V1"


def ArmModelOf(subject_id: str, elbow_deg: float):
    """The anatomical arm model, or a DrakeUsError when the atlas stage is not installed."""
    try:
        from drake_us.atlas.anatomy import ArmModel, GetSubject
    except ImportError as e:
        raise DrakeUsError(f"the atlas anatomy model is not available ({e}).") from None
    return ArmModel(GetSubject(subject_id), float(elbow_deg))


def SkinTrajectory(model, *, skin=None, spacing_m: float = 1.0e-3) -> np.ndarray:
    """(K, 3) skin points above the brachial then radial centreline, shoulder -> wrist, in A."""
    p, n = skin if skin is not None else model.SampleSkin(spacing_m)
    p = p[n[:, 2] > 0.0]
    brach = model.VesselCenterline("brachial_artery")[::-1, :3]  # shoulder -> elbow
    radial = model.VesselCenterline("radial_artery")[::-1, :3]  # elbow -> wrist
    c = np.concatenate([brach, radial[1:]])
    _, j = cKDTree(p[:, :2]).query(c[:, :2])
    traj = p[j]
    keep = np.concatenate([[True], np.linalg.norm(np.diff(traj, axis=0), axis=1) > 1e-9])
    return traj[keep]


def PaperPath(traj: np.ndarray, joints: dict, *, start_fraction: float = 1.0 / 3.0,
              step_m: float = 2.0e-3) -> np.ndarray:
    """The part of ``traj`` from ``start_fraction`` of the upper arm to the wrist, every step_m."""
    sh, el = joints["shoulder"], joints["elbow"]
    ax = el - sh
    t = (traj - sh) @ ax / (ax @ ax)
    keep = (SegmentLabels(traj, joints) == 1) | (t >= start_fraction)
    path = traj[int(np.argmax(keep)):]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    idx = np.unique(np.searchsorted(s, np.arange(0.0, s[-1], step_m)))
    return path[idx]


def AtlasSource(*, spacing_m: float = 2.0e-3, subject: str = ATLAS_SUBJECT,
                start_fraction: float = 1.0 / 3.0):
    """``(ArmCloud in A, path (K, 3), full trajectory (M, 3))`` of the straight-arm atlas."""
    m = ArmModelOf(subject, 180.0)
    p, n = m.SampleSkin(spacing_m)
    joints = {k: np.asarray(v, float) for k, v in m.landmarks_A.items()}
    traj = SkinTrajectory(m, skin=m.SampleSkin(1.0e-3))
    return ArmCloud(p, joints, n), PaperPath(traj, joints, start_fraction=start_fraction), traj


def DefaultAtlasSource(config: RegistrationConfig):
    """``(ArmCloud, path (K, 3))``: the default source of ``drake-us register``."""
    src, path, _ = AtlasSource(start_fraction=config.probe.upper_arm_start_fraction)
    return src, path
