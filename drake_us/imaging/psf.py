"""The probe's point-spread function from linear acoustics (the theory behind Field II and MUST).

Everything here is computed once per probe setting, not per frame:

- the pulse-echo spectrum: the transducer's response (a generalised normal window whose -6 dB
  width is the fractional bandwidth, as MUST defines it) times the spectrum of the one-cycle
  excitation; its baseband inverse transform is the axial PSF;
- the two-way lateral beam profile of line-by-line imaging with a fixed transmit focus and dynamic
  receive focusing: at depth z, the line through x_l sees a point at lateral offset dx with
  transmit field H_tx(dx, z; focus F) times receive sensitivity H_rx(dx, z; focus z), each a sum of
  the elements' monochromatic fields (Rayleigh-Sommerfeld, element directivity
  sinc(k w sin(theta) / 2) cos(theta) for a soft baffle), summed coherently over the spectrum;
- the two-way elevation profile of the lens (aperture ``elevation_aperture_m`` focused at
  ``elevation_focus_m``), the same sum over a continuous aperture.

Lengths in metres, frequencies in Hz; lateral offsets along the array (+x of P), depth along the
beam (+z of P).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from drake_us.imaging.config import ProbeConfig


def PulseEchoSpectrum(probe: ProbeConfig, f_Hz: np.ndarray) -> np.ndarray:
    """Pulse-echo amplitude spectrum (real, >= 0) at frequencies f_Hz, peak-normalised."""
    fc = probe.centre_frequency_Hz
    wB = probe.fractional_bandwidth * fc
    p = math.log(126.0) / math.log(2.0 * fc / wB)
    transducer = np.exp(-np.power(np.abs(f_Hz - fc) / (wB / 2.0 / math.log(2.0) ** (1.0 / p)), p))
    # One-cycle windowed sine: sinc(T (w - wc) / 2) - sinc(T (w + wc) / 2) with T = 1 / fc.
    T = 1.0 / fc
    w, wc = 2 * np.pi * f_Hz, 2 * np.pi * fc

    def Sinc(x):
        return np.sinc(x / np.pi)

    excitation = np.abs(Sinc(T * (w - wc) / 2) - Sinc(T * (w + wc) / 2))
    s = transducer * excitation
    return s / s.max()


def SpectrumSamples(probe: ProbeConfig, count: int) -> tuple[np.ndarray, np.ndarray]:
    """``count`` frequencies over the pulse-echo band (where the spectrum > -20 dB) and weights."""
    fc = probe.centre_frequency_Hz
    f = np.linspace(0.05 * fc, 2.5 * fc, 2000)
    s = PulseEchoSpectrum(probe, f)
    band = f[s > 0.1]
    if count == 1:
        return np.array([fc]), np.array([1.0])
    fk = np.linspace(band[0], band[-1], count)
    wk = PulseEchoSpectrum(probe, fk)
    return fk, wk / wk.sum()


def AxialPulseIQ(probe: ProbeConfig, dz_m: float, half_width: int | None = None) -> np.ndarray:
    """Baseband (demodulated at the centre frequency) pulse-echo response along depth, complex.

    Sampled every ``dz_m`` of depth (round trip: t = 2 z / c); peak-normalised, centred.
    """
    c, fc = probe.speed_of_sound_m_s, probe.centre_frequency_Hz
    f = np.linspace(0.0, 3.0 * fc, 4096)
    s = PulseEchoSpectrum(probe, f)
    if half_width is None:
        half_width = int(math.ceil(2.5 * AxialFwhm(probe) / dz_m))
    z = np.arange(-half_width, half_width + 1) * dz_m
    t = 2.0 * z / c
    iq = (s[None, :] * np.exp(2j * np.pi * (f[None, :] - fc) * t[:, None])).sum(axis=1)
    return iq / np.abs(iq).max()


def AxialFwhm(probe: ProbeConfig) -> float:
    """Axial FWHM of the pulse-echo envelope, m."""
    c, fc = probe.speed_of_sound_m_s, probe.centre_frequency_Hz
    f = np.linspace(0.0, 3.0 * fc, 4096)
    s = PulseEchoSpectrum(probe, f)
    z = np.linspace(-1.5e-3, 1.5e-3, 3001) * (9.4e6 / fc)
    env = np.abs((s[None, :] * np.exp(2j * np.pi * (f[None, :] - fc) * (2 * z / c)[:, None])).sum(axis=1))
    return Fwhm(z, env)


def Fwhm(x: np.ndarray, profile: np.ndarray) -> float:
    """Full width at half maximum of a sampled single-peaked profile (linear interpolation)."""
    v = np.abs(np.asarray(profile))
    i = int(np.argmax(v))
    half = 0.5 * v[i]
    lo = i
    while lo > 0 and v[lo - 1] >= half:
        lo -= 1
    hi = i
    while hi < len(v) - 1 and v[hi + 1] >= half:
        hi += 1
    xl = x[lo] if lo == 0 else np.interp(half, [v[lo - 1], v[lo]], [x[lo - 1], x[lo]])
    xr = x[hi] if hi == len(v) - 1 else np.interp(half, [v[hi + 1], v[hi]], [x[hi + 1], x[hi]])
    return float(xr - xl)


def _Apodization(name: str, n: int) -> np.ndarray:
    if name == "hann":
        return np.hanning(n + 2)[1:-1]
    if name == "hamming":
        return np.hamming(n)
    return np.ones(n)


def _ArrayField(x_e, weights, width, x, z, focus_x, focus_z, k):
    """Monochromatic field of elements at x_e (E,) focused at (focus_x, focus_z), at points (x, z).

    x, z: (P,); k: wavenumber; returns (P,) complex. Soft-baffle element directivity.
    """
    dx = x[:, None] - x_e[None, :]
    r = np.sqrt(dx**2 + z[:, None] ** 2)
    sin_t = dx / r
    cos_t = z[:, None] / r
    directivity = np.sinc(k * width * sin_t / 2.0 / np.pi) * cos_t if width > 0 else cos_t
    r_focus = np.sqrt((focus_x - x_e) ** 2 + focus_z**2)
    phase = np.exp(-1j * k * (r - r_focus[None, :]))
    return (weights[None, :] * directivity * phase / np.sqrt(r)).sum(axis=1)


def _Aperture(probe: ProbeConfig, active: int, depth: float | None = None):
    n = probe.num_elements
    x_all = (np.arange(n) - (n - 1) / 2.0) * probe.pitch_m
    if depth is not None and probe.receive_f_number > 0:
        active = int(min(n, max(1, round(depth / probe.receive_f_number / probe.pitch_m))))
    active = n if active <= 0 else min(active, n)
    lo = (n - active) // 2
    return x_all[lo:lo + active]


def LateralProfile(probe: ProbeConfig, z_m: float, dx_m: np.ndarray, *, num_frequencies: int = 7) -> np.ndarray:
    """Two-way lateral response (complex, peak |.| = 1) at depth z_m for lateral offsets dx_m."""
    x_tx = _Aperture(probe, probe.transmit_elements)
    x_rx = _Aperture(probe, probe.receive_elements, z_m)
    w_tx = np.ones(len(x_tx))
    w_rx = _Apodization(probe.receive_apodization, len(x_rx))
    fk, wk = SpectrumSamples(probe, num_frequencies)
    z = np.full(len(dx_m), float(z_m))
    total = np.zeros(len(dx_m), complex)
    for f, w in zip(fk, wk):
        k = 2 * np.pi * f / probe.speed_of_sound_m_s
        # The transmit wave's phase is referred to its geometric arrival at depth z (through the
        # focus), the time at which the beamformer reads the echo of depth z.
        tx = _ArrayField(x_tx, w_tx, probe.element_width_m, dx_m, z, 0.0, probe.transmit_focus_m, k)
        tx *= np.exp(1j * k * (z_m - probe.transmit_focus_m))
        rx = _ArrayField(x_rx, w_rx, probe.element_width_m, dx_m, z, 0.0, float(z_m), k)
        total += w * tx * rx
    return total / np.abs(total).max()


def ElevationProfile(probe: ProbeConfig, z_m: float, dy_m: np.ndarray, *, num_frequencies: int = 5) -> np.ndarray:
    """Two-way elevation response |.| at depth z_m for elevation offsets dy_m, on-axis = 1."""
    y_e = np.linspace(-0.5, 0.5, 33) * probe.elevation_aperture_m
    fk, wk = SpectrumSamples(probe, num_frequencies)
    z = np.full(len(dy_m), float(z_m))
    total = np.zeros(len(dy_m), complex)
    for f, w in zip(fk, wk):
        k = 2 * np.pi * f / probe.speed_of_sound_m_s
        one_way = _ArrayField(y_e, np.ones(len(y_e)), 0.0, dy_m, z, 0.0, probe.elevation_focus_m, k)
        one_way *= np.exp(1j * k * (z_m - probe.elevation_focus_m))
        total += w * one_way**2
    on_axis = np.abs(total[np.argmin(np.abs(dy_m))])
    return np.abs(total) / max(on_axis, 1e-30)


@dataclasses.dataclass
class PsfTables:
    """The PSF sampled on a simulation grid.

    ``axial``: (Ka,) complex axial kernel along depth (spacing dz); ``lateral``: (B, Kl) complex
    lateral kernels, one per depth band, unit energy; ``band_edges``: (B + 1,) row indices of the
    depth bands on the grid; ``elevation``: (B, S) weights of the S elevation slices per band.
    """

    axial: np.ndarray
    lateral: np.ndarray
    band_edges: np.ndarray
    elevation: np.ndarray


def MakePsfTables(probe: ProbeConfig, *, dx_m: float, dz_m: float, num_rows: int, depth_m: float,
                  num_bands: int, slice_offsets_m: np.ndarray, num_frequencies: int = 7) -> PsfTables:
    """PSF tables for a grid of ``num_rows`` rows of ``dz_m`` and lateral spacing ``dx_m``."""
    axial = AxialPulseIQ(probe, dz_m)
    # Kernel half-width: 1.2 mm holds all but 0.1 % of the two-way lateral energy below 2 mm of
    # depth (in the first 2 mm the defocused transmit beam spreads wider; that band is the skin).
    half = int(math.ceil(1.2e-3 / dx_m))
    dx = np.arange(-half, half + 1) * dx_m
    edges = np.round(np.linspace(0, num_rows, num_bands + 1)).astype(int)
    lateral = np.zeros((num_bands, len(dx)), complex)
    elevation = np.zeros((num_bands, len(slice_offsets_m)))
    for b in range(num_bands):
        z = max(((edges[b] + edges[b + 1]) / 2.0) * dz_m, 0.5e-3) * depth_m / (num_rows * dz_m)
        prof = LateralProfile(probe, z, dx, num_frequencies=num_frequencies)
        lateral[b] = prof / np.sqrt((np.abs(prof) ** 2).sum())
        el = ElevationProfile(probe, z, np.asarray(slice_offsets_m, float))
        elevation[b] = el / np.sqrt((el**2).sum())
    return PsfTables(axial=axial, lateral=lateral, band_edges=edges, elevation=elevation)
