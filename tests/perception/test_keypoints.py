import numpy as np
import pytest

from drake_us.errors import DrakeUsError
from drake_us.perception.keypoints import (
    OPENPOSE_PARTS, DecodeHeatmaps, JointKeypoints, LoadJointsJson, MedialAxisKeypoints,
    SaveJointsJson, SimulatedKeypointConfig, SimulatedKeypointDetector)


def _Heatmaps(peaks_hw, shape, channels=19, sigma=1.5, amplitude=0.8):
    h, w = shape
    maps = np.zeros((channels, h, w))
    rr, cc = np.mgrid[0:h, 0:w]
    for c, (y, x) in peaks_hw.items():
        maps[c] = amplitude * np.exp(-((rr - y) ** 2 + (cc - x) ** 2) / (2 * sigma ** 2))
    return maps


def test_heatmap_decoding_finds_subpixel_peaks():
    left = OPENPOSE_PARTS["COCO"]["left"]
    peaks = {left[0]: (20.3, 30.6), left[1]: (40.0, 50.5), left[2]: (60.7, 22.2)}
    maps = _Heatmaps(peaks, (72, 80))
    # Heatmap 80 x 72 over a 640 x 576 image: 8 pixels per heatmap cell.
    kp = DecodeHeatmaps(maps, left, (640, 576))
    for name, c in zip(("shoulder", "elbow", "wrist"), left):
        y, x = peaks[c]
        np.testing.assert_allclose(kp.pixels[name], [(x + 0.5) * 8 - 0.5, (y + 0.5) * 8 - 0.5],
                                   atol=0.5)
        assert kp.confidence[name] == pytest.approx(0.8, abs=0.05)


def test_heatmap_decoding_misses_weak_joints():
    right = OPENPOSE_PARTS["BODY_25"]["right"]
    maps = _Heatmaps({right[0]: (5, 5), right[1]: (9, 9)}, (20, 20), channels=26)
    maps[right[1]] *= 0.05
    kp = DecodeHeatmaps(maps, right, (160, 160))
    assert kp.pixels["elbow"] is None and kp.pixels["wrist"] is None
    with pytest.raises(DrakeUsError, match="elbow"):
        kp.Require()


def test_simulated_detector_is_a_noise_model(bent_arm):
    det = SimulatedKeypointDetector(bent_arm.intrinsics,
                                    SimulatedKeypointConfig(pixel_noise_px=2.0))
    rng = np.random.default_rng(0)
    errs = []
    for _ in range(200):
        kp = det.Detect(bent_arm.p_CJ, rng)
        errs.append(kp.pixels["elbow"] - bent_arm.joints_px["elbow"])
    errs = np.array(errs)
    assert np.abs(errs.mean(0)).max() < 0.4 and np.std(errs) == pytest.approx(2.0, rel=0.15)
    miss = SimulatedKeypointDetector(bent_arm.intrinsics, SimulatedKeypointConfig(
        miss_probability=1.0)).Detect(bent_arm.p_CJ, rng)
    assert all(p is None for p in miss.pixels.values())


def test_joints_json_round_trip(tmp_path):
    kp = JointKeypoints(pixels={"shoulder": np.array([1.0, 2.0]), "elbow": np.array([3.0, 4.0]),
                                "wrist": None}, confidence={"shoulder": 0.9, "elbow": 0.8,
                                                            "wrist": 0.0})
    SaveJointsJson(tmp_path / "j.json", kp)
    back = LoadJointsJson(tmp_path / "j.json")
    assert back.pixels["wrist"] is None and back.confidence["elbow"] == pytest.approx(0.8)
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(DrakeUsError, match="JSON"):
        LoadJointsJson(tmp_path / "bad.json")


def test_medial_axis_fallback_finds_the_bend(bent_arm):
    kp = MedialAxisKeypoints(bent_arm.intrinsics).Detect(bent_arm.depth_m)
    j = kp.Require()
    # The elbow is the bend (within ~1.5 arm radii), the ends are the right way round.
    assert np.linalg.norm(j["elbow"] - bent_arm.joints_px["elbow"]) < 30
    assert np.linalg.norm(j["shoulder"] - bent_arm.joints_px["shoulder"]) < 40
    assert np.linalg.norm(j["wrist"] - bent_arm.joints_px["wrist"]) < 40


class _FakeNet:
    """Stands in for the Caffe network: records the blob, returns heatmaps at stride 8."""

    def __init__(self, peaks_img, channels):
        self.peaks_img, self.channels = peaks_img, channels

    def setInput(self, blob):  # noqa: N802 (OpenCV's name)
        self.blob = blob

    def forward(self):
        _, _, in_h, in_w = self.blob.shape
        h, w = in_h // 8, in_w // 8
        peaks = {c: ((v + 0.5) * h / self.H - 0.5, (u + 0.5) * w / self.W - 0.5)
                 for c, (u, v) in zip(self.channels, self.peaks_img)}
        return _Heatmaps(peaks, (h, w))[None]


def test_openpose_detector_maps_heatmaps_back_to_image_pixels():
    from drake_us.perception.keypoints import OpenPoseDetector

    det = OpenPoseDetector.__new__(OpenPoseDetector)  # the network is the only thing faked
    left = OPENPOSE_PARTS["COCO"]["left"]
    truth = [(420.0, 250.0), (300.0, 260.0), (210.0, 360.0)]
    net = _FakeNet(truth, left)
    net.W, net.H = 640, 576
    det._net, det._channels, det._input_height, det._threshold = net, left, 368, 0.1
    kp = det.Detect(np.zeros((576, 640, 3), np.uint8))
    assert net.blob.shape[2] == 368 and net.blob.shape[3] % 8 == 0
    for name, uv in zip(("shoulder", "elbow", "wrist"), truth):
        np.testing.assert_allclose(kp.pixels[name], uv, atol=1.0)


def test_medial_axis_fallback_in_a_cluttered_tilted_room(cluttered_arm):
    j = MedialAxisKeypoints(cluttered_arm.intrinsics).Detect(cluttered_arm.depth_m).Require()
    for name in ("shoulder", "elbow", "wrist"):
        assert np.linalg.norm(j[name] - cluttered_arm.joints_px[name]) < 30, name
