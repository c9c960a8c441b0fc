"""Writing the posed arm as a Drake patient model: ``patient.sdf`` + per-link meshes.

Two links, ``upperarm`` (shoulder cut to the elbow) and ``forearm`` (elbow to just past the wrist;
the hand is omitted), are welded together; both link frames coincide with the model frame, which is
the arm frame A. Each link has a skin-coloured visual ``.obj`` and a compliant hydroelastic
collision geometry from a structured tetrahedral ``.vtk`` built in tube coordinates (an elliptic
core fan plus concentric layers, swept along the posed axis), so the soft tissue stays non-convex
at a bent elbow, which an ``.obj`` (convex hull for compliant geometry) would not.
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np

from drake_us.errors import DrakeUsError

# Soft tissue (skin over fat and muscle) under an ultrasound probe: ~1e5 Pa effective modulus.
HYDROELASTIC_MODULUS_PA = 1.0e5
HUNT_CROSSLEY_DISSIPATION_S_PER_M = 5.0
FRICTION_COEFFICIENT = 0.3
# Skin-like diffuse colour (RGBA) for colour cameras.
SKIN_RGBA = (0.87, 0.68, 0.57, 1.0)
_TISSUE_DENSITY_KG_PER_M3 = 1060.0


def _PrismTets(v: np.ndarray) -> np.ndarray:
    """Splits prisms (P, 6) = bottom (a0 a1 a2), top (b0 b1 b2) into conforming tets (3P, 4).

    Uses the minimum-vertex-index rule (Dompierre et al. 1999) so that the diagonals chosen on a
    quad face shared by two prisms agree.
    """
    # Rotations/flips of the prism that bring its minimum vertex to slot 0.
    perms = np.array([[0, 1, 2, 3, 4, 5], [1, 2, 0, 4, 5, 3], [2, 0, 1, 5, 3, 4],
                      [3, 5, 4, 0, 2, 1], [4, 3, 5, 1, 0, 2], [5, 4, 3, 2, 1, 0]])
    which = np.argmin(v, axis=1)
    w = v[np.arange(len(v))[:, None], perms[which]]
    v0, v1, v2, v3, v4, v5 = w.T
    first = np.minimum(v1, v5) < np.minimum(v2, v4)
    t_a = np.stack([np.stack([v0, v1, v2, v5], 1), np.stack([v0, v1, v5, v4], 1), np.stack([v0, v4, v5, v3], 1)], 1)
    t_b = np.stack([np.stack([v0, v1, v2, v4], 1), np.stack([v0, v4, v2, v5], 1), np.stack([v0, v4, v5, v3], 1)], 1)
    out = np.where(first[:, None, None], t_a, t_b)
    return out.reshape(-1, 4)


def TetMesh(model, sigma_lo: float, sigma_hi: float, *, step_m: float = 8e-3, num_theta: int = 40,
            layers: tuple[float, ...] = (0.5, 1.0)):
    """Tetrahedral mesh of the limb between two rest arc lengths.

    Returns vertices (V, 3) in A, metres, and positively oriented tets (T, 4) int.
    ``layers`` are the fractions of the skin ellipse at which rings of vertices lie. The defaults
    (~14k tets per segment) keep parsing and context creation near a second: Drake's cost grows
    with the tet count, and the pressure field (proportional to depth) barely needs more layers.
    """
    num_s = max(2, int(math.ceil((sigma_hi - sigma_lo) / step_m)) + 1)
    sigma = np.linspace(sigma_lo, sigma_hi, num_s)
    theta = np.linspace(0.0, 2.0 * np.pi, num_theta, endpoint=False)
    a, b = model.CrossSection(sigma)
    L = len(layers)
    per_station = 1 + L * num_theta
    verts = np.zeros((num_s, per_station, 3))
    verts[:, 0] = model.FromTube(sigma, np.zeros(num_s), np.zeros(num_s))
    for li, f in enumerate(layers):
        S = np.repeat(sigma[:, None], num_theta, 1)
        U = f * a[:, None] * np.sin(theta)[None]
        W = f * b[:, None] * np.cos(theta)[None]
        verts[:, 1 + li * num_theta:1 + (li + 1) * num_theta] = model.FromTube(S, U, W)

    def Idx(i, layer, j):
        return i * per_station + 1 + layer * num_theta + (j % num_theta)

    prisms = []
    i = np.arange(num_s - 1)[:, None]
    j = np.arange(num_theta)[None, :]
    I, J = np.broadcast_arrays(i, j)
    centre0, centre1 = I * per_station, (I + 1) * per_station
    prisms.append(np.stack([centre0, Idx(I, 0, J), Idx(I, 0, J + 1), centre1, Idx(I + 1, 0, J), Idx(I + 1, 0, J + 1)], -1))
    for li in range(L - 1):
        # Each quad cell between two rings splits into two triangles, the same at every station.
        p00, p01 = Idx(I, li, J), Idx(I, li, J + 1)
        p10, p11 = Idx(I, li + 1, J), Idx(I, li + 1, J + 1)
        q00, q01 = Idx(I + 1, li, J), Idx(I + 1, li, J + 1)
        q10, q11 = Idx(I + 1, li + 1, J), Idx(I + 1, li + 1, J + 1)
        prisms.append(np.stack([p00, p10, p11, q00, q10, q11], -1))
        prisms.append(np.stack([p00, p11, p01, q00, q11, q01], -1))
    prisms = np.concatenate([p.reshape(-1, 6) for p in prisms])
    tets = _PrismTets(prisms)
    V = verts.reshape(-1, 3)
    d1, d2, d3 = (V[tets[:, k]] - V[tets[:, 0]] for k in (1, 2, 3))
    vol = np.einsum("ij,ij->i", np.cross(d1, d2), d3)
    if np.any(np.abs(vol) < 1e-15):
        raise DrakeUsError("The tetrahedral mesh of the arm has degenerate elements.")
    neg = vol < 0
    tets[neg] = tets[neg][:, [0, 2, 1, 3]]
    return V, tets


def _Rows(fmt: str, array: np.ndarray) -> str:
    buffer = io.StringIO()
    np.savetxt(buffer, array, fmt=fmt)
    return buffer.getvalue()


def _WriteVtk(path: Path, V: np.ndarray, T: np.ndarray) -> None:
    header = ("# vtk DataFile Version 3.0\ndrake_us arm tetrahedral mesh (metres, frame A)\nASCII\n"
              f"DATASET UNSTRUCTURED_GRID\nPOINTS {len(V)} double\n")
    cells = np.column_stack([np.full(len(T), 4), T])
    path.write_text(header + _Rows("%.7f", V) + f"CELLS {len(T)} {5 * len(T)}\n" + _Rows("%d", cells)
                    + f"CELL_TYPES {len(T)}\n" + "10\n" * len(T))


def _WriteObj(path: Path, V: np.ndarray, F: np.ndarray, N: np.ndarray) -> None:
    F1 = np.repeat(F + 1, 2, axis=1)  # "a//a" pairs: vertex and normal share the index
    path.write_text("# drake_us arm skin (metres, frame A), smooth analytic vertex normals\n"
                    + _Rows("v %.7f %.7f %.7f", V) + _Rows("vn %.6f %.6f %.6f", N)
                    + _Rows("f %d//%d %d//%d %d//%d", F1))


def _Inertial(V: np.ndarray, T: np.ndarray) -> str:
    """SDF <inertial> of the tet mesh as uniform tissue, about the link frame A."""
    p = V[T]
    vol = np.abs(np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0])) / 6.0
    c = p.mean(axis=1)
    mass = _TISSUE_DENSITY_KG_PER_M3 * vol.sum()
    com = (c * vol[:, None]).sum(0) / vol.sum()
    r = c - com
    # Point-mass approximation per tet plus a small isotropic floor keeps the inertia valid.
    Ixx = _TISSUE_DENSITY_KG_PER_M3 * (vol * (r[:, 1] ** 2 + r[:, 2] ** 2)).sum() + 1e-6
    Iyy = _TISSUE_DENSITY_KG_PER_M3 * (vol * (r[:, 0] ** 2 + r[:, 2] ** 2)).sum() + 1e-6
    Izz = _TISSUE_DENSITY_KG_PER_M3 * (vol * (r[:, 0] ** 2 + r[:, 1] ** 2)).sum() + 1e-6
    Ixy = -_TISSUE_DENSITY_KG_PER_M3 * (vol * r[:, 0] * r[:, 1]).sum()
    Ixz = -_TISSUE_DENSITY_KG_PER_M3 * (vol * r[:, 0] * r[:, 2]).sum()
    Iyz = -_TISSUE_DENSITY_KG_PER_M3 * (vol * r[:, 1] * r[:, 2]).sum()
    return (f"<inertial><pose>{com[0]:.6f} {com[1]:.6f} {com[2]:.6f} 0 0 0</pose><mass>{mass:.4f}</mass>"
            f"<inertia><ixx>{Ixx:.6e}</ixx><ixy>{Ixy:.6e}</ixy><ixz>{Ixz:.6e}</ixz>"
            f"<iyy>{Iyy:.6e}</iyy><iyz>{Iyz:.6e}</iyz><izz>{Izz:.6e}</izz></inertia></inertial>")


def WriteDrakeModel(model, out_dir: Path) -> Path:
    """Writes ``patient.sdf``, ``upperarm.obj/.vtk`` and ``forearm.obj/.vtk`` into ``out_dir``.

    Returns the path of ``patient.sdf``. The model frame is A; link ``upperarm`` is the base link
    (a station welds it, or the model frame, to the world at X_WA).
    """
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise DrakeUsError(f"Cannot create the patient model folder {out_dir}: {e.strerror}.") from None
    split = model.l_u  # the elbow, rest arc length
    parts = {"upperarm": (model.sigma_min, split), "forearm": (split, model.sigma_max)}
    links = []
    rgba = " ".join(f"{c:g}" for c in SKIN_RGBA)
    for name, (lo, hi) in parts.items():
        Vs, Fs, Ns = model._TubeSurface(lo, hi, 2.0e-3, 128, flat_caps=True)
        _WriteObj(out_dir / f"{name}.obj", Vs, Fs, Ns)
        Vt, Tt = TetMesh(model, lo, hi)
        _WriteVtk(out_dir / f"{name}.vtk", Vt, Tt)
        links.append(f"""    <link name="{name}">
      {_Inertial(Vt, Tt)}
      <visual name="{name}_visual">
        <geometry><mesh><uri>{name}.obj</uri></mesh></geometry>
        <material><diffuse>{rgba}</diffuse><ambient>{rgba}</ambient></material>
      </visual>
      <collision name="{name}_collision">
        <geometry><mesh><uri>{name}.vtk</uri></mesh></geometry>
        <drake:proximity_properties>
          <drake:compliant_hydroelastic/>
          <drake:hydroelastic_modulus>{HYDROELASTIC_MODULUS_PA:g}</drake:hydroelastic_modulus>
          <drake:hunt_crossley_dissipation>{HUNT_CROSSLEY_DISSIPATION_S_PER_M:g}</drake:hunt_crossley_dissipation>
          <drake:mu_dynamic>{FRICTION_COEFFICIENT:g}</drake:mu_dynamic>
          <drake:mu_static>{FRICTION_COEFFICIENT:g}</drake:mu_static>
        </drake:proximity_properties>
      </collision>
    </link>""")
    sdf = f"""<?xml version="1.0"?>
<!-- Patient arm {model.subject.subject_id} at elbow {model.elbow_deg:g} deg, written by drake_us.atlas.anatomy.
     Model frame = arm frame A (origin on the table below the shoulder joint centre, +x towards the
     elbow, +z up); metres. The hand is omitted (the forearm ends {model.subject.wrist_margin * 1e3:g} mm past the wrist). -->
<sdf version="1.9" xmlns:drake="http://drake.mit.edu">
  <model name="patient">
{chr(10).join(links)}
    <joint name="elbow_weld" type="fixed">
      <parent>upperarm</parent>
      <child>forearm</child>
    </joint>
    <!-- The two segments share the elbow cut face: never let them collide with each other. -->
    <drake:collision_filter_group name="arm_segments">
      <drake:member>upperarm</drake:member>
      <drake:member>forearm</drake:member>
      <drake:ignored_collision_filter_group>arm_segments</drake:ignored_collision_filter_group>
    </drake:collision_filter_group>
  </model>
</sdf>
"""
    path = out_dir / "patient.sdf"
    path.write_text(sdf)
    return path
