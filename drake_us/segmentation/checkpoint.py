"""Checkpoint files: the network's weights with the architecture they belong to.

A checkpoint is a ``torch.save`` dict::

    format      "drake_us.segmentation/1"
    model       "unet" | "ofunet"
    network     NetworkConfig as a dict (features, attention_channels, norm_groups, input_size_px, ...)
    state_dict  the network's weights
    training    optional: optimiser state, step, epoch, learning rate, loss history, RNG states

Loading checks all of it, so a file of another architecture is one error line, not a traceback.
The shipped weights are ``drake_us/segmentation/weights/{unet,ofunet}.pt`` (weights only).
"""

from __future__ import annotations

import dataclasses as dc
from pathlib import Path

import torch

from drake_us.errors import DrakeUsError
from drake_us.segmentation.config import NetworkConfig, ValidateNetworkConfig
from drake_us.segmentation.networks import MODEL_NAMES, MakeNetwork, UNet

FORMAT = "drake_us.segmentation/1"
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


def ShippedCheckpoint(model: str) -> Path:
    """Path of the weights shipped in the package for ``model``."""
    if model not in MODEL_NAMES:
        raise DrakeUsError(f"unknown model {model!r}: choose one of {', '.join(MODEL_NAMES)}.")
    return WEIGHTS_DIR / f"{model}.pt"


def SaveCheckpoint(path, model: str, network: NetworkConfig, net: UNet, training: dict | None = None) -> Path:
    """Writes atomically (a temporary file renamed), so an interrupted save keeps the last one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {"format": FORMAT, "model": model, "network": dc.asdict(network),
            "state_dict": {k: v.detach().clone() for k, v in net.state_dict().items()}}
    if training is not None:
        data["training"] = training
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(data, tmp)
    tmp.replace(path)
    return path


def ReadCheckpoint(path) -> dict:
    """The checked checkpoint dict (see the module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise DrakeUsError(f"checkpoint not found: {path}")
    try:
        data = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # torch raises many types for a file that is not a checkpoint
        raise DrakeUsError(f"{path} is not a readable torch checkpoint ({type(e).__name__}).") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise DrakeUsError(f"{path} is not a drake-us segmentation checkpoint (format {FORMAT}).")
    if data.get("model") not in MODEL_NAMES:
        raise DrakeUsError(f"{path} names an unknown model {data.get('model')!r}.")
    return data


def LoadNetwork(path, *, model: str | None = None) -> tuple[str, NetworkConfig, UNet]:
    """(model name, network config, network in eval mode) from a checkpoint.

    ``model``: the architecture the caller expects; a checkpoint of another one is refused.
    """
    data = ReadCheckpoint(path)
    if model is not None and data["model"] != model:
        raise DrakeUsError(f"{path} holds a {data['model']} checkpoint, not {model}.")
    try:
        network = NetworkConfig(**data["network"])
        ValidateNetworkConfig(network)
        net = MakeNetwork(data["model"], network)
        net.load_state_dict(data["state_dict"])
    except (TypeError, RuntimeError, KeyError) as e:
        raise DrakeUsError(f"the weights in {path} do not fit the {data['model']} architecture they "
                           f"name ({type(e).__name__}).") from None
    net.eval()
    return data["model"], network, net
