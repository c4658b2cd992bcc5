"""An independent formulation of the multi-stage problem, written from the math.

States are eliminated by simulation (condensed form), scenarios are enumerated here with
itertools (not with msmpc's tree), every two-sided row is split into one-sided rows, and the
QP is solved by Clarabel through qpsolvers.  Nothing of msmpc's assembler is used: only
plain arrays go in.
"""

from __future__ import annotations

import itertools
import warnings
from dataclasses import dataclass, field

import numpy as np
import qpsolvers
import scipy.sparse as sp


@dataclass
class Spec:
    """Plain description of a problem (zero-order-hold systems, expected objective)."""

    A: list  # per system (nx, nx)
    B: list  # per system (nx, nu)
    c: list  # per system (nx,)
    E: list | None  # per system (nx, nw)
    W: np.ndarray | None  # disturbance vertices (n_w, nw)
    N: int
    r: int  # shared leading controls (N for "full")
    stagewise: bool = False
    Q: np.ndarray | None = None
    R: np.ndarray | None = None
    S: np.ndarray | None = None
    Rd: np.ndarray | None = None
    q: np.ndarray | None = None
    rl: np.ndarray | None = None
    QN: np.ndarray | None = None
    qN: np.ndarray | None = None
    u_min: np.ndarray | None = None  # (N, nu)
    u_max: np.ndarray | None = None
    x_min: np.ndarray | None = None  # (N, nx) for stages 1..N
    x_max: np.ndarray | None = None
    rows: list = field(default_factory=list)  # (F, G, lo, up, soft)
    terminal_H: np.ndarray | None = None
    terminal_h: np.ndarray | None = None
    du_min: np.ndarray | None = None
    du_max: np.ndarray | None = None
    control_horizon: int | None = None
    penalty: float = 1e4


def realisations(spec):
    """(A, B, offset) per realisation, system-major over disturbance vertices."""
    out = []
    W = spec.W if spec.W is not None else np.zeros((1, 0))
    for i in range(len(spec.A)):
        for w in W:
            off = spec.c[i] + (spec.E[i] @ w if spec.W is not None else 0.0)
            out.append((spec.A[i], spec.B[i], off))
    return out


def scenario_sequences(spec):
    """Realisation used at each stage, per scenario, and the probability weights."""
    n_real = len(realisations(spec))
    if not spec.stagewise:
        seqs = [[s] * spec.N for s in range(n_real)]
    else:
        seqs = []
        for digits in itertools.product(range(n_real), repeat=spec.r):
            seqs.append([digits[min(k, spec.r - 1)] for k in range(spec.N)])
    return seqs


def condensed(spec, seq, x0):
    """v = [x_0..x_N, u_0..u_{N-1}] = T U + t for one scenario."""
    nx, nu = spec.A[0].shape[0], spec.B[0].shape[1]
    N = spec.N
    real = realisations(spec)
    nU = N * nu
    Tx = [np.zeros((nx, nU))]
    tx = [np.array(x0, dtype=float)]
    for k in range(N):
        A, B, off = real[seq[k]]
        E = np.zeros((nu, nU))
        E[:, k * nu : (k + 1) * nu] = np.eye(nu)
        Tx.append(A @ Tx[-1] + B @ E)
        tx.append(A @ tx[-1] + off)
    T = np.vstack([*Tx, np.eye(nU)])
    t = np.concatenate([*tx, np.zeros(nU)])
    return T, t


def _sel(n_off, n, nv):
    m = np.zeros((n, nv))
    m[:, n_off : n_off + n] = np.eye(n)
    return m


def cost_in_v(spec, x_ref, u_ref, u_prev):
    """H, g, c of the stated cost as a function of v (one scenario)."""
    nx, nu = spec.A[0].shape[0], spec.B[0].shape[1]
    N = spec.N
    nv = (N + 1) * nx + N * nu
    X = [_sel(k * nx, nx, nv) for k in range(N + 1)]
    U = [_sel((N + 1) * nx + k * nu, nu, nv) for k in range(N)]
    H = np.zeros((nv, nv))
    g = np.zeros(nv)
    c = 0.0
    for k in range(N):
        xr, ur = x_ref[k], u_ref[k]
        if spec.Q is not None:
            H += X[k].T @ spec.Q @ X[k]
            g -= X[k].T @ spec.Q @ xr
            c += 0.5 * xr @ spec.Q @ xr
        if spec.R is not None:
            H += U[k].T @ spec.R @ U[k]
            g -= U[k].T @ spec.R @ ur
            c += 0.5 * ur @ spec.R @ ur
        if spec.S is not None:
            H += X[k].T @ spec.S @ U[k] + U[k].T @ spec.S.T @ X[k]
            g -= U[k].T @ spec.S.T @ xr + X[k].T @ spec.S @ ur
            c += xr @ spec.S @ ur
        if spec.q is not None:
            g += X[k].T @ spec.q
        if spec.rl is not None:
            g += U[k].T @ spec.rl
        if spec.Rd is not None:
            if k >= 1:
                D = U[k] - U[k - 1]
                H += D.T @ spec.Rd @ D
            elif u_prev is not None:
                H += U[0].T @ spec.Rd @ U[0]
                g -= U[0].T @ spec.Rd @ u_prev
                c += 0.5 * u_prev @ spec.Rd @ u_prev
    if spec.QN is not None:
        H += X[N].T @ spec.QN @ X[N]
        g -= X[N].T @ spec.QN @ x_ref[N]
        c += 0.5 * x_ref[N] @ spec.QN @ x_ref[N]
    if spec.qN is not None:
        g += X[N].T @ spec.qN
    return H, g, c, X, U


def rows_in_v(spec, X, U, u_prev):
    """(row over v, constant, upper, soft) one-sided rows: row @ v + const <= upper."""
    N = spec.N
    out = []

    def two_sided(row, const, lo, up, soft):
        for i in range(row.shape[0]):
            if np.isfinite(up[i]):
                out.append((row[i], const[i], up[i], soft))
            if np.isfinite(lo[i]):
                out.append((-row[i], -const[i], -lo[i], soft))

    zero = lambda n: np.zeros(n)  # noqa: E731
    for k in range(1, N + 1):
        if spec.x_min is not None:
            two_sided(X[k], zero(X[k].shape[0]), spec.x_min[k - 1], spec.x_max[k - 1], False)
    for F, G, lo, up, soft in spec.rows:
        stages = range(N) if G is not None else range(1, N + 1)
        for k in stages:
            row = F @ X[k] + (G @ U[k] if G is not None else 0.0)
            two_sided(row, zero(row.shape[0]), lo, up, soft)
    if spec.terminal_H is not None:
        m = spec.terminal_H.shape[0]
        two_sided(spec.terminal_H @ X[N], zero(m), np.full(m, -np.inf), spec.terminal_h, False)
    if spec.du_max is not None:
        for k in range(N):
            if k == 0 and u_prev is None:
                continue
            row = U[k] - (U[k - 1] if k else 0.0)
            const = -u_prev if k == 0 else zero(U[0].shape[0])
            two_sided(row, const, spec.du_min, spec.du_max, False)
    return out


def solve_reference(spec, x0, x_ref=None, u_ref=None, u_prev=None, weights=None):
    """Solve the spec with Clarabel; returns (objective, u (S, N, nu), x (S, N+1, nx))."""
    nx, nu = spec.A[0].shape[0], spec.B[0].shape[1]
    N = spec.N
    x_ref = np.zeros((N + 1, nx)) if x_ref is None else np.broadcast_to(x_ref, (N + 1, nx))
    u_ref = np.zeros((N, nu)) if u_ref is None else np.broadcast_to(u_ref, (N, nu))
    seqs = scenario_sequences(spec)
    S = len(seqs)
    w = np.full(S, 1.0 / S) if weights is None else np.asarray(weights)
    nU = N * nu
    H_blocks, g_parts, G_rows, h_parts, soft_flags, owners = [], [], [], [], [], []
    const = 0.0
    Ts = []
    for s, seq in enumerate(seqs):
        T, t = condensed(spec, seq, x0)
        Ts.append((T, t))
        H, g, c, X, U = cost_in_v(spec, x_ref, u_ref, u_prev)
        H_blocks.append(w[s] * T.T @ H @ T)
        g_parts.append(w[s] * T.T @ (H @ t + g))
        const += w[s] * (0.5 * t @ H @ t + g @ t + c)
        for row, cst, up, soft in rows_in_v(spec, X, U, u_prev):
            full = np.zeros(S * nU)
            full[s * nU : (s + 1) * nU] = row @ T
            G_rows.append(full)
            h_parts.append(up - cst - row @ t)
            soft_flags.append(soft)
            owners.append(s)
    n_soft = int(np.sum(soft_flags))
    n = S * nU + n_soft
    P = np.zeros((n, n))
    P[: S * nU, : S * nU] = sp.block_diag(H_blocks).toarray()
    qv = np.concatenate([*g_parts, np.full(n_soft, spec.penalty)])
    G = np.zeros((len(G_rows), n))
    j = S * nU
    for i, (row, soft) in enumerate(zip(G_rows, soft_flags)):
        G[i, : S * nU] = row
        if soft:
            G[i, j] = -1.0
            j += 1
    h = np.array(h_parts)
    # non-anticipativity: scenarios with equal realisation prefixes share u_k
    eq = []
    for k in range(N):
        for s in range(1, S):
            shared = k < spec.r and (
                not spec.stagewise or seqs[s][: min(k, spec.r)] == seqs[0][: min(k, spec.r)]
            )
            if not spec.stagewise:
                partner = 0 if shared else None
            else:
                partner = (
                    next((t for t in range(s) if seqs[t][:k] == seqs[s][:k]), None)
                    if k < spec.r
                    else None
                )
            if partner is None:
                continue
            for i in range(nu):
                row = np.zeros(n)
                row[s * nU + k * nu + i] = 1.0
                row[partner * nU + k * nu + i] = -1.0
                eq.append(row)
    if spec.control_horizon is not None:
        M = spec.control_horizon
        for s in range(S):
            for k in range(M, N):
                for i in range(nu):
                    row = np.zeros(n)
                    row[s * nU + k * nu + i] = 1.0
                    row[s * nU + (k - 1) * nu + i] = -1.0
                    eq.append(row)
    A = np.array(eq) if eq else None
    b = np.zeros(len(eq)) if eq else None
    lb = np.concatenate(
        [
            np.tile(spec.u_min.ravel(), S) if spec.u_min is not None else np.full(S * nU, -np.inf),
            np.zeros(n_soft),
        ]
    )
    ub = np.concatenate(
        [
            np.tile(spec.u_max.ravel(), S) if spec.u_max is not None else np.full(S * nU, np.inf),
            np.full(n_soft, np.inf),
        ]
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # an infeasible instance is reported by sol.found
        sol = _solve(qpsolvers, P, qv, G, h, A, b, lb, ub, 1e-11)
        if not sol.found:  # "AlmostSolved" at the strict tolerances: Clarabel's defaults
            sol = _solve(qpsolvers, P, qv, G, h, A, b, lb, ub, 1e-8)
    assert sol.found, "reference QP not solved"
    z = sol.x
    obj = 0.5 * z @ P @ z + qv @ z + const
    u = z[: S * nU].reshape(S, N, nu)
    x = np.stack(
        [(T @ z[s * nU : (s + 1) * nU] + t)[: (N + 1) * nx] for s, (T, t) in enumerate(Ts)]
    )
    return obj, u, x.reshape(S, N + 1, nx)


def _solve(qpsolvers, P, qv, G, h, A, b, lb, ub, tol):
    return qpsolvers.solve_problem(
        qpsolvers.Problem(
            sp.csc_matrix(P),
            qv,
            sp.csc_matrix(G) if G.size else None,
            h if h.size else None,
            sp.csc_matrix(A) if A is not None else None,
            b,
            lb,
            ub,
        ),
        solver="clarabel",
        tol_gap_abs=tol,
        tol_gap_rel=tol,
        tol_feas=tol,
    )
