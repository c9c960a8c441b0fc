"""Vessel centerlines: position against the analytic curve, and the radius acceptance of issue 3.

Acceptance (issue 3): the radius measured on the label volume (area-equivalent radius of lumen
cross-sections perpendicular to the centerline) agrees with the centerline's radius column within
0.05 mm on average, and with the analytic model radius within 0.08 mm. Since issue 13 the radius
column is the sub-voxel area-equivalent radius, held to 0.02 mm of the analytic tube here.
"""

import numpy as np
import pytest
from scipy.spatial import cKDTree
from synthetic_volumes import MakeArmVolume

from drake_us.atlas.pipeline import GridFromAffine
from drake_us.atlas.pipeline.centerline import ExtractCenterline, MeasureCrossSectionRadii
from drake_us.errors import DrakeUsError


def _Rotation(axis, deg):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    t = np.radians(deg)
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K


@pytest.mark.parametrize("radius_mm", [1.0, 1.18, 1.4, 2.0])
def test_centerline_and_radius_on_bent_tube(radius_mm):
    labels, affine, curve_W, _ = MakeArmVolume(split_x_mm=None, vessel_radius_mm=radius_mm)
    grid = GridFromAffine(affine)
    mask = labels == 8
    c = ExtractCenterline(mask, grid.h_mm, spacing_mm=1.0)
    p_W = grid.VToWorld_m(c[:, :3]) * 1e3
    dist, _ = cKDTree(curve_W).query(p_W)
    assert dist.mean() < 0.06 and dist.max() < 0.15, (dist.mean(), dist.max())
    # The tube spans 56 mm of x; the centerline covers it but for the end caps.
    assert len(c) > 48
    measured = MeasureCrossSectionRadii(mask, grid.h_mm, c)
    assert not np.any(np.isnan(measured))
    assert np.mean(np.abs(c[:, 3] - measured)) < 0.05
    assert np.mean(np.abs(c[:, 3] - radius_mm)) < 0.02, np.mean(np.abs(c[:, 3] - radius_mm))
    # The cross-section measurement itself is unbiased on the analytic tube.
    assert abs(np.mean(measured) - radius_mm) < 0.03


def test_elliptic_lumen_radius_is_the_area_equivalent_one():
    """An elliptic lumen's radius is its area-equivalent sqrt(a b) (what an ultrasound
    reconstruction measures), not its inscribed minor half-axis."""
    h = 0.5
    n = 50
    i, j, k = np.meshgrid(np.arange(80), np.arange(n), np.arange(n), indexing="ij")
    a, b = 2.0, 1.3  # half-axes, mm
    mask = ((j - 24.3) * h / a) ** 2 + ((k - 25.2) * h / b) ** 2 <= 1.0
    mask &= (i >= 5) & (i < 75)
    c = ExtractCenterline(mask, h, spacing_mm=1.0)
    assert np.mean(np.abs(c[:, 3] - np.sqrt(a * b))) < 0.03, c[:, 3].mean()
    np.testing.assert_allclose(c[:, 1], 24.3 * h, atol=0.05)
    np.testing.assert_allclose(c[:, 2], 25.2 * h, atol=0.05)


def test_oblique_affine_gives_the_same_world_centerline():
    R = _Rotation([0.3, -0.5, 0.8], 37.0)
    labels, affine, curve_W, info = MakeArmVolume(split_x_mm=None, R=R, length_mm=40.0)
    grid = GridFromAffine(affine)
    np.testing.assert_allclose(grid.R_WV, R, atol=1e-9)
    c = ExtractCenterline(labels == 8, grid.h_mm)
    dist, _ = cKDTree(curve_W).query(grid.VToWorld_m(c[:, :3]) * 1e3)
    assert dist.mean() < 0.06


def test_mirrored_affine_is_handled():
    R = np.diag([1.0, -1.0, 1.0])  # a radiological (left-handed) grid
    labels, affine, curve_W, _ = MakeArmVolume(split_x_mm=None, R=R, length_mm=30.0)
    grid = GridFromAffine(affine)
    c = ExtractCenterline(labels == 8, grid.h_mm)
    dist, _ = cKDTree(curve_W).query(grid.VToWorld_m(c[:, :3]) * 1e3)
    assert dist.mean() < 0.06


def test_largest_component_is_kept():
    labels, affine, curve_W, _ = MakeArmVolume(split_x_mm=None, length_mm=30.0)
    mask = labels == 8
    mask[2:6, 2:6, 2:6] = True  # a stray blob far from the vessel
    c = ExtractCenterline(mask, 0.5)
    grid = GridFromAffine(affine)
    dist, _ = cKDTree(curve_W).query(grid.VToWorld_m(c[:, :3]) * 1e3)
    assert dist.max() < 0.2


def test_empty_or_tiny_lumen_is_refused():
    with pytest.raises(DrakeUsError, match="no voxels"):
        ExtractCenterline(np.zeros((10, 10, 10), bool), 0.5)
    tiny = np.zeros((10, 10, 10), bool)
    tiny[5, 5, 5] = True
    with pytest.raises(DrakeUsError):
        ExtractCenterline(tiny, 0.5)
