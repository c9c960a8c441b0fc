import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))


@pytest.fixture(scope="session")
def synthetic_dataset(tmp_path_factory):
    """Three short synthetic sweeps (V1, V2 train; V5 test) as a dataset folder."""
    from drake_us.segmentation.synthetic import WriteSyntheticFolder

    root = tmp_path_factory.mktemp("seg_data")
    names = []
    for i, v in enumerate(["V1", "V2", "V5"]):
        WriteSyntheticFolder(root / f"{v}_s00", 40, seed=i, size_px=128, radius_px=8, start_x_px=50 + 10 * i)
        names.append({"name": f"{v}_s00", "volunteer": v, "look": "train"})
    (root / "dataset.json").write_text(json.dumps({"sweeps": names, "val_fraction": 0.1}))
    return root


@pytest.fixture(scope="session")
def tiny_config():
    from drake_us.segmentation.config import SegmentationConfig

    c = SegmentationConfig()
    c.network.features = [4, 8, 16]
    c.network.input_size_px = 64
    c.train.epochs = 2
    c.train.batch_size = 8
    c.train.val_frames = 20
    c.train.checkpoint_every = 3
    return c


@pytest.fixture(scope="session")
def tiny_checkpoints(synthetic_dataset, tiny_config, tmp_path_factory):
    from drake_us.segmentation.train import Train

    out = tmp_path_factory.mktemp("seg_ckpt")
    return {m: Train(synthetic_dataset, m, out / f"{m}.pt", tiny_config, progress=False).checkpoint
            for m in ("ofunet", "unet")}
