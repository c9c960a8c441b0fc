"""File formats of the registration CLI: PLY clouds, joints JSON, x,y,z CSV, pose CSV (metres)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from drake_us.errors import DrakeUsError


def ReadCloudPly(path, what: str):
    """``(points (N,3), normals (N,3) or None)`` from a PLY point cloud (or mesh vertices)."""
    path = Path(path)
    if not path.is_file():
        raise DrakeUsError(f"{what} cloud {path} does not exist.")
    import open3d as o3d

    pc = o3d.io.read_point_cloud(str(path))
    p = np.asarray(pc.points, dtype=float)
    if len(p) == 0:
        raise DrakeUsError(f"{what} cloud {path} is empty or not a readable PLY file.")
    n = np.asarray(pc.normals, dtype=float) if pc.has_normals() else None
    return p, n


def WriteCloudPly(path, points: np.ndarray, normals: np.ndarray | None = None) -> None:
    """Writes a PLY point cloud (binary), creating the folder."""
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, float)))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(np.asarray(normals, float))
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    o3d.io.write_point_cloud(str(path), pc)


def ReadJointsJson(path, what: str) -> dict:
    """``{"shoulder": [x,y,z], "elbow": [...], "wrist": [...]}`` -> dict of lists (checked later)."""
    path = Path(path)
    if not path.is_file():
        raise DrakeUsError(f"{what} joints file {path} does not exist.")
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DrakeUsError(f"{what} joints file {path} is not valid JSON: {e}.") from None
    if not isinstance(data, dict):
        raise DrakeUsError(f"{what} joints file {path} must hold an object shoulder/elbow/wrist.")
    return data


def WriteJointsJson(path, joints: dict) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps({k: [float(x) for x in v] for k, v in joints.items()}))


def WriteXyzCsv(path, points: np.ndarray) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, np.asarray(points, float), delimiter=",", header="x,y,z", comments="",
               fmt="%.9f")


def WritePosesCsv(path, poses: np.ndarray) -> None:
    """(K, 7) rows x, y, z, qw, qx, qy, qz with a header."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, np.asarray(poses, float), delimiter=",", header="x,y,z,qw,qx,qy,qz",
               comments="", fmt="%.9f")


def ReadXyzCsv(path, what: str) -> np.ndarray:
    """Reads columns x, y, z (by header name) from a CSV file; DrakeUsError on any problem."""
    path = Path(path)
    if not path.is_file():
        raise DrakeUsError(f"{what} file {path} does not exist.")
    try:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
    except (OSError, UnicodeDecodeError) as e:
        raise DrakeUsError(f"cannot read {what} file {path}: {e}.") from None
    rows = [r for r in rows if r and any(c.strip() for c in r)]
    if not rows:
        raise DrakeUsError(f"{what} file {path} is empty.")
    header = [c.strip().lower() for c in rows[0]]
    if not all(c in header for c in ("x", "y", "z")):
        raise DrakeUsError(
            f"{what} file {path} must have a header with columns x, y, z; got {rows[0]}.")
    cols = [header.index(c) for c in ("x", "y", "z")]
    try:
        data = np.array([[float(r[c]) for c in cols] for r in rows[1:]], dtype=float)
    except (ValueError, IndexError):
        raise DrakeUsError(f"{what} file {path} has a row that is not three numbers.") from None
    if len(data) == 0:
        raise DrakeUsError(f"{what} file {path} has no data rows.")
    if not np.all(np.isfinite(data)):
        raise DrakeUsError(f"{what} file {path} has non-finite values.")
    return data.reshape(-1, 3)
