"""toppra timing limits and ruckig blending of corrections."""

import numpy as np
import pytest

from drake_us.errors import DrakeUsError
from drake_us.planning.blending import BlendingConfig, CorrectionBlender
from drake_us.planning.timing import TimeJointPath, TimingConfig


# Joint 1 turns by this much per metre of probe travel, so its speed measures the probe's.
RAD_PER_M = 2.0


def _Path(n=60):
    s = np.linspace(0.0, 1.0, n)
    p = np.column_stack([0.2 * s, 0.02 * np.sin(6 * s), 0.1 + 0.0 * s])
    arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    q = np.column_stack([RAD_PER_M * arc] + [0.3 * np.sin(2 * s + k) for k in range(6)])
    return q, p


def _Sampled(timed, dt=0.002):
    ts = np.arange(0.0, timed.duration, dt)
    q = np.array([timed.q(t) for t in ts])
    qd = np.array([timed.q_dot(t) for t in ts])
    return ts, q, qd


def test_timing_respects_joint_and_probe_speed_limits():
    q, p = _Path()
    config = TimingConfig()
    timed = TimeJointPath(q, p, config)
    ts, qs, qds = _Sampled(timed)
    vmax = np.radians(config.velocity_limit_deg_s) * config.velocity_scale
    assert np.all(np.abs(qds) <= vmax * 1.02)
    qdd = np.diff(qds, axis=0) / np.diff(ts)[:, None]
    assert np.all(np.abs(qdd) <= np.radians(config.acceleration_limit_deg_s2) * 1.1)
    # Probe speed along the path = joint 1 speed / RAD_PER_M: at most the scan speed, and
    # reached (the limit binds: the path is otherwise slow in joint space).
    probe_speed = np.abs(qds[:, 0]) / RAD_PER_M
    assert probe_speed.max() <= config.scan_speed_m_s * 1.02
    assert probe_speed.max() >= config.scan_speed_m_s * 0.95
    arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    assert timed.duration >= arc[-1] / config.scan_speed_m_s * 0.98
    assert np.allclose(timed.q(0.0), q[0]) and np.allclose(timed.q(timed.duration), q[-1], atol=1e-6)
    assert np.allclose(timed.q_dot(0.0), 0.0) and np.allclose(timed.q_dot(timed.duration), 0.0)


def test_timing_speed_limit_sets_duration():
    q, p = _Path()
    slow = TimeJointPath(q, p, TimingConfig(scan_speed_m_s=0.005))
    fast = TimeJointPath(q, p, TimingConfig(scan_speed_m_s=0.02))
    assert slow.duration > 1.8 * fast.duration


def test_timing_refuses_nan_path():
    q, p = _Path()
    q[3, 2] = np.nan
    with pytest.raises(DrakeUsError):
        TimeJointPath(q, p, TimingConfig())


def _Run(blender, target, steps, start=None):
    p = np.zeros(2) if start is None else start
    v = np.zeros(2)
    a = np.zeros(2)
    out = []
    for _ in range(steps):
        p, v, a = blender.Step(p, v, a, target)
        out.append(p.copy())
    return np.array(out)


def test_5cm_jump_is_smoothed_within_velocity_and_jerk_limits():
    config = BlendingConfig(max_offset_m=0.06)
    dt = 0.001
    blender = CorrectionBlender(config, dt)
    P = _Run(blender, np.array([0.05, -0.05]), 9000)
    V = np.diff(P, axis=0) / dt
    A = np.diff(V, axis=0) / dt
    Jk = np.diff(A, axis=0) / dt
    assert np.allclose(P[-1], [0.05, -0.05], atol=1e-6)
    assert np.abs(V).max() <= config.max_velocity_m_s * 1.001
    assert np.abs(A).max() <= config.max_acceleration_m_s2 * 1.001
    assert np.abs(Jk).max() <= config.max_jerk_m_s3 * 1.01
    # The first step moves by at most a jerk-limited amount, not the jump.
    assert np.abs(P[0]).max() < 1e-6


def test_blending_clips_requests_and_ignores_nan():
    config = BlendingConfig(max_offset_m=0.02)
    blender = CorrectionBlender(config, 0.001)
    P = _Run(blender, np.array([0.05, 0.0]), 8000)
    assert np.isclose(P[-1, 0], 0.02, atol=1e-6)
    P2 = _Run(blender, np.array([np.nan, 0.0]), 100, start=np.array([0.01, 0.0]))
    assert np.allclose(P2, [[0.01, 0.0]], atol=1e-9)
