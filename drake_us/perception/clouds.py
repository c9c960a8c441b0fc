"""Segment masks -> point clouds with normals, in the camera frame C and the robot base B.

Density: clouds are voxel-downsampled (Open3D ``voxel_down_sample``, one point per occupied cube,
the mean of its points) at ``voxel_size_m`` = 3 mm by default: about a pixel's footprint at 1.5 m
and twice the footprint at the station's 1 m, so the registration sees roughly uniform density
whatever the camera distance. Normals are fitted by Open3D (``estimate_normals``, hybrid KD-tree
search, radius ``normal_radius_m``) and turned towards the camera (skin faces the camera).
"""

import dataclasses

import numpy as np

from drake_us.errors import DrakeUsError
from drake_us.perception.camera import CameraIntrinsics, CleanDepth
from drake_us.perception.extraction import ArmExtraction, BackProject


@dataclasses.dataclass
class CloudConfig:
    """How masks become clouds."""

    # Voxel edge of the downsampling grid, metres (0 keeps every pixel).
    voxel_size_m: float = 0.003
    # Neighbourhood radius of the normal fit, metres.
    normal_radius_m: float = 0.012
    # Most neighbours used by the normal fit.
    normal_max_nn: int = 30


@dataclasses.dataclass
class SegmentCloud:
    """One segment's cloud: p_C, n_C (N, 3) in camera C; p_B, n_B (N, 3) in base B or None; m."""

    p_C: np.ndarray
    n_C: np.ndarray
    p_B: np.ndarray | None
    n_B: np.ndarray | None


def MaskCloud(depth_m: np.ndarray, intrinsics: CameraIntrinsics, mask: np.ndarray,
              config: CloudConfig | None = None, X_BC=None, *, clean: bool = True) -> SegmentCloud:
    """Back-projects the valid depth under ``mask`` and downsamples it; normals towards C.
    ``clean=False``: ``depth_m`` is already ``CleanDepth``'s output."""
    import open3d as o3d

    config = config or CloudConfig()
    v, u = np.nonzero(mask)
    z = (CleanDepth(depth_m) if clean else depth_m)[v, u].astype(np.float64)
    ok = np.isfinite(z)
    u, v, z = u[ok], v[ok], z[ok]
    p = np.stack([(u - intrinsics.cx) / intrinsics.fx * z, (v - intrinsics.cy) / intrinsics.fy * z,
                  z], axis=1)
    if len(p) < 10:
        raise DrakeUsError(f"A segment mask holds only {len(p)} valid depth pixels; no cloud.")
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    if config.voxel_size_m > 0:
        cloud = cloud.voxel_down_sample(config.voxel_size_m)
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(
        radius=config.normal_radius_m, max_nn=config.normal_max_nn))
    cloud.orient_normals_towards_camera_location(np.zeros(3))
    p_C = np.asarray(cloud.points)
    n_C = np.asarray(cloud.normals)
    p_B = n_B = None
    if X_BC is not None:
        R = X_BC.rotation().matrix()
        p_B = p_C @ R.T + X_BC.translation()
        n_B = n_C @ R.T
    return SegmentCloud(p_C=p_C, n_C=n_C, p_B=p_B, n_B=n_B)


def WritePly(path, p: np.ndarray, n: np.ndarray) -> None:
    """Writes points + normals (N, 3) as a binary PLY."""
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(p, np.float64)))
    cloud.normals = o3d.utility.Vector3dVector(np.asarray(n, np.float64))
    if not o3d.io.write_point_cloud(str(path), cloud):
        raise DrakeUsError(f"Could not write the point cloud {path}.")


def ReadPly(path) -> tuple[np.ndarray, np.ndarray]:
    """Reads a PLY -> (points (N, 3), normals (N, 3)); DrakeUsError when empty or unreadable."""
    import open3d as o3d

    cloud = o3d.io.read_point_cloud(str(path))
    if len(cloud.points) == 0:
        raise DrakeUsError(f"The point cloud {path} is empty or unreadable.")
    return np.asarray(cloud.points), np.asarray(cloud.normals)


def JointPositions(depth_m: np.ndarray, intrinsics: CameraIntrinsics, joints_px: dict,
                   extraction: ArmExtraction, *, clean: bool = True) -> dict:
    """3D joint centres in C (name -> (3,), metres) from their pixels and the extracted masks.

    The skin point under a joint is the median of the valid arm-mask pixels in a 7 x 7 patch
    around it. With the table plane known (robust mode), the joint centre is placed halfway
    between that skin point and the table (an arm lying on a table has its joint centres about
    half its thickness down); where the joint is hidden (no valid arm pixel: an occluding robot
    link, dropout), the pixel's ray is cut with the plane at half the median skin height of the
    segments meeting there. Paper mode returns the skin point and needs the joint visible.
    ``clean=False``: ``depth_m`` is already ``CleanDepth``'s output.
    """
    depth = CleanDepth(depth_m) if clean else depth_m
    p = BackProject(depth, intrinsics)
    arm = extraction.forearm_mask | extraction.upperarm_mask
    plane = extraction.table_plane_C
    segments = {"wrist": (extraction.forearm_mask,), "elbow": (extraction.forearm_mask,
                                                               extraction.upperarm_mask),
                "shoulder": (extraction.upperarm_mask,)}
    out = {}
    for name, uv in joints_px.items():
        u, v = int(round(uv[0])), int(round(uv[1]))
        rows, cols = slice(max(0, v - 3), v + 4), slice(max(0, u - 3), u + 4)
        patch = p[rows, cols][arm[rows, cols]].reshape(-1, 3)
        patch = patch[np.isfinite(patch[:, 2])]
        if len(patch) >= 5:
            q = np.median(patch, axis=0)
            if plane is not None:
                q = q - 0.5 * (plane[:3] @ q + plane[3]) * plane[:3]
        elif plane is not None:
            mask = np.zeros_like(arm)
            for m in segments.get(name, (arm,)):
                mask |= m
            pts = p[mask]
            pts = pts[np.isfinite(pts[:, 2])]
            if len(pts) == 0:
                raise DrakeUsError(f"No valid arm depth to place the {name} in 3D.")
            h = 0.5 * float(np.median(pts @ plane[:3] + plane[3]))
            ray = np.array([(uv[0] - intrinsics.cx) / intrinsics.fx,
                            (uv[1] - intrinsics.cy) / intrinsics.fy, 1.0])
            q = ray * (h - plane[3]) / (plane[:3] @ ray)
        else:
            raise DrakeUsError(f"No valid arm depth at the {name} pixel ({u}, {v}).")
        out[name] = q
    return out
