"""Dice loss, the paper's metrics (dice, precision, recall) and the centroid jitter."""

from __future__ import annotations

import numpy as np
import torch


def DiceLoss(logits: torch.Tensor, target: torch.Tensor, *, eps: float = 1.0) -> torch.Tensor:
    """The paper's L_d = 1 - d_c with soft predictions.

    logits, target: (B, 1, H, W); target in {0, 1}. ``eps`` keeps frames without the artery
    defined (an empty prediction of an empty truth scores 1). Returns the batch mean, a scalar.
    """
    p = torch.sigmoid(logits).flatten(1)
    g = target.flatten(1)
    inter = (p * g).sum(1)
    dice = (2 * inter + eps) / (p.sum(1) + g.sum(1) + eps)
    return 1.0 - dice.mean()


def FrameScores(prediction: np.ndarray, truth: np.ndarray) -> tuple[float, float, float]:
    """(dice, precision, recall) of two (H, W) bool masks; an empty prediction scores 0."""
    tp = float(np.count_nonzero(prediction & truth))
    n_pred = float(np.count_nonzero(prediction))
    n_true = float(np.count_nonzero(truth))
    dice = 2 * tp / (n_pred + n_true) if n_pred + n_true else 1.0
    precision = tp / n_pred if n_pred else 0.0
    recall = tp / n_true if n_true else 1.0
    return dice, precision, recall


def Centroid(mask: np.ndarray) -> np.ndarray:
    """(x, y) centroid in pixels (M10/M00, M01/M00) of an (H, W) mask; NaN when empty."""
    ys, xs = np.nonzero(mask)
    if not len(xs):
        return np.full(2, np.nan)
    return np.array([xs.mean(), ys.mean()])


def CentroidJitter(pred_centroids: np.ndarray, true_centroids: np.ndarray) -> float:
    """RMS frame-to-frame change of the centroid error (predicted - true), pixels.

    (N, 2) arrays; pairs with a NaN are skipped. The truth's own motion cancels, so this is the
    dithering a tracker would add to the probe. NaN when no pair is left.
    """
    err = np.asarray(pred_centroids, float) - np.asarray(true_centroids, float)
    d = np.diff(err, axis=0)
    d = d[np.all(np.isfinite(d), axis=1)]
    if not len(d):
        return float("nan")
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))
