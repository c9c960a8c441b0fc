import json

import cv2
import numpy as np
import pytest

from drake_us.cli import main
from drake_us.perception.camera import CameraIntrinsics, SaveIntrinsics, WriteDepthPng
from drake_us.perception.clouds import ReadPly
from drake_us.perception.synthetic import LABEL_FOREARM, LABEL_UPPERARM


@pytest.fixture()
def frame_files(tmp_path, bent_arm):
    WriteDepthPng(tmp_path / "depth.png", bent_arm.depth_m)
    SaveIntrinsics(tmp_path / "intrinsics.json", bent_arm.intrinsics)
    (tmp_path / "joints_px.json").write_text(json.dumps(
        {n: [float(p[0]), float(p[1])] for n, p in bent_arm.joints_px.items()}))
    return tmp_path


def _Args(d, **over):
    args = {"--depth": d / "depth.png", "--intrinsics": d / "intrinsics.json",
            "--joints": d / "joints_px.json", "--out": d / "out"}
    args.update(over)
    return ["extract-arm"] + [str(x) for kv in args.items() for x in kv]


def _Iou(a, b):
    return np.count_nonzero(a & b) / max(np.count_nonzero(a | b), 1)


def test_extract_arm_writes_masks_and_clouds(frame_files, bent_arm, capsys):
    assert main(_Args(frame_files)) == 0
    out = frame_files / "out"
    for name, label in (("forearm", LABEL_FOREARM), ("upperarm", LABEL_UPPERARM)):
        mask = cv2.imread(str(out / f"{name}_mask.png"), cv2.IMREAD_UNCHANGED)
        assert mask.dtype == np.uint8 and mask.shape == bent_arm.depth_m.shape
        assert set(np.unique(mask)) <= {0, 255}
        truth = bent_arm.labels == label
        # IoU, not recall: a mask over the whole image (or the other segment) must fail.
        assert _Iou(mask == 255, truth) > 0.8, name
        p, n = ReadPly(out / f"{name}.ply")
        assert len(p) > 100 and np.allclose(np.linalg.norm(n, axis=1), 1, atol=1e-3)
        assert 0.8 < np.median(p[:, 2]) < 1.1 and (n[:, 2] < 0).mean() > 0.9  # faces the camera
    assert json.loads(capsys.readouterr().out)["mode"] == "robust"


def _Error(args, capsys):
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("drake-us: error: ")
    return err[0]


def test_bad_input_is_one_line_exit_2(frame_files, bent_arm, capsys):
    d = frame_files
    joints = {n: [float(p[0]), float(p[1])] for n, p in bent_arm.joints_px.items()}
    (d / "far.json").write_text(json.dumps({n: [u, v + 150] for n, (u, v) in joints.items()}))
    assert "No " in _Error(_Args(d, **{"--joints": d / "far.json"}), capsys)
    (d / "out.json").write_text(json.dumps({**joints, "wrist": [900, 10]}))
    assert "outside" in _Error(_Args(d, **{"--joints": d / "out.json"}), capsys)
    cv2.imwrite(str(d / "zero.png"), np.zeros(bent_arm.depth_m.shape, np.uint16))
    assert "no valid" in _Error(_Args(d, **{"--depth": d / "zero.png"}), capsys)
    cv2.imwrite(str(d / "d8.png"), np.full(bent_arm.depth_m.shape, 90, np.uint8))
    assert "16-bit" in _Error(_Args(d, **{"--depth": d / "d8.png"}), capsys)
    SaveIntrinsics(d / "small.json", CameraIntrinsics(width=320, height=288, fx=252.0,
                                                      fy=252.0, cx=160.0, cy=144.0))
    assert "intrinsics" in _Error(_Args(d, **{"--intrinsics": d / "small.json"}), capsys)
    assert "does not exist" in _Error(_Args(d, **{"--depth": d / "nope.png"}), capsys)


def test_color_runs_the_detector_free_fallback(frame_files, bent_arm, capsys):
    # The colour image carries nothing (black): the joints must come from the depth alone.
    d = frame_files
    cv2.imwrite(str(d / "color.png"), np.zeros((576, 640, 3), np.uint8))
    args = ["extract-arm", "--depth", str(d / "depth.png"), "--intrinsics",
            str(d / "intrinsics.json"), "--color", str(d / "color.png"), "--out", str(d / "o2")]
    assert main(args) == 0
    detected = json.loads(capsys.readouterr().out)["joints_px"]
    # Against the renderer's true joints (about 5 px at the elbow, 12-14 px at the ends, where
    # the medial axis stops short of the joint centre).
    for name, tol_px in (("shoulder", 25.0), ("elbow", 12.0), ("wrist", 25.0)):
        err = np.linalg.norm(np.array(detected[name]) - bent_arm.joints_px[name])
        assert err < tol_px, (name, err)
    for name, label in (("forearm", LABEL_FOREARM), ("upperarm", LABEL_UPPERARM)):
        mask = cv2.imread(str(d / "o2" / f"{name}_mask.png"), cv2.IMREAD_UNCHANGED) == 255
        assert _Iou(mask, bent_arm.labels == label) > 0.8, name


def test_config_file_and_overrides(frame_files, capsys):
    d = frame_files
    (d / "perception.yaml").write_text(
        "extraction:\n  mode: paper\ncloud:\n  voxel_size_m: 0.005\n")
    assert main(_Args(d, **{"--config": d / "perception.yaml"})) == 0
    assert json.loads(capsys.readouterr().out)["mode"] == "paper"
    assert main(_Args(d, **{"--config": d / "perception.yaml", "--mode": "robust",
                            "--out": d / "o3"})) == 0
    assert json.loads(capsys.readouterr().out)["mode"] == "robust"
    (d / "bad.yaml").write_text("extraction:\n  no_such_field: 1\n")
    assert "not valid" in _Error(_Args(d, **{"--config": d / "bad.yaml"}), capsys)


def test_openpose_without_model_files_is_one_line(frame_files, capsys):
    d = frame_files
    cv2.imwrite(str(d / "color.png"), np.zeros((576, 640, 3), np.uint8))
    args = ["extract-arm", "--depth", str(d / "depth.png"), "--intrinsics",
            str(d / "intrinsics.json"), "--color", str(d / "color.png"), "--detector", "openpose",
            "--out", str(d / "o4")]
    assert "openpose" in _Error(args, capsys)
    args += ["--openpose-prototxt", str(d / "missing.prototxt"), "--openpose-model",
             str(d / "missing.caffemodel")]
    assert "does not exist" in _Error(args, capsys)
