"""The simulator on the virtual volunteers: the artery in every frame, veins under force, flow, contact."""

import cv2
import numpy as np
import pytest
from pydrake.math import RigidTransform

from drake_us.atlas.anatomy import ArmModel, GetSubject
from drake_us.atlas.anatomy.labels import LABELS
from drake_us.errors import DrakeUsError
from drake_us.imaging.bmode import BModeSimulator
from drake_us.imaging.config import UltrasoundConfig
from drake_us.imaging.sweep import ArterySkinPath, SweepPoses
from drake_us.imaging.tissue import AnalyticTissue

_FORCE_N = 5.0


def _Sweep(subject, elbow_deg=140.0):
    model = ArmModel(subject, elbow_deg)
    config = UltrasoundConfig()
    t, poses = SweepPoses(ArterySkinPath(model), speed_m_s=0.01, frame_rate_Hz=30.0,
                          press_depth_m=_FORCE_N / config.tissue.contact_stiffness_N_m)
    return BModeSimulator(AnalyticTissue(model), config), poses


def _Extent_mm(mask, spacing):
    rows, cols = np.nonzero(mask)
    return (cols.max() - cols.min() + 1) * spacing[0] * 1e3, (rows.max() - rows.min() + 1) * spacing[1] * 1e3


def _CheckArtery(sim, frame, diameter_mm):
    """One blob 2.0..2.8 mm wide (the volunteers' radial arteries), to a pixel (0.15 mm), and as
    wide as this volunteer's artery."""
    assert frame.mask.any(), "the radial artery left the frame"
    n, _ = cv2.connectedComponents(frame.mask.astype(np.uint8))
    assert n - 1 == 1, "the artery mask is not one blob"
    width, height = _Extent_mm(frame.mask, (sim.sx, sim.sy))
    px = sim.sx * 1e3
    assert 2.0 - px <= width <= 2.8 + px, f"artery mask {width:.2f} mm wide"
    assert abs(width - diameter_mm) <= px + 0.05 * diameter_mm, f"{width:.2f} mm wide, artery {diameter_mm:.2f} mm"
    return width, height


@pytest.mark.parametrize("subject", ["V1", "V2", "V3", "V4", "V5", "V6"])
def test_radial_artery_in_every_sampled_frame_and_veins_flatter(subject):
    sim, poses = _Sweep(subject)
    diameter = 2e3 * GetSubject(subject).radial_radius
    vein = LABELS["radial_vein"]
    flatness = []
    for k in range(0, len(poses), 25):  # every 25th frame here; every frame in the slow test
        frame = sim.Simulate(poses[k], force_N=_FORCE_N, noise_seed=k)
        width, height = _CheckArtery(sim, frame, diameter)
        if (frame.labels == vein).any():
            vw, vh = _Extent_mm(frame.labels == vein, (sim.sx, sim.sy))
            flatness.append((vh / vw, height / width))
    assert flatness, "no companion vein seen"
    vein_aspect, artery_aspect = np.median(np.array(flatness), axis=0)
    assert vein_aspect < 0.7 * artery_aspect


@pytest.mark.slow
@pytest.mark.parametrize("subject", ["V1", "V2", "V3", "V4", "V5", "V6"])
def test_radial_artery_in_every_frame_of_the_sweep(subject):
    sim, poses = _Sweep(subject)
    diameter = 2e3 * GetSubject(subject).radial_radius
    for k, X in enumerate(poses):
        _CheckArtery(sim, sim.Simulate(X, force_N=_FORCE_N, noise_seed=k), diameter)


def test_veins_open_without_force():
    sim, poses = _Sweep("V3")
    X = poses[len(poses) // 2]
    lifted = X @ RigidTransform([0, 0, -_FORCE_N / sim.config.tissue.contact_stiffness_N_m])  # just touching
    vein = LABELS["radial_vein"]
    pressed = sim.Simulate(X, force_N=_FORCE_N).labels == vein
    free = sim.Simulate(lifted, force_N=0.0).labels == vein
    h_pressed = _Extent_mm(pressed, (sim.sx, sim.sy))[1]
    h_free = _Extent_mm(free, (sim.sx, sim.sy))[1]
    assert h_pressed < 0.6 * h_free


def test_optical_flow_recovers_a_lateral_probe_shift():
    sim, poses = _Sweep("V2")
    X = poses[len(poses) // 3]
    shift = 0.3e-3
    a = sim.Simulate(X, force_N=_FORCE_N, noise_seed=1)
    b = sim.Simulate(X @ RigidTransform([shift, 0, 0]), force_N=_FORCE_N, noise_seed=2)
    flow = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM).calc(a.image, b.image, None)
    # Tissue moves the other way in the image; judged where both frames see tissue.
    region = (a.labels > 0) & (b.labels > 0) & (a.image > 20)
    region[:, :16] = region[:, -16:] = False
    dx_mm = np.median(flow[..., 0][region]) * sim.sx * 1e3
    assert dx_mm == pytest.approx(-shift * 1e3, abs=0.1)
    # The same frame against itself shows no motion, so the flow is not a constant.
    still = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM).calc(a.image, a.image, None)
    assert abs(np.median(still[..., 0][region])) * sim.sx * 1e3 < 0.02


def test_pose_off_the_skin_is_a_black_frame_not_an_error():
    sim, poses = _Sweep("V1")
    X = poses[10]
    air = X @ RigidTransform([0, 0, -0.02])  # 2 cm above the skin
    frame = sim.Simulate(air)
    assert not frame.coupled.any() and frame.image.max() == 0 and not frame.mask.any()
    # Tilted so that one edge lifts off: those columns are black, the others show tissue.
    from pydrake.math import RollPitchYaw

    tilted = X @ RigidTransform(RollPitchYaw(0, 0.25, 0), [0, 0, -0.5e-3])
    frame = sim.Simulate(tilted)
    assert frame.coupled.any() and not frame.coupled.all()
    assert frame.image[:, ~frame.coupled].max() == 0 and frame.image[:, frame.coupled].mean() > 20


def test_speckle_stays_with_the_tissue_along_a_sweep():
    sim, poses = _Sweep("V4")
    k = len(poses) // 2
    frames = [sim.Simulate(poses[i], force_N=_FORCE_N, noise_seed=seed) for i, seed in ((k, 0), (k, 5), (k + 30, 0))]
    muscle = np.logical_and.reduce([f.labels == LABELS["muscle"] for f in frames])

    def Speckle(f):  # the image minus its local mean: speckle, not anatomy
        x = f.image.astype(np.float32)
        return (x - cv2.GaussianBlur(x, (0, 0), 3.0))[muscle]

    def Ncc(x, y):
        x, y = x - x.mean(), y - y.mean()
        return (x * y).sum() / np.sqrt((x * x).sum() * (y * y).sum())

    a, again, far = (Speckle(f) for f in frames)
    assert muscle.sum() > 5000
    assert Ncc(a, again) > 0.9  # same pose: only the electronic noise differs
    assert abs(Ncc(a, far)) < 0.2  # 10 mm on: other tissue, other speckle


def test_a_label_volume_is_imaged_like_the_model(tmp_path):
    """An atlas-style NIfTI label volume (its own label numbers, remapped by labels.json)."""
    import json

    import nibabel as nib
    from pydrake.math import RollPitchYaw

    from drake_us.imaging.tissue import LabelVolumeTissue, LoadAtlasTissue

    # 40 x 50 x 25 mm at 0.25 mm: skin 1.5 mm, fat 2 mm, muscle below a surface at z = 20 mm, and
    # an artery of 1.2 mm radius along x, 6 mm deep. A user's numbering: 5 skin, 6 fat, 7 muscle, 9 artery.
    vs = 0.25e-3
    x, y, z = np.meshgrid(*(np.arange(n) * vs for n in (160, 200, 100)), indexing="ij")
    vol = np.zeros(x.shape, np.uint8)
    vol[z <= 20e-3] = 5
    vol[z <= 18.5e-3] = 6
    vol[z <= 16.5e-3] = 7
    vol[np.hypot(y - 25e-3, z - 14e-3) < 1.2e-3] = 9
    affine = np.diag([vs * 1e3] * 3 + [1.0])
    names = {"background": 0, "skin": 5, "fat": 6, "muscle": 7, "radial_artery": 9}
    lut = np.zeros(256, np.uint8)
    for n, v in names.items():
        lut[v] = LABELS.get(n, 0)
    tissue = LabelVolumeTissue(lut[vol], affine)
    # Probe on the surface over the artery, beam down (-z), array across it (along y), pressed 1 mm.
    X_AP = RigidTransform(RollPitchYaw(np.pi, 0, -np.pi / 2), [20e-3, 25e-3, 19e-3])
    sim = BModeSimulator(tissue)
    frame = sim.Simulate(X_AP, force_N=2.0)
    assert frame.coupled.all()
    width, _ = _Extent_mm(frame.mask, (sim.sx, sim.sy))
    assert 2.4 - 0.5 <= width <= 2.4 + 0.5  # 0.25 mm voxels
    rows = np.nonzero(frame.mask.any(axis=1))[0]
    # 6 mm under the skin; the lens 1 mm in pushes the tissue there 1 mm exp(-6 / 12) down.
    L = sim.config.tissue.compression_decay_m
    assert abs((rows.mean() + 0.5) * sim.sy - (6e-3 - 1e-3 + 1e-3 * np.exp(-6e-3 / L))) < 0.25e-3
    core = cv2.erode(frame.mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0  # away from the wall
    assert np.median(frame.image[core]) < 0.3 * np.median(frame.image[frame.labels == LABELS["muscle"]])
    # The same volume written as an atlas folder's labels, read back with the remap.
    (tmp_path / "labels.json").write_text(json.dumps(names))
    nib.save(nib.Nifti1Image(vol, affine), str(tmp_path / "labels.nii.gz"))
    with pytest.raises(DrakeUsError, match="landmarks"):
        LoadAtlasTissue(tmp_path)  # not a whole atlas folder: refused with the missing file named
