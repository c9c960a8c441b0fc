import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drake_us.errors import DrakeUsError
from drake_us.registration.handeye import FitRigidTransform


def _Points(rng, n=6):
    """Checkerboard corners touched with the probe, in the camera frame C, metres: n alternate
    between a 0.5 m x 0.4 m board on the table and one 0.25 m higher, about 0.7 m from the camera."""
    lo = np.array([[x, y, 0.0] for x in (-0.25, 0.25) for y in (-0.2, 0.2)])
    hi = np.array([[x, y, -0.25] for x in (-0.2, 0.2) for y in (0.15, -0.15)])
    pts = np.stack([lo, hi], axis=1).reshape(-1, 3)[:n]
    return pts + np.array([0.0, 0.0, 0.7])


@pytest.mark.parametrize("seed", range(10))
def test_recovers_known_transform_from_six_noisy_points(seed):
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=seed).as_matrix()
    p = rng.uniform(-1, 1, 3)
    p_C = _Points(rng, 6)
    assert len(p_C) == 6
    p_B = p_C @ R.T + p + rng.normal(0, 0.5e-3, p_C.shape)
    fit = FitRigidTransform(p_B, p_C)
    ang = np.degrees(np.linalg.norm(Rotation.from_matrix(fit.R_BC @ R.T).as_rotvec()))
    assert ang < 0.2
    # Position error of the fitted map at the calibration points' centroid (the workspace the
    # probe scans); the camera origin itself, 0.7 m away, is less well fixed (lever arm).
    c = p_C.mean(axis=0)
    assert np.linalg.norm(fit.R_BC @ c + fit.p_BC - (R @ c + p)) < 1e-3
    assert 0.0 < fit.residual_m < 2e-3
    assert fit.num_points == 6
    X = fit.RigidTransform()
    assert np.allclose(X.rotation().matrix(), fit.R_BC)


def test_exact_points_give_zero_residual():
    rng = np.random.default_rng(1)
    R = Rotation.random(random_state=3).as_matrix()
    p_C = _Points(rng, 8)
    fit = FitRigidTransform(p_C @ R.T + [1, 2, 3], p_C)
    assert fit.residual_m < 1e-12
    assert np.allclose(fit.R_BC, R)


def test_refuses_degenerate_input():
    rng = np.random.default_rng(0)
    p = _Points(rng, 6)
    with pytest.raises(DrakeUsError, match="at least 4"):
        FitRigidTransform(p[:3], p[:3])
    with pytest.raises(DrakeUsError, match="differ"):
        FitRigidTransform(p, p[:5])
    line = np.outer(np.linspace(0, 0.3, 6), [1.0, 0.5, 0.2])
    with pytest.raises(DrakeUsError, match="collinear"):
        FitRigidTransform(line, line)
    bad = p.copy()
    bad[2, 1] = np.nan
    with pytest.raises(DrakeUsError, match="non-finite"):
        FitRigidTransform(bad, p)
    with pytest.raises(DrakeUsError, match=r"\(N, 3\)"):
        FitRigidTransform(p[:, :2], p[:, :2])
