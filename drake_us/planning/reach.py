"""What to change when a registered path lies out of the robot's reach.

The iiwa cannot press straight down close to its own base: with the elbow bent well below
120 deg the forearm lies across the table toward the robot (V1 at 100 deg: the wrist end 0.34 m
from the base, 4 cm above the table), where no joint configuration reaches, whatever the elbow's
swivel, the 180 deg turn of the probe about its beam (the same image plane) or the collision
margins (checked: ``tests/planning/test_reach.py``). What a person can change is where the arm
lies. ``SuggestPatientShift`` finds the smallest shift of the arm on the table, away from the
robot base, that brings every pose of the path within reach, so that the refusal can say so.
"""

import dataclasses

import numpy as np
from pydrake.math import RigidTransform


@dataclasses.dataclass
class ShiftSuggestion:
    """Move the patient's arm by ``shift_W`` (m, world frame, horizontal) and plan again."""

    shift_W: np.ndarray

    @property
    def distance_m(self) -> float:
        return float(np.linalg.norm(self.shift_W))

    def Text(self) -> str:
        d = self.shift_W
        return (f"slide the arm {100 * self.distance_m:.0f} cm away from the robot (by "
                f"[{d[0]:+.2f}, {d[1]:+.2f}, 0] m in the robot base frame) and scan again")


def _Reachable(ik, poses, *, with_collision: bool) -> bool:
    q = ik.home
    for X in poses:
        q_new = ik.Solve(X, q, with_collision=with_collision, home_weight=0.0)
        if q_new is None:
            q_new = ik.Solve(X, ik.home, with_collision=with_collision)
        if q_new is None:
            return False
        q = q_new
    return True


def ShiftedScenario(scenario, shift_W):
    """A copy of ``scenario`` with the patient's arm moved by ``shift_W`` (m, world frame)."""
    import copy

    from pydrake.common.schema import Transform

    moved = copy.deepcopy(scenario)
    X_WA = scenario.patient.X_WA.GetDeterministicValue()
    moved.patient.X_WA = Transform(RigidTransform(X_WA.rotation(), X_WA.translation() + np.asarray(shift_W)))
    return moved


def SuggestPatientShift(ik, poses, *, scenario=None, failing_p_W=None,
                        step_m: float = 0.02, max_shift_m: float = 0.30,
                        samples: int = 24, plans=None,
                        margin_steps: int = 1) -> ShiftSuggestion | None:
    """The smallest horizontal shift (a multiple of ``step_m`` up to ``max_shift_m``) of the
    patient's arm, away from the robot base along the horizontal direction from the base to
    the pose that failed (the one nearest ``failing_p_W``, m; default the pose nearest the
    base), after which ``samples`` poses spread along the moved path, the failing one among
    them, are all reachable. ``poses``: list of X_WP (the robot base = W); ``ik``: the planner's
    PathIk. Each shift is tried on the robot's kinematics first; with ``scenario`` (the
    planner's) the first that passes is checked again with the robot's clearances from the
    table and from the patient moved by the same shift (a PathIk of ``ShiftedScenario``), and
    the search goes on if it fails.

    ``plans`` (optional, ``plans(shift_W, shifted_ik) -> bool``, ``shifted_ik`` the PathIk of
    the moved scenario built for the clearance check, None without ``scenario``): the last word
    on a shift that passed,
    whether the whole moved path plans, every pose with the planner's joint margins (the samples
    let 2 cm through for V1 at 100 deg, where the moved path still failed at an unsampled pose).
    With it the suggestion is ``margin_steps`` steps more than the least shift that plans: the
    arm is seen and registered again where it was moved, and the new path's poses at the edge
    of the reach differ from the moved old ones by their noise (V1 at 100 deg: the least is
    6 cm, the re-registered path at 6 cm fails at the pose next to the edge, at 8 cm it plans).
    None when no shift up to ``max_shift_m`` does."""
    from drake_us.planning.ik import PathIk

    p = np.array([X.translation() for X in poses])
    if failing_p_W is None:
        failing_index = int(np.argmin(np.hypot(p[:, 0], p[:, 1])))
    else:
        failing_index = int(np.argmin(np.linalg.norm(p - np.asarray(failing_p_W, float), axis=1)))
    away = np.array([p[failing_index, 0], p[failing_index, 1], 0.0])
    if np.linalg.norm(away) < 1e-6:
        return None
    away /= np.linalg.norm(away)
    picks = sorted(set(np.linspace(0, len(poses) - 1, samples).round().astype(int)) | {failing_index})
    # The hard end first: most shifts fail there, so they fail fast.
    picks.sort(key=lambda i: abs(i - failing_index))
    for k in range(1, int(round(max_shift_m / step_m)) + 1):
        shift = k * step_m * away
        moved = [RigidTransform(poses[i].rotation(), poses[i].translation() + shift) for i in picks]
        if not _Reachable(ik, moved, with_collision=False):
            continue
        shifted_ik = None
        if scenario is not None:
            shifted_ik = PathIk(ShiftedScenario(scenario, shift), ik.config)
            if not _Reachable(shifted_ik, moved, with_collision=True):
                continue
        if plans is None:
            return ShiftSuggestion(shift_W=shift)
        if plans(shift, shifted_ik):
            return ShiftSuggestion(shift_W=(k + max(0, int(margin_steps))) * step_m * away)
    return None
