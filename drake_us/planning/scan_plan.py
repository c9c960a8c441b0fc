"""Everything the trajectory source plays back, computed (and checked) before anything moves.

``PlanScan`` turns a probe-pose path into timed trajectories for the phases approach (home ->
above the first pose), descend (along the beam until contact, closed online), scan (the path at
the scan speed), lift off and home. Every check that can refuse the request (NaN poses, an
unreachable pose, a target force above the safety limit, a free-space move that would sweep the
arm or probe through the table or patient, infeasible timing) runs here, so a bad request raises
DrakeUsError before a single command reaches the robot.
"""

# No `from __future__ import annotations`: yaml_load_typed needs real field types.

import dataclasses
import time

import numpy as np
from pydrake.math import RigidTransform
from pydrake.trajectories import PiecewisePolynomial, PiecewisePose

from drake_us.errors import DrakeUsError
from drake_us.planning.blending import BlendingConfig
from drake_us.planning.ik import IkConfig, PathIk, UnreachablePoseError
from drake_us.planning.path import DensifyPath, ValidatePath
from drake_us.planning.timing import TimedPath, TimeJointPath, TimingConfig


@dataclasses.dataclass
class ScanConfig:
    """How a scan is carried out."""

    # Contact force to hold along the beam during the scan, N.
    target_force_N: float = 5.0
    # The descend phase ends (contact) when the pressing force reaches this, N.
    contact_force_N: float = 2.0
    # Height of the approach pose above the first path pose, along the beam, m.
    hover_distance_m: float = 0.03
    # Probe speed limit of free-space moves (approach, home), m/s.
    approach_speed_m_s: float = 0.08
    # Descend speed along the beam, m/s.
    descend_speed_m_s: float = 0.008
    # Longest descend travel past the hover pose before giving up (no contact), m.
    max_descend_m: float = 0.06
    # After contact the probe presses at the first pose until the force has stayed within
    # settle_band_N of the target for settle_time_s (at most max_press_s), then the scan starts.
    settle_band_N: float = 0.3
    settle_time_s: float = 0.3
    max_press_s: float = 5.0
    # Contact and settling are decided on the force low-passed with this time constant, s (the
    # real iiwa's force estimate is noisy: ~0.5 N per tick would leave a 0.3 N band at once).
    force_filter_s: float = 0.02
    # Lift-off distance along the beam after the scan, m, and its duration, s.
    liftoff_distance_m: float = 0.05
    liftoff_duration_s: float = 2.0
    # Longest step between path poses given to IK; longer steps are interpolated, m.
    max_path_step_m: float = 0.005
    # Joint and probe-speed limits of the timing.
    timing: TimingConfig = dataclasses.field(default_factory=TimingConfig)
    # IK tolerances and margins.
    ik: IkConfig = dataclasses.field(default_factory=IkConfig)
    # Limits of the online lateral corrections.
    blending: BlendingConfig = dataclasses.field(default_factory=BlendingConfig)


@dataclasses.dataclass
class Segment:
    """A timed joint path and the probe pose it produces (same clock, from 0 to duration)."""

    joints: TimedPath
    poses: PiecewisePose

    @property
    def duration(self) -> float:
        return self.joints.duration


@dataclasses.dataclass
class ScanPlan:
    """The precomputed phases (see the module docstring); frames W = B."""

    config: ScanConfig
    q_home: np.ndarray
    approach: Segment           # home -> hover
    X_WP_hover: RigidTransform
    q_hover: np.ndarray
    scan: Segment               # first -> last path pose at the scan speed
    q_scan: np.ndarray          # (N, 7) IK solutions of the densified path
    X_WP_lift: RigidTransform
    home: Segment               # lift pose -> home
    home_from_hover: Segment    # hover -> home (after a descend that found no contact)
    # Wall-clock time of the toppra calls, s.
    toppra_s: float
    ik_s: float
    # (K, 6) where each path pose was aimed, W: the tip position and the unit beam direction as
    # registered, before the planner turned the beam (planning.path.LimitBeamTilt); None: the
    # poses were planned as aimed. The centering's plan line follows it (ScanTrajectorySource's
    # ``aimed_beam``).
    beam_aims_W: np.ndarray | None = None


def _Segment(ik: PathIk, q_path: np.ndarray, timing: TimingConfig, speed: float) -> Segment:
    p = ik.TipPositions(q_path)
    if np.max(np.abs(q_path - q_path[0])) < 1e-9:
        # Nothing to move (e.g. the robot already is at the approach pose): a short rest.
        rest = PiecewisePolynomial.FirstOrderHold([0.0, 0.01], np.column_stack([q_path[0]] * 2))
        joints = TimedPath(trajectory=rest, duration=0.01, solve_time_s=0.0)
    else:
        joints = TimeJointPath(q_path, p, timing, speed_limit_m_s=speed)
    n = max(int(np.ceil(joints.duration / 0.02)), 2) + 1
    ts = np.linspace(0.0, joints.duration, n)
    qs = np.array([joints.q(t) for t in ts])
    Xs = ik.TipPoses(qs)
    poses = PiecewisePose.MakeCubicLinearWithEndLinearVelocity(ts, Xs, np.zeros(3), np.zeros(3))
    return Segment(joints=joints, poses=poses)


def _JointLine(q0: np.ndarray, q1: np.ndarray, num: int = 20) -> np.ndarray:
    return np.linspace(q0, q1, num)


def PlanScan(scenario, poses: list[RigidTransform], config: ScanConfig, *,
             force_limit_N: float, ik: PathIk | None = None) -> ScanPlan:
    """Validates the request and computes every phase (IK, toppra). Raises DrakeUsError."""
    if not np.isfinite(config.target_force_N) or not 0 < config.target_force_N < force_limit_N:
        raise DrakeUsError(
            f"the target force {config.target_force_N:g} N must be positive and below the safety "
            f"force limit of {force_limit_N:g} N")
    if not 0 < config.contact_force_N <= config.target_force_N:
        raise DrakeUsError("the contact-detection force must be positive and at most the target")
    ValidatePath(poses)
    ik = ik or PathIk(scenario, config.ik)
    start = time.perf_counter()
    dense = DensifyPath(poses, config.max_path_step_m)
    X0 = dense[0]
    z0 = X0.rotation().matrix()[:, 2]
    X_hover = RigidTransform(X0.rotation(), X0.translation() - config.hover_distance_m * z0)
    q_hover = ik.Solve(X_hover, ik.home)
    if q_hover is None:
        raise UnreachablePoseError("the approach pose above the first path pose is unreachable",
                                   X_hover.translation())
    q_scan = ik.SolvePath(dense, q_hover)
    Xn = dense[-1]
    zn = Xn.rotation().matrix()[:, 2]
    X_lift = RigidTransform(Xn.rotation(), Xn.translation() - config.liftoff_distance_m * zn)
    q_lift = ik.Solve(X_lift, q_scan[-1])
    if q_lift is None:
        raise UnreachablePoseError("the lift-off pose after the last path pose is unreachable",
                                   X_lift.translation())
    q_home = ik.home
    approach_line = _JointLine(q_home, q_hover)
    home_line = _JointLine(q_lift, q_home)
    home_from_hover_line = _JointLine(q_hover, q_home)
    for what, q_line in (("approach (home to above the first pose)", approach_line),
                         ("return (lift-off pose to home)", home_line),
                         ("return (approach pose to home)", home_from_hover_line)):
        clearance, _ = ik.MoveClearance(q_line)
        if clearance < config.ik.move_clearance_m:
            raise DrakeUsError(
                f"the {what} move would bring the arm or probe within {clearance * 1e3:.1f} mm of"
                f" the table or patient (at least {config.ik.move_clearance_m * 1e3:.0f} mm is "
                "kept): move the patient or the home posture")
    ik_s = time.perf_counter() - start
    timing = config.timing
    speed = config.approach_speed_m_s
    approach = _Segment(ik, approach_line, timing, speed)
    scan = _Segment(ik, q_scan, timing, timing.scan_speed_m_s)
    home = _Segment(ik, home_line, timing, speed)
    home_from_hover = _Segment(ik, home_from_hover_line, timing, speed)
    # The benchmark's figure: toppra on the full scan path.
    toppra_s = scan.joints.solve_time_s
    return ScanPlan(config=config, q_home=q_home, approach=approach, X_WP_hover=X_hover,
                    q_hover=q_hover, scan=scan, q_scan=q_scan, X_WP_lift=X_lift, home=home,
                    home_from_hover=home_from_hover, toppra_s=toppra_s, ik_s=ik_s)
