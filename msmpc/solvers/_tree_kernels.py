r"""Compiled kernels of the tree interior-point method (numba, cached on disk).

All data are flat arrays in the batched layout of :mod:`msmpc.solvers._tree_layout`
(nodes of one stage and shape side by side; every innermost loop runs over a batch's
lanes).  For the Newton system of the node QP with inequality weights
:math:`W = \Lambda S^{-1}`,

.. math::  \min_{\Delta v} \sum_n \tfrac12 \Delta v_n^\top M_n \Delta v_n
           + \hat g_n^\top \Delta v_n \quad\text{s.t.}\quad
           \Delta\tilde x_c = E_c \Delta v_{p(c)} + r_c ,

:math:`M_n = H_n + C_n^\top W_n C_n + \delta I`, the backward pass (children before their
parent) forms :math:`M_n \mathrel{+}= \sum_c E_c^\top P_c E_c`, factorises the decision block
:math:`M_{ww} = L L^\top`, keeps :math:`Y = L^{-1} M_{wx}` and passes
:math:`P_n = M_{xx} - Y^\top Y` up; the solve passes :math:`p_n` up the same way and
sweeps forward :math:`\Delta w = -L^{-\top}(Y \Delta\tilde x + L^{-1} m_w)`, with the
multipliers :math:`\Delta\pi_n = -(P_n \Delta\tilde x_n + p_n)` of the dynamics rows
(stationarity :math:`\dots + \pi_n - \sum_c E_c^\top \pi_c = 0`).  One factorisation per
interior-point iteration is :math:`O(\sum_n n_{v,n}^3)` dense work, no sparse pivoting.

The layout tuple ``L`` (:attr:`~msmpc.solvers._tree_layout.TreeLayout.kernel`) holds, per
batch: its first node and lane count (``start``, ``ns``), the sizes ``bk`` (:math:`n_v`),
``bnx`` (:math:`n_{\tilde x}`), ``bkp`` (the parent's :math:`n_v`, 0 at the roots), the
offsets of its ``M``/``H``, ``P``, ``E`` blocks, vectors and masks, and whether its
parents are one batch's lanes in order (``direct``); per node its parent's batch and lane
(``pb``, ``pl``, -1 at a root) and its own (``nbatch``, ``nlane``); the blocks ``Hb``,
``Eb`` and masks ``Hm``, ``Em``; per bound the position of its diagonal entry in ``M``,
its vector position and sign; the rows ``C`` as :class:`~msmpc.qp.NodeForm` stores them.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["inequality_work", "ipm_solve", "new_work", "start_work"]

# status codes of ipm_solve
CONVERGED, MAX_ITER, NUMERICAL = 0, 1, 2
#: Factor of the stopping rule's tolerances within which an iteration computes its residuals
#: (farther out they are predicted from the last step, :func:`_predict`).
NEAR = 100.0


@njit(cache=True, error_model="numpy")
def _rows_of(L, n):
    """Return node ``n``'s rows: its first vector position, lane stride, size, rows, C base."""
    ns, bk, off_vb, off_C, off_r, nbatch, nlane = L[1], L[2], L[8], L[21], L[22], L[24], L[25]
    b = nbatch[n]
    return off_vb[b] + nlane[n], ns[b], bk[b], off_r[n], off_r[n + 1], off_C[n]


@njit(cache=True, error_model="numpy")
def _blocks(L, W_r, W_b, delta, M):
    """``M = H + C' W C + bounds + delta I`` per node (lower triangles)."""
    ns, bk, off_M, Hb, C, bM = L[1], L[2], L[5], L[14], L[23], L[18]
    for b in range(ns.size):
        s, k, base = ns[b], bk[b], off_M[b]
        Mb = M[base : base + k * k * s].reshape((k, k, s))
        Hv = Hb[base : base + k * k * s].reshape((k, k, s))
        for i in range(k):
            for j in range(i + 1):
                for t in range(s):
                    Mb[i, j, t] = Hv[i, j, t]
            for t in range(s):
                Mb[i, i, t] += delta
    if W_r.size:
        nbatch, nlane = L[24], L[25]
        for n in range(nbatch.size):
            _, s, k, r0, r1, cb = _rows_of(L, n)
            base = off_M[nbatch[n]] + nlane[n]
            for r in range(r1 - r0):
                w = W_r[r0 + r]
                row = cb + r * k
                for i in range(k):
                    wc = w * C[row + i]
                    if wc != 0.0:
                        for j in range(i + 1):
                            M[base + (i * k + j) * s] += wc * C[row + j]
    for j in range(bM.size):
        M[bM[j]] += W_b[j]


@njit(cache=True, error_model="numpy")
def _cholesky(Mb, nx, k, s, acc):
    """Factorise the decision blocks of one batch in place (``L`` and ``Y``); any pivot floored."""
    bad = False
    for i in range(nx, k):  # row i of L (Cholesky of M_ww)
        for j in range(nx, i):
            for t in range(s):
                acc[t] = Mb[i, j, t]
            for m in range(nx, j):
                for t in range(s):
                    acc[t] -= Mb[i, m, t] * Mb[j, m, t]
            for t in range(s):
                Mb[i, j, t] = acc[t] / Mb[j, j, t]
        for t in range(s):
            acc[t] = Mb[i, i, t]
        for m in range(nx, i):
            for t in range(s):
                acc[t] -= Mb[i, m, t] * Mb[i, m, t]
        for t in range(s):
            a = acc[t]
            if a <= 1e-300:
                bad = True
                a = 1e-300
            Mb[i, i, t] = np.sqrt(a)
    for i in range(nx, k):  # Y rows (the M_wx block, in place)
        for m in range(nx, i):
            for j in range(nx):
                for t in range(s):
                    Mb[i, j, t] -= Mb[i, m, t] * Mb[m, j, t]
        for t in range(s):
            acc[t] = 1.0 / Mb[i, i, t]
        for j in range(nx):
            for t in range(s):
                Mb[i, j, t] *= acc[t]
    return bad


@njit(cache=True, error_model="numpy")
def _schur(Mb, Pb, nx, k, s):
    """``P = M_xx - Y'Y`` of one batch (full)."""
    for i in range(nx):
        for j in range(i + 1):
            for t in range(s):
                Pb[i, j, t] = Mb[i, j, t]
    for m in range(nx, k):
        for i in range(nx):
            for j in range(i + 1):
                for t in range(s):
                    Pb[i, j, t] -= Mb[m, i, t] * Mb[m, j, t]
    for i in range(nx):
        for j in range(i):
            for t in range(s):
                Pb[j, i, t] = Pb[i, j, t]


@njit(cache=True, error_model="numpy")
def _push_up(L, b, Pb, M, S, Q):
    """``M_p += E' P E`` from every lane of batch ``b`` into its parent (lower triangles)."""
    start, ns, bnx, bkp, off_M, off_E, off_em, pb, pl, direct, Eb, Em = (
        L[0], L[1], L[3], L[4], L[5], L[7], L[10], L[11], L[12], L[13], L[16], L[17])  # fmt: skip
    s, nx, kp, n0 = ns[b], bnx[b], bkp[b], start[b]
    Ev = Eb[off_E[b] : off_E[b + 1]].reshape((nx, kp, s))
    mask = Em[off_em[b] : off_em[b + 1]].reshape((nx, kp))
    Sb = S[: nx * kp * s].reshape((nx, kp, s))  # S = P E
    Sb[:, :, :] = 0.0
    for m in range(nx):
        for j in range(kp):
            if mask[m, j]:
                for i in range(nx):
                    for t in range(s):
                        Sb[i, j, t] += Pb[i, m, t] * Ev[m, j, t]
    Qb = Q[: kp * kp * s].reshape((kp, kp, s))  # Q = E' S (lower triangle)
    for a in range(kp):
        for j in range(a + 1):
            for t in range(s):
                Qb[a, j, t] = 0.0
    for m in range(nx):
        for a in range(kp):
            if mask[m, a]:
                for j in range(a + 1):
                    for t in range(s):
                        Qb[a, j, t] += Ev[m, a, t] * Sb[m, j, t]
    p0 = pb[n0]
    if direct[b]:
        Mp = M[off_M[p0] : off_M[p0] + kp * kp * s].reshape((kp, kp, s))
        for a in range(kp):
            for j in range(a + 1):
                for t in range(s):
                    Mp[a, j, t] += Qb[a, j, t]
        return
    for t in range(s - 1, -1, -1):  # children in reverse node order, as the sweep
        q = pb[n0 + t]
        ps, pbase = ns[q], off_M[q] + pl[n0 + t]
        for a in range(kp):
            for j in range(a + 1):
                M[pbase + (a * kp + j) * ps] += Qb[a, j, t]


@njit(cache=True, error_model="numpy")
def _factor(L, W_r, W_b, delta, M, Pm, S, Q, acc):
    """Factorise by the backward Riccati sweep (module docstring); M: lower triangles only."""
    ns, bk, bnx, bkp, off_M, off_P = L[1], L[2], L[3], L[4], L[5], L[6]
    _blocks(L, W_r, W_b, delta, M)
    bad = False
    for b in range(ns.size - 1, -1, -1):
        s, k, nx, base = ns[b], bk[b], bnx[b], off_M[b]
        Mb = M[base : base + k * k * s].reshape((k, k, s))
        bad |= _cholesky(Mb, nx, k, s, acc)
        Pb = Pm[off_P[b] : off_P[b + 1]].reshape((nx, nx, s))
        _schur(Mb, Pb, nx, k, s)
        if bkp[b] > 0:
            _push_up(L, b, Pb, M, S, Q)
    return bad


@njit(cache=True, error_model="numpy")
def _parent_vectors(L, b, src, tmp):
    """Batch ``b``'s parents' vectors of ``src`` as a ``(kp, s)`` view (gathered into ``tmp``)."""
    start, ns, bkp, off_vb, pb, pl, direct = L[0], L[1], L[4], L[8], L[11], L[12], L[13]
    s, kp, n0 = ns[b], bkp[b], start[b]
    if direct[b]:
        o = off_vb[pb[n0]]
        return src[o : o + kp * s].reshape((kp, s))
    out = tmp[: kp * s].reshape((kp, s))
    for t in range(s):
        q = pb[n0 + t]
        o, ps, lane = off_vb[q], ns[q], pl[n0 + t]
        for a in range(kp):
            out[a, t] = src[o + a * ps + lane]
    return out


@njit(cache=True, error_model="numpy")
def _scatter_parent(L, b, dst, a, vals, sign):
    """Entry ``a`` of lane ``t``'s parent vector in ``dst`` += ``sign * vals[t]``."""
    start, ns, off_vb, pb, pl, direct = L[0], L[1], L[8], L[11], L[12], L[13]
    s, n0 = ns[b], start[b]
    if direct[b]:
        row = off_vb[pb[n0]] + a * s
        d_ = dst[row : row + s]
        for t in range(s):
            d_[t] += sign * vals[t]
        return
    for t in range(s - 1, -1, -1):
        q = pb[n0 + t]
        dst[off_vb[q] + a * ns[q] + pl[n0 + t]] += sign * vals[t]


@njit(cache=True, error_model="numpy")
def _push_forward(L, b, src, offset, out, tmp):
    """``out = offset + E src_parent`` on batch ``b``'s augmented states (roots: offset)."""
    ns, bnx, bkp, off_E, off_vb, off_em, Eb, Em = (
        L[1], L[3], L[4], L[7], L[8], L[10], L[16], L[17])  # fmt: skip
    s, nx, kp, o = ns[b], bnx[b], bkp[b], off_vb[b]
    o_ = out[o : o + nx * s].reshape((nx, s))
    f_ = offset[o : o + nx * s].reshape((nx, s))
    for i in range(nx):
        for t in range(s):
            o_[i, t] = f_[i, t]
    if kp == 0:
        return
    Ev = Eb[off_E[b] : off_E[b + 1]].reshape((nx, kp, s))
    mask = Em[off_em[b] : off_em[b + 1]].reshape((nx, kp))
    p_ = _parent_vectors(L, b, src, tmp)
    for i in range(nx):
        for a in range(kp):
            if mask[i, a]:
                for t in range(s):
                    o_[i, t] += Ev[i, a, t] * p_[a, t]


@njit(cache=True, error_model="numpy")
def _solve(L, M, Pm, ghat, re, dv, dpi, mm, tv, pv, acc, tmp):
    """Solve the factorised Newton system for ``ghat``, ``re`` (module docstring)."""
    ns, bk, bnx, bkp, off_M, off_P, off_vb = L[1], L[2], L[3], L[4], L[5], L[6], L[8]
    off_E, off_em, Eb, Em = L[7], L[10], L[16], L[17]
    nb = ns.size
    for i in range(mm.size):
        mm[i] = ghat[i]
    for b in range(nb - 1, -1, -1):
        s, k, nx, kp, o = ns[b], bk[b], bnx[b], bkp[b], off_vb[b]
        Mb = M[off_M[b] : off_M[b + 1]].reshape((k, k, s))
        m_, t_, p_ = (mm[o : o + k * s].reshape((k, s)), tv[o : o + k * s].reshape((k, s)),
                      pv[o : o + k * s].reshape((k, s)))  # fmt: skip
        for i in range(nx, k):  # t = L^-1 m_w
            for t in range(s):
                acc[t] = m_[i, t]
            for m in range(nx, i):
                for t in range(s):
                    acc[t] -= Mb[i, m, t] * t_[m, t]
            for t in range(s):
                t_[i, t] = acc[t] / Mb[i, i, t]
        for j in range(nx):
            for t in range(s):
                p_[j, t] = m_[j, t]
        for m in range(nx, k):  # p = m_x - Y' t
            for j in range(nx):
                for t in range(s):
                    p_[j, t] -= Mb[m, j, t] * t_[m, t]
        if kp == 0:
            continue
        Pb = Pm[off_P[b] : off_P[b + 1]].reshape((nx, nx, s))
        r_ = re[o : o + k * s].reshape((k, s))
        up = tmp[: nx * s].reshape((nx, s))  # p + P r
        for i in range(nx):
            for t in range(s):
                up[i, t] = p_[i, t]
            for m in range(nx):
                for t in range(s):
                    up[i, t] += Pb[i, m, t] * r_[m, t]
        Ev = Eb[off_E[b] : off_E[b + 1]].reshape((nx, kp, s))
        mask = Em[off_em[b] : off_em[b + 1]].reshape((nx, kp))
        for a in range(kp):  # parent's m += E' (p + P r)
            any_a = False
            for t in range(s):
                acc[t] = 0.0
            for i in range(nx):
                if mask[i, a]:
                    any_a = True
                    for t in range(s):
                        acc[t] += Ev[i, a, t] * up[i, t]
            if any_a:
                _scatter_parent(L, b, mm, a, acc, 1.0)
    for b in range(nb):
        s, k, nx, o = ns[b], bk[b], bnx[b], off_vb[b]
        _push_forward(L, b, dv, re, dv, tmp)
        Mb = M[off_M[b] : off_M[b + 1]].reshape((k, k, s))
        d_, t_, p_ = (dv[o : o + k * s].reshape((k, s)), tv[o : o + k * s].reshape((k, s)),
                      pv[o : o + k * s].reshape((k, s)))  # fmt: skip
        for i in range(k - 1, nx - 1, -1):  # dw = -L^-T (Y dx + t)
            for t in range(s):
                acc[t] = t_[i, t]
            for j in range(nx):
                for t in range(s):
                    acc[t] += Mb[i, j, t] * d_[j, t]
            for m in range(i + 1, k):
                for t in range(s):
                    acc[t] += Mb[m, i, t] * d_[m, t]
            for t in range(s):
                d_[i, t] = -acc[t] / Mb[i, i, t]
        Pb = Pm[off_P[b] : off_P[b + 1]].reshape((nx, nx, s))
        q_ = dpi[o : o + k * s].reshape((k, s))
        for i in range(nx):
            for t in range(s):
                acc[t] = p_[i, t]
            for m in range(nx):
                for t in range(s):
                    acc[t] += Pb[i, m, t] * d_[m, t]
            for t in range(s):
                q_[i, t] = -acc[t]


@njit(cache=True, error_model="numpy")
def _max_abs(x):
    """Largest ``|x_i|`` (0 if empty), NaN if any entry is NaN (the norms and the checks)."""
    m = 0.0
    for i in range(x.size):
        a = abs(x[i])
        if a > m:
            m = a
        elif a != a:
            return np.nan
    return m


@njit(cache=True, error_model="numpy")
def _stationarity(L, g, v, pi, rd, hv, acc):
    """``rd = H v + g + pi`` (pi on augmented states); returns max |H v|, |g|, |pi|."""
    ns, bk, bnx, off_M, off_vb, off_hm, Hb, Hm = L[1], L[2], L[3], L[5], L[8], L[9], L[14], L[15]
    n_ep = 0.0
    for b in range(ns.size):
        s, k, nx, o = ns[b], bk[b], bnx[b], off_vb[b]
        Hv = Hb[off_M[b] : off_M[b + 1]].reshape((k, k, s))
        mask = Hm[off_hm[b] : off_hm[b + 1]].reshape((k, k))
        v_, g_ = v[o : o + k * s].reshape((k, s)), g[o : o + k * s].reshape((k, s))
        r_, h_ = rd[o : o + k * s].reshape((k, s)), hv[o : o + k * s].reshape((k, s))
        for i in range(k):
            for t in range(s):
                acc[t] = 0.0
            for j in range(k):
                if mask[i, j]:
                    for t in range(s):
                        acc[t] += Hv[i, j, t] * v_[j, t]
            for t in range(s):
                h_[i, t] = acc[t]
                r_[i, t] = acc[t] + g_[i, t]
        p_ = pi[o : o + nx * s]
        q_ = rd[o : o + nx * s]
        for i in range(nx * s):
            q_[i] += p_[i]
        n_ep = max(n_ep, _max_abs(p_))
    return _max_abs(hv), _max_abs(g), n_ep


@njit(cache=True, error_model="numpy")
def _row_products(L, x, out):
    """``out_r = C_r x_n``: every node row against its node's vector."""
    C = L[23]
    for n in range(L[24].size):
        p0, s, k, r0, r1, cb = _rows_of(L, n)
        for r in range(r1 - r0):
            row = cb + r * k
            a = 0.0
            for j in range(k):
                a += C[row + j] * x[p0 + j * s]
            out[r0 + r] = a


@njit(cache=True, error_model="numpy")
def _add_row_terms(L, w, out):
    """``out_n += C_n' w_n``: every node's rows into its vector; returns max ``|C_rj w_r|``."""
    C = L[23]
    m = 0.0
    for n in range(L[24].size):
        p0, s, k, r0, r1, cb = _rows_of(L, n)
        for r in range(r1 - r0):
            row = cb + r * k
            for j in range(k):
                t = C[row + j] * w[r0 + r]
                out[p0 + j * s] += t
                m = max(m, abs(t))
    return m


@njit(cache=True, error_model="numpy")
def _residuals(L, data, it, res, norms, acc, tmp, hv):
    """Residuals and the sizes of the terms they are judged against (``norms``)."""
    ns, bnx, bkp, off_vb, bpos, bsgn = L[1], L[3], L[4], L[8], L[19], L[20]
    off_E, off_em, Eb, Em = L[7], L[10], L[16], L[17]
    g, e, d, beta = data
    v, pi, s_r, lam_r, s_b, lam_b = it
    rd, re, rp_r, rp_b = res
    n_hv, n_g, n_ep = _stationarity(L, g, v, pi, rd, hv, acc)
    n_ct = n_cv = n_d = n_x = 0.0
    if lam_r.size:
        _row_products(L, v, rp_r)
        n_ct = _add_row_terms(L, lam_r, rd)
        for ri in range(rp_r.size):
            n_cv = max(n_cv, abs(rp_r[ri]))
            n_d = max(n_d, abs(d[ri]))
            rp_r[ri] = rp_r[ri] + s_r[ri] - d[ri]
    for j in range(bpos.size):
        val = bsgn[j] * v[bpos[j]]
        rd[bpos[j]] += bsgn[j] * lam_b[j]
        n_ct = max(n_ct, abs(lam_b[j]))
        rp_b[j] = val + s_b[j] - beta[j]
        n_cv = max(n_cv, abs(val))
        n_d = max(n_d, abs(beta[j]))
    for b in range(ns.size):
        s, nx, kp, o = ns[b], bnx[b], bkp[b], off_vb[b]
        _push_forward(L, b, v, e, re, tmp)  # re = E v_p + e - x
        r_, v_ = re[o : o + nx * s], v[o : o + nx * s]
        for i in range(nx * s):
            r_[i] -= v_[i]
        n_x = max(n_x, _max_abs(e[o : o + nx * s]), _max_abs(v_) if kp > 0 else 0.0)
        if kp == 0:
            continue
        # the parent's rd -= E' pi (written out here and in _solve: a shared helper call
        # measured 1.5x slower in both loops, inlined 1.1x)
        Ev = Eb[off_E[b] : off_E[b + 1]].reshape((nx, kp, s))
        mask = Em[off_em[b] : off_em[b + 1]].reshape((nx, kp))
        p_ = pi[o : o + nx * s].reshape((nx, s))
        for a in range(kp):
            any_a = False
            for t in range(s):
                acc[t] = 0.0
            for i in range(nx):
                if mask[i, a]:
                    any_a = True
                    for t in range(s):
                        acc[t] += Ev[i, a, t] * p_[i, t]
            if any_a:
                _scatter_parent(L, b, rd, a, acc, -1.0)
    norms[0] = max(n_hv, n_g, n_ct, n_ep)  # dual
    norms[1] = max(n_cv, n_d, n_x)  # primal


@njit(cache=True, error_model="numpy")
def _rhs(L, it, res, rc_r, rc_b, ghat):
    """``ghat = rd + C' ((lam rp - rc) / s)``."""
    bpos, bsgn, C = L[19], L[20], L[23]
    v, pi, s_r, lam_r, s_b, lam_b = it
    rd, re, rp_r, rp_b = res
    for i in range(ghat.size):
        ghat[i] = rd[i]
    if lam_r.size:
        for n in range(L[24].size):
            p0, s, k, r0, r1, cb = _rows_of(L, n)
            for r in range(r1 - r0):
                ri = r0 + r
                t = (lam_r[ri] * rp_r[ri] - rc_r[ri]) / s_r[ri]
                row = cb + r * k
                for j in range(k):
                    ghat[p0 + j * s] += C[row + j] * t
    for j in range(bpos.size):
        t = (lam_b[j] * rp_b[j] - rc_b[j]) / s_b[j]
        ghat[bpos[j]] += bsgn[j] * t


@njit(cache=True, error_model="numpy")
def _slack_steps(L, it, res, dv, rc_r, rc_b, ds_r, dl_r, ds_b, dl_b):
    """``ds = -rp - C dv``, ``dlam = (-rc - lam ds) / s``."""
    bpos, bsgn = L[19], L[20]
    v, pi, s_r, lam_r, s_b, lam_b = it
    rd, re, rp_r, rp_b = res
    if lam_r.size:
        _row_products(L, dv, ds_r)
        for ri in range(ds_r.size):
            ds_r[ri] = -rp_r[ri] - ds_r[ri]
            dl_r[ri] = (-rc_r[ri] - lam_r[ri] * ds_r[ri]) / s_r[ri]
    for j in range(bpos.size):
        ds_b[j] = -rp_b[j] - bsgn[j] * dv[bpos[j]]
        dl_b[j] = (-rc_b[j] - lam_b[j] * ds_b[j]) / s_b[j]


@njit(cache=True)
def _dot(a, b):
    acc = 0.0
    for i in range(a.size):
        acc += a[i] * b[i]
    return acc


@njit(cache=True, error_model="numpy")
def start_work(L):
    """Scratch of the start's factorisation: ``M0, P0`` and ``(delta, floored, valid)``."""
    return np.zeros(L[5][-1]), np.zeros(L[6][-1]), np.zeros(3)


@njit(cache=True, error_model="numpy")
def _start_factor(L, s_r, s_b, delta, work, start):
    """Factorise the start's Newton matrix (every weight 1) once per layout and ``delta``.

    It depends on ``H``, ``C`` and ``delta`` only, so later solves on the same layout
    reuse ``start``'s factors (the same numbers).  Returns ``M0, P0`` and whether a pivot
    was floored.
    """
    M0, P0, state = start
    if not (state[2] == 1.0 and state[0] == delta):
        state[1] = 1.0 if _factor(L, s_r, s_b, delta, M0, P0, work[2], work[3], work[4]) else 0.0
        state[0], state[2] = delta, 1.0
    return M0, P0, state[1] == 1.0


@njit(cache=True, error_model="numpy")
def _initial_point(L, data, it, res, work, start, delta):
    """CVXOPT's start: v minimises 1/2 v'Hv + g'v + 1/2 |Cv - d|^2 on the dynamics.

    The row residual z = Cv - d gives s = -z and lam = z, each shifted positive.
    Returns the mean complementarity and whether a pivot was floored.
    """
    g, e, d, beta = data
    v, pi, s_r, lam_r, s_b, lam_b = it
    rd, re, rp_r, rp_b = res
    M, Pm, S, Q, acc, tmp, ghat, dv, dpi, mm, tv, pv, hv = work
    lam_r[:] = 0.0
    lam_b[:] = 0.0
    s_r[:] = 1.0
    s_b[:] = 1.0
    for i in range(rd.size):  # the residuals at v = pi = lam = 0, s = 1 (_residuals there)
        rd[i] = g[i] + 0.0
        re[i] = e[i] + 0.0
    for i in range(rp_r.size):
        rp_r[i] = 1.0 - d[i]
    for i in range(rp_b.size):
        rp_b[i] = 1.0 - beta[i]
    M0, P0, bad = _start_factor(L, s_r, s_b, delta, work, start)
    _rhs(L, it, res, d, beta, ghat)  # ghat = g - C'd
    _solve(L, M0, P0, ghat, re, dv, dpi, mm, tv, pv, acc, tmp)
    v += dv
    pi += dpi
    s_r[:] = 0.0
    s_b[:] = 0.0
    _residuals(L, data, it, res, np.zeros(2), acc, tmp, hv)
    m = s_r.size + s_b.size
    if m == 0:
        return 0.0, bad
    z_max = max(np.max(rp_r) if rp_r.size else -1e300, np.max(rp_b) if rp_b.size else -1e300)
    z_min = min(np.min(rp_r) if rp_r.size else 1e300, np.min(rp_b) if rp_b.size else 1e300)
    s_shift = 0.0 if z_max < 0.0 else 1.0 + z_max
    l_shift = 0.0 if z_min > 0.0 else 1.0 - z_min
    s_r[:] = -rp_r + s_shift
    lam_r[:] = rp_r + l_shift
    s_b[:] = -rp_b + s_shift
    lam_b[:] = rp_b + l_shift
    return (_dot(s_r, lam_r) + _dot(s_b, lam_b)) / m, bad


@njit(cache=True, error_model="numpy")
def _direction(L, it, res, work, rc_r, rc_b, steps):
    """One Newton direction for the complementarity target ``rc`` into ``steps``."""
    M, Pm, S, Q, acc, tmp, ghat, dv, dpi, mm, tv, pv, hv = work
    ds_r, dl_r, ds_b, dl_b = steps
    _rhs(L, it, res, rc_r, rc_b, ghat)
    _solve(L, M, Pm, ghat, res[1], dv, dpi, mm, tv, pv, acc, tmp)
    _slack_steps(L, it, res, dv, rc_r, rc_b, ds_r, dl_r, ds_b, dl_b)


@njit(cache=True, error_model="numpy")
def _shifted_dot(s, ds, ap, lam, dl, ad):
    """``(s + ap ds)' (lam + ad dl)``."""
    acc = 0.0
    for i in range(s.size):
        acc += (s[i] + ap * ds[i]) * (lam[i] + ad * dl[i])
    return acc


@njit(cache=True, error_model="numpy")
def _corrector_target(s, lam, ds, dl, sm, out):
    """``out = s lam + ds dl - sm``: Mehrotra's complementarity target."""
    for i in range(out.size):
        out[i] = s[i] * lam[i] + ds[i] * dl[i] - sm
    return out


@njit(cache=True, error_model="numpy")
def _weights(s, lam, w, prod):
    """``w = lam / s`` (the Newton matrix's weights) and ``prod = s lam``, in one pass."""
    for i in range(s.size):
        w[i] = lam[i] / s[i]
        prod[i] = s[i] * lam[i]


@njit(cache=True)
def _step_pair(s, ds, lam, dl, tau):
    """Return the longest steps (at most 1, ``tau`` of the way to the bound) along ``ds``, ``dl``.

    ``s + a_s ds >= (1 - tau) s`` and ``lam + a_l dl >= (1 - tau) lam``, both in one pass.
    """
    a_s, a_l = 1.0, 1.0
    for i in range(s.size):
        if ds[i] < 0.0:
            a_s = min(a_s, -tau * s[i] / ds[i])
        if dl[i] < 0.0:
            a_l = min(a_l, -tau * lam[i] / dl[i])
    return a_s, a_l


@njit(cache=True, error_model="numpy")
def _axpy2(alpha, dx, x, dy, y):
    """``x += alpha dx`` and ``y += alpha dy`` (arrays of one size) in one pass."""
    for i in range(x.size):
        x[i] += alpha * dx[i]
        y[i] += alpha * dy[i]


@njit(cache=True, error_model="numpy")
def inequality_work(m_r, m_b):
    """Scratch of the inequality steps: weights, affine and corrected steps, targets."""
    return (np.zeros(m_r), np.zeros(m_b), np.zeros(m_r), np.zeros(m_r), np.zeros(m_b),
            np.zeros(m_b), np.zeros(m_r), np.zeros(m_r), np.zeros(m_b), np.zeros(m_b),
            np.zeros(m_r), np.zeros(m_b))  # fmt: skip


@njit(cache=True, error_model="numpy")
def _predictor_corrector(L, it, res, work, iw, mu, mu0, delta):
    """Mehrotra's step: affine direction, centring from its gain, corrected direction.

    Returns the step length taken (-1 when it is too short to go on).
    """
    v, pi, s_r, lam_r, s_b, lam_b = it
    dv, dpi = work[7], work[8]
    w_r, w_b, a0, a1, a2, a3, d0, d1, d2, d3, rc_r, rc_b = iw
    m = s_r.size + s_b.size
    M, Pm, S, Q, acc = work[0], work[1], work[2], work[3], work[4]
    _weights(s_r, lam_r, w_r, rc_r)
    _weights(s_b, lam_b, w_b, rc_b)
    _factor(L, w_r, w_b, delta, M, Pm, S, Q, acc)
    aff = (a0, a1, a2, a3)
    _direction(L, it, res, work, rc_r, rc_b, aff)
    sp_r, sd_r = _step_pair(s_r, a0, lam_r, a1, 1.0)
    sp_b, sd_b = _step_pair(s_b, a2, lam_b, a3, 1.0)
    ap, ad = min(sp_r, sp_b), min(sd_r, sd_b)
    mu_aff = (_shifted_dot(s_r, a0, ap, lam_r, a1, ad)
              + _shifted_dot(s_b, a2, ap, lam_b, a3, ad)) / m  # fmt: skip
    sigma = min(1.0, (mu_aff / mu) ** 3) if mu > 0.0 else 0.0
    steps = (d0, d1, d2, d3)
    sm = sigma * mu
    _direction(L, it, res, work, _corrector_target(s_r, lam_r, a0, a1, sm, rc_r),
               _corrector_target(s_b, lam_b, a2, a3, sm, rc_b), steps)  # fmt: skip
    tau = min(0.9999, max(0.99, 1.0 - mu / mu0))
    cp_r, cd_r = _step_pair(s_r, d0, lam_r, d1, tau)
    cp_b, cd_b = _step_pair(s_b, d2, lam_b, d3, tau)
    alpha = min(cp_r, cp_b, cd_r, cd_b)
    if alpha < 1e-12:
        return -1.0
    _axpy2(alpha, dv, v, dpi, pi)
    _axpy2(alpha, d0, s_r, d1, lam_r)
    _axpy2(alpha, d2, s_b, d3, lam_b)
    return alpha


@njit(cache=True, error_model="numpy")
def _max_product(a, b):
    """Largest ``a_i b_i`` (0 if empty), NaN if any product is NaN."""
    m = 0.0
    for i in range(a.size):
        p = a[i] * b[i]
        if p > m:
            m = p
        elif p != p:
            return np.nan
    return m


@njit(cache=True, error_model="numpy")
def _converged(res, it, norms, eps_abs, eps_rel, eps_gap):
    """-1: not finite; 1: residuals and every complementarity product small; 0: go on."""
    rd, re, rp_r, rp_b = res
    v, pi, s_r, lam_r, s_b, lam_b = it
    r_d, r_e = _max_abs(rd), _max_abs(re)
    r_r, r_b = _max_abs(rp_r), _max_abs(rp_b)
    c_r, c_b = _max_product(s_r, lam_r), _max_product(s_b, lam_b)
    for val in (r_d, r_e, r_r, r_b, c_r, c_b):
        if not np.isfinite(val):
            return -1
    r_p, c_max = max(r_e, r_r, r_b), max(c_r, c_b)
    small = r_d <= eps_abs + eps_rel * norms[0] and r_p <= eps_abs + eps_rel * norms[1]
    return 1 if small and c_max <= eps_abs * eps_abs + eps_gap * norms[0] * norms[1] else 0


@njit(cache=True, error_model="numpy")
def _predict(res, alpha, delta, dv):
    """Residuals after a step of length ``alpha`` along ``dv``, to rounding.

    The Newton direction zeroes the linearised dynamics and slack rows by construction and
    the stationarity rows up to the static regularisation (it solves the system with
    ``M + delta I``), so the step leaves ``(1 - alpha)`` of each residual and
    ``rd = (1 - alpha) rd - alpha delta dv``.
    """
    f = 1.0 - alpha
    rd = res[0]
    for i in range(rd.size):
        rd[i] = f * rd[i] - alpha * delta * dv[i]
    for r in res[1:]:
        for i in range(r.size):
            r[i] *= f


@njit(cache=True, error_model="numpy")
def _near(res, it, norms, eps_abs, eps_rel, eps_gap):
    """Whether the stopping rule could hold within :data:`NEAR` (so residuals are computed).

    ``res`` are predicted residuals and ``norms`` the last computed sizes; a NaN anywhere
    counts as near (the exact residuals then report it).
    """
    rd, re, rp_r, rp_b = res
    v, pi, s_r, lam_r, s_b, lam_b = it
    r_p = max(_max_abs(re), _max_abs(rp_r), _max_abs(rp_b))
    c_max = max(_max_product(s_r, lam_r), _max_product(s_b, lam_b))
    far = (_max_abs(rd) > NEAR * (eps_abs + eps_rel * norms[0])
           or r_p > NEAR * (eps_abs + eps_rel * norms[1])
           or c_max > NEAR * (eps_abs * eps_abs + eps_gap * norms[0] * norms[1]))  # fmt: skip
    return not far


@njit(cache=True, error_model="numpy")
def new_work(L, max_lanes, max_nv):
    """Scratch of the sweeps for layout ``L``: ``M, P, S, Q, acc, tmp`` and seven vectors."""
    n_v = L[8][-1]
    block = max(1, max_nv * max_nv * max_lanes)
    return (np.zeros(L[5][-1]), np.zeros(L[6][-1]), np.zeros(block), np.zeros(block),
            np.zeros(max(1, max_lanes)), np.zeros(max(1, max_nv * max_lanes)), np.zeros(n_v),
            np.zeros(n_v), np.zeros(n_v), np.zeros(n_v), np.zeros(n_v), np.zeros(n_v),
            np.zeros(n_v))  # fmt: skip


@njit(cache=True, error_model="numpy")
def ipm_solve(L, work, iw, start, data, eps_abs, eps_rel, eps_gap, max_iter, delta):
    """Mehrotra predictor-corrector on the node QP; returns the point and a status code.

    ``L`` is the batched layout (module docstring), ``work`` and ``iw`` its scratch
    (:func:`new_work`, :func:`inequality_work`: reused from solve to solve, nothing read
    before it is written), ``start`` the start's factors (:func:`start_work`: computed by
    the first solve on the layout, read by the later ones), ``data`` the vectors
    ``(g, e, d, beta)`` with ``g`` and ``e`` batched.  Returns
    ``(status, iterations, v, pi, lam_r, lam_b)`` (``v``, ``pi`` batched); status 0
    converged (residuals below ``eps_abs + eps_rel * size``, every complementarity
    product below ``eps_abs**2 + eps_gap * dual size * primal size``), 1 out of
    iterations, 2 numerical trouble.  An iteration computes the residuals (a pass over
    every block) only when the ones predicted from the last step (:func:`_predict`, exact
    to rounding) are within :data:`NEAR` of the stopping rule; the rule is only ever
    tested on computed residuals.
    """
    n_v, m_r, m_b = L[8][-1], L[22][-1], L[19].size
    it = (np.zeros(n_v), np.zeros(n_v), np.ones(m_r), np.ones(m_r), np.ones(m_b), np.ones(m_b))
    res = (np.zeros(n_v), np.zeros(n_v), np.zeros(m_r), np.zeros(m_b))
    mu0, bad = _initial_point(L, data, it, res, work, start, delta)
    if m_r + m_b == 0:
        return (NUMERICAL if bad else CONVERGED), 1, it[0], it[1], it[3], it[5]
    norms = np.zeros(2)
    status = MAX_ITER
    k = 0
    exact = True
    for k in range(1, max_iter + 1):  # noqa: B007 - the count is returned
        if exact:
            _residuals(L, data, it, res, norms, work[4], work[5], work[12])
            state = _converged(res, it, norms, eps_abs, eps_rel, eps_gap)
            if state != 0:
                status = CONVERGED if state == 1 else NUMERICAL
                break
        mu = (_dot(it[2], it[3]) + _dot(it[4], it[5])) / (m_r + m_b)
        alpha = _predictor_corrector(L, it, res, work, iw, mu, mu0, delta)
        if alpha < 0.0:
            status = NUMERICAL
            break
        _predict(res, alpha, delta, work[7])
        exact = _near(res, it, norms, eps_abs, eps_rel, eps_gap)
    return status, k, it[0], it[1], it[3], it[5]
