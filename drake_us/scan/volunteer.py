"""A virtual volunteer in the simulated station, seen by its camera and registered: the case that
the end-to-end example and the control and registration benchmarks run.

``RegisterVolunteer(subject, elbow_deg, work_dir)``:

1. writes the volunteer's soft patient model (anatomy) and renders it with the station's RGB-D
   camera (Drake's VTK renderer), then applies the Kinect-like depth noise model;
2. finds the joints, either ``keypoints="simulated"`` (the true joint centres projected into the
   image plus the keypoint noise model, 2 px RMS: a stand-in for a trained detector) or
   ``keypoints="medial-axis"`` (detected from the depth image alone, no truth used);
3. extracts the arm's surface per segment into a cloud in the robot base B;
4. registers the straight V1 atlas (by default the atlas pipeline's, cached) and its paper path
   onto it (probe poses in B).

The truth it reports beside the result: the volunteer's true joints, its skin trajectory from
the anatomy model (``SkinTrajectory``: the paper's rule, the skin point nearest each centreline
point) and, when asked,
the atlas pipeline's trajectory of the volunteer's rasterised label volume (marching cubes +
centreline extraction: geometry that shares no code with the source's path; see
``PipelineTrajectory``).
"""

import dataclasses
import time
from pathlib import Path

import numpy as np

from drake_us.errors import DrakeUsError

KEYPOINT_KINDS = ("simulated", "medial-axis")


@dataclasses.dataclass
class RegisteredVolunteer:
    """One volunteer seen and registered; positions in the robot base B, metres."""

    subject: str
    elbow_deg: float
    # The volunteer's Drake model (soft hydroelastic), to put in the station for the scan.
    patient_sdf: Path
    # (K, 7) registered probe poses x, y, z, qw, qx, qy, qz (X_BP), and (K, 3) their positions.
    poses_B: np.ndarray
    path_B: np.ndarray
    converged: bool
    message: str
    # Joints: detected (pixels), true (pixels and B).
    joints_px: dict
    true_joints_px: dict
    true_joints_B: dict
    # (M, 3) the volunteer's true skin trajectory (anatomy model), shoulder -> wrist.
    truth_B: np.ndarray
    # Segment masks from the extraction and from the renderer's labels (H, W) bool.
    masks: dict
    true_masks: dict
    target_points: int
    # Seconds from the depth frame to the target cloud (joint keypoints + extraction).
    perception_s: float
    registration_s: float
    # The registration's target (cloud, normals, joints in B) and the result itself.
    target: object = None
    result: object = None
    # (K', 3) in B: for each kept path point, the point of truth_B at the same fraction of the
    # same segment (registration.evaluation.PointwiseTruth), for the pointwise error; None with
    # a user's atlas (its material coordinates are unknown).
    pointwise_truth_B: np.ndarray | None = None


def RegisterVolunteer(subject: str, elbow_deg: float, work_dir: "str | Path", *,
                      keypoints: str = "simulated", seed: int = 0, camera_tilt_deg: float = 0.0,
                      config=None, source_kind: str = "pipeline",
                      atlas_dir=None) -> RegisteredVolunteer:
    """Steps 1-4 of the module docstring; ``seed`` fixes the depth and keypoint noise.
    ``source_kind``/``atlas_dir``: the registration's source (DefaultAtlasSource)."""
    from drake_us.atlas.anatomy import ArmModel, GetSubject
    from drake_us.perception.camera import DepthNoiseModel
    from drake_us.perception.keypoints import MedialAxisKeypoints, SimulatedKeypointDetector
    from drake_us.perception.simulation import RenderVolunteer
    from drake_us.perception.systems import ExtractTarget
    from drake_us.registration.atlas_source import DefaultAtlasSource, SkinTrajectory
    from drake_us.registration.config import RegistrationConfig
    from drake_us.registration.register import ArmCloud, RegisterArm
    from drake_us.paths import DEFAULT_SCENARIO_FILE
    from drake_us.scenario import LoadScenario

    if keypoints not in KEYPOINT_KINDS:
        raise DrakeUsError(f"keypoints must be one of {', '.join(KEYPOINT_KINDS)}, got "
                           f"{keypoints!r}")
    work_dir = Path(work_dir).resolve()
    rng = np.random.default_rng(seed)
    frame = RenderVolunteer(subject, elbow_deg, work_dir, camera_tilt_deg=camera_tilt_deg)
    depth = DepthNoiseModel().Apply(frame.depth_m, rng)
    # Perception time: from the camera's frame to the target cloud (keypoints + extraction), not
    # the simulated camera's rendering.
    start = time.perf_counter()
    if keypoints == "simulated":
        X_CB = frame.X_BC.inverse()
        p_CJ = {name: X_CB @ p for name, p in frame.p_BJ.items()}
        joints_px = SimulatedKeypointDetector(frame.intrinsics).Detect(p_CJ, rng).Require()
    else:
        joints_px = MedialAxisKeypoints(frame.intrinsics).Detect(depth).Require()
    target = ExtractTarget(depth, frame.intrinsics, joints_px, frame.X_BC)
    p_B = np.concatenate([target.forearm.p_B, target.upperarm.p_B])
    n_B = np.concatenate([target.forearm.n_B, target.upperarm.n_B])
    perception_s = time.perf_counter() - start

    config = config or RegistrationConfig()
    source, path_S = DefaultAtlasSource(config, kind=source_kind, atlas_dir=atlas_dir)
    cloud = ArmCloud(p_B, target.joints_B, n_B)
    result = RegisterArm(source, cloud, path_S, config)

    scenario = LoadScenario(filename=DEFAULT_SCENARIO_FILE, scenario_name="SimScan")
    X_WA = scenario.patient.X_WA.GetDeterministicValue()
    model = ArmModel(GetSubject(subject), elbow_deg)
    truth_A = SkinTrajectory(model)
    own_B = None
    if atlas_dir is None:
        from drake_us.registration.atlas_source import ATLAS_SUBJECT, ArmModelOf
        from drake_us.registration.evaluation import PointwiseTruth

        own_B = _ToBase(X_WA, PointwiseTruth(path_S[result.kept], ArmModelOf(ATLAS_SUBJECT, 180.0),
                                             truth_A, model))
    return RegisteredVolunteer(
        subject=subject, elbow_deg=float(elbow_deg), patient_sdf=work_dir / "patient.sdf",
        poses_B=result.poses_T, path_B=result.path_T, converged=bool(result.converged),
        message=result.message, joints_px={n: np.asarray(p, float) for n, p in joints_px.items()},
        true_joints_px=dict(frame.joints_px), true_joints_B=dict(frame.p_BJ),
        truth_B=_ToBase(X_WA, truth_A),
        masks={"forearm": target.forearm_mask, "upperarm": target.upperarm_mask},
        true_masks={"forearm": frame.forearm_truth, "upperarm": frame.upperarm_truth},
        target_points=int(len(p_B)), perception_s=perception_s, registration_s=result.seconds,
        target=cloud, result=result, pointwise_truth_B=own_B)


def PipelineTrajectory(subject: str, elbow_deg: float, work_dir: "str | Path", *,
                       voxel_m: float = 0.5e-3) -> dict:
    """The volunteer's trajectory from the atlas pipeline, in B, shoulder -> wrist: its label
    volume rasterised at ``voxel_m``, skin (marching cubes, smoothing, MLS) and centrelines
    extracted (``BuildAtlasFromLabels``). Returns ``{"above": (M, 3), "nearest": (M, 3),
    "X_BA": (4, 4)}`` (the last: the arm frame A in B):

    * ``nearest``: the pipeline's own ``trajectory.csv`` rows (the 3D-nearest skin point of each
      centreline point, the paper's rule and the one the source path and every truth follow);
    * ``above``: for each pipeline centreline point, the camera-facing pipeline skin point
      straight above it (nearest in the table plane): the old rule, kept for comparison.
    """
    from scipy.spatial import cKDTree

    from drake_us.atlas.anatomy import LABELS, ArmModel, GetSubject
    from drake_us.atlas.pipeline import AtlasPipelineConfig, BuildAtlasFromLabels
    from drake_us.paths import DEFAULT_SCENARIO_FILE
    from drake_us.scenario import LoadScenario

    model = ArmModel(GetSubject(subject), elbow_deg)
    labels, affine_mm = model.Rasterize(voxel_size_m=voxel_m)
    atlas = BuildAtlasFromLabels(labels, affine_mm, dict(LABELS), model.landmarks_A,
                                 Path(work_dir), config=AtlasPipelineConfig())
    X_WA = LoadScenario(filename=DEFAULT_SCENARIO_FILE,
                        scenario_name="SimScan").patient.X_WA.GetDeterministicValue()
    vessel = atlas.trajectory_vessel
    # Rows: radial wrist -> elbow, then brachial elbow -> shoulder; reversed: shoulder -> wrist.
    nearest = np.concatenate([atlas.trajectory[vessel == "radial", :3],
                              atlas.trajectory[vessel == "brachial", :3]])[::-1]
    centre = np.concatenate([atlas.vessels["radial"][:, :3],
                             atlas.vessels["brachial"][:, :3]])[::-1]
    up = atlas.skin_normals[:, 2] > 0.0
    skin = atlas.skin_points[up]
    _, j = cKDTree(skin[:, :2]).query(centre[:, :2])
    above = skin[j]
    keep = np.concatenate([[True], np.linalg.norm(np.diff(above, axis=0), axis=1) > 1e-9])
    return {"above": _ToBase(X_WA, above[keep]), "nearest": _ToBase(X_WA, nearest),
            "X_BA": X_WA.GetAsMatrix4()}


def _ToBase(X_WA, p_A: np.ndarray) -> np.ndarray:
    return p_A @ X_WA.rotation().matrix().T + X_WA.translation()


def WidenWorkspaceToPath(safety, path_B: np.ndarray, *, margin_m=(0.08, 0.08, 0.15)):
    """A copy of ``safety`` whose workspace box also holds the path's points plus ``margin_m``
    (the hover and lift-off poses lie along the beam above them); the box only grows, and only
    as far as the path needs."""
    margin = np.asarray(margin_m, float)
    lower = np.minimum(safety.workspace_lower_m, path_B.min(axis=0) - margin)
    upper = np.maximum(safety.workspace_upper_m, path_B.max(axis=0) + margin)
    return dataclasses.replace(safety, workspace_lower_m=[float(v) for v in lower],
                               workspace_upper_m=[float(v) for v in upper])
