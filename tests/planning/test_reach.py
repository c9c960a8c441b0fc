"""A path out of the robot's reach: the refusal says how far to slide the arm, and sliding it
makes the path reachable."""

import numpy as np
import pytest
from pydrake.math import RigidTransform

from drake_us.planning.ik import PathIk, UnreachablePoseError
from drake_us.planning.path import PlaceholderArmTopPath, PosesToArray
from drake_us.planning.reach import ShiftedScenario, SuggestPatientShift
from drake_us.scenario import LoadScenario


@pytest.fixture(scope="module")
def scenario():
    from tests.conftest import SCENARIO_FILE
    return LoadScenario(filename=SCENARIO_FILE, scenario_name="SimScan")


def _NearTheBase(scenario, toward_m=0.25):
    # The placeholder arm's path, moved toward the robot: as a forearm bent below 100 deg lies.
    poses = PlaceholderArmTopPath(scenario.patient.X_WA.GetDeterministicValue(), spacing_m=0.01)
    return [RigidTransform(X.rotation(), X.translation() - [toward_m, 0.0, 0.0]) for X in poses]


def test_the_suggested_shift_brings_a_path_near_the_base_within_reach(scenario):
    ik = PathIk(scenario)
    poses = _NearTheBase(scenario)
    with pytest.raises(UnreachablePoseError) as refused:
        ik.SolvePath(poses)
    suggestion = SuggestPatientShift(ik, poses, scenario=scenario, failing_p_W=refused.value.p_W)
    assert suggestion is not None
    shift = suggestion.shift_W
    # Away from the robot (the path lies along the base's +x side), horizontal, not overdone.
    assert shift[0] > 0.05 and shift[2] == 0.0 and suggestion.distance_m <= 0.3
    assert "cm away from the robot" in suggestion.Text()
    # Following it: the arm (and so its registered path) slid by the shift plans in full.
    moved = [RigidTransform(X.rotation(), X.translation() + shift) for X in poses]
    q = PathIk(ShiftedScenario(scenario, shift)).SolvePath(moved)
    assert q.shape == (len(poses), 7)


def test_no_shift_is_suggested_where_sliding_away_cannot_help(scenario):
    ik = PathIk(scenario)
    far = [RigidTransform(X.rotation(), X.translation() + [0.8, 0.0, 0.0])
           for X in PlaceholderArmTopPath(scenario.patient.X_WA.GetDeterministicValue(), spacing_m=0.02)]
    assert SuggestPatientShift(ik, far, samples=4, max_shift_m=0.1) is None


def test_the_planner_refusal_names_the_shift(scenario):
    from pydrake.systems.analysis import Simulator

    from drake_us.planning.planner_system import PlanStatus, ScanPlanner
    from drake_us.planning.scan_plan import ScanConfig

    planner = ScanPlanner(scenario, ScanConfig(), force_limit_N=15.0)
    context = planner.CreateDefaultContext()
    planner.GetInputPort("probe_path_array").FixValue(context, PosesToArray(_NearTheBase(scenario)))
    planner.GetInputPort("converged").FixValue(context, [1.0])
    Simulator(planner, context).AdvanceTo(0.02)
    held = planner.Held(context)
    assert held.status == PlanStatus.FAILED and held.plan is None
    assert "unreachable" in held.message and "cm away from the robot" in held.message
    assert held.suggested_shift_W is not None and held.suggested_shift_W[0] > 0.05
