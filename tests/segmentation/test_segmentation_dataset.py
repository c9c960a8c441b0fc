import json

import numpy as np
import pytest

from drake_us.cli import main
from drake_us.imaging.frame_folder import LoadFrameFolder


def test_segmentation_dataset_command(tmp_path, capsys):
    out = tmp_path / "d"
    assert main(["dataset", "--volunteers", "V2", "--sweeps", "1", "--frames", "3", "--out", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert summary["frames"] == 3 and summary["frames_with_artery"] == 3
    index = json.loads((out / "dataset.json").read_text())
    assert index["sweeps"] == [{"name": "V2_train_s00", "volunteer": "V2", "look": "train"}]
    folder = LoadFrameFolder(out / "V2_train_s00", require_masks=True)
    assert len(folder) == 3 and folder.Mask(0).any() and folder.Frame(0).shape == (256, 256)
    # a held-out look is added to the same index
    assert main(["dataset", "--volunteers", "V2", "--sweeps", "1", "--frames", "2", "--look", "probe7",
                 "--out", str(out)]) == 0
    assert len(json.loads((out / "dataset.json").read_text())["sweeps"]) == 2


@pytest.mark.parametrize("argv", [["--volunteers", "V9"], ["--volunteers", "V1", "--look", "shiny"],
                                  ["--volunteers", "V1", "--frames", "1"],
                                  ["--volunteers", "V1", "--sweeps", "0"]])
def test_segmentation_dataset_bad_input(argv, tmp_path, capsys):
    assert main(["dataset", *argv, "--out", str(tmp_path / "d")]) == 2
    assert capsys.readouterr().err.startswith("drake-us: error: ")


def test_segmentation_dataset_hard_profile(tmp_path, capsys):
    from drake_us.atlas.anatomy.model import ArmModel
    from drake_us.segmentation.dataset import JITTER, LookConfig, SweepPoses

    # the hard test profile: the scanner settings and a wider, faster-changing pose jitter
    c = LookConfig("hard", np.random.default_rng(0))
    assert c.tissue.gain_dB == -10.0 and c.probe.centre_frequency_Hz == 7.5e6 and c.tissue.noise_floor_dB == 60.0
    assert c.tissue.tissues["radial_artery"].echogenicity > LookConfig("train", np.random.default_rng(0)).tissue.tissues[
        "radial_artery"].echogenicity
    arm = ArmModel("V5", 140.0)
    _, f_easy, _ = SweepPoses(arm, np.random.default_rng(1), 120)
    poses, f_hard, _ = SweepPoses(arm, np.random.default_rng(1), 120, hard=True)
    assert JITTER["hard"].force_smooth_frames < JITTER["default"].force_smooth_frames
    assert np.mean(np.abs(np.diff(f_hard))) > 2 * np.mean(np.abs(np.diff(f_easy)))  # compression changes faster
    out = tmp_path / "t"
    assert main(["dataset", "--volunteers", "V5", "--sweeps", "1", "--frames", "2", "--hard", "--out", str(out)]) == 0
    assert json.loads((out / "dataset.json").read_text())["sweeps"][0]["look"] == "hard"
    assert main(["dataset", "--volunteers", "V5", "--hard", "--look", "probe7", "--out", str(out)]) == 2
    assert "--hard" in capsys.readouterr().err


def test_segmentation_dataset_elbow_sweeps_mark_the_followed_artery_not_the_ulnar(tmp_path):
    import cv2

    from drake_us.atlas.anatomy.model import ArmModel
    from drake_us.imaging.bmode import BModeSimulator
    from drake_us.imaging.tissue import LABEL_VALUES, AnalyticTissue
    from drake_us.segmentation.dataset import (ELBOW_START_ABOVE_BIFURCATION_M, FollowedArteryMask, LookConfig,
                                               SkinPose, SweepPoses)

    brachial, ulnar, radial = (LABEL_VALUES[n] for n in ("brachial_artery", "ulnar_artery", "radial_artery"))
    out = tmp_path / "d"
    argv = ["dataset", "--volunteers", "V3", "--sweeps", "1", "--frames", "2", "--out", str(out)]
    assert main(argv) == 0
    plain = LoadFrameFolder(out / "V3_train_s00").Frame(1)
    assert main(argv + ["--elbow-sweeps", "1", "--elbow-frames", "2"]) == 0
    names = [e["name"] for e in json.loads((out / "dataset.json").read_text())["sweeps"]]
    assert names == ["V3_train_s00", "V3_train_e00"]
    assert np.array_equal(LoadFrameFolder(out / "V3_train_s00").Frame(1), plain)  # the plain sweeps stay as they were
    # An elbow sweep starts over the brachial artery, above the bifurcation, and its mask is that artery.
    ids = cv2.imread(str(out / "V3_train_e00" / "vessel_ids" / "000000.png"), cv2.IMREAD_UNCHANGED)
    mask = LoadFrameFolder(out / "V3_train_e00", require_masks=True).Mask(0)
    assert (ids == brachial).sum() > 50 and not (ids == radial).any()
    assert np.array_equal(mask, ids == brachial)

    arm = ArmModel("V3", 140.0)
    bifurcation = arm._vessels["radial_artery"].sigma_lo
    # The start lies 5..15 mm above the bifurcation: the first pose is SkinPose at one of those.
    first = SweepPoses(arm, np.random.default_rng(3), 5, from_elbow=True)[0][0].translation()
    lo, hi = ELBOW_START_ABOVE_BIFURCATION_M
    gaps = [np.linalg.norm(SkinPose(arm, bifurcation - d).translation() - first) for d in np.linspace(lo, hi, 41)]
    assert min(gaps) < 0.01 and np.linalg.norm(SkinPose(arm, bifurcation + 0.02).translation() - first) > 0.02
    # Below the bifurcation the ulnar artery is in view beside the radial artery and is not marked.
    sim = BModeSimulator(AnalyticTissue(arm), LookConfig("train", np.random.default_rng(0)))
    f = sim.Simulate(SkinPose(arm, bifurcation + 0.008), force_N=5.0, noise_seed=1)
    truth = FollowedArteryMask(f)
    assert (f.vessel_ids == ulnar).sum() > 50 and (f.vessel_ids == radial).sum() > 50
    assert np.array_equal(truth, f.vessel_ids == radial) and np.array_equal(truth, f.mask)
