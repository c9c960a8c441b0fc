"""Plays a ScanPlan back as the controller's command, phase by phase, with online corrections."""

from __future__ import annotations

import logging

import numpy as np
from pydrake.systems.framework import LeafSystem

from drake_us.control.hybrid_impedance import ContactForceFromWrench
from drake_us.planning import command as cmd
from drake_us.planning.blending import CorrectionBlender
from drake_us.planning.command import Phase
from drake_us.planning.scan_plan import ScanPlan, Segment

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
_SIZE = 13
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


def _MinJerk(s: float) -> tuple[float, float]:
    """Minimum-jerk blend 0 -> 1 over s in [0, 1]: value and derivative w.r.t. s."""
    s = min(max(s, 0.0), 1.0)
    return s**3 * (10 - 15 * s + 6 * s * s), 30 * s * s * (1 - s) ** 2


class ScanTrajectorySource(LeafSystem):
    """Desired probe pose, twist, joint reference and force target over the phases of a scan.

    .. pydrake_system::

        name: ScanTrajectorySource
        input_ports:
        - probe_wrench
        - lateral_correction (optional)
        output_ports:
        - command
        - phase

    ``probe_wrench``: (6,) contact wrench on the probe in W (contact detection ends the descend).
    ``lateral_correction``: (2,) requested offset of the probe along its x and y axes during the
    scan, m (the centering system); blended in with ruckig so the command never jumps.
    ``command``: see drake_us.planning.command; each tick's update computes the command of the
    next tick, so between ticks the port holds the command for the coming tick (it is a
    discrete-state group read out by Drake's C++ state output port: reading it at 1 kHz, for
    the controller and the log, costs no Python call). ``phase``: (1,) the Phase value.
    Phases: approach (home -> above the first pose), descend (along the beam until the force
    reaches ``contact_force_N``, then pressing at the first pose in force control until the force
    has stayed within ``settle_band_N`` of the target for ``settle_time_s``), scan, liftoff, home,
    done.
    """

    def __init__(self, plan: ScanPlan, *, period_s: float = 0.001):
        super().__init__()
        self._plan = plan
        self._config = plan.config
        self._period = period_s
        self._blender = CorrectionBlender(plan.config.blending, period_s)
        self._wrench_port = self.DeclareVectorInputPort("probe_wrench", 6)
        self._correction_port = self.DeclareVectorInputPort("lateral_correction", 2)
        self._tables = {name: _Table(getattr(plan, name), period_s)
                         for name in ("approach", "scan", "home", "home_from_hover")}
        # Hover and lift poses as the arm reaches them (FK of their IK solutions), so that the
        # straight descend/lift-off lines join the joint-space segments without a step.
        X_hover = plan.approach.poses.GetPose(plan.approach.duration)
        self._R_hover = X_hover.rotation().matrix()
        self._p_hover = X_hover.translation()
        X_lift = plan.home.poses.GetPose(0.0)
        self._R_lift = X_lift.rotation().matrix()
        self._p_lift = X_lift.translation()
        X_end = plan.scan.poses.GetPose(plan.scan.duration)
        self._p_scan_end = X_end.translation()
        self._lift_vector = self._p_lift - self._p_scan_end
        self._zero2 = np.zeros(2)
        x0 = self._InitialState()
        command0 = np.zeros(cmd.SIZE)
        self._Command(0.0, x0, command0)
        self._state_index = self.DeclareDiscreteState(x0)
        self._command_index = self.DeclareDiscreteState(command0)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._Update)
        self.DeclareInitializationDiscreteUpdateEvent(self._Initialize)
        self._command_port = self.DeclareStateOutputPort("command", self._command_index)
        self.DeclareVectorOutputPort("phase", 1, self._CalcPhase,
                                     prerequisites_of_calc={self.xd_ticket()})

    @staticmethod
    def _InitialState() -> np.ndarray:
        x = np.zeros(_SIZE)
        x[_CONTACT_T] = -1.0
        return x

    def _Initialize(self, context, discrete_state):
        x = self._InitialState()
        x[_T0] = context.get_time()
        discrete_state.set_value(self._state_index, x)
        self._Command(context.get_time(), x,
                      discrete_state.get_mutable_value(self._command_index))

    def get_command_output_port(self):
        return self._command_port

    # --- the command at time t in the given state --------------------------------------
    def _Segment(self, out, name: str, tau: float, phase: int, force: float, x=None):
        """The segment's sample at tau; with the state ``x``, shifted by its lateral offset."""
        table = self._tables[name]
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

    def _Command(self, t: float, x: np.ndarray, out: np.ndarray) -> None:
        plan, c = self._plan, self._config
        phase = int(x[_PHASE])
        tau = t - x[_T0]
        if phase == Phase.APPROACH:
            self._Segment(out, "approach", tau, phase, 0.0)
        elif phase == Phase.DESCEND and x[_CONTACT_T] >= 0.0:
            # In contact: press at the first path pose until the force has settled at the target.
            self._Segment(out, "scan", 0.0, phase, c.target_force_N)
        elif phase == Phase.DESCEND:
            d = min(c.descend_speed_m_s * tau, c.max_descend_m)
            v = c.descend_speed_m_s if d < c.max_descend_m else 0.0
            self._Line(out, self._R_hover, self._p_hover, self._R_hover[:, 2], d, v,
                       plan.q_hover, phase)
        elif phase == Phase.SCAN:
            self._Segment(out, "scan", tau, phase, c.target_force_N, x)
        elif phase == Phase.LIFTOFF:
            s, ds = _MinJerk(tau / c.liftoff_duration_s)
            if x[_ABORTED] > 0.5:
                R, p0, dist = self._R_hover, self._p_hover, x[_DEPTH]
                d, v = dist * (1.0 - s), -dist * ds / c.liftoff_duration_s
                self._Line(out, R, p0, R[:, 2], d, v, plan.q_hover, phase)
            else:
                R = self._R_lift
                dist = float(np.linalg.norm(self._lift_vector))
                self._Line(out, R, self._p_scan_end, self._lift_vector / dist, dist * s,
                           dist * ds / c.liftoff_duration_s, plan.q_scan[-1], phase, x)
        elif phase == Phase.HOME:
            self._Segment(out, "home_from_hover" if x[_ABORTED] > 0.5 else "home", tau, phase, 0.0)
        else:
            name = "home_from_hover" if x[_ABORTED] > 0.5 else "home"
            self._Segment(out, name, self._tables[name].duration, Phase.DONE, 0.0)

    def _CalcPhase(self, context, output):
        output.SetAtIndex(0, context.get_discrete_state(self._state_index).get_value()[_PHASE])

    # --- phase transitions and the correction blend ------------------------------------
    def _FilteredForce(self, context, x) -> float:
        """The pressing force low-passed by the plan's force_filter_s (updates x): contact and
        settling are decided on it, so a noisy estimate neither fakes a contact nor keeps the
        force from ever staying inside the settling band."""
        force = ContactForceFromWrench(self._wrench_port.Eval(context), self._R_hover)
        beta = self._period / (self._config.force_filter_s + self._period)
        x[_FORCE_F] += beta * (force - x[_FORCE_F])
        return float(x[_FORCE_F])

    def _Update(self, context, discrete_state):
        plan, c = self._plan, self._config
        t = context.get_time()
        x = context.get_discrete_state(self._state_index).get_value().copy()
        phase = int(x[_PHASE])
        tau = t - x[_T0]
        new_phase = phase
        if phase == Phase.APPROACH and tau >= plan.approach.duration:
            new_phase = Phase.DESCEND
        elif phase == Phase.DESCEND and x[_CONTACT_T] >= 0.0:
            force = self._FilteredForce(context, x)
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
            force = self._FilteredForce(context, x)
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
        elif phase == Phase.SCAN and tau >= plan.scan.duration:
            new_phase = Phase.LIFTOFF
        elif phase == Phase.LIFTOFF and tau >= c.liftoff_duration_s and (
                np.max(np.abs(x[_OFF_P])) < 1e-5 and np.max(np.abs(x[_OFF_V])) < 1e-6):
            new_phase = Phase.HOME
        elif phase == Phase.HOME:
            name = "home_from_hover" if x[_ABORTED] > 0.5 else "home"
            if tau >= self._tables[name].duration:
                new_phase = Phase.DONE
        if new_phase != phase:
            x[_PHASE] = new_phase
            x[_T0] = t
        # Lateral corrections act during the scan; otherwise they blend back to zero.
        target = self._zero2
        if new_phase == Phase.SCAN and self._correction_port.HasValue(context):
            target = self._correction_port.Eval(context)
        # Plain-Python comparisons: cheaper per tick than numpy reductions on 2-vectors.
        o = x[_OFF_P.start:_OFF_A.stop].tolist()
        if o[2] or o[3] or o[4] or o[5] or o[0] != target[0] or o[1] != target[1]:
            p, v, a = self._blender.Step(x[_OFF_P], x[_OFF_V], x[_OFF_A], target)
            x[_OFF_P], x[_OFF_V], x[_OFF_A] = p, v, a
        discrete_state.set_value(self._state_index, x)
        self._Command(t + self._period, x,
                      discrete_state.get_mutable_value(self._command_index))
