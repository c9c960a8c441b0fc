"""The registration's source: an atlas arm and its scan path.

Two kinds:

* ``pipeline`` (the default): the V1 atlas built by the atlas pipeline (``drake-us atlas``: the
  anatomy model rasterised to a label volume, marching-cubes skin, extracted centrelines and the
  pipeline's ``trajectory.csv``), built once and cached on disk (``AtlasCacheDir``), or a user's
  own atlas folder of the same layout (``drake-us atlas --labels ...``; ``LoadAtlasSource``);
* ``analytic``: the anatomy model's own skin and centrelines (built in well under a second).

One definition of the scan trajectory throughout, the paper's (Sec. IV-A): the skin point nearest
each centreline point of the brachial and radial arteries (where the skin normal passes through
the artery, so the beam along the normal meets it), as the atlas pipeline writes
``trajectory.csv``. The path is its part from ``upper_arm_start_fraction`` of the upper arm down
across the elbow to the wrist.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
from pathlib import Path

import numpy as np

from drake_us.errors import DrakeUsError
from drake_us.registration.clouds import SegmentLabels
from drake_us.registration.config import RegistrationConfig
from drake_us.registration.register import ArmCloud

_log = logging.getLogger(__name__)

ATLAS_SUBJECT = "V1"
SOURCE_KINDS = ("pipeline", "analytic")
# Bumped when what the cached atlas holds changes (the cache folder's name carries it).
_CACHE_VERSION = 1
_ATLAS_VOXEL_M = 0.5e-3
# Gaussian scale along the atlas's trajectory of its smoothing, m (LoadAtlasSource). On the V1
# atlas against V1's exact skin trajectory: cross-track mean 0.34 / 0.50 mm (radial / brachial),
# max 1.66 / 2.13 mm as written; 0.12 / 0.16 mm, max 0.51 / 1.00 mm smoothed; well under the
# probe's 40 mm array.
PATH_SMOOTH_M = 5.0e-3


def ArmModelOf(subject_id: str, elbow_deg: float):
    """The anatomical arm model, or a DrakeUsError when the atlas stage is not installed."""
    try:
        from drake_us.atlas.anatomy import ArmModel, GetSubject
    except ImportError as e:
        raise DrakeUsError(f"the atlas anatomy model is not available ({e}).") from None
    return ArmModel(GetSubject(subject_id), float(elbow_deg))


def SkinTrajectory(model, *, skin=None, spacing_m: float = 1.0e-3) -> np.ndarray:
    """(K, 3) the paper's trajectory of an anatomy model, shoulder -> wrist, in A: the skin point
    nearest each centreline point of the brachial then the radial artery. ``skin``: ``(points,
    unit outward normals)`` of the model's skin (default: sampled every ``spacing_m``)."""
    from drake_us.atlas.pipeline.trajectory import SkinFeet

    p, n = skin if skin is not None else model.SampleSkin(spacing_m)
    brach = model.VesselCenterline("brachial_artery")[::-1, :3]  # shoulder -> elbow
    radial = model.VesselCenterline("radial_artery")[::-1, :3]  # elbow -> wrist
    c = np.concatenate([brach, radial[1:]])
    # The surface's nearest point, not the nearest sample's (up to 0.7 mm off the exact
    # trajectory with 1 mm samples, 0.26 mm so).
    traj, _ = SkinFeet(c, p, n)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(traj, axis=0), axis=1) > 1e-9])
    return traj[keep]


def PaperPath(traj: np.ndarray, joints: dict, *, start_fraction: float = 1.0 / 3.0,
              step_m: float = 2.0e-3) -> np.ndarray:
    """The part of ``traj`` from ``start_fraction`` of the upper arm to the wrist, every step_m."""
    sh, el = joints["shoulder"], joints["elbow"]
    ax = el - sh
    t = (traj - sh) @ ax / (ax @ ax)
    keep = (SegmentLabels(traj, joints) == 1) | (t >= start_fraction)
    path = traj[int(np.argmax(keep)):]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    idx = np.unique(np.searchsorted(s, np.arange(0.0, s[-1], step_m)))
    return path[idx]


def AtlasSource(*, spacing_m: float = 2.0e-3, subject: str = ATLAS_SUBJECT,
                start_fraction: float = 1.0 / 3.0, kind: str = "pipeline",
                atlas_dir: "str | Path | None" = None):
    """``(ArmCloud in A, path (K, 3), full trajectory (M, 3))`` of the straight-arm atlas.

    ``kind``: ``pipeline`` (the pipeline's atlas of ``subject``, cached; see AtlasCacheDir) or
    ``analytic`` (the anatomy model's skin and centrelines); ``atlas_dir``: a user's atlas folder
    instead (``drake-us atlas`` layout), which overrides ``kind`` and ``subject``.
    """
    if atlas_dir is not None:
        return LoadAtlasSource(atlas_dir, spacing_m=spacing_m, start_fraction=start_fraction)
    if kind == "pipeline":
        return LoadAtlasSource(PipelineAtlasDir(subject), spacing_m=spacing_m,
                               start_fraction=start_fraction)
    if kind != "analytic":
        raise DrakeUsError(f"the atlas source must be one of {', '.join(SOURCE_KINDS)}, got "
                           f"{kind!r}.")
    m = ArmModelOf(subject, 180.0)
    p, n = m.SampleSkin(spacing_m)
    joints = {k: np.asarray(v, float) for k, v in m.landmarks_A.items()}
    traj = SkinTrajectory(m, skin=m.SampleSkin(1.0e-3))
    return ArmCloud(p, joints, n), PaperPath(traj, joints, start_fraction=start_fraction), traj


def AtlasCacheDir() -> Path:
    """Where built atlases are kept: ``$DRAKE_US_CACHE`` or the user cache dir
    (``$XDG_CACHE_HOME`` or ``~/.cache``) + ``/drake_us``."""
    root = os.environ.get("DRAKE_US_CACHE")
    if root:
        return Path(root)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "drake_us"


def PipelineAtlasDir(subject: str = ATLAS_SUBJECT) -> Path:
    """The atlas pipeline's straight-arm atlas of ``subject`` (``drake-us atlas`` for V1), built
    on first use (about half a minute) into AtlasCacheDir() and reused after; the folder name
    carries a hash of the pipeline settings, so a changed default rebuilds."""
    from drake_us.atlas.anatomy import LABELS
    from drake_us.atlas.pipeline import AtlasPipelineConfig, BuildAtlasFromLabels
    import dataclasses as dc

    config = AtlasPipelineConfig()
    key = json.dumps({"v": _CACHE_VERSION, "subject": subject, "voxel_m": _ATLAS_VOXEL_M,
                      "config": dc.asdict(config)}, sort_keys=True)
    name = f"atlas-{subject}-180-{hashlib.sha1(key.encode()).hexdigest()[:10]}"
    out = AtlasCacheDir() / name
    if (out / "atlas.json").is_file():
        return out
    _log.info("building the %s atlas with the atlas pipeline into %s (once)", subject, out)
    tmp = out.with_name(out.name + f".tmp{os.getpid()}")
    try:
        tmp.parent.mkdir(parents=True, exist_ok=True)
        m = ArmModelOf(subject, 180.0)
        labels, affine_mm = m.Rasterize(voxel_size_m=_ATLAS_VOXEL_M)
        BuildAtlasFromLabels(labels, affine_mm, dict(LABELS), m.landmarks_A, tmp, config=config)
        try:
            tmp.rename(out)
        except OSError:  # another process finished first: keep theirs
            if not (out / "atlas.json").is_file():
                raise
    except OSError as e:
        raise DrakeUsError(f"cannot write the atlas cache {out} ({e.strerror}); set "
                           "DRAKE_US_CACHE to a writable folder.") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def LoadAtlasSource(atlas_dir: "str | Path", *, spacing_m: float = 2.0e-3,
                    start_fraction: float = 1.0 / 3.0, path_smooth_m: float = PATH_SMOOTH_M):
    """``(ArmCloud, path (K, 3), full trajectory (M, 3))`` from an atlas folder (``drake-us
    atlas`` layout, frame of its landmarks, metres): the skin cloud reduced to ``spacing_m``
    voxels with its normals, the landmarks, and the paper's path from its ``trajectory.csv``
    (brachial rows shoulder -> elbow, then radial rows elbow -> wrist), smoothed over
    ``path_smooth_m`` of arc length and put back on the skin (SmoothSkinPath; 0: as written)."""
    from drake_us.atlas.pipeline import LoadAtlas
    from drake_us.atlas.pipeline.trajectory import SmoothSkinPath
    from drake_us.registration.clouds import VoxelDown

    atlas = LoadAtlas(atlas_dir)
    p = np.asarray(atlas.skin_points, float)
    n = np.asarray(atlas.skin_normals, float)
    joints = {k: np.asarray(v, float) for k, v in atlas.landmarks.items()}
    # The label volume's cut faces past the shoulder and the wrist close the marching-cubes skin
    # with flat caps that no camera sees as skin: drop the points beyond the end joints whose
    # normal runs along the arm.
    keep = np.ones(len(p), bool)
    for end, other in (("shoulder", "elbow"), ("wrist", "elbow")):
        a = joints[end] - joints[other]
        a /= np.linalg.norm(a)
        keep &= ~(((p - joints[end]) @ a > 0) & (n @ a > np.cos(np.deg2rad(45.0))))
    vessel = atlas.trajectory_vessel
    # Smoothed on the full cloud, each vessel's rows apart (SmoothSkinPath: the nearest skin
    # points of a reconstructed skin hop sideways).
    parts = [SmoothSkinPath(atlas.trajectory[vessel == v, :3][::-1], atlas.skin_points,
                            atlas.skin_normals, path_smooth_m)[0]
             for v in ("brachial", "radial") if np.any(vessel == v)]
    p, n, _ = VoxelDown(p[keep], spacing_m, n[keep])
    traj = np.concatenate(parts)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(traj, axis=0), axis=1) > 1e-9])
    traj = traj[keep]
    return ArmCloud(p, joints, n), PaperPath(traj, joints, start_fraction=start_fraction), traj


def DefaultAtlasSource(config: RegistrationConfig, *, kind: str = "pipeline",
                       atlas_dir: "str | Path | None" = None):
    """``(ArmCloud, path (K, 3))``: the default source of ``drake-us register`` (the pipeline's
    V1 atlas; ``kind="analytic"`` the anatomy model's; ``atlas_dir`` a user's atlas folder)."""
    src, path, _ = AtlasSource(start_fraction=config.probe.upper_arm_start_fraction, kind=kind,
                               atlas_dir=atlas_dir)
    return src, path
