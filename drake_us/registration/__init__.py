"""Registration stage: the atlas scan path onto the patient's arm, probe poses, hand-eye.

``RegisterArm(source, target, path_S, config)`` (register.py) runs the paper's Sec. IV-C:
per-segment initial alignment (alignment.py), robust non-rigid registration after Yao et al. 2020
(nonrigid.py), trajectory transfer and probe poses (probe_poses.py). ``FitRigidTransform``
(handeye.py) is the hand-eye calibration; ``RegistrationSystem`` (system.py) the Drake shell.
"""

from drake_us.registration.config import (AlignmentConfig, InputConfig, LoadRegistrationConfig,
                                          NonRigidConfig, ProbePoseConfig, RegistrationConfig)
from drake_us.registration.handeye import FitRigidTransform, HandEyeResult
from drake_us.registration.nonrigid import (BuildDeformationGraph, NonRigidResult,
                                            RegisterNonRigid)
from drake_us.registration.probe_poses import PosesToRigidTransforms, ProbePoses, SnapToSurface
from drake_us.registration.register import ArmCloud, RegisterArm, RegistrationResult

__all__ = [
    "AlignmentConfig", "ArmCloud", "BuildDeformationGraph", "FitRigidTransform", "HandEyeResult",
    "InputConfig", "LoadRegistrationConfig", "NonRigidConfig", "NonRigidResult", "PosesToRigidTransforms",
    "ProbePoseConfig", "ProbePoses", "RegisterArm", "RegisterNonRigid", "RegistrationConfig",
    "RegistrationResult", "SnapToSurface",
]
