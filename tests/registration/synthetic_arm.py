"""A synthetic arm for the registration tests: two tapered elliptic cylinders lying on a table.

Frame A of CONTRIBUTING.md: +z up, +x from the shoulder towards the elbow, skin resting near z=0.
The elbow bends in the table plane. The path runs on the upper side, offset laterally from the top
with a slow wave, from one third of the upper arm to the wrist; ``PathPoints`` evaluates it at the
same relative positions on any arm, which makes it the ground truth on a bent, rescaled copy.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np


@dc.dataclass
class SyntheticArm:
    elbow_deg: float = 180.0
    upper_len_m: float = 0.30
    fore_len_m: float = 0.26
    # (width, height) semi-axes at the proximal and distal end of each segment, m.
    upper_radii: tuple = ((0.050, 0.042), (0.042, 0.036))
    fore_radii: tuple = ((0.042, 0.034), (0.028, 0.020))
    centre_height_m: float = 0.045

    def _Segments(self):
        sh = np.array([0.0, 0.0, self.centre_height_m])
        d_up = np.array([1.0, 0.0, 0.0])
        el = sh + self.upper_len_m * d_up
        bend = np.deg2rad(180.0 - self.elbow_deg)
        d_fo = np.array([np.cos(bend), np.sin(bend), 0.0])
        wr = el + self.fore_len_m * d_fo
        return (sh, el, d_up, self.upper_len_m, self.upper_radii), (
            el, wr, d_fo, self.fore_len_m, self.fore_radii)

    def Joints(self) -> dict:
        (sh, el, *_), (_, wr, *_) = self._Segments()
        return {"shoulder": sh, "elbow": el, "wrist": wr}

    def _Eval(self, seg, u, phi):
        j0, _, d, L, ((a0, b0), (a1, b1)) = seg
        a = a0 + (a1 - a0) * u
        b = b0 + (b1 - b0) * u
        z = np.array([0.0, 0.0, 1.0])
        e = np.cross(z, d)
        p = j0 + (u * L)[:, None] * d + (a * np.cos(phi))[:, None] * e + (b * np.sin(phi))[:, None] * z
        n = (np.cos(phi) / a)[:, None] * e + (np.sin(phi) / b)[:, None] * z
        return p, n / np.linalg.norm(n, axis=1, keepdims=True)

    def Surface(self, n_points: int, rng, *, visible_only=False, noise_m=0.0):
        """(p, n) skin samples; visible_only keeps the camera-facing (n_z > 0) half."""
        j = self.Joints()
        e = j["elbow"]
        u_ = (j["shoulder"] - e) / np.linalg.norm(j["shoulder"] - e)
        f_ = (j["wrist"] - e) / np.linalg.norm(j["wrist"] - e)
        bis = u_ - f_
        bis /= np.linalg.norm(bis)
        ps, ns = [], []
        for k, seg in enumerate(self._Segments()):
            m = int(n_points * 1.3 * seg[3] / (self.upper_len_m + self.fore_len_m)) + 1
            u = rng.uniform(-0.08 if k == 1 else 0.0, 1.0 if k == 1 else 1.08, m)
            phi = rng.uniform(0, 2 * np.pi, m)
            p, n = self._Eval(seg, u, phi)
            side = (p - e) @ bis
            keep = side > 0 if k == 0 else side <= 0
            ps.append(p[keep])
            ns.append(n[keep])
        p, n = np.concatenate(ps), np.concatenate(ns)
        if visible_only:
            keep = n[:, 2] > 0.0
            p, n = p[keep], n[keep]
        if noise_m > 0:
            p = p + rng.normal(0.0, noise_m, p.shape)
        idx = rng.permutation(len(p))[:n_points]
        return p[idx], n[idx]

    def PathPoints(self, n_points: int = 120, start: float = 1.0 / 3.0,
                   end: float = 1.0) -> np.ndarray:
        """(K, 3) path from ``start`` of the upper arm to ``end`` of the forearm, upper side."""
        segs = self._Segments()
        s0 = start * self.upper_len_m
        total = (self.upper_len_m - s0) + end * self.fore_len_m
        pts = []
        for wi in np.linspace(0.0, 1.0, n_points):
            s = s0 + wi * total
            if s < self.upper_len_m:
                k, u = 0, s / self.upper_len_m
            else:
                k, u = 1, (s - self.upper_len_m) / self.fore_len_m
            wi = (s - self.upper_len_m / 3.0) / (self.upper_len_m * 2 / 3 + self.fore_len_m)
            phi = np.pi / 2 - 0.45 + 0.15 * np.sin(2 * np.pi * wi * 2.0)
            p, _ = self._Eval(segs[k], np.array([u]), np.array([phi]))
            pts.append(p[0])
        return np.array(pts)


def Perturb(joints: dict, rng, magnitude_m: float) -> dict:
    out = {}
    for k, v in joints.items():
        d = rng.normal(size=3)
        out[k] = v + magnitude_m * d / np.linalg.norm(d)
    return out


TARGET_ARM = dict(upper_len_m=0.33, fore_len_m=0.24, upper_radii=((0.055, 0.045), (0.045, 0.040)),
                  fore_radii=((0.045, 0.036), (0.030, 0.022)))


def MakeSyntheticCase(elbow_deg: float = 140.0, seed: int = 0, *, num_target: int = 12000,
                      num_source: int = 20000):
    """``(source ArmCloud, path (K,3), target ArmCloud, truth (M,3))``: a straight source and a
    bent, rescaled, one-sided, noisy target with joints off by 1 cm."""
    from drake_us.registration.register import ArmCloud

    rng = np.random.default_rng(seed)
    src = SyntheticArm()
    pS, nS = src.Surface(num_source, rng)
    tgt = SyntheticArm(elbow_deg=elbow_deg, **TARGET_ARM)
    pT, _ = tgt.Surface(num_target, rng, visible_only=True, noise_m=0.001)
    # The source path stops short of the synthetic arm's cut end (which is at the wrist), as the
    # atlas's stops short of its skin's end: a path point at the very end would be clipped.
    return (ArmCloud(pS, src.Joints(), nS), src.PathPoints(100, end=0.95),
            ArmCloud(pT, Perturb(tgt.Joints(), rng, 0.01)), tgt.PathPoints(3000, start=0.2, end=1.05))
