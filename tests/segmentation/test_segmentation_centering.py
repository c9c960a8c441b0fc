import cv2
import numpy as np
import pytest

from drake_us.errors import DrakeUsError
from drake_us.segmentation import centering as law
from drake_us.segmentation.centering import CenteringLaw
from drake_us.segmentation.config import CenteringConfig

from segmentation_loop import RunLoop, SX, W, X_PI


def _Settle(t, x, a, tol=0.5e-3):
    """First time after which |a - x| stays within tol (inf if never)."""
    bad = np.nonzero(np.abs(a - x) > tol)[0]
    if not len(bad):
        return 0.0
    return t[bad[-1] + 1] if bad[-1] + 1 < len(t) else np.inf


def test_segmentation_centering_reaches_artery_4mm_beside_path():
    # The path 4 mm beside the artery, the robot lagging its command (segmentation_loop):
    # the paper's rule (sigma = 0.8, re-based each frame) centres it and stays.
    t, x, stop = RunLoop(CenteringConfig(), artery_x_m=0.004, duration_s=4.0)
    assert _Settle(t, x, 0.004) < 2.0
    assert np.max(x) - 0.004 < 0.25e-3  # no overshoot (0.03 mm measured)
    assert abs(x[-1] - 0.004) < 0.5e-3 and stop == 0
    t, x, _ = RunLoop(CenteringConfig(), artery_x_m=-0.004, duration_s=3.0)
    assert _Settle(t, x, -0.004) < 2.0 and np.min(x) + 0.004 > -0.25e-3
    # also with a probe exactly at the blend (no robot lag)
    t, x, _ = RunLoop(CenteringConfig(), artery_x_m=0.004, duration_s=3.0, robot_rad_s=None)
    assert _Settle(t, x, 0.004) < 2.0 and np.max(x) - 0.004 < 0.25e-3


def test_segmentation_centering_sigma_one_overshoots():
    # No decay: each frame asks for the whole error seen from where the probe was commanded to be;
    # the robot lags that command, so the request runs ahead and the probe overshoots.
    t, x1, _ = RunLoop(CenteringConfig(sigma=1.0), duration_s=3.0)
    _, x8, _ = RunLoop(CenteringConfig(sigma=0.8), duration_s=3.0)
    over1, over8 = np.max(x1) - 0.004, np.max(x8) - 0.004
    assert over1 > 0.4e-3 and over1 > over8 + 0.3e-3  # measured 0.53 mm against 0.03 mm


def test_segmentation_centering_cumulative_reading_overshoots_and_biases():
    # The literal reading (every frame's sigma^k profile stacked on the last plan) re-counts the
    # correction still in flight: it overshoots at sigma = 1 and at sigma = 0.8, and the decay
    # pulls the path back at rest (no settling within 0.5 mm).
    for sigma, least in ((1.0, 3e-3), (0.8, 1e-3)):
        t, x, _ = RunLoop(CenteringConfig(sigma=sigma, rule="cumulative"), duration_s=4.0)
        assert np.max(x) - 0.004 > least
        assert _Settle(t, x, 0.004) > 2.0


def test_segmentation_centering_blank_frames_hold_then_stop():
    c = CenteringConfig(max_lost_frames=15)
    t, x, stop = RunLoop(c, duration_s=3.0, blank_after_s=1.0)
    held = x[t >= 1.2]
    # a blank frame never moves the probe: after the blend in flight the offset is constant
    assert np.ptp(held[held.size // 2:]) < 1e-9
    assert stop == 1.0
    t, x, stop = RunLoop(c, duration_s=1.0, blank_after_s=0.0)
    assert np.max(np.abs(x)) == 0.0 and stop == 1.0


def test_segmentation_centering_dead_band_and_track():
    cl = CenteringLaw(CenteringConfig(), X_PI.rotation().matrix(), W, SX)
    x = law.InitialState()
    # an artery 1 px off centre (0.15 mm < dead band): no correction
    x, _ = cl.Update(x, 0.0, None, centroid_uv=np.array([W / 2 - 0.5 + 1, 100.0]))
    assert np.all(x[law.OUT] == 0)
    x, _ = cl.Update(x, 1 / 30, None, centroid_uv=np.array([W / 2 - 0.5 + 20, 100.0]))
    # sigma^k of the error, k = image_latency_frames + 1 = 3 waypoints after the frame's own
    assert np.isclose(x[law.OUT][0], 20 * SX * 0.8 ** 3) and x[law.OUT][1] == 0
    # the same error seen again before the probe could move: re-based, not added up
    x, _ = cl.Update(x, 2 / 30, None, centroid_uv=np.array([W / 2 - 0.5 + 20, 100.0]))
    assert np.isclose(x[law.OUT][0], 20 * SX * 0.8 ** 3)
    cum = CenteringLaw(CenteringConfig(rule="cumulative"), X_PI.rotation().matrix(), W, SX)
    y = law.InitialState()
    for i in range(2):
        y, _ = cum.Update(y, i / 30, None, centroid_uv=np.array([W / 2 - 0.5 + 20, 100.0]))
    assert np.isclose(y[law.OUT][0], 20 * SX * 0.8 ** 3 * 1.8)  # the literal form stacks them
    with pytest.raises(DrakeUsError, match="centering.rule"):
        CenteringLaw(CenteringConfig(rule="sum"), X_PI.rotation().matrix(), W, SX)


def test_segmentation_tracked_component_mask():
    from drake_us.segmentation.centering import TrackedComponentMask

    mask = np.zeros((64, 64), bool)
    mask[10:14, 10:14] = True
    mask[40:60, 40:60] = True
    comp, uv = TrackedComponentMask(mask, (11.0, 11.0), 5.0)
    assert comp.sum() == 16 and comp[12, 12] and np.allclose(uv, (11.5, 11.5))
    comp, _ = TrackedComponentMask(mask, (np.nan, np.nan), 5.0)
    assert comp.sum() == 400
    assert TrackedComponentMask(mask, (30.0, 5.0), 3.0) is None
    assert TrackedComponentMask(np.zeros((8, 8), bool), (1.0, 1.0), 3.0) is None


def test_segmentation_track_follows_the_plan_not_the_biggest_blob():
    from drake_us.segmentation.centering import TrackedComponentMask

    # A superficial vein at the image's edge, bigger than the artery near the plan's column.
    mask = np.zeros((64, 64), bool)
    mask[30:34, 28:32] = True   # the artery, centroid column 29.5
    mask[5:25, 50:63] = True    # the vein, centroid column 56
    comp, uv = TrackedComponentMask(mask, (np.nan, np.nan), 5.0, expected_u=33.0, leash_px=10.0)
    assert comp.sum() == 16 and np.isclose(uv[0], 29.5)
    # nothing within the leash: no track, rather than the vein
    assert TrackedComponentMask(mask, (np.nan, np.nan), 5.0, expected_u=10.0, leash_px=10.0) is None
    # a track that slid onto the vein (another branch) is dropped once it leaves the leash
    assert TrackedComponentMask(mask, (56.0, 15.0), 5.0, expected_u=33.0, leash_px=10.0) is None
    comp, _ = TrackedComponentMask(mask, (56.0, 15.0), 5.0, expected_u=50.0, leash_px=10.0)
    assert comp.sum() == 260
    # of two blobs within the leash the larger starts the track, though the other lies nearer the plan
    mask[30:32, 36:38] = True   # centroid column 36.5, 4 px
    _, uv = TrackedComponentMask(mask, (np.nan, np.nan), 5.0, expected_u=37.0, leash_px=10.0)
    assert np.isclose(uv[0], 29.5)


def test_segmentation_competing_arteries_the_track_takes_the_target_side():
    from drake_us.segmentation.centering import TrackedComponentMask

    # Below the bifurcation: the radial artery (left) and the ulnar (right, a little larger),
    # both within the leash, the plan's column between them and nearer the ulnar.
    mask = np.zeros((64, 64), bool)
    mask[30:36, 20:26] = True   # radial, centroid column 22.5, 36 px
    mask[30:37, 36:43] = True   # ulnar, centroid column 39, 49 px
    start = dict(expected_u=34.0, leash_px=20.0)
    _, uv = TrackedComponentMask(mask, (np.nan, np.nan), 5.0, **start)
    assert np.isclose(uv[0], 39.0)                      # no side: the largest
    _, uv = TrackedComponentMask(mask, (np.nan, np.nan), 5.0, target_side=-1, **start)
    assert np.isclose(uv[0], 22.5)
    _, uv = TrackedComponentMask(mask, (np.nan, np.nan), 5.0, target_side=1, **start)
    assert np.isclose(uv[0], 39.0)
    # A blob of under a third of the largest's area does not compete (a speck of noise).
    ulnar_and_speck = mask & (np.arange(64) >= 30)[None, :]
    ulnar_and_speck[30:33, 10:14] = True   # 12 px against the ulnar's 49
    _, uv = TrackedComponentMask(ulnar_and_speck, (np.nan, np.nan), 5.0, target_side=-1, **start)
    assert np.isclose(uv[0], 39.0)


def test_segmentation_a_long_strip_is_not_an_artery_and_never_takes_the_track():
    from drake_us.segmentation.centering import MAX_ARTERY_ELONGATION, ComponentElongation, TrackedComponentMask

    # The artery (round) and, on the target's side, a strip along the image's edge that a network
    # marked (washed look, V5), larger than the artery.
    image = np.zeros((100, 100), np.uint8)
    cv2.circle(image, (60, 40), 6, 1, -1)
    image[10:80, 0:8] = 1
    mask = image > 0
    n, labels = cv2.connectedComponents(image)
    elongation = ComponentElongation(labels, n)
    assert np.sort(elongation)[0] < 1.1 and np.sort(elongation)[1] > MAX_ARTERY_ELONGATION
    for side in (-1, 0):
        _, uv = TrackedComponentMask(mask, (np.nan, np.nan), 10.0, target_side=side)
        assert np.isclose(uv[0], 60.0, atol=0.5)
    # nor does it hold a track that lies on it
    assert TrackedComponentMask(mask, (4.0, 40.0), 10.0) is None
    # A blob compressed to an ellipse of axes 2:1 (more than any simulated artery's) stays one.
    squashed = np.zeros((100, 100), np.uint8)
    cv2.ellipse(squashed, (50, 50), (12, 6), 20, 0, 360, 1, -1)
    assert TrackedComponentMask(squashed > 0, (np.nan, np.nan), 10.0) is not None


def test_segmentation_default_target_side_is_where_the_radial_branch_shows():
    """For every volunteer, in the first 20 mm below the bifurcation, the ulnar artery shows at
    larger image columns than the radial artery under the scan's probe poses (ProbePoses along
    the radial artery, elbow to wrist; the simulator's image frame)."""
    from pydrake.math import RigidTransform, RollPitchYaw

    from drake_us.atlas.anatomy.model import ArmModel
    from drake_us.imaging.config import UltrasoundConfig
    from drake_us.imaging.sweep import ArterySkinPath

    half_width_m = UltrasoundConfig().probe.array_width_m / 2
    X_PI = RigidTransform(RollPitchYaw(np.pi / 2, 0, 0), [-half_width_m, 0.0, 0.0])  # as BModeSimulator
    side = CenteringConfig().target_side
    seen = poses_tried = 0
    for volunteer, elbow_deg in (("V1", 120.0), ("V2", 160.0), ("V3", 140.0), ("V4", 120.0), ("V5", 140.0),
                                 ("V6", 160.0)):
        arm = ArmModel(volunteer, elbow_deg)
        poses = ArterySkinPath(arm, start_m=0.0)
        radial = arm.VesselCenterline("radial", 0.5e-3)[:, :3]
        ulnar = arm.VesselCenterline("ulnar", 0.5e-3)[:, :3]
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(
            np.array([X.translation() for X in poses]), axis=0), axis=1))])
        for X_AP in [X for X, s_k in zip(poses, s) if 2e-3 <= s_k <= 20e-3]:
            poses_tried += 1
            X_IA = (X_AP @ X_PI).inverse()
            x_r, x_u = [(X_IA.rotation().matrix() @ c.T).T + X_IA.translation() for c in (radial, ulnar)]
            # Each vessel where it crosses the image plane (z of I is across it).
            r, u = x_r[np.argmin(np.abs(x_r[:, 2]))], x_u[np.argmin(np.abs(x_u[:, 2]))]
            if 0 <= u[0] <= 2 * half_width_m and u[0] - r[0] > 1e-3:
                seen += 1
            assert np.sign(u[0] - r[0]) == -side or abs(u[0] - r[0]) < 1e-3, (volunteer, elbow_deg, u, r)
    # Both in the image, more than 1 mm apart, in most of these frames.
    assert seen >= 0.8 * poses_tried, (seen, poses_tried)


def test_segmentation_expected_column_is_the_plan_seen_from_the_probe():
    cl = CenteringLaw(CenteringConfig(), X_PI.rotation().matrix(), W, SX)
    x = law.InitialState()
    assert np.isclose(cl.ExpectedColumn(x), W / 2 - 0.5)
    # The probe runs 3 mm beside the plan: the plan, and the artery under it, is 3 mm the other way.
    x[law.BLEND_P] = cl.ErrorInProbe(W / 2 - 0.5 + 20)
    u = cl.ExpectedColumn(x)
    assert np.isclose(u, W / 2 - 0.5 - 20)
    assert np.allclose(cl.ErrorInProbe(u), -x[law.BLEND_P])


def test_segmentation_the_laws_mask_path_keeps_the_plans_leash():
    # A mask given to the law directly is tracked by the segmenter's rules: a blob more than
    # plan_leash_m from the plan's column is another vessel, not the artery.
    config = CenteringConfig()
    cl = CenteringLaw(config, X_PI.rotation().matrix(), W, SX)
    leash_px = config.plan_leash_m / SX
    far = np.zeros((200, W), bool)
    u_far = int(W / 2 + leash_px + 10)
    far[90:110, u_far - 5:u_far + 5] = True
    x, _ = cl.Update(law.InitialState(), 0.0, far)
    assert x[law.LOST] == 1 and not np.isfinite(x[law.TRACK_U])
    near = far.copy()
    near[90:100, int(W / 2) + 10:int(W / 2) + 16] = True
    x, _ = cl.Update(law.InitialState(), 0.0, near)
    assert x[law.LOST] == 0 and abs(x[law.TRACK_U] - (W / 2 + 12.5)) < 1.0


def test_segmentation_the_leash_follows_a_beam_the_planner_turned_within_its_image_plane():
    # The planner turned a steep pose 30 deg back about its y (planning.path.LimitBeamTilt): the
    # artery it was aimed at, 17 mm down the registered beam, now lies 8.5 mm beside the image's
    # centre column, beyond the 8 mm leash around it (the slid scans at 90-100 deg lost the artery
    # so). On the aimed beam, slanted in the image, it is within the leash; a vessel straight
    # under the probe at that depth is not.
    sy = 45e-3 / 256
    config = CenteringConfig()
    cl = CenteringLaw(config, X_PI.rotation().matrix(), W, SX, pixel_spacing_y_m=sy)
    a, depth = np.radians(30.0), 0.017
    b_P = np.array([-np.sin(a), 0.0, np.cos(a)])  # the registered beam in the turned probe
    slope = cl.ExpectedSlope(b_P)
    assert np.isclose(slope, -np.tan(a) * sy / SX)
    assert cl.ExpectedSlope([0.0, 0.0, 1.0]) == 0.0
    assert cl.ExpectedSlope([1.0, 0.0, 0.1]) == 0.0  # not a turn within the image plane
    p_I = X_PI.inverse().rotation().matrix() @ (depth * b_P) + X_PI.inverse().translation()
    u_artery, v = p_I[0] / SX - 0.5, p_I[1] / sy - 0.5
    u_centre = W / 2 - 0.5
    assert (u_centre - u_artery) * SX > config.plan_leash_m
    mask = np.zeros((256, W), bool)
    for u in (u_artery, u_centre):
        mask[int(v) - 6:int(v) + 7, int(u) - 6:int(u) + 7] = True
    rules = law.TrackRules.FromConfig(config, SX)
    where = dict(expected_u=cl.ExpectedColumn(law.InitialState()), leash_px=rules.leash_px)
    found = law.TrackedComponentMask(mask, (np.nan, np.nan), rules.gate_px, expected_slope=slope, **where)
    assert found is not None and abs(found[1][0] - u_artery) < 1.0
    # The column alone (no slope) takes the vessel under the probe instead.
    found = law.TrackedComponentMask(mask, (np.nan, np.nan), rules.gate_px, **where)
    assert found is not None and abs(found[1][0] - u_centre) < 1.0
    # The law's mask path takes the same slope.
    x, _ = cl.Update(law.InitialState(), 0.0, mask, expected_slope=slope)
    assert x[law.LOST] == 0 and abs(x[law.TRACK_U] - u_artery) < 1.0
