"""RGB-D perception: camera sources, joint keypoints, the paper's arm surface extraction, clouds.

Functional core: :func:`ExtractArm` (depth image + joint pixels -> forearm/upper-arm masks),
:func:`SegmentClouds` (masks -> Open3D-normalled clouds in C and B). Drake shells: ``CameraSource``
and ``ArmPerception`` in :mod:`drake_us.perception.systems`.
"""

from drake_us.perception.camera import (
    CameraIntrinsics, DepthNoiseModel, FrameRecorder, KinectNfovUnbinned, LoadIntrinsics,
    ReadDepthPng, ReplaySource, RgbdFrame, SaveIntrinsics, WriteDepthPng)
from drake_us.perception.extraction import (
    ArmExtraction, ArmExtractionConfig, BackProject, ExtractArm, FitTablePlane, MaskIoU)
