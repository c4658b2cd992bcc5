r"""Compiled kernels of the tree interior-point method (numba, cached on disk).

All data are flat arrays in the layout of :class:`msmpc.qp.NodeForm`.  For the Newton
system of the node QP with inequality weights :math:`W = \Lambda S^{-1}`,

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
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["ipm_solve"]

# status codes of ipm_solve
CONVERGED, MAX_ITER, NUMERICAL = 0, 1, 2


@njit(cache=True, error_model="numpy")
def _blocks(f, W_r, W_b, delta, M):
    """``M = H + C' W C + bounds + delta I`` per node (lower triangles)."""
    parent, nxt, nv, off_v, off_H, off_P, off_E, off_C, off_r, off_b, H, E, C, bpos, bsgn = f
    nn = parent.size
    for n in range(nn):  # M = H + C' W C + bounds + delta I (lower triangle)
        k = nv[n]
        base = off_H[n]
        for i in range(k):
            for j in range(i + 1):
                M[base + i * k + j] = H[base + i * k + j]
            M[base + i * k + i] += delta
        cb = off_C[n]
        for r in range(off_r[n + 1] - off_r[n]):
            w = W_r[off_r[n] + r]
            row = cb + r * k
            for i in range(k):
                wc = w * C[row + i]
                if wc != 0.0:
                    for j in range(i + 1):
                        M[base + i * k + j] += wc * C[row + j]
        for j in range(off_b[n], off_b[n + 1]):
            li = bpos[j] - off_v[n]
            M[base + li * k + li] += W_b[j]


@njit(cache=True, error_model="numpy")
def _factor(f, W_r, W_b, delta, M, Pm, scratch):
    """Factorise by the backward Riccati sweep (module docstring); M: lower triangles only."""
    parent, nxt, nv, off_v, off_H, off_P, off_E, off_C, off_r, off_b, H, E, C, bpos, bsgn = f
    _blocks(f, W_r, W_b, delta, M)
    bad = False
    for n in range(parent.size - 1, -1, -1):
        k = nv[n]
        nx = nxt[n]
        base = off_H[n]
        for i in range(nx, k):  # row i of L (Cholesky of M_ww) and of Y = L^-1 M_wx
            ri = base + i * k
            for j in range(nx, i):
                acc = M[ri + j]
                rj = base + j * k
                for m in range(nx, j):
                    acc -= M[ri + m] * M[rj + m]
                M[ri + j] = acc / M[rj + j]
            acc = M[ri + i]
            for m in range(nx, i):
                acc -= M[ri + m] * M[ri + m]
            if acc <= 1e-300:
                bad = True
                acc = 1e-300
            M[ri + i] = np.sqrt(acc)
        for i in range(nx, k):  # Y rows (the M_wx block, in place)
            ri = base + i * k
            for m in range(nx, i):
                lim = M[ri + m]
                rm = base + m * k
                for j in range(nx):
                    M[ri + j] -= lim * M[rm + j]
            inv = 1.0 / M[ri + i]
            for j in range(nx):
                M[ri + j] *= inv
        pb = off_P[n]
        for i in range(nx):  # P = M_xx - Y'Y (full)
            for j in range(i + 1):
                Pm[pb + i * nx + j] = M[base + i * k + j]
        for m in range(nx, k):
            rm = base + m * k
            for i in range(nx):
                yi = M[rm + i]
                for j in range(i + 1):
                    Pm[pb + i * nx + j] -= yi * M[rm + j]
        for i in range(nx):
            for j in range(i):
                Pm[pb + j * nx + i] = Pm[pb + i * nx + j]
        p = parent[n]
        if p < 0:
            continue
        kp = nv[p]
        eb = off_E[n]
        for i in range(nx * kp):
            scratch[i] = 0.0
        for m in range(nx):  # scratch = P E (nx x kp), zero entries of E skipped
            em = eb + m * kp
            for j in range(kp):
                ej = E[em + j]
                if ej != 0.0:
                    for i in range(nx):
                        scratch[i * kp + j] += Pm[pb + i * nx + m] * ej
        bp = off_H[p]
        for m in range(nx):  # M_p += E' (P E), lower triangle, zero entries of E skipped
            em = eb + m * kp
            sm = m * kp
            for a in range(kp):
                e = E[em + a]
                if e != 0.0:
                    ra = bp + a * kp
                    for j in range(a + 1):
                        M[ra + j] += e * scratch[sm + j]
    return bad


@njit(cache=True, error_model="numpy")
def _push_forward(f, n, src, offset, out):
    """``out_n = offset_n + E_n src_{p(n)}`` on node ``n``'s augmented state (roots: offset)."""
    parent, nxt, nv, off_v, off_E, E = f[0], f[1], f[2], f[3], f[6], f[11]
    o, p = off_v[n], parent[n]
    for i in range(nxt[n]):
        acc = offset[o + i]
        if p >= 0:
            kp, op, row = nv[p], off_v[p], off_E[n] + i * nv[p]
            for a in range(kp):
                if E[row + a] != 0.0:  # E is sparse (dynamics, input copies)
                    acc += E[row + a] * src[op + a]
        out[o + i] = acc


@njit(cache=True, error_model="numpy")
def _solve(f, M, Pm, ghat, re, dv, dpi, mm, tv, pv):
    """Solve the factorised Newton system for ``ghat``, ``re`` (module docstring)."""
    parent, nxt, nv, off_v, off_H, off_P, off_E, off_C, off_r, off_b, H, E, C, bpos, bsgn = f
    nn = parent.size
    for i in range(mm.size):
        mm[i] = ghat[i]
    for n in range(nn - 1, -1, -1):
        k = nv[n]
        nx = nxt[n]
        base = off_H[n]
        o = off_v[n]
        for i in range(nx, k):  # t = L^-1 m_w
            acc = mm[o + i]
            for m in range(nx, i):
                acc -= M[base + i * k + m] * tv[o + m]
            tv[o + i] = acc / M[base + i * k + i]
        for j in range(nx):
            pv[o + j] = mm[o + j]
        for m in range(nx, k):  # p = m_x - Y' t
            tm = tv[o + m]
            rm = base + m * k
            for j in range(nx):
                pv[o + j] -= M[rm + j] * tm
        p = parent[n]
        if p >= 0:
            kp = nv[p]
            eb = off_E[n]
            pb = off_P[n]
            op = off_v[p]
            for i in range(nx):
                acc = pv[o + i]
                for m in range(nx):
                    acc += Pm[pb + i * nx + m] * re[o + m]
                if acc != 0.0:
                    for a in range(kp):
                        if E[eb + i * kp + a] != 0.0:
                            mm[op + a] += E[eb + i * kp + a] * acc
    for n in range(nn):
        k = nv[n]
        nx = nxt[n]
        base = off_H[n]
        o = off_v[n]
        _push_forward(f, n, dv, re, dv)
        for i in range(k - 1, nx - 1, -1):  # dw = -L^-T (Y dx + t)
            acc = tv[o + i]
            for j in range(nx):
                acc += M[base + i * k + j] * dv[o + j]
            for m in range(i + 1, k):
                acc += M[base + m * k + i] * dv[o + m]
            dv[o + i] = -acc / M[base + i * k + i]
        pb = off_P[n]
        for i in range(nx):
            acc = pv[o + i]
            for m in range(nx):
                acc += Pm[pb + i * nx + m] * dv[o + m]
            dpi[o + i] = -acc


@njit(cache=True, error_model="numpy")
def _residuals(f, data, it, res, norms):
    """Residuals and the sizes of the terms they are judged against (``norms``)."""
    parent, nxt, nv, off_v, off_H, off_P, off_E, off_C, off_r, off_b, H, E, C, bpos, bsgn = f
    g, e, d, beta = data
    v, pi, s_r, lam_r, s_b, lam_b = it
    rd, re, rp_r, rp_b = res
    nn = parent.size
    n_hv = n_g = n_ct = n_ep = n_cv = n_d = n_x = 0.0
    for n in range(nn):
        k = nv[n]
        o = off_v[n]
        base = off_H[n]
        for i in range(k):
            acc = 0.0
            for j in range(k):
                acc += H[base + i * k + j] * v[o + j]
            n_hv = max(n_hv, abs(acc))
            n_g = max(n_g, abs(g[o + i]))
            rd[o + i] = acc + g[o + i]
        for i in range(nxt[n]):
            rd[o + i] += pi[o + i]
            n_ep = max(n_ep, abs(pi[o + i]))
        cb = off_C[n]
        for r in range(off_r[n + 1] - off_r[n]):
            ri = off_r[n] + r
            row = cb + r * k
            acc = 0.0
            for j in range(k):
                acc += C[row + j] * v[o + j]
                rd[o + j] += C[row + j] * lam_r[ri]
                n_ct = max(n_ct, abs(C[row + j] * lam_r[ri]))
            rp_r[ri] = acc + s_r[ri] - d[ri]
            n_cv = max(n_cv, abs(acc))
            n_d = max(n_d, abs(d[ri]))
        for j in range(off_b[n], off_b[n + 1]):
            val = bsgn[j] * v[bpos[j]]
            rd[bpos[j]] += bsgn[j] * lam_b[j]
            n_ct = max(n_ct, abs(lam_b[j]))
            rp_b[j] = val + s_b[j] - beta[j]
            n_cv = max(n_cv, abs(val))
            n_d = max(n_d, abs(beta[j]))
    for n in range(nn):
        o = off_v[n]
        p = parent[n]
        _push_forward(f, n, v, e, re)  # re = E v_p + e - x
        for i in range(nxt[n]):
            re[o + i] -= v[o + i]
            n_x = max(n_x, abs(e[o + i]), abs(v[o + i]) if p >= 0 else 0.0)
        if p >= 0:
            kp, op, eb = nv[p], off_v[p], off_E[n]
            for i in range(nxt[n]):
                pe = pi[o + i]
                for a in range(kp):
                    rd[op + a] -= E[eb + i * kp + a] * pe
    norms[0] = max(n_hv, n_g, n_ct, n_ep)  # dual
    norms[1] = max(n_cv, n_d, n_x)  # primal


@njit(cache=True, error_model="numpy")
def _rhs(f, it, res, rc_r, rc_b, ghat):
    """``ghat = rd + C' ((lam rp - rc) / s)``."""
    parent, nxt, nv, off_v, off_H, off_P, off_E, off_C, off_r, off_b, H, E, C, bpos, bsgn = f
    v, pi, s_r, lam_r, s_b, lam_b = it
    rd, re, rp_r, rp_b = res
    for i in range(ghat.size):
        ghat[i] = rd[i]
    for n in range(nv.size):
        k = nv[n]
        o = off_v[n]
        cb = off_C[n]
        for r in range(off_r[n + 1] - off_r[n]):
            ri = off_r[n] + r
            t = (lam_r[ri] * rp_r[ri] - rc_r[ri]) / s_r[ri]
            row = cb + r * k
            for j in range(k):
                ghat[o + j] += C[row + j] * t
        for j in range(off_b[n], off_b[n + 1]):
            t = (lam_b[j] * rp_b[j] - rc_b[j]) / s_b[j]
            ghat[bpos[j]] += bsgn[j] * t


@njit(cache=True, error_model="numpy")
def _slack_steps(f, it, res, dv, rc_r, rc_b, ds_r, dl_r, ds_b, dl_b):
    """``ds = -rp - C dv``, ``dlam = (-rc - lam ds) / s``."""
    parent, nxt, nv, off_v, off_H, off_P, off_E, off_C, off_r, off_b, H, E, C, bpos, bsgn = f
    v, pi, s_r, lam_r, s_b, lam_b = it
    rd, re, rp_r, rp_b = res
    for n in range(nv.size):
        k = nv[n]
        o = off_v[n]
        cb = off_C[n]
        for r in range(off_r[n + 1] - off_r[n]):
            ri = off_r[n] + r
            row = cb + r * k
            acc = 0.0
            for j in range(k):
                acc += C[row + j] * dv[o + j]
            ds_r[ri] = -rp_r[ri] - acc
            dl_r[ri] = (-rc_r[ri] - lam_r[ri] * ds_r[ri]) / s_r[ri]
        for j in range(off_b[n], off_b[n + 1]):
            ds_b[j] = -rp_b[j] - bsgn[j] * dv[bpos[j]]
            dl_b[j] = (-rc_b[j] - lam_b[j] * ds_b[j]) / s_b[j]


@njit(cache=True)
def _max_step(x, dx, tau):
    alpha = 1.0
    for i in range(x.size):
        if dx[i] < 0.0:
            alpha = min(alpha, -tau * x[i] / dx[i])
    return alpha


@njit(cache=True)
def _dot(a, b):
    acc = 0.0
    for i in range(a.size):
        acc += a[i] * b[i]
    return acc


@njit(cache=True, error_model="numpy")
def _initial_point(f, data, it, res, work, delta):
    """CVXOPT's start: v minimises 1/2 v'Hv + g'v + 1/2 |Cv - d|^2 on the dynamics.

    The row residual z = Cv - d gives s = -z and lam = z, each shifted positive.
    Returns the mean complementarity and whether a pivot was floored.
    """
    g, e, d, beta = data
    v, pi, s_r, lam_r, s_b, lam_b = it
    rd, re, rp_r, rp_b = res
    M, Pm, scratch, ghat, dv, dpi, mm, tv, pv = work
    lam_r[:] = 0.0
    lam_b[:] = 0.0
    s_r[:] = 1.0
    s_b[:] = 1.0
    norms = np.zeros(2)
    _residuals(f, data, it, res, norms)
    bad = _factor(f, s_r, s_b, delta, M, Pm, scratch)
    _rhs(f, it, res, d, beta, ghat)  # ghat = g - C'd
    _solve(f, M, Pm, ghat, re, dv, dpi, mm, tv, pv)
    v += dv
    pi += dpi
    s_r[:] = 0.0
    s_b[:] = 0.0
    _residuals(f, data, it, res, norms)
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
def _direction(f, it, res, work, rc_r, rc_b, steps):
    """One Newton direction for the complementarity target ``rc`` into ``steps``."""
    M, Pm, scratch, ghat, dv, dpi, mm, tv, pv = work
    ds_r, dl_r, ds_b, dl_b = steps
    _rhs(f, it, res, rc_r, rc_b, ghat)
    _solve(f, M, Pm, ghat, res[1], dv, dpi, mm, tv, pv)
    _slack_steps(f, it, res, dv, rc_r, rc_b, ds_r, dl_r, ds_b, dl_b)


@njit(cache=True, error_model="numpy")
def _predictor_corrector(f, it, res, work, mu, mu0, delta):
    """Mehrotra's step: affine direction, centring from its gain, corrected direction."""
    v, pi, s_r, lam_r, s_b, lam_b = it
    M, Pm, scratch, ghat, dv, dpi, mm, tv, pv = work
    m = s_r.size + s_b.size
    _factor(f, lam_r / s_r, lam_b / s_b, delta, M, Pm, scratch)
    aff = (np.zeros(s_r.size), np.zeros(s_r.size), np.zeros(s_b.size), np.zeros(s_b.size))
    _direction(f, it, res, work, s_r * lam_r, s_b * lam_b, aff)
    ap = min(_max_step(s_r, aff[0], 1.0), _max_step(s_b, aff[2], 1.0))
    ad = min(_max_step(lam_r, aff[1], 1.0), _max_step(lam_b, aff[3], 1.0))
    mu_aff = (_dot(s_r + ap * aff[0], lam_r + ad * aff[1])
              + _dot(s_b + ap * aff[2], lam_b + ad * aff[3])) / m  # fmt: skip
    sigma = min(1.0, (mu_aff / mu) ** 3) if mu > 0.0 else 0.0
    steps = (np.zeros(s_r.size), np.zeros(s_r.size), np.zeros(s_b.size), np.zeros(s_b.size))
    rc_r = s_r * lam_r + aff[0] * aff[1] - sigma * mu
    rc_b = s_b * lam_b + aff[2] * aff[3] - sigma * mu
    _direction(f, it, res, work, rc_r, rc_b, steps)
    tau = min(0.9999, max(0.99, 1.0 - mu / mu0))
    alpha = min(_max_step(s_r, steps[0], tau), _max_step(s_b, steps[2], tau),
                _max_step(lam_r, steps[1], tau), _max_step(lam_b, steps[3], tau))  # fmt: skip
    if alpha < 1e-12:
        return False
    v += alpha * dv
    pi += alpha * dpi
    s_r += alpha * steps[0]
    lam_r += alpha * steps[1]
    s_b += alpha * steps[2]
    lam_b += alpha * steps[3]
    return True


@njit(cache=True, error_model="numpy")
def _converged(res, it, norms, eps_abs, eps_rel, eps_gap):
    """-1: not finite; 1: residuals and every complementarity product small; 0: go on."""
    rd, re, rp_r, rp_b = res
    v, pi, s_r, lam_r, s_b, lam_b = it
    r_d = np.max(np.abs(rd)) if rd.size else 0.0
    r_p = np.max(np.abs(re)) if re.size else 0.0
    r_p = max(r_p, np.max(np.abs(rp_r)) if rp_r.size else 0.0)
    r_p = max(r_p, np.max(np.abs(rp_b)) if rp_b.size else 0.0)
    c_max = max(np.max(s_r * lam_r) if s_r.size else 0.0, np.max(s_b * lam_b) if s_b.size else 0.0)
    if not (np.isfinite(r_d) and np.isfinite(r_p) and np.isfinite(c_max)):
        return -1
    small = r_d <= eps_abs + eps_rel * norms[0] and r_p <= eps_abs + eps_rel * norms[1]
    return 1 if small and c_max <= eps_abs * eps_abs + eps_gap * norms[0] * norms[1] else 0


@njit(cache=True, error_model="numpy")
def ipm_solve(f, data, eps_abs, eps_rel, eps_gap, max_iter, delta):
    """Mehrotra predictor-corrector on the node QP; returns the point and a status code.

    ``f`` is the structure tuple ``(parent, nxt, nv, off_v, off_H, off_P, off_E, off_C,
    off_r, off_b, H, E, C, bpos, bsgn)``, ``data`` the vectors ``(g, e, d, beta)``.
    Returns ``(status, iterations, v, pi, lam_r, lam_b)``; status 0 converged (residuals
    below ``eps_abs + eps_rel * size``, every complementarity product below
    ``eps_abs**2 + eps_gap * dual size * primal size``), 1 out of iterations, 2 numerical
    trouble.
    """
    off_v, off_H, off_P, nv, bpos = f[3], f[4], f[5], f[2], f[13]
    n_v, m_r, m_b = off_v[-1], f[8][-1], bpos.size
    it = (np.zeros(n_v), np.zeros(n_v), np.ones(m_r), np.ones(m_r), np.ones(m_b), np.ones(m_b))
    res = (np.zeros(n_v), np.zeros(n_v), np.zeros(m_r), np.zeros(m_b))
    kmax = max(1, np.max(nv * nv) if nv.size else 1)
    work = (np.zeros(off_H[-1]), np.zeros(off_P[-1]), np.zeros(kmax), np.zeros(n_v),
            np.zeros(n_v), np.zeros(n_v), np.zeros(n_v), np.zeros(n_v), np.zeros(n_v))  # fmt: skip
    mu0, bad = _initial_point(f, data, it, res, work, delta)
    if m_r + m_b == 0:
        return (NUMERICAL if bad else CONVERGED), 1, it[0], it[1], it[3], it[5]
    norms = np.zeros(2)
    status = MAX_ITER
    k = 0
    for k in range(1, max_iter + 1):  # noqa: B007 - the count is returned
        _residuals(f, data, it, res, norms)
        state = _converged(res, it, norms, eps_abs, eps_rel, eps_gap)
        if state != 0:
            status = CONVERGED if state == 1 else NUMERICAL
            break
        mu = (_dot(it[2], it[3]) + _dot(it[4], it[5])) / (m_r + m_b)
        if not _predictor_corrector(f, it, res, work, mu, mu0, delta):
            status = NUMERICAL
            break
    return status, k, it[0], it[1], it[3], it[5]
