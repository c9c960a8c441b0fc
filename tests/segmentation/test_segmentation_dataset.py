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
