"""Robust non-rigid registration after Yao et al., "Quasi-Newton solver for robust non-rigid
registration", CVPR 2020 (their code: Fast_RNRR), on point clouds, vectorised numpy/scipy.

Deformation graph: nodes are sampled from the source by geodesic distance on its kNN graph (a
sweep along the arm that starts a node at the first point not within R of an earlier node, Dijkstra
limited to R), R = ``node_radius_factor`` x mean kNN edge length. Node j has an affine map
``(A_j, t_j)``; a source point moves to ``v' = sum_j w_ij (A_j (v - g_j) + g_j + t_j)`` with
``w_ij ~ (1 - (d_ij / R_w)^2)^3`` over the geodesic distance d_ij, normalised per point.

Energy, in units of R (so the weights do not depend on the arm's size)::

    E = 1/N_a sum_i 2 nu^2 (1 - exp(-|v_i' - u_i|^2 / (2 nu^2)))        (L_ali, Welsch)
      + alpha_reg / |E| sum_(j,k) |A_j (g_k - g_j) + g_j + t_j - g_k - t_k|^2   (L_reg)
      + alpha_rot / n   sum_j |A_j - proj_SO3(A_j)|_F^2                      (L_rot)

with ``u_i`` the nearest target point of ``v_i'``, re-found at every energy evaluation, and
correspondences pruned by distance and normal angle. It is minimised by L-BFGS (memory 5) whose
initial Hessian is the Gauss-Newton matrix of the quadratic majorizer (Welsch weights
``exp(-d^2 / 2 nu^2)``), factorised sparsely (``scipy.sparse.linalg.splu``) for the 3 coordinate
columns at once; a bounded backtracking (Armijo) line search rejects NaN/inf trial points. nu
starts at ``nu_init_factor`` x the median initial distance and is halved per round down to
``nu_min_factor`` x mean edge length.

Deviation from Yao et al.: the smoothness term is quadratic (their Welsch with nu -> inf); a single
arm has no tears for a robust smoothness term to preserve, and it keeps the partial, one-sided
case well posed where their code diverges.
"""

from __future__ import annotations

import dataclasses as dc
import logging

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra
from scipy.sparse.linalg import splu
from scipy.spatial import cKDTree

from drake_us.errors import DrakeUsError
from drake_us.registration.clouds import VoxelKeys
from drake_us.registration.config import NonRigidConfig

_log = logging.getLogger(__name__)


@dc.dataclass
class DeformationGraph:
    """Nodes and per-point weights on the source (indices refer to the source vertex array)."""

    nodes: np.ndarray  # (n,) int, indices of the node vertices
    W: sp.csr_matrix  # (N, n) normalised point -> node weights
    edges: np.ndarray  # (E, 2) int, directed node pairs (both directions)
    mean_edge_m: float  # mean kNN edge length of the source, m
    radius_m: float  # node sampling radius R, m


def _KnnGraph(p: np.ndarray, k: int):
    tree = cKDTree(p)
    k = int(min(k + 1, len(p)))
    d, j = tree.query(p, k=k)
    d, j = d[:, 1:], j[:, 1:]
    rows = np.repeat(np.arange(len(p)), d.shape[1])
    G = sp.csr_matrix((d.reshape(-1) + 1e-12, (rows, j.reshape(-1))), shape=(len(p), len(p)))
    G = G.maximum(G.T).tocsr()
    return G, float(d.mean())


def BuildDeformationGraph(p: np.ndarray, config: NonRigidConfig) -> DeformationGraph:
    """Samples nodes from ``p`` (N, 3) by geodesic distance and weights every point by its nodes."""
    G, mean_edge = _KnnGraph(p, config.knn)
    R = config.node_radius_factor * mean_edge
    Rw = config.weight_radius_factor * R
    # Sweep along the cloud's main axis, as Fast_RNRR's sampler sweeps along X.
    c = p - p.mean(axis=0)
    _, vec = np.linalg.eigh(c.T @ c)
    order = np.argsort(c @ vec[:, 2])
    covered = np.zeros(len(p), bool)
    nodes = []
    pos = 0
    while True:
        while pos < len(order) and covered[order[pos]]:
            pos += 1
        if pos >= len(order):
            break
        i = int(order[pos])
        nodes.append(i)
        # G is symmetric (_KnnGraph), so the directed search is the undirected one; undirected,
        # scipy transposes the whole graph on every call (about 300 calls per registration).
        d = dijkstra(G, directed=True, indices=i, limit=R)
        covered |= d < R
        covered[i] = True
    nodes = np.asarray(nodes, dtype=np.int64)
    D = dijkstra(G, directed=True, indices=nodes, limit=Rw)  # (n, N), inf beyond Rw
    jj, ii = np.nonzero(np.isfinite(D))
    w = (1.0 - (D[jj, ii] / Rw) ** 2) ** 3
    w = np.maximum(w, 1e-8)
    W = sp.csr_matrix((w, (ii, jj)), shape=(len(p), len(nodes)))
    W = sp.diags(1.0 / np.asarray(W.sum(axis=1)).reshape(-1)) @ W
    Wb = W.copy()
    Wb.data[:] = 1.0
    adj = (Wb.T @ Wb).tocoo()
    m = adj.row != adj.col
    edges = np.stack([adj.row[m], adj.col[m]], axis=1).astype(np.int64)
    return DeformationGraph(nodes, W.tocsr(), edges, mean_edge, R)


@dc.dataclass
class NonRigidResult:
    """Outcome of RegisterNonRigid; ``converged`` False comes with a ``message`` saying why."""

    deformed: np.ndarray  # (N, 3) deformed source vertices, target frame, m
    deformed_normals: np.ndarray | None  # (N, 3)
    X: np.ndarray  # (n, 4, 3) per node [A^T; t^T] in units of R
    graph: DeformationGraph
    converged: bool
    message: str
    rounds: int
    iterations: int
    nu_final_m: float
    inlier_fraction: float
    rms_m: float  # RMS distance of the data points to the target at the end


def _ProjectSO3Svd(A: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(A)
    d = np.sign(np.linalg.det(U @ Vt))
    U[:, :, 2] *= d[:, None]
    return U @ Vt


def _Cofactor(q: np.ndarray) -> np.ndarray:
    """Cofactor matrices of (3, 3, n) blocks, laid out (3, 3, n) so each entry is one vector op."""
    C = np.empty_like(q)
    C[0, 0] = q[1, 1] * q[2, 2] - q[1, 2] * q[2, 1]
    C[0, 1] = q[1, 2] * q[2, 0] - q[1, 0] * q[2, 2]
    C[0, 2] = q[1, 0] * q[2, 1] - q[1, 1] * q[2, 0]
    C[1, 0] = q[2, 1] * q[0, 2] - q[2, 2] * q[0, 1]
    C[1, 1] = q[2, 2] * q[0, 0] - q[2, 0] * q[0, 2]
    C[1, 2] = q[2, 0] * q[0, 1] - q[2, 1] * q[0, 0]
    C[2, 0] = q[0, 1] * q[1, 2] - q[0, 2] * q[1, 1]
    C[2, 1] = q[0, 2] * q[1, 0] - q[0, 0] * q[1, 2]
    C[2, 2] = q[0, 0] * q[1, 1] - q[0, 1] * q[1, 0]
    return C


def _ProjectSO3(A: np.ndarray, iterations: int = 12, tol: float = 1e-13) -> np.ndarray:
    """Nearest rotation to each (n, 3, 3) block (Frobenius): the SVD's ``U diag(1, 1, det) V^T``.

    Newton's polar iteration ``Q <- (Q + Q^-T) / 2`` (Higham 1986) converges quadratically to the
    orthogonal polar factor, which is that rotation where det A > 0. The rigidity term keeps the
    nodes' maps near rotations, so 4-6 iterations reach round-off, at a fifth of the cost of
    numpy's batched SVD (whose per-matrix overhead was a tenth of a registration). Blocks with
    det A <= 0, or not converged within ``iterations``, go through the SVD.
    """
    q = np.ascontiguousarray(A.transpose(1, 2, 0))
    scale3 = np.maximum(np.einsum("ijn,ijn->n", q, q), 1e-300) ** 1.5
    det0, step = None, np.full(len(A), np.inf)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for _ in range(iterations):
            C = _Cofactor(q)
            det = np.einsum("in,in->n", q[0], C[0])
            det0 = det if det0 is None else det0
            qn = 0.5 * (q + C / det)
            step = np.abs(qn - q).max(axis=(0, 1))
            q = qn
            if np.all(step < tol):
                break
    Q = q.transpose(2, 0, 1).copy()
    bad = ~((det0 > 1e-9 * scale3) & (step < tol))
    if bad.any():
        Q[bad] = _ProjectSO3Svd(A[bad])
    return Q


class _Problem:
    """Sparse pieces of the energy; X is (4n, 3), rows 4j..4j+2 = A_j^T, row 4j+3 = t_j^T."""

    def __init__(self, v, graph, data_mask, tree, target, t_normals, v_normals, config, scale):
        self.cfg = config
        self.s = scale  # metres per internal unit (= R)
        self.v = v / scale
        self.tree = tree
        self.target = target / scale
        self.t_normals = t_normals
        self.v_normals = v_normals
        W = graph.W.tocoo()
        n = W.shape[1]
        self.n = n
        g = self.v[graph.nodes]
        self.g = g
        i, j, w = W.row, W.col, W.data
        dv = self.v[i] - g[j]
        rows = np.repeat(i, 4)
        cols = (4 * j[:, None] + np.arange(4)[None]).reshape(-1)
        vals = np.concatenate([w[:, None] * dv, w[:, None]], axis=1).reshape(-1)
        self.B = sp.csr_matrix((vals, (rows, cols)), shape=(len(v), 4 * n))
        self.C = graph.W @ g
        self.Wnode = graph.W
        e = graph.edges
        E = len(e)
        ej, ek = e[:, 0], e[:, 1]
        rr = np.concatenate([np.repeat(np.arange(E), 3), np.arange(E), np.arange(E)])
        cc = np.concatenate([(4 * ej[:, None] + np.arange(3)).reshape(-1), 4 * ej + 3, 4 * ek + 3])
        vv = np.concatenate([(g[ek] - g[ej]).reshape(-1), np.ones(E), -np.ones(E)])
        self.G = sp.csr_matrix((vv, (rr, cc)), shape=(max(E, 1), 4 * n))
        self.Dreg = g[ej] - g[ek] if E else np.zeros((1, 3))
        self.nE = max(E, 1)
        sel = (4 * np.arange(n)[:, None] + np.arange(3)).reshape(-1)
        self.S = sp.csr_matrix((np.ones(3 * n), (np.arange(3 * n), sel)), shape=(3 * n, 4 * n))
        self.StS = (self.S.T @ self.S).tocsc()
        self.GtG = (self.G.T @ self.G).tocsc()
        self.data_idx = np.nonzero(data_mask)[0]
        self.Wdata = graph.W[self.data_idx]
        self.Bd = self.B[self.data_idx]
        self.Cd = self.C[self.data_idx]
        self.BdT = self.Bd.T.tocsr()
        self.GT = self.G.T.tocsr()
        self.Na = max(len(self.data_idx), 1)
        self.a1 = config.alpha_reg
        self.a2 = config.alpha_rot

    def X0(self):
        X = np.zeros((self.n, 4, 3))
        X[:, :3, :] = np.eye(3)
        return X.reshape(4 * self.n, 3)

    def Deform(self, X):
        return self.B @ X + self.C

    def DeformData(self, X):
        return self.Bd @ X + self.Cd

    def DeformedNormals(self, X, idx):
        A = X.reshape(self.n, 4, 3)[:, :3, :].transpose(0, 2, 1).reshape(self.n, 9)
        # The data rows' weights are sliced once (a CSR row slice per call costs as much as the
        # product itself).
        W = self.Wdata if idx is self.data_idx else self.Wnode[idx]
        Ab = (W @ A).reshape(len(idx), 3, 3)
        nn = np.einsum("nij,nj->ni", Ab, self.v_normals[idx])
        return nn / np.maximum(np.linalg.norm(nn, axis=1, keepdims=True), 1e-12)

    def Correspond(self, X):
        Vd = self.DeformData(X)
        d, j = self.tree.query(Vd)
        return Vd, d, j

    def Query(self, X):
        """Deformed data points and their nearest target points, or None if not finite."""
        Vd = self.DeformData(X)
        if not np.all(np.isfinite(Vd)):
            return None
        d, j = self.tree.query(Vd)
        return Vd, d, j

    def MaskFrom(self, X, q, nu):
        """Pruning of the data points at X (kept fixed during a line search)."""
        _, d, j = q
        lim = min(self.cfg.prune_factor * nu, self.cfg.prune_max_m / self.s)
        keep = d <= lim
        ang = self.cfg.prune_normal_angle_deg
        if self.t_normals is not None and self.v_normals is not None and 0 < ang < 180:
            ns = self.DeformedNormals(X, self.data_idx)
            cos = np.abs(np.einsum("ij,ij->i", ns, self.t_normals[j]))
            keep &= cos >= np.cos(np.deg2rad(ang))
        return keep.astype(float)

    def Mask(self, X, nu):
        q = self.Query(X)
        return np.zeros(len(self.data_idx)) if q is None else self.MaskFrom(X, q, nu)

    def Energy(self, X, nu, mask, with_grad=False):
        q = self.Query(X)
        if q is None:
            return np.inf, None, None
        return self.EnergyFrom(X, q, nu, mask, with_grad)

    def EnergyFrom(self, X, q, nu, mask, with_grad=False):
        Vd, d, j = q
        w = np.exp(-(d * d) / (2 * nu * nu))
        e_ali = np.sum(mask * 2 * nu * nu * (1 - w)) / self.Na
        Rg = self.G @ X + self.Dreg
        e_reg = self.a1 * np.sum(Rg * Rg) / self.nE
        A = X.reshape(self.n, 4, 3)[:, :3, :]  # A^T blocks
        DA = A - _ProjectSO3(A)
        e_rot = self.a2 * np.sum(DA * DA) / self.n
        E = e_ali + e_reg + e_rot
        if not with_grad:
            return E, None, None
        ex = w * mask
        g = (2.0 / self.Na) * (self.BdT @ (ex[:, None] * (Vd - self.target[j])))
        g += (2.0 * self.a1 / self.nE) * (self.GT @ Rg)
        gr = np.zeros((self.n, 4, 3))
        gr[:, :3, :] = (2.0 * self.a2 / self.n) * DA
        g += gr.reshape(4 * self.n, 3)
        return E, g, ex

    def Factor(self, ex):
        H = (2.0 / self.Na) * (self.Bd.T @ sp.diags(ex) @ self.Bd)
        H = H + (2.0 * self.a1 / self.nE) * self.GtG + (2.0 * self.a2 / self.n) * self.StS
        H = H.tocsc()
        ridge = 1e-9 * max(H.diagonal().max(), 1e-12)
        return splu((H + ridge * sp.identity(H.shape[0], format="csc")).tocsc())


def RegisterNonRigid(v: np.ndarray, topo: np.ndarray, target: np.ndarray,
                     config: NonRigidConfig, *, data_mask: np.ndarray | None = None,
                     v_normals: np.ndarray | None = None, target_normals: np.ndarray | None = None,
                     tree: cKDTree | None = None,
                     graph: DeformationGraph | None = None) -> NonRigidResult:
    """Deforms the source vertices ``v`` onto ``target``.

    Args:
        v: (N, 3) source vertices after the initial alignment, target frame, m.
        topo: (N, 3) the same vertices in the shape their geodesic graph is built on (the
            undeformed source; the elbow of a straight atlas has no false contacts), m.
        target: (M, 3) target points, m (one-sided, noisy, holes allowed).
        data_mask: (N,) bool, vertices that take part in the alignment term (others, e.g. the
            trajectory points, are only carried along); default all.
        v_normals, target_normals: optional unit normals for the angle pruning.
        graph: ``BuildDeformationGraph(topo, config)``, when the caller has it already (the
            graph depends on the source alone, so one atlas's graph serves every patient).
    Returns:
        NonRigidResult; never raises for non-convergence (``converged`` is False instead).
    """
    cfg = config
    N = len(v)
    data_mask = np.ones(N, bool) if data_mask is None else np.asarray(data_mask, bool)
    if cfg.data_voxel_m > 0:
        # One alignment point per data_voxel_m cell of the undeformed source (the graph keeps
        # every vertex): the alignment term's cost scales with its points, its accuracy with
        # the node spacing, which is several cells.
        idx = np.flatnonzero(data_mask)
        _, first = np.unique(VoxelKeys(topo[idx], cfg.data_voxel_m), return_index=True)
        data_mask = np.zeros(N, bool)
        data_mask[idx[first]] = True
    graph = BuildDeformationGraph(topo, cfg) if graph is None else graph
    scale = graph.radius_m
    tree_m = cKDTree(target / scale) if tree is None else tree
    prob = _Problem(v, graph, data_mask, tree_m, target, target_normals, v_normals, cfg, scale)
    X = prob.X0()
    _, d0, _ = prob.Correspond(X)
    nu_min = cfg.nu_min_factor * graph.mean_edge_m / scale
    nu = max(cfg.nu_init_factor * float(np.percentile(d0, cfg.nu_init_percentile)), nu_min)
    total_it = 0
    rounds = 0
    converged_last = False
    message = ""
    failed = False
    last_round = False
    for rounds in range(1, cfg.max_rounds + 1):
        if nu <= nu_min * (1 + 1e-9) or rounds == cfg.max_rounds:
            last_round = True
        S, Y = [], []
        q = prob.Query(X)
        mask = prob.MaskFrom(X, q, nu)
        E, g, ex = prob.EnergyFrom(X, q, nu, mask, with_grad=True)
        converged_round = False
        # As Fast_RNRR, the Gauss-Newton matrix is factorised once per round (per nu), with the
        # Welsch weights of the round's start; L-BFGS corrects it as the weights drift.
        lu = prob.Factor(ex)
        for it in range(cfg.max_iterations):
            total_it += 1
            # L-BFGS two-loop recursion with the Gauss-Newton matrix as initial Hessian.
            q = g.copy()
            alphas = []
            for s_, y_ in zip(reversed(S), reversed(Y)):
                rho = 1.0 / np.sum(y_ * s_)
                a = rho * np.sum(s_ * q)
                alphas.append((a, rho))
                q -= a * y_
            r = lu.solve(q)
            for (s_, y_), (a, rho) in zip(zip(S, Y), reversed(alphas)):
                b = rho * np.sum(y_ * r)
                r += s_ * (a - b)
            p = -r
            gp = float(np.sum(g * p))
            if not np.isfinite(gp) or gp >= 0:
                S, Y = [], []
                p = -lu.solve(g)
                gp = float(np.sum(g * p))
            step = 1.0
            accepted = False
            for _ in range(cfg.max_line_search):
                Xn = X + step * p
                qn = prob.Query(Xn)  # None (rejected) when the trial point is not finite
                if qn is not None:
                    En, _, _ = prob.EnergyFrom(Xn, qn, nu, mask)
                    if np.isfinite(En) and En <= E + cfg.armijo_c * step * gp:
                        accepted = True
                        break
                step *= 0.5
            if not accepted:
                # No decrease along the quasi-Newton direction: a (local) minimum of this round.
                converged_round = True
                break
            move = np.abs(prob.Bd @ (Xn - X)).max() * scale
            # Correspondences and pruning re-estimated at the accepted point (same query).
            mask = prob.MaskFrom(Xn, qn, nu)
            En, gn, exn = prob.EnergyFrom(Xn, qn, nu, mask, with_grad=True)
            if not np.isfinite(En) or not np.all(np.isfinite(gn)):
                failed = True
                message = "the energy became non-finite"
                break
            s_, y_ = Xn - X, gn - g
            if np.sum(s_ * y_) > 1e-12 * np.sqrt(np.sum(s_ * s_) * np.sum(y_ * y_)):
                S.append(s_)
                Y.append(y_)
                if len(S) > cfg.lbfgs_memory:
                    S.pop(0)
                    Y.pop(0)
            X, E, g, ex = Xn, En, gn, exn
            if move < cfg.point_tolerance_m:
                converged_round = True
                break
        _log.debug("round %d nu %.3g mm: E %.4g, %d iterations", rounds, nu * scale * 1e3, E, it + 1)
        if failed:
            break
        converged_last = converged_round
        if last_round:
            break
        nu = max(nu * cfg.nu_decay, nu_min)
    V = prob.Deform(X) * scale
    finite = bool(np.all(np.isfinite(V)))
    inlier_fraction = 0.0
    rms = np.inf
    if finite:
        d, _ = tree_m.query(V[data_mask] / scale)
        d = d * scale
        thr = 2 * nu_min * scale + 2e-3
        inlier_fraction = float(np.mean(d < thr))
        rms = float(np.sqrt(np.mean(np.minimum(d, thr) ** 2)))
    ok = finite and not failed and inlier_fraction >= cfg.min_inlier_fraction
    if not finite and not message:
        message = "the deformed source is not finite"
    elif finite and inlier_fraction < cfg.min_inlier_fraction:
        message = (f"only {inlier_fraction:.0%} of the source lies on the target at the end "
                   f"(need {cfg.min_inlier_fraction:.0%})")
    elif ok and not converged_last:
        message = (f"the last round stopped at the iteration limit ({cfg.max_iterations}) before "
                   "the point tolerance; result kept")
    elif ok:
        message = "converged"
    normals = None
    if v_normals is not None and finite:
        normals = prob.DeformedNormals(X, np.arange(N))
    return NonRigidResult(V, normals, X.reshape(prob.n, 4, 3), graph, ok, message, rounds,
                          total_it, nu * scale, inlier_fraction, rms)


def CheckConverged(result: NonRigidResult) -> None:
    """Raises DrakeUsError when the registration did not converge (for callers that must stop)."""
    if not result.converged:
        raise DrakeUsError(f"non-rigid registration did not converge: {result.message}.")
