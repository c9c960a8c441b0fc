import numpy as np
import pytest
from scipy.spatial import cKDTree

from drake_us.registration.alignment import (AlignSegments, ApplyAlignment, RefineElbowAlongAxes,
                                             SegmentAlignment)
from drake_us.registration.config import RegistrationConfig
from drake_us.registration.evaluation import AtlasSource, MakeCase
from drake_us.registration.register import PrepareSource, PrepareTarget


@pytest.fixture(scope="module")
def aligned():
    config = RegistrationConfig()
    source, _, _ = AtlasSource()
    case = MakeCase("V1", 120.0, seed=0, noise_m=0.0, joint_error_m=0.0)
    pS, _, jS = PrepareSource(source, config)
    pT, nT, jT = PrepareTarget(case.target, config)
    al = AlignSegments(pS, jS, pT, jT, config.alignment, n_T=nT)
    return config, pS, jS, pT, al


def test_same_subject_bent_arm_is_overlaid_by_the_initial_alignment(aligned):
    config, pS, jS, pT, al = aligned
    # Same subject: the scales are one, and the fillet-bent source lies on the target surface.
    for seg in al.values():
        assert np.allclose(seg.scales, 1.0, atol=0.03)
    v, _ = ApplyAlignment(pS, jS, al, bend_radius_m=config.alignment.elbow_bend_radius_m)
    d = cKDTree(pT).query(v[v[:, 2] > 0.05])[0]  # the upper side, well inside the view
    assert np.median(d) < 1.5e-3


def test_elbow_slide_is_recovered_from_the_surface(aligned):
    config, pS, jS, pT, al = aligned
    d = jS["wrist"] - jS["shoulder"]
    d /= np.linalg.norm(d)
    moved = {}
    for seg, shift in (("upperarm", -0.008), ("forearm", 0.010)):
        M = al[seg].M.copy()
        a = M[:3, :3] @ d
        M[:3, 3] += shift * a / np.linalg.norm(a)
        moved[seg] = SegmentAlignment(seg, M, al[seg].scales, al[seg].F_S, al[seg].F_T)
    tree = cKDTree(pT)
    ref = RefineElbowAlongAxes(al, pS, jS, tree, config.alignment)
    back = RefineElbowAlongAxes(moved, pS, jS, tree, config.alignment)
    # The slid maps come back to where the unslid ones settle (the surface's best fit).
    for seg in ("upperarm", "forearm"):
        assert np.linalg.norm(back[seg].M[:3, 3] - ref[seg].M[:3, 3]) < 3e-3
