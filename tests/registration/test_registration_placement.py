"""Along-arm placement (issue 14): joints placed from the cloud, the pointwise figure, clipping."""

import numpy as np
import pytest

from drake_us.registration.alignment import PlaceJointsFromSurface
from drake_us.registration.atlas_source import ArmModelOf, AtlasSource, SkinTrajectory
from drake_us.registration.config import RegistrationConfig
from drake_us.registration.evaluation import (CrossTrack, MakeCase, MaterialTransfer, Pointwise,
                                             PointwiseTruth, SegmentFraction)
from drake_us.registration.register import ArmCloud, PrepareSource, PrepareTarget, RegisterArm


@pytest.fixture(scope="module")
def analytic():
    return AtlasSource(kind="analytic")


def test_pointwise_truth_of_the_atlas_on_itself_is_its_own_path(analytic):
    _, path, _ = analytic
    m = ArmModelOf("V1", 180.0)
    own = PointwiseTruth(path, m, SkinTrajectory(m, skin=m.SampleSkin(1.0e-3)), m)
    assert Pointwise(path, own).max() < 1.5e-3
    f = SegmentFraction(m, path)
    assert np.all(np.diff(f) > -1e-6) and 0.3 < f[0] < 0.4 and 1.9 < f[-1] < 2.1


def test_pointwise_sees_a_slide_along_the_arm_that_cross_track_does_not(analytic):
    _, path, traj = analytic
    m = ArmModelOf("V1", 180.0)
    own = PointwiseTruth(path, m, traj, m)
    slid = path + np.array([0.01, 0.0, 0.0])  # 1 cm along the straight arm's axis (+x)
    assert np.allclose(Pointwise(slid, own).mean(), 0.01, atol=1.5e-3)


def test_material_transfer_keeps_a_subjects_own_trajectory_and_shows_anatomys_floor(analytic):
    """The atlas subject's trajectory carried through the anatomy's coordinates lands on its own
    trajectory at any elbow angle; on V6 (brachial artery 5 deg further round the arm) it
    cannot: that gap is the floor no skin registration removes."""
    _, path, _ = analytic
    src = ArmModelOf("V1", 180.0)
    assert np.abs(MaterialTransfer(path, src, src) - path).max() < 0.1e-3  # onto the exact skin
    e = CrossTrack(MaterialTransfer(path, src, ArmModelOf("V1", 140.0)),
                   SkinTrajectory(ArmModelOf("V1", 140.0)))
    assert e.mean() < 0.1e-3 and e.max() < 0.5e-3
    e = CrossTrack(MaterialTransfer(path, src, ArmModelOf("V6", 140.0)),
                   SkinTrajectory(ArmModelOf("V6", 140.0)))
    assert e.mean() > 0.5e-3 and e.max() > 2.0e-3


@pytest.mark.parametrize("angle", [120.0, 150.0])
def test_joints_placed_from_the_cloud_beat_the_detected_ones(analytic, angle):
    source, _, _ = analytic
    config = RegistrationConfig()
    pS, _, jS = PrepareSource(source, config)
    case = MakeCase("V3", angle, seed=7, joint_error_m=0.012)
    pT, _, jT = PrepareTarget(case.target, config)
    placed = PlaceJointsFromSurface(pS, jS, pT, jT, config.alignment)
    true = case.model.landmarks_A
    for name, (a, b) in (("shoulder", ("shoulder", "elbow")), ("elbow", ("shoulder", "elbow")),
                         ("wrist", ("elbow", "wrist"))):
        d = true[b] - true[a]
        d /= np.linalg.norm(d)
        err = abs((placed.joints[name] - true[name]) @ d)
        assert err < 5e-3, (name, err, placed.evidence)
    assert placed.evidence["elbow"].startswith("bend")
    assert placed.evidence["wrist"] == "visible end"


@pytest.mark.parametrize("subject,angle", [("V1", 120.0), ("V3", 140.0), ("V5", 160.0)])
def test_an_exact_elbow_stays_where_it_is_on_a_forearm_that_tilts_to_the_table(
        analytic, subject, angle):
    """The segments' lines run on the seen surface, above the joint, and the tapering forearm
    tilts towards the table: the crossing must be compared with the elbow in the arm's plane.
    Read along the tilted 3D axis, the joint's depth showed as a 3-4 mm slide along the forearm
    and moved an exact elbow by 4-14 mm (more the straighter the arm)."""
    source, _, _ = analytic
    config = RegistrationConfig()
    pS, _, jS = PrepareSource(source, config)
    case = MakeCase(subject, angle, seed=7, joint_error_m=0.0)
    pT, _, jT = PrepareTarget(case.target, config)
    placed = PlaceJointsFromSurface(pS, jS, pT, jT, config.alignment)
    assert placed.evidence["elbow"].startswith("bend")
    err = np.linalg.norm(placed.joints["elbow"] - case.model.landmarks_A["elbow"])
    assert err < 2.5e-3, f"elbow moved {err * 1e3:.1f} mm off"


def test_an_elbow_detected_3_cm_off_on_a_little_bent_arm_is_placed_from_the_bend(analytic):
    """The medial-axis detector puts the elbow of arms bent by 20 deg up to 27 mm off along the
    arm; the crossing is good there, and a 25 mm gate threw it away (pointwise 10.4 mm on V4 at
    160 deg in the camera benchmark)."""
    source, _, _ = analytic
    config = RegistrationConfig()
    pS, _, jS = PrepareSource(source, config)
    case = MakeCase("V4", 160.0, seed=3, joint_error_m=0.0)
    true = case.model.landmarks_A
    a = (true["wrist"] - true["shoulder"]) / np.linalg.norm(true["wrist"] - true["shoulder"])
    joints = dict(case.target.joints, elbow=true["elbow"] - 0.03 * a)
    pT, _, jT = PrepareTarget(ArmCloud(case.target.points, joints), config)
    placed = PlaceJointsFromSurface(pS, jS, pT, jT, config.alignment)
    assert placed.evidence["elbow"].startswith("bend"), placed.evidence
    err = np.linalg.norm(placed.joints["elbow"] - true["elbow"])
    assert err < 8e-3, f"elbow {err * 1e3:.1f} mm off"


def test_straight_arm_places_the_elbow_by_the_atlas_proportion(analytic):
    source, _, _ = analytic
    config = RegistrationConfig()
    pS, _, jS = PrepareSource(source, config)
    case = MakeCase("V2", 180.0, seed=2)
    pT, _, jT = PrepareTarget(case.target, config)
    placed = PlaceJointsFromSurface(pS, jS, pT, jT, config.alignment)
    # No bend to read: the elbow goes (mostly) where the atlas's proportion of the shoulder ->
    # wrist length puts it, between the placed ends.
    assert placed.evidence["elbow"] == "proportion"
    true = case.model.landmarks_A
    d = true["wrist"] - true["shoulder"]
    d /= np.linalg.norm(d)
    assert abs((placed.joints["elbow"] - true["elbow"]) @ d) < 5e-3


def test_path_is_clipped_at_the_end_of_the_visible_arm_and_says_so(analytic):
    source, path, _ = analytic
    case = MakeCase("V4", 140.0, seed=5)
    m = case.model
    # The camera sees the forearm only up to 8 cm before the wrist (a sleeve, the view's edge):
    # too far from the detected wrist to be read as the arm's end (joint_end_gate_m), so the
    # wrist stays where it was detected and the path's end is clipped. (A cut within the gate
    # would be taken for the arm's end and the path placed on what is seen.)
    w, e = m.landmarks_A["wrist"], m.landmarks_A["elbow"]
    a = (w - e) / np.linalg.norm(w - e)
    keep = (case.target.points - w) @ a < -0.08
    target = ArmCloud(case.target.points[keep], case.target.joints)
    r = RegisterArm(source, target, path)
    assert r.converged, r.message
    assert r.placement.evidence["wrist"] == "detected"
    assert r.clipped_wrist > 20 and r.clipped_shoulder == 0
    assert "clipped" in r.message and "wrist" in r.message
    assert len(r.path_T) == len(r.kept) == len(path) - r.clipped_wrist
    assert np.all(np.diff(r.kept) == 1) and r.kept[0] == 0
    end = np.percentile((target.points - w) @ a, 99.9)
    assert np.all((r.path_T - w) @ a <= end)


def test_the_bent_volunteer_meets_the_pointwise_bound(analytic):
    source, path, _ = analytic
    case = MakeCase("V6", 140.0, seed=64)
    r = RegisterArm(source, case.target, path)
    assert r.converged, r.message
    own = PointwiseTruth(path[r.kept], ArmModelOf("V1", 180.0), case.truth, case.model)
    e = Pointwise(r.path_T, own)
    assert e.mean() <= 5e-3, f"pointwise mean {e.mean() * 1e3:.2f} mm"
