"""Parametric, articulated anatomical arm (shoulder to wrist) with tissue layers and vessels.

``ArmModel(GetSubject("V1"), elbow_deg=140)`` poses a subject's arm on the table in frame A and
offers: ``landmarks_A`` (joint centres), ``VesselCenterline(name)`` (x, y, z, radius; wrist ->
shoulder), ``Rasterize()`` (0.5 mm uint8 label volume + affine in mm), ``LabelsAt(p_A)`` (the same
labels at arbitrary points), ``SampleSkin(spacing)`` (points + outward normals), ``SkinMesh()``,
``WriteDrakeModel(dir)`` (``patient.sdf``: links ``upperarm`` + ``forearm``, compliant
hydroelastic tetrahedral ``.vtk``) and ``Truth()``.

Conventions: a left arm lying palm up; +x shoulder -> elbow, +y medial (ulnar side), +z up, the
skin's lowest points on z = 0. Flexion swings the forearm in the table plane towards +y. The hand
is omitted (the limb ends ``wrist_margin`` past the wrist joint centre; the shoulder end is a flat
cut ``shoulder_margin`` proximal of the shoulder joint centre). Cross-sections are ellipses (not
flattened against the table). Inside the elbow bend (rest arc length ``l_u +- R tan(phi/2)``) all
tissues, bones included, bend with the axis.
"""

from drake_us.atlas.anatomy.labels import LABEL_NAMES, LABELS
from drake_us.atlas.anatomy.model import ELBOW_BEND_RADIUS_M, MAX_ELBOW_DEG, MIN_ELBOW_DEG, ArmModel
from drake_us.atlas.anatomy.subjects import SUBJECT_IDS, GetSubject, RandomSubject, SubjectParams

__all__ = [
    "ArmModel",
    "ELBOW_BEND_RADIUS_M",
    "GetSubject",
    "LABELS",
    "LABEL_NAMES",
    "MAX_ELBOW_DEG",
    "MIN_ELBOW_DEG",
    "RandomSubject",
    "SUBJECT_IDS",
    "SubjectParams",
]
