"""Reading and writing the atlas files: NIfTI label volumes, ``labels.json``, ``landmarks.json``,
vessel CSVs, the trajectory CSV and the dense skin cloud (``skin.ply``).

Units: NIfTI affines stay in millimetres (the NIfTI convention); every other file is in metres, in
the volume's world frame (for our own atlas that is the arm frame A). A user's MRI is accepted as
long as its voxels are isotropic and its affine is a rotation (possibly with a reflection) times the
voxel size plus a translation: oblique acquisitions are handled, sheared or anisotropic grids are
refused with a clear message (resample them first, e.g. with ``nibabel.processing.conform``).
"""

from __future__ import annotations

import json
import logging
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drake_us.errors import DrakeUsError

_log = logging.getLogger(__name__)

LANDMARK_NAMES = ("shoulder", "elbow", "wrist")

# Names accepted for the two target arteries in labels.json (compared after lower-casing and
# turning spaces / hyphens / dots into underscores). Our own anatomy model uses the first one.
VESSEL_LABEL_NAMES: dict[str, tuple[str, ...]] = {
    "radial": ("radial_artery", "radial", "a_radialis", "arteria_radialis", "artery_radial"),
    "brachial": (
        "brachial_artery", "brachial", "a_brachialis", "arteria_brachialis", "artery_brachial"),
}

# Relative tolerance on voxel sizes and on the orthogonality of the affine's columns.
_AFFINE_RTOL = 1e-3


@dataclass(frozen=True)
class VoxelGrid:
    """The geometry of a label volume: world (mm) = R_WV @ (h_mm * index) + p_WV_mm.

    Fields:
      h_mm: isotropic voxel edge length, millimetres.
      R_WV: (3, 3) orthonormal matrix (det +-1): axes of the scaled index frame V in the world.
      p_WV_mm: (3,) world position of voxel (0, 0, 0), millimetres.
    """

    h_mm: float
    R_WV: np.ndarray
    p_WV_mm: np.ndarray

    def IndexToWorld_m(self, ijk: np.ndarray) -> np.ndarray:
        """(N, 3) fractional voxel indices -> (N, 3) world positions in metres."""
        ijk = np.asarray(ijk, dtype=float)
        return (ijk * self.h_mm @ self.R_WV.T + self.p_WV_mm) * 1e-3

    def VToWorld_m(self, p_V_mm: np.ndarray) -> np.ndarray:
        """(N, 3) positions in the scaled index frame V (mm) -> (N, 3) world positions (m)."""
        return (np.asarray(p_V_mm, dtype=float) @ self.R_WV.T + self.p_WV_mm) * 1e-3

    def WorldToV_mm(self, p_W_m: np.ndarray) -> np.ndarray:
        """(N, 3) world positions (m) -> (N, 3) positions in the scaled index frame V (mm)."""
        return (np.asarray(p_W_m, dtype=float) * 1e3 - self.p_WV_mm) @ self.R_WV

    def RotateToWorld(self, v_V: np.ndarray) -> np.ndarray:
        """(N, 3) directions in V -> (N, 3) directions in the world (normals, tangents)."""
        return np.asarray(v_V, dtype=float) @ self.R_WV.T


def GridFromAffine(affine_mm: np.ndarray, *, source: str = "label volume") -> VoxelGrid:
    """Checks a (4, 4) voxel-to-mm affine and splits it into voxel size, rotation and origin.

    Raises DrakeUsError for a non-finite, sheared or non-isotropic affine, naming ``source``.
    """
    A = np.asarray(affine_mm, dtype=float)
    if A.shape != (4, 4) or not np.all(np.isfinite(A)):
        raise DrakeUsError(f"{source}: the affine must be a finite 4x4 matrix, got {A.tolist()}.")
    M = A[:3, :3]
    sizes = np.linalg.norm(M, axis=0)
    if np.any(sizes <= 0):
        raise DrakeUsError(f"{source}: the affine is singular (a voxel axis has zero length).")
    if np.max(sizes) - np.min(sizes) > _AFFINE_RTOL * np.max(sizes):
        raise DrakeUsError(
            f"{source}: voxels are not isotropic ({', '.join(f'{s:.4g}' for s in sizes)} mm); "
            "resample the volume to isotropic voxels first.")
    R = M / sizes
    gram = R.T @ R
    if np.max(np.abs(gram - np.eye(3))) > _AFFINE_RTOL:
        raise DrakeUsError(
            f"{source}: the affine is sheared (voxel axes are not orthogonal); resample the volume "
            "onto an orthogonal grid first.")
    # Re-orthonormalise to remove round-off (the nearest orthogonal matrix, SVD).
    U, _, Vt = np.linalg.svd(R)
    return VoxelGrid(h_mm=float(np.mean(sizes)), R_WV=U @ Vt, p_WV_mm=A[:3, 3].copy())


def LoadLabelVolume(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Reads an integer label volume from NIfTI (``.nii`` or ``.nii.gz``).

    Returns (labels (I, J, K) integer array, affine_mm (4, 4) voxel index -> world millimetres).
    Raises DrakeUsError for a missing, truncated or corrupt file, a volume that is not 3-D, or
    labels that are not integers.
    """
    import nibabel as nib

    path = Path(path)
    if not path.is_file():
        raise DrakeUsError(f"label volume {path} does not exist.")
    try:
        img = nib.load(str(path))
        data = np.asanyarray(img.dataobj)
        affine = np.array(img.affine, dtype=float)
    except Exception as e:  # nibabel raises many types (EOFError, zlib.error, ImageFileError...).
        detail = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise DrakeUsError(
            f"cannot read label volume {path}: truncated or corrupt NIfTI file ({detail}).") from None
    if data.ndim == 4 and data.shape[3] == 1:
        data = data[..., 0]
    if data.ndim != 3:
        raise DrakeUsError(f"label volume {path} must be 3-D, got shape {tuple(data.shape)}.")
    if not np.issubdtype(data.dtype, np.integer):
        if not np.all(np.isfinite(data)) or np.any(data != np.round(data)):
            raise DrakeUsError(
                f"label volume {path} holds non-integer values; expected integer labels.")
        data = data.astype(np.int64)
    if data.size and (data.min() < 0 or data.max() > 65535):
        raise DrakeUsError(f"label volume {path} holds labels outside 0..65535.")
    return np.ascontiguousarray(data), affine


def SaveLabelVolume(path: str | Path, labels: np.ndarray, affine_mm: np.ndarray) -> None:
    """Writes (I, J, K) integer labels and a (4, 4) mm affine as NIfTI (uint8 when they fit)."""
    import nibabel as nib

    labels = np.asarray(labels)
    dtype = np.uint8 if labels.size == 0 or labels.max() <= 255 else np.uint16
    img = nib.Nifti1Image(labels.astype(dtype), np.asarray(affine_mm, dtype=float))
    img.header.set_xyzt_units("mm")
    img.set_qform(np.asarray(affine_mm, dtype=float), code=1)
    img.set_sform(np.asarray(affine_mm, dtype=float), code=1)
    nib.save(img, str(path))


def _ReadJson(path: Path, what: str):
    if not path.is_file():
        raise DrakeUsError(f"{what} {path} does not exist.")
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DrakeUsError(f"{what} {path} is not valid JSON ({e}).") from None


def CheckLabelMap(label_map, *, source: str = "label map") -> dict[str, int]:
    """Validates ``{"name": value}`` with distinct integer values 0..65535; returns a clean copy."""
    if not isinstance(label_map, dict) or not label_map:
        raise DrakeUsError(
            f'{source} must be a non-empty JSON object {{"name": value}}, e.g. '
            '{"background": 0, "skin": 1, "radial_artery": 8}.')
    out: dict[str, int] = {}
    for name, value in label_map.items():
        if isinstance(value, str) and re.fullmatch(r"\s*\d+\s*", str(name)):
            raise DrakeUsError(
                f'{source} maps values to names ("{name}": "{value}"); expected names to values, '
                f'e.g. {{"{value}": {name}}}.')
        if isinstance(value, bool) or not isinstance(value, (int, float)) or (
                isinstance(value, float) and (not math.isfinite(value) or value != int(value))):
            raise DrakeUsError(
                f'{source}: the value of "{name}" must be an integer label, got {value!r}.')
        if not 0 <= int(value) <= 65535:
            raise DrakeUsError(f'{source}: the value of "{name}" ({value}) is outside 0..65535.')
        out[str(name)] = int(value)
    values = list(out.values())
    dupes = sorted({v for v in values if values.count(v) > 1})
    if dupes:
        raise DrakeUsError(f"{source}: label value(s) {dupes} are used by more than one name.")
    return out


def LoadLabelMap(path: str | Path) -> dict[str, int]:
    """Reads ``labels.json`` (``{"name": value}``)."""
    path = Path(path)
    return CheckLabelMap(_ReadJson(path, "label map"), source=f"label map {path}")


def CheckLandmarks(landmarks, *, source: str = "landmarks") -> dict[str, np.ndarray]:
    """Validates ``{"shoulder": [x,y,z], "elbow": ..., "wrist": ...}`` (metres, finite)."""
    if not isinstance(landmarks, dict):
        raise DrakeUsError(
            f'{source} must be a JSON object {{"shoulder": [x, y, z], "elbow": [...], '
            '"wrist": [...]}} in metres.')
    missing = [n for n in LANDMARK_NAMES if n not in landmarks]
    if missing:
        raise DrakeUsError(f"{source} lacks the landmark(s) {', '.join(missing)} "
                           f"(need {', '.join(LANDMARK_NAMES)}, in metres).")
    out = {}
    for name in LANDMARK_NAMES:
        try:
            p = np.asarray(landmarks[name], dtype=float)
        except (TypeError, ValueError):
            p = np.full(0, np.nan)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise DrakeUsError(f'{source}: "{name}" must be three finite numbers [x, y, z] in '
                               f"metres, got {landmarks[name]!r}.")
        out[name] = p
    return out


def LoadLandmarks(path: str | Path) -> dict[str, np.ndarray]:
    """Reads ``landmarks.json`` -> {"shoulder", "elbow", "wrist": (3,) metres}."""
    path = Path(path)
    return CheckLandmarks(_ReadJson(path, "landmarks file"), source=f"landmarks file {path}")


def SaveJson(path: str | Path, data) -> None:
    """Writes JSON, turning numpy arrays and scalars into lists and floats."""

    def _Default(o):
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, Path):
            return str(o)
        raise TypeError(f"not JSON-able: {type(o).__name__}")

    Path(path).write_text(json.dumps(data, indent=2, default=_Default) + "\n")


def _NormaliseName(name: str) -> str:
    return re.sub(r"[\s\-.]+", "_", name.strip().lower())


def FindVesselLabels(label_map: dict[str, int]) -> dict[str, int]:
    """{"radial": value, "brachial": value} for the vessel names of VESSEL_LABEL_NAMES present."""
    by_name = {_NormaliseName(n): v for n, v in label_map.items()}
    found = {}
    for vessel, names in VESSEL_LABEL_NAMES.items():
        for n in names:
            if n in by_name:
                found[vessel] = by_name[n]
                break
    return found


def WriteCsv(path: str | Path, columns: tuple[str, ...], data: np.ndarray) -> None:
    """Writes an (N, len(columns)) float array with a header line, full double precision."""
    data = np.asarray(data, dtype=float).reshape(-1, len(columns))
    np.savetxt(str(path), data, delimiter=",", header=",".join(columns), comments="", fmt="%.9g")


def ReadCsv(path: str | Path, columns: tuple[str, ...]) -> np.ndarray:
    """Reads a CSV written by WriteCsv and checks its header; returns (N, len(columns))."""
    path = Path(path)
    if not path.is_file():
        raise DrakeUsError(f"atlas file {path} does not exist.")
    with open(path) as f:
        header = f.readline().strip()
    if header.replace(" ", "") != ",".join(columns):
        raise DrakeUsError(f"{path}: expected the header {','.join(columns)}, got {header!r}.")
    try:
        data = np.loadtxt(str(path), delimiter=",", skiprows=1, ndmin=2)
    except ValueError as e:
        raise DrakeUsError(f"{path} is not a numeric CSV ({e}).") from None
    if data.size == 0:
        data = np.zeros((0, len(columns)))
    if data.shape[1] != len(columns) or not np.all(np.isfinite(data)):
        raise DrakeUsError(f"{path}: expected {len(columns)} finite columns per row.")
    return data


def WriteSkinPly(path: str | Path, p_S: np.ndarray, n_S: np.ndarray) -> None:
    """Writes (N, 3) skin points and (N, 3) unit outward normals (metres) as a PLY point cloud."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(np.asarray(p_S, dtype=float))
    pcd.normals = o3d.utility.Vector3dVector(np.asarray(n_S, dtype=float))
    if not o3d.io.write_point_cloud(str(path), pcd, write_ascii=False):
        raise DrakeUsError(f"could not write {path}.")


def ReadSkinPly(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Reads ``skin.ply`` -> (points (N, 3), normals (N, 3)), metres."""
    import open3d as o3d

    path = Path(path)
    if not path.is_file():
        raise DrakeUsError(f"atlas file {path} does not exist.")
    pcd = o3d.io.read_point_cloud(str(path))
    p = np.asarray(pcd.points)
    n = np.asarray(pcd.normals)
    if len(p) == 0 or n.shape != p.shape:
        raise DrakeUsError(f"{path} holds no skin points with normals.")
    return p.copy(), n.copy()
