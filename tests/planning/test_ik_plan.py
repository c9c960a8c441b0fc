"""IK along a probe path over the placeholder arm, and refusals before any motion."""

import numpy as np
import pytest
from pydrake.math import RigidTransform

from drake_us.errors import DrakeUsError
from drake_us.planning.ik import PathIk
from drake_us.planning.path import (
    DensifyPath, PlaceholderArmTopPath, PosesFromArray, PosesToArray)
from drake_us.planning.scan_plan import PlanScan, ScanConfig
from drake_us.scenario import LoadScenario


@pytest.fixture(scope="module")
def scenario():
    from tests.conftest import SCENARIO_FILE
    return LoadScenario(filename=SCENARIO_FILE, scenario_name="SimScan")


@pytest.fixture(scope="module")
def ik(scenario):
    return PathIk(scenario)


def _ArmPath(scenario, **kwargs):
    return PlaceholderArmTopPath(scenario.patient.X_WA.GetDeterministicValue(), **kwargs)


def test_path_ik_reaches_every_pose_continuously_within_margins(scenario, ik):
    poses = _ArmPath(scenario)
    q = ik.SolvePath(poses)
    assert q.shape == (len(poses), 7)
    for X, Xq in zip(poses, ik.TipPoses(q)):
        assert np.linalg.norm(X.translation() - Xq.translation()) < 5e-4
        R = X.rotation().inverse().multiply(Xq.rotation())
        assert R.ToAngleAxis().angle() < 5e-3
    assert np.max(np.abs(np.diff(q, axis=0))) < ik.config.max_joint_step_rad
    assert np.all(q >= ik.lower - 1e-6) and np.all(q <= ik.upper + 1e-6)


def test_path_ik_keeps_arm_links_off_table_and_patient(scenario, ik):
    poses = _ArmPath(scenario)
    q = ik.SolvePath(poses)
    plant = ik._plant
    for qi in q[::6]:
        plant.SetPositions(ik._plant_context, ik._iiwa, qi)
        query = plant.get_geometry_query_input_port().Eval(ik._plant_context)
        pairs = query.ComputeSignedDistancePairwiseClosestPoints(0.05)
        assert all(p.distance > ik.config.min_clearance_m - 1e-3 for p in pairs)


def test_unreachable_pose_is_refused(scenario, ik):
    far = RigidTransform(_ArmPath(scenario)[0].rotation(), [2.0, 0.0, 0.1])
    with pytest.raises(DrakeUsError, match="unreachable"):
        ik.SolvePath([_ArmPath(scenario)[0], far])


class _BranchJumpingIk(PathIk):
    """The solver as seen on V3 at 160 deg: asked for a pose more than 4 mm (here) from where the
    seed puts the tip, it lands on another branch (wrist joint turned by 1.5 rad), although a
    solution next to the seed exists."""

    def Solve(self, X_WP, q_seed, **kwargs):
        q = super().Solve(X_WP, q_seed, **kwargs)
        if q is not None and kwargs.get("home_weight") == 0.0:
            p_seed = self.TipPositions(np.asarray(q_seed)[None])[0]
            if np.linalg.norm(X_WP.translation() - p_seed) > 0.004:
                q = q.copy()
                q[4] += 1.5
        return q


def test_path_ik_walks_past_a_branch_jump_in_smaller_steps(scenario):
    poses = _ArmPath(scenario, spacing_m=0.01)
    ik = _BranchJumpingIk(scenario)
    q = ik.SolvePath(poses)
    assert np.max(np.abs(np.diff(q, axis=0))) < ik.config.max_joint_step_rad
    # where no subdivision helps the jump is still refused, not hidden
    with pytest.raises(DrakeUsError, match="would jump"):
        _NeverBridges(scenario).SolvePath(poses)


class _NeverBridges(_BranchJumpingIk):
    """Bridges in one step only: the jump comes back."""

    def _Bridge(self, *args, **kwargs):
        return super()._Bridge(*args, substeps=(1,))


def test_pose_array_roundtrip_and_nan_refused(scenario):
    poses = _ArmPath(scenario)
    array = PosesToArray(poses)
    back = PosesFromArray(array)
    assert np.allclose(PosesToArray(back), array)
    array[2, 1] = np.nan
    with pytest.raises(DrakeUsError, match="NaN"):
        PosesFromArray(array)


def test_densify_limits_step(scenario):
    poses = _ArmPath(scenario, spacing_m=0.05)
    dense = DensifyPath(poses, 0.004)
    p = np.array([X.translation() for X in dense])
    assert np.max(np.linalg.norm(np.diff(p, axis=0), axis=1)) <= 0.004 + 1e-9


def test_plan_refuses_target_force_above_limit_and_nan_path(scenario, ik):
    poses = _ArmPath(scenario)
    with pytest.raises(DrakeUsError, match="below the safety force limit"):
        PlanScan(scenario, poses, ScanConfig(target_force_N=20.0), force_limit_N=15.0, ik=ik)
    bad = list(poses)
    bad[3] = RigidTransform(bad[3].rotation(), [np.nan, 0.0, 0.1])
    with pytest.raises(DrakeUsError, match="NaN"):
        PlanScan(scenario, bad, ScanConfig(), force_limit_N=15.0, ik=ik)


def test_plan_phases_are_consistent(scenario, ik):
    plan = PlanScan(scenario, _ArmPath(scenario), ScanConfig(), force_limit_N=15.0, ik=ik)
    # The approach ends where the descend starts; the scan starts at the first path pose.
    X_end = plan.approach.poses.GetPose(plan.approach.duration)
    assert np.allclose(X_end.translation(), plan.X_WP_hover.translation(), atol=5e-4)
    X0 = plan.scan.poses.GetPose(0.0)
    assert np.allclose(X0.translation(), _ArmPath(scenario)[0].translation(), atol=5e-4)
    length = 0.18
    assert plan.scan.duration >= length / plan.config.timing.scan_speed_m_s
    assert plan.toppra_s < 1.0


def test_free_space_moves_keep_arm_and_probe_clear(scenario, ik):
    poses = _ArmPath(scenario)
    plan = PlanScan(scenario, poses, ScanConfig(), force_limit_N=15.0, ik=ik)
    # Home -> above the first pose: nothing within 5 mm, probe included. (Planning checked it.)
    assert ik.MoveClearance(np.linspace(plan.q_home, plan.q_hover, 20))[0] == pytest.approx(
        ik.config.move_clearance_m)
    # A move that ends with the lens 2 cm into the arm is seen, between the checked samples too.
    X0 = poses[0]
    X_in = RigidTransform(X0.rotation(), X0.translation() + 0.02 * X0.rotation().matrix()[:, 2])
    q_in = ik.Solve(X_in, plan.q_hover, with_collision=False)
    clearance, q_worst = ik.MoveClearance(np.array([plan.q_hover, q_in]))
    assert clearance < -0.01
    assert np.allclose(q_worst, q_in)


def test_plan_refuses_a_free_space_move_through_the_patient(scenario, ik):
    # An "approach" pose 2 cm inside the arm: the IK alone (which lets the probe touch) accepts
    # it, the move check does not.
    with pytest.raises(DrakeUsError, match="approach .* move would bring the arm or probe"):
        PlanScan(scenario, _ArmPath(scenario), ScanConfig(hover_distance_m=-0.02),
                 force_limit_N=15.0, ik=ik)
