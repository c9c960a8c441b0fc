"""Perception figures: extraction time per 640 x 576 frame, and (``--station``) the mask IoU table
over the volunteers at 120/140/160 deg in the simulated station (Drake's VTK renderer), for the
three modes (robust, cluttered, paper), with the depth noise model and ideal; ``--tilt-deg 30``
adds the table for a camera 30 deg off vertical; ``--clutter`` the IoU table on 14 cluttered,
tilted scenes in cluttered mode (CLUTTER_SCENES: boxes, bottles and a towel fold beside the arm, a
folded towel under the forearm, a sleeve on the upper arm, the torso at the shoulder, a hand, the
camera tilted 15-30 deg), ``--clutter-heldout N`` on N more drawn at random on arms of other
sizes (held out: not the scenes the extraction was tuned on). In each station row the
joints are detected from that depth image (``detected_*``: the medial-axis detector, with its
error against the true joints in pixels); the same extraction fed
the renderer's true joints stands beside it (``truejoints_*``, the old figures). The IoU is
against the renderer's label image (the upper arm on the elbow's half of the image). A failed
detection or extraction counts as IoU 0. Prints one JSON line. Timings are medians over repeats;
on a shared machine they are noisy.

    .venv/bin/python benchmarks/perception.py --station --tilt-deg 30
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time

import numpy as np

from drake_us.errors import DrakeUsError
from drake_us.perception.camera import DepthNoiseModel
from drake_us.perception.clouds import MaskCloud
from drake_us.perception.extraction import (EXTRACTION_MODES, ArmExtractionConfig, ElbowSideHalf,
                                            ExtractArm, MaskIoU)
from drake_us.perception.keypoints import MedialAxisKeypoints
from drake_us.perception.synthetic import RenderSyntheticArm, SyntheticArmScene


def _Timing(repeats: int) -> dict:
    frame = RenderSyntheticArm(
        SyntheticArmScene(elbow_deg=140, camera_tilt_deg=20, num_clutter=4, torso=True),
        noise=DepthNoiseModel(), rng=np.random.default_rng(0))
    out = {}
    for mode in EXTRACTION_MODES:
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


def _JointErrors(detected, truth: dict, prefix: str) -> dict:
    """``{prefix}_{joint}_error_px``: each detected joint's distance to the true one, px (NaN
    when the detector failed)."""
    return {f"{prefix}_{name}_error_px": (float("nan") if detected is None else
                                          round(float(np.linalg.norm(detected[name] - truth[name])), 1))
            for name in ("shoulder", "elbow", "wrist")}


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
                    row.update(_JointErrors(detected, frame.joints_px, f"detected_{noisy}"))
                    for joints_kind, joints in (("detected", detected), ("truejoints",
                                                                         frame.joints_px)):
                        for mode in EXTRACTION_MODES:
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


# The cluttered, tilted scenes (issue 14): (elbow deg, camera tilt deg, tilt azimuth deg, clutter
# objects, torso at the shoulder, hand, seed, towel under the forearm m, sleeve fraction).
# Clutter: boxes, bottles and a towel fold beside the arm (SyntheticArmScene's generator, a 12 mm
# gap at the least); a folded towel 12-28 mm thick under the forearm in 10 of them, a sleeve
# over 40-70% of the upper arm (from the shoulder) in 8. These are the scenes the extraction was
# tuned on; --clutter-heldout draws others.
CLUTTER_SCENES = (
    (120, 15, 90, 3, True, False, 1, 0.0, 0.0), (120, 25, 60, 4, True, True, 2, 0.012, 0.0),
    (130, 20, 120, 5, True, False, 3, 0.02, 0.55), (140, 30, 90, 4, True, True, 4, 0.028, 0.7),
    (140, 15, 45, 6, False, False, 5, 0.0, 0.4), (150, 20, 90, 4, True, False, 6, 0.012, 0.0),
    (150, 30, 135, 3, True, True, 7, 0.02, 0.0), (160, 25, 90, 5, True, False, 8, 0.028, 0.55),
    (160, 15, 70, 6, True, True, 9, 0.0, 0.7), (100, 20, 90, 4, True, False, 10, 0.012, 0.4),
    (110, 30, 100, 5, False, True, 11, 0.02, 0.0), (175, 25, 80, 4, True, False, 12, 0.028, 0.0),
    (130, 30, 60, 6, True, True, 13, 0.0, 0.55), (145, 20, 110, 5, True, True, 14, 0.012, 0.7),
)


def _Scene(row) -> SyntheticArmScene:
    """A CLUTTER_SCENES row -> its scene (the default arm)."""
    elbow, tilt, az, n, torso, hand, seed, towel, sleeve = row
    return SyntheticArmScene(elbow_deg=elbow, camera_tilt_deg=tilt, camera_azimuth_deg=az,
                             num_clutter=n, torso=torso, hand=hand, seed=seed,
                             towel_under_m=towel, sleeve_fraction=sleeve)


def HeldOutClutterScenes(first_seed: int, count: int) -> tuple:
    """Scenes drawn at random (elbow 100-175 deg, tilt 15-30 deg, azimuth 30-150 deg, 3-6
    objects, a torso in 4 of 5, a hand in half, a towel 10-30 mm under the forearm in 2 of 3, a
    sleeve over 35-75% of the upper arm in half) on arms of other sizes (upper arm 0.25-0.35 m,
    forearm 0.21-0.30 m, radii 0.8-1.25 times the default arm's, each end on its own, the
    flattening 0.1-0.3 of the radius, the camera 0.8-1.1 m away), for figures on scenes and arms
    the extraction was not tuned on (CLUTTER_SCENES all use the default arm)."""
    d = SyntheticArmScene()
    scenes = []
    for seed in range(first_seed, first_seed + count):
        rng = np.random.default_rng(10_000 + seed)
        scene = SyntheticArmScene(
            elbow_deg=float(rng.uniform(100, 175)), camera_tilt_deg=float(rng.uniform(15, 30)),
            camera_azimuth_deg=float(rng.uniform(30, 150)), num_clutter=int(rng.integers(3, 7)),
            torso=bool(rng.random() < 0.8), hand=bool(rng.random() < 0.5), seed=seed,
            towel_under_m=float(rng.uniform(0.010, 0.030)) if rng.random() < 2 / 3 else 0.0,
            sleeve_fraction=float(rng.uniform(0.35, 0.75)) if rng.random() < 0.5 else 0.0)
        # Drawn after the scene's own values, so that a seed keeps its pose, clutter and cloth.
        scale = rng.uniform(0.8, 1.25, size=3)
        r_s, r_e, r_w = sorted(scale * (d.radius_shoulder_m, d.radius_elbow_m,
                                        d.radius_wrist_m), reverse=True)
        scenes.append(dataclasses.replace(
            scene, upperarm_length_m=float(rng.uniform(0.25, 0.35)),
            forearm_length_m=float(rng.uniform(0.21, 0.30)), radius_shoulder_m=float(r_s),
            radius_elbow_m=float(r_e), radius_wrist_m=float(r_w),
            sink_fraction=float(rng.uniform(0.1, 0.3)),
            camera_distance_m=float(rng.uniform(0.8, 1.1))))
    return tuple(scenes)


def _Clutter(scenes=None, tag: str = "clutter") -> dict:
    """Forearm and upper-arm IoU on the cluttered, tilted synthetic scenes (SyntheticArmScene
    each), cluttered mode, with three sources of joints: ``detected`` (the medial-axis detector on
    the noisy depth, no truth), ``simulated`` (SimulatedKeypointDetector's default sensor model,
    the true joint centres projected with 2 px noise: what the simulated scan's registration
    gets, standing in for an RGB detector such as OpenPose) and ``truejoints`` (the renderer's
    joint pixels); and robust mode (the scan's default) with the true joints
    (``truejoints_robust``). The truth is the renderer's forearm and upper-arm skin labels (a
    sleeve is not skin)."""
    from drake_us.perception.keypoints import SimulatedKeypointDetector
    from drake_us.perception.synthetic import LABEL_FOREARM, LABEL_UPPERARM

    if scenes is None:
        scenes = [_Scene(r) for r in CLUTTER_SCENES]
    rows = []
    for scene in scenes:
        seed = scene.seed
        frame = RenderSyntheticArm(scene, noise=DepthNoiseModel(),
                                   rng=np.random.default_rng(seed))
        half = ElbowSideHalf(frame.depth_m.shape, frame.joints_px["elbow"],
                             frame.joints_px["shoulder"])
        row = dict(elbow_deg=round(scene.elbow_deg, 1), tilt_deg=round(scene.camera_tilt_deg, 1),
                   azimuth_deg=round(scene.camera_azimuth_deg, 1), clutter=scene.num_clutter,
                   torso=scene.torso, hand=scene.hand, seed=seed,
                   towel_m=round(scene.towel_under_m, 3),
                   sleeve_fraction=round(scene.sleeve_fraction, 2),
                   arm_m=[round(scene.upperarm_length_m, 3), round(scene.forearm_length_m, 3)],
                   radii_m=[round(scene.radius_shoulder_m, 4), round(scene.radius_elbow_m, 4),
                            round(scene.radius_wrist_m, 4)])
        try:
            detected = MedialAxisKeypoints(frame.intrinsics).Detect(frame.depth_m).Require()
        except DrakeUsError:
            detected = None
        simulated = SimulatedKeypointDetector(frame.intrinsics).Detect(
            frame.p_CJ, np.random.default_rng(seed)).Require()
        for kind, joints, mode in (("detected", detected, "cluttered"),
                                   ("simulated", simulated, "cluttered"),
                                   ("truejoints", frame.joints_px, "cluttered"),
                                   ("truejoints_robust", frame.joints_px, "robust")):
            fo = up = 0.0
            if joints is not None:
                try:
                    r = ExtractArm(frame.depth_m, frame.intrinsics, joints,
                                   ArmExtractionConfig(mode=mode))
                    fo = MaskIoU(r.forearm_mask, frame.labels == LABEL_FOREARM)
                    up = MaskIoU(r.upperarm_mask & half,
                                 (frame.labels == LABEL_UPPERARM) & half)
                except DrakeUsError:
                    pass
            row[f"{kind}_forearm"] = round(float(fo), 4)
            row[f"{kind}_upperarm_half"] = round(float(up), 4)
        row.update(_JointErrors(detected, frame.joints_px, "detected"))
        rows.append(row)
    keys = [k for k in rows[0] if k.endswith(("_forearm", "_upperarm_half"))]
    summary = {k: {"mean": round(float(np.mean([r[k] for r in rows])), 4),
                   "min": round(float(np.min([r[k] for r in rows])), 4)} for k in keys}
    return {f"{tag}_iou_rows": rows, f"{tag}_iou_summary": summary}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--station", action="store_true",
                        help="also render the volunteers in the station (about 2 minutes)")
    parser.add_argument("--tilt-deg", type=float, default=None,
                        help="with --station: also a table with the camera turned this far about "
                             "the arm's long axis (30 = the brief's worst case)")
    parser.add_argument("--clutter", action="store_true",
                        help="also the cluttered, tilted synthetic scenes (CLUTTER_SCENES)")
    parser.add_argument("--clutter-heldout", type=int, default=0, metavar="N",
                        help="also N cluttered scenes drawn at random (HeldOutClutterScenes), "
                             "seeds from --heldout-seed on")
    parser.add_argument("--heldout-seed", type=int, default=100)
    args = parser.parse_args()
    out = {"frame": "640x576", **_Timing(args.repeats)}
    if args.clutter:
        out.update(_Clutter())
    if args.clutter_heldout:
        out.update(_Clutter(HeldOutClutterScenes(args.heldout_seed, args.clutter_heldout),
                            "clutter_heldout"))
    if args.station:
        out.update(_Station())
        if args.tilt_deg:
            out.update(_Station(args.tilt_deg))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
