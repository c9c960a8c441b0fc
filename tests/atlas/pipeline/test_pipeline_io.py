"""Atlas input checks: affines, label maps, landmarks, NIfTI files; each refusal is one sentence."""

import gzip
import json

import nibabel as nib
import numpy as np
import pytest

from drake_us.atlas.pipeline import io
from drake_us.errors import DrakeUsError


def test_grid_from_affine_splits_rotation_size_and_origin():
    t = np.radians(30)
    R = np.array([[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1]])
    A = np.eye(4)
    A[:3, :3] = 0.5 * R
    A[:3, 3] = [10, -20, 30]
    g = io.GridFromAffine(A)
    assert g.h_mm == pytest.approx(0.5)
    np.testing.assert_allclose(g.R_WV, R, atol=1e-12)
    ijk = np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]])
    expect = (ijk @ A[:3, :3].T + A[:3, 3]) * 1e-3
    np.testing.assert_allclose(g.IndexToWorld_m(ijk), expect, atol=1e-15)
    np.testing.assert_allclose(g.WorldToV_mm(expect), ijk * 0.5, atol=1e-9)


@pytest.mark.parametrize("affine, message", [
    (np.diag([0.5, 0.5, 1.0, 1.0]), "not isotropic"),
    (np.array([[0.5385, 0.2, 0, 0], [0, 0.5, 0, 0], [0, 0, 0.5385, 0], [0, 0, 0, 1.0]]),
     "sheared"),
    (np.diag([0.5, 0.0, 0.5, 1.0]), "singular"),
    (np.full((4, 4), np.nan), "finite"),
])
def test_bad_affines_are_refused(affine, message):
    with pytest.raises(DrakeUsError, match=message):
        io.GridFromAffine(affine)


def test_label_map_checks():
    assert io.CheckLabelMap({"background": 0, "radial_artery": 8.0}) == {
        "background": 0, "radial_artery": 8}
    with pytest.raises(DrakeUsError, match="maps values to names"):
        io.CheckLabelMap({"0": "background", "8": "radial_artery"})
    with pytest.raises(DrakeUsError, match="integer label"):
        io.CheckLabelMap({"skin": "one"})
    with pytest.raises(DrakeUsError, match="more than one name"):
        io.CheckLabelMap({"a": 1, "b": 1})
    with pytest.raises(DrakeUsError, match="non-empty JSON object"):
        io.CheckLabelMap([1, 2])


def test_vessel_aliases():
    found = io.FindVesselLabels({"Radial Artery": 3, "A. Brachialis": 4, "skin": 1})
    assert found == {"radial": 3, "brachial": 4}
    assert io.FindVesselLabels({"ulnar_artery": 9}) == {}


def test_landmark_checks(tmp_path):
    good = {"shoulder": [0, 0, 0], "elbow": [0.3, 0, 0], "wrist": [0.55, 0, 0.01]}
    lm = io.CheckLandmarks(good)
    np.testing.assert_allclose(lm["wrist"], [0.55, 0, 0.01])
    with pytest.raises(DrakeUsError, match="lacks the landmark"):
        io.CheckLandmarks({"shoulder": [0, 0, 0]})
    with pytest.raises(DrakeUsError, match="three finite numbers"):
        io.CheckLandmarks({**good, "elbow": [0.3, 0]})
    with pytest.raises(DrakeUsError, match="three finite numbers"):
        io.CheckLandmarks({**good, "elbow": [0.3, "x", 0]})
    path = tmp_path / "landmarks.json"
    path.write_text("{not json")
    with pytest.raises(DrakeUsError, match="not valid JSON"):
        io.LoadLandmarks(path)
    with pytest.raises(DrakeUsError, match="does not exist"):
        io.LoadLandmarks(tmp_path / "missing.json")
    path.write_text(json.dumps(good))
    assert set(io.LoadLandmarks(path)) == {"shoulder", "elbow", "wrist"}


def test_label_volume_round_trip_and_corruption(tmp_path):
    labels = np.zeros((6, 7, 8), np.uint8)
    labels[2:4, 3:5, 1:7] = 8
    A = np.diag([0.5, 0.5, 0.5, 1.0])
    A[:3, 3] = [1, 2, 3]
    path = tmp_path / "l.nii.gz"
    io.SaveLabelVolume(path, labels, A)
    back, A2 = io.LoadLabelVolume(path)
    np.testing.assert_array_equal(back, labels)
    np.testing.assert_allclose(A2, A)
    # Float-coded integer labels are accepted, fractional ones are not.
    nib.save(nib.Nifti1Image(labels.astype(np.float32), A), tmp_path / "f.nii.gz")
    assert io.LoadLabelVolume(tmp_path / "f.nii.gz")[0].max() == 8
    nib.save(nib.Nifti1Image(labels.astype(np.float32) + 0.3, A), tmp_path / "g.nii.gz")
    with pytest.raises(DrakeUsError, match="non-integer"):
        io.LoadLabelVolume(tmp_path / "g.nii.gz")
    raw = path.read_bytes()
    (tmp_path / "t.nii.gz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(DrakeUsError, match="truncated or corrupt"):
        io.LoadLabelVolume(tmp_path / "t.nii.gz")
    (tmp_path / "z.nii.gz").write_bytes(gzip.compress(b"not a nifti header" * 30))
    with pytest.raises(DrakeUsError, match="truncated or corrupt"):
        io.LoadLabelVolume(tmp_path / "z.nii.gz")
    with pytest.raises(DrakeUsError, match="does not exist"):
        io.LoadLabelVolume(tmp_path / "nope.nii.gz")


def test_csv_header_is_checked(tmp_path):
    path = tmp_path / "v.csv"
    io.WriteCsv(path, ("x", "y", "z", "radius"), np.arange(8.0).reshape(2, 4))
    np.testing.assert_allclose(io.ReadCsv(path, ("x", "y", "z", "radius")),
                               np.arange(8.0).reshape(2, 4))
    with pytest.raises(DrakeUsError, match="header"):
        io.ReadCsv(path, ("x", "y", "z", "nx", "ny", "nz"))


def test_load_atlas_refuses_incomplete_directories(tmp_path):
    from drake_us.atlas.pipeline import LoadAtlas

    with pytest.raises(DrakeUsError, match="does not exist"):
        LoadAtlas(tmp_path / "nothing")
    (tmp_path / "landmarks.json").write_text(json.dumps(
        {"shoulder": [0, 0, 0], "elbow": [0.3, 0, 0], "wrist": [0.55, 0, 0]}))
    with pytest.raises(DrakeUsError, match="skin.ply does not exist"):
        LoadAtlas(tmp_path)
    io.WriteSkinPly(tmp_path / "skin.ply", np.zeros((2, 3)), np.tile([0, 0, 1.0], (2, 1)))
    with pytest.raises(DrakeUsError, match="has no vessels"):
        LoadAtlas(tmp_path)
    (tmp_path / "vessels").mkdir()
    io.WriteCsv(tmp_path / "vessels" / "radial.csv", ("x", "y", "z", "radius"), np.ones((3, 4)))
    io.WriteCsv(tmp_path / "trajectory.csv", ("x", "y", "z", "nx", "ny", "nz"), np.ones((2, 6)))
    with pytest.raises(DrakeUsError, match="has 2 rows but the vessel centerlines have 3"):
        LoadAtlas(tmp_path)
