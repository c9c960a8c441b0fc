import numpy as np
import pytest
from scipy.sparse.csgraph import connected_components
from scipy.spatial.transform import Rotation

from drake_us.registration.clouds import VoxelKeys
from drake_us.registration.config import NonRigidConfig
from drake_us.registration.nonrigid import (BuildDeformationGraph, RegisterNonRigid, _ProjectSO3,
                                            _ProjectSO3Svd)
from synthetic_arm import SyntheticArm


@pytest.fixture(scope="module")
def half_arm():
    rng = np.random.default_rng(0)
    p, n = SyntheticArm().Surface(6000, rng, visible_only=True)
    return p, n


def test_graph_nodes_are_geodesically_spread_and_weights_normalised(half_arm):
    p, _ = half_arm
    cfg = NonRigidConfig()
    g = BuildDeformationGraph(p, cfg)
    assert g.radius_m == pytest.approx(cfg.node_radius_factor * g.mean_edge_m)
    sums = np.asarray(g.W.sum(axis=1)).reshape(-1)
    assert np.allclose(sums, 1.0)
    # Nodes are at least R apart geodesically (on the same kNN graph).
    from drake_us.registration.nonrigid import _KnnGraph
    from scipy.sparse.csgraph import dijkstra
    G, _ = _KnnGraph(p, cfg.knn)
    D = dijkstra(G, directed=False, indices=g.nodes)[:, g.nodes] + np.eye(len(g.nodes)) * 1e9
    assert D.min() >= g.radius_m * (1 - 1e-9)
    q = p[g.nodes]
    # Every node has a neighbour, and the node graph is one piece on a connected surface.
    import scipy.sparse as sp
    A = sp.coo_matrix((np.ones(len(g.edges)), (g.edges[:, 0], g.edges[:, 1])),
                      shape=(len(q), len(q)))
    assert connected_components(A, directed=False)[0] == 1
    # A larger radius factor gives fewer nodes (Fast_RNRR's k = 5 versus the paper's 20).
    g20 = BuildDeformationGraph(p, NonRigidConfig(node_radius_factor=20.0))
    assert len(g20.nodes) < len(g.nodes)


def _Bend(p, angle_deg, x0=0.30):
    """Bends the points beyond x0 about a vertical axis through (x0, 0), as an elbow flexes."""
    a = np.deg2rad(angle_deg)
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    q = p.copy()
    m = p[:, 0] > x0
    q[m] = (p[m] - [x0, 0, 0]) @ R.T + [x0, 0, 0]
    return q


@pytest.mark.parametrize("k", [10.0, 15.0, 20.0])
def test_converges_on_partial_one_sided_arm_at_large_node_radius(half_arm, k):
    """Fast_RNRR diverges on such a target at k = 10..20; ours must converge onto it."""
    from scipy.spatial import cKDTree

    p, n = half_arm
    rng = np.random.default_rng(1)
    scale = np.array([1.03, 0.97, 1.0])
    dense = _Bend(SyntheticArm().Surface(40000, rng, visible_only=True)[0], 6.0) * scale
    target = dense[:15000] + rng.normal(0, 1e-3, (15000, 3))
    hole = np.linalg.norm(target[:, :2] - [0.42, 0.02], axis=1) < 0.03  # a hole in the view
    target = target[~hole]
    # Every source point in the alignment term (the subsampled term is for speed, not this test).
    cfg = NonRigidConfig(node_radius_factor=k, data_voxel_m=0.0)
    r = RegisterNonRigid(p, p, target, cfg, v_normals=n)
    assert r.converged, r.message
    assert np.all(np.isfinite(r.deformed))
    tree = cKDTree(dense)
    d0 = tree.query(p)[0]
    d = tree.query(r.deformed)[0]
    # The bent forearm starts centimetres off; afterwards the whole source lies on the surface.
    assert np.percentile(d, 95) < 0.5 * np.percentile(d0, 95)
    assert np.percentile(d, 95) < 6e-3
    assert np.median(d) < 2e-3
    assert r.inlier_fraction > 0.8


def test_reports_non_convergence_on_an_unrelated_target(half_arm):
    p, n = half_arm
    rng = np.random.default_rng(2)
    target = rng.uniform(-0.5, 0.5, (3000, 3)) + [2.0, 0, 0]  # far away, nothing to match
    r = RegisterNonRigid(p, p, target, NonRigidConfig(max_rounds=2, max_iterations=5))
    assert not r.converged
    assert "lies on the target" in r.message
    assert np.all(np.isfinite(r.deformed))


def test_the_fast_so3_projection_matches_the_svd_one():
    """Newton's polar iteration gives the SVD's nearest rotation, reflections and singular blocks
    included (those go through the SVD)."""
    rng = np.random.default_rng(4)
    R = Rotation.random(300, random_state=5).as_matrix()
    for eps in (1e-4, 0.05, 0.5, 3.0):  # at 0.5 and 3, many blocks have det < 0
        A = R + eps * rng.normal(size=R.shape)
        Q = _ProjectSO3(A)
        assert np.abs(Q - _ProjectSO3Svd(A)).max() < 1e-12
        assert np.allclose(np.linalg.det(Q), 1.0)
    A = R[:4].copy()
    A[0] = 0.0
    A[1] = np.diag([1.0, 1.0, -1.0])
    A[2] = np.diag([1e-9, 1.0, 1.0])
    assert np.abs(_ProjectSO3(A) - _ProjectSO3Svd(A)).max() < 1e-12


def test_voxel_keys_sort_as_the_voxel_rows_do():
    """VoxelDown's 1-D keys give np.unique(axis=0)'s order, so reduced clouds are unchanged."""
    p = np.random.default_rng(6).normal(scale=0.05, size=(5000, 3))
    ijk = np.floor((p - p.min(axis=0)) / 0.004).astype(np.int64)
    _, first_rows = np.unique(ijk, axis=0, return_index=True)
    _, first_keys = np.unique(VoxelKeys(p, 0.004), return_index=True)
    assert np.array_equal(first_rows, first_keys)
