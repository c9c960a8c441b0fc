"""Registration benchmark (issue 5): 18 volunteer cases, ours vs rigid-only vs non-rigid CPD.

For V1..V6 at 120, 140, 160 deg (drake_us.registration.evaluation: target = the camera-facing
half of the skin, 20 000 points, 1 mm noise, joints off by 1 cm; truth = the volunteer's own
trajectory) it prints, per case, the cross-track error (mean / max, mm) and wall time (s) of

* ``ours``: RegisterArm (per-segment initial alignment + robust non-rigid registration);
* ``init``: our initial alignment alone (per-segment maps and elbow fillet, no non-rigid step);
* ``rigid``: one rigid transform for the whole arm (upper-arm landmark/PCA overlay, then rigid
  point-to-plane ICP on the whole one-sided source);
* ``cpd``: non-rigid CPD (pycpd's DeformableRegistration, Myronenko & Song 2010) replacing our
  non-rigid step after the same initial alignment; pycpd is a benchmark-only package.

Two kinds of target (``--target``):

* ``camera`` (default): the volunteer's soft model in the simulated station, rendered by the
  station's RGB-D camera (Drake's VTK renderer: occlusion, perspective, the camera frame; the
  Kinect-like depth noise model), joints detected from the depth image (the medial-axis detector,
  no truth; ``--keypoints simulated``: the scan's own joint source instead, the true joint
  centres projected with 2 px noise, standing in for an RGB detector), the arm surface extracted per segment, everything in the robot base B
  (``drake_us.scan.volunteer.RegisterVolunteer``). Truth (``ours_*``): the paper's trajectory
  (the skin point nearest each centreline point) of the atlas pipeline run on the volunteer's
  rasterised label volume (marching cubes, centreline extraction: ``PipelineTrajectory(...)
  ["nearest"]``), which shares no code with the analytic model. Beside it: the anatomy model's
  ``SkinTrajectory`` (same rule on the analytic skin; ``model_*``) and the skin straight above
  the pipeline centrelines (the old truth; ``pipeline_above_*``).
* ``synthetic``: the old case (``drake_us.registration.evaluation.MakeCase``): the camera-facing
  half of the model's skin (normal z > 0, no occlusion or perspective), 20 000 points, 1 mm noise,
  joints off by 1 cm, in the arm frame; truth = ``SkinTrajectory``.

``floor_*``: the anatomy's floor, the cross-track error of the kept path carried onto the
volunteer's skin through the anatomy model's own coordinates (``evaluation.MaterialTransfer``:
same segment fraction, same angle round the limb), which is what a perfect skin registration
gives. It is not zero where the volunteer's arteries lie elsewhere under the skin than the
atlas subject's (V3, V5 and V6: up to about 4 mm at V5's lower bifurcation); only the image
feedback removes that part.

Beside cross-track, the pointwise (along-track) error (``pointwise_*``): each transferred point's
distance to the true trajectory's point at the same fraction of the same segment
(``evaluation.PointwiseTruth``), over the rows the registration kept (``clipped``: path points
clipped past the end of the visible arm). Source (``--source``): the atlas pipeline's V1 atlas
(default, built once and cached) or the analytic anatomy model.

A case passes when the registration converged, its cross-track error is <= 2 mm mean and
<= 5 mm max (against the pipeline truth for camera targets) and its pointwise mean is <= 8 mm.
The last line is one JSON object with every figure (camera targets: ``perception_s`` and
``perception_registration_s`` per case and their median). Timings are wall clock on a shared
machine.

    .venv/bin/python benchmarks/registration.py [--target camera|synthetic] [--subjects V1,V2]
                                                [--angles 140] [--no-cpd] [--source analytic]
                                                [--seed-offset 1000]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from drake_us.registration.alignment import AlignSegments, ApplyAlignment, _RigidIcp
from drake_us.registration.config import RegistrationConfig
from drake_us.registration.atlas_source import ArmModelOf, ATLAS_SUBJECT
from drake_us.registration.evaluation import (AtlasSource, CrossTrack, MakeCase, MaterialTransfer,
                                             Pointwise, PointwiseTruth)
from drake_us.registration.probe_poses import SnapToSurface
from drake_us.registration.register import PrepareSource, PrepareTarget, RegisterArm
from drake_us.scan.volunteer import KEYPOINT_KINDS, PipelineTrajectory, RegisterVolunteer

SUBJECTS = ("V1", "V2", "V3", "V4", "V5", "V6")


def RigidOnly(source, target, path, config):
    """One rigid transform for the whole arm; returns the path snapped on the target."""
    pS, nS, jS = PrepareSource(source, config)
    pT, nT, jT = PrepareTarget(target, config)
    cfg = RegistrationConfig().alignment
    cfg.scale_by_bounding_box = False
    cfg.icp_iterations = 0
    M = AlignSegments(pS, jS, pT, jT, cfg, n_T=nT)["upperarm"].M
    x = pS @ M[:3, :3].T + M[:3, 3]
    R, t = _RigidIcp(x, pT, nT, cKDTree(pT), 30, 0.03)
    q = (path @ M[:3, :3].T + M[:3, 3]) @ R.T + t
    return SnapToSurface(q, pT, jT, config.probe.snap_neighbours)[0]


def Cpd(source, target, path, config, *, n_src=800, n_tgt=1500, beta_m=0.03, alpha=2.0):
    """pycpd non-rigid CPD after our initial alignment; returns the snapped path."""
    from pycpd import DeformableRegistration

    rng = np.random.default_rng(0)
    pS, nS, jS = PrepareSource(source, config)
    pT, nT, jT = PrepareTarget(target, config)
    al = AlignSegments(pS, jS, pT, jT, config.alignment, n_T=nT)
    kw = dict(blend_m=config.alignment.elbow_blend_m,
              bend_radius_m=config.alignment.elbow_bend_radius_m)
    v, _ = ApplyAlignment(pS, jS, al, **kw)
    q0, _ = ApplyAlignment(path, jS, al, **kw)
    Y = v[rng.permutation(len(v))[:n_src]]
    X = pT[rng.permutation(len(pT))[:n_tgt]]
    unit = 0.01  # pycpd's kernel width and weights are in data units: work in centimetres
    reg = DeformableRegistration(X=X / unit, Y=Y / unit, alpha=alpha, beta=beta_m / unit, w=0.1,
                                 max_iterations=60, tolerance=1e-5)
    reg.register()
    d2 = ((q0[:, None, :] - Y[None]) ** 2).sum(axis=2) / unit ** 2
    G = np.exp(-d2 / (2 * (beta_m / unit) ** 2))
    q = q0 + (G @ reg.W) * unit
    return SnapToSurface(q, pT, jT, config.probe.snap_neighbours)[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", default=",".join(SUBJECTS))
    ap.add_argument("--angles", default="120,140,160")
    ap.add_argument("--no-cpd", action="store_true")
    ap.add_argument("--target", choices=("camera", "synthetic"), default="camera")
    ap.add_argument("--source", choices=("pipeline", "analytic"), default="pipeline",
                    help="the atlas pipeline's V1 atlas (default, cached) or the anatomy model's")
    ap.add_argument("--seed-offset", type=int, default=0,
                    help="added to every case's noise seed (another seed set)")
    ap.add_argument("--keypoints", choices=KEYPOINT_KINDS, default="medial-axis",
                    help="camera target's joints: the medial-axis detector on the depth image "
                         "(default, no truth) or the scan's simulated RGB detector (the true "
                         "joint centres projected with 2 px noise)")
    args = ap.parse_args()
    if not args.no_cpd:
        try:
            import pycpd  # noqa: F401
        except ImportError:
            sys.exit("benchmarks/registration.py: the CPD baseline needs pycpd, a benchmark-only "
                     "package: `.venv/bin/pip install pycpd`, or run with --no-cpd")
    config = RegistrationConfig()
    source, path, _ = AtlasSource(kind=args.source)
    src_model = ArmModelOf(ATLAS_SUBJECT, 180.0)
    rows = []
    print(f"{'case':>9} | {'ours mean/max mm':>16} {'s':>5} | {'pointwise':>11} | {'init':>11} | "
          f"{'rigid':>11} | {'cpd':>11} {'s':>5} | {'floor':>11} | nodes conv")
    work = Path(tempfile.mkdtemp(prefix="drake_us_registration_"))
    for s in args.subjects.split(","):
        for a in (float(x) for x in args.angles.split(",")):
            seed = 10 * SUBJECTS.index(s) + int(a) + args.seed_offset
            row = dict(case=f"{s}@{a:.0f}", target=args.target, source=args.source, seed=seed,
                       keypoints=args.keypoints)
            if args.target == "camera":
                vol = RegisterVolunteer(s, a, work / f"{s}_{a:.0f}", keypoints=args.keypoints,
                                        seed=seed, config=config, source_kind=args.source)
                target, r, t_ours = vol.target, vol.result, vol.registration_s
                row.update(perception_s=vol.perception_s,
                           perception_registration_s=vol.perception_s + t_ours)
                pipeline = PipelineTrajectory(s, a, work / f"{s}_{a:.0f}_atlas")
                truth = pipeline["nearest"]
                X_BA = pipeline["X_BA"]
                model_truth = vol.truth_B
                e_above = CrossTrack(r.path_T, pipeline["above"]) * 1e3
                row.update(pipeline_above_mean_mm=e_above.mean(),
                           pipeline_above_max_mm=e_above.max())
                row["joint_error_px"] = {n: round(float(np.linalg.norm(
                    vol.joints_px[n] - vol.true_joints_px[n])), 1) for n in vol.joints_px}
                row["joint_error_mm"] = {n: round(float(np.linalg.norm(
                    target.joints[n] - vol.true_joints_B[n])) * 1e3, 1) for n in vol.joints_px}
                e_model = CrossTrack(r.path_T, model_truth) * 1e3
                row.update(model_mean_mm=e_model.mean(), model_max_mm=e_model.max())
            else:
                case = MakeCase(s, a, seed=seed)
                target, truth = case.target, case.truth
                X_BA = np.eye(4)
                t0 = time.perf_counter()
                r = RegisterArm(source, target, path, config)
                t_ours = time.perf_counter() - t0
            e = CrossTrack(r.path_T, truth) * 1e3
            # Pointwise truth in the target's model frame A, then carried into the target frame.
            truth_A = (truth - X_BA[:3, 3]) @ X_BA[:3, :3]
            target_model = ArmModelOf(s, a)
            own = PointwiseTruth(path[r.kept], src_model, truth_A, target_model)
            own = own @ X_BA[:3, :3].T + X_BA[:3, 3]
            e_pw = Pointwise(r.path_T, own) * 1e3
            e_pw_init = Pointwise(r.initial_path_T, own) * 1e3
            # The anatomy's floor: the kept path put on the target's skin by the anatomy's own
            # coordinates (a perfect skin registration), against the same truth.
            floor = MaterialTransfer(path[r.kept], src_model, target_model)
            e_floor = CrossTrack(floor @ X_BA[:3, :3].T + X_BA[:3, 3], truth) * 1e3
            e_init = CrossTrack(r.initial_path_T, truth) * 1e3
            e_rigid = CrossTrack(RigidOnly(source, target, path, config), truth) * 1e3
            row.update(target_points=len(target.points),
                       ours_mean_mm=e.mean(), ours_max_mm=e.max(), ours_s=t_ours,
                       pointwise_mean_mm=e_pw.mean(), pointwise_max_mm=e_pw.max(),
                       pointwise_init_mean_mm=e_pw_init.mean(),
                       floor_mean_mm=e_floor.mean(), floor_max_mm=e_floor.max(),
                       clipped=int(r.clipped_wrist + r.clipped_shoulder),
                       init_mean_mm=e_init.mean(), init_max_mm=e_init.max(),
                       rigid_mean_mm=e_rigid.mean(), rigid_max_mm=e_rigid.max(),
                       converged=bool(r.converged), nodes=int(len(r.nonrigid.graph.nodes)),
                       iterations=int(r.nonrigid.iterations))
            if not args.no_cpd:
                t0 = time.perf_counter()
                e_cpd = CrossTrack(Cpd(source, target, path, config), truth) * 1e3
                row.update(cpd_mean_mm=e_cpd.mean(), cpd_max_mm=e_cpd.max(),
                           cpd_s=time.perf_counter() - t0)
            rows.append(row)
            cpd = (f"{row['cpd_mean_mm']:5.2f}/{row['cpd_max_mm']:5.2f} {row['cpd_s']:5.1f}"
                   if "cpd_s" in row else f"{'-':>11} {'-':>5}")
            print(f"{row['case']:>9} | {e.mean():7.2f}/{e.max():7.2f}  {t_ours:5.2f} | "
                  f"{e_pw.mean():5.2f}/{e_pw.max():5.2f} | "
                  f"{e_init.mean():5.2f}/{e_init.max():5.2f} | "
                  f"{e_rigid.mean():5.2f}/{e_rigid.max():5.2f} | {cpd} | "
                  f"{e_floor.mean():5.2f}/{e_floor.max():5.2f} | "
                  f"{row['nodes']:5d} {row['converged']}", flush=True)
    ok = [r["converged"] and r["ours_mean_mm"] <= 2.0 and r["ours_max_mm"] <= 5.0
          and r["pointwise_mean_mm"] <= 8.0 for r in rows]
    summary = dict(
        benchmark="registration", target=args.target, cases=len(rows),
        cases_passing=int(sum(ok)), cases_converged=int(sum(r["converged"] for r in rows)),
        worst_mean_mm=max(r["ours_mean_mm"] for r in rows),
        worst_max_mm=max(r["ours_max_mm"] for r in rows),
        worst_floor_max_mm=max(r["floor_max_mm"] for r in rows),
        mean_cross_track_mm=float(np.mean([r["ours_mean_mm"] for r in rows])),
        pointwise_mean_mm=float(np.mean([r["pointwise_mean_mm"] for r in rows])),
        worst_pointwise_mean_mm=max(r["pointwise_mean_mm"] for r in rows),
        worst_pointwise_max_mm=max(r["pointwise_max_mm"] for r in rows),
        median_wall_s=float(np.median([r["ours_s"] for r in rows])),
        max_wall_s=max(r["ours_s"] for r in rows),
        rows=[{k: (round(v, 3) if isinstance(v, float) else v) for k, v in r.items()} for r in rows])
    if args.target == "camera":
        summary["worst_model_truth_mean_mm"] = max(r["model_mean_mm"] for r in rows)
        summary["median_perception_registration_s"] = float(
            np.median([r["perception_registration_s"] for r in rows]))
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
