"""The B-mode simulator: a probe pose on a tissue -> an 8-bit frame and its artery masks.

A convolution simulator in baseband (the method of Bamber & Dickinson 1980 and Gao et al. 2009,
with the PSF from ``psf.py``). For one frame:

1. Contact. Each image column (one beam line) finds where it enters the skin; a lens below the
   undeformed skin presses it in by the penetration delta(x), a column whose lens is more than the
   gel's ``coupling_gap_m`` above the skin sees nothing (black, as a lifted probe edge).
2. Compression. Soft tissue under the lens is displaced along the beam by delta exp(-s / L) (s =
   undeformed depth below the skin, L = ``compression_decay_m``), so image depth z shows the
   tissue whose undeformed depth s solves z = s - delta (1 - exp(-s / L)). Veins flatten about
   their centre with the contact pressure long before arteries (``*_half_collapse_Pa``).
3. Labels of the image plane (the tissue's own rule), vessel walls as a bright ring.
4. Echo sources on a grid ``oversample`` times finer than the image: a complex Gaussian
   scatterer per tissue cell, hashed from the cell's tissue coordinates (so the speckle is fixed in
   the tissue), summed over elevation slices weighted by the lens's elevation profile, scaled by
   each tissue's echogenicity (muscle with a fibre texture); plus specular echoes at boundaries
   (reflection coefficient from the impedances, falling off with the incidence angle).
5. Attenuation along each beam line (two-way, per tissue, shadow behind bone), transmission loss
   at boundaries, time-gain compensation of the reference medium's attenuation.
6. The PSF: the axial pulse along depth, then the depth-dependent two-way lateral beam profile.
7. Envelope, electronic noise, averaging down to the output pixels, log compression over the
   dynamic range to 8 bits.

Frames: the image frame I (origin at the top-left pixel, +x along the array, +y down the beam),
the probe tip P (``X_PI``), the tissue's frame A (``X_AP`` is the probe's pose in it).
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numba
import numpy as np

from pydrake.math import RigidTransform

from drake_us.atlas.anatomy.labels import ARTERIES, VEINS
from drake_us.errors import DrakeUsError
from drake_us.imaging import kernels
from drake_us.imaging.config import UltrasoundConfig, ValidateUltrasoundConfig
from drake_us.imaging.psf import MakePsfTables
from drake_us.imaging.tissue import LABEL_VALUES

# Depth range searched above and below the lens face for the skin, m.
_CONTACT_SEARCH_ABOVE_M = 10.0e-3
_CONTACT_SEARCH_BELOW_M = 1.0e-3
_CONTACT_STEP_M = 0.05e-3
_CONTACT_COLUMN_STRIDE = 4
_TABLE_BITS = 16  # a 512 kB table stays in cache; hashing spreads cells over it


@dataclasses.dataclass
class BModeFrame:
    """One simulated frame.

    ``image`` (H, W) uint8 B-mode; ``labels`` (H, W) uint8 tissue labels in the image plane
    (compressed); ``mask`` (H, W) bool the target vessel where the probe is in contact;
    ``vessel_ids`` (H, W) uint8 every artery's label value there, 0 elsewhere; ``coupled`` (W,)
    bool columns in acoustic contact; ``penetration_m`` (W,) lens depth below the undeformed skin
    (negative: gap); ``envelope`` the linear envelope before TGC
    and compression on the simulation grid (rows = depth) when asked for, with
    ``envelope_spacing_m`` [lateral, axial] and ``envelope_origin_m`` [x0, z0] of sample [0, 0] in I.
    """

    image: np.ndarray
    labels: np.ndarray
    mask: np.ndarray
    vessel_ids: np.ndarray
    coupled: np.ndarray
    penetration_m: np.ndarray
    envelope: np.ndarray | None = None
    envelope_spacing_m: tuple = (0.0, 0.0)
    envelope_origin_m: tuple = (0.0, 0.0)


class BModeSimulator:
    """Simulates frames of one probe setting on one tissue (see the module docstring).

    Args:
        tissue: an object with ``LabelsAt(p_A)`` and ``TissueCoords(p_A)`` (``tissue.py``).
        config: the probe, image, tissue-acoustics and simulator settings.
        X_PI: the image frame in the probe tip (``systems/calibration/X_PI.yaml``); the default
            centres the array on the tip, as the shipped calibration.
        point_targets_A: optional (M, 3) point reflectors (wires running along the elevation) in A,
            with ``point_amplitude`` per grid sample (500: about 40 dB over the speckle on the
            phantom grid, as a nylon wire), for calibration phantoms.
    """

    def __init__(self, tissue, config: UltrasoundConfig | None = None, *, X_PI: RigidTransform | None = None,
                 point_targets_A: np.ndarray | None = None, point_amplitude: float = 500.0):
        self.config = config or UltrasoundConfig()
        ValidateUltrasoundConfig(self.config)
        self.tissue = tissue
        probe, image, sim = self.config.probe, self.config.image, self.config.simulator
        self.W, self.H = int(image.width_px), int(image.height_px)
        self.sx = probe.array_width_m / self.W
        self.sy = image.depth_m / self.H
        self.ox, self.oz = (int(v) for v in sim.oversample)
        self.nx, self.nz = self.W * self.ox, self.H * self.oz
        self.dx, self.dz = self.sx / self.ox, self.sy / self.oz
        if X_PI is None:
            from pydrake.math import RollPitchYaw

            X_PI = RigidTransform(RollPitchYaw(np.pi / 2, 0, 0), [-probe.array_width_m / 2, 0.0, 0.0])
        self.X_PI = X_PI
        n_s = int(sim.elevation_slices)
        self.slice_offsets_m = (np.arange(n_s) - (n_s - 1) / 2) * sim.elevation_slice_spacing_m
        self.psf = MakePsfTables(probe, dx_m=self.dx, dz_m=self.dz, num_rows=self.nz, depth_m=image.depth_m,
                                 num_bands=int(sim.psf_depth_bands), slice_offsets_m=self.slice_offsets_m,
                                 num_frequencies=int(sim.psf_frequencies))
        # Unit-energy axial kernel: muscle speckle has E|IQ|^2 = 1 before gains.
        self._axial = self.psf.axial / np.sqrt((np.abs(self.psf.axial) ** 2).sum())
        rng = np.random.default_rng(int(self.config.tissue.seed))
        table = (rng.standard_normal(1 << _TABLE_BITS) + 1j * rng.standard_normal(1 << _TABLE_BITS)) / np.sqrt(2.0)
        self._table_re = table.real.astype(np.float32)
        self._table_im = table.imag.astype(np.float32)
        self._texture_table = rng.random(1 << 16).astype(np.float32)
        self._seed = (int(self.config.tissue.seed) * 0x9E3779B9 + 1) & 0xFFFFFFFF
        self._BuildAcoustics()
        self._targets_A = None if point_targets_A is None else np.asarray(point_targets_A, float).reshape(-1, 3)
        self._point_amplitude = float(point_amplitude)
        # Pixel centres in I (output and simulation grids).
        self.x_I = (np.arange(self.W) + 0.5) * self.sx
        self.y_I = (np.arange(self.H) + 0.5) * self.sy
        self.xs_I = (np.arange(self.nx) + 0.5) * self.dx
        self.zs_I = (np.arange(self.nz) + 0.5) * self.dz
        f_MHz = probe.centre_frequency_Hz * 1e-6
        # Two-way amplitude TGC of the reference medium on the output rows, nepers.
        self._np_per_m_per_dBcmMHz = 2.0 * f_MHz * 100.0 * math.log(10.0) / 20.0
        self._tgc_rows = np.exp(probe.attenuation_dB_cm_MHz * self._np_per_m_per_dBcmMHz * self.y_I)
        # Thread counts are process-wide. A forked worker leaves them alone: its loops run serially
        # (kernels.InForkedChild) and re-sizing OpenCV's pool there can hang on the parent's.
        threads = max(1, min(int(sim.threads), numba.config.NUMBA_NUM_THREADS))
        if not kernels.InForkedChild():
            if numba.get_num_threads() != threads:
                numba.set_num_threads(threads)
            if cv2.getNumThreads() != threads:
                cv2.setNumThreads(threads)
        k0 = 2 * np.pi * probe.centre_frequency_Hz / probe.speed_of_sound_m_s
        self._phase_re = np.cos(-2 * k0 * self.zs_I).astype(np.float32)
        self._phase_im = np.sin(-2 * k0 * self.zs_I).astype(np.float32)
        self._tgc_rows_f32 = self._tgc_rows.astype(np.float32)[:, None]
        self._tgc_s = np.interp(self.zs_I, self.y_I, self._tgc_rows).astype(np.float32)[:, None]
        self._noise_rows = (self._tgc_s[:, 0] * np.float32(10 ** (-self.config.tissue.noise_floor_dB / 20) / math.sqrt(2)))
        self._noise = rng.standard_normal(4 * self.nx * self.nz, dtype=np.float32)
        self._coarse_n = 33
        # Where each output pixel's centre falls on the coarse grid of tissue coordinates (whose
        # corner nodes sit on the simulation grid's corner pixels).
        to_coarse = (self._coarse_n - 1) / (self.nx - 1), (self._coarse_n - 1) / (self.nz - 1)
        self._texture_map_x, self._texture_map_z = np.meshgrid(
            ((np.arange(self.W) + 0.5) * self.ox - 0.5).astype(np.float32) * np.float32(to_coarse[0]),
            ((np.arange(self.H) + 0.5) * self.oz - 0.5).astype(np.float32) * np.float32(to_coarse[1]))
        rows_band = np.searchsorted(self.psf.band_edges, np.arange(self.nz), side="right") - 1
        self._elevation_rows = np.ascontiguousarray(
            self.psf.elevation[np.clip(rows_band, 0, len(self.psf.elevation) - 1)], dtype=np.float32)

    # ------------------------------------------------------------------------------------------
    def _BuildAcoustics(self) -> None:
        t = self.config.tissue
        self._echo = np.zeros(256, np.float32)
        self._atten = np.zeros(256, np.float32)
        self._imped = np.full(256, 1.6, np.float32)
        for name, acoustics in t.tissues.items():
            if name not in LABEL_VALUES:
                raise DrakeUsError(f"ultrasound config: unknown tissue {name!r} in tissue.tissues.")
            v = LABEL_VALUES[name]
            self._echo[v] = acoustics.echogenicity
            self._atten[v] = acoustics.attenuation_dB_cm_MHz
            self._imped[v] = acoustics.impedance_MRayl
        self._vessel_values = np.array([LABEL_VALUES[n] for n in ARTERIES + VEINS], np.uint8)
        self._artery_values = np.array([LABEL_VALUES[n] for n in ARTERIES], np.uint8)
        self._vein_values = np.array([LABEL_VALUES[n] for n in VEINS], np.uint8)
        self._is_vessel = np.zeros(256, bool)
        self._is_vessel[self._vessel_values] = True
        self._target = LABEL_VALUES[self.config.target_vessel]
        self._muscle = LABEL_VALUES["muscle"]

    def _Points_A(self, X_AP: RigidTransform, x_I: np.ndarray, y_I: np.ndarray, e: float = 0.0) -> np.ndarray:
        """Points (len(y_I), len(x_I), 3) in A of the image-plane grid, offset e along elevation."""
        X_AI = X_AP @ self.X_PI
        R = X_AI.rotation().matrix()
        o = X_AI.translation() + e * (X_AP.rotation().matrix()[:, 1])
        return (o[None, None, :] + x_I[None, :, None] * R[:, 0][None, None, :]
                + y_I[:, None, None] * R[:, 1][None, None, :])

    # ------------------------------------------------------------------------------------------
    def _Contact(self, X_AP: RigidTransform):
        """Penetration delta (W,) of the lens below the undeformed skin per column (negative: gap)."""
        cols = np.arange(0, self.W + _CONTACT_COLUMN_STRIDE - 1, _CONTACT_COLUMN_STRIDE).clip(max=self.W - 1)
        cols = np.unique(cols)
        # Coarse steps down each column, then fine steps inside the step where the skin begins.
        coarse = np.arange(-_CONTACT_SEARCH_ABOVE_M, _CONTACT_SEARCH_BELOW_M + 1e-12, 0.5e-3)
        p = self._Points_A(X_AP, self.x_I[cols], coarse).reshape(-1, 3)
        inside = (self.tissue.LabelsAt(p) != 0).reshape(len(coarse), len(cols))
        hit = inside.any(axis=0)
        first = np.argmax(inside, axis=0)
        start = coarse[np.maximum(first - 1, 0)]
        fine = np.arange(0.0, 0.5e-3 + 1e-12, _CONTACT_STEP_M)
        X_AI = X_AP @ self.X_PI
        R = X_AI.rotation().matrix()
        depth = start[None, :] + fine[:, None]  # (F, C)
        p = (X_AI.translation() + self.x_I[cols][None, :, None] * R[:, 0] + depth[:, :, None] * R[:, 1]).reshape(-1, 3)
        inside_f = (self.tissue.LabelsAt(p) != 0).reshape(len(fine), len(cols))
        entry = np.where(inside_f.any(axis=0), depth[np.argmax(inside_f, axis=0), np.arange(len(cols))], start)
        entry = np.where(first == 0, coarse[0], entry)
        entry[~hit] = np.inf
        # No tissue within reach: a 1 m gap, so interpolated neighbours are out of contact too.
        pen = np.where(np.isfinite(entry), -entry, -1.0)
        return np.interp(np.arange(self.W), cols, pen)

    def _UndeformedDepth(self, delta: np.ndarray, z: np.ndarray | None = None) -> np.ndarray:
        """Undeformed depth below the lens (len(z), len(delta)), m, of image depths z (default: the
        output rows) in columns pressed in by delta (one per column)."""
        L = self.config.tissue.compression_decay_m
        d = np.clip(delta, 0.0, 0.9 * L)[None, :]
        z = (self.y_I if z is None else z)[:, None]
        if not np.any(d > 0):
            return np.broadcast_to(z, (z.shape[0], d.shape[1])).copy()
        # Newton on f(s) = s - d (1 - exp(-s / L)) - z from the first-order guess; f is convex
        # and d / L < 0.9, so three steps reach micrometres.
        s = z + d * (1.0 - np.exp(-z / L))
        for _ in range(3):
            e = np.exp(-s / L)
            s = s - (s - d * (1.0 - e) - z) / (1.0 - d / L * e)
        return s - d

    def _Labels(self, X_AP: RigidTransform, depth_u: np.ndarray) -> np.ndarray:
        """Labels (H, W) at undeformed depths depth_u (H, W) along each column."""
        X_AI = X_AP @ self.X_PI
        R = X_AI.rotation().matrix()
        p = (X_AI.translation()[None, None, :] + self.x_I[None, :, None] * R[:, 0][None, None, :]
             + depth_u[:, :, None] * R[:, 1][None, None, :])
        # Coarse-to-fine: label every 4th pixel, then every pixel of the 4 x 4 blocks next to a
        # block of another label (features thinner than a block, 0.6 mm, are not in the anatomy).
        s = 4
        coarse = self.tissue.LabelsAt(p[s // 2::s, s // 2::s].reshape(-1, 3)).reshape(
            len(range(s // 2, self.H, s)), len(range(s // 2, self.W, s)))
        # A boundary between two coarse samples lies in one of their two blocks; any boundary
        # passes between 4-neighbours somewhere, so those pairs are the blocks to refine.
        pad = np.pad(coarse, 1, mode="edge")
        uniform = np.ones(coarse.shape, bool)
        for di, dj in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            uniform &= pad[1 + di:1 + di + coarse.shape[0], 1 + dj:1 + dj + coarse.shape[1]] == coarse
        labels = np.repeat(np.repeat(coarse, s, axis=0), s, axis=1)[:self.H, :self.W]
        refine = ~np.repeat(np.repeat(uniform, s, axis=0), s, axis=1)[:self.H, :self.W]
        if np.any(refine):
            labels[refine] = self.tissue.LabelsAt(p[refine])
        return labels

    def _VesselShapes(self, labels: np.ndarray, pressure_Pa: float, strain: np.ndarray) -> np.ndarray:
        """Gives each vessel lumen its height under the contact pressure, about its centre.

        The tissue's compression has scaled every lumen along the beam by the local stretch
        ``strain`` (H, W) = dz/ds; a lumen is not tissue, though: a vein (a few mmHg inside)
        flattens with the pressure, an artery (about 90 mmHg) keeps its round shape until the
        pressure nears its own. Each lumen is rescaled from the compressed to its own height.
        """
        t = self.config.tissue
        out = labels
        for values, half in ((self._vein_values, t.vein_half_collapse_Pa),
                             (self._artery_values, t.artery_half_collapse_Pa)):
            k = 1.0 - 0.9 * pressure_Pa / (pressure_Pa + half) if pressure_Pa > 0 else 1.0
            for v in values:
                rows, cols = np.nonzero(labels == v)
                if rows.size == 0:
                    continue
                centre = 0.5 * (rows.min() + rows.max())
                f = k / float(strain[int(round(centre)), int(round(np.mean(cols)))])
                if abs(f - 1.0) < 1e-3:
                    continue
                if out is labels:
                    out = labels.copy()
                ucols = np.unique(cols)
                # Surrounding tissue per column: the label just above the lumen.
                top = np.full(self.W, self.H)
                np.minimum.at(top, cols, rows)
                fill = np.zeros(self.W, np.uint8)
                fill[ucols] = out[np.clip(top[ucols] - 1, 0, self.H - 1), ucols]
                out[rows, cols] = fill[cols]
                # Inverse map: a row of the new lumen shows the old lumen's row centre + d / f.
                half_new = 0.5 * (rows.max() - rows.min() + 1) * f + 1
                new_rows = np.arange(max(0, int(centre - half_new)), min(self.H, int(centre + half_new) + 2))
                src = np.rint(centre + (new_rows - centre) / f).astype(int)
                ok = (src >= 0) & (src < self.H)
                R_, C_ = np.meshgrid(new_rows[ok], ucols, indexing="ij")
                S_ = np.broadcast_to(src[ok][:, None], R_.shape)
                lumen = labels[S_, C_] == v
                out[R_[lumen], C_[lumen]] = v
        return out

    def _WallRing(self, labels: np.ndarray) -> np.ndarray:
        """Pixels (H, W) bool of the vessel walls: a ring of the wall's thickness around each lumen."""
        lumen = self._is_vessel[labels].astype(np.uint8)
        if not lumen.any():
            return np.zeros(labels.shape, bool)
        t = self.config.tissue.vessel_wall_thickness_m
        rx, ry = max(1, int(round(t / self.sx))), max(1, int(round(t / self.sy)))
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * rx + 1, 2 * ry + 1))
        return (cv2.dilate(lumen, kernel) > 0) & (lumen == 0)

    # ------------------------------------------------------------------------------------------
    def _TissueCoordsCoarse(self, X_AP: RigidTransform, delta: np.ndarray) -> np.ndarray:
        """(4, n, n): tissue coordinates (along, u, w) of the central slice and d(along)/d(elevation).

        They vary smoothly over the plane: computed on a coarse n x n grid whose corner nodes are
        the corner pixels of the simulation grid, and interpolated bilinearly where used.
        """
        n = self._coarse_n
        gx = np.linspace(self.xs_I[0], self.xs_I[-1], n)
        gz = np.linspace(self.zs_I[0], self.zs_I[-1], n)
        du = self._UndeformedDepth(np.interp(gx, self.x_I, delta), gz)  # (n, n)
        X_AI = X_AP @ self.X_PI
        R = X_AI.rotation().matrix()
        ey = X_AP.rotation().matrix()[:, 1]
        p = X_AI.translation() + gx[None, :, None] * R[:, 0] + du[:, :, None] * R[:, 1]
        h = 0.2e-3
        c0 = self.tissue.TissueCoords(p.reshape(-1, 3)).reshape(n, n, 3)
        c1 = self.tissue.TissueCoords((p + h * ey).reshape(-1, 3)).reshape(n, n, 3)
        return np.ascontiguousarray(np.concatenate([c0.transpose(2, 0, 1), ((c1[..., 0] - c0[..., 0]) / h)[None]]))

    def _Texture(self, coarse: np.ndarray) -> np.ndarray | None:
        """Muscle-fibre texture (H, W) in [1 - f, 1 + f]: coarse cells elongated along the limb."""
        t = self.config.tissue
        f = t.fibre_texture
        if f <= 0:
            return None
        c = [cv2.remap(np.ascontiguousarray(coarse[k], dtype=np.float32), self._texture_map_x, self._texture_map_z,
                       cv2.INTER_LINEAR) for k in range(3)]
        cells = kernels.TextureCells(c[0], c[1], c[2], 1.0 / t.fibre_cell_along_m, 1.0 / t.fibre_cell_across_m,
                                     self._seed, self._texture_table)
        tex = cv2.GaussianBlur(cells, (0, 0), 1.2)
        # A blurred uniform field has a smaller spread; rescaled to about +-f.
        return np.clip((tex - 0.5) / 0.29 * f * 1.7 + 1.0, 1.0 - f, 1.0 + f)

    def _Convolve(self, re: np.ndarray, im: np.ndarray):
        """Axial then depth-dependent lateral PSF of the source (re, im), each (nz, nx) float32."""
        a = self._axial
        ka_r = a.real.astype(np.float32).reshape(-1, 1)
        ka_i = a.imag.astype(np.float32).reshape(-1, 1)

        def Conv(img, k):
            return cv2.filter2D(img, -1, k, borderType=cv2.BORDER_CONSTANT)

        r = Conv(re, ka_r) - Conv(im, ka_i)
        i = Conv(re, ka_i) + Conv(im, ka_r)
        out_r = np.empty_like(r)
        out_i = np.empty_like(i)
        edges = self.psf.band_edges
        for b in range(len(edges) - 1):
            r0, r1 = edges[b], edges[b + 1]
            kl = self.psf.lateral[b]
            kr = kl.real.astype(np.float32).reshape(1, -1)
            ki = kl.imag.astype(np.float32).reshape(1, -1)
            rb, ib = r[r0:r1], i[r0:r1]
            out_r[r0:r1] = Conv(rb, kr) - Conv(ib, ki)
            out_i[r0:r1] = Conv(rb, ki) + Conv(ib, kr)
        return out_r, out_i

    # ------------------------------------------------------------------------------------------
    def Simulate(self, X_AP: RigidTransform, *, force_N: float | None = None, noise_seed: int = 0,
                 keep_envelope: bool = False) -> BModeFrame:
        """One frame with the probe tip at X_AP (pose of P in the tissue's frame A).

        ``force_N``: contact force along the beam, N (sets the vessels' collapse; default: the
        penetration times ``contact_stiffness_N_m``). ``noise_seed``: seed of the electronic
        noise (e.g. the frame number). A pose off the skin gives a black frame, never an error.
        """
        if not isinstance(X_AP, RigidTransform):
            raise DrakeUsError("the probe pose must be a pydrake RigidTransform.")
        if not np.all(np.isfinite(X_AP.GetAsMatrix4())):
            raise DrakeUsError("the probe pose holds non-finite values.")
        cfg = self.config
        t = cfg.tissue
        delta = self._Contact(X_AP)
        coupled = delta >= -t.coupling_gap_m
        if not coupled.any() and not keep_envelope:
            # The probe in the air: no column is coupled, nothing comes back (every amplitude
            # below would be zeroed); a black frame with empty masks, at a fraction of the cost
            # (the approach and the way home of a scan are all air).
            blank = np.zeros((self.H, self.W), np.uint8)
            return BModeFrame(image=blank, labels=np.zeros((self.H, self.W), np.uint8),
                              mask=np.zeros((self.H, self.W), bool), vessel_ids=blank.copy(),
                              coupled=coupled, penetration_m=delta)
        depth_u = self._UndeformedDepth(np.where(coupled, delta, 0.0))
        if force_N is None:
            force_N = float(t.contact_stiffness_N_m * max(0.0, float(np.max(delta[coupled]))) if coupled.any() else 0.0)
        if not math.isfinite(force_N) or force_N < 0:
            raise DrakeUsError(f"the contact force must be a finite number >= 0 N, got {force_N}.")
        pressure = force_N / t.lens_contact_area_m2 if coupled.any() else 0.0
        labels = self._Labels(X_AP, depth_u)
        coarse = self._TissueCoordsCoarse(X_AP, np.where(coupled, delta, 0.0))
        # The gel fills a coupled column above the skin (a small gap), not air.
        above_skin = (labels == 0) & (np.cumsum(labels != 0, axis=0) == 0)
        L = t.compression_decay_m
        d = np.clip(np.where(coupled, delta, 0.0), 0.0, 0.9 * L)[None, :]
        strain = 1.0 - d / L * np.exp(-(depth_u + d) / L)
        labels = self._VesselShapes(labels, pressure, strain)
        wall = self._WallRing(labels)

        echo = self._echo[labels]
        imped = self._imped[labels]
        atten = self._atten[labels]
        imped[above_skin] = 1.5  # gel
        atten[above_skin] = 0.0
        if wall.any():
            # The wall's impedance makes its reflection coefficient against blood the configured one.
            echo[wall] = t.vessel_wall_echogenicity
            r = t.vessel_wall_reflection
            imped[wall] = self._imped[self._target] * (1 + r) / (1 - r)
        tex = self._Texture(coarse)
        if tex is not None:
            muscle = labels == self._muscle
            echo[muscle] *= tex[muscle]

        # Specular echoes and transmission along each beam line (rows), on the output grid.
        R = np.zeros_like(imped)
        R[1:] = (imped[1:] - imped[:-1]) / (imped[1:] + imped[:-1])
        smooth = cv2.GaussianBlur(imped, (0, 0), 1.0)
        gy = cv2.Sobel(smooth, cv2.CV_32F, 0, 1)
        gx = cv2.Sobel(smooth, cv2.CV_32F, 1, 0)
        cos = np.abs(gy) / np.sqrt(gy * gy + gx * gx + np.float32(1e-12))
        spec = np.float32(t.specular_gain) * np.abs(R) * cos**t.specular_angle_power
        transmit = np.cumprod(1.0 - R * R, axis=0)
        loss = np.cumsum(atten, axis=0) * np.float32(self.sy * self._np_per_m_per_dBcmMHz)
        amp = (transmit * np.exp(-loss) * self._tgc_rows_f32).astype(np.float32)
        amp[:, ~coupled] = 0.0

        # Sources on the simulation grid: diffuse scatterers hashed from the tissue coordinates of
        # each elevation slice, and specular echoes coherent at the boundary's depth.
        re = np.empty((self.nz, self.nx), np.float32)
        im = np.empty((self.nz, self.nx), np.float32)
        kernels.SourceField(coarse, 1.0 / t.scatterer_cell_m, 1.0 / t.scatterer_cell_along_m,
                            self.slice_offsets_m, self._elevation_rows, self._table_re, self._table_im,
                            self._seed, np.ascontiguousarray(echo * amp), np.ascontiguousarray(spec * amp),
                            self._phase_re, self._phase_im, self.ox, self.oz, re, im)
        if self._targets_A is not None:
            pt = self._PointTargets(X_AP, self._elevation_rows) * cv2.resize(amp, (self.nx, self.nz),
                                                                              interpolation=cv2.INTER_LINEAR)
            re += pt.real
            im += pt.imag
        r, i = self._Convolve(re, im)
        # Electronic noise enters before the TGC, so it grows with depth on the image: a slice of
        # a stored bank of normals at a per-frame offset.
        n = r.size
        off = int(np.random.default_rng([int(noise_seed) & 0x7FFFFFFF, 12345]).integers(0, self._noise.size - 2 * n))
        out = np.empty((self.H, self.W), np.float32)
        kernels.EnvelopeImage(r, i, self._noise, off, self._noise_rows, coupled, self.ox, self.oz, out)
        env = r  # EnvelopeImage left the full-resolution envelope here
        # Muscle speckle (E|IQ|^2 = 1, mean envelope sqrt(pi)/2) sits at speckle_level_dB.
        db = 20.0 * np.log10(np.maximum(out, 1e-12) / (math.sqrt(math.pi) / 2)) + t.speckle_level_dB + t.gain_dB
        dr = cfg.image.dynamic_range_dB
        image = np.clip((db + dr) / dr * 255.0, 0, 255).astype(np.uint8)
        vessel_ids = np.where(np.isin(labels, self._artery_values), labels, 0).astype(np.uint8)
        # What a column without contact shows is nothing: its truth masks are empty too.
        vessel_ids[:, ~coupled] = 0
        mask = (labels == self._target) & coupled[None, :]
        frame = BModeFrame(image=image, labels=labels, mask=mask, vessel_ids=vessel_ids,
                           coupled=coupled, penetration_m=delta)
        if keep_envelope:
            frame.envelope = (env / self._tgc_s).astype(np.float32)
            frame.envelope_spacing_m = (self.dx, self.dz)
            frame.envelope_origin_m = (0.5 * self.dx, 0.5 * self.dz)
        return frame

    def _PointTargets(self, X_AP: RigidTransform, elev_w: np.ndarray) -> np.ndarray:
        """Wires along the elevation, splatted bilinearly onto the simulation grid."""
        X_IA = (X_AP @ self.X_PI).inverse()
        p_I = (X_IA.rotation().matrix() @ self._targets_A.T).T + X_IA.translation()
        out = np.zeros((self.nz, self.nx), np.complex64)
        k0 = 2 * np.pi * self.config.probe.centre_frequency_Hz / self.config.probe.speed_of_sound_m_s
        for x, z, _ in p_I:
            fx, fz = x / self.dx - 0.5, z / self.dz - 0.5
            i0, k0i = int(math.floor(fx)), int(math.floor(fz))
            ax, az = fx - i0, fz - k0i
            if not (0 <= i0 < self.nx - 1 and 0 <= k0i < self.nz - 1):
                continue
            a = self._point_amplitude * math.sqrt(float((elev_w[k0i] ** 2).sum())) * np.exp(-2j * k0 * z)
            out[k0i, i0] += a * (1 - ax) * (1 - az)
            out[k0i, i0 + 1] += a * ax * (1 - az)
            out[k0i + 1, i0] += a * (1 - ax) * az
            out[k0i + 1, i0 + 1] += a * ax * az
        return out
