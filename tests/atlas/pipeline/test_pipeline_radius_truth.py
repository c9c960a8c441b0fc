"""The atlas radius is the generator's true area-equivalent radius (issue 13).

A volunteer's ``vessels/radial.csv`` is the "MRI" truth that the ultrasound reconstruction's
area-equivalent radius (planes normal to the centerline, 5 mm sub-segments) is held to, within
0.06 mm mean and 0.13 mm per sub-segment; so the pipeline's radius must match the generator's
lumen to a few hundredths of a millimetre. The generator's true section is measured here without
voxels: the anatomy model's own labelling rule (``LabelsAt``) on fine grids in planes normal to
its analytic centerline. Before issue 13 the pipeline's inscribed radius ran 0.90-1.03 mm on V5 at
130 deg (mean 0.98) against a true 1.00 mm.
"""

import numpy as np
import pytest
from scipy import ndimage
from scipy.spatial import cKDTree

from drake_us.atlas.anatomy import LABELS, ArmModel
from drake_us.atlas.pipeline import ExtractCenterline, GridFromAffine


def _TrueAreaEquivalentRadii(model, every_m=10e-3, step_m=0.02e-3):
    """(points (N, 3) m, generator's area-equivalent radii (N,) m) every ``every_m`` along the
    radial artery, from the model's labels on a ``step_m`` grid in the normal plane."""
    ref = model.VesselCenterline("radial_artery", spacing_m=1e-3)
    p = ref[:, :3]
    t = np.gradient(p, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    r = float(ref[0, 3])
    g = np.arange(-1.6 * r, 1.6 * r + step_m / 2, step_m)
    U, V = np.meshgrid(g, g, indexing="ij")
    centre = (len(g) // 2, len(g) // 2)
    # Interior points only: the lumen's ends are caps (and the brachial artery at the bifurcation).
    idx = np.arange(10, len(p) - 10, int(round(every_m / 1e-3)))
    out = []
    for i in idx:
        a = np.cross(t[i], [0.0, 0.0, 1.0])
        a /= np.linalg.norm(a)
        b = np.cross(t[i], a)
        q = p[i] + U[..., None] * a + V[..., None] * b
        lumen = (model.LabelsAt(q.reshape(-1, 3)) == LABELS["radial_artery"]).reshape(U.shape)
        lab, _ = ndimage.label(lumen)
        out.append(np.sqrt(np.count_nonzero(lab == lab[centre]) * step_m ** 2 / np.pi))
    return p[idx], np.array(out)


@pytest.mark.parametrize("subject, elbow_deg", [("V5", 130.0), ("V3", 150.0)])
def test_radial_radius_is_the_generators_area_equivalent_radius(subject, elbow_deg):
    model = ArmModel(subject, elbow_deg)
    p_true, r_true = _TrueAreaEquivalentRadii(model)
    r_model = model.VesselCenterline("radial_artery")[0, 3]
    # The generator's lumen is a round tube of the stated radius all along (the elbow's bend and
    # the skin do not deform it): its true area-equivalent radius is the model's number.
    assert np.all(np.abs(r_true - r_model) < 0.005e-3), (r_true, r_model)

    labels, affine = model.Rasterize(voxel_size_m=0.5e-3)
    grid = GridFromAffine(affine)
    c = ExtractCenterline(labels == LABELS["radial_artery"], grid.h_mm, spacing_mm=1.0)
    p = grid.VToWorld_m(c[:, :3])
    r = c[:, 3] * 1e-3
    # Every true section's nearest centerline point, then the whole centerline against the
    # generator's (constant) radius, and 5 mm sub-segments as the reconstruction compares them.
    dist, nearest = cKDTree(p).query(p_true)
    assert dist.max() < 1e-3
    err_at_true = np.abs(r[nearest] - r_true)
    err = np.abs(r - r_model)
    assert err_at_true.mean() < 0.02e-3, err_at_true.mean()
    assert err.mean() < 0.02e-3, err.mean()
    k = len(r) // 5
    seg = np.abs(r[:5 * k].reshape(k, 5).mean(axis=1) - r_model)
    assert seg.max() < 0.04e-3, seg.max()
    # Not biased to one side (the inscribed radius was 0.02 mm low on average on V5).
    assert abs(np.mean(r) - r_model) < 0.01e-3, np.mean(r)
