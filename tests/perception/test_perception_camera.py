import json

import cv2
import numpy as np
import pytest

from drake_us.errors import DrakeUsError
from drake_us.perception.camera import (
    CameraIntrinsics, DepthNoiseModel, FrameRecorder, LoadIntrinsics, ReadDepthPng, ReplaySource,
    RgbdFrame, SaveIntrinsics, WriteDepthPng)


def test_depth_png_round_trip_in_millimetres(tmp_path):
    depth = np.array([[0.5004, np.nan], [1.2, np.inf]], np.float32)
    WriteDepthPng(tmp_path / "d.png", depth)
    raw = cv2.imread(str(tmp_path / "d.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw[0, 0] == 500 and raw[0, 1] == 0 and raw[1, 1] == 0
    back = ReadDepthPng(tmp_path / "d.png")
    assert back[1, 0] == pytest.approx(1.2) and np.isnan(back[0, 1]) and np.isnan(back[1, 1])


def test_8_bit_depth_is_refused(tmp_path):
    cv2.imwrite(str(tmp_path / "d8.png"), np.full((4, 4), 100, np.uint8))
    with pytest.raises(DrakeUsError, match="16-bit"):
        ReadDepthPng(tmp_path / "d8.png")


def test_intrinsics_file(tmp_path):
    K = CameraIntrinsics(width=8, height=6, fx=5.0, fy=5.0, cx=3.5, cy=2.5)
    SaveIntrinsics(tmp_path / "i.json", K)
    assert LoadIntrinsics(tmp_path / "i.json") == K
    (tmp_path / "bad.json").write_text(json.dumps({"fx": 1}))
    with pytest.raises(DrakeUsError, match="fx, fy"):
        LoadIntrinsics(tmp_path / "bad.json")
    with pytest.raises(DrakeUsError, match="8 x 6"):
        K.CheckImage(np.zeros((5, 8)), "depth image")


def test_noise_model_statistics():
    depth = np.full((200, 200), 1.0, np.float32)
    depth[:, 100:] = 1.5  # a 0.5 m jump: the edge column drops out often
    model = DepthNoiseModel(quantum_m=0.0)
    noisy = model.Apply(depth, np.random.default_rng(0))
    left = noisy[:, 5:95]
    ok = np.isfinite(left)
    assert abs(ok.mean() - (1 - model.dropout_probability)) < 0.005
    sigma = model.sigma_0_m + model.sigma_quadratic_per_m * 1.0
    assert np.std(left[ok] - 1.0) == pytest.approx(sigma, rel=0.05)
    edge_invalid = np.isnan(noisy[:, 99:101]).mean()
    assert 0.4 < edge_invalid < 0.65
    near = model.Apply(np.full((4, 4), 0.3, np.float32), np.random.default_rng(0))
    assert np.isnan(near).all()  # below the NFOV minimum range
    q = DepthNoiseModel().Apply(depth, np.random.default_rng(1))
    assert np.allclose(q[np.isfinite(q)] * 1e3, np.round(q[np.isfinite(q)] * 1e3), atol=1e-3)


def test_recorder_and_replay_give_the_same_frames(tmp_path, bent_arm):
    from pydrake.math import RigidTransform
    K = bent_arm.intrinsics
    X_BC = RigidTransform([0.5, 0.0, 1.0])
    rec = FrameRecorder(tmp_path / "rec", K, X_BC=X_BC)
    color = np.zeros((K.height, K.width, 3), np.uint8)
    color[..., 0] = 200
    rec.Write(RgbdFrame(color=color, depth_m=bent_arm.depth_m, intrinsics=K, time_s=0.0))
    rec.Write(RgbdFrame(color=color, depth_m=bent_arm.depth_m * 1.01, intrinsics=K, time_s=0.1))
    replay = ReplaySource(tmp_path / "rec")
    assert len(replay) == 2 and replay.intrinsics == K
    f = replay.Frame(0)
    same = np.isfinite(bent_arm.depth_m)
    assert (np.isfinite(f.depth_m) == same).all()
    assert np.abs(f.depth_m[same] - bent_arm.depth_m[same]).max() <= 0.0005 + 1e-6
    assert (f.color == color).all() and replay.Frame(1).time_s == pytest.approx(0.1)
    np.testing.assert_allclose(f.X_BC.translation(), X_BC.translation())
    with pytest.raises(DrakeUsError, match="outside"):
        replay.Frame(5)


def test_replay_refuses_mismatched_intrinsics(tmp_path, bent_arm):
    rec = FrameRecorder(tmp_path / "rec", bent_arm.intrinsics)
    rec.Write(RgbdFrame(color=np.zeros(bent_arm.depth_m.shape + (3,), np.uint8),
                        depth_m=bent_arm.depth_m, intrinsics=bent_arm.intrinsics))
    SaveIntrinsics(tmp_path / "rec" / "intrinsics.json",
                   CameraIntrinsics(width=320, height=288, fx=252, fy=252, cx=160, cy=144))
    with pytest.raises(DrakeUsError, match="intrinsics say 320 x 288"):
        ReplaySource(tmp_path / "rec").Frame(0)


def test_live_kinect_says_when_pyk4a_is_missing():
    pytest.importorskip("pydrake")
    try:
        import pyk4a  # noqa: F401
        pytest.skip("pyk4a is installed")
    except ImportError:
        pass
    from drake_us.perception.camera import AzureKinectSource
    with pytest.raises(DrakeUsError, match="pyk4a"):
        AzureKinectSource()
