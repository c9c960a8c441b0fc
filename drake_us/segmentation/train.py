"""Training of the U-Net and the OF-UNet (the paper's schedule) with checkpoints and resume.

Dice loss, Adam at ``learning_rate`` divided by ten whenever the loss changed by less than
``plateau_delta`` for ``plateau_steps`` successive steps (the paper's rule, on the raw minibatch
losses, after ``plateau_warmup_steps``). Both networks see exactly the same frames in the same
order with the same augmentation (one seed), so the comparison is fair: the U-Net only ignores
the prior.
"""

from __future__ import annotations

import dataclasses as dc
import logging
import time
from pathlib import Path

import numpy as np
import torch

from drake_us.errors import DrakeUsError
from drake_us.segmentation.checkpoint import ReadCheckpoint, SaveCheckpoint
from drake_us.segmentation.config import SegmentationConfig
from drake_us.segmentation.data import ListSweeps, LoadSweeps, PairSampler, ValFraction
from drake_us.segmentation.flow import MakeFlow
from drake_us.segmentation.metrics import DiceLoss, FrameScores
from drake_us.segmentation.networks import MakeNetwork
from drake_us.segmentation.segmenter import Segmenter

_log = logging.getLogger(__name__)


def Seed(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed)


@dc.dataclass
class TrainResult:
    checkpoint: Path
    loss_png: Path
    steps: int
    epochs: int
    wall_s: float
    val_dice: list


class PlateauSchedule:
    """The paper's rule: lr / 10 after ``steps`` successive changes of the loss below ``delta``."""

    def __init__(self, lr: float, *, delta: float, steps: int, min_lr: float, smoothing: float = 0.0,
                 warmup_steps: int = 0):
        self.lr, self.delta, self.steps, self.min_lr, self.smoothing = lr, delta, steps, min_lr, smoothing
        self.warmup = warmup_steps
        self.ema = None
        self.count = 0
        self.seen = 0

    def Update(self, loss: float) -> float:
        previous = self.ema
        self.ema = loss if previous is None else self.smoothing * previous + (1 - self.smoothing) * loss
        self.seen += 1
        if self.seen <= self.warmup:
            return self.lr
        if previous is not None and abs(self.ema - previous) < self.delta:
            self.count += 1
            if self.count >= self.steps:
                self.lr = max(self.min_lr, self.lr / 10.0)
                self.count = 0
        else:
            self.count = 0
        return self.lr

    def State(self) -> dict:
        return {"lr": self.lr, "ema": self.ema, "count": self.count, "seen": self.seen}

    def Restore(self, state: dict) -> None:
        self.lr, self.ema, self.count = state["lr"], state["ema"], state["count"]
        self.seen = state.get("seen", 0)


def ValidationDice(model: str, config: SegmentationConfig, net, sweeps, max_frames: int) -> float:
    """Mean dice over up to ``max_frames`` validation frames, tracked sweep by sweep
    (``Segmenter.Sequence``: the OF-UNet's prior is the tracked artery), at the network's input
    size."""
    seg = Segmenter(model, config.network, net, flow_config=config.flow)
    scores, left = [], max_frames
    for s in sweeps:
        if left <= 0:
            break
        n = min(left, len(s.frames))
        masks = seg.Sequence(s.frames[:n])
        scores += [FrameScores(m, g > 127)[0] for m, g in zip(masks, s.masks[:n]) if (g > 127).any()]
        left -= n
    net.train()
    return float(np.mean(scores)) if scores else float("nan")


def SaveLossCurve(path, losses: list, val_dice: list, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    losses = np.asarray(losses, float)
    ax.plot(losses, lw=0.5, alpha=0.4, label="dice loss per step")
    if len(losses) > 20:
        k = 20
        ax.plot(np.arange(k - 1, len(losses)), np.convolve(losses, np.ones(k) / k, "valid"), label="mean of 20")
    if val_dice:
        ax2 = ax.twinx()
        steps = [s for s, _ in val_dice]
        ax2.plot(steps, [1 - d for _, d in val_dice], "o-", color="C3", label="1 - validation dice")
        ax2.set_ylabel("1 - validation dice")
        ax2.legend(loc="upper center")
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.set_title(title)
    ax.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


def Train(data_root, model: str, out, config: SegmentationConfig | None = None, *, resume: bool = False,
          progress: bool = True) -> TrainResult:
    """Trains ``model`` ("unet" | "ofunet") on the dataset folder; writes ``out`` (checkpoint),
    ``out`` with suffix ``.loss.png`` and returns a TrainResult. With ``resume`` and an existing
    ``out``, training continues from its saved step (same order of samples as without a break)."""
    from tqdm import tqdm

    config = config or SegmentationConfig()
    tc = config.train
    out = Path(out)
    torch.set_num_threads(max(1, tc.threads))
    Seed(tc.seed)
    net = MakeNetwork(model, config.network)
    entries = ListSweeps(data_root, looks=["train"]) if _HasLooks(data_root) else ListSweeps(data_root)
    vf = ValFraction(data_root)
    size = config.network.input_size_px
    train_sweeps = LoadSweeps(entries, size, part="train", val_fraction=vf)
    val_sweeps = LoadSweeps(entries, size, part="val", val_fraction=vf) if tc.val_frames > 0 and vf > 0 else []
    sampler = PairSampler(train_sweeps, MakeFlow(config.flow), tc)
    rng_order = np.random.default_rng(tc.seed)
    frames = np.arange(len(sampler))
    if tc.max_frames and tc.max_frames < len(frames):
        frames = np.sort(rng_order.choice(frames, tc.max_frames, replace=False))
    steps_per_epoch = max(1, len(frames) // tc.batch_size)
    optimizer = torch.optim.Adam(net.parameters(), lr=tc.learning_rate)
    schedule = PlateauSchedule(tc.learning_rate, delta=tc.plateau_delta, steps=tc.plateau_steps,
                               min_lr=tc.min_learning_rate, warmup_steps=tc.plateau_warmup_steps)
    losses, val_dice, step, wall0 = [], [], 0, 0.0
    if resume and out.is_file():
        data = ReadCheckpoint(out)
        if data["model"] != model or data["network"] != dc.asdict(config.network):
            raise DrakeUsError(f"cannot resume from {out}: it holds another architecture ({data['model']}).")
        net.load_state_dict(data["state_dict"])
        t = data.get("training") or {}
        if "optimizer" in t:
            optimizer.load_state_dict(t["optimizer"])
        schedule.Restore(t.get("schedule", schedule.State()))
        losses, val_dice, step, wall0 = list(t.get("losses", [])), list(t.get("val_dice", [])), int(t.get("step", 0)), float(t.get("wall_s", 0.0))
        _log.info("resuming %s from step %d", out, step)
    total = tc.epochs * steps_per_epoch
    start = time.perf_counter()

    def Save():
        SaveCheckpoint(out, model, config.network, net, training={
            "optimizer": optimizer.state_dict(), "schedule": schedule.State(), "losses": losses,
            "val_dice": val_dice, "step": step, "epoch": step // steps_per_epoch,
            "wall_s": wall0 + time.perf_counter() - start, "train_config": dc.asdict(tc),
            "data": str(data_root), "frames": int(len(frames))})

    net.train()
    bar = tqdm(total=total, initial=step, desc=f"train {model}", disable=not progress, unit="step")
    while step < total:
        epoch, k = divmod(step, steps_per_epoch)
        # The order of epoch e is a function of (seed, e) alone, so a resumed run repeats it.
        order = np.random.default_rng((tc.seed, epoch)).permutation(frames)
        batch = order[k * tc.batch_size:(k + 1) * tc.batch_size]
        rng = np.random.default_rng((tc.seed, epoch, k, 1))
        image, prior, target = sampler.Batch(batch, rng)
        for group in optimizer.param_groups:
            group["lr"] = schedule.lr
        optimizer.zero_grad(set_to_none=True)
        loss = DiceLoss(net(image, prior if model == "ofunet" else None), target)
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
        schedule.Update(losses[-1])
        step += 1
        bar.update(1)
        bar.set_postfix(loss=f"{np.mean(losses[-20:]):.3f}", lr=f"{schedule.lr:.0e}")
        if step % steps_per_epoch == 0 and val_sweeps:
            val_dice.append((step, ValidationDice(model, config, net, val_sweeps, tc.val_frames)))
            _log.info("epoch %d: validation dice %.3f", step // steps_per_epoch, val_dice[-1][1])
            bar.set_postfix(loss=f"{np.mean(losses[-20:]):.3f}", val=f"{val_dice[-1][1]:.3f}")
        if step % tc.checkpoint_every == 0 or step % steps_per_epoch == 0 or step == total:
            Save()
    bar.close()
    if step == 0 or not out.is_file():
        Save()
    png = SaveLossCurve(out.with_suffix(".loss.png"), losses, val_dice, f"{model}: {len(frames)} frames")
    return TrainResult(out, png, step, step // steps_per_epoch, wall0 + time.perf_counter() - start,
                       [d for _, d in val_dice])


def _HasLooks(root) -> bool:
    import json

    path = Path(root) / "dataset.json"
    return path.is_file() and any(s.get("look", "train") != "train" for s in json.loads(path.read_text()).get("sweeps", []))
