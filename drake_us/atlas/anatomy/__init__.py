"""Parametric, articulated anatomical arm (shoulder to wrist) with tissue layers and vessels.

``ArmModel(GetSubject("V1"), elbow_deg=140)`` poses a subject's arm on the table in frame A; it
rasterises into a label volume, samples its skin, and writes a Drake patient model.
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
