import numpy as np
import pytest
import torch

from drake_us.errors import DrakeUsError
from drake_us.segmentation.checkpoint import LoadNetwork, ReadCheckpoint, SaveCheckpoint
from drake_us.segmentation.config import LoadSegmentationConfig, TrainConfig
from drake_us.segmentation.data import Augment, AugmentParams, ListSweeps, LoadSweeps, PairSampler, PerturbPrior
from drake_us.segmentation.flow import ZeroFlow
from drake_us.segmentation.networks import UNet
from drake_us.segmentation.train import PlateauSchedule, Train


def test_segmentation_plateau_schedule():
    s = PlateauSchedule(1e-3, delta=1e-4, steps=10, min_lr=1e-6, smoothing=0.0)
    for _ in range(9):
        s.Update(0.5)
    assert s.lr == 1e-3
    s.Update(0.5)
    s.Update(0.5)
    assert np.isclose(s.lr, 1e-4)
    s.Update(0.4)
    assert s.count == 0


def test_segmentation_sampler_and_perturbation(synthetic_dataset):
    entries = ListSweeps(synthetic_dataset, volunteers=["V1", "V2"])
    sweeps = LoadSweeps(entries, 64, part="train")
    assert len(sweeps) == 2 and sweeps[0].frames.shape == (36, 64, 64)
    assert LoadSweeps(entries, 64, part="val")[0].frames.shape[0] == 4
    rng = np.random.default_rng(0)
    tc = TrainConfig()
    image, prior, target = PairSampler(sweeps, ZeroFlow(), tc).Batch(np.arange(8), rng)
    assert image.shape == prior.shape == target.shape == (8, 1, 64, 64)
    assert 0 <= float(image.min()) and float(image.max()) <= 1
    mask = (sweeps[0].masks[5] > 127).astype(np.uint8)
    dropped = [PerturbPrior(mask, np.random.default_rng(k), TrainConfig(prior_drop_prob=1.0)).any() for k in range(3)]
    assert not any(dropped)
    moved = PerturbPrior(mask, np.random.default_rng(1), TrainConfig(prior_drop_prob=0, prior_wrong_prob=0))
    assert moved.any() and not np.array_equal(moved, mask)
    params = AugmentParams(np.random.default_rng(2), TrainConfig(augment_prob=1.0))
    a = Augment(sweeps[0].frames[3], params)
    m = Augment(mask, params, is_mask=True)
    assert a.dtype == np.uint8 and m.shape == mask.shape and m.max() <= 1
    assert 0 <= float(target.min()) and float(target.max()) <= 1


def test_segmentation_train_resume_and_checkpoint(synthetic_dataset, tiny_config, tiny_checkpoints, tmp_path):
    data = ReadCheckpoint(tiny_checkpoints["ofunet"])
    t = data["training"]
    assert t["step"] == 2 * (3 * 36 // 8) and len(t["losses"]) == t["step"] and len(t["val_dice"]) == 2
    assert tiny_checkpoints["ofunet"].with_suffix(".loss.png").is_file()
    # a resumed run continues from the saved step and ends where an unbroken run ends
    import copy

    c = copy.deepcopy(tiny_config)
    c.train.epochs = 1
    Train(synthetic_dataset, "unet", tmp_path / "u.pt", c, progress=False)
    c.train.epochs = 2
    r = Train(synthetic_dataset, "unet", tmp_path / "u.pt", c, resume=True, progress=False)
    assert r.steps == t["step"]
    a = ReadCheckpoint(tmp_path / "u.pt")["state_dict"]
    b = ReadCheckpoint(tiny_checkpoints["unet"])["state_dict"]
    assert all(torch.allclose(a[k].float(), b[k].float(), atol=1e-5) for k in a)
    with pytest.raises(DrakeUsError, match="another architecture"):
        Train(synthetic_dataset, "ofunet", tmp_path / "u.pt", c, resume=True, progress=False)


def test_segmentation_checkpoint_refusals(tiny_checkpoints, tmp_path):
    name, network, net = LoadNetwork(tiny_checkpoints["ofunet"], model="ofunet")
    assert name == "ofunet" and network.features == [4, 8, 16]
    with pytest.raises(DrakeUsError, match="not unet"):
        LoadNetwork(tiny_checkpoints["ofunet"], model="unet")
    # weights of another width under the same name
    data = torch.load(tiny_checkpoints["unet"], weights_only=False)
    data["network"]["features"] = [8, 16, 32]
    torch.save(data, tmp_path / "bad.pt")
    with pytest.raises(DrakeUsError, match="do not fit"):
        LoadNetwork(tmp_path / "bad.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(DrakeUsError):
        LoadNetwork(tmp_path / "junk.pt")
    torch.save({"state_dict": {}}, tmp_path / "plain.pt")
    with pytest.raises(DrakeUsError, match="not a drake-us"):
        LoadNetwork(tmp_path / "plain.pt")


def test_segmentation_config_yaml(tmp_path):
    p = tmp_path / "seg.yaml"
    p.write_text("network:\n  features: [64, 128, 256, 512, 1024]\ncentering:\n  sigma: 1.0\n")
    c = LoadSegmentationConfig(p)
    assert c.network.features[-1] == 1024 and c.centering.sigma == 1.0 and c.train.epochs == 6
    p.write_text("network:\n  featurs: [1]\n")
    with pytest.raises(DrakeUsError):
        LoadSegmentationConfig(p)
    p.write_text("network:\n  input_size_px: 100\n")
    with pytest.raises(DrakeUsError):
        LoadSegmentationConfig(p)


def test_segmentation_dynamic_range_augmentation_is_the_scanner_setting():
    """The dynamic-range and gain augmentation of a frame equals the frame the simulator makes
    with that scanner setting (B-mode grey is log-compressed, so both are affine in it)."""
    from drake_us.atlas.anatomy.model import ArmModel
    from drake_us.imaging.bmode import BModeSimulator
    from drake_us.imaging.config import UltrasoundConfig
    from drake_us.imaging.tissue import AnalyticTissue
    from drake_us.segmentation.dataset import ArteryRange, SkinPose

    arm = ArmModel("V2", 150.0)
    lo, hi = ArteryRange(arm)
    X_AP = SkinPose(arm, 0.5 * (lo + hi), 0.0)
    frames = {}
    for dr, gain in ((60.0, 0.0), (45.0, -6.0)):
        c = UltrasoundConfig()
        c.image.dynamic_range_dB, c.tissue.gain_dB = dr, gain
        frames[dr] = BModeSimulator(AnalyticTissue(arm), c).Simulate(X_AP, force_N=5.0, noise_seed=3).image
    params = {"depth": 1.0, "gamma": 1.0, "gain": 1.0, "blur": 0.0, "noise": 0.0, "seed": 0,
              "dynamic_range_ratio": 45.0 / 60.0, "gain_offset": -6.0 / 45.0}
    out = Augment(frames[60.0], params).astype(int)
    want = frames[45.0].astype(int)
    # Where neither frame is clipped (black below the range, white above), within round-off.
    inside = (frames[60.0] > 0) & (want > 0) & (want < 255)
    assert inside.mean() > 0.3
    assert np.abs(out - want)[inside].max() <= 2
    assert np.abs(out - want)[inside].mean() < 0.7
    # Pixels black after the narrower range and the lower gain are black in the augmentation too.
    assert np.all(out[want == 0] <= 2)
