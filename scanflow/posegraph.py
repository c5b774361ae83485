"""A sparse SE(3) pose-graph optimiser: all poses at once from relative-pose edges with 6x6 information.

Vertices are poses T_i (``T_site_vertex``, CONTRACT.md direction); an edge i -> j measures the pose of j
in i's frame, Z_ij ~ inv(T_i) T_j (g2o's EDGE_SE3 and GTSAM's BetweenFactor<Pose3> convention). Its error
is the 6-vector of E = inv(Z_ij) inv(T_i) T_j,

    e = [t_E; Log(R_E)]    (translation first, then the rotation vector; metres and radians),

and the objective is F = sum over edges of e^T Omega e, with Omega the edge's information matrix in the
same order (g2o's order; GTSAM orders rotation first and halves F in ``graph.error``). To first order e
equals GTSAM's Pose3 Logmap error (which rotates the translation part by V(phi)^-1), so both solvers
minimise the same F up to terms of second order in the residuals.

Poses are perturbed on the right, T_i <- T_i @ [Exp(phi_i) | rho_i], unknowns x_i = [rho_i; phi_i]. With
A = inv(T_i) T_j, E = inv(Z) A and Jr^-1 the inverse right Jacobian of SO(3) at Log(R_E):

    de/dx_i = [[-R_Z^T, R_Z^T [t_A]x], [0, -Jr^-1 R_A^T]]      de/dx_j = [[R_E, 0], [0, Jr^-1]]

The normal equations (J^T Omega J) dx = -J^T Omega e are assembled as a scipy.sparse matrix (one 6x6
block per vertex pair, vectorised over edges) without the fixed vertices' columns, and solved by a sparse
LU (SuperLU). Levenberg-Marquardt (damping mu diag(H), Nielsen's update of mu; mu starts at 0, so a
well-posed graph takes Gauss-Newton steps, and a step that raises F is retried damped) or plain Gauss-Newton.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from scanflow import se3

log = logging.getLogger("scanflow.posegraph")

METHODS = ("lm", "gn")
LM_INITIAL_DAMPING = 1e-6  # mu of (H + mu diag(H)) h = -b after the first rejected step; Nielsen's rule adapts it
LM_LEAST_DAMPING = 1e-10  # below this mu drops to 0: the plain Gauss-Newton step is tried again
LM_MIN_DIAGONAL = 1e-12  # a diagonal entry below this (an unconstrained direction) is damped as if it were this


@dataclass
class PoseGraph:
    """Vertices ``ids`` with poses (V, 4, 4); edges (E, 2) as indices into ``ids``, measurements (E, 4, 4)
    Z_ij ~ inv(T_i) T_j, information (E, 6, 6) ordered [translation, rotation]; ``fixed`` vertex ids."""

    ids: list
    poses: np.ndarray
    edges: np.ndarray
    measurements: np.ndarray
    information: np.ndarray
    fixed: list = field(default_factory=list)

    def __post_init__(self):
        self.poses = np.asarray(self.poses, dtype=float).reshape(-1, 4, 4)
        self.edges = np.asarray(self.edges, dtype=np.int64).reshape(-1, 2)
        self.measurements = np.asarray(self.measurements, dtype=float).reshape(-1, 4, 4)
        self.information = np.asarray(self.information, dtype=float).reshape(-1, 6, 6)
        if len(self.ids) != len(self.poses):
            raise ValueError(f"{len(self.ids)} vertex ids for {len(self.poses)} poses")
        if not len(self.edges) == len(self.measurements) == len(self.information):
            raise ValueError("edges, measurements and information differ in length")
        if len(self.edges) and (self.edges.min() < 0 or self.edges.max() >= len(self.ids)):
            raise ValueError("an edge names a vertex index outside the graph")

    def index(self) -> dict:
        return {v: k for k, v in enumerate(self.ids)}


@dataclass
class Result:
    """What :func:`optimise` did: objective F before and after, iterations, why it stopped, wall time."""

    method: str
    iterations: int
    initial_objective: float
    objective: float
    converged: bool
    message: str
    seconds: float


def edge_errors(poses: np.ndarray, edges: np.ndarray, measurements: np.ndarray) -> np.ndarray:
    """e = [t_E; Log R_E] of E = inv(Z) inv(T_i) T_j for every edge: (E, 6)."""
    E = se3.inverse_many(measurements) @ se3.inverse_many(poses[edges[:, 0]]) @ poses[edges[:, 1]]
    return np.concatenate([E[:, :3, 3], se3.so3_log(E[:, :3, :3])], axis=1)


def objective(graph: PoseGraph, poses: np.ndarray | None = None) -> float:
    """F = sum over edges of e^T Omega e at ``poses`` (default the graph's own)."""
    poses = graph.poses if poses is None else np.asarray(poses, dtype=float)
    e = edge_errors(poses, graph.edges, graph.measurements)
    return float(np.einsum("ei,eij,ej->", e, graph.information, e))


def linearise(poses: np.ndarray, edges: np.ndarray, measurements: np.ndarray):
    """Errors (E, 6) and their Jacobians (E, 6, 6) with respect to x_i and x_j (module docstring)."""
    Ti, Tj = poses[edges[:, 0]], poses[edges[:, 1]]
    A = se3.inverse_many(Ti) @ Tj
    Zi = se3.inverse_many(measurements)
    E = Zi @ A
    RZt, RA, RE = Zi[:, :3, :3], A[:, :3, :3], E[:, :3, :3]
    er = se3.so3_log(RE)
    Jr_inv = se3.so3_right_jacobian_inverse(er)
    n = len(edges)
    Ji = np.zeros((n, 6, 6))
    Jj = np.zeros((n, 6, 6))
    Ji[:, :3, :3] = -RZt
    Ji[:, :3, 3:] = RZt @ se3.skew(A[:, :3, 3])
    Ji[:, 3:, 3:] = -Jr_inv @ np.swapaxes(RA, 1, 2)
    Jj[:, :3, :3] = RE
    Jj[:, 3:, 3:] = Jr_inv
    return np.concatenate([E[:, :3, 3], er], axis=1), Ji, Jj


class _System:
    """The sparsity pattern of J^T Omega J over the free vertices, built once per graph."""

    def __init__(self, graph: PoseGraph, fixed_idx: set[int]):
        V = len(graph.ids)
        var = np.full(V, -1, dtype=np.int64)
        free = np.array([k for k in range(V) if k not in fixed_idx], dtype=np.int64)
        var[free] = np.arange(len(free))
        self.free, self.n = free, 6 * len(free)
        vi, vj = var[graph.edges[:, 0]], var[graph.edges[:, 1]]
        # block order per edge: (i, i), (i, j), (j, i), (j, j)
        br = np.stack([vi, vi, vj, vj], axis=1)
        bc = np.stack([vi, vj, vi, vj], axis=1)
        r6 = np.arange(6)
        shape = br.shape + (6, 6)
        rows = np.broadcast_to((6 * br)[:, :, None, None] + r6[None, None, :, None], shape)
        cols = np.broadcast_to((6 * bc)[:, :, None, None] + r6[None, None, None, :], shape)
        keep = np.broadcast_to(((br >= 0) & (bc >= 0))[:, :, None, None], shape)
        self.keep = keep.ravel()
        self.rows, self.cols = rows.ravel()[self.keep], cols.ravel()[self.keep]
        self.vi, self.vj = vi, vj

    def assemble(self, info, e, Ji, Jj):
        OJi, OJj = info @ Ji, info @ Jj
        JiT, JjT = np.swapaxes(Ji, 1, 2), np.swapaxes(Jj, 1, 2)
        blocks = np.stack([JiT @ OJi, JiT @ OJj, JjT @ OJi, JjT @ OJj], axis=1)
        H = sp.csc_matrix((blocks.ravel()[self.keep], (self.rows, self.cols)), shape=(self.n, self.n))
        Oe = (info @ e[:, :, None])[:, :, 0]
        gi, gj = (JiT @ Oe[:, :, None])[:, :, 0], (JjT @ Oe[:, :, None])[:, :, 0]
        b = np.zeros(self.n)
        for v, g in ((self.vi, gi), (self.vj, gj)):
            ok = v >= 0
            np.add.at(b, (6 * v[ok])[:, None] + np.arange(6), g[ok])
        return H, b


def _solve(H: sp.csc_matrix, rhs: np.ndarray) -> np.ndarray | None:
    try:
        x = spla.splu(H, permc_spec="COLAMD", options={"SymmetricMode": False}).solve(rhs)
    except RuntimeError:  # "Factor is exactly singular"
        return None
    return x if np.all(np.isfinite(x)) else None


def optimise(
    graph: PoseGraph,
    fixed: list | None = None,
    method: str = "lm",
    max_iterations: int = 100,
    relative_tolerance: float = 1e-10,
    step_tolerance: float = 1e-10,
) -> tuple[np.ndarray, Result]:
    """Minimise F over all poses but the ``fixed`` vertex ids (default ``graph.fixed``, else the first).

    Stops when an accepted step lowers F by less than ``relative_tolerance`` times F, when the largest
    step component is below ``step_tolerance`` (m or rad), or after ``max_iterations`` linear solves.
    Returns the new poses (V, 4, 4) and a :class:`Result`; the graph itself is not changed.
    """
    if method not in METHODS:
        raise ValueError(f"method {method!r}: expected one of {', '.join(METHODS)}")
    start = time.perf_counter()
    index = graph.index()
    fixed = list(graph.fixed or graph.ids[:1]) if fixed is None else list(fixed)
    missing = [f for f in fixed if f not in index]
    if missing:
        raise ValueError(f"fixed vertex {missing[0]!r} is not in the graph")
    info = 0.5 * (graph.information + np.swapaxes(graph.information, 1, 2))
    system = _System(graph, {index[f] for f in fixed})
    poses = graph.poses.copy()
    e, Ji, Jj = linearise(poses, graph.edges, graph.measurements)
    cost = float(np.einsum("ei,eij,ej->", e, info, e))
    initial = cost
    mu, nu = 0.0, 2.0  # mu = 0: LM starts with the Gauss-Newton step and damps only once a step fails
    converged, message, it = False, "iteration limit", 0
    if system.n == 0 or len(graph.edges) == 0:
        converged, message = True, "nothing to optimise"
    while not converged and it < max_iterations:
        it += 1
        H, b = system.assemble(info, e, Ji, Jj)
        if method == "lm":
            D = np.maximum(H.diagonal(), LM_MIN_DIAGONAL)  # Marquardt's scaling: damping in each unknown's units
            h = _solve(H + sp.diags(mu * D, format="csc"), -b)
        else:
            h = _solve(H, -b)
        if h is None:
            if method == "gn":
                message = "singular normal equations (a vertex or a direction is unconstrained)"
                break
            mu, nu = max(mu * nu, LM_INITIAL_DAMPING), 2 * nu
            continue
        step = np.zeros((len(graph.ids), 6))
        step[system.free] = h.reshape(-1, 6)
        trial = se3.compose_right(poses, step)
        e_t, Ji_t, Jj_t = linearise(trial, graph.edges, graph.measurements)
        cost_t = float(np.einsum("ei,eij,ej->", e_t, info, e_t))
        small_step = float(np.abs(h).max()) < step_tolerance
        if method == "gn" or cost_t < cost:
            if method == "lm":
                predicted = float(h @ (H @ h)) + 2.0 * mu * float(h @ (D * h))
                rho = (cost - cost_t) / predicted if predicted > 0 else 0.0
                mu *= max(0.1, 1.0 - (2.0 * rho - 1.0) ** 3)  # Nielsen, with a floor of 1/10 (not 1/3)
                mu, nu = (0.0 if mu < LM_LEAST_DAMPING else mu), 2.0
            decrease = cost - cost_t
            poses, e, Ji, Jj, cost = trial, e_t, Ji_t, Jj_t, cost_t
            if abs(decrease) <= relative_tolerance * max(cost, 1e-300) or small_step:
                converged, message = True, "converged"
        else:
            if small_step:
                converged, message = True, "converged (no step lowers the objective)"
            mu, nu = max(mu * nu, LM_INITIAL_DAMPING), 2 * nu
        log.debug("iteration %d: F = %.9g, mu %s", it, cost, mu)
    result = Result(method, it, initial, cost, converged, message, time.perf_counter() - start)
    return poses, result


def marginal_covariances(graph: PoseGraph, fixed: list | None = None, scale: float = 1.0) -> dict:
    """Each free vertex's 6x6 covariance at the graph's poses, ``scale`` (H)^-1 block of the Gauss-Newton
    normal matrix H = J^T Omega J (the Laplace approximation GTSAM's ``Marginals`` computes), in this
    module's order and perturbation: [rho; phi] on the right of T_i, translation first. ``scale`` turns
    information in other units into a covariance (the global registration's m^2 information: the
    residuals' variance). The fixed vertices (default ``graph.fixed``, else the first) are the datum and
    get none; a vertex no edge constrains makes H singular and gets none either (logged)."""
    index = graph.index()
    fixed = list(graph.fixed or graph.ids[:1]) if fixed is None else list(fixed)
    info = 0.5 * (graph.information + np.swapaxes(graph.information, 1, 2))
    system = _System(graph, {index[f] for f in fixed})
    if system.n == 0:
        return {}
    e, Ji, Jj = linearise(graph.poses, graph.edges, graph.measurements)
    H, _ = system.assemble(info, e, Ji, Jj)
    H = H.toarray()
    try:
        cov = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        log.warning("the normal matrix is singular: no covariances (a vertex or a direction is unconstrained)")
        return {}
    if not np.all(np.isfinite(cov)) or np.linalg.cond(H) > 1e14:
        log.warning("the normal matrix is singular to working precision: no covariances")
        return {}
    out = {}
    for k, v in enumerate(system.free):
        block = cov[6 * k : 6 * k + 6, 6 * k : 6 * k + 6] * scale
        out[graph.ids[v]] = 0.5 * (block + block.T)
    return out


def rotation_first(cov: np.ndarray) -> np.ndarray:
    """A [translation, rotation] 6x6 reordered to GTSAM's Pose3 order [rotation, translation]."""
    order = [3, 4, 5, 0, 1, 2]
    return np.asarray(cov)[np.ix_(order, order)]
