"""Subject parameters of the anatomical arm model: six fixed volunteers V1..V6 and random ones.

Every length is in metres (SI); the few angles are anatomy knobs in degrees, named ``*_deg``. The
cross-section of the limb is an ellipse with half-width ``a`` (horizontal, across the arm) and
half-height ``b`` (vertical, palm up); girth is its perimeter. Positions along a segment are given
as fractions of that segment (0 = proximal joint, 1 = distal joint).

Vessel courses are given by an "angle on the ellipse" measured from the top of the cross-section
(0 deg = straight up, palmar side; positive towards the medial/ulnar side +y of frame A, negative
towards the radial side) and the depth of the vessel centre below the skin surface, measured along
the inward skin normal.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from drake_us.errors import DrakeUsError

SUBJECT_IDS = ("V1", "V2", "V3", "V4", "V5", "V6")


@dataclasses.dataclass(frozen=True)
class SubjectParams:
    """Every parameter of one subject's arm (SI units: metres; angles in degrees)."""

    # Identifier ("V1".."V6", or "R<seed>" for a random subject).
    subject_id: str = "V1"
    # Shoulder to elbow joint-centre distance, m.
    upperarm_length: float = 0.300
    # Elbow to wrist joint-centre distance, m.
    forearm_length: float = 0.255
    # Length of limb kept proximal of the shoulder joint centre (cut plane), m.
    shoulder_margin: float = 0.015
    # Length of limb kept distal of the wrist joint centre (hand omitted), m.
    wrist_margin: float = 0.020
    # Skin girth (ellipse perimeter) at the shoulder cut, m.
    girth_shoulder: float = 0.320
    # Skin girth at mid upper arm (biceps belly), m.
    girth_upperarm: float = 0.290
    # Skin girth at the elbow joint, m.
    girth_elbow: float = 0.260
    # Skin girth at the forearm belly (about 30 % down the forearm), m.
    girth_forearm: float = 0.255
    # Skin girth at the wrist joint, m.
    girth_wrist: float = 0.165
    # Half-height / half-width of the cross-section on the upper arm (flattened by the table).
    aspect_upperarm: float = 0.88
    # Half-height / half-width at the elbow.
    aspect_elbow: float = 0.80
    # Half-height / half-width at the forearm belly.
    aspect_forearm: float = 0.78
    # Half-height / half-width at the wrist (the wrist is flat).
    aspect_wrist: float = 0.66
    # Skin (epidermis + dermis) thickness, m.
    skin_thickness: float = 1.5e-3
    # Subcutaneous fat thickness on the upper arm, m.
    fat_upperarm: float = 6.0e-3
    # Subcutaneous fat thickness on the forearm, m.
    fat_forearm: float = 4.0e-3
    # Subcutaneous fat thickness at the wrist, m.
    fat_wrist: float = 1.2e-3
    # Humerus shaft radius, m.
    humerus_radius: float = 0.0115
    # Radius bone radius at the elbow, m.
    radius_bone_radius_elbow: float = 0.0065
    # Radius bone radius at the wrist, m (it widens distally).
    radius_bone_radius_wrist: float = 0.0100
    # Ulna radius at the elbow, m.
    ulna_radius_elbow: float = 0.0085
    # Ulna radius at the wrist, m (it narrows distally).
    ulna_radius_wrist: float = 0.0055
    # Brachial artery lumen radius, m.
    brachial_radius: float = 2.0e-3
    # Radial artery lumen radius, m (Beniwal 2014: 1.18 +- 0.2 mm).
    radial_radius: float = 1.18e-3
    # Ulnar artery lumen radius, m.
    ulnar_radius: float = 1.25e-3
    # Vein radius / artery radius (venae comitantes, slightly wider than their artery).
    vein_radius_ratio: float = 1.15
    # Gap between an artery wall and its companion vein wall, m.
    vein_gap: float = 0.8e-3
    # Bifurcation of the brachial artery below the elbow joint centre (along the forearm), m.
    bifurcation_below_elbow: float = 0.030
    # Brachial artery angle on the ellipse at the axilla, deg (medial > 0).
    brachial_angle_proximal_deg: float = 78.0
    # Brachial artery angle on the ellipse at mid upper arm, deg.
    brachial_angle_mid_deg: float = 65.0
    # Brachial artery centre depth below skin at mid upper arm, m.
    brachial_depth_mid: float = 0.013
    # Brachial artery centre depth below skin at the elbow, m.
    brachial_depth_elbow: float = 0.015
    # Radial artery angle on the ellipse at mid forearm, deg (radial side < 0).
    radial_angle_mid_deg: float = -24.0
    # Radial artery angle on the ellipse at the wrist, deg.
    radial_angle_wrist_deg: float = -36.0
    # Radial artery centre depth below skin at mid forearm, m (about 8-12 mm).
    radial_depth_mid: float = 0.010
    # Radial artery centre depth below skin at the wrist, m (about 2-4 mm).
    radial_depth_wrist: float = 3.2e-3
    # Ulnar artery angle on the ellipse at mid forearm, deg (ulnar side > 0).
    ulnar_angle_mid_deg: float = 30.0
    # Ulnar artery angle on the ellipse at the wrist, deg.
    ulnar_angle_wrist_deg: float = 40.0
    # Ulnar artery centre depth below skin at mid forearm, m.
    ulnar_depth_mid: float = 0.016
    # Ulnar artery centre depth below skin at the wrist, m.
    ulnar_depth_wrist: float = 5.0e-3

    def Validate(self) -> None:
        """Raises DrakeUsError if the parameters cannot describe an arm."""
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if field.name == "subject_id":
                continue
            if not math.isfinite(value):
                raise DrakeUsError(f"Subject parameter {field.name} is not finite ({value}).")
        positive = [f.name for f in dataclasses.fields(self)
                    if f.name not in ("subject_id",) and "angle" not in f.name]
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise DrakeUsError(f"Subject parameter {name} must be positive, got {getattr(self, name)}.")
        if not 0.15 <= self.upperarm_length <= 0.45 or not 0.15 <= self.forearm_length <= 0.40:
            raise DrakeUsError("Segment lengths must be 0.15-0.45 m (upper arm) and 0.15-0.40 m (forearm).")
        if self.bifurcation_below_elbow >= 0.4 * self.forearm_length:
            raise DrakeUsError("The brachial bifurcation must lie in the proximal 40 % of the forearm.")
        for girth in (self.girth_shoulder, self.girth_upperarm, self.girth_elbow, self.girth_forearm,
                      self.girth_wrist):
            if not 0.10 <= girth <= 0.50:
                raise DrakeUsError(f"Limb girths must be 0.10-0.50 m, got {girth}.")


def _Scaled(base: SubjectParams, subject_id: str, length: float, girth: float, **changes) -> SubjectParams:
    """``base`` with segment lengths scaled by ``length`` and girths by ``girth``, plus ``changes``."""
    scaled = dict(
        subject_id=subject_id,
        upperarm_length=base.upperarm_length * length,
        forearm_length=base.forearm_length * length,
        girth_shoulder=base.girth_shoulder * girth,
        girth_upperarm=base.girth_upperarm * girth,
        girth_elbow=base.girth_elbow * girth,
        girth_forearm=base.girth_forearm * girth,
        girth_wrist=base.girth_wrist * girth,
        humerus_radius=base.humerus_radius * girth,
    )
    scaled.update(changes)
    return dataclasses.replace(base, **scaled)


_V1 = SubjectParams()
# Fixed volunteers: each differs from every other by >= 5 % in a segment length or a girth
# (checked in tests/atlas/anatomy/test_subjects.py).
_SUBJECTS = {
    "V1": _V1,
    "V2": _Scaled(_V1, "V2", 1.07, 0.93, fat_upperarm=4.0e-3, fat_forearm=3.0e-3, radial_radius=1.05e-3,
                  radial_depth_mid=0.009, radial_angle_wrist_deg=-33.0, brachial_radius=1.85e-3),
    "V3": _Scaled(_V1, "V3", 0.92, 1.02, fat_upperarm=7.5e-3, fat_forearm=5.0e-3, radial_radius=1.30e-3,
                  radial_depth_mid=0.011, radial_angle_mid_deg=-20.0, bifurcation_below_elbow=0.025),
    "V4": _Scaled(_V1, "V4", 1.01, 1.12, fat_upperarm=9.0e-3, fat_forearm=6.0e-3, fat_wrist=1.6e-3,
                  radial_radius=1.25e-3, radial_depth_mid=0.012, radial_depth_wrist=3.6e-3,
                  brachial_radius=2.2e-3, ulnar_angle_mid_deg=26.0),
    "V5": _Scaled(_V1, "V5", 0.96, 0.88, fat_upperarm=3.5e-3, fat_forearm=2.5e-3, fat_wrist=1.0e-3,
                  radial_radius=1.00e-3, radial_depth_mid=0.0087, radial_depth_wrist=2.8e-3,
                  radial_angle_wrist_deg=-40.0, bifurcation_below_elbow=0.038),
    "V6": _Scaled(_V1, "V6", 1.12, 1.06, fat_upperarm=5.0e-3, radial_radius=1.38e-3,
                  radial_depth_mid=0.0105, brachial_radius=2.1e-3, brachial_angle_mid_deg=60.0),
}


def GetSubject(subject_id: str) -> SubjectParams:
    """The fixed subject ``subject_id`` (one of SUBJECT_IDS; V1 is the atlas subject)."""
    if subject_id not in _SUBJECTS:
        raise DrakeUsError(f"Unknown subject id {subject_id!r}; expected one of {', '.join(SUBJECT_IDS)}.")
    return _SUBJECTS[subject_id]


def RandomSubject(seed: int) -> SubjectParams:
    """A random but anatomically plausible subject drawn from ``seed`` (same seed, same subject)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise DrakeUsError(f"A random subject needs a non-negative integer seed, got {seed!r}.")
    rng = np.random.default_rng(int(seed))

    def U(lo, hi):
        return float(rng.uniform(lo, hi))

    subject = _Scaled(
        _V1, f"R{int(seed)}", U(0.88, 1.14), U(0.86, 1.15),
        fat_upperarm=U(3.0e-3, 9.0e-3), fat_forearm=U(2.5e-3, 6.0e-3), fat_wrist=U(0.9e-3, 1.6e-3),
        aspect_upperarm=U(0.82, 0.92), aspect_forearm=U(0.72, 0.84), aspect_wrist=U(0.60, 0.72),
        radial_radius=float(np.clip(rng.normal(1.18e-3, 0.2e-3), 0.85e-3, 1.55e-3)),  # Beniwal 2014
        ulnar_radius=U(1.10e-3, 1.45e-3), brachial_radius=U(1.75e-3, 2.3e-3),
        bifurcation_below_elbow=U(0.022, 0.040),
        brachial_angle_mid_deg=U(58.0, 72.0), brachial_depth_mid=U(0.011, 0.016),
        radial_angle_mid_deg=U(-28.0, -18.0), radial_angle_wrist_deg=U(-41.0, -31.0),
        radial_depth_mid=U(0.0088, 0.0115), radial_depth_wrist=U(2.6e-3, 3.8e-3),
        ulnar_angle_mid_deg=U(24.0, 34.0), ulnar_depth_mid=U(0.013, 0.019),
    )
    subject.Validate()
    return subject
