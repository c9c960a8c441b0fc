"""The articulated, layered arm model in tube coordinates around a posed limb axis.

Geometry (all in arm frame A, metres; see CONTRIBUTING.md's frames glossary). The arm is a left
arm lying palm up on the table: +x runs from the shoulder towards the elbow, +y points to the
medial (ulnar) side, the radial (thumb) side is -y, +z is up (palmar side). Elbow flexion swings
the forearm in the table plane towards +y.

Every tissue is described in *tube coordinates* ``(sigma, u, w)`` around the limb axis:

- ``sigma``: arc length along the **rest** (straight) axis, projected on the table plane, from the
  shoulder joint centre (0) to the wrist joint centre (``l_u + l_f``);
- ``u``: signed horizontal distance from the posed axis curve, +u to the left of the curve
  (medial side);
- ``w``: height above the centre of the elliptic cross-section at ``sigma``. The cross-section
  centre sits at height ``b(sigma)`` (its half-height), so every cross-section touches the table.

Posing changes only the axis curve in the table plane: a straight upper-arm line, a circular arc
of radius ``ELBOW_BEND_RADIUS_M`` replacing the corner at the elbow, a straight forearm line. The
arc spans the rest interval ``[l_u - t, l_u + t]`` (``t = R tan(phi / 2)``), so tissue is
compressed along the axis on the inner side of the bend and stretched on the outer side, and the
tissue stays continuous for any angle. Vessels are curves in the same coordinates, so they bend
with the arm. The joint centres are the corners of the axis polygon, with heights on a straight
line from the shoulder to the wrist (the thinner wrist lies lower), so the 3D angle between
elbow->shoulder and elbow->wrist is exactly the requested elbow angle.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
from scipy.interpolate import PchipInterpolator

from drake_us.atlas.anatomy.labels import ARTERIES, LABELS, VEINS, VESSELS
from drake_us.atlas.anatomy.subjects import GetSubject, SubjectParams
from drake_us.errors import DrakeUsError

# Radius of the circular arc that replaces the axis corner at the elbow, m. It must exceed the
# limb's half-width near the elbow so that tube coordinates stay unique on the inner side.
ELBOW_BEND_RADIUS_M = 0.060
MIN_ELBOW_DEG = 90.0
MAX_ELBOW_DEG = 180.0

_VESSEL_ALIASES = {"radial": "radial_artery", "brachial": "brachial_artery", "ulnar": "ulnar_artery"}


def _EllipseHalfWidth(girth: float, aspect: float) -> float:
    """Half-width a of an ellipse with perimeter ``girth`` and b = aspect * a (Ramanujan II)."""
    q = aspect
    return girth / (math.pi * (3.0 * (1.0 + q) - math.sqrt((3.0 + q) * (1.0 + 3.0 * q))))


class _Profile:
    """A smooth (PCHIP, C1, no overshoot) function of sigma, constant beyond its end knots."""

    def __init__(self, knots: list[tuple[float, float]]):
        x = np.array([k[0] for k in knots], dtype=float)
        y = np.array([k[1] for k in knots], dtype=float)
        self._lo, self._hi = float(x[0]), float(x[-1])
        self._f = PchipInterpolator(x, y, extrapolate=False)

    def __call__(self, sigma):
        return self._f(np.clip(sigma, self._lo, self._hi))


@dataclasses.dataclass(frozen=True)
class _Vessel:
    name: str
    sigma_lo: float
    sigma_hi: float
    angle: _Profile  # rad, angle on the skin ellipse from the top, +u positive
    depth: _Profile  # m, centre depth below skin along the inward normal
    radius: float  # m
    side: float  # veins only: +1 / -1 along the ellipse tangent from their artery
    artery: str | None  # veins only: the artery it accompanies


class ArmModel:
    """One subject's arm posed at ``elbow_deg`` (180 = straight), lying palm up on the table, in A.

    Args:
        subject: a SubjectParams (or a fixed subject id such as "V1").
        elbow_deg: elbow angle between upper arm and forearm, degrees, 90..180.
    """

    def __init__(self, subject: SubjectParams | str, elbow_deg: float):
        if isinstance(subject, str):
            subject = GetSubject(subject)
        if not isinstance(subject, SubjectParams):
            raise DrakeUsError(f"ArmModel needs a SubjectParams or a subject id, got {type(subject).__name__}.")
        subject.Validate()
        try:
            elbow_deg = float(elbow_deg)
        except (TypeError, ValueError):
            raise DrakeUsError(f"The elbow angle must be a number of degrees, got {elbow_deg!r}.") from None
        if not math.isfinite(elbow_deg) or not MIN_ELBOW_DEG <= elbow_deg <= MAX_ELBOW_DEG:
            raise DrakeUsError(
                f"The elbow angle must be between {MIN_ELBOW_DEG:g} and {MAX_ELBOW_DEG:g} degrees, got {elbow_deg}.")
        self.subject = subject
        self.elbow_deg = elbow_deg
        self._BuildProfiles()
        self._BuildPose()
        self._BuildVessels()

    # ----------------------------------------------------------------------------------------
    # Construction.
    def _BuildProfiles(self) -> None:
        s = self.subject
        # Joint-centre heights lie on a line from shoulder to wrist; its slope k shortens the
        # table-plane lengths l_u, l_f a little with respect to the 3D segment lengths.
        a_sh = _EllipseHalfWidth(s.girth_shoulder, s.aspect_upperarm)
        a_wr = _EllipseHalfWidth(s.girth_wrist, s.aspect_wrist)
        z_s, z_w = s.aspect_upperarm * a_sh, s.aspect_wrist * a_wr
        length = s.upperarm_length + s.forearm_length
        dz = z_s - z_w
        self._k = dz / math.sqrt(length**2 - dz**2)
        scale = 1.0 / math.sqrt(1.0 + self._k**2)
        self.l_u = s.upperarm_length * scale
        self.l_f = s.forearm_length * scale
        self._z_shoulder = z_s
        l_u, l_f = self.l_u, self.l_f
        self.sigma_min = -s.shoulder_margin
        self.sigma_max = l_u + l_f + s.wrist_margin
        knots_s = [0.0, 0.45 * l_u, l_u, l_u + 0.30 * l_f, l_u + l_f]
        girths = [s.girth_shoulder, s.girth_upperarm, s.girth_elbow, s.girth_forearm, s.girth_wrist]
        aspects = [s.aspect_upperarm, s.aspect_upperarm, s.aspect_elbow, s.aspect_forearm, s.aspect_wrist]
        half_widths = [_EllipseHalfWidth(g, q) for g, q in zip(girths, aspects)]
        self._a = _Profile(list(zip(knots_s, half_widths)))
        self._q = _Profile(list(zip(knots_s, aspects)))
        self._fat = _Profile([(0.0, s.fat_upperarm), (0.45 * l_u, s.fat_upperarm),
                              (l_u, 0.5 * (s.fat_upperarm + s.fat_forearm)),
                              (l_u + 0.30 * l_f, s.fat_forearm), (l_u + 0.85 * l_f, s.fat_forearm),
                              (l_u + l_f, s.fat_wrist)])
        self._radius_bone_r = _Profile([(l_u, s.radius_bone_radius_elbow), (l_u + l_f, s.radius_bone_radius_wrist)])
        self._ulna_r = _Profile([(l_u, s.ulna_radius_elbow), (l_u + l_f, s.ulna_radius_wrist)])
        # Tube coordinates stay unique on the inner side of the bend only where the limb's
        # half-width is below the bend radius; the bend never reaches further than R (90 deg).
        near_elbow = np.linspace(l_u - ELBOW_BEND_RADIUS_M, l_u + ELBOW_BEND_RADIUS_M, 61)
        if float(np.max(self._a(near_elbow))) >= 0.95 * ELBOW_BEND_RADIUS_M:
            raise DrakeUsError("The limb is too wide near the elbow for the elbow bend radius of the model.")

    def _BuildPose(self) -> None:
        # Turn angle phi of the axis in the table plane such that the 3D joint angle is elbow_deg:
        # with E->S = l_u (-1, 0, k) and E->W = l_f (cos phi, sin phi, -k),
        # cos(elbow) = (-cos(phi) - k^2) / (1 + k^2).
        k2 = self._k**2
        cos_phi = -math.cos(math.radians(self.elbow_deg)) * (1.0 + k2) - k2
        self._phi = math.acos(max(-1.0, min(1.0, cos_phi)))
        self._t = ELBOW_BEND_RADIUS_M * math.tan(0.5 * self._phi)
        if self._t >= 0.8 * min(self.l_u, self.l_f):
            raise DrakeUsError("The segments are too short for this elbow angle.")
        R = ELBOW_BEND_RADIUS_M
        self._arc_start = self.l_u - self._t  # rest sigma where the arc begins
        self._O = np.array([self.l_u - self._t, R])  # arc centre (bend towards +y)
        self._dir_f = np.array([math.cos(self._phi), math.sin(self._phi)])
        self._A2 = np.array([self.l_u, 0.0]) + self._t * self._dir_f

    def _EllipseAB(self, sigma):
        a = self._a(sigma)
        return a, a * self._q(sigma)

    def _BuildVessels(self) -> None:
        s, l_u, l_f = self.subject, self.l_u, self.l_f
        d2r = math.radians
        bif = l_u + s.bifurcation_below_elbow
        end = l_u + l_f + 0.75 * s.wrist_margin
        bif_angle, bif_depth = d2r(4.0), s.brachial_depth_elbow + 1.0e-3
        vessels = {
            "brachial_artery": _Vessel(
                "brachial_artery", 0.0, bif,
                _Profile([(0.0, d2r(s.brachial_angle_proximal_deg)), (0.5 * l_u, d2r(s.brachial_angle_mid_deg)),
                          (l_u - 0.04, d2r(12.0)), (bif, bif_angle)]),
                _Profile([(0.0, s.brachial_depth_mid + 2.0e-3), (0.5 * l_u, s.brachial_depth_mid),
                          (l_u - 0.04, s.brachial_depth_elbow), (bif, bif_depth)]),
                s.brachial_radius, 0.0, None),
            "radial_artery": _Vessel(
                "radial_artery", bif, end,
                _Profile([(bif, bif_angle), (l_u + 0.25 * l_f, d2r(0.6 * s.radial_angle_mid_deg)),
                          (l_u + 0.5 * l_f, d2r(s.radial_angle_mid_deg)), (l_u + l_f, d2r(s.radial_angle_wrist_deg)),
                          (end, d2r(s.radial_angle_wrist_deg))]),
                _Profile([(bif, bif_depth), (l_u + 0.25 * l_f, 0.5 * (bif_depth + s.radial_depth_mid)),
                          (l_u + 0.5 * l_f, s.radial_depth_mid), (l_u + l_f, s.radial_depth_wrist),
                          (end, s.radial_depth_wrist)]),
                s.radial_radius, 0.0, None),
            "ulnar_artery": _Vessel(
                "ulnar_artery", bif, end,
                _Profile([(bif, bif_angle), (l_u + 0.3 * l_f, d2r(0.8 * s.ulnar_angle_mid_deg)),
                          (l_u + 0.6 * l_f, d2r(s.ulnar_angle_mid_deg)), (l_u + l_f, d2r(s.ulnar_angle_wrist_deg)),
                          (end, d2r(s.ulnar_angle_wrist_deg))]),
                _Profile([(bif, bif_depth), (l_u + 0.3 * l_f, s.ulnar_depth_mid + 2.0e-3),
                          (l_u + 0.6 * l_f, s.ulnar_depth_mid), (l_u + l_f, s.ulnar_depth_wrist),
                          (end, s.ulnar_depth_wrist)]),
                s.ulnar_radius, 0.0, None),
        }
        for vein, artery, side in (("brachial_vein", "brachial_artery", 1.0), ("radial_vein", "radial_artery", -1.0),
                                   ("ulnar_vein", "ulnar_artery", 1.0)):
            a = vessels[artery]
            vessels[vein] = _Vessel(vein, a.sigma_lo, a.sigma_hi, a.angle, a.depth,
                                    a.radius * s.vein_radius_ratio, side, artery)
        self._vessels = vessels

    # ----------------------------------------------------------------------------------------
    # Tube coordinates.
    def _AxisXY(self, sigma):
        """Posed axis point (N, 2) and left normal (N, 2) in the table plane at rest arc length sigma."""
        sigma = np.asarray(sigma, dtype=float)
        p = np.zeros(sigma.shape + (2,))
        n = np.zeros(sigma.shape + (2,))
        t, phi, R = self._t, self._phi, ELBOW_BEND_RADIUS_M
        upper = sigma <= self._arc_start
        lower = sigma >= self.l_u + t
        arc = ~(upper | lower)
        p[upper, 0] = sigma[upper]
        n[upper, 1] = 1.0
        if np.any(arc):
            alpha = (sigma[arc] - self._arc_start) / (2.0 * t) * phi
            p[arc, 0] = self._O[0] + R * np.sin(alpha)
            p[arc, 1] = self._O[1] - R * np.cos(alpha)
            n[arc, 0] = -np.sin(alpha)
            n[arc, 1] = np.cos(alpha)
        d = sigma[lower] - (self.l_u + t)
        p[lower] = self._A2 + d[:, None] * self._dir_f
        n[lower] = np.array([-self._dir_f[1], self._dir_f[0]])
        return p, n

    def FromTube(self, sigma, u, w) -> np.ndarray:
        """Points (N, 3) in A from tube coordinates sigma, u, w (each (N,), metres)."""
        sigma, u, w = np.broadcast_arrays(np.asarray(sigma, float), np.asarray(u, float), np.asarray(w, float))
        p, n = self._AxisXY(sigma)
        _, b = self._EllipseAB(sigma)
        xy = p + u[..., None] * n
        return np.concatenate([xy, (b + w)[..., None]], axis=-1)

    def TubeFromXY(self, x, y):
        """Rest arc length sigma and signed offset u (each (N,)) of table-plane points (x, y) in A."""
        x = np.asarray(x, float)
        y = np.asarray(y, float)
        best_d = np.full(x.shape, np.inf)
        sigma = np.zeros(x.shape)
        u = np.zeros(x.shape)
        # Upper-arm line (extends beyond the shoulder).
        tau = np.minimum(x, self._arc_start)
        d = np.hypot(x - tau, y)
        take = d < best_d
        best_d[take], sigma[take], u[take] = d[take], x[take], y[take]
        if self._phi > 1e-9:
            # Elbow arc.
            ox, oy = x - self._O[0], y - self._O[1]
            alpha = np.arctan2(ox, -oy)  # 0 at the arc start, growing towards the forearm
            alpha_c = np.clip(alpha, 0.0, self._phi)
            rho = np.hypot(ox, oy)
            cx = self._O[0] + ELBOW_BEND_RADIUS_M * np.sin(alpha_c)
            cy = self._O[1] - ELBOW_BEND_RADIUS_M * np.cos(alpha_c)
            d = np.hypot(x - cx, y - cy)
            take = d < best_d
            best_d[take] = d[take]
            sigma[take] = self._arc_start + alpha_c[take] / self._phi * 2.0 * self._t
            u[take] = ELBOW_BEND_RADIUS_M - rho[take]
        # Forearm line (extends beyond the wrist).
        rx, ry = x - self._A2[0], y - self._A2[1]
        tau = rx * self._dir_f[0] + ry * self._dir_f[1]
        off = -rx * self._dir_f[1] + ry * self._dir_f[0]
        d = np.hypot(np.maximum(-tau, 0.0), off)
        take = d < best_d
        sigma[take] = self.l_u + self._t + tau[take]
        u[take] = off[take]
        return sigma, u

    # ----------------------------------------------------------------------------------------
    # Public geometry.
    @property
    def landmarks_A(self) -> dict[str, np.ndarray]:
        """Joint centres ``shoulder``, ``elbow``, ``wrist`` (each (3,)) in A, metres."""
        k, z_s = self._k, self._z_shoulder
        elbow_xy = np.array([self.l_u, 0.0])
        wrist_xy = elbow_xy + self.l_f * self._dir_f
        return {
            "shoulder": np.array([0.0, 0.0, z_s]),
            "elbow": np.array([elbow_xy[0], elbow_xy[1], z_s - k * self.l_u]),
            "wrist": np.array([wrist_xy[0], wrist_xy[1], z_s - k * (self.l_u + self.l_f)]),
        }

    def CrossSection(self, sigma):
        """Skin ellipse half-width a and half-height b (each like sigma), metres."""
        return self._EllipseAB(np.asarray(sigma, float))

    # Public views of the tissue layout, for the rasteriser and label queries (rasterize.py).
    def FatThickness(self, sigma):
        """Subcutaneous fat thickness at sigma (like sigma), metres."""
        return self._fat(np.asarray(sigma, float))

    def BoneSections(self, sigma, a, b) -> dict:
        """Bone cross-sections at sigma (skin half-axes a, b there): name -> (radius, centre u,
        centre w, present?) arrays like sigma, metres."""
        return self._Bones(sigma, a, b)

    @property
    def vessel_names(self) -> tuple:
        """Names of the modelled vessels (keys of LABELS)."""
        return tuple(self._vessels)

    def VesselExtent(self, name: str) -> tuple[float, float, float]:
        """(sigma_lo, sigma_hi, lumen radius) of vessel ``name``, metres."""
        v = self._vessels[name]
        return float(v.sigma_lo), float(v.sigma_hi), float(v.radius)

    def VesselCentreUW(self, name: str, sigma):
        """Centre (u, w) of vessel ``name`` in the cross-section at sigma (arrays like sigma)."""
        return self._VesselUW(self._vessels[name], np.asarray(sigma, float))

    def VesselSamples(self, name: str, step_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Centreline samples (N, 3) in A every <= step_m along sigma and their radii (N,)."""
        return self._VesselSamples(name, step_m)

    def _Bones(self, sigma, a, b) -> dict:
        """Bone cross-sections at sigma: name -> (radius, centre u, centre w, present?) arrays."""
        s, l_u, l_f = self.subject, self.l_u, self.l_f
        ones = np.ones_like(sigma)
        return {
            # The humerus ends at the elbow; radius and ulna (olecranon slightly proximal) start there.
            "humerus": (s.humerus_radius * ones, 0.0 * ones, -0.10 * b,
                        (sigma >= self.sigma_min + 3e-3) & (sigma <= l_u + 5e-3)),
            "radius_bone": (self._radius_bone_r(sigma), -0.42 * a, -0.20 * b,
                            (sigma >= l_u + 8e-3) & (sigma <= l_u + l_f + 5e-3)),
            "ulna": (self._ulna_r(sigma), 0.40 * a, -0.25 * b,
                     (sigma >= l_u - 15e-3) & (sigma <= l_u + l_f - 3e-3)),
        }

    def _VesselUW(self, vessel: _Vessel, sigma):
        """Centre (u, w) of ``vessel`` in the cross-section at sigma (arrays like sigma)."""
        art = self._vessels[vessel.artery] if vessel.artery else vessel
        a, b = self._EllipseAB(sigma)
        th = art.angle(sigma)
        dep = art.depth(sigma)
        su, sw = a * np.sin(th), b * np.cos(th)
        nu, nw = np.sin(th) / a, np.cos(th) / b
        nn = np.hypot(nu, nw)
        nu, nw = nu / nn, nw / nn
        cu, cw = su - dep * nu, sw - dep * nw
        if vessel.artery:
            # A companion vein lies beside its artery along the skin, a little deeper.
            offset = art.radius + vessel.radius + self.subject.vein_gap
            tu, tw = nw, -nu  # tangent, pointing towards increasing angle (+u at the top)
            cu = cu + vessel.side * offset * tu - 0.5e-3 * nu
            cw = cw + vessel.side * offset * tw - 0.5e-3 * nw
        return cu, cw

    def _VesselSamples(self, name: str, step_m: float) -> tuple[np.ndarray, np.ndarray]:
        v = self._vessels[name]
        n = max(2, int(math.ceil((v.sigma_hi - v.sigma_lo) / step_m)) + 1)
        sigma = np.linspace(v.sigma_lo, v.sigma_hi, n)
        cu, cw = self._VesselUW(v, sigma)
        return self.FromTube(sigma, cu, cw), np.full(n, v.radius)

    def VesselCenterline(self, name: str, spacing_m: float = 0.5e-3) -> np.ndarray:
        """Analytic centreline (N, 4) ``x, y, z, radius`` of vessel ``name`` in A, metres.

        ``name`` is a vessel label name (``radial_artery``, ``brachial_vein``, ...) or one of the
        short names ``radial``, ``brachial``, ``ulnar`` (arteries). Rows run distal to proximal
        (wrist -> shoulder); ``spacing_m`` is the step in rest arc length.
        """
        key = _VESSEL_ALIASES.get(name, name)
        if key not in self._vessels:
            raise DrakeUsError(f"Unknown vessel {name!r}; expected one of {', '.join(VESSELS)} or radial/brachial/ulnar.")
        if not (math.isfinite(spacing_m) and 1e-5 <= spacing_m <= 0.05):
            raise DrakeUsError(f"The centreline spacing must be 0.01-50 mm, got {spacing_m} m.")
        p, r = self._VesselSamples(key, spacing_m)
        return np.column_stack([p, r])[::-1].copy()

    def _SkinRings(self, sigma, num_theta: int):
        """Skin points (S, T, 3) on rings at sigma (S,), angles (T,) from the top."""
        theta = np.linspace(0.0, 2.0 * np.pi, num_theta, endpoint=False)
        a, b = self._EllipseAB(sigma)
        S = np.repeat(sigma[:, None], num_theta, axis=1)
        U = a[:, None] * np.sin(theta)[None, :]
        Wc = b[:, None] * np.cos(theta)[None, :]
        return self.FromTube(S, U, Wc), theta

    def _SkinNormals(self, sigma, theta):
        """Outward unit normals of the posed skin at (sigma, theta) (same shapes), by differences."""
        h = 1.0e-5

        def P(sg, th):
            a, b = self._EllipseAB(sg)
            return self.FromTube(sg, a * np.sin(th), b * np.cos(th))

        d_s = P(sigma + h, theta) - P(sigma - h, theta)
        d_t = P(sigma, theta + h) - P(sigma, theta - h)
        n = np.cross(d_s, d_t)
        # Orientation: outward is away from the cross-section centre.
        centre = self.FromTube(sigma, np.zeros_like(sigma), np.zeros_like(sigma))
        flip = np.einsum("...i,...i->...", n, P(sigma, theta) - centre) < 0
        n[flip] *= -1.0
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def SampleSkin(self, spacing_m: float = 2.0e-3, *, include_caps: bool = False):
        """Skin points p_AS (N, 3) and outward unit normals n_AS (N, 3) in A, metres.

        Points lie on the analytic skin surface about ``spacing_m`` apart in the posed arm: around
        each cross-section by equal ellipse arc length, and along the limb by equal posed arc
        length of each surface line, so the stretched outer side and the compressed inner side of
        a bent elbow are sampled as densely as the rest. The flat cut faces at the shoulder and
        beyond the wrist are left out unless ``include_caps``.
        """
        if not (math.isfinite(spacing_m) and 2e-4 <= spacing_m <= 0.05):
            raise DrakeUsError(f"The skin sampling spacing must be 0.2-50 mm, got {spacing_m} m.")
        num_s = int(math.ceil((self.sigma_max - self.sigma_min) / spacing_m)) + 1
        sigma = np.linspace(self.sigma_min, self.sigma_max, num_s)
        a, b = self._EllipseAB(sigma)
        perim = math.pi * (3 * (a + b) - np.sqrt((3 * a + b) * (a + 3 * b)))
        counts = np.maximum(8, np.ceil(perim / spacing_m).astype(int))
        # Runs of rings with the same number of points around; each run is resampled on its own.
        starts = np.flatnonzero(np.concatenate([[True], counts[1:] != counts[:-1]]))
        ends = np.concatenate([starts[1:], [num_s]])
        points, normals = [], []
        for i0, i1 in zip(starts, ends):
            lo = sigma[i0]
            last = i1 == num_s
            hi = self.sigma_max if last else sigma[i1]
            theta = self._EqualArcAngles(int(counts[i0]), float(np.mean(self._q(sigma[i0:i1]))))
            dense = np.linspace(lo, hi, max(2, int(math.ceil((hi - lo) / (0.25 * spacing_m))) + 1))
            SG, TH = np.meshgrid(dense, theta, indexing="ij")
            a_, b_ = self._EllipseAB(SG)
            P = self.FromTube(SG, a_ * np.sin(TH), b_ * np.cos(TH))  # (D, T, 3)
            length = np.concatenate([np.zeros((1, len(theta))),
                                     np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=-1), axis=0)])
            # Equal posed arc-length steps along every surface line, all lines at once: each
            # column's cumulative length is offset by column * big so one searchsorted serves all.
            total = length[-1]
            per_col = np.floor(total / spacing_m - (0.0 if last else 1e-9)).astype(int) + 1
            col = np.repeat(np.arange(len(theta)), per_col)
            step = np.arange(len(col)) - np.repeat(np.cumsum(per_col) - per_col, per_col)
            big = 2.0 * float(total.max()) + 1.0
            keys = (length + np.arange(len(theta))[None, :] * big).T.ravel()
            target = step * spacing_m + col * big
            k = np.clip(np.searchsorted(keys, target, side="right"), 1, keys.size - 1)
            k0 = k - 1
            same_col = (k0 // len(dense)) == col
            k0 = np.where(same_col, k0, col * len(dense) + len(dense) - 2)
            k1 = k0 + 1
            frac = np.clip((target - keys[k0]) / np.maximum(keys[k1] - keys[k0], 1e-15), 0.0, 1.0)
            d0, d1 = k0 % len(dense), k1 % len(dense)
            sg_all = dense[d0] + frac * (dense[d1] - dense[d0])
            th_all = theta[col]
            a_, b_ = self._EllipseAB(sg_all)
            points.append(self.FromTube(sg_all, a_ * np.sin(th_all), b_ * np.cos(th_all)))
            normals.append(self._SkinNormals(sg_all, th_all))
        if include_caps:
            for sg, sign in ((self.sigma_min, -1.0), (self.sigma_max, 1.0)):
                pc, nc = self._CapSamples(sg, spacing_m, sign)
                points.append(pc)
                normals.append(nc)
        return np.concatenate(points), np.concatenate(normals)

    @staticmethod
    def _EqualArcAngles(count: int, aspect: float) -> np.ndarray:
        """``count`` ellipse angles (from the top) equally spaced in arc length, b/a = aspect."""
        t = np.linspace(0.0, 2.0 * np.pi, 4097)
        speed = np.hypot(np.cos(t), aspect * np.sin(t))
        arc = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(t))])
        return np.interp(np.arange(count) * arc[-1] / count, arc, t)

    def _CapSamples(self, sigma: float, spacing_m: float, sign: float):
        a, b = self._EllipseAB(np.array(sigma))
        g = np.arange(-a, a + spacing_m, spacing_m)
        h = np.arange(-b, b + spacing_m, spacing_m)
        U, Wc = np.meshgrid(g, h, indexing="ij")
        inside = (U / a) ** 2 + (Wc / b) ** 2 < 1.0
        U, Wc = U[inside], Wc[inside]
        p = self.FromTube(np.full(U.shape, sigma), U, Wc)
        tangent = self.FromTube(np.array([sigma + 1e-5]), [0.0], [0.0]) - self.FromTube(np.array([sigma - 1e-5]), [0.0], [0.0])
        tangent = tangent[0] / np.linalg.norm(tangent[0])
        return p, np.tile(sign * tangent, (len(p), 1))

    def _TubeSurface(self, sigma_lo: float, sigma_hi: float, step_m: float, num_theta: int, *,
                     flat_caps: bool = False):
        """Closed, outward-oriented triangle mesh of the skin between two rest arc lengths.

        Returns vertices (V, 3), triangles (T, 3) and unit vertex normals (V, 3). With
        ``flat_caps`` the cap rims are separate vertices carrying the cap normal (for rendering:
        sharp edges at the cuts); otherwise the mesh is watertight with shared rim vertices.
        """
        num_s = max(2, int(math.ceil((sigma_hi - sigma_lo) / step_m)) + 1)
        sigma = np.linspace(sigma_lo, sigma_hi, num_s)
        rings, theta = self._SkinRings(sigma, num_theta)
        S, T = num_s, num_theta
        SG, TH = np.meshgrid(sigma, theta, indexing="ij")
        verts = [rings.reshape(-1, 3)]
        normals = [self._SkinNormals(SG, TH).reshape(-1, 3)]
        idx = np.arange(S * T).reshape(S, T)
        i0, j0 = np.meshgrid(np.arange(S - 1), np.arange(T), indexing="ij")
        j1 = (j0 + 1) % T
        a, b, c, d = idx[i0, j0], idx[i0 + 1, j0], idx[i0 + 1, j1], idx[i0, j1]
        tris = [np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)]
        count = S * T
        j = np.arange(T)
        for end, sign in ((0, -1.0), (-1, 1.0)):
            sg = sigma[end]
            centre = self.FromTube(np.array([sg]), [0.0], [0.0])
            ahead = self.FromTube(np.array([sg + 1e-5]), [0.0], [0.0]) - self.FromTube(np.array([sg - 1e-5]), [0.0], [0.0])
            n_cap = sign * ahead[0] / np.linalg.norm(ahead[0])
            if flat_caps:
                rim = count + 1 + j
                verts += [centre, rings[end]]
                normals.append(np.tile(n_cap, (T + 1, 1)))
                added = T + 1
            else:
                rim = idx[end, j]
                verts.append(centre)
                normals.append(n_cap[None])
                added = 1
            rim_next = rim[(j + 1) % T]
            fan = np.stack([np.full(T, count), rim, rim_next], -1)
            tris.append(fan if end == 0 else fan[:, ::-1])
            count += added
        V = np.concatenate(verts)
        N = np.concatenate(normals)
        F = np.concatenate(tris).astype(np.int64)
        # Orient outward: a closed mesh has positive signed volume when its normals point out.
        vol = np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6.0
        if vol < 0:
            F = F[:, ::-1].copy()
        return V, F, N

    def SkinMesh(self, step_m: float = 2.0e-3, num_theta: int = 128):
        """Closed skin surface: vertices (V, 3) in A, metres, and outward triangles (T, 3) int."""
        V, F, _ = self._TubeSurface(self.sigma_min, self.sigma_max, step_m, num_theta)
        return V, F

    # ----------------------------------------------------------------------------------------
    # Rasterising and Drake model (implemented in sibling modules).
    def Rasterize(self, voxel_size_m: float = 0.5e-3):
        """Label volume (I, J, K) uint8 (values of LABELS) and its affine (4, 4), mm, in A.

        The affine maps voxel indices (i, j, k) to millimetres in frame A (axis aligned,
        isotropic); a voxel takes the label of its centre.
        """
        from drake_us.atlas.anatomy.rasterize import RasterizeArm

        return RasterizeArm(self, voxel_size_m)

    def _VesselTrees(self, step_m: float = 0.1e-3) -> dict:
        # Cached: label queries come in many small batches (one ultrasound frame each).
        cache = self.__dict__.setdefault("_vessel_tree_cache", {})
        if step_m not in cache:
            from drake_us.atlas.anatomy.rasterize import VesselTrees

            cache[step_m] = VesselTrees(self, step_m)
        return cache[step_m]

    def LabelsAt(self, p_A) -> np.ndarray:
        """Tissue labels (N,) uint8 (values of LABELS) at points p_A (N, 3) in A, metres.

        Exactly the rule Rasterize applies to voxel centres, without building a volume (e.g. for
        sampling an ultrasound image plane).
        """
        from drake_us.atlas.anatomy.rasterize import LabelPoints

        return LabelPoints(self, p_A, self._VesselTrees())

    def WriteDrakeModel(self, out_dir) -> Path:
        """Writes ``patient.sdf`` and its meshes into ``out_dir``; returns the SDF path."""
        from drake_us.atlas.anatomy.drake_model import WriteDrakeModel

        return WriteDrakeModel(self, Path(out_dir))

    def Truth(self) -> dict:
        """Every model parameter and derived pose quantity, JSON-able (metres, degrees)."""
        from drake_us.atlas.anatomy.drake_model import (FRICTION_COEFFICIENT, HUNT_CROSSLEY_DISSIPATION_S_PER_M,
                                                        HYDROELASTIC_MODULUS_PA)

        lm = self.landmarks_A
        return {
            "subject": dataclasses.asdict(self.subject),
            "elbow_deg": self.elbow_deg,
            "frame": "A: origin on the table below the shoulder joint centre, +x shoulder->elbow, +y medial, +z up",
            "table_plane_turn_deg": math.degrees(self._phi),
            "joint_height_slope": self._k,
            "upperarm_length_table_plane_m": self.l_u,
            "forearm_length_table_plane_m": self.l_f,
            "elbow_bend_radius_m": ELBOW_BEND_RADIUS_M,
            "tube_sigma_range_m": [self.sigma_min, self.sigma_max],
            "bifurcation_sigma_m": self.l_u + self.subject.bifurcation_below_elbow,
            "hand": "omitted; the forearm ends wrist_margin past the wrist joint centre",
            "drake_model": {"links": ["upperarm", "forearm"], "split_sigma_m": self.l_u,
                            "hydroelastic_modulus_Pa": HYDROELASTIC_MODULUS_PA,
                            "hunt_crossley_dissipation_s_per_m": HUNT_CROSSLEY_DISSIPATION_S_PER_M,
                            "friction": FRICTION_COEFFICIENT},
            "landmarks_A_m": {k: v.tolist() for k, v in lm.items()},
            "labels": dict(LABELS),
            "vessel_radius_m": {name: v.radius for name, v in self._vessels.items()},
            "arteries": list(ARTERIES),
            "veins": list(VEINS),
        }
