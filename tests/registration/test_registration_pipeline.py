import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drake_us.errors import DrakeUsError
from drake_us.registration.clouds import DistanceToPolyline
from drake_us.registration.config import RegistrationConfig
from drake_us.registration.probe_poses import PosesToRigidTransforms, ProbePoses
from drake_us.registration import register
from drake_us.registration.register import ArmCloud, PrepareSourceAndPath, RegisterArm
from synthetic_arm import MakeSyntheticCase


@pytest.fixture(scope="module")
def case():
    return MakeSyntheticCase(140.0, seed=3)


@pytest.fixture(scope="module")
def result(case):
    source, path, target, _ = case
    return RegisterArm(source, target, path)


def test_synthetic_bent_arm_path_lands_on_the_true_path(case, result):
    _, path, _, truth = case
    assert result.converged, result.message
    e = DistanceToPolyline(result.path_T, truth)
    assert result.path_T.shape == path.shape
    assert e.mean() < 2.5e-3 and e.max() < 8e-3


def test_probe_poses_follow_inward_normal_across_the_path(result):
    P = result.poses_T
    assert P.shape == (len(result.path_T), 7)
    assert np.allclose(np.linalg.norm(P[:, 3:], axis=1), 1.0)
    R = Rotation.from_quat(np.concatenate([P[:, 4:], P[:, 3:4]], axis=1)).as_matrix()
    z, x = R[:, :, 2], R[:, :, 0]
    # Beam (+z) into the arm: against the outward normal, and pointing down on the top side.
    assert np.all(np.einsum("ij,ij->i", z, result.normals_T) < -0.9)
    assert np.mean(z[:, 2] < 0) > 0.95
    # Array (+x) across the scan direction.
    t = np.gradient(result.path_T, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    assert np.median(np.abs(np.einsum("ij,ij->i", x, t))) < 0.1
    # Smooth orientations: neighbouring poses (about 5 mm apart on a wavy path) differ by little,
    # even at the synthetic arm's sharp elbow.
    dq = np.abs(np.einsum("ij,ij->i", P[1:, 3:], P[:-1, 3:]))
    step_deg = np.degrees(2 * np.arccos(np.clip(dq, -1, 1)))
    assert np.median(step_deg) < 2.0 and step_deg.max() < 10.0
    Xs = PosesToRigidTransforms(P)
    assert len(Xs) == len(P)
    assert np.allclose(Xs[3].translation(), P[3, :3])


def test_roll_comes_from_the_surface_in_any_camera_frame(case, result):
    """The target expressed in a rotated, shifted frame (a camera's) gives the same path there."""
    source, path, target, truth = case
    R = Rotation.from_euler("xyz", [150, -20, 70], degrees=True).as_matrix()
    p = np.array([0.1, -0.4, 0.9])
    moved = ArmCloud(target.points @ R.T + p, {k: R @ v + p for k, v in target.joints.items()})
    r = RegisterArm(source, moved, path)
    assert r.converged, r.message
    back = (r.path_T - p) @ R
    assert DistanceToPolyline(back, truth).mean() < 2.5e-3


def test_probe_poses_refuse_a_single_point():
    with pytest.raises(DrakeUsError):
        ProbePoses(np.zeros((1, 3)), np.array([[0, 0, 1.0]]), 0.01)


@pytest.mark.parametrize("what", ["empty", "nan", "few", "missing_joint", "far_joint", "path",
                                  "path_off_surface"])
def test_bad_input_is_one_clear_error(case, what):
    source, path, target, _ = case
    pts, joints = target.points.copy(), dict(target.joints)
    if what == "empty":
        pts = np.zeros((0, 3))
    elif what == "nan":
        pts[:] = np.nan
    elif what == "few":
        pts = pts[:99]
    elif what == "missing_joint":
        del joints["elbow"]
    elif what == "far_joint":
        joints["wrist"] = joints["wrist"] + [0.0, 0.0, 1.0]
    elif what == "path":
        path = path[:, :2]
    elif what == "path_off_surface":
        path = path + [0.0, 0.0, 0.05]
    with pytest.raises(DrakeUsError) as err:
        RegisterArm(source, ArmCloud(pts, joints), path)
    assert "\n" not in str(err.value)
    if what == "path_off_surface":
        assert "source surface" in str(err.value)


def test_config_round_trips_through_yaml(tmp_path):
    from drake_us.registration.config import LoadRegistrationConfig

    f = tmp_path / "c.yaml"
    f.write_text("nonrigid:\n  node_radius_factor: 12.0\nalignment:\n  icp_iterations: 3\n")
    c = LoadRegistrationConfig(f)
    assert c.nonrigid.node_radius_factor == 12.0 and c.alignment.icp_iterations == 3
    assert c.nonrigid.lbfgs_memory == RegistrationConfig().nonrigid.lbfgs_memory
    f.write_text("nonrigid:\n  no_such_key: 1\n")
    with pytest.raises(DrakeUsError, match="invalid"):
        LoadRegistrationConfig(f)


def test_a_prepared_source_gives_the_same_result_and_follows_its_content(case, result):
    """The memo of the source's half (register.PrepareSourceAndPath) changes no figure, and a
    source whose content changed is prepared anew, not served from the memo."""
    source, path, target, _ = case
    register._PREPARED.clear()
    cold = RegisterArm(source, target, path)
    warm = RegisterArm(source, target, path)
    assert np.array_equal(cold.poses_T, warm.poses_T)
    assert np.array_equal(cold.poses_T, result.poses_T)
    first = PrepareSourceAndPath(source, path, RegistrationConfig())
    assert PrepareSourceAndPath(source, path, RegistrationConfig()) is first
    shifted = ArmCloud(source.points + [0.0, 0.0, 0.002], source.joints, source.normals)
    other = PrepareSourceAndPath(shifted, path, RegistrationConfig())
    assert other is not first and not np.array_equal(other.p, first.p)
    coarse = RegistrationConfig()
    coarse.nonrigid.node_radius_factor *= 2
    assert (len(PrepareSourceAndPath(source, path, coarse).graph.nodes)
            < len(first.graph.nodes))
    # What the memo hands out cannot be changed by a caller by accident, and the caller's own
    # arrays stay writeable.
    with pytest.raises(ValueError):
        first.p[0, 0] = 1.0
    own_path = np.array(path, float)
    PrepareSourceAndPath(source, own_path, RegistrationConfig())
    own_path[0, 0] += 0.0
