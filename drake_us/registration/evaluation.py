"""Registration cases on the anatomical volunteers (issue 5's acceptance) and the atlas path.

Source: the atlas (atlas_source.py: V1 straight, full skin with normals, exact joints, the paper's
path). Target: a volunteer at an elbow angle, only the skin that faces the camera above (normal
with a +z component), 20 000 points with 1 mm Gaussian noise, each joint moved by 1 cm in a
random direction. Truth: the same construction on the target's own skin and vessels.
Cross-track error: distance of each transferred point to the true trajectory polyline, which is
extended 3 cm beyond its ends along its end tangents so that only the across-track part counts.
Pointwise (along-track) error: distance of each transferred point to the point of the true
trajectory that lies where the atlas puts it relative to the joints: the same fraction of the
same segment (shoulder -> elbow, elbow -> wrist) in the anatomy model's material coordinate (the
rest arc length sigma along the limb), so a path that sits on the artery but slid along the arm
shows here and not in the cross-track figure.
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


def SegmentFraction(model, p_A: np.ndarray) -> np.ndarray:
    """(K,) position of skin points ``p_A`` (K, 3, frame A of ``model``) along the limb relative to
    the joints: 0 at the shoulder, 1 at the elbow, 2 at the wrist, linear in the material
    coordinate sigma within each segment (below 0 / above 2 beyond the joints)."""
    sigma, _ = model.TubeFromXY(p_A[:, 0], p_A[:, 1])
    return np.where(sigma <= model.l_u, sigma / model.l_u, 1.0 + (sigma - model.l_u) / model.l_f)


def PointwiseTruth(path_S: np.ndarray, source_model, truth_A: np.ndarray, target_model
                   ) -> np.ndarray:
    """(K, 3) in the target's frame A: for each source path point (frame A of the straight
    ``source_model``), the point of the target's true trajectory ``truth_A`` (M, 3, ordered
    shoulder -> wrist) at the same segment fraction (SegmentFraction), linearly interpolated
    along the trajectory (and extrapolated along its end tangents where a fraction runs past it).
    """
    f_src = SegmentFraction(source_model, np.asarray(path_S, float))
    truth = np.asarray(truth_A, float)
    f_tru = np.maximum.accumulate(SegmentFraction(target_model, truth))
    keep = np.concatenate([[True], np.diff(f_tru) > 1e-9])
    f_tru, truth = f_tru[keep], truth[keep]
    out = np.stack([np.interp(f_src, f_tru, truth[:, k]) for k in range(3)], axis=1)
    for end, sel in ((0, f_src < f_tru[0]), (-1, f_src > f_tru[-1])):
        if np.any(sel):
            i = 1 if end == 0 else -2
            d = (truth[end] - truth[i]) / (f_tru[end] - f_tru[i])
            out[sel] = truth[end] + (f_src[sel] - f_tru[end])[:, None] * d
    return out


def MaterialTransfer(path_S: np.ndarray, source_model, target_model) -> np.ndarray:
    """(K, 3) in the target's frame A: each source path point (frame A of ``source_model``) put
    at the same place of the target's skin in the anatomy's own coordinates: the same segment
    fraction (SegmentFraction) and the same parametric angle on the cross-section's ellipse.

    This is what a perfect registration of the skin would do, so its cross-track error against
    the target's own trajectory is the part no skin registration can remove: the target's
    arteries lie elsewhere under its skin than the atlas subject's (their angle, the
    bifurcation's level). Only the image feedback corrects it."""
    p = np.asarray(path_S, float)
    sigma, u = source_model.TubeFromXY(p[:, 0], p[:, 1])
    a, b = source_model.CrossSection(sigma)
    theta = np.arctan2(u / a, (p[:, 2] - b) / b)
    f = SegmentFraction(source_model, p)
    m = target_model
    sigma_t = np.where(f <= 1.0, f * m.l_u, m.l_u + (f - 1.0) * m.l_f)
    a_t, b_t = m.CrossSection(sigma_t)
    return m.FromTube(sigma_t, a_t * np.sin(theta), b_t * np.cos(theta))


def Pointwise(points: np.ndarray, truth_points: np.ndarray) -> np.ndarray:
    """(K,) distance of each transferred point to its own true point (PointwiseTruth), m."""
    return np.linalg.norm(np.asarray(points, float) - np.asarray(truth_points, float), axis=1)


__all__ = ["AtlasSource", "Case", "CrossTrack", "ExtendedPolyline", "MakeCase", "MaterialTransfer",
           "Pointwise", "PointwiseTruth", "SegmentFraction"]


@dc.dataclass
class Case:
    subject: str
    elbow_deg: float
    target: ArmCloud  # visible, noisy skin and perturbed joints, frame A of the posed arm
    truth: np.ndarray  # (K, 3) true trajectory on the target skin (full, shoulder -> wrist)
    model: object = None  # the target's ArmModel (for PointwiseTruth)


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
    return Case(subject, float(elbow_deg), ArmCloud(p, joints), truth, m)
