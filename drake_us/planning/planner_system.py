"""ScanPlanner: the Drake shell around PlanScan, between the registration and the trajectory source."""

from __future__ import annotations

import dataclasses as dc
import logging

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from drake_us.errors import DrakeUsError
from drake_us.planning.ik import UnreachablePoseError
from drake_us.planning.path import LimitBeamTilt, PosesFromArray
from drake_us.planning.reach import SuggestPatientShift
from drake_us.planning.scan_plan import PlanScan, ScanConfig, ScanPlan

_log = logging.getLogger(__name__)


class PlanStatus:
    """Values of the planner's ``status`` port."""

    WAITING = 0.0   # no converged registration yet
    PLANNED = 1.0
    FAILED = -1.0   # the reason is in the planner's state (``Held(context).message``)


@dc.dataclass
class PlannerState:
    """The planner's abstract state: the plan (or why there is none)."""

    status: float = PlanStatus.WAITING
    plan: ScanPlan | None = None
    message: str = "waiting for a registered path"
    planned_at_s: float = float("nan")
    # How many registered poses were turned back toward the vertical (LimitBeamTilt).
    turned_poses: int = 0
    # When the path was out of reach: the shift of the arm (m, base frame) that brings it
    # within reach (drake_us.planning.reach), else None.
    suggested_shift_W: np.ndarray | None = None

    def __deepcopy__(self, memo):
        # Never changed once made (the planner sets a new one): Drake copies abstract state at
        # every unrestricted update, and a plan's trajectories are megabytes.
        return self


def OffsetPoses(poses, *, lateral_m: float = 0.0, lift_m: float = 0.0) -> list:
    """Each pose X_BP moved ``lateral_m`` along its own x (across the artery) and ``lift_m``
    back along its beam (-z of P, away from the skin), m; the orientations are kept."""
    if not lateral_m and not lift_m:
        return list(poses)
    from pydrake.math import RigidTransform

    out = []
    for X in poses:
        R = X.rotation().matrix()
        out.append(RigidTransform(X.rotation(), X.translation() + lateral_m * R[:, 0] - lift_m * R[:, 2]))
    return out


class ScanPlanner(LeafSystem):
    """Plans the scan (IK, toppra) once the registration has a converged path.

    .. pydrake_system::

        name: ScanPlanner
        input_ports:
        - probe_path_array
        - converged
        output_ports:
        - plan
        - status

    ``probe_path_array``: abstract (K, 7) ``x, y, z, qw, qx, qy, qz`` of X_BP (the
    RegistrationSystem's port of that name); ``converged``: (1,). The first time the path is
    converged and non-empty, ``PlanScan`` runs in an unrestricted update (polled every
    ``poll_period_s``) and its result
    is held in abstract state: ``plan`` is the ScanPlan (None before, or when planning failed:
    unreachable poses, a path through the table, a force above the limit), ``status`` (1,) a
    PlanStatus value. Planning is tried once per registration result; a refusal keeps the robot
    where it is, with the reason in the state and the log. ``lift_m`` (a dry run) plans the path
    that far above the registered one, along each pose's beam.
    """

    def __init__(self, scenario, config: ScanConfig, *, force_limit_N: float, ik=None,
                 lateral_offset_m: float = 0.0, poll_period_s: float = 0.01,
                 max_beam_tilt_rad: float | None = None, lift_m: float = 0.0):
        super().__init__()
        # A registration error to inject (tests of the centering): every pose moved this far
        # along its own x axis (across the artery, in the image plane), m.
        self._lateral_offset_m = float(lateral_offset_m)
        # A dry run: every pose moved this far back along its beam (-z, away from the skin), m.
        self._lift_m = float(lift_m)
        # Beams leaning further from straight down are turned back within their image plane
        # (planning.path.LimitBeamTilt) before planning; None: as registered.
        self._max_tilt = max_beam_tilt_rad
        self._scenario = scenario
        self._config = config
        self._force_limit_N = float(force_limit_N)
        self._ik = ik
        self._path_port = self.DeclareAbstractInputPort("probe_path_array",
                                                        AbstractValue.Make(np.zeros((0, 7))))
        self._converged_port = self.DeclareVectorInputPort("converged", 1)
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(PlannerState()))
        # Polled: a per-step event would cost every 1 kHz control step a Python call.
        self.DeclarePeriodicUnrestrictedUpdateEvent(poll_period_s, 0.0, self._MaybePlan)
        ticket = {self.abstract_state_ticket(self._state_index)}
        self.DeclareAbstractOutputPort("plan", lambda: AbstractValue.Make(None), self._CalcPlan,
                                       prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort("status", 1, self._CalcStatus, prerequisites_of_calc=ticket)

    def Held(self, context) -> PlannerState:
        """The planner's state in its own ``context``."""
        return context.get_abstract_state(self._state_index).get_value()

    def _MaybePlan(self, context, state):
        held = self.Held(context)
        if held.status != PlanStatus.WAITING or self._converged_port.Eval(context)[0] < 0.5:
            return EventStatus.DidNothing()
        path = np.asarray(self._path_port.Eval(context), float)
        if path.ndim != 2 or path.shape[0] < 2:
            return EventStatus.DidNothing()
        new = PlannerState(planned_at_s=context.get_time())
        poses = OffsetPoses(PosesFromArray(path), lateral_m=self._lateral_offset_m, lift_m=self._lift_m)
        aims_W = None
        if self._max_tilt is not None:
            aimed = poses
            poses, turned = LimitBeamTilt(aimed, self._max_tilt)
            if turned:
                aims_W = np.array([np.concatenate([X.translation(), X.rotation().matrix()[:, 2]])
                                   for X in aimed])
                _log.info("t=%.3f s: %d of %d probe poses turned back to %.0f deg from the vertical "
                          "within their image plane", context.get_time(), turned, len(poses),
                          np.degrees(self._max_tilt))
            new.turned_poses = turned
        try:
            new.plan = PlanScan(self._scenario, poses, self._config,
                                force_limit_N=self._force_limit_N, ik=self._Ik())
            new.plan.beam_aims_W = aims_W
            new.status, new.message = PlanStatus.PLANNED, ""
            _log.info("t=%.3f s: scan planned: %.1f s along %d poses", context.get_time(),
                      new.plan.scan.duration, len(path))
        except UnreachablePoseError as e:
            new.status, new.message = PlanStatus.FAILED, str(e)
            suggestion = SuggestPatientShift(self._Ik(), poses, scenario=self._scenario,
                                             failing_p_W=e.p_W,
                                             plans=lambda shift, ik: self._PlansShifted(poses, shift, ik))
            if suggestion is not None:
                new.suggested_shift_W = suggestion.shift_W
                new.message += f"; {suggestion.Text()}"
            else:
                new.message += "; no shift of the arm on the table up to 30 cm brings it within reach"
            _log.warning("t=%.3f s: planning refused the registered path: %s",
                         context.get_time(), new.message)
        except DrakeUsError as e:
            new.status, new.message = PlanStatus.FAILED, str(e)
            _log.warning("t=%.3f s: planning refused the registered path: %s",
                         context.get_time(), e)
        state.get_mutable_abstract_state(self._state_index).set_value(new)
        return EventStatus.Succeeded()

    def _PlansShifted(self, poses, shift_W, ik=None) -> bool:
        """Whether ``poses`` moved by ``shift_W`` (m, W) plan, every pose, in the scenario with
        the patient moved alike (the table's and the patient's clearances); ``ik``: that
        scenario's PathIk when one is built already."""
        from pydrake.math import RigidTransform

        from drake_us.planning.ik import PathIk
        from drake_us.planning.reach import ShiftedScenario

        scenario = ShiftedScenario(self._scenario, shift_W)
        moved = [RigidTransform(X.rotation(), X.translation() + np.asarray(shift_W)) for X in poses]
        try:
            PlanScan(scenario, moved, self._config, force_limit_N=self._force_limit_N,
                     ik=ik or PathIk(scenario, self._config.ik))
        except DrakeUsError:
            return False
        return True

    def _Ik(self):
        # Built on first use (it parses the station's models), then shared by the plan and
        # an out-of-reach refusal's search.
        if self._ik is None:
            from drake_us.planning.ik import PathIk

            self._ik = PathIk(self._scenario, self._config.ik)
        return self._ik

    def _CalcPlan(self, context, output):
        output.set_value(self.Held(context).plan)

    def _CalcStatus(self, context, output):
        output.SetAtIndex(0, self.Held(context).status)
