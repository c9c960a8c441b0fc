"""Pose interpolation, compounding, hole filling and cross-sections on small exact cases."""

import numpy as np
import pytest

from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.common.eigen_geometry import Quaternion

from drake_us.reconstruction import compounding, geometry
from drake_us.reconstruction.config import LoadReconstructionConfig, ReconstructionConfig
from drake_us.reconstruction.poses import InterpolatePoseRows, RowsToMatrices


def _Row(X: RigidTransform):
    q = X.rotation().ToQuaternion()
    return [*X.translation(), q.w(), q.x(), q.y(), q.z()]


def test_interpolation_slerps_rotations_and_lerps_translations():
    X0 = RigidTransform(RollPitchYaw(0.1, 0.2, 0.3), [0.0, 0.0, 0.0])
    X1 = RigidTransform(RollPitchYaw(0.1, 0.2, 0.3 + 0.8), [0.01, -0.02, 0.03])
    rows = np.array([_Row(X0), _Row(X1)])
    rows[1, 3:] *= -1  # the same rotation with the other sign: the short arc must still be taken
    valid, q = InterpolatePoseRows(np.array([1.0, 2.0]), rows, np.array([0.5, 1.0, 1.25, 2.0, 2.5]))
    assert valid.tolist() == [False, True, True, True, False]
    np.testing.assert_allclose(q[2, :3], [0.0025, -0.005, 0.0075])
    expected = Quaternion(rows[0, 3:]).slerp(0.25, Quaternion(-rows[1, 3:]))
    R = RowsToMatrices(q[2:3])[0, :3, :3]
    np.testing.assert_allclose(R, RotationOf(expected), atol=1e-12)
    np.testing.assert_allclose(RowsToMatrices(q[3:4])[0], X1.GetAsMatrix4(), atol=1e-12)


def RotationOf(q: Quaternion):
    from pydrake.math import RotationMatrix

    return RotationMatrix(q).matrix()


def test_compounding_puts_pixels_at_their_positions_and_fills_between_frames():
    # Two 4 x 4 px frames 0.4 mm apart along x of B, pixels 0.1 mm, image plane = y-z of B.
    X_BI = np.tile(np.eye(4), (2, 1, 1))
    R = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # x_I -> y_B, y_I -> z_B
    X_BI[:, :3, :3] = R
    X_BI[1, 0, 3] = 0.4e-3
    h = 0.1e-3
    corners = compounding.RectangleCorners_B(X_BI, (h, h), np.array([[0, 4, 0, 4]] * 2))
    grid = compounding.GridAround(corners, np.eye(3), h, pad_voxels=1)
    frames = [np.full((4, 4), 10, np.uint8), np.full((4, 4), 40, np.uint8)]
    acc, cnt = compounding.CompoundFrames(lambda k: frames[k], X_BI, (h, h), grid)
    assert cnt.sum() == 32 and acc.sum() == 16 * 10 + 16 * 40
    # Pixel (u=2, v=1) of frame 1 at y = 0.25 mm, z = 0.15 mm, x = 0.4 mm.
    ijk = np.rint(grid.BToIndex([[0.4e-3, 0.25e-3, 0.15e-3]])).astype(int)[0]
    assert acc[tuple(ijk)] == 40
    value = compounding.FillHoles(acc, cnt, h, 0.5e-3, stick=True)
    # Between the frames each hole takes the nearest frame's value (the shortest stick along x
    # that reaches one); the middle one is as near to both and takes their mean.
    i0 = np.rint(grid.BToIndex([[0.0, 0.25e-3, 0.15e-3]])).astype(int)[0]
    line = value[i0[0]:i0[0] + 5, i0[1], i0[2]]
    np.testing.assert_allclose(line, [10, 10, 25, 40, 40])
    assert np.isnan(value[0, 0, 0])  # the border is never observed


def test_affine_is_in_millimetres():
    grid = compounding.OrientedGrid(R_BV=np.eye(3), p_BV=np.array([0.5, 0.0, 0.1]), h_m=1e-4, shape=(2, 2, 2))
    A = grid.Affine_mm()
    np.testing.assert_allclose(A @ [1, 0, 0, 1], [500.1, 0, 100, 1])


def test_cross_section_of_an_exact_cylinder_mesh():
    # A closed cylinder of radius 1 mm along x: the cut's area is pi r^2 (polygon with 360 sides).
    n, r = 360, 1e-3
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    x = np.linspace(-5e-3, 5e-3, 41)
    V = np.array([[xi, r * np.cos(t), r * np.sin(t)] for xi in x for t in a])
    F = []
    for i in range(len(x) - 1):
        for j in range(n):
            p, q = i * n + j, i * n + (j + 1) % n
            F += [[p, p + n, q], [q, p + n, q + n]]
    F = np.array(F)
    normals = V.copy()
    normals[:, 0] = 0
    mesh = geometry.LumenMesh(vertices=V, faces=F, normals=normals / r, wall=np.ones(len(V), bool))
    cutter = geometry.CrossSectioner(mesh)
    area, centroid, valid = cutter.Cut(np.array([0.1e-3, 0.2e-3, 0.0]), np.array([1.0, 0.0, 0.0]), 3e-3)
    polygon = 0.5 * n * r * r * np.sin(2 * np.pi / n)
    assert valid and area == pytest.approx(polygon, rel=1e-9)
    np.testing.assert_allclose(centroid, [0.1e-3, 0, 0], atol=1e-12)
    # An oblique plane cuts an ellipse of area pi r^2 / cos(angle).
    t = np.array([np.cos(0.3), np.sin(0.3), 0.0])
    area, _, valid = cutter.Cut(np.zeros(3), t, 3e-3)
    assert valid and area == pytest.approx(polygon / np.cos(0.3), rel=1e-3)
    # A ball too small to hold the cut gives an open, invalid cut.
    assert not cutter.Cut(np.zeros(3), np.array([1.0, 0, 0]), 0.5e-3)[2]


def test_config_loads_from_yaml_and_keeps_defaults(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("voxel_size_m: 0.00015\nlatency_s: 0.03\n")
    c = LoadReconstructionConfig(path)
    assert c.voxel_size_m == 0.00015 and c.latency_s == 0.03
    assert c.subsegment_length_m == ReconstructionConfig().subsegment_length_m
