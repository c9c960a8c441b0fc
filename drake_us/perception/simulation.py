"""Frames of a volunteer in the simulated station (Drake ``RgbdSensor`` + VTK), with ground truth.

Used by the acceptance tests and the benchmark: the volunteer's patient model (anatomy stage)
replaces the scenario's arm, the station renders one frame, and the label image tells the
``upperarm`` and ``forearm`` links apart (a MultibodyPlant's render label is the body index).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from drake_us.perception.camera import CameraIntrinsics
from drake_us.perception.keypoints import ProjectPoints


@dataclasses.dataclass
class StationFrame:
    """rgb (H, W, 3) uint8; depth_m (H, W) float32 (NaN invalid); forearm_truth, upperarm_truth
    (H, W) bool from the label image; joints_px name -> (2,); p_BJ name -> (3,) true joint
    centres in B; X_BC RigidTransform; intrinsics."""

    rgb: np.ndarray
    depth_m: np.ndarray
    forearm_truth: np.ndarray
    upperarm_truth: np.ndarray
    joints_px: dict
    p_BJ: dict
    X_BC: object
    intrinsics: CameraIntrinsics


def _EnsureObjNormals(folder: Path) -> None:
    """Drake's VTK renderer needs vertex normals in an OBJ; add them where a mesh lacks them."""
    import open3d as o3d

    for obj in folder.glob("*.obj"):
        if "\nvn " in obj.read_text():
            continue
        mesh = o3d.io.read_triangle_mesh(str(obj))
        mesh.compute_vertex_normals()
        o3d.io.write_triangle_mesh(str(obj), mesh, write_vertex_normals=True)


# Drake's RenderEngineVtk (drake 1.51) draws the scene half a pixel up and to the left of the
# pinhole model that CameraInfo documents (the centre of pixel (0, 0) at u = v = 0): a sphere
# rendered at a known place back-projects 0.48 px off in u and in v, at every image size, field
# of view and principal point tried (tests/perception/test_perception_render_alignment.py).
# Left alone, the offset moved every simulated camera cloud about 1.4 mm sideways in B, and the
# registered path with it (cross-track mean 2.3 mm instead of 0.9 mm on V4 at 160 deg).
RENDERED_PRINCIPAL_POINT_OFFSET_PX = -0.5


def RenderedIntrinsics(width: int, height: int, fx: float, fy: float, cx: float, cy: float
                       ) -> CameraIntrinsics:
    """The intrinsics that describe an image Drake's VTK renderer draws for a camera declared
    with these values (pixels): the declared principal point moved by the renderer's offset
    (RENDERED_PRINCIPAL_POINT_OFFSET_PX), in the convention of CameraIntrinsics and OpenCV
    (pixel centres at whole coordinates). Real cameras keep their calibrated intrinsics."""
    return CameraIntrinsics(width=int(width), height=int(height), fx=float(fx), fy=float(fy),
                            cx=float(cx) + RENDERED_PRINCIPAL_POINT_OFFSET_PX,
                            cy=float(cy) + RENDERED_PRINCIPAL_POINT_OFFSET_PX)


def StationIntrinsics(scenario) -> CameraIntrinsics:
    """The intrinsics of the images the simulated camera renders, from the scenario's
    CameraConfig (RenderedIntrinsics)."""
    c = scenario.camera.config
    cx, cy = c.principal_point()
    return RenderedIntrinsics(c.width, c.height, c.focal_x(), c.focal_y(), cx, cy)


def TiltCamera(X_BC, tilt_deg: float, axis_B=(0.0, 1.0, 0.0)):
    """``X_BC`` turned by ``tilt_deg`` about ``axis_B`` through the point where its optical axis
    meets the table top (z = 0 in B): the same view centre, seen from off vertical."""
    from pydrake.math import RigidTransform, RotationMatrix
    from pydrake.common.eigen_geometry import AngleAxis

    p, z = X_BC.translation(), X_BC.rotation().matrix()[:, 2]
    target = p - (p[2] / z[2]) * z
    R = RotationMatrix(AngleAxis(np.radians(tilt_deg), np.asarray(axis_B, float)
                                 / np.linalg.norm(axis_B)))
    X_TT = RigidTransform(R, target - R @ target)  # rotation about the line through target
    return X_TT @ X_BC


def RenderVolunteer(subject_id: str, elbow_deg: float, work_dir: "str | Path", *,
                    scenario_name: str = "Sim", camera_tilt_deg: float = 0.0) -> StationFrame:
    """Renders volunteer ``subject_id`` at ``elbow_deg`` in the station; ideal depth.

    ``camera_tilt_deg`` turns the station's camera about the arm's long axis (world y, see the
    scenario's X_WA) through its view centre, by writing a calibration file beside the model.
    """
    from drake_us.atlas.anatomy import ArmModel, GetSubject
    from drake_us.paths import DEFAULT_SCENARIO_FILE
    from drake_us.scenario import LoadScenario
    from drake_us.station import MakeScanStation

    work_dir = Path(work_dir)
    arm = ArmModel(GetSubject(subject_id), elbow_deg)
    sdf = arm.WriteDrakeModel(work_dir)
    _EnsureObjNormals(work_dir)
    scenario = LoadScenario(filename=str(DEFAULT_SCENARIO_FILE), scenario_name=scenario_name)
    scenario.patient.model = str(sdf)
    if camera_tilt_deg:
        from drake_us.calibration import Calibration, LoadCalibration, SaveCalibration

        nominal = LoadCalibration(scenario.ResolvePath(scenario.camera.calibration))
        path = work_dir / "X_BC_tilted.yaml"
        SaveCalibration(path, Calibration(X=TiltCamera(nominal.X, camera_tilt_deg), parent="B",
                                          child="C", method=f"tilted {camera_tilt_deg:g} deg"))
        scenario.camera.calibration = str(path)
    station = MakeScanStation(scenario, None)
    context = station.CreateDefaultContext()
    image = station.GetOutputPort("camera.depth_image").Eval(context)
    depth = np.array(image.data, dtype=np.float32).reshape(image.height(), image.width())
    depth[~(np.isfinite(depth) & (depth > 0))] = np.nan
    image = station.GetOutputPort("camera.label_image").Eval(context)
    labels = np.array(image.data).reshape(image.height(), image.width())
    image = station.GetOutputPort("camera.rgb_image").Eval(context)
    rgb = np.array(image.data, dtype=np.uint8).reshape(image.height(), image.width(), 4)[..., :3]
    X_BC = station.GetOutputPort("camera.X_BC").Eval(context)
    plant = station.GetSubsystemByName("plant")
    patient = plant.GetModelInstanceByName("patient")
    fore = int(plant.GetBodyByName("forearm", patient).index())
    upper = int(plant.GetBodyByName("upperarm", patient).index())
    X_WA = scenario.patient.X_WA.GetDeterministicValue()
    intrinsics = StationIntrinsics(scenario)
    p_BJ = {n: X_WA @ np.asarray(p) for n, p in arm.landmarks_A.items()}
    X_CB = X_BC.inverse()
    joints_px = {n: ProjectPoints(X_CB @ p, intrinsics)[0] for n, p in p_BJ.items()}
    return StationFrame(rgb=rgb, depth_m=depth, forearm_truth=labels == fore,
                        upperarm_truth=labels == upper, joints_px=joints_px, p_BJ=p_BJ,
                        X_BC=X_BC, intrinsics=intrinsics)
