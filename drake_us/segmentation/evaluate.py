"""The paper's Table I: dice, precision and recall (mean +- SD) per unseen volunteer and network,
plus the frame-to-frame jitter of the mask centroid and a PNG of frames with both contours.

Each sweep is segmented in frame order at the frames' size and tracked by the scan's rule
(``segmenter.TrackSequence``: the OF-UNet's prior is the previous frame's tracked artery). Frames
whose truth holds no artery are left out of the means (counted as ``empty_truth``). Beside the
whole mask's scores, ``tracked_dice`` scores only the component the centering follows (4 mm gate):
it tells false blobs elsewhere in the image apart from a poor outline of the artery itself.
Likewise two jitters: ``jitter_px`` of the whole mask's centroid (a one-frame false blob anywhere
moves it by its share of the area) and ``tracked_jitter_px`` of the tracked artery's centroid, the
``v_x`` the centering steers by, so the dithering the tracking would give the probe.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from drake_us.errors import DrakeUsError
from drake_us.imaging.frame_folder import LoadFrameFolder
from drake_us.segmentation.data import ListSweeps
from drake_us.segmentation.metrics import Centroid, CentroidJitter, FrameScores
from drake_us.segmentation.segmenter import Segmenter, SweepRules, TrackSequence

METRICS = ("dice", "precision", "recall")


def EvaluateFolder(segmenter: Segmenter, root) -> dict:
    """Per-frame scores of one frame folder: {"dice": [...], ..., "jitter_px", "jitter_m", "masks"},
    the sweep tracked by the scan's rule (segmenter.TrackSequence: TrackFrame frame by frame, the
    centering's 4 mm gate, no plan)."""
    folder = LoadFrameFolder(root, require_masks=True)
    if len(folder) == 0:
        raise DrakeUsError(f"the frame folder {root} holds no frames.")
    sx = folder.geometry.pixel_spacing_m[0]
    scores, tracked, pred_c, track_c, true_c, masks, empty = [], [], [], [], [], [], 0
    frames = (folder.Frame(i) for i in range(len(folder)))
    for i, t in enumerate(TrackSequence(segmenter, frames, SweepRules(folder.geometry.pixel_spacing_m[0]))):
        truth = folder.Mask(i)
        masks.append(t.mask)
        pred_c.append(Centroid(t.mask))
        track_c.append(t.centroid_uv if t.centroid_uv is not None else np.full(2, np.nan))
        true_c.append(Centroid(truth))
        if truth.any():
            scores.append(FrameScores(t.mask, truth))
            tracked.append(FrameScores(t.artery, truth)[0] if t.artery is not None else 0.0)
        else:
            empty += 1
    scores = np.asarray(scores).reshape(-1, 3)
    jitter_px = CentroidJitter(np.asarray(pred_c), np.asarray(true_c))
    err = np.asarray(pred_c) - np.asarray(true_c)
    dx = np.diff(err[:, 0])
    dx = dx[np.isfinite(dx)]
    return {"dice": scores[:, 0].tolist(), "precision": scores[:, 1].tolist(), "recall": scores[:, 2].tolist(),
            "tracked_dice": tracked,
            "empty_truth": empty, "jitter_px": jitter_px,
            "tracked_jitter_px": CentroidJitter(np.asarray(track_c), np.asarray(true_c)),
            "lateral_jitter_m": float(np.sqrt(np.mean(dx * dx))) * sx if len(dx) else float("nan"),
            "masks": masks}


def EvaluateDataset(data_root, volunteers, segmenters: dict, *, looks=None) -> dict:
    """{volunteer: {model: {metric: [mean, sd], "frames": n, "jitter_px": j, ...}}} over the
    sweeps of each volunteer; ``segmenters`` maps a model name to its Segmenter. With ``looks``
    one row per volunteer and look, keyed ``"V5 probe7"``."""
    table = {}
    groups = [(v, None, v) for v in volunteers] if not looks else [(v, [k], f"{v} {k}") for v in volunteers for k in looks]
    for v, look, key in groups:
        entries = ListSweeps(data_root, volunteers=[v], looks=look)
        table[key] = {}
        for name, seg in segmenters.items():
            per = [EvaluateFolder(seg, e.path) for e in entries]
            row = {m: np.concatenate([p[m] for p in per]) for m in METRICS + ("tracked_dice",)}
            table[key][name] = {**{m: [float(np.mean(x)), float(np.std(x))] for m, x in row.items()},
                              "frames": int(len(row["dice"])),
                              "empty_truth": int(sum(p["empty_truth"] for p in per)),
                              "jitter_px": float(np.nanmean([p["jitter_px"] for p in per])),
                              "tracked_jitter_px": float(np.nanmean([p["tracked_jitter_px"] for p in per])),
                              "lateral_jitter_mm": 1e3 * float(np.nanmean([p["lateral_jitter_m"] for p in per]))}
    return table


def TableMarkdown(table: dict) -> str:
    """Table I as Markdown."""
    lines = ["| volunteer | network | dice | precision | recall | tracked dice | centroid jitter (px) "
             "| tracked jitter (px) | lateral jitter (mm) | frames |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for v, rows in table.items():
        for name, r in rows.items():
            cells = [f"{r[m][0]:.3f} ± {r[m][1]:.3f}" for m in METRICS + ("tracked_dice",)]
            lines.append(f"| {v} | {name} | " + " | ".join(cells)
                         + f" | {r['jitter_px']:.2f} | {r['tracked_jitter_px']:.2f} | {r['lateral_jitter_mm']:.3f}"
                         f" | {r['frames']} |")
    return "\n".join(lines) + "\n"


def ContourFigure(path, data_root, volunteers, segmenters: dict, *, per_volunteer: int = 3, looks=None) -> Path:
    """PNG: a few frames per volunteer with the truth (green) and each network's contour."""
    colours = [(255, 80, 0), (0, 0, 255), (255, 0, 255)]
    tiles = []
    for v in volunteers:
        entry = ListSweeps(data_root, volunteers=[v], looks=looks)[0]
        folder = LoadFrameFolder(entry.path, require_masks=True)
        n = len(folder)
        picks = np.linspace(n // 4, n - 1, per_volunteer).astype(int)
        rules = SweepRules(folder.geometry.pixel_spacing_m[0])
        masks = {name: seg.Sequence((folder.Frame(i) for i in range(picks[-1] + 1)), rules)
                 for name, seg in segmenters.items()}
        for i in picks:
            tile = cv2.cvtColor(folder.Frame(i), cv2.COLOR_GRAY2BGR)
            for mask, colour in [(folder.Mask(i), (0, 255, 0))] + [(masks[k][i], colours[j]) for j, k in enumerate(masks)]:
                contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
                cv2.drawContours(tile, contours, -1, colour, 1)
            cv2.putText(tile, f"{v} #{i}", (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1)
            tiles.append(tile)
    legend = np.zeros((18, tiles[0].shape[1] * per_volunteer, 3), np.uint8)
    x = 4
    for text, colour in [("truth", (0, 255, 0))] + [(k, colours[j]) for j, k in enumerate(segmenters)]:
        cv2.putText(legend, text, (x, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1)
        x += 90
    rows = [np.hstack(tiles[r * per_volunteer:(r + 1) * per_volunteer]) for r in range(len(volunteers))]
    cv2.imwrite(str(path), np.vstack([legend] + rows))
    return Path(path)


def WriteEvaluation(out_dir, table: dict) -> tuple[Path, Path]:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "table1.md").write_text(TableMarkdown(table))
    (out_dir / "table1.json").write_text(json.dumps(table, indent=1) + "\n")
    return out_dir / "table1.md", out_dir / "table1.json"
