"""``drake-us dataset``: simulated free-hand-like sweeps along the radial artery, with their masks.

Each sweep runs from the elbow towards the wrist over a random stretch of the volunteer's radial
artery (``frames`` frames at 30 frames/s), the probe held across the limb (transverse view) on
the skin above the artery, with slowly varying jitter (smoothed random walks) in:

- lateral offset from the artery (+-4 mm), tilt about the array (out-of-plane, +-10 deg) and
  rocking in the image plane (+-8 deg, lifts one edge of the lens),
- speed along the limb (4..16 mm/s) and contact force (2..9 N, compresses the tissue),
- the elbow angle (120..160 deg) per sweep.

The mask is the artery a scan from the elbow to the wrist follows, as the paper's "radial artery,
which starts from the elbow": the radial artery, and the brachial artery above the bifurcation.
The ulnar artery, as large as the radial and beside it for the first centimetres below the
bifurcation, is not in the mask. ``elbow_sweeps`` adds sweeps that start 5..15 mm above the
bifurcation (the scan's own start), so that the networks see the brachial artery branching and the
ulnar artery as a vessel not to mark; the other sweeps start anywhere along the radial artery
and few of them show the bifurcation.

Scanner looks (``look``): ``train`` draws a random setting per sweep around the paper's
machine (centre frequency 8..11 MHz, bandwidth 0.55..0.75, transmit focus 15..25 mm, dynamic
range 50..70 dB, gain -4..4 dB, depth 38..50 mm). Held-out looks for testing robustness, outside
those ranges: ``probe7`` (a 7 MHz probe: 6.5 MHz, 50 % bandwidth, focus 28 mm, wider PSF and
coarser speckle), ``probe12`` (12.5 MHz, 80 %), ``lowgain`` (-10 dB gain, 40 dB dynamic range), ``washed`` (+6 dB gain, 100 dB dynamic range).

``hard`` is the test profile "as hard as real scans are" (issue 11: the simulator's standard
sweeps are too clean to tell the two networks apart), everything from the simulator's physics
and the pose, no filter on the images. What a real radial-artery sweep shows, and the knob:

- low gain: -10 dB overall gain on a 50 dB dynamic range (the lumen and the dark fat sit in
  the bottom grey levels, as when a sonographer turns the gain down to see the lumen);
- heavy speckle: a 7.5 MHz, 50 % bandwidth pulse (the VF12-4 at its low end, harmonic off:
  coarser speckle than the 8..11 MHz of training) and electronic noise 15 dB above the default
  floor (``noise_floor_dB`` 60: a weak transmit / an older front end, grows with depth by TGC);
  near-field clutter in the superficial lumen (``radial_artery`` echogenicity 0.03, -30 dB,
  against 0.01) and a fainter wall (reflection 0.04 against 0.08);
- out-of-plane drift: the tilt about the array walks over +-15 deg around a per-sweep lean of
  +-6 deg (an oblique section, the artery's cross-section smears along the elevation), and the
  hand's speed along the limb ranges 3..24 mm/s (speckle decorrelates between frames);
- a lifted probe edge: the in-plane rocking leans +-9 deg to one side per sweep and walks
  +-10 deg around it, so one edge of the lens leaves the gel (black columns) for stretches;
- compression: the force walks over 1..12 N and changes four times faster than in training
  (a hand pressing and easing off within half a second), squeezing the tissue along the beam.

The pose generator is written here against the anatomy model (``ArmModel``) while the imaging
stage's sweep helpers are not available.
"""

from __future__ import annotations

import copy
import dataclasses as dc
import json
import logging
import math
import multiprocessing as mp
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from drake_us.errors import DrakeUsError

_log = logging.getLogger(__name__)

LOOKS = ("train", "probe7", "probe12", "lowgain", "hard", "washed")
FRAME_RATE_HZ = 30.0


def _Walk(rng, n: int, scale: float, smooth: int = 40) -> np.ndarray:
    """A smooth random signal (n,) of about unit amplitude times ``scale``."""
    x = np.cumsum(rng.standard_normal(n + 2 * smooth))
    x = np.convolve(x - x.mean(), np.ones(smooth) / smooth, "same")[smooth:smooth + n]
    x -= x.mean()
    s = np.max(np.abs(x)) or 1.0
    return scale * x / s * rng.uniform(0.5, 1.0) + rng.uniform(-0.3, 0.3) * scale


def LookConfig(look: str, rng: np.random.Generator):
    """The UltrasoundConfig of a look (a random draw for ``train``)."""
    from drake_us.imaging.config import UltrasoundConfig

    c = UltrasoundConfig()
    c.simulator.threads = 1
    if look == "train":
        c.probe.centre_frequency_Hz = rng.uniform(8.0e6, 11.0e6)
        c.probe.fractional_bandwidth = rng.uniform(0.55, 0.75)
        c.probe.transmit_focus_m = rng.uniform(15e-3, 25e-3)
        c.image.dynamic_range_dB = rng.uniform(50, 70)
        c.tissue.gain_dB = rng.uniform(-4, 4)
        c.image.depth_m = rng.uniform(38e-3, 50e-3)
        c.tissue.seed = int(rng.integers(1 << 30))
    elif look == "probe7":
        c.probe.centre_frequency_Hz, c.probe.fractional_bandwidth = 6.5e6, 0.5
        c.probe.transmit_focus_m = 28e-3
        c.tissue.scatterer_cell_m = 0.12e-3
    elif look == "probe12":
        c.probe.centre_frequency_Hz, c.probe.fractional_bandwidth = 12.5e6, 0.8
        c.probe.transmit_focus_m = 12e-3
    elif look == "lowgain":
        c.tissue.gain_dB, c.image.dynamic_range_dB = -10.0, 40.0
    elif look == "washed":
        # A wide dynamic range with the gain up (a "soft" preset): greyer, flatter than any
        # training look even after its dynamic-range augmentation (at most 93 dB).
        c.tissue.gain_dB, c.image.dynamic_range_dB = 6.0, 100.0
    elif look == "hard":
        # See the module docstring for why each setting.
        c.tissue.gain_dB, c.image.dynamic_range_dB = -10.0, 50.0
        c.probe.centre_frequency_Hz, c.probe.fractional_bandwidth = 7.5e6, 0.5
        c.probe.transmit_focus_m = 25e-3
        c.tissue.scatterer_cell_m = 0.12e-3
        c.tissue.noise_floor_dB = 60.0
        c.tissue.tissues["radial_artery"].echogenicity = 0.03
        c.tissue.vessel_wall_reflection = 0.04
    else:
        raise DrakeUsError(f"unknown look {look!r}: choose one of {', '.join(LOOKS)}.")
    if look != "train":
        c.tissue.seed = int(rng.integers(1 << 30))
    return c


def SkinPose(arm, sigma: float, lateral_m: float = 0.0, *, tilt_rad: float = 0.0, rock_rad: float = 0.0,
             force_N: float = 5.0, stiffness_N_m: float = 2000.0) -> RigidTransform:
    """X_AP of the probe across the limb on the skin above the radial artery at rest arc length
    ``sigma`` (m), moved ``lateral_m`` along the skin (+x of P), tilted about its array
    (``tilt_rad``, out of plane) and rocked in the image plane (``rock_rad``), pressed in along
    its beam by force / stiffness."""
    art = arm._vessels["radial_artery"]
    s = np.array([float(sigma)])
    a, b = arm._EllipseAB(s)
    th0 = art.angle(s)
    # Arc length per radian on the ellipse at th0, to move ``lateral_m`` along the skin.
    th = th0 + lateral_m / np.hypot(a * np.cos(th0), b * np.sin(th0))
    p = arm.FromTube(s, a * np.sin(th), b * np.cos(th))[0]
    z = -arm._SkinNormals(s, th)[0]
    along = arm.FromTube(s + 1e-3, a * np.sin(th), b * np.cos(th))[0] - p
    y = along - z * (along @ z)  # elevation axis: along the limb
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    R = RotationMatrix(np.column_stack([x, y, z])) @ RotationMatrix.MakeXRotation(tilt_rad) \
        @ RotationMatrix.MakeYRotation(rock_rad)
    return RigidTransform(R, p + R.matrix()[:, 2] * (force_N / stiffness_N_m))


# Where the elbow sweeps start: this far above the bifurcation (rest arc length, m).
ELBOW_START_ABOVE_BIFURCATION_M = (0.005, 0.015)


def ArteryRange(arm) -> tuple[float, float]:
    """Rest arc lengths (m) of the radial artery's ends, 1 cm inside."""
    art = arm._vessels["radial_artery"]
    return art.sigma_lo + 0.01, art.sigma_hi - 0.01


@dc.dataclass
class SweepJitter:
    """How a sweep's pose wanders (smoothed random walks, ``_Walk``): amplitudes and the walks'
    smoothing in frames (40 frames = 1.3 s at 30 frames/s)."""

    speed_m_s: tuple = (0.004, 0.016)   # range of the speed along the limb
    speed_walk_m_s: float = 0.006       # its walk about 10 mm/s
    lateral_m: float = 0.004            # lateral offset from the artery along the skin
    tilt_deg: float = 10.0              # out-of-plane tilt about the array
    tilt_lean_deg: float = 0.0          # per-sweep mean tilt, drawn in +-this
    rock_deg: float = 8.0               # in-plane rocking (lifts one edge of the lens)
    rock_lean_deg: float = 0.0          # per-sweep lean to one side, +-this (sign drawn)
    force_N: tuple = (1.5, 9.0)         # range of the contact force
    force_walk_N: float = 3.0           # its walk about 5 N
    force_smooth_frames: int = 40


JITTER = {
    "default": SweepJitter(),
    # The ``hard`` test profile (module docstring).
    "hard": SweepJitter(speed_m_s=(0.003, 0.024), speed_walk_m_s=0.012, tilt_deg=15.0, tilt_lean_deg=6.0,
                        rock_deg=10.0, rock_lean_deg=9.0, force_N=(1.0, 12.0), force_walk_N=5.0,
                        force_smooth_frames=10),
}


def SweepPoses(arm, rng: np.random.Generator, frames: int, *, hard: bool = False,
               jitter: SweepJitter | None = None, from_elbow: bool = False):
    """Probe poses X_AP (list of RigidTransform), forces (N,) N and times (N,) s of one sweep;
    ``jitter`` (default: ``JITTER["hard"]`` if ``hard`` else ``JITTER["default"]``);
    ``from_elbow``: start ``ELBOW_START_ABOVE_BIFURCATION_M`` above the bifurcation, over the
    brachial artery, instead of anywhere along the radial artery."""
    j = jitter or JITTER["hard" if hard else "default"]
    lo, hi = ArteryRange(arm)
    speed = np.clip(0.010 + _Walk(rng, frames, j.speed_walk_m_s), *j.speed_m_s)  # m/s along the limb
    length = float(np.sum(speed) / FRAME_RATE_HZ)
    start = rng.uniform(lo, max(lo, hi - length))
    if from_elbow:
        # Above the bifurcation SkinPose keeps the radial artery's angle at its origin, which is
        # the brachial artery's there: the probe rides over the brachial artery.
        bifurcation = arm._vessels["radial_artery"].sigma_lo
        start = bifurcation - rng.uniform(*ELBOW_START_ABOVE_BIFURCATION_M)
    sigma = np.minimum(start + np.concatenate([[0.0], np.cumsum(speed[1:]) / FRAME_RATE_HZ]), hi)
    lateral = _Walk(rng, frames, j.lateral_m)
    tilt = _Walk(rng, frames, j.tilt_deg)
    rock = _Walk(rng, frames, j.rock_deg)
    if j.tilt_lean_deg or j.rock_lean_deg:  # (no extra draws otherwise: the training sweeps stay as shipped)
        tilt = tilt + rng.uniform(-1, 1) * j.tilt_lean_deg
        rock = rock + rng.choice([-1.0, 1.0]) * j.rock_lean_deg
    tilt, rock = np.radians(tilt), np.radians(rock)
    force = np.clip(5.0 + _Walk(rng, frames, j.force_walk_N, smooth=j.force_smooth_frames), *j.force_N)
    poses = [SkinPose(arm, sigma[k], lateral[k], tilt_rad=tilt[k], rock_rad=rock[k], force_N=force[k])
             for k in range(frames)]
    return poses, force, np.arange(frames) / FRAME_RATE_HZ


def FollowedArteryMask(frame) -> np.ndarray:
    """(H, W) bool: the simulated frame's target (the radial artery) and the brachial artery, the
    artery a scan from the elbow follows down to the bifurcation (module docstring)."""
    from drake_us.imaging.tissue import LABEL_VALUES

    return frame.mask | (frame.vessel_ids == LABEL_VALUES["brachial_artery"])


def _SimulateSweep(job) -> dict:
    from drake_us.atlas.anatomy.model import ArmModel
    from drake_us.imaging.bmode import BModeSimulator
    from drake_us.imaging.frame_folder import FrameFolderWriter, ImageGeometry
    from drake_us.imaging.tissue import AnalyticTissue

    out, volunteer, look, frames, seed, from_elbow = job
    rng = np.random.default_rng(seed)
    arm = ArmModel(volunteer, float(rng.uniform(120, 160)))
    config = LookConfig(look, rng)
    sim = BModeSimulator(AnalyticTissue(arm), config)
    poses, force, t = SweepPoses(arm, rng, frames, hard=look == "hard", from_elbow=from_elbow)
    geometry = ImageGeometry(width_px=sim.W, height_px=sim.H, pixel_spacing_m=[sim.sx, sim.sy])
    visible = 0
    with FrameFolderWriter(out, geometry, sim.X_PI) as w:
        for k, X_AP in enumerate(poses):
            f = sim.Simulate(X_AP, force_N=float(force[k]), noise_seed=seed * 100003 + k)
            mask = FollowedArteryMask(f)
            visible += bool(mask.any())
            # The arm frame A stands in for the robot base here (no robot in a free-hand sweep).
            w.Write(float(t[k]), X_AP, f.image, mask=mask, vessel_ids=f.vessel_ids)
    return {"frames": frames, "visible": visible}


def BuildDataset(out_dir, volunteers, *, sweeps: int = 5, frames: int = 300, look: str = "train", seed: int = 0,
                 val_fraction: float = 0.1, processes: int = 2, elbow_sweeps: int = 0,
                 elbow_frames: int = 150) -> dict:
    """Simulates ``sweeps`` sweeps per volunteer into ``out_dir`` (one frame folder each,
    ``{V}_{look}_sNN``) and ``elbow_sweeps`` more of ``elbow_frames`` frames that start above the
    bifurcation (``{V}_{look}_eNN``), and writes ``dataset.json``; returns a summary dict. The
    elbow sweeps draw their own seeds: adding them leaves the other sweeps as they were."""
    from drake_us.atlas.anatomy.subjects import GetSubject

    if look not in LOOKS:
        raise DrakeUsError(f"unknown look {look!r}: choose one of {', '.join(LOOKS)}.")
    for v in volunteers:
        GetSubject(v)  # one clear error for an unknown id
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    entries, jobs = [], []
    # Every volunteer's sweeps along the artery, then every volunteer's elbow sweeps: the index's
    # order is the training's frame order.
    for elbow, count, length in ((False, sweeps, frames), (True, elbow_sweeps, elbow_frames)):
        for i, v in enumerate(volunteers):
            for k in range(count):
                name = f"{v}_{look}_{'e' if elbow else 's'}{k:02d}"
                key = [seed, int(v[1:]) if v[1:].isdigit() else i, k, LOOKS.index(look)] + ([1] if elbow else [])
                s = int(np.random.SeedSequence(key).generate_state(1)[0])
                jobs.append((out / name, v, look, length, s, elbow))
                entries.append({"name": name, "volunteer": v, "look": look})
    path = out / "dataset.json"
    old = json.loads(path.read_text())["sweeps"] if path.is_file() else []
    names = {e["name"] for e in entries}
    # Fresh worker processes: a fork of a process whose OpenCV, OpenMP or Open3D thread pools
    # already ran (the test session, a notebook) can hang in the child.
    ctx = mp.get_context("spawn")
    with ctx.Pool(max(1, processes)) as pool:
        results = pool.map(_SimulateSweep, jobs, chunksize=1)
    all_entries = [e for e in old if e["name"] not in names] + entries
    path.write_text(json.dumps({"sweeps": all_entries, "val_fraction": val_fraction}, indent=1) + "\n")
    return {"out": str(out), "sweeps": len(entries), "frames": int(sum(r["frames"] for r in results)),
            "frames_with_artery": int(sum(r["visible"] for r in results))}
