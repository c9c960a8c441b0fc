"""Arm model geometry: posing, landmarks, vessels, skin samples and mesh, truth, bad input."""

import json
import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from drake_us.atlas.anatomy import SUBJECT_IDS, ArmModel, GetSubject, RandomSubject
from drake_us.errors import DrakeUsError


def _Angle(lm):
    e2s, e2w = lm["shoulder"] - lm["elbow"], lm["wrist"] - lm["elbow"]
    return math.degrees(math.acos(np.clip(np.dot(e2s, e2w) / np.linalg.norm(e2s) / np.linalg.norm(e2w), -1.0, 1.0)))


@pytest.mark.parametrize("sid", SUBJECT_IDS)
@pytest.mark.parametrize("elbow_deg", [90.0, 105.0, 120.0, 140.0, 160.0, 175.0, 180.0])
def test_landmark_angle_is_requested_angle(sid, elbow_deg):
    lm = ArmModel(GetSubject(sid), elbow_deg).landmarks_A
    assert abs(_Angle(lm) - elbow_deg) < 1.0
    # Segment lengths are the subject's, whatever the pose.
    s = GetSubject(sid)
    assert np.linalg.norm(lm["elbow"] - lm["shoulder"]) == pytest.approx(s.upperarm_length, abs=1e-9)
    assert np.linalg.norm(lm["wrist"] - lm["elbow"]) == pytest.approx(s.forearm_length, abs=1e-9)
    # Frame A: origin below the shoulder joint centre, +x towards the elbow.
    assert lm["shoulder"][:2] == pytest.approx([0.0, 0.0])
    assert lm["elbow"][0] > 0.2 and abs(lm["elbow"][1]) < 1e-12


@pytest.mark.parametrize("elbow_deg", [90.0, 140.0, 180.0])
def test_skin_rests_on_table_and_joints_lie_inside(elbow_deg):
    model = ArmModel("V1", elbow_deg)
    p, n = model.SampleSkin(2e-3)
    assert p[:, 2].min() == pytest.approx(0.0, abs=1e-6)
    assert p[:, 2].min() > -1e-6
    V, F = model.SkinMesh()
    for name, q in model.landmarks_A.items():
        # Inside the closed skin: a ray straight up crosses the surface an odd number of times.
        assert _RayCrossings(V, F, q) % 2 == 1, name


def _RayCrossings(V, F, q):
    q = np.asarray(q, float) + [3.1e-7, 1.7e-7, 0.0]  # off the mesh's symmetry plane, so no ray grazes an edge
    a, b, c = V[F[:, 0]] - q, V[F[:, 1]] - q, V[F[:, 2]] - q
    # 2D point-in-triangle test of the origin in the xy projection, intersection above q.
    def Cross(p1, p2):
        return p1[:, 0] * p2[:, 1] - p1[:, 1] * p2[:, 0]
    s1, s2, s3 = Cross(a, b), Cross(b, c), Cross(c, a)
    inside = ((s1 > 0) & (s2 > 0) & (s3 > 0)) | ((s1 < 0) & (s2 < 0) & (s3 < 0))
    z = (a[:, 2] + b[:, 2] + c[:, 2]) / 3.0
    return int(np.count_nonzero(inside & (z > 0)))


@pytest.mark.parametrize("bad", [89.9, 180.1, 45.0, float("nan"), float("inf"), "abc", None])
def test_bad_elbow_angle_is_refused(bad):
    with pytest.raises(DrakeUsError):
        ArmModel("V1", bad)


def test_vessel_centrelines_run_wrist_to_shoulder_and_bend_with_arm():
    for elbow_deg in (100.0, 140.0, 180.0):
        model = ArmModel("V2", elbow_deg)
        lm = model.landmarks_A
        radial = model.VesselCenterline("radial")
        brachial = model.VesselCenterline("brachial_artery")
        assert radial.shape[1] == 4 and brachial.shape[1] == 4
        # Distal to proximal.
        assert np.linalg.norm(radial[0, :3] - lm["wrist"]) < np.linalg.norm(radial[-1, :3] - lm["wrist"])
        assert np.linalg.norm(brachial[-1, :3] - lm["shoulder"]) < 0.06
        # The brachial artery ends where the radial starts (the bifurcation).
        assert np.linalg.norm(brachial[0, :3] - radial[-1, :3]) < 1e-9
        # Steps are small and even: the course is continuous across the bend.
        steps = np.linalg.norm(np.diff(radial[:, :3], axis=0), axis=1)
        assert steps.max() < 2.0e-3
        assert radial[:, 3] == pytest.approx(GetSubject("V2").radial_radius)
        assert brachial[:, 3] == pytest.approx(GetSubject("V2").brachial_radius)
    with pytest.raises(DrakeUsError):
        model.VesselCenterline("aorta")


@pytest.mark.parametrize("sid", SUBJECT_IDS)
def test_radial_artery_depth_and_side(sid):
    model = ArmModel(sid, 140.0)
    p_skin, _ = model.SampleSkin(1.0e-3)
    tree = cKDTree(p_skin)
    radial = model.VesselCenterline("radial", spacing_m=1e-3)
    lm = model.landmarks_A
    wrist_i = np.argmin(np.linalg.norm(radial[:, :3] - lm["wrist"], axis=1))
    dist_to_wrist = np.linalg.norm(radial[:, :3] - lm["wrist"], axis=1)
    mid_i = np.argmin(np.abs(dist_to_wrist - 0.5 * GetSubject(sid).forearm_length))
    depth_wrist = tree.query(radial[wrist_i, :3])[0]
    depth_mid = tree.query(radial[mid_i, :3])[0]
    assert 2.0e-3 <= depth_wrist <= 4.0e-3
    assert 8.0e-3 <= depth_mid <= 12.0e-3
    # Radial side (-y in the forearm's own frame): left of the forearm axis is +u, so the radial
    # artery at the wrist lies to the right of the elbow->wrist direction seen from above.
    d = (lm["wrist"][:2] - lm["elbow"][:2]) / np.linalg.norm(lm["wrist"][:2] - lm["elbow"][:2])
    r = radial[wrist_i, :2] - lm["wrist"][:2]
    assert d[0] * r[1] - d[1] * r[0] < -5e-3
    # Faces the camera: above the wrist joint centre.
    assert radial[wrist_i, 2] > lm["wrist"][2] + 5e-3


def test_skin_samples_normals_point_outward():
    model = ArmModel("V3", 120.0)
    p, n = model.SampleSkin(3e-3)
    assert p.shape == n.shape and p.shape[1] == 3 and len(p) > 10_000
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    # Moving a little along the normal leaves the closed skin mesh, a little against it enters.
    V, F = model.SkinMesh()
    rng = np.random.default_rng(0)
    for i in rng.choice(len(p), 30, replace=False):
        if abs(n[i, 2]) < 0.3:
            continue  # the vertical ray test is unreliable on steep walls
        assert _RayCrossings(V, F, p[i] - 2e-3 * n[i]) % 2 == 1
        assert _RayCrossings(V, F, p[i] + 2e-3 * n[i]) % 2 == 0


def test_skin_mesh_is_closed_and_outward():
    model = ArmModel("V1", 90.0)
    V, F = model.SkinMesh()
    edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2)
    vol = np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6.0
    assert 1.0e-3 < vol < 5.0e-3  # an adult arm, shoulder to wrist: about 2-3 litres


def test_truth_is_json_and_complete():
    model = ArmModel(RandomSubject(7), 133.0)
    truth = json.loads(json.dumps(model.Truth()))
    assert truth["elbow_deg"] == 133.0
    assert truth["subject"]["subject_id"] == "R7"
    assert truth["subject"]["radial_radius"] == RandomSubject(7).radial_radius
    assert set(truth["landmarks_A_m"]) == {"shoulder", "elbow", "wrist"}
    assert truth["labels"]["radial_artery"] == 8


@pytest.mark.parametrize("elbow_deg", [90.0, 112.0, 135.0, 158.0, 179.999, 180.0])
@pytest.mark.parametrize("subject", ["V4", "V5", 17, 23])
def test_tube_coordinates_round_trip_inside_the_limb(subject, elbow_deg):
    # Unique tube coordinates everywhere inside the limb, the elbow bend included: posing never
    # folds tissue onto itself.
    model = ArmModel(RandomSubject(subject) if isinstance(subject, int) else subject, elbow_deg)
    rng = np.random.default_rng(1)
    sigma = rng.uniform(model.sigma_min, model.sigma_max, 20_000)
    a, b = model.CrossSection(sigma)
    u = rng.uniform(-1.0, 1.0, sigma.shape) * a
    w = rng.uniform(-1.0, 1.0, sigma.shape) * b
    p = model.FromTube(sigma, u, w)
    sigma2, u2 = model.TubeFromXY(p[:, 0], p[:, 1])
    assert np.abs(sigma2 - sigma).max() < 1e-9
    assert np.abs(u2 - u).max() < 1e-9


@pytest.mark.parametrize("elbow_deg", [90.0, 180.0])
def test_skin_samples_are_evenly_spaced_even_at_the_bend(elbow_deg):
    model = ArmModel("V1", elbow_deg)
    p, _ = model.SampleSkin(2e-3)
    d, _ = cKDTree(p).query(p, k=2)
    nearest = d[:, 1]
    assert 1.0e-3 < np.median(nearest) < 2.1e-3
    # No holes: every point of a much finer sampling has a sample within ~ one spacing.
    fine, _ = model.SampleSkin(0.7e-3)
    gap, _ = cKDTree(p).query(fine)
    assert np.percentile(gap, 99.9) < 2.0e-3
    # Density near the elbow matches the rest of the arm within 30 %.
    lm = model.landmarks_A
    near_elbow = np.linalg.norm(p - lm["elbow"], axis=1) < 0.06
    mid_forearm = np.linalg.norm(p - 0.5 * (lm["elbow"] + lm["wrist"]), axis=1) < 0.06
    ratio = np.median(nearest[near_elbow]) / np.median(nearest[mid_forearm])
    assert 0.7 < ratio < 1.3
