import dataclasses

import numpy as np
import pytest
from scipy.spatial import cKDTree

from drake_us.registration.alignment import (AlignSegments, ApplyAlignment, RefineElbowAlongAxes,
                                             SegmentAlignment)
from drake_us.registration.config import RegistrationConfig
from drake_us.registration.evaluation import ArmModelOf, AtlasSource, MakeCase
from drake_us.registration.register import PrepareSource, PrepareTarget


@pytest.fixture(scope="module")
def aligned():
    config = RegistrationConfig()
    # The analytic atlas: the same subject's exact skin, so a same-subject overlay is exact.
    source, _, _ = AtlasSource(kind="analytic")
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


def _ElbowAlongAxis(alignments, jS, d, elbow_true):
    """Per segment: signed distance (m) along its mapped axis from the true elbow to where its
    map puts the source's elbow."""
    out = {}
    for seg in ("upperarm", "forearm"):
        M = alignments[seg].M
        a = M[:3, :3] @ d
        out[seg] = float((M[:3, :3] @ jS["elbow"] + M[:3, 3] - elbow_true) @ a / np.linalg.norm(a))
    return out


def test_elbow_slide_is_recovered_from_the_surface(aligned):
    """Segments slid 8 and 10 mm along their axes (a detected elbow a centimetre off) are put
    back to within 5 mm of the volunteer's true elbow (the model's landmark, not the code's own
    answer on the unslid input)."""
    config, pS, jS, pT, al = aligned
    elbow_true = ArmModelOf("V1", 120.0).landmarks_A["elbow"]
    d = jS["wrist"] - jS["shoulder"]
    d /= np.linalg.norm(d)
    moved = {}
    for seg, shift in (("upperarm", -0.008), ("forearm", 0.010)):
        M = al[seg].M.copy()
        a = M[:3, :3] @ d
        M[:3, 3] += shift * a / np.linalg.norm(a)
        moved[seg] = SegmentAlignment(seg, M, al[seg].scales, al[seg].F_S, al[seg].F_T)
    before = _ElbowAlongAxis(moved, jS, d, elbow_true)
    assert min(abs(v) for v in before.values()) > 7e-3  # the slide is there to be undone
    # The slide search is off by default (the joints are placed from the cloud instead).
    cfg = dataclasses.replace(config.alignment, elbow_search_m=0.016)
    back = RefineElbowAlongAxes(moved, pS, jS, cKDTree(pT), cfg)
    after = _ElbowAlongAxis(back, jS, d, elbow_true)
    for seg in ("upperarm", "forearm"):
        assert abs(after[seg]) < 5e-3, (seg, before[seg], after[seg])
