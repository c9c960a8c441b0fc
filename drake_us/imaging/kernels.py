"""The simulator's per-pixel loops, compiled with numba (fused: no temporary images).

Pure functions on arrays; ``bmode.py`` documents what they compute. Hashes are MurmurHash3's 32-bit
finaliser on 64-bit integers masked to 32 bits. The loops release the GIL, so a frame can be
computed on another thread while the plant steps.
"""

from __future__ import annotations

import os

import numba
import numpy as np

# OpenMP is the fastest layer here (about 6 ms a frame less than numba's work queue), but a forked
# child of a process that ran it aborts on its first parallel region. Forked children (a fork
# start method's workers) therefore run the same loops compiled serially.
numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]
_in_forked_child = False


def _MarkForkedChild():
    global _in_forked_child
    _in_forked_child = True


os.register_at_fork(after_in_child=_MarkForkedChild)


def InForkedChild() -> bool:
    """True in a process forked from the one that imported this module (serial loops only)."""
    return _in_forked_child


@numba.njit(cache=True, inline="always")
def _Fmix32(h):
    h &= 0xFFFFFFFF
    h ^= h >> 16
    h = (h * 0x85EBCA6B) & 0xFFFFFFFF
    h ^= h >> 13
    h = (h * 0xC2B2AE35) & 0xFFFFFFFF
    h ^= h >> 16
    return h


@numba.njit(cache=True, inline="always")
def _Cell(value, inv_cell):
    # Two's-complement wrap of the (possibly negative) cell index to 32 bits.
    return np.int64(np.floor(value * inv_cell)) & 0xFFFFFFFF


@numba.njit(cache=True, inline="always")
def _Bilinear(grid, ch, kz, kx, w00, w01, w10, w11):
    return (w00 * grid[ch, kz, kx] + w01 * grid[ch, kz, kx + 1]
            + w10 * grid[ch, kz + 1, kx] + w11 * grid[ch, kz + 1, kx + 1])


def _SourceField(coarse, inv_cell, inv_along, offsets, weights, table_re, table_im, seed,
                echo_amp, spec_amp, phase_re, phase_im, ox, oz, out_re, out_im):
    """Echo sources on the simulation grid (nz, nx), written into out_re / out_im.

    coarse: (4, n, n) tissue coordinates (along, u, w) of the central slice and d(along)/d(elevation)
    on a coarse grid whose corner nodes sit on the grid's corner pixels (bilinear in between), m;
    offsets: (S,) elevation offsets, m; weights: (nz, S) elevation weights; table_re/_im: (T,)
    complex Gaussian table, T a power of two; echo_amp, spec_amp: (H, W) diffuse and specular
    amplitudes on the output grid (nearest-upsampled by ox, oz; specular echoes on the first
    simulation row of each output row); phase_re/_im: (nz,) round-trip phase per row.
    """
    nz, nx = out_re.shape
    n = coarse.shape[1]
    S = offsets.shape[0]
    mask = table_re.shape[0] - 1
    sz = (n - 1) / max(nz - 1, 1)
    sx = (n - 1) / max(nx - 1, 1)
    for k in numba.prange(nz):
        ko = k // oz
        first_row = (k % oz) == 0
        fz = k * sz
        kz = min(int(fz), n - 2)
        az = fz - kz
        for i in range(nx):
            io = i // ox
            a = echo_amp[ko, io]
            sr = 0.0
            si = 0.0
            if a != 0.0:
                fx = i * sx
                kx = min(int(fx), n - 2)
                ax = fx - kx
                w00 = (1 - az) * (1 - ax)
                w01 = (1 - az) * ax
                w10 = az * (1 - ax)
                w11 = az * ax
                along = _Bilinear(coarse, 0, kz, kx, w00, w01, w10, w11)
                u = _Bilinear(coarse, 1, kz, kx, w00, w01, w10, w11)
                w = _Bilinear(coarse, 2, kz, kx, w00, w01, w10, w11)
                d_along = _Bilinear(coarse, 3, kz, kx, w00, w01, w10, w11)
                base = _Fmix32(_Fmix32(_Cell(w, inv_cell) + seed) ^ ((_Cell(u, inv_cell) * 0x9E3779B1) & 0xFFFFFFFF))
                for j in range(S):
                    ia = _Cell(along + offsets[j] * d_along, inv_along)
                    idx = _Fmix32(base ^ ((ia * 0x27D4EB2F) & 0xFFFFFFFF)) & mask
                    wj = weights[k, j]
                    sr += wj * table_re[idx]
                    si += wj * table_im[idx]
                sr *= a
                si *= a
            if first_row:
                s = spec_amp[ko, io]
                if s != 0.0:
                    sr += s * phase_re[k]
                    si += s * phase_im[k]
            out_re[k, i] = sr
            out_im[k, i] = si


def _EnvelopeImage(r, i, noise, offset, noise_rows, coupled_cols, ox, oz, out_env):
    """Adds noise, takes the envelope, blanks uncoupled columns and averages down to (H, W).

    r, i: (nz, nx) IQ; noise: (N,) standard normals; offset: where this frame's noise starts in it;
    noise_rows: (nz,) noise amplitude per row; coupled_cols: (W,) bool; out_env: (H, W).
    Returns nothing; the full-resolution envelope overwrites r.
    """
    nz, nx = r.shape
    H, W = out_env.shape
    n = nz * nx
    for k in numba.prange(nz):
        g = noise_rows[k]
        for c in range(nx):
            j = offset + k * nx + c
            re = r[k, c] + g * noise[j]
            im = i[k, c] + g * noise[j + n]
            r[k, c] = np.sqrt(re * re + im * im) if coupled_cols[c // ox] else 0.0
    scale = 1.0 / (ox * oz)
    for v in numba.prange(H):
        for u in range(W):
            acc = 0.0
            for dk in range(oz):
                for dc in range(ox):
                    acc += r[v * oz + dk, u * ox + dc]
            out_env[v, u] = acc * scale


def _TextureCells(c_along, c_u, c_w, inv_along, inv_across, seed, table):
    """(H, W) value of ``table`` (a power-of-two length) hashed from each pixel's coarse cell."""
    H, W = c_along.shape
    mask = table.shape[0] - 1
    out = np.empty((H, W), np.float32)
    for v in numba.prange(H):
        for u in range(W):
            h = _Fmix32(_Fmix32(_Cell(c_along[v, u], inv_along) + seed)
                        ^ ((_Cell(c_u[v, u], inv_across) * 0x9E3779B1) & 0xFFFFFFFF)
                        ^ ((_Cell(c_w[v, u], inv_across) * 0x85EBCA77) & 0xFFFFFFFF))
            out[v, u] = table[h & mask]
    return out


def _Both(fn, **flags):
    # The serial twin is not cached: numba's cache keys a function by its name, and the two
    # would load each other's code (the parallel one, in the child).
    return (numba.njit(cache=True, parallel=True, nogil=True, **flags)(fn),
            numba.njit(cache=False, nogil=True, **flags)(fn))


_SOURCE_FIELD = _Both(_SourceField, fastmath=True)
_ENVELOPE_IMAGE = _Both(_EnvelopeImage, fastmath=True)
_TEXTURE_CELLS = _Both(_TextureCells)


def SourceField(*args):
    """See ``_SourceField``."""
    return _SOURCE_FIELD[_in_forked_child](*args)


def EnvelopeImage(*args):
    """See ``_EnvelopeImage``."""
    return _ENVELOPE_IMAGE[_in_forked_child](*args)


def TextureCells(*args):
    """See ``_TextureCells``."""
    return _TEXTURE_CELLS[_in_forked_child](*args)
