"""``drake-us reconstruct``: outputs, options, and one-line refusals (exit 2) of bad input."""

import csv
import json
import shutil

import cv2
import numpy as np
import pytest

from drake_us.cli import main
from drake_us.imaging.frame_folder import LoadFrameFolder

_FAST = "intensity_voxel_size_m: 0.0006\nwrite_figures: false\n"


def _Config(tmp_path, text=_FAST):
    path = tmp_path / "config.yaml"
    path.write_text(text)
    return str(path)


def test_reconstruct_writes_every_output(straight_sweep, tmp_path, capsys):
    frames, truth, _ = straight_sweep
    out = tmp_path / "out"
    assert main(["reconstruct", "--frames", str(frames), "--truth", str(truth), "--out", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for name in ("vessel.ply", "centerline.csv", "subsegments.csv", "volume.nii.gz", "report.json",
                 "surface_error.png", "radii.png"):
        assert (out / name).is_file(), name
    report = json.loads((out / "report.json").read_text())
    for key in ("radius_mean_mm", "radius_sd_mm", "length_mm", "frames_used", "radius_error_mean_mm",
                "radius_error_max_mm", "surface_within_0_4mm"):
        assert key in report and key in printed
        assert key in report["after_icp"] or key in ("radius_mean_mm", "radius_sd_mm", "length_mm",
                                                     "frames_used")
    assert abs(report["radius_mean_mm"] - 1.2) < 0.02
    assert report["frames_used"] == len(LoadFrameFolder(frames))
    with open(out / "subsegments.csv") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["x", "y", "z", "radius", "truth_radius"]
    sub = np.array(rows[1:], dtype=float)
    assert len(sub) == report["subsegments"] and np.allclose(sub[:, 4], 1.2e-3, atol=1e-6)
    c = np.loadtxt(out / "centerline.csv", delimiter=",", skiprows=1)
    assert c.shape[1] == 4 and np.all(np.abs(c[:, 3] - 1.2e-3) < 0.05e-3)

    import nibabel as nib
    import open3d as o3d

    img = nib.load(str(out / "volume.nii.gz"))
    assert img.get_data_dtype() == np.uint8
    # The affine is in mm: voxel edges of 0.2 mm, origin near the sweep (metres * 1000).
    assert np.allclose(np.linalg.norm(img.affine[:3, :3], axis=0), 0.2)
    assert np.linalg.norm(img.affine[:3, 3] / 1e3 - c[0, :3]) < 0.06
    mesh = o3d.io.read_triangle_mesh(str(out / "vessel.ply"))
    v = np.asarray(mesh.vertices)
    assert len(mesh.triangles) > 1000 and np.linalg.norm(v.mean(0) - c[:, :3].mean(0)) < 2e-3


def test_truth_in_the_arm_frame_through_truth_pose(straight_sweep, tmp_path, capsys):
    from pydrake.math import RigidTransform, RollPitchYaw

    from drake_us.calibration import Calibration, SaveCalibration
    from drake_us.reconstruction.report import WriteCsv

    frames, truth, tube = straight_sweep
    X_BA = RigidTransform(RollPitchYaw(0.1, -0.2, 1.0), [0.3, -0.2, 0.1])
    rows = tube.Rows()[::25].copy()
    rows[:, :3] = (X_BA.inverse().GetAsMatrix4() @ np.column_stack([rows[:, :3], np.ones(len(rows))]).T).T[:, :3]
    WriteCsv(tmp_path / "truth_A.csv", ("x", "y", "z", "radius"), rows)
    SaveCalibration(tmp_path / "X_BA.yaml", Calibration(X=X_BA, parent="B", child="A"))
    out = tmp_path / "out"
    assert main(["reconstruct", "--frames", str(frames), "--truth", str(tmp_path / "truth_A.csv"),
                 "--truth-pose", str(tmp_path / "X_BA.yaml"), "--config", _Config(tmp_path),
                 "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["surface_within_0_4mm"] > 0.99 and report["radius_error_max_mm"] < 0.02
    # Without the pose the truth lies elsewhere: refused in one line.
    assert main(["reconstruct", "--frames", str(frames), "--truth", str(tmp_path / "truth_A.csv"),
                 "--config", _Config(tmp_path), "--out", str(tmp_path / "out2")]) == 2
    assert "does not overlap" in capsys.readouterr().err


def _Refused(capsys, argv, words):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("drake-us: error:") and len(err.splitlines()) == 1, err
    assert words in err, err


def test_bad_frame_folders_are_refused_in_one_line(straight_sweep, tmp_path, capsys):
    frames, _, _ = straight_sweep
    out = str(tmp_path / "out")
    _Refused(capsys, ["reconstruct", "--frames", str(tmp_path / "nowhere"), "--out", out], "not found")
    # No poses.
    no_poses = tmp_path / "no_poses"
    shutil.copytree(frames, no_poses)
    (no_poses / "frames.csv").unlink()
    _Refused(capsys, ["reconstruct", "--frames", str(no_poses), "--out", out], "frames.csv")
    # No frames.
    no_frames = tmp_path / "no_frames"
    shutil.copytree(frames, no_frames)
    shutil.rmtree(no_frames / "frames")
    _Refused(capsys, ["reconstruct", "--frames", str(no_frames), "--out", out], "frames")
    # Frame and pose counts differ.
    fewer = tmp_path / "fewer"
    shutil.copytree(frames, fewer)
    lines = (fewer / "frames.csv").read_text().splitlines()
    (fewer / "frames.csv").write_text("\n".join(lines[:-5]) + "\n")
    _Refused(capsys, ["reconstruct", "--frames", str(fewer), "--out", out], "frames.csv lists")
    # No masks at all, and an empty mask sequence: no vessel.
    no_masks = tmp_path / "no_masks"
    shutil.copytree(frames, no_masks)
    shutil.rmtree(no_masks / "masks")
    _Refused(capsys, ["reconstruct", "--frames", str(no_masks), "--out", out], "no masks")
    empty = tmp_path / "empty_masks"
    (empty).mkdir()
    for p in sorted((frames / "masks").glob("*.png")):
        cv2.imwrite(str(empty / p.name), np.zeros((256, 256), np.uint8))
    _Refused(capsys, ["reconstruct", "--frames", str(frames), "--masks", str(empty), "--out", out],
             "no vessel found")
    _Refused(capsys, ["reconstruct", "--frames", str(frames), "--masks", str(tmp_path / "none"), "--out", out],
             "mask folder not found")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("text, words", [
    ("x,y,z\n0,0,0\n1,1,1\n", "columns x,y,z,radius"),
    ("x,y,z,r\n0,0,0,1\n", "columns x,y,z,radius"),
    ("x,y,z,radius\n0,0,0,0.001\n0,0,a,0.001\n", "4 numbers"),
    ("x,y,z,radius\n0,0,0,1.2\n0,0,1,1.2\n", "in metres"),
    ("x,y,z,radius\n0,0,0,0.001\n", "at least 2 rows"),
])
def test_bad_truth_files_are_refused(straight_sweep, tmp_path, capsys, text, words):
    frames, _, _ = straight_sweep
    path = tmp_path / "truth.csv"
    path.write_text(text)
    _Refused(capsys, ["reconstruct", "--frames", str(frames), "--truth", str(path),
                      "--out", str(tmp_path / "out")], words)
    assert not (tmp_path / "out").exists()


def test_bad_options_are_refused(straight_sweep, tmp_path, capsys):
    frames, truth, _ = straight_sweep
    out = str(tmp_path / "out")
    _Refused(capsys, ["reconstruct", "--frames", str(frames), "--config", _Config(tmp_path, "voxel_size: 1\n"),
                      "--out", out], "invalid")
    _Refused(capsys, ["reconstruct", "--frames", str(frames), "--config", _Config(tmp_path, "voxel_size_m: 0.1\n"),
                      "--out", out], "metres")
    _Refused(capsys, ["reconstruct", "--frames", str(frames), "--latency-s", "100", "--out", out], "latency")
    _Refused(capsys, ["reconstruct", "--frames", str(frames), "--truth-pose", str(truth), "--out", out],
             "--truth-pose needs --truth")
