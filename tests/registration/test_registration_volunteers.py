"""Issue 5's acceptance on the anatomical volunteers (drake_us.registration.evaluation)."""

import pytest

from drake_us.registration.evaluation import AtlasSource, CrossTrack, MakeCase
from drake_us.registration.register import RegisterArm

SUBJECTS = ("V1", "V2", "V3", "V4", "V5", "V6")


@pytest.fixture(scope="module")
def atlas():
    source, path, _ = AtlasSource()
    return source, path


def _Run(atlas, subject, angle):
    source, path = atlas
    case = MakeCase(subject, angle, seed=10 * SUBJECTS.index(subject) + int(angle))
    r = RegisterArm(source, case.target, path)
    assert r.converged, r.message
    return CrossTrack(r.path_T, case.truth), CrossTrack(r.initial_path_T, case.truth)


def test_one_volunteer_meets_the_cross_track_acceptance(atlas):
    e, _ = _Run(atlas, "V2", 120.0)
    assert e.mean() <= 2.0e-3 and e.max() <= 5.0e-3


@pytest.mark.slow
@pytest.mark.parametrize("angle", [120.0, 140.0, 160.0])
@pytest.mark.parametrize("subject", SUBJECTS)
def test_all_volunteers_meet_the_cross_track_acceptance(atlas, subject, angle):
    e, _ = _Run(atlas, subject, angle)
    assert e.mean() <= 2.0e-3, f"mean {e.mean() * 1e3:.2f} mm"
    assert e.max() <= 5.0e-3, f"max {e.max() * 1e3:.2f} mm"
