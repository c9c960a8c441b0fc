"""Perception figures: extraction time per 640 x 576 frame, and (``--station``) the mask IoU table
over the volunteers at 120/140/160 deg in the simulated station (Drake's VTK renderer), for both
modes, with the depth noise model and ideal; ``--tilt-deg 30`` adds the table for a camera 30 deg
off vertical. In each row the joints are detected from that depth image (``detected_*``: the
medial-axis detector, with its error against the true joints in pixels); the same extraction fed
the renderer's true joints stands beside it (``truejoints_*``, the old figures). The IoU is
against the renderer's label image (the upper arm on the elbow's half of the image). A failed
detection or extraction counts as IoU 0. Prints one JSON line. Timings are medians over repeats;
on a shared machine they are noisy.

    .venv/bin/python benchmarks/perception.py --station --tilt-deg 30
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

import numpy as np

from drake_us.errors import DrakeUsError
from drake_us.perception.camera import DepthNoiseModel
from drake_us.perception.clouds import MaskCloud
from drake_us.perception.extraction import ArmExtractionConfig, ElbowSideHalf, ExtractArm, MaskIoU
from drake_us.perception.keypoints import MedialAxisKeypoints
from drake_us.perception.synthetic import RenderSyntheticArm, SyntheticArmScene


def _Timing(repeats: int) -> dict:
    frame = RenderSyntheticArm(
        SyntheticArmScene(elbow_deg=140, camera_tilt_deg=20, num_clutter=4, torso=True),
        noise=DepthNoiseModel(), rng=np.random.default_rng(0))
    out = {}
    for mode in ("robust", "paper"):
        config = ArmExtractionConfig(mode=mode)
        ExtractArm(frame.depth_m, frame.intrinsics, frame.joints_px, config)  # warm-up
        t = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            r = ExtractArm(frame.depth_m, frame.intrinsics, frame.joints_px, config)
            t.append(time.perf_counter() - t0)
        out[f"extract_{mode}_ms_median"] = round(1e3 * float(np.median(t)), 2)
        out[f"extract_{mode}_ms_min"] = round(1e3 * float(np.min(t)), 2)
    t = []
    for _ in range(max(1, repeats // 4)):
        t0 = time.perf_counter()
        MaskCloud(frame.depth_m, frame.intrinsics, r.forearm_mask)
        MaskCloud(frame.depth_m, frame.intrinsics, r.upperarm_mask)
        t.append(time.perf_counter() - t0)
    out["clouds_both_segments_ms_median"] = round(1e3 * float(np.median(t)), 2)
    return out


def _Station(tilt_deg: float = 0.0) -> dict:
    from drake_us.atlas.anatomy import SUBJECT_IDS
    from drake_us.perception.simulation import RenderVolunteer

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for subject in SUBJECT_IDS:
            for angle in (120, 140, 160):
                frame = RenderVolunteer(subject, angle, f"{tmp}/{subject}_{angle}",
                                        camera_tilt_deg=tilt_deg)
                half = ElbowSideHalf(frame.depth_m.shape, frame.joints_px["elbow"],
                                     frame.joints_px["shoulder"])
                depth = DepthNoiseModel().Apply(frame.depth_m, np.random.default_rng(angle))
                row = {"subject": subject, "elbow_deg": angle}
                for noisy, d in (("noisy", depth), ("ideal", frame.depth_m)):
                    # Joints detected from this depth image (the medial-axis detector: no truth
                    # used), and the renderer's true joints beside them (the old rows).
                    try:
                        detected = MedialAxisKeypoints(frame.intrinsics).Detect(d).Require()
                    except DrakeUsError:
                        detected = None
                    for name in ("shoulder", "elbow", "wrist"):
                        row[f"detected_{noisy}_{name}_error_px"] = (float("nan") if detected is None
                            else round(float(np.linalg.norm(detected[name]
                                                            - frame.joints_px[name])), 1))
                    for joints_kind, joints in (("detected", detected), ("truejoints",
                                                                         frame.joints_px)):
                        for mode in ("robust", "paper"):
                            key = f"{joints_kind}_{mode}_{noisy}"
                            if joints is None:
                                row[f"{key}_forearm"] = row[f"{key}_upperarm_half"] = 0.0
                                continue
                            try:
                                r = ExtractArm(d, frame.intrinsics, joints,
                                               ArmExtractionConfig(mode=mode))
                            except DrakeUsError:
                                row[f"{key}_forearm"] = row[f"{key}_upperarm_half"] = 0.0
                                continue
                            row[f"{key}_forearm"] = round(
                                MaskIoU(r.forearm_mask, frame.forearm_truth), 4)
                            row[f"{key}_upperarm_half"] = round(
                                MaskIoU(r.upperarm_mask & half, frame.upperarm_truth & half), 4)
                rows.append(row)
    keys = [k for k in rows[0] if k not in ("subject", "elbow_deg")]
    summary = {k: {"mean": round(float(np.nanmean([r[k] for r in rows])), 4),
                   "min": round(float(np.nanmin([r[k] for r in rows])), 4),
                   "max": round(float(np.nanmax([r[k] for r in rows])), 4)} for k in keys}
    tag = f"_tilt{tilt_deg:g}" if tilt_deg else ""
    return {f"station{tag}_iou_rows": rows, f"station{tag}_iou_summary": summary}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--station", action="store_true",
                        help="also render the volunteers in the station (about 2 minutes)")
    parser.add_argument("--tilt-deg", type=float, default=None,
                        help="with --station: also a table with the camera turned this far about "
                             "the arm's long axis (30 = the brief's worst case)")
    args = parser.parse_args()
    out = {"frame": "640x576", **_Timing(args.repeats)}
    if args.station:
        out.update(_Station())
        if args.tilt_deg:
            out.update(_Station(args.tilt_deg))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
