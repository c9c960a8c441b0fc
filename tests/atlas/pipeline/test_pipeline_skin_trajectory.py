"""Skin cloud and template trajectory on a synthetic cylinder arm.

Acceptance (issue 3): every trajectory point lies within 0.5 mm of the skin surface and is the
nearest skin-cloud point of its centerline point (checked against a brute-force search).
"""

import numpy as np
import pytest
from skimage.measure import marching_cubes
from synthetic_volumes import LABEL_MAP, MakeArmVolume

from drake_us.atlas.pipeline import BuildAtlasFromLabels, GridFromAffine, LoadAtlas
from drake_us.atlas.pipeline.skin import DenseSkinCloud
from drake_us.atlas.pipeline.trajectory import NearestSkinPoints
from drake_us.errors import DrakeUsError

ARM_R = 14.0


@pytest.fixture(scope="module")
def arm():
    labels, affine, curve_W, info = MakeArmVolume(arm_radius_mm=ARM_R)
    return labels, affine, curve_W, info


@pytest.fixture(scope="module")
def atlas(arm, tmp_path_factory):
    labels, affine, _, info = arm
    out = tmp_path_factory.mktemp("atlas")
    return BuildAtlasFromLabels(labels, affine, LABEL_MAP, info["landmarks_m"], out), out


def _ArmFrame(p_W_mm, info):
    return (p_W_mm - info["origin_mm"]) @ info["R"]


def test_skin_cloud_on_the_cylinder_with_outward_normals(arm):
    labels, affine, _, info = arm
    grid = GridFromAffine(affine)
    p, n = DenseSkinCloud(labels > 0, grid.h_mm, spacing_mm=1.0)
    q = _ArmFrame(grid.VToWorld_m(p) * 1e3, info)
    side = (q[:, 0] > 3) & (q[:, 0] < info["length_mm"] - 3)
    rho = np.hypot(q[side, 1], q[side, 2])
    # The voxelised cylinder's surface: staircase of 0.5 mm voxels, smoothed.
    assert np.sqrt(np.mean((rho - ARM_R) ** 2)) < 0.1
    assert np.max(np.abs(rho - ARM_R)) < 0.3
    radial = np.column_stack([np.zeros(side.sum()), q[side, 1] / rho, q[side, 2] / rho])
    cosang = np.sum(radial * (grid.RotateToWorld(n[side]) @ info["R"]), axis=1)
    assert np.degrees(np.arccos(np.clip(cosang, -1, 1))).mean() < 2.0
    assert np.all(cosang > 0.9)  # outward everywhere on the side
    # Density: about 1 mm apart, no holes larger than ~1.5 mm on the side wall.
    from scipy.spatial import cKDTree

    d, _ = cKDTree(p).query(p, k=2)
    assert 0.4 < np.median(d[:, 1]) < 1.0
    ring = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    probe = np.stack([np.full(400, 30.0), ARM_R * np.cos(ring), ARM_R * np.sin(ring)], 1)
    gap, _ = cKDTree(q).query(probe)
    assert gap.max() < 1.5


def test_trajectory_is_the_brute_force_nearest_skin_point(atlas):
    a, _ = atlas
    traj = a.trajectory
    centre = np.vstack([a.vessels[v][:, :3] for v in ("radial", "brachial")])
    assert len(traj) == len(centre)
    # Brute force: every centerline point against every skin point.
    d2 = ((centre[:, None, :] - a.skin_points[None, :, :]) ** 2).sum(axis=-1)
    best = np.argmin(d2, axis=1)
    np.testing.assert_array_equal(traj[:, :3], a.skin_points[best])
    np.testing.assert_array_equal(traj[:, 3:], a.skin_normals[best])


def test_trajectory_lies_on_the_skin_surface(atlas, arm):
    a, _ = atlas
    labels, affine, _, info = arm
    # Against the analytic cylinder (the vessel is far from the flat ends).
    q = _ArmFrame(a.trajectory[:, :3] * 1e3, info)
    inner = (q[:, 0] > 1.0) & (q[:, 0] < info["length_mm"] - 1.0)
    assert inner.mean() > 0.9
    assert np.max(np.abs(np.hypot(q[inner, 1], q[inner, 2]) - ARM_R)) < 0.5
    # Against the label volume's own (unsmoothed) marching-cubes surface, everywhere.
    grid = GridFromAffine(affine)
    v, _, _, _ = marching_cubes(np.pad(labels > 0, 1).astype(np.float32), 0.5)
    v_W = grid.IndexToWorld_m(v - 1.0)
    from scipy.spatial import cKDTree

    d, _ = cKDTree(v_W).query(a.trajectory[:, :3])
    assert d.max() < 0.5e-3
    # The trajectory's normals point out of the arm (up and away from the axis).
    out = q[inner, 1:] / np.linalg.norm(q[inner, 1:], axis=1, keepdims=True)
    n_arm = a.trajectory[inner, 3:] @ info["R"]
    assert np.all(np.sum(out * n_arm[:, 1:], axis=1) > 0.9)


def test_atlas_round_trip_and_order(atlas, arm):
    a, out = atlas
    _, _, _, info = arm
    b = LoadAtlas(out)
    np.testing.assert_allclose(b.skin_points, a.skin_points, atol=1e-12)
    np.testing.assert_allclose(b.skin_normals, a.skin_normals, atol=1e-12)
    for v in ("radial", "brachial"):
        np.testing.assert_allclose(b.vessels[v], a.vessels[v], rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(b.trajectory, a.trajectory, rtol=1e-8, atol=1e-12)
    assert list(b.trajectory_vessel) == list(a.trajectory_vessel)
    assert list(b.trajectory_vessel[:3]) == ["radial"] * 3
    assert b.trajectory_vessel[-1] == "brachial"
    lm = b.landmarks
    r, br = b.vessels["radial"], b.vessels["brachial"]
    # Radial wrist -> elbow, brachial elbow -> shoulder.
    assert np.linalg.norm(r[0, :3] - lm["wrist"]) < np.linalg.norm(r[-1, :3] - lm["wrist"])
    assert np.linalg.norm(br[0, :3] - lm["elbow"]) < np.linalg.norm(br[-1, :3] - lm["elbow"])
    for name in ("labels.nii.gz", "labels.json", "landmarks.json", "skin.ply", "trajectory.csv",
                 "vessels/radial.csv", "vessels/brachial.csv", "atlas.json"):
        assert (out / name).is_file(), name
    assert (out / "trajectory.csv").read_text().splitlines()[0] == "x,y,z,nx,ny,nz"
    assert (out / "vessels" / "radial.csv").read_text().splitlines()[0] == "x,y,z,radius"


def test_nearest_skin_points_refuses_bad_clouds():
    with pytest.raises(DrakeUsError, match="empty"):
        NearestSkinPoints(np.zeros((3, 3)), np.zeros((0, 3)), np.zeros((0, 3)))
    with pytest.raises(DrakeUsError, match="non-finite"):
        NearestSkinPoints(np.zeros((3, 3)), np.full((4, 3), np.nan), np.zeros((4, 3)))
