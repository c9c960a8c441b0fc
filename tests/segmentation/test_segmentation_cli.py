import json

import cv2
import numpy as np
import pytest

from drake_us.cli import main
from drake_us.imaging.frame_folder import LoadFrameFolder
from drake_us.segmentation.synthetic import WriteSyntheticFolder


def test_segmentation_predict_end_to_end(tiny_checkpoints, tmp_path, capsys):
    frames = WriteSyntheticFolder(tmp_path / "f", 6, seed=9, size_px=96, radius_px=6)
    for model in ("ofunet", "unet"):
        out = tmp_path / f"out_{model}"
        assert main(["segment", "predict", "--frames", str(frames), "--model", model,
                     "--checkpoint", str(tiny_checkpoints[model]), "--out", str(out)]) == 0
        masks = sorted((out / "masks").glob("*.png"))
        assert [p.name for p in masks] == [f"{i:06d}.png" for i in range(6)]
        m = cv2.imread(str(masks[0]), cv2.IMREAD_UNCHANGED)
        assert m.shape == (96, 96) and m.dtype == np.uint8 and set(np.unique(m)) <= {0, 255}
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["frames"] == 6


def test_segmentation_eval_writes_table(synthetic_dataset, tiny_checkpoints, tmp_path, capsys):
    out = tmp_path / "eval"
    assert main(["segment", "eval", "--data", str(synthetic_dataset), "--volunteers", "V5",
                 "--ofunet", str(tiny_checkpoints["ofunet"]), "--unet", str(tiny_checkpoints["unet"]),
                 "--out", str(out)]) == 0
    table = json.loads((out / "table1.json").read_text())
    assert set(table["V5"]) == {"unet", "ofunet"} and table["V5"]["ofunet"]["frames"] == 40
    for row in table["V5"].values():  # the component the centering follows, scored alone
        assert 0.0 <= row["tracked_dice"][0] <= 1.0
    assert "| V5 | ofunet |" in (out / "table1.md").read_text()
    assert (out / "contours.png").is_file()


def _Error(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("drake-us: error: ")
    return err[0]


def test_segmentation_bad_input_one_line(tiny_checkpoints, tmp_path, capsys):
    ck = str(tiny_checkpoints["ofunet"])
    (tmp_path / "empty").mkdir()
    assert "no PNG frames" in _Error(["segment", "predict", "--frames", str(tmp_path / "empty"),
                                      "--checkpoint", ck, "--out", str(tmp_path / "o")], capsys)
    rgb = tmp_path / "rgb"
    rgb.mkdir()
    cv2.imwrite(str(rgb / "000000.png"), np.zeros((32, 32, 3), np.uint8))
    assert "single-channel" in _Error(["segment", "predict", "--frames", str(rgb), "--checkpoint", ck,
                                       "--out", str(tmp_path / "o")], capsys)
    deep = tmp_path / "deep"
    deep.mkdir()
    cv2.imwrite(str(deep / "000000.png"), np.zeros((32, 32), np.uint16))
    assert "8-bit" in _Error(["segment", "predict", "--frames", str(deep), "--checkpoint", ck,
                              "--out", str(tmp_path / "o")], capsys)
    frames = WriteSyntheticFolder(tmp_path / "f", 2, size_px=64)
    assert "not unet" in _Error(["segment", "predict", "--frames", str(frames), "--model", "unet",
                                 "--checkpoint", ck, "--out", str(tmp_path / "o")], capsys)
    _Error(["segment", "predict", "--frames", str(tmp_path / "missing"), "--out", str(tmp_path / "o")], capsys)
    _Error(["segment", "train", "--data", str(tmp_path / "empty"), "--out", str(tmp_path / "x.pt")], capsys)
    _Error(["segment", "eval", "--data", str(tmp_path / "empty"), "--volunteers", "V5",
            "--ofunet", ck, "--models", "ofunet"], capsys)


def test_segmentation_segmenter_rejects_bad_frames(tiny_checkpoints):
    from drake_us.errors import DrakeUsError
    from drake_us.segmentation.segmenter import Segmenter

    seg = Segmenter.FromCheckpoint(tiny_checkpoints["ofunet"])
    for bad in (np.zeros((64, 64), np.float32), np.zeros((64, 64, 3), np.uint8), [[1, 2]], np.zeros((4, 4), np.uint8)):
        with pytest.raises(DrakeUsError):
            seg.Step(bad)
    mask, state = seg.Step(np.full((100, 70), 128, np.uint8))
    assert mask.shape == (100, 70) and state.frame.shape == (64, 64)
