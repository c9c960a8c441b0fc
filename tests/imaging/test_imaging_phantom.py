"""The simulator against physics: speckle statistics, the PSF against MUST (pymust), contrast, coherence."""

import numpy as np
import pytest
from scipy import stats

from drake_us.imaging.config import ProbeConfig
from drake_us.imaging.phantom import CYLINDER_CENTRE_M, CYLINDER_DIAMETER_M, MakePhantomSimulator, PhantomFrame
from drake_us.imaging.psf import AxialFwhm, Fwhm, LateralProfile


@pytest.fixture(scope="module")
def phantom():
    sim = MakePhantomSimulator()
    return sim, PhantomFrame(sim, 0.0), PhantomFrame(sim, 0.3e-3)


def _Axes(frame):
    env = frame.envelope
    (dx, dz), (x0, z0) = frame.envelope_spacing_m, frame.envelope_origin_m
    return env, x0 + np.arange(env.shape[1]) * dx, z0 + np.arange(env.shape[0]) * dz


def _CentreX(sim):
    return sim.W * sim.sx / 2.0


def test_envelope_is_sampled_four_times_finer_than_the_psf(phantom):
    sim, frame, _ = phantom
    dx, dz = frame.envelope_spacing_m
    lateral = min(Fwhm(np.linspace(-1e-3, 1e-3, 801), LateralProfile(sim.config.probe, z, np.linspace(-1e-3, 1e-3, 801)))
                  for z in (10e-3, 20e-3, 30e-3))
    assert dx <= lateral / 4 and dz <= AxialFwhm(sim.config.probe) / 4


def test_uniform_speckle_is_rayleigh(phantom):
    sim, frame, _ = phantom
    env, xs, zs = _Axes(frame)
    # Right of the wires, away from the cylinder; rows normalised for the depth's attenuation.
    region = env[(zs > 24e-3) & (zs < 27e-3)][:, (xs > _CentreX(sim) + 6e-3) & (xs < _CentreX(sim) + 17e-3)]
    region = region / np.sqrt((region**2).mean(axis=1, keepdims=True))
    assert region.mean() / region.std() == pytest.approx(1.91, abs=0.1)
    # About one sample per speckle spot (8 x 8 grid steps = 0.2 x 0.23 mm) so they are independent.
    sample = region[::8, ::8].ravel()
    scale = np.sqrt((sample**2).mean() / 2)
    assert stats.kstest(sample, "rayleigh", args=(0, scale)).pvalue > 0.05
    # Partly coherent speckle (Rician, a strong scatterer in every cell) is rejected by the same test.
    other = stats.rice.rvs(1.5, size=sample.size, random_state=np.random.default_rng(0))
    assert stats.kstest(other, "rayleigh", args=(0, np.sqrt((other**2).mean() / 2))).pvalue < 0.05


def _MustTwoWayLateral(probe: ProbeConfig, z: float, dx: np.ndarray) -> float:
    """Lateral FWHM of MUST's transmit x receive RMS pressure fields (full aperture, TX focus)."""
    pymust = pytest.importorskip("pymust")
    p = pymust.utils.Param()
    p.fc, p.pitch, p.kerf, p.width = probe.centre_frequency_Hz, probe.pitch_m, probe.kerf_m, probe.element_width_m
    p.Nelements, p.bandwidth, p.c = probe.num_elements, 100 * probe.fractional_bandwidth, probe.speed_of_sound_m_s
    p.attenuation = 0.0
    X, Z = dx.reshape(1, -1), np.full((1, len(dx)), z)
    tx = np.asarray(pymust.pfield(X, None, Z, pymust.txdelay(0.0, probe.transmit_focus_m, p), p)[0]).ravel()
    rx = np.asarray(pymust.pfield(X, None, Z, pymust.txdelay(0.0, z, p), p)[0]).ravel()
    return Fwhm(dx, tx * rx)


def _MustAxial(probe: ProbeConfig) -> float:
    pymust = pytest.importorskip("pymust")
    from scipy.signal import hilbert

    p = pymust.utils.Param()
    p.fc, p.bandwidth = probe.centre_frequency_Hz, 100 * probe.fractional_bandwidth
    pulse, t = pymust.getpulse(p, 2)
    return Fwhm(t * probe.speed_of_sound_m_s / 2, np.abs(hilbert(pulse)))


@pytest.mark.parametrize("depth", [10e-3, 20e-3, 30e-3])
def test_wire_psf_matches_must(phantom, depth):
    sim, frame, _ = phantom
    env, xs, zs = _Axes(frame)
    rows = np.abs(zs - depth) < 1e-3
    cols = np.abs(xs - _CentreX(sim)) < 1e-3
    sub = env[np.ix_(rows, cols)]
    k, i = np.unravel_index(np.argmax(sub), sub.shape)
    assert abs(zs[rows][k] - depth) < 0.1e-3 and abs(xs[cols][i] - _CentreX(sim)) < 0.1e-3  # the wire
    lateral, axial = Fwhm(xs[cols], sub[k]), Fwhm(zs[rows], sub[:, i])
    ref_lateral = _MustTwoWayLateral(sim.config.probe, depth, np.linspace(-1.5e-3, 1.5e-3, 601))
    ref_axial = _MustAxial(sim.config.probe)
    assert lateral == pytest.approx(ref_lateral, rel=0.25)
    assert axial == pytest.approx(ref_axial, rel=0.25)


def test_anechoic_cylinder_is_25_dB_down_with_a_visible_wall(phantom):
    sim, frame, _ = phantom
    env, xs, zs = _Axes(frame)
    X, Z = np.meshgrid(xs - _CentreX(sim), zs)
    r = np.hypot(X - CYLINDER_CENTRE_M[0], Z - CYLINDER_CENTRE_M[1])
    radius = CYLINDER_DIAMETER_M / 2
    inside = env[r < 0.5 * radius].mean()
    background = env[(r > 2e-3) & (r < 3.5e-3)].mean()
    assert 20 * np.log10(inside / background) <= -25.0
    # The wall: the radial profile climbs from the lumen to the background within 0.5 mm of it.
    edges = np.arange(0.0, 3.0e-3, 0.1e-3)
    prof = np.array([env[(r >= a) & (r < a + 0.1e-3)].mean() for a in edges]) / background
    below, above = prof[edges + 0.05e-3 < radius - 0.25e-3], prof[edges > radius + 0.25e-3]
    assert below.max() < 0.2 and above.min() > 0.6
    assert frame.mask.sum() > 0  # the cylinder is labelled as the target vessel


def test_speckle_is_fixed_in_the_phantom(phantom):
    sim, frame, moved = phantom
    dx = frame.envelope_spacing_m[0]
    s = int(round(0.3e-3 / dx))
    a, b = frame.envelope[:, s:], moved.envelope[:, :-s]
    a, b = a - a.mean(), b - b.mean()
    assert (a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()) >= 0.9
    # Without the shift back the frames do not correlate: the check can fail.
    a, b = frame.envelope - frame.envelope.mean(), moved.envelope - moved.envelope.mean()
    assert (a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()) < 0.5
