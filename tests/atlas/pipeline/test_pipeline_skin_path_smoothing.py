"""The skin path's refinements: the surface's nearest point (SkinFeet) and the smoothing of a
path whose nearest skin points hop sideways (SmoothSkinPath), on a cylinder of known surface."""

import numpy as np
import pytest

from drake_us.atlas.pipeline.trajectory import NearestSkinPoints, SkinFeet, SmoothSkinPath
from drake_us.errors import DrakeUsError

R = 0.03  # cylinder radius along x, m


def _Cloud(spacing_m, *, bumps_m=0.0, seed=0):
    """Points and outward normals on the cylinder (radius R, axis x), about spacing_m apart;
    ``bumps_m``: radial noise, as a reconstructed skin has (the normals stay the cylinder's)."""
    rng = np.random.default_rng(seed)
    x = np.arange(-0.1, 0.1, spacing_m)
    a = np.arange(0.0, 2 * np.pi, spacing_m / R)
    X, A = np.meshgrid(x, a, indexing="ij")
    X = X + rng.uniform(-0.5, 0.5, X.shape) * spacing_m
    A = A + rng.uniform(-0.5, 0.5, A.shape) * spacing_m / R
    r = R + bumps_m * rng.standard_normal(X.shape)
    n = np.stack([np.zeros(X.size), np.cos(A).ravel(), np.sin(A).ravel()], axis=1)
    p = np.stack([X.ravel(), (r * np.cos(A)).ravel(), (r * np.sin(A)).ravel()], axis=1)
    return p, n


def _Centreline(depth_m):
    x = np.arange(-0.08, 0.08, 1e-3)
    return np.stack([x, np.zeros_like(x), np.full_like(x, R - depth_m)], axis=1)


def test_feet_lie_on_the_surface_above_the_vessel_closer_than_the_samples():
    p, n = _Cloud(1.5e-3)
    c = _Centreline(0.01)
    nearest = NearestSkinPoints(c, p, n)[0][:, :3]
    feet, normals = SkinFeet(c, p, n)
    # The exact answer: straight above each centreline point, on the cylinder.
    exact = c + np.array([0.0, 0.0, 0.01])
    err_nearest = np.linalg.norm(nearest - exact, axis=1)
    err_feet = np.linalg.norm(feet - exact, axis=1)
    # 1.5 mm samples: the nearest one is 0.7 mm off on average; its tangent plane's foot 0.17 mm
    # (the cylinder curves under a plane of the wrong sample).
    assert err_feet.mean() < 0.35 * err_nearest.mean(), (err_feet.mean(), err_nearest.mean())
    assert err_feet.max() < 0.5 * err_nearest.max()
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0)


def test_smoothing_removes_sideways_hops_and_stays_on_the_skin():
    # A bumpy skin under a deep vessel: the nearest skin points wander sideways.
    p, n = _Cloud(1.0e-3, bumps_m=0.1e-3, seed=1)
    c = _Centreline(0.01)
    raw = NearestSkinPoints(c, p, n)[0][:, :3]
    path, normals = SmoothSkinPath(raw, p, n, 5e-3)
    assert path.shape == raw.shape and normals.shape == raw.shape
    # Sideways (y) wander and hop between neighbours, against the exact top line y = 0.
    assert np.abs(raw[:, 1]).max() > 2e-3, "the fixture should hop sideways"
    inner = slice(10, -10)
    # (Raw: up to 2.3 mm aside, hops of 3.3 mm; smoothed: 0.7 mm, 0.2 mm.)
    assert np.abs(path[inner, 1]).max() < 0.5 * np.abs(raw[inner, 1]).max()
    hop = lambda q: np.abs(np.diff(q[:, 1])).max()
    assert hop(path) < 0.15 * hop(raw)
    # On the skin: the radius is the cylinder's to within its bumps.
    rho = np.hypot(path[:, 1], path[:, 2])
    assert np.abs(rho - R).max() < 1e-3
    assert np.all(normals[:, 2] > 0.95)  # pointing up, out of the arm
    # Along the vessel the points keep their order, each beside its centreline point.
    assert np.all(np.diff(path[:, 0]) > 0)
    assert np.abs(path[inner, 0] - c[inner, 0]).max() < 0.5e-3


def test_smoothing_zero_keeps_the_path_and_refuses_a_pathless_one():
    p, n = _Cloud(1.5e-3)
    raw = NearestSkinPoints(_Centreline(0.01), p, n)[0][:, :3]
    same, _ = SmoothSkinPath(raw, p, n, 0.0)
    np.testing.assert_array_equal(same, raw)
    with pytest.raises(DrakeUsError, match="length"):
        SmoothSkinPath(np.zeros((5, 3)), p, n, 5e-3)
