"""The perception stage's settings, one typed YAML file (``yaml_load_typed``), every field
defaulted. Example (any subset)::

    extraction:
      mode: robust
      forearm_step_mm: 5.0
    cloud:
      voxel_size_m: 0.003
    detector:
      kind: openpose
      openpose_prototxt: /models/pose/coco/pose_deploy_linevec.prototxt
      openpose_model: /models/pose/coco/pose_iter_440000.caffemodel
"""

import dataclasses
from pathlib import Path

from drake_us.errors import DrakeUsError
from drake_us.perception.camera import DepthNoiseModel
from drake_us.perception.clouds import CloudConfig
from drake_us.perception.extraction import ArmExtractionConfig
from drake_us.perception.keypoints import MedialAxisConfig, SimulatedKeypointConfig


@dataclasses.dataclass
class DetectorConfig:
    """Which joint detector a colour frame runs through."""

    # "medial-axis" (detector-free, from depth) or "openpose" (needs the two model files).
    kind: str = "medial-axis"
    # OpenPose pose_deploy .prototxt (user supplied; nothing is downloaded).
    openpose_prototxt: str = ""
    # OpenPose .caffemodel weights (user supplied).
    openpose_model: str = ""
    # "COCO" or "BODY_25", matching the model files.
    openpose_kind: str = "COCO"
    # Which arm lies on the table: "left" or "right".
    side: str = "left"
    # OpenPose heatmap peaks below this are missed joints.
    openpose_threshold: float = 0.1
    # Joints below this confidence are refused.
    min_confidence: float = 0.1
    # Settings of the medial-axis fallback.
    medial_axis: MedialAxisConfig = dataclasses.field(default_factory=MedialAxisConfig)


@dataclasses.dataclass
class PerceptionConfig:
    """Everything the perception stage can be told."""

    # The paper's search and its robust variant.
    extraction: ArmExtractionConfig = dataclasses.field(default_factory=ArmExtractionConfig)
    # Masks -> clouds (voxel size, normals).
    cloud: CloudConfig = dataclasses.field(default_factory=CloudConfig)
    # Joint detector for colour frames.
    detector: DetectorConfig = dataclasses.field(default_factory=DetectorConfig)
    # Simulation only: the depth sensor model added to the renderer's depth.
    depth_noise: DepthNoiseModel = dataclasses.field(default_factory=DepthNoiseModel)
    # Simulation only: the keypoint sensor model.
    simulated_keypoints: SimulatedKeypointConfig = dataclasses.field(
        default_factory=SimulatedKeypointConfig)


def LoadPerceptionConfig(path: "str | Path | None") -> PerceptionConfig:
    """Reads a perception YAML (None -> the defaults); unknown keys are an error."""
    if path is None:
        return PerceptionConfig()
    from pydrake.common.yaml import yaml_load_typed

    path = Path(path)
    if not path.is_file():
        raise DrakeUsError(f"The perception config {path} does not exist.")
    try:
        return yaml_load_typed(schema=PerceptionConfig, filename=str(path),
                               defaults=PerceptionConfig())
    except RuntimeError as e:
        first = str(e).strip().splitlines()
        raise DrakeUsError(f"The perception config {path} is not valid: "
                           f"{first[0] if first else e}") from None


def MakeDetector(config: DetectorConfig, intrinsics):
    """The configured detector as a callable ``(color, depth_m) -> JointKeypoints``."""
    from drake_us.perception.keypoints import MedialAxisKeypoints, OpenPoseDetector

    if config.kind == "openpose":
        if not config.openpose_prototxt or not config.openpose_model:
            raise DrakeUsError("The openpose detector needs openpose_prototxt and "
                               "openpose_model (the user's OpenPose Caffe files).")
        detector = OpenPoseDetector(config.openpose_prototxt, config.openpose_model,
                                    model=config.openpose_kind, side=config.side,
                                    threshold=config.openpose_threshold)
        return lambda color, depth: detector.Detect(color)
    if config.kind == "medial-axis":
        detector = MedialAxisKeypoints(intrinsics, config.medial_axis)
        return lambda color, depth: detector.Detect(depth)
    raise DrakeUsError(f"Unknown detector '{config.kind}' (medial-axis or openpose).")
