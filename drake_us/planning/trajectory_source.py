"""Plays a ScanPlan back as the controller's command, phase by phase, with online corrections."""

from __future__ import annotations

import logging

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import EventStatus, LeafSystem

from drake_us.control.hybrid_impedance import ContactForceFromWrench
from drake_us.control.safety import MinJerk
from drake_us.planning import command as cmd
from drake_us.planning.blending import CorrectionBlender
from drake_us.planning.command import Phase
from drake_us.planning.scan_plan import ScanConfig, ScanPlan, Segment

_log = logging.getLogger(__name__)

# Discrete state layout.
_PHASE = 0
_T0 = 1            # start time of the current phase, s
_DEPTH = 2         # descend travel reached when the descend phase ended, m
_OFF_P = slice(3, 5)
_OFF_V = slice(5, 7)
_OFF_A = slice(7, 9)
_ABORTED = 9       # 1 if the descend found no contact (lift off and go home without scanning)
_CONTACT_T = 10    # time of first contact in the descend, s (-1: none yet)
_SETTLED_T = 11    # since when the force has been within the settling band, s
_FORCE_F = 12      # the pressing force low-passed by force_filter_s (descend phase), N
_STOPPED = 13      # 1 once a stop request ended the scan early (lift off along the beam, hold)
_STOP_TAU = 14     # scan time at which the stop came, s
_PAUSED = 15       # 1 while the scan is paused (held in place, pressing)
_SIZE = 16
# A command farther than this from every path pose is in the air (approach, home): its beam is
# taken as aimed (ScanTrajectorySource's ``aimed_beam``), m: twice the centring's largest
# correction (15 mm), so a corrected command in contact always finds its pose.
AIM_REACH_M = 0.03
# The translational part of the command's twist.
_V_WPD_LINEAR = slice(cmd.V_WPD.start + 3, cmd.V_WPD.stop)


class _Table:
    """A Segment sampled at the control period, laid out as command rows: one tick copies one
    row instead of evaluating the pose and joint trajectories."""

    def __init__(self, segment: Segment, period_s: float):
        n = int(np.floor(segment.duration / period_s)) + 1
        ts = np.minimum(np.arange(n + 1) * period_s, segment.duration)
        self.period = period_s
        self.duration = segment.duration
        # Rows of the command (force and phase fields left zero) and the sampled R_WPd.
        self.packed = np.zeros((n + 1, cmd.SIZE))
        self.R = np.empty((n + 1, 3, 3))
        for k, t in enumerate(ts):
            X = segment.poses.GetPose(t)
            self.R[k] = X.rotation().matrix()
            V = segment.poses.GetVelocity(t) if 0.0 < t < segment.duration else np.zeros(6)
            cmd.PackCommand(self.packed[k], X.translation(), self.R[k], V, segment.joints.q(t),
                            0.0, 0)
        self._last = n

    def Index(self, tau: float) -> int:
        """Nearest sample at or before tau (ticks fall on the grid), clamped to the ends."""
        k = int(tau / self.period + 1e-6)
        return 0 if k < 0 else (self._last if k > self._last else k)


def _ApplyLateralOffset(out: np.ndarray, R_WPd: np.ndarray, x: np.ndarray) -> None:
    """Shifts the command ``out`` by the lateral offset held in the source state ``x``: its
    position and velocity along the commanded probe's x and y axes (columns of ``R_WPd``)."""
    if x[_OFF_P.start] or x[_OFF_P.start + 1] or x[_OFF_V.start] or x[_OFF_V.start + 1]:
        R_xy = R_WPd[:, :2]
        out[cmd.P_WPD] += R_xy @ x[_OFF_P]
        out[_V_WPD_LINEAR] += R_xy @ x[_OFF_V]


class _PlanTables:
    """Everything the source plays from one plan: the segments sampled at the control period and
    the poses that join them. Built once per plan (about 0.1 s for a 40 s scan)."""

    def __init__(self, plan: ScanPlan, period_s: float):
        self.plan = plan
        self.tables = {name: _Table(getattr(plan, name), period_s)
                       for name in ("approach", "scan", "home", "home_from_hover")}
        # Hover and lift poses as the arm reaches them (FK of their IK solutions), so that the
        # straight descend/lift-off lines join the joint-space segments without a step.
        X_hover = plan.approach.poses.GetPose(plan.approach.duration)
        self.R_hover = X_hover.rotation().matrix()
        self.p_hover = X_hover.translation()
        X_lift = plan.home.poses.GetPose(0.0)
        self.R_lift = X_lift.rotation().matrix()
        self.p_lift = X_lift.translation()
        X_end = plan.scan.poses.GetPose(plan.scan.duration)
        self.p_scan_end = X_end.translation()
        self.lift_vector = self.p_lift - self.p_scan_end

    def __deepcopy__(self, memo):
        # Read-only once built; held in abstract state, which Drake copies at every unrestricted
        # update (the tables of a 40 s scan are about 10 MB).
        return self


class ScanTrajectorySource(LeafSystem):
    """Desired probe pose, twist, joint reference and force target over the phases of a scan.

    .. pydrake_system::

        name: ScanTrajectorySource
        input_ports:
        - probe_wrench
        - lateral_correction (optional)
        - plan (only without a plan at construction)
        - pause (optional)
        - stop (optional)
        output_ports:
        - command
        - phase
        - aimed_beam

    ``probe_wrench``: (6,) contact wrench on the probe in W (contact detection ends the descend).
    ``lateral_correction``: (2,) requested offset of the probe along its x and y axes during the
    scan, m (the centering system); blended in with ruckig so the command never jumps.
    ``plan``: abstract, a ``ScanPlan`` or None. Built without a plan, the source starts in
    ``wait`` holding ``X_WP_home`` / ``q_home`` and starts the approach once a plan arrives on
    this port (checked every ``plan_poll_s``): the scan diagram looks, registers and plans inside
    the simulation. A plan that never comes means the robot never moves.
    ``pause``: (1,) > 0.5 holds the scan where it is (still pressing; the path's clock stops)
    until it drops again, e.g. while the ultrasound frames stop coming. ``stop``: (1,) > 0.5
    during approach, descend or scan ends the scan early: the probe lifts off along the beam by
    the hover distance and holds there (``done``); it does not go home through the patient's
    space. In ``wait`` a stop keeps the robot where it is.
    ``dry_run``: the probe never presses (a plan made above the skin, see ScanPlanner's
    ``lift_m``): the descend goes the hover distance down to the plan's first pose and the scan
    follows the path there with no force target (the beam axis held in position); a force of
    ``contact_force_N`` during either (something touched) lifts off along the beam and holds, as
    a stop does.
    ``command``: see drake_us.planning.command; each tick's update computes the command of the
    next tick, so between ticks the port holds the command for the coming tick (it is a
    discrete-state group read out by Drake's C++ state output port: reading it at 1 kHz, for
    the controller and the log, costs no Python call). ``phase``: (1,) the Phase value.
    ``aimed_beam``: (3,) the beam direction the planner aimed the path pose nearest the command
    at, in the commanded probe frame (``ScanPlan.beam_aims_W``): +z where the pose is planned as
    aimed, or the command is more than ``AIM_REACH_M`` from every path pose (in the air); the
    centering reads its image plane's slant from it.
    Phases: (wait,) approach (home -> above the first pose), descend (along the beam until the
    force reaches ``contact_force_N``, then pressing at the first pose in force control until
    the force has stayed within ``settle_band_N`` of the target for ``settle_time_s``), scan,
    liftoff, home, done.
    """

    def __init__(self, plan: ScanPlan | None = None, *, period_s: float = 0.001,
                 config: ScanConfig | None = None, q_home=None,
                 X_WP_home: RigidTransform | None = None, plan_poll_s: float = 0.01,
                 dry_run: bool = False):
        super().__init__()
        self._dry_run = bool(dry_run)
        if plan is None and (config is None or q_home is None or X_WP_home is None):
            raise ValueError("a source without a plan needs config, q_home and X_WP_home")
        self._config = plan.config if plan is not None else config
        self._period = period_s
        self._blender = CorrectionBlender(self._config.blending, period_s)
        self._wrench_port = self.DeclareVectorInputPort("probe_wrench", 6)
        self._correction_port = self.DeclareVectorInputPort("lateral_correction", 2)
        self._pause_port = self.DeclareVectorInputPort("pause", 1)
        self._stop_port = self.DeclareVectorInputPort("stop", 1)
        self._fixed = _PlanTables(plan, period_s) if plan is not None else None
        if plan is not None:
            q_home, X_WP_home = plan.q_home, plan.approach.poses.GetPose(0.0)
        self._q_home = np.asarray(q_home, float).copy()
        self._R_home = X_WP_home.rotation().matrix()
        self._p_home = X_WP_home.translation().copy()
        self._zero2 = np.zeros(2)
        x0 = self._InitialState()
        command0 = np.zeros(cmd.SIZE)
        self._Command(0.0, x0, command0, self._fixed)
        self._state_index = self.DeclareDiscreteState(x0)
        self._command_index = self.DeclareDiscreteState(command0)
        self._plan_port = None
        if plan is None:
            self._plan_port = self.DeclareAbstractInputPort("plan", AbstractValue.Make(None))
            self._tables_index = self.DeclareAbstractState(AbstractValue.Make(None))
            self.DeclarePeriodicUnrestrictedUpdateEvent(plan_poll_s, 0.0, self._InstallPlan)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._Update)
        self.DeclareInitializationDiscreteUpdateEvent(self._Initialize)
        self._command_port = self.DeclareStateOutputPort("command", self._command_index)
        self.DeclareVectorOutputPort("phase", 1, self._CalcPhase,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("aimed_beam", 3, self._CalcAimedBeam,
                                     prerequisites_of_calc={self.all_state_ticket()})

    def _InitialState(self) -> np.ndarray:
        x = np.zeros(_SIZE)
        x[_CONTACT_T] = -1.0
        x[_PHASE] = Phase.APPROACH if self._fixed is not None else Phase.WAIT
        return x

    def _Initialize(self, context, discrete_state):
        x = self._InitialState()
        x[_T0] = context.get_time()
        discrete_state.set_value(self._state_index, x)
        self._Command(context.get_time(), x,
                      discrete_state.get_mutable_value(self._command_index),
                      self._Tables(context))

    def _Tables(self, context) -> _PlanTables | None:
        if self._fixed is not None:
            return self._fixed
        return context.get_abstract_state(self._tables_index).get_value()

    def _InstallPlan(self, context, state):
        """While waiting: takes the plan on the ``plan`` port (once) and starts the approach."""
        x = context.get_discrete_state(self._state_index).get_value()
        if int(x[_PHASE]) != Phase.WAIT or self._Tables(context) is not None:
            return EventStatus.DidNothing()
        if self._Flag(self._stop_port, context):
            return EventStatus.DidNothing()
        plan = self._plan_port.Eval(context) if self._plan_port.HasValue(context) else None
        if plan is None:
            return EventStatus.DidNothing()
        if np.max(np.abs(np.asarray(plan.q_home) - self._q_home)) > 1e-3:
            _log.warning("t=%.3f s: the plan starts from another home posture than the robot's; "
                         "ignored", context.get_time())
            return EventStatus.DidNothing()
        state.get_mutable_abstract_state(self._tables_index).set_value(
            _PlanTables(plan, self._period))
        x = x.copy()
        x[_PHASE] = Phase.APPROACH
        x[_T0] = context.get_time()
        state.get_mutable_discrete_state(self._state_index).SetFromVector(x)
        _log.info("t=%.3f s: plan received (%.1f s of scan); approaching", context.get_time(),
                  plan.scan.duration)
        return EventStatus.Succeeded()

    @staticmethod
    def _Flag(port, context) -> bool:
        return port.HasValue(context) and port.Eval(context)[0] > 0.5

    def get_command_output_port(self):
        return self._command_port

    # --- the command at time t in the given state --------------------------------------
    def _Segment(self, out, T: _PlanTables, name: str, tau: float, phase: int, force: float,
                 x=None):
        """The segment's sample at tau; with the state ``x``, shifted by its lateral offset."""
        table = T.tables[name]
        k = table.Index(tau)
        out[:] = table.packed[k]
        out[cmd.TARGET_FORCE] = force
        out[cmd.PHASE] = phase
        if x is not None:
            _ApplyLateralOffset(out, table.R[k], x)

    def _Line(self, out, R, p0, direction_W, distance, velocity, q_ref, phase, x=None):
        V = np.zeros(6)
        V[3:] = velocity * direction_W
        cmd.PackCommand(out, p0 + distance * direction_W, R, V, q_ref, 0.0, phase)
        if x is not None:
            _ApplyLateralOffset(out, R, x)

    def _StopPose(self, T: _PlanTables, x):
        """Where an early stop in contact began: the scan's commanded pose there (with its
        lateral offset) and its joint reference; the lift-off runs from it along -z_P."""
        table = T.tables["scan"]
        k = table.Index(max(x[_STOP_TAU], 0.0))
        row = table.packed[k]
        p = row[cmd.P_WPD].copy()
        if x[_OFF_P.start] or x[_OFF_P.start + 1]:
            p += table.R[k][:, :2] @ x[_OFF_P]
        return table.R[k], p, row[cmd.Q_REF].copy()

    def _Command(self, t: float, x: np.ndarray, out: np.ndarray, T: _PlanTables | None) -> None:
        c = self._config
        phase = int(x[_PHASE])
        if phase == Phase.WAIT or T is None:
            cmd.PackCommand(out, self._p_home, self._R_home, np.zeros(6), self._q_home, 0.0,
                            Phase.WAIT if phase == Phase.WAIT else phase)
            return
        plan = T.plan
        tau = t - x[_T0]
        if x[_STOPPED] > 1.5:
            # Stopped during the approach, in the air: hold the approach where it was.
            self._Segment(out, T, "approach", x[_STOP_TAU], Phase.DONE, 0.0)
            return
        if x[_STOPPED] > 0.5 and phase in (Phase.LIFTOFF, Phase.DONE):
            R, p0, q_ref = self._StopPose(T, x)
            s, ds = MinJerk(tau / c.liftoff_duration_s)[:2] if phase == Phase.LIFTOFF else (1.0, 0.0)
            d = c.hover_distance_m
            self._Line(out, R, p0, -R[:, 2], d * s, d * ds / c.liftoff_duration_s, q_ref, phase)
            return
        if phase == Phase.APPROACH:
            self._Segment(out, T, "approach", tau, phase, 0.0)
        elif phase == Phase.DESCEND and x[_CONTACT_T] >= 0.0:
            # In contact: press at the first path pose until the force has settled at the target.
            self._Segment(out, T, "scan", 0.0, phase, c.target_force_N)
        elif phase == Phase.DESCEND:
            reach = self._DescendReach()
            d = min(c.descend_speed_m_s * tau, reach)
            v = c.descend_speed_m_s if d < reach else 0.0
            self._Line(out, T.R_hover, T.p_hover, T.R_hover[:, 2], d, v, plan.q_hover, phase)
        elif phase == Phase.SCAN:
            # A dry run follows the path in the air: no force target, the beam axis in position.
            force = 0.0 if self._dry_run else c.target_force_N
            if x[_PAUSED] > 0.5:
                # Held in place: the path's own velocity is not commanded (the lateral blend's
                # is, through the offset).
                self._Segment(out, T, "scan", tau, phase, force)
                out[cmd.V_WPD] = 0.0
                table = T.tables["scan"]
                _ApplyLateralOffset(out, table.R[table.Index(tau)], x)
            else:
                self._Segment(out, T, "scan", tau, phase, force, x)
        elif phase == Phase.LIFTOFF:
            s, ds = MinJerk(tau / c.liftoff_duration_s)[:2]
            if x[_ABORTED] > 0.5:
                R, p0, dist = T.R_hover, T.p_hover, x[_DEPTH]
                d, v = dist * (1.0 - s), -dist * ds / c.liftoff_duration_s
                self._Line(out, R, p0, R[:, 2], d, v, plan.q_hover, phase)
            else:
                R = T.R_lift
                dist = float(np.linalg.norm(T.lift_vector))
                self._Line(out, R, T.p_scan_end, T.lift_vector / dist, dist * s,
                           dist * ds / c.liftoff_duration_s, plan.q_scan[-1], phase, x)
        elif phase == Phase.HOME:
            self._Segment(out, T, "home_from_hover" if x[_ABORTED] > 0.5 else "home", tau, phase,
                          0.0)
        else:
            name = "home_from_hover" if x[_ABORTED] > 0.5 else "home"
            self._Segment(out, T, name, T.tables[name].duration, Phase.DONE, 0.0)

    def _DescendReach(self) -> float:
        """How far the descend may go along the beam from the hover pose, m: to the plan's first
        pose in a dry run, else until contact or max_descend_m."""
        c = self._config
        return c.hover_distance_m if self._dry_run else c.max_descend_m

    def _CalcAimedBeam(self, context, output):
        T = self._Tables(context)
        aims = T.plan.beam_aims_W if T is not None else None
        b = np.array([0.0, 0.0, 1.0])
        if aims is not None and len(aims):
            row = context.get_discrete_state(self._command_index).get_value()
            p = row[cmd.P_WPD]
            d2 = np.sum((aims[:, :3] - p) ** 2, axis=1)
            k = int(np.argmin(d2))
            if d2[k] <= AIM_REACH_M ** 2:
                R = row[cmd.R_WPD].reshape(3, 3)
                b = R.T @ aims[k, 3:]
        output.SetFromVector(b)

    def _CalcPhase(self, context, output):
        output.SetAtIndex(0, context.get_discrete_state(self._state_index).get_value()[_PHASE])

    # --- phase transitions and the correction blend ------------------------------------
    def _FilteredForce(self, context, x, R) -> float:
        """The pressing force low-passed by the plan's force_filter_s (updates x): contact and
        settling are decided on it, so a noisy estimate neither fakes a contact nor keeps the
        force from ever staying inside the settling band."""
        force = ContactForceFromWrench(self._wrench_port.Eval(context), R)
        beta = self._period / (self._config.force_filter_s + self._period)
        x[_FORCE_F] += beta * (force - x[_FORCE_F])
        return float(x[_FORCE_F])

    def _Update(self, context, discrete_state):
        c = self._config
        t = context.get_time()
        x = context.get_discrete_state(self._state_index).get_value().copy()
        T = self._Tables(context)
        phase = int(x[_PHASE])
        tau = t - x[_T0]
        new_phase = phase
        stop = (phase in (Phase.APPROACH, Phase.DESCEND, Phase.SCAN) and x[_STOPPED] < 0.5
                and self._Flag(self._stop_port, context))
        if phase == Phase.WAIT or T is None:
            pass
        elif stop:
            _log.warning("t=%.3f s: stop requested in %s", t, Phase(phase).name.lower())
            if phase == Phase.APPROACH:
                # In the air, on the way: hold there.
                new_phase, x[_STOPPED], x[_STOP_TAU] = Phase.DONE, 2.0, tau
            elif phase == Phase.DESCEND and x[_CONTACT_T] < 0.0:
                # No contact yet: the descend's own abort (back up to the hover pose, home).
                new_phase, x[_ABORTED] = Phase.LIFTOFF, 1.0
            else:
                # Pressing: lift off along the beam from where the probe is, and hold.
                new_phase, x[_STOPPED] = Phase.LIFTOFF, 1.0
                x[_STOP_TAU] = tau if phase == Phase.SCAN else 0.0
        elif phase == Phase.APPROACH and tau >= T.plan.approach.duration:
            new_phase = Phase.DESCEND
        elif self._dry_run and phase == Phase.DESCEND:
            force = self._FilteredForce(context, x, T.R_hover)
            depth = min(c.descend_speed_m_s * tau, c.max_descend_m, self._DescendReach())
            x[_DEPTH] = depth
            if force >= c.contact_force_N:
                # Back up to the hover pose and go home, as a descend that found nothing does.
                new_phase, x[_ABORTED] = Phase.LIFTOFF, 1.0
                _log.warning("t=%.3f s: dry run: %.1f N on the probe after %.1f mm of descend; "
                             "lifting off", t, force, depth * 1e3)
            elif depth >= self._DescendReach():
                new_phase = Phase.SCAN
                _log.info("t=%.3f s: dry run: at the first pose of the lifted path; following it "
                          "without contact", t)
        elif phase == Phase.DESCEND and x[_CONTACT_T] >= 0.0:
            force = self._FilteredForce(context, x, T.R_hover)
            if abs(force - c.target_force_N) > c.settle_band_N:
                x[_SETTLED_T] = t
            if t - x[_SETTLED_T] >= c.settle_time_s:
                new_phase = Phase.SCAN
                _log.info("t=%.3f s: contact force settled at %.2f N; scanning", t, force)
            elif t - x[_CONTACT_T] > c.max_press_s:
                new_phase = Phase.LIFTOFF
                x[_ABORTED] = 1.0
                _log.warning("t=%.3f s: contact force did not settle at the target within %.1f s;"
                             " lifting off", t, c.max_press_s)
        elif phase == Phase.DESCEND:
            force = self._FilteredForce(context, x, T.R_hover)
            depth = min(c.descend_speed_m_s * tau, c.max_descend_m)
            if force >= c.contact_force_N:
                x[_CONTACT_T] = t
                x[_SETTLED_T] = t
                _log.info("t=%.3f s: contact at %.1f N after %.1f mm of descend", t, force,
                          depth * 1e3)
            elif depth >= c.max_descend_m:
                new_phase = Phase.LIFTOFF
                x[_ABORTED] = 1.0
                _log.warning("t=%.3f s: no contact after %.0f mm of descend; lifting off", t,
                             depth * 1e3)
            x[_DEPTH] = depth
        elif (self._dry_run and phase == Phase.SCAN and self._FilteredForce(
                context, x, T.tables["scan"].R[T.tables["scan"].Index(tau)]) >= c.contact_force_N):
            _log.warning("t=%.3f s: dry run: %.1f N on the probe; lifting off", t, x[_FORCE_F])
            new_phase, x[_STOPPED], x[_STOP_TAU] = Phase.LIFTOFF, 1.0, tau
        elif phase == Phase.SCAN:
            paused = self._Flag(self._pause_port, context)
            if paused != (x[_PAUSED] > 0.5):
                _log.info("t=%.3f s: scan %s", t, "paused" if paused else "resumed")
            x[_PAUSED] = 1.0 if paused else 0.0
            if paused:
                x[_T0] += self._period   # the path's clock stands still
            elif tau >= T.plan.scan.duration:
                new_phase = Phase.LIFTOFF
        elif phase == Phase.LIFTOFF and x[_STOPPED] > 0.5:
            if tau >= c.liftoff_duration_s:
                new_phase = Phase.DONE
        elif phase == Phase.LIFTOFF and tau >= c.liftoff_duration_s and (
                np.max(np.abs(x[_OFF_P])) < 1e-5 and np.max(np.abs(x[_OFF_V])) < 1e-6):
            new_phase = Phase.HOME
        elif phase == Phase.HOME:
            name = "home_from_hover" if x[_ABORTED] > 0.5 else "home"
            if tau >= T.tables[name].duration:
                new_phase = Phase.DONE
        if new_phase != phase:
            x[_PHASE] = new_phase
            x[_T0] = t
        # Lateral corrections act during the scan; otherwise they blend back to zero (an early
        # stop keeps the offset it had: the lift-off starts where the probe is).
        target = self._zero2
        if new_phase == Phase.SCAN and self._correction_port.HasValue(context):
            target = self._correction_port.Eval(context)
        if x[_STOPPED] < 0.5:
            # Plain-Python comparisons: cheaper per tick than numpy reductions on 2-vectors.
            o = x[_OFF_P.start:_OFF_A.stop].tolist()
            if o[2] or o[3] or o[4] or o[5] or o[0] != target[0] or o[1] != target[1]:
                p, v, a = self._blender.Step(x[_OFF_P], x[_OFF_V], x[_OFF_A], target)
                x[_OFF_P], x[_OFF_V], x[_OFF_A] = p, v, a
        discrete_state.set_value(self._state_index, x)
        self._Command(t + self._period, x,
                      discrete_state.get_mutable_value(self._command_index), T)
