"""Rasterised label volume: lumen radius equals the analytic radius, tissues stay layered and
continuous across a bent elbow, the volume is tight and axis aligned."""

import numpy as np
import pytest
from scipy import ndimage

from drake_us.atlas.anatomy import LABELS, ArmModel, GetSubject, RandomSubject
from drake_us.errors import DrakeUsError


def _AreaRadius(labels, affine_mm, centreline, label, step=0.05e-3, half=4.0e-3):
    """Area-equivalent lumen radius (M,) of cross-sections normal to the centreline, metres."""
    p = centreline[:, :3]
    tangent = np.gradient(p, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    g = np.arange(-half, half + step / 2, step)
    G1, G2 = (x.ravel() for x in np.meshgrid(g, g))
    inv = np.linalg.inv(affine_mm)
    radii = []
    for pi, ti in zip(p, tangent):
        e1 = np.cross(ti, [0.0, 0.0, 1.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(ti, e1)
        q = pi + G1[:, None] * e1 + G2[:, None] * e2
        ijk = np.rint((q * 1e3) @ inv[:3, :3].T + inv[:3, 3]).astype(int)
        ok = np.all((ijk >= 0) & (ijk < np.array(labels.shape)), axis=1)
        lab = np.zeros(len(q), np.uint8)
        lab[ok] = labels[tuple(ijk[ok].T)]
        radii.append(np.sqrt(np.count_nonzero(lab == label) * step * step / np.pi))
    return np.array(radii)


@pytest.fixture(scope="module", params=[180.0, 120.0])
def posed(request):
    model = ArmModel(RandomSubject(11) if request.param == 120.0 else "V1", request.param)
    labels, affine_mm = model.Rasterize(0.5e-3)
    return model, labels, affine_mm


def test_volume_is_uint8_isotropic_axis_aligned(posed):
    model, labels, affine_mm = posed
    assert labels.dtype == np.uint8 and labels.ndim == 3
    assert np.allclose(affine_mm[:3, :3], 0.5 * np.eye(3))
    assert set(np.unique(labels)) == set(LABELS.values())
    # The table (z = 0) lies just below the lowest tissue voxel.
    k = np.nonzero(labels.any(axis=(0, 1)))[0]
    z_lowest_mm = affine_mm[2, 3] + 0.5 * k[0]
    assert 0.0 <= z_lowest_mm <= 0.5


@pytest.mark.parametrize("vessel", ["radial_artery", "brachial_artery", "ulnar_artery", "radial_vein"])
def test_lumen_radius_matches_analytic(posed, vessel):
    model, labels, affine_mm = posed
    centreline = model.VesselCenterline(vessel, spacing_m=2e-3)[4:-4]  # away from the blunt ends
    measured = _AreaRadius(labels, affine_mm, centreline, LABELS[vessel])
    assert abs(np.mean(measured - centreline[:, 3])) < 0.05e-3
    assert np.mean(np.abs(measured - centreline[:, 3])) < 0.08e-3


@pytest.mark.parametrize("sid,elbow_deg", [("V1", 180.0), ("V5", 120.0)])
def test_tissues_layered_and_continuous(sid, elbow_deg):
    # 1 mm voxels keep this quick; the 1.5 mm skin still separates inner tissue from air along
    # every axis, and the thinnest lumen (radius ~1 mm) stays one connected tube.
    model = ArmModel(sid, elbow_deg)
    labels, affine_mm = model.Rasterize(1.0e-3)
    tissue = labels > 0
    _, n = ndimage.label(tissue)
    assert n == 1
    # No internal cavities: filling holes adds nothing.
    assert np.array_equal(ndimage.binary_fill_holes(tissue), tissue)
    # Skin separates everything else from the air: no inner tissue touches background.
    # (The flat cut faces at the shoulder and past the wrist are open by design.)
    inner = tissue & (labels != LABELS["skin"])
    exposed = np.argwhere(ndimage.binary_dilation(~tissue) & inner)
    xyz_m = (exposed * 1.0 + affine_mm[:3, 3]) * 1e-3
    sigma, _ = model.TubeFromXY(xyz_m[:, 0], xyz_m[:, 1])
    assert len(exposed) > 0
    assert np.all((sigma < model.sigma_min + 1e-3) | (sigma > model.sigma_max - 1e-3))
    # Every vessel lumen is one connected tube, across the elbow as well.
    for name in ("radial_artery", "brachial_artery", "ulnar_artery", "brachial_vein"):
        _, n = ndimage.label(labels == LABELS[name])
        assert n == 1, name


def test_bent_elbow_keeps_skin_closed_at_the_bend():
    model = ArmModel("V4", 90.0)
    labels, affine_mm = model.Rasterize(1.0e-3)
    tissue = labels > 0
    assert np.array_equal(ndimage.binary_fill_holes(tissue), tissue)
    _, n = ndimage.label(tissue)
    assert n == 1
    # The elbow joint centre is inside bone or muscle, not in air.
    ijk = np.rint((model.landmarks_A["elbow"] * 1e3 - affine_mm[:3, 3]) / 1.0).astype(int)
    assert labels[tuple(ijk)] in (LABELS["muscle"], LABELS["humerus"], LABELS["ulna"])


def test_bad_voxel_size_is_refused():
    with pytest.raises(DrakeUsError):
        ArmModel("V1", 150.0).Rasterize(0.0)
    with pytest.raises(DrakeUsError):
        ArmModel("V1", 150.0).Rasterize(float("nan"))


def test_point_labels_agree_with_volume(posed):
    model, labels, affine_mm = posed
    rng = np.random.default_rng(5)
    # Random voxels, half of them near the radial artery where the rule matters most.
    ijk = rng.integers(0, labels.shape, size=(20_000, 3))
    cl = model.VesselCenterline("radial", spacing_m=1e-3)
    near = cl[rng.integers(0, len(cl), 20_000), :3] + rng.normal(0.0, 1.5e-3, (20_000, 3))
    ijk_near = np.rint((near * 1e3 - affine_mm[:3, 3]) / 0.5).astype(int)
    ijk = np.concatenate([ijk, np.clip(ijk_near, 0, np.array(labels.shape) - 1)])
    p_A = (ijk * 0.5 + affine_mm[:3, 3]) * 1e-3
    got = model.LabelsAt(p_A)
    want = labels[tuple(ijk.T)]
    assert np.count_nonzero(want == LABELS["radial_artery"]) > 1000
    assert np.mean(got == want) > 0.999
    with pytest.raises(DrakeUsError):
        model.LabelsAt(np.full((3, 3), np.nan))


def test_rasterising_is_memory_lean():
    # The V1 atlas volume (straight arm, 0.5 mm) needs little more than the output array itself.
    import tracemalloc

    model = ArmModel("V1", 180.0)
    tracemalloc.start()
    try:
        labels, _ = model.Rasterize(0.5e-3)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < labels.nbytes + 400e6
    assert peak < 2 * 2**30


def test_point_labels_and_the_volume_follow_one_set_of_rules():
    """LabelsAt (per ultrasound frame) gives every voxel centre the rasterised volume's label:
    sampled voxels everywhere plus every vessel voxel, centres computed as the rasteriser does."""
    model = ArmModel(GetSubject("V3"), 140.0)
    vs = 1e-3
    labels, affine_mm = model.Rasterize(voxel_size_m=vs)
    lo = np.round(affine_mm[:3, 3] / (vs * 1e3)).astype(int)
    rng = np.random.default_rng(0)
    flat = rng.choice(labels.size, 300_000, replace=False)
    ijk = np.concatenate([np.column_stack(np.unravel_index(flat, labels.shape)),
                          np.argwhere(labels >= LABELS["brachial_artery"])])
    p_A = (lo + ijk) * vs
    got = model.LabelsAt(p_A)
    want = labels[tuple(ijk.T)]
    assert np.count_nonzero(want >= LABELS["brachial_artery"]) > 1000
    assert np.array_equal(got, want), np.count_nonzero(got != want)
