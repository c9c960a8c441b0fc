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
                                  ["--volunteers", "V1", "--frames", "1"]])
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
