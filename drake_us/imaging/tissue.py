"""What the simulator images: labelled tissue with coordinates fixed in it.

A tissue answers two questions about points p_A (N, 3) in its own frame A (metres):

- ``LabelsAt(p_A)``: the label (uint8, drake_us LABELS, plus ``PHANTOM_LABEL``) at each point;
- ``TissueCoords(p_A)``: (N, 3) coordinates that move with the tissue, column 0 along the limb,
  to which the scatterer field is attached (so that speckle stays in the tissue as the probe
  moves, and a bent elbow carries its speckle along).

``AnalyticTissue`` wraps the anatomy model (exact labels, tube coordinates); ``LabelVolumeTissue``
wraps a label volume such as the atlas's NIfTI (nearest voxel, the volume's x axis along the limb;
``LoadAtlasTissue`` reads an atlas folder).
"""

from __future__ import annotations

import numpy as np

from drake_us.atlas.anatomy.labels import LABEL_NAMES
from drake_us.errors import DrakeUsError

# Label of a calibration phantom's tissue-mimicking gel (after the anatomy's 0..12).
PHANTOM_LABEL = len(LABEL_NAMES)
LABEL_VALUES = {name: value for value, name in enumerate(LABEL_NAMES)} | {"phantom": PHANTOM_LABEL}


class AnalyticTissue:
    """An ``ArmModel``'s tissues in its arm frame A; tissue coordinates are its tube coordinates.

    ``(sigma, u, w)``: rest arc length along the limb, offset across it, height in the cross-section
    (see drake_us.atlas.anatomy.model): they stay with the tissue when the elbow bends.
    """

    def __init__(self, model):
        self.model = model

    def LabelsAt(self, p_A: np.ndarray) -> np.ndarray:
        return self.model.LabelsAt(p_A)

    def TissueCoords(self, p_A: np.ndarray) -> np.ndarray:
        p_A = np.asarray(p_A, float)
        sigma, u = self.model.TubeFromXY(p_A[:, 0], p_A[:, 1])
        _, b = self.model.CrossSection(sigma)
        return np.column_stack([sigma, u, p_A[:, 2] - b])


class LabelVolumeTissue:
    """A label volume (I, J, K) uint8 with a NIfTI affine in millimetres (voxel -> frame A).

    Labels are those of the nearest voxel centre (0 outside the volume); tissue coordinates are the
    points themselves (the volume's frame; its +x runs along the limb, as the atlas's).
    """

    def __init__(self, labels: np.ndarray, affine_mm: np.ndarray):
        labels = np.asarray(labels)
        if labels.ndim != 3 or labels.dtype != np.uint8 or labels.size == 0:
            raise DrakeUsError(f"a label volume must be a non-empty 3D uint8 array, got {labels.dtype} {labels.shape}.")
        affine_mm = np.asarray(affine_mm, float)
        if affine_mm.shape != (4, 4) or not np.all(np.isfinite(affine_mm)) or abs(np.linalg.det(affine_mm[:3, :3])) < 1e-12:
            raise DrakeUsError("a label volume needs an invertible 4 x 4 affine.")
        self.labels = labels
        self._A_from_voxel = affine_mm.copy()
        self._A_from_voxel[:3, :] *= 1e-3  # metres
        self._voxel_from_A = np.linalg.inv(self._A_from_voxel)

    def LabelsAt(self, p_A: np.ndarray) -> np.ndarray:
        p_A = np.asarray(p_A, float)
        ijk = p_A @ self._voxel_from_A[:3, :3].T + self._voxel_from_A[:3, 3]
        idx = np.rint(ijk).astype(np.int64)
        shape = np.array(self.labels.shape)
        ok = np.all((idx >= 0) & (idx < shape), axis=1) & np.all(np.isfinite(ijk), axis=1)
        out = np.zeros(len(p_A), np.uint8)
        i = idx[ok]
        out[ok] = self.labels[i[:, 0], i[:, 1], i[:, 2]]
        return out

    def TissueCoords(self, p_A: np.ndarray) -> np.ndarray:
        return np.asarray(p_A, float)


def LoadAtlasTissue(atlas_dir) -> tuple[LabelVolumeTissue, list]:
    """The label volume of an atlas folder (``drake-us atlas`` / ``volunteer``) and its radial path.

    Labels are renamed to ours through the folder's ``labels.json`` (a user's MRI may number
    them otherwise; tissues we do not model are imaged as muscle, with a warning). Returns the
    tissue and the paper's scan path over the radial artery from the folder's ``trajectory.csv``
    (skin points and normals), elbow -> wrist, as probe poses X_AP in the volume's frame.
    """
    import json
    import logging
    from pathlib import Path

    import nibabel as nib

    from drake_us.atlas.pipeline import LoadAtlas
    from drake_us.planning.path import PosesFromArray
    from drake_us.registration.probe_poses import ProbePoses

    d = Path(atlas_dir)
    atlas = LoadAtlas(d)  # checks the folder's files and their row counts
    try:
        label_map = json.loads((d / "labels.json").read_text())
        image = nib.load(str(d / "labels.nii.gz"))
        data = np.asarray(image.dataobj)
    except Exception as e:  # nibabel and json raise many types for corrupt files
        raise DrakeUsError(f"cannot read the atlas labels in {d}: {str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
    if data.ndim != 3 or not np.issubdtype(data.dtype, np.integer):
        raise DrakeUsError(f"the atlas labels in {d} must be a 3D integer volume.")
    lut = np.zeros(int(max(data.max(), max(label_map.values(), default=0))) + 1, np.uint8)
    unknown = []
    for name, value in label_map.items():
        if name in LABEL_VALUES:
            lut[int(value)] = LABEL_VALUES[name]
        elif int(value) != 0:
            lut[int(value)] = LABEL_VALUES["muscle"]
            unknown.append(name)
    if unknown:
        logging.getLogger(__name__).warning("atlas labels %s are imaged as muscle", ", ".join(unknown))
    tissue = LabelVolumeTissue(lut[np.clip(data, 0, len(lut) - 1)], image.affine)
    rows = atlas.trajectory[atlas.trajectory_vessel == "radial"]
    if len(rows) < 2:
        raise DrakeUsError(f"the atlas {d} has no radial-artery trajectory.")
    rows = rows[::-1]  # trajectory.csv runs wrist -> elbow; sweeps go elbow -> wrist
    step = np.concatenate([[1.0], np.linalg.norm(np.diff(rows[:, :3], axis=0), axis=1)])
    rows = rows[step > 1e-6]
    return tissue, PosesFromArray(ProbePoses(rows[:, :3], rows[:, 3:], 5.0e-3))
