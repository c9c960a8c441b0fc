"""The patient-motion monitor's core on ray-cast depth frames of an arm (a cylinder) on a table."""

import numpy as np
import pytest

from drake_us.errors import DrakeUsError
from drake_us.perception.motion import (
    CompareArmSurface, MotionMonitorConfig, MotionVerdict, UpdateVerdict)

F, W, H = 504.0, 640, 576
TABLE_M = 1.05


def _Frame(x_arm_m=0.0, lift_m=0.0, radius_m=0.035, occluder=None, rng=None):
    """Depth (H, W) of a table TABLE_M below the camera with a cylinder lying along the image's
    v axis at lateral x_arm_m; returns (depth, arm mask)."""
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    dx = (u - W / 2) / F
    zc = TABLE_M - radius_m - lift_m
    # |t*dx - x0|^2 + |t - zc|^2 = r^2, nearest root (depth z = t for a unit z ray component).
    a = dx**2 + 1.0
    b = -2.0 * (dx * x_arm_m + zc)
    c = x_arm_m**2 + zc**2 - radius_m**2
    disc = b * b - 4 * a * c
    hit = disc >= 0
    t = np.where(hit, (-b - np.sqrt(np.maximum(disc, 0.0))) / (2 * a), np.inf)
    depth = np.where(hit, t, TABLE_M).astype(np.float32)
    mask = hit.copy()
    if occluder is not None:
        (u0, u1, v0, v1), z = occluder
        depth[v0:v1, u0:u1] = z
    if rng is not None:
        depth = np.round(depth + rng.normal(0.0, 0.001, depth.shape), 3).astype(np.float32)
        depth[rng.random(depth.shape) < 0.01] = 0.0
    return depth, mask


def test_a_still_arm_under_sensor_noise_is_not_moved():
    rng = np.random.default_rng(0)
    ref, mask = _Frame(rng=rng)
    verdict = MotionVerdict()
    for k in range(20):
        now, _ = _Frame(rng=rng)
        change = CompareArmSurface(ref, mask, now)
        assert change.compared > 10000
        assert change.fraction < 0.005
        verdict = UpdateVerdict(verdict, change, 0.25 * k)
    assert not verdict.moved


@pytest.mark.parametrize("shift_m", [0.02, -0.02, 0.015])
def test_an_arm_slid_sideways_is_moved_after_two_checks(shift_m):
    rng = np.random.default_rng(1)
    ref, mask = _Frame(rng=rng)
    now, _ = _Frame(x_arm_m=shift_m, rng=rng)
    change = CompareArmSurface(ref, mask, now)
    assert change.fraction > 0.15
    assert change.median_vacated_m > 0.01
    first = UpdateVerdict(MotionVerdict(), change, 1.0)
    assert not first.moved
    second = UpdateVerdict(first, change, 1.25)
    assert second.moved and "moved" in second.message and "1.25" in second.message
    # A moved verdict stays moved whatever comes next.
    still, _ = _Frame(rng=rng)
    assert UpdateVerdict(second, CompareArmSurface(ref, mask, still), 1.5).moved


def test_a_small_shift_within_tolerance_is_not_moved():
    # 3 mm (breathing, the probe's push) stays under the 1 cm depth threshold almost everywhere.
    rng = np.random.default_rng(2)
    ref, mask = _Frame(rng=rng)
    now, _ = _Frame(x_arm_m=0.003, rng=rng)
    assert CompareArmSurface(ref, mask, now).fraction < MotionMonitorConfig().moved_fraction


def test_something_between_camera_and_arm_is_not_motion():
    # The robot and probe over the arm make it nearer, never deeper.
    rng = np.random.default_rng(3)
    ref, mask = _Frame(rng=rng)
    now, _ = _Frame(occluder=((200, 440, 100, 400), 0.7), rng=rng)
    assert CompareArmSurface(ref, mask, now).fraction < 0.005


def test_one_glitched_comparison_does_not_stop_the_scan():
    rng = np.random.default_rng(4)
    ref, mask = _Frame(rng=rng)
    moved, _ = _Frame(x_arm_m=0.02)
    still, _ = _Frame(rng=rng)
    verdict = MotionVerdict()
    for k, frame in enumerate([still, moved, still, moved, still]):
        verdict = UpdateVerdict(verdict, CompareArmSurface(ref, mask, frame), 0.25 * k)
    assert not verdict.moved


def test_an_arm_out_of_sight_gives_no_verdict():
    ref, mask = _Frame()
    blank = np.zeros_like(ref)  # the camera sends nothing valid
    change = CompareArmSurface(ref, mask, blank)
    assert change.compared == 0
    verdict = UpdateVerdict(UpdateVerdict(MotionVerdict(), change, 0.0), change, 0.25)
    assert not verdict.moved


def test_frames_of_different_sizes_are_refused():
    ref, mask = _Frame()
    with pytest.raises(DrakeUsError, match="one size"):
        CompareArmSurface(ref, mask, ref[:-1])
