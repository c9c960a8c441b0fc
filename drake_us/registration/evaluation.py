"""Registration cases on the anatomical volunteers (issue 5's acceptance) and the atlas path.

Source: the atlas (atlas_source.py: V1 straight, full skin with normals, exact joints, the paper's
path). Target: a volunteer at an elbow angle, only the skin that faces the camera above (normal
with a +z component), 20 000 points with 1 mm Gaussian noise, each joint moved by 1 cm in a
random direction. Truth: the same construction on the target's own skin and vessels.
Cross-track error: distance of each transferred point to the true trajectory polyline, which is
extended 3 cm beyond its ends along its end tangents so that only the across-track part counts.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np

from drake_us.registration.atlas_source import AtlasSource, ArmModelOf, SkinTrajectory
from drake_us.registration.clouds import DistanceToPolyline
from drake_us.registration.register import ArmCloud


def ExtendedPolyline(traj: np.ndarray, extend_m: float = 0.03) -> np.ndarray:
    """``traj`` with straight extensions of ``extend_m`` beyond both ends (end tangents over 1 cm)."""
    def End(a, b):
        d = a - b
        return a + extend_m * d / np.linalg.norm(d)

    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(traj, axis=0), axis=1))])
    i0 = min(np.searchsorted(s, 0.01), len(traj) - 1)
    i1 = max(np.searchsorted(s, s[-1] - 0.01), 0)
    return np.concatenate([[End(traj[0], traj[i0])], traj, [End(traj[-1], traj[i1])]])


def CrossTrack(points: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(K,) distance of each point to the extended truth polyline, m."""
    return DistanceToPolyline(points, ExtendedPolyline(truth))


__all__ = ["AtlasSource", "Case", "CrossTrack", "ExtendedPolyline", "MakeCase"]


@dc.dataclass
class Case:
    subject: str
    elbow_deg: float
    target: ArmCloud  # visible, noisy skin and perturbed joints, frame A of the posed arm
    truth: np.ndarray  # (K, 3) true trajectory on the target skin (full, shoulder -> wrist)


def MakeCase(subject: str, elbow_deg: float, *, seed: int = 0, num_points: int = 20000,
             noise_m: float = 1.0e-3, joint_error_m: float = 0.01) -> Case:
    """One acceptance case; deterministic for a given seed."""
    rng = np.random.default_rng(seed)
    m = ArmModelOf(subject, elbow_deg)
    p, n = m.SampleSkin(1.5e-3)
    vis = n[:, 2] > 0.0
    p = p[vis]
    p = p[rng.permutation(len(p))[:num_points]]
    p = p + rng.normal(0.0, noise_m, p.shape)
    joints = {}
    for k, v in m.landmarks_A.items():
        d = rng.normal(size=3)
        joints[k] = np.asarray(v, float) + joint_error_m * d / np.linalg.norm(d)
    truth = SkinTrajectory(m, skin=m.SampleSkin(1.0e-3))
    return Case(subject, float(elbow_deg), ArmCloud(p, joints), truth)
