"""Subjects: fixed volunteers differ, random ones are reproducible, bad ids are refused."""

import dataclasses
import itertools

import numpy as np
import pytest

from drake_us.atlas.anatomy import SUBJECT_IDS, ArmModel, GetSubject, RandomSubject, SubjectParams
from drake_us.errors import DrakeUsError

_MEASURES = ("upperarm_length", "forearm_length", "girth_shoulder", "girth_upperarm", "girth_elbow",
             "girth_forearm", "girth_wrist")


def test_six_subjects_v1_is_default():
    assert SUBJECT_IDS == ("V1", "V2", "V3", "V4", "V5", "V6")
    assert GetSubject("V1") == SubjectParams()
    for sid in SUBJECT_IDS:
        s = GetSubject(sid)
        s.Validate()
        assert s.subject_id == sid


@pytest.mark.parametrize("first,second", list(itertools.combinations(SUBJECT_IDS, 2)))
def test_subjects_differ_by_five_percent(first, second):
    a, b = GetSubject(first), GetSubject(second)
    rel = [abs(getattr(a, m) - getattr(b, m)) / min(getattr(a, m), getattr(b, m)) for m in _MEASURES]
    assert max(rel) >= 0.05, (first, second, rel)
    # The same holds for what one measures on the posed models: landmark distances and girths.
    ma, mb = _Measured(ArmModel(a, 140)), _Measured(ArmModel(b, 140))
    assert (np.abs(ma - mb) / np.minimum(ma, mb)).max() >= 0.05, (first, second, ma, mb)


def _Measured(model):
    lm = model.landmarks_A
    upper = np.linalg.norm(lm["elbow"] - lm["shoulder"])
    fore = np.linalg.norm(lm["wrist"] - lm["elbow"])
    sigma = np.array([0.45 * model.l_u, model.l_u + 0.3 * model.l_f, model.l_u + model.l_f])
    a, b = model.CrossSection(sigma)
    girth = np.pi * (3 * (a + b) - np.sqrt((3 * a + b) * (a + 3 * b)))
    return np.concatenate([[upper, fore], girth])


def test_random_subject_reproducible_and_varied():
    assert RandomSubject(3) == RandomSubject(3)
    assert RandomSubject(3) != RandomSubject(4)
    radii = np.array([RandomSubject(seed).radial_radius for seed in range(200)])
    assert 0.85e-3 <= radii.min() and radii.max() <= 1.55e-3
    assert abs(radii.mean() - 1.18e-3) < 0.05e-3
    assert 0.12e-3 < radii.std() < 0.25e-3
    for seed in range(200):
        # Every random subject can be posed over the whole range.
        lm = ArmModel(RandomSubject(seed), 90.0 if seed % 2 else 180.0).landmarks_A
        assert np.isfinite(lm["wrist"]).all()


@pytest.mark.parametrize("bad", ["V7", "v1", "", "atlas"])
def test_unknown_subject_is_refused(bad):
    with pytest.raises(DrakeUsError, match="Unknown subject"):
        GetSubject(bad)
    with pytest.raises(DrakeUsError):
        ArmModel(bad, 140)


@pytest.mark.parametrize("bad", [-1, 1.5, "3", None, True])
def test_bad_seed_is_refused(bad):
    with pytest.raises(DrakeUsError):
        RandomSubject(bad)


def test_invalid_parameters_are_refused():
    with pytest.raises(DrakeUsError):
        dataclasses.replace(GetSubject("V1"), girth_wrist=-0.1).Validate()
    with pytest.raises(DrakeUsError):
        ArmModel(dataclasses.replace(GetSubject("V1"), radial_radius=float("nan")), 140)
