"""Building an atlas from any label volume, and reading it back.

``BuildAtlasFromLabels`` runs the paper's atlas pipeline (Sec. IV-A) on an integer label volume,
ours or a user's annotated MRI, and writes the atlas directory:

=========================  =====================================================================
``labels.nii.gz``          the label volume (uint8 when it fits), affine in mm
``labels.json``            ``{"name": value}``
``landmarks.json``         ``{"shoulder": [x, y, z], "elbow": ..., "wrist": ...}``, metres
``skin.ply``               dense skin cloud with outward normals, metres (binary PLY)
``vessels/radial.csv``     ``x,y,z,radius``, metres, ordered wrist -> elbow (distal first); radius:
                           the lumen's area-equivalent radius normal to the centerline
``vessels/brachial.csv``   ``x,y,z,radius``, metres, ordered elbow -> shoulder (distal first)
``trajectory.csv``         ``x,y,z,nx,ny,nz``, one row per centerline point: the radial rows
                           (wrist -> elbow) then the brachial rows (elbow -> shoulder)
``atlas.json``             metadata: rows per vessel in ``trajectory.csv``, voxel size, settings
=========================  =====================================================================

Every position is in the label volume's world frame in metres (the NIfTI world in mm / 1000); for
our own atlas that is the arm frame A. A vessel whose label is absent is left out (its CSV is not
written); a volume with neither artery is refused.
"""

# No `from __future__ import annotations`: yaml_load_typed needs real field types.

import dataclasses
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drake_us.atlas.pipeline import io
from drake_us.atlas.pipeline.centerline import ExtractCenterline
from drake_us.atlas.pipeline.skin import DenseSkinCloud
from drake_us.atlas.pipeline.trajectory import NearestSkinPoints
from drake_us.errors import DrakeUsError

_log = logging.getLogger(__name__)

VESSEL_ORDER = ("radial", "brachial")
# Each vessel runs from its distal landmark to its proximal one.
_VESSEL_ENDS = {"radial": ("wrist", "elbow"), "brachial": ("elbow", "shoulder")}
TRAJECTORY_COLUMNS = ("x", "y", "z", "nx", "ny", "nz")
VESSEL_COLUMNS = ("x", "y", "z", "radius")


@dataclass
class AtlasPipelineConfig:
    """Settings of the atlas pipeline (defaults are the ones our atlas is built with)."""

    # Grid cell of the dense skin cloud, m: one point per cell the skin crosses (~1 mm apart).
    skin_spacing_m: float = 1.0e-3
    # Taubin (lambda/mu Laplacian) smoothing passes over the marching-cubes skin mesh.
    skin_smooth_iterations: int = 10
    # Gaussian scale of the moving-least-squares projection of the skin cloud, m.
    skin_mls_radius_m: float = 2.0e-3
    # Arc length between centerline points (and so between trajectory points), m.
    centerline_spacing_m: float = 1.0e-3
    # Gaussian scale of the smoothing of the centerline and lumen size along the vessel, m.
    centerline_smooth_m: float = 1.5e-3
    # Gaussian scale of the smoothing of the lumen's ellipticity along the vessel, m.
    ellipse_smooth_m: float = 6.0e-3
    # Length of vessel whose voxels fix each point's area-equivalent radius, m.
    radius_window_m: float = 5.0e-3
    # Scale of the smoothing of the area-equivalent radius along the vessel, m (longer where the
    # voxels leave the radius free, e.g. along a grid axis).
    radius_smooth_m: float = 5.0e-3
    # How far outside the label volume's bounding box a landmark may lie, m (catches mm files).
    landmark_margin_m: float = 0.05
    # Seed of the random sampling of the skin mesh (the result is reproducible).
    seed: int = 0


def LoadAtlasPipelineConfig(path: "str | Path | None" = None) -> AtlasPipelineConfig:
    """Reads an AtlasPipelineConfig from YAML (omitted keys keep their defaults); None -> the
    defaults. Example::

        skin_spacing_m: 0.0015
        skin_smooth_iterations: 20
    """
    from drake_us.yaml_config import LoadConfigFile

    return LoadConfigFile(AtlasPipelineConfig, path, what="atlas pipeline config")


@dataclass
class AtlasData:
    """An atlas: skin cloud, landmarks, vessel centerlines and the template trajectory.

    All in the label volume's world frame (our atlas: arm frame A), metres.
    """

    # (N, 3) dense skin points.
    skin_points: np.ndarray
    # (N, 3) unit outward skin normals.
    skin_normals: np.ndarray
    # {"shoulder", "elbow", "wrist"}: (3,) joint centres.
    landmarks: dict[str, np.ndarray]
    # {"radial", "brachial"}: (M, 4) centerline x, y, z and the lumen's area-equivalent radius
    # (sqrt(section area / pi), normal to the centerline, sub-voxel), distal first.
    vessels: dict[str, np.ndarray]
    # (K, 6) trajectory x, y, z, nx, ny, nz: nearest skin point of each centerline point.
    trajectory: np.ndarray
    # (K,) the vessel name of each trajectory row.
    trajectory_vessel: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=object))


def _OrientDistalFirst(c: np.ndarray, vessel: str, landmarks: dict[str, np.ndarray]) -> np.ndarray:
    distal, proximal = (landmarks[n] for n in _VESSEL_ENDS[vessel])

    def score(p):
        return np.linalg.norm(p - distal) - np.linalg.norm(p - proximal)

    return c if score(c[0, :3]) <= score(c[-1, :3]) else c[::-1].copy()


def _LabelCounts(labels: np.ndarray) -> np.ndarray:
    """(65536,) voxel count of every label value, slab by slab (no volume-sized int64 copy)."""
    counts = np.zeros(65536, dtype=np.int64)
    if labels.size and (labels.min() < 0 or labels.max() > 65535):
        raise DrakeUsError("the label volume holds labels outside 0..65535.")
    for i in range(0, labels.shape[0], 64):
        counts += np.bincount(labels[i:i + 64].ravel(), minlength=65536)
    return counts


def _CheckLandmarksInside(landmarks, labels_shape, grid: io.VoxelGrid, margin_m: float):
    corners = np.array([[i, j, k] for i in (0, labels_shape[0] - 1)
                        for j in (0, labels_shape[1] - 1) for k in (0, labels_shape[2] - 1)])
    p = grid.IndexToWorld_m(corners)
    lo, hi = p.min(axis=0) - margin_m, p.max(axis=0) + margin_m
    for name, q in landmarks.items():
        if np.any(q < lo) or np.any(q > hi):
            raise DrakeUsError(
                f"landmark {name} at {np.round(q, 4).tolist()} m lies outside the label volume "
                f"(world box {np.round(lo + margin_m, 3).tolist()} .. "
                f"{np.round(hi - margin_m, 3).tolist()} m); landmarks are in metres in the "
                "volume's world frame (NIfTI mm / 1000).")


def BuildAtlasFromLabels(labels: np.ndarray, affine_mm: np.ndarray, label_map: dict[str, int],
                         landmarks_A: dict[str, np.ndarray], out_dir: str | Path | None, *,
                         config: AtlasPipelineConfig | None = None) -> AtlasData:
    """Runs the atlas pipeline on a label volume and (unless ``out_dir`` is None) writes it.

    labels: (I, J, K) integer labels; affine_mm: (4, 4) voxel index -> world millimetres
    (isotropic voxels, rotation allowed); label_map: {"name": value} (must name ``radial_artery``
    and/or ``brachial_artery``, or an accepted alias of ``io.VESSEL_LABEL_NAMES``);
    landmarks_A: {"shoulder", "elbow", "wrist": (3,)} world metres.
    Raises DrakeUsError for bad input (see ``io``).
    """
    config = config or AtlasPipelineConfig()
    labels = np.asarray(labels)
    if labels.ndim != 3 or not np.issubdtype(labels.dtype, np.integer):
        raise DrakeUsError(f"the label volume must be a 3-D integer array, got shape "
                           f"{labels.shape} of {labels.dtype}.")
    grid = io.GridFromAffine(affine_mm)
    label_map = io.CheckLabelMap(label_map)
    landmarks = io.CheckLandmarks(landmarks_A)
    _CheckLandmarksInside(landmarks, labels.shape, grid, config.landmark_margin_m)

    vessel_values = io.FindVesselLabels(label_map)
    if not vessel_values:
        accepted = "; ".join(f"{v}: {', '.join(n)}" for v, n in io.VESSEL_LABEL_NAMES.items())
        raise DrakeUsError(f"the label map names no target artery (accepted names, {accepted}).")
    counts = _LabelCounts(labels)
    present = {v: val for v, val in vessel_values.items() if counts[val] > 0}
    if not present:
        raise DrakeUsError(
            "the label volume holds no voxel of its artery label(s) "
            + ", ".join(f"{v} = {val}" for v, val in vessel_values.items()) + ".")
    # Reported in atlas.json and the log, not as a warning: a failing build must print one line.
    unnamed = sorted(set(np.flatnonzero(counts).tolist()) - set(label_map.values()) - {0})
    if unnamed:
        _log.info("label values %s are in the volume but not in the label map", unnamed)

    background = label_map.get("background", 0)
    h = grid.h_mm
    p_VS, n_VS = DenseSkinCloud(
        labels != background, h, spacing_mm=config.skin_spacing_m * 1e3,
        smooth_iterations=config.skin_smooth_iterations,
        mls_radius_mm=config.skin_mls_radius_m * 1e3, seed=config.seed)
    skin_points = grid.VToWorld_m(p_VS)
    skin_normals = grid.RotateToWorld(n_VS)

    vessels: dict[str, np.ndarray] = {}
    for vessel in VESSEL_ORDER:
        if vessel not in present:
            continue
        c_V = ExtractCenterline(
            labels == present[vessel], h, spacing_mm=config.centerline_spacing_m * 1e3,
            smooth_mm=config.centerline_smooth_m * 1e3,
            ellipse_smooth_mm=config.ellipse_smooth_m * 1e3,
            radius_window_mm=config.radius_window_m * 1e3,
            radius_smooth_mm=config.radius_smooth_m * 1e3, name=f"{vessel} artery")
        c = np.column_stack([grid.VToWorld_m(c_V[:, :3]), c_V[:, 3] * 1e-3])
        vessels[vessel] = _OrientDistalFirst(c, vessel, landmarks)

    parts, names = [], []
    for vessel, c in vessels.items():
        traj, _ = NearestSkinPoints(c[:, :3], skin_points, skin_normals)
        parts.append(traj)
        names += [vessel] * len(traj)
    atlas = AtlasData(skin_points=skin_points, skin_normals=skin_normals, landmarks=landmarks,
                      vessels=vessels, trajectory=np.vstack(parts),
                      trajectory_vessel=np.array(names, dtype=object))
    if out_dir is not None:
        SaveAtlas(out_dir, atlas, labels=labels, affine_mm=affine_mm, label_map=label_map,
                  config=config, extra={"unnamed_label_values": unnamed})
    return atlas


def SaveAtlas(out_dir: str | Path, atlas: AtlasData, *, labels: np.ndarray | None = None,
              affine_mm: np.ndarray | None = None, label_map: dict[str, int] | None = None,
              config: AtlasPipelineConfig | None = None, extra: dict | None = None) -> Path:
    """Writes the atlas directory (layout in the module docstring); returns it. ``extra``:
    more JSON-able metadata for ``atlas.json``."""
    out = Path(out_dir)
    try:
        (out / "vessels").mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise DrakeUsError(f"cannot create the output directory {out} ({e.strerror}).") from None
    if labels is not None:
        io.SaveLabelVolume(out / "labels.nii.gz", labels, affine_mm)
    if label_map is not None:
        io.SaveJson(out / "labels.json", label_map)
    io.SaveJson(out / "landmarks.json", {k: atlas.landmarks[k] for k in io.LANDMARK_NAMES})
    io.WriteSkinPly(out / "skin.ply", atlas.skin_points, atlas.skin_normals)
    for vessel in VESSEL_ORDER:
        path = out / "vessels" / f"{vessel}.csv"
        if vessel in atlas.vessels:
            io.WriteCsv(path, VESSEL_COLUMNS, atlas.vessels[vessel])
        elif path.exists():
            path.unlink()  # a stale file from an earlier run would be read back as this atlas's
    io.WriteCsv(out / "trajectory.csv", TRAJECTORY_COLUMNS, atlas.trajectory)
    meta = {
        "units": "metres (labels.nii.gz affine: millimetres)",
        "trajectory_order": [v for v in VESSEL_ORDER if v in atlas.vessels],
        "trajectory_rows": {v: int(np.sum(atlas.trajectory_vessel == v)) for v in atlas.vessels},
        "num_skin_points": int(len(atlas.skin_points)),
        # What the radius column means (before issue 13 it was the maximal inscribed sphere's):
        # a reader can tell an atlas built by an older pipeline from this one.
        "vessel_radius": "area_equivalent",
    }
    if affine_mm is not None:
        meta["voxel_size_m"] = io.GridFromAffine(affine_mm).h_mm * 1e-3
    if config is not None:
        meta["config"] = dataclasses.asdict(config)
    meta.update(extra or {})
    io.SaveJson(out / "atlas.json", meta)
    return out


def LoadAtlas(atlas_dir: str | Path) -> AtlasData:
    """Reads an atlas directory written by BuildAtlasFromLabels / SaveAtlas.

    The trajectory rows are attributed to vessels in the documented order: the radial rows
    first (as many as ``vessels/radial.csv`` has), then the brachial ones.
    """
    d = Path(atlas_dir)
    if not d.is_dir():
        raise DrakeUsError(f"atlas directory {d} does not exist.")
    landmarks = io.LoadLandmarks(d / "landmarks.json")
    p, n = io.ReadSkinPly(d / "skin.ply")
    vessels = {v: io.ReadCsv(d / "vessels" / f"{v}.csv", VESSEL_COLUMNS)
               for v in VESSEL_ORDER if (d / "vessels" / f"{v}.csv").is_file()}
    if not vessels:
        raise DrakeUsError(f"atlas {d} has no vessels/radial.csv or vessels/brachial.csv.")
    traj = io.ReadCsv(d / "trajectory.csv", TRAJECTORY_COLUMNS)
    total = sum(len(c) for c in vessels.values())
    if len(traj) != total:
        raise DrakeUsError(f"atlas {d}: trajectory.csv has {len(traj)} rows but the vessel "
                           f"centerlines have {total} points.")
    names = np.array([v for v, c in vessels.items() for _ in range(len(c))], dtype=object)
    return AtlasData(skin_points=p, skin_normals=n, landmarks=landmarks, vessels=vessels,
                     trajectory=traj, trajectory_vessel=names)


def LoadAtlasInputs(labels_path: str | Path, label_map_path: str | Path,
                    landmarks_path: str | Path):
    """Reads a user's label volume, label map and landmarks -> (labels, affine_mm, map, marks).

    The affine is checked here too, so that a bad grid is reported before any work is done.
    """
    labels, affine = io.LoadLabelVolume(labels_path)
    io.GridFromAffine(affine, source=f"label volume {labels_path}")
    return labels, affine, io.LoadLabelMap(label_map_path), io.LoadLandmarks(landmarks_path)


__all__ = ["AtlasData", "AtlasPipelineConfig", "BuildAtlasFromLabels", "LoadAtlas",
           "LoadAtlasInputs", "SaveAtlas", "TRAJECTORY_COLUMNS", "VESSEL_COLUMNS", "VESSEL_ORDER"]
