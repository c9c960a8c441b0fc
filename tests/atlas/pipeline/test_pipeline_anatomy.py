"""The pipeline on our anatomy model's label volume, against the model's analytic geometry.

Issue 3 acceptance on V1: radius column vs cross-section radius measured on the label volume
(<= 0.05 mm on average) and vs the analytic radius (<= 0.08 mm); every trajectory point within
0.5 mm of the skin; the centerline against the analytic ``VesselCenterline``.
"""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from drake_us.atlas.anatomy import LABELS, ArmModel
from drake_us.atlas.pipeline import (
    BuildAtlasFromLabels,
    ExtractCenterline,
    GridFromAffine,
    LoadAtlas,
    MeasureCrossSectionRadii,
)


@pytest.fixture(scope="module")
def v1():
    model = ArmModel("V1", 180.0)
    labels, affine = model.Rasterize(voxel_size_m=0.5e-3)
    return model, labels, affine


def _Compare(model, labels, grid, label_name, c_W):
    """(position error (M,) m, |r - analytic| (M,) m, |r - measured| (M,) m)."""
    ref = model.VesselCenterline(label_name, spacing_m=0.05e-3)
    dist, idx = cKDTree(ref[:, :3]).query(c_W[:, :3])
    measured = MeasureCrossSectionRadii(labels == LABELS[label_name], grid.h_mm,
                                        np.column_stack([grid.WorldToV_mm(c_W[:, :3]),
                                                         c_W[:, 3] * 1e3])) * 1e-3
    assert not np.any(np.isnan(measured))
    return dist, np.abs(c_W[:, 3] - ref[idx, 3]), np.abs(c_W[:, 3] - measured)


@pytest.mark.parametrize("label_name", ["radial_artery", "brachial_artery"])
def test_centerline_matches_the_analytic_one(v1, label_name):
    model, labels, affine = v1
    grid = GridFromAffine(affine)
    c = ExtractCenterline(labels == LABELS[label_name], grid.h_mm, spacing_mm=2.0)
    c_W = np.column_stack([grid.VToWorld_m(c[:, :3]), c[:, 3] * 1e-3])
    dist, dr_model, dr_measured = _Compare(model, labels, grid, label_name, c_W)
    assert dist.mean() < 0.06e-3 and dist.max() < 0.2e-3, (dist.mean(), dist.max())
    assert dr_model.mean() < 0.08e-3
    assert dr_measured.mean() < 0.05e-3
    # It spans the analytic vessel but for a few millimetres at the label's cut ends.
    ref = model.VesselCenterline(label_name)
    length = np.sum(np.linalg.norm(np.diff(ref[:, :3], axis=0), axis=1))
    assert len(c) * 2.0e-3 > length - 10e-3


@pytest.mark.slow
def test_full_v1_atlas_acceptance(v1, tmp_path):
    import open3d as o3d

    model, labels, affine = v1
    BuildAtlasFromLabels(labels, affine, LABELS, model.landmarks_A, tmp_path)
    atlas = LoadAtlas(tmp_path)
    grid = GridFromAffine(affine)
    for vessel in ("radial", "brachial"):
        dist, dr_model, dr_measured = _Compare(model, labels, grid, f"{vessel}_artery",
                                               atlas.vessels[vessel])
        assert dist.mean() < 0.06e-3
        assert dr_model.mean() < 0.08e-3
        assert dr_measured.mean() < 0.05e-3
    V, T = model.SkinMesh(step_m=0.5e-3, num_theta=512)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(V.astype(np.float32)),
                        o3d.core.Tensor(T.astype(np.uint32)))
    d = scene.compute_distance(o3d.core.Tensor(atlas.trajectory[:, :3].astype(np.float32)))
    assert d.numpy().max() < 0.5e-3
    # Skin cloud on the analytic skin, normals outward.
    ds = scene.compute_distance(o3d.core.Tensor(atlas.skin_points.astype(np.float32))).numpy()
    assert np.percentile(ds, 99) < 0.3e-3
    p_AS, n_AS = model.SampleSkin(2e-3)
    _, idx = cKDTree(atlas.skin_points).query(p_AS)
    assert np.mean(np.sum(n_AS * atlas.skin_normals[idx], axis=1) > np.cos(np.radians(10))) > 0.99
