"""RGB-D perception: camera sources, joint keypoints, the paper's arm surface extraction, clouds.

Functional core: :func:`ExtractArm` (depth image + joint pixels -> forearm/upper-arm masks,
paper section IV-B, ``paper`` or ``robust`` mode), :func:`MaskCloud` (mask -> voxelised cloud with
normals in C and B), :func:`JointPositions` (joint pixels -> 3D joints). Sources: simulated
(:class:`DepthNoiseModel` over the station's renderer), :class:`ReplaySource` /
:class:`FrameRecorder`, :class:`AzureKinectSource` (optional ``pyk4a``). Keypoints:
:class:`OpenPoseDetector`, :class:`SimulatedKeypointDetector`, :func:`LoadJointsJson`,
:class:`MedialAxisKeypoints`. Drake shells (``drake_us.perception.systems``): ``CameraSource``,
``SimulatedKeypoints``, ``ArmPerception``. Settings: :class:`PerceptionConfig` (YAML).
"""

from drake_us.perception.camera import (
    AzureKinectSource, CameraIntrinsics, DepthNoiseModel, FrameRecorder, KinectNfovUnbinned,
    LoadIntrinsics, ReadDepthPng, ReplaySource, RgbdFrame, SaveIntrinsics, WriteDepthPng)
from drake_us.perception.clouds import CloudConfig, JointPositions, MaskCloud, SegmentCloud
from drake_us.perception.config import LoadPerceptionConfig, PerceptionConfig
from drake_us.perception.extraction import (
    ArmExtraction, ArmExtractionConfig, BackProject, ExtractArm, FitTablePlane, MaskIoU)
from drake_us.perception.keypoints import (
    JointKeypoints, LoadJointsJson, MedialAxisKeypoints, OpenPoseDetector, SaveJointsJson,
    SimulatedKeypointDetector)
