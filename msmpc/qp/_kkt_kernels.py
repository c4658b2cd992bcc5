r"""The certificate's KKT residuals compiled (numba): one pass over each matrix.

The same arithmetic as :func:`msmpc.qp.certificate.residuals_in`, step for step
(:func:`msmpc.qp.certificate.residuals_in` says when it runs this: a large QP whose
matrices are CSC, with numba installed).  The numpy path makes six sparse products
(:math:`Pz`, :math:`|P|s`, :math:`Az`, :math:`|A|s`, :math:`A^\top y`,
:math:`|A|^\top|y|`) and some forty temporaries of the QP's length; here each matrix is
read once — the products of a CSC column are a scatter (:math:`Az`, :math:`|A|s`) and a
gather (:math:`A^\top y`, :math:`|A|^\top|y|`) over the same entries, in scipy's order
of summation — and the rest is one loop per measure.  Sums of many terms (the duality
gap, :math:`z^\top P z`) are taken in order, so the residuals agree with the numpy path
to rounding (``tests/test_certificate_compiled.py``).

``mats`` is ``(Pd, Pi, Pp, Ad, Ai, Ap, Gd, Gi, Gp)``, the CSC arrays of :math:`P`,
:math:`A`, :math:`G`; ``units`` is ``(d, e, f, var_group, physical, row_group,
n_row_groups)`` of the frame (:class:`~msmpc.qp.certificate.CertificateFrame`), and
``bounds`` ``(lb, ub, lb_fin, ub_fin, h_fin, h_fin_mask)`` of the solve.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["kkt_residuals_compiled"]


@njit(cache=True, error_model="numpy")
def _worst_ratio(res, scale):
    """``max(res / scale)`` over the positive residuals: inf over a scale <= 0, NaN as numpy."""
    worst, nan = 0.0, False
    for i in range(res.size):
        if res[i] > 0.0:
            if scale[i] <= 0.0:
                return np.inf
            r = res[i] / scale[i]
            if r > worst:
                worst = r
            elif r != r:
                nan = True
    return np.nan if nan else worst


@njit(cache=True, error_model="numpy")
def _safe_ratio(res, scale):
    """One entry of ``certificate._safe_ratio`` (``res >= 0``): 0 for 0, inf over scale <= 0."""
    if scale > 0.0:
        return res / scale
    return np.inf if res > 0.0 else 0.0


@njit(cache=True, error_model="numpy")
def _group_top(values, label, physical):
    """Per-group largest value (values >= 0) and the largest over the physical groups."""
    n_groups = physical.size
    g = np.zeros(n_groups)
    for i in range(values.size):
        k = label[i]
        if values[i] > g[k]:
            g[k] = values[i]
    any_phys = False
    for k in range(n_groups):
        any_phys |= physical[k]
    top = 0.0
    for k in range(n_groups):
        if (physical[k] or not any_phys) and g[k] > top:
            top = g[k]
    return g, top


@njit(cache=True, error_model="numpy")
def _sizes(z, b, units, f_h, tightest, floor_frac, bound_range):
    """``certificate._primal_sizes``: each variable's group size, floored, in its units."""
    d, e, var_group, physical = units[0], units[1], units[3], units[4]
    zb = np.empty(z.size)
    for i in range(z.size):
        zb[i] = abs(z[i]) / d[i]
    g_size, top = _group_top(zb, var_group, physical)
    data = f_h
    for i in range(b.size):
        data = max(data, abs(e[i] * b[i]))
    size = max(top, data)
    reach = floor_frac * tightest if 0.0 < size and tightest <= bound_range * size else 0.0
    floor = max(floor_frac * size, reach)
    out = np.empty(z.size)
    for i in range(z.size):
        out[i] = max(g_size[var_group[i]], floor) * d[i]
    return out


@njit(cache=True, error_model="numpy")
def _scatter(data, rows, ptr, x, s, ax, as_):
    """``ax = M x``, ``as_ = |M| s`` of a CSC matrix (column by column, as scipy sums)."""
    ax[:] = 0.0
    as_[:] = 0.0
    for j in range(ptr.size - 1):
        xj, sj = x[j], s[j]
        for k in range(ptr[j], ptr[j + 1]):
            r, a = rows[k], data[k]
            ax[r] += a * xj
            as_[r] += abs(a) * sj


@njit(cache=True, error_model="numpy")
def _gather(data, rows, ptr, y, y_abs, out, out_abs):
    """``out = M' y``, ``out_abs = |M|' y_abs`` of a CSC matrix (each column's dot)."""
    for j in range(ptr.size - 1):
        g, ga = 0.0, 0.0
        for k in range(ptr[j], ptr[j + 1]):
            r, a = rows[k], data[k]
            g += a * y[r]
            ga += abs(a) * y_abs[r]
        out[j] = g
        out_abs[j] = ga


@njit(cache=True, error_model="numpy")
def _scatter_gather(data, rows, ptr, x, s, y, y_abs, ax, as_, out, out_abs):
    """:func:`_scatter` and :func:`_gather` of one CSC matrix in one pass over its entries.

    The same sums in the same order as the two passes (each column's scatter, each
    column's dot), so the same numbers to the bit; the matrix is read once.
    """
    ax[:] = 0.0
    as_[:] = 0.0
    for j in range(ptr.size - 1):
        xj, sj = x[j], s[j]
        g, ga = 0.0, 0.0
        for k in range(ptr[j], ptr[j + 1]):
            r, a = rows[k], data[k]
            ax[r] += a * xj
            as_[r] += abs(a) * sj
            g += a * y[r]
            ga += abs(a) * y_abs[r]
        out[j] = g
        out_abs[j] = ga


@njit(cache=True, error_model="numpy")
def _primal(b, z, sizes, bounds, Av, As, Gv, Gs):
    """``certificate._primal``; leaves the row values in ``Av``, ``Gv``, the sizes in ``Gs``."""
    lb, ub, h_fin, h_fin_mask = bounds[0], bounds[1], bounds[4], bounds[5]
    n_eq, m = b.size, h_fin.size
    res, scale = np.empty(n_eq + m), np.empty(n_eq + m)
    for i in range(n_eq):
        Av[i] -= b[i]
        res[i], scale[i] = abs(Av[i]), As[i] + abs(b[i])
    for i in range(m):
        Gv[i] -= h_fin[i]
        Gs[i] += abs(h_fin[i])
        res[n_eq + i] = max(Gv[i], 0.0) if h_fin_mask[i] else 0.0
        scale[n_eq + i] = Gs[i]
    bres = np.empty(z.size)
    for i in range(z.size):
        bres[i] = max(max(lb[i] - z[i], 0.0), max(z[i] - ub[i], 0.0))
    return max(_worst_ratio(res, scale), _worst_ratio(bres, sizes))


@njit(cache=True, error_model="numpy")
def _dual(q, mu, units, cost, floor_frac, bounds, terms, has_rows):
    """``certificate._dual``: stationarity relative to its group's terms; the dual scale."""
    d, var_group, physical = units[0], units[3], units[4]
    lb_fin, ub_fin = bounds[2], bounds[3]
    Pz, Ps, aty, aty_abs, gtl, gtl_abs, gt_neg = terms
    n = q.size
    res, size = np.empty(n), np.empty(n)
    for i in range(n):
        grad = Pz[i] + q[i] + mu[i] + aty[i]
        sz = Ps[i] + abs(q[i]) + abs(mu[i]) + aty_abs[i]
        if has_rows:
            grad += gtl[i]
            sz += gtl_abs[i]
        cd = cost * d[i]
        size[i] = cd * sz
        wrong = (0.0 if ub_fin[i] else max(mu[i], 0.0)) + (0.0 if lb_fin[i] else max(-mu[i], 0.0))
        if has_rows:
            wrong = wrong + gt_neg[i]
        res[i] = cd * (abs(grad) + wrong)
    g_scale, top = _group_top(size, var_group, physical)
    scale = np.empty(n)
    for i in range(n):
        scale[i] = max(g_scale[var_group[i]], floor_frac * top)
    return _worst_ratio(res, scale), scale, top


@njit(cache=True, error_model="numpy")
def _bound_terms(bound, finite, z, mu, sign, sizes, scale, cost, d):
    """One side's (upper: ``sign`` 1, lower: -1) largest min(slack, multiplier), its gap.

    As numpy's ``max(worst, array.max())``: a NaN among the side's values drops the side.
    """
    worst, gap, nan = 0.0, 0.0, False
    for i in range(z.size):
        m = max(sign * mu[i], 0.0)
        if finite[i] and m > 0.0:
            dist = abs(bound[i] - z[i])
            val = min(_safe_ratio(dist, sizes[i]), cost * d[i] * m / scale[i])
            if val > worst:
                worst = val
            elif val != val:
                nan = True
            gap += m * dist
    return (0.0 if nan else worst), gap


@njit(cache=True, error_model="numpy")
def _row_terms(lam, units, cost, floor_frac, h_fin_mask, Gv, Gs, top):
    """Return the rows' largest min(relative slack, relative multiplier) and their gap."""
    f, row_group, n_row_groups = units[2], units[5], units[6]
    lam_b = np.empty(lam.size)
    fam = np.zeros(n_row_groups)
    for i in range(lam.size):
        lam_b[i] = cost * abs(lam[i]) / f[i]
        if lam_b[i] > fam[row_group[i]]:
            fam[row_group[i]] = lam_b[i]
    worst, gap, nan = 0.0, 0.0, False
    for i in range(lam.size):
        if h_fin_mask[i] and lam[i] != 0.0:
            sc = max(fam[row_group[i]], floor_frac * top)
            val = min(_safe_ratio(abs(Gv[i]), Gs[i]), lam_b[i] / sc)
            if val > worst:
                worst = val
            elif val != val:
                nan = True
            gap += abs(lam[i] * Gv[i])
    return (0.0 if nan else worst), gap


@njit(cache=True, error_model="numpy")
def _complementarity(z, q, lam, mu, units, cost, floor_frac, bounds, sizes, scale, top,
                     Gv, Gs, zPz):  # fmt: skip
    """``certificate._complementarity``: min(relative slack, relative multiplier), the gap."""
    d = units[0]
    lb, ub, lb_fin, ub_fin, h_fin_mask = bounds[0], bounds[1], bounds[2], bounds[3], bounds[5]
    w_u, gap_u = _bound_terms(ub, ub_fin, z, mu, 1.0, sizes, scale, cost, d)
    w_l, gap_l = _bound_terms(lb, lb_fin, z, mu, -1.0, sizes, scale, cost, d)
    worst = max(w_u, w_l)
    gap = 0.0
    if lam.size:
        w_r, gap = _row_terms(lam, units, cost, floor_frac, h_fin_mask, Gv, Gs, top)
        worst = max(worst, w_r)
    gap += gap_u
    gap += gap_l
    qz = 0.0
    for i in range(z.size):
        qz += q[i] * z[i]
    terms = max(abs(zPz), abs(qz))
    ratio = 0.0 if gap == 0.0 else (gap / terms if terms > 0.0 else np.inf)
    return max(worst, ratio)


@njit(cache=True, error_model="numpy")
def kkt_residuals_compiled(mats, q, b, z, y, lam, mu, units, bounds, scalars, zero_cost):
    """Relative primal, dual and complementarity residuals (``certificate.residuals_in``).

    ``scalars`` is ``(cost, f_h, tightest, FLOOR, BOUND_RANGE)``; ``zero_cost`` the
    frame's no-Hessian flag and no linear cost (a feasibility problem: dual and
    complementarity 0).  The other arguments as the module docstring says.
    """
    Pd, Pi, Pp, Ad, Ai, Ap, Gd, Gi, Gp = mats
    cost, f_h, tightest, floor_frac, bound_range = scalars
    for v in (z, y, lam, mu):
        for i in range(v.size):
            if not np.isfinite(v[i]):
                return np.inf, np.inf, np.inf
    n, n_eq, m = z.size, b.size, lam.size
    sizes = _sizes(z, b, units, f_h, tightest, floor_frac, bound_range)
    Av, As = np.empty(n_eq), np.empty(n_eq)
    aty, aty_abs = np.empty(n), np.empty(n)
    if zero_cost:
        _scatter(Ad, Ai, Ap, z, sizes, Av, As)
    else:  # A z, |A| s and A' y, |A|' |y| in one pass over A
        _scatter_gather(Ad, Ai, Ap, z, sizes, y, np.abs(y), Av, As, aty, aty_abs)
    Gv, Gs = np.empty(m), np.empty(m)
    if m:
        _scatter(Gd, Gi, Gp, z, sizes, Gv, Gs)
    primal = _primal(b, z, sizes, bounds, Av, As, Gv, Gs)
    if zero_cost:
        return primal, 0.0, 0.0
    Pz, Ps = np.empty(n), np.empty(n)
    _scatter(Pd, Pi, Pp, z, sizes, Pz, Ps)
    gtl, gtl_abs, gt_neg = np.empty(n), np.empty(n), np.empty(n)
    if m:
        _gather(Gd, Gi, Gp, lam, np.abs(lam), gtl, gtl_abs)
        _gather(Gd, Gi, Gp, lam, np.maximum(-lam, 0.0), gtl, gt_neg)
    terms = (Pz, Ps, aty, aty_abs, gtl, gtl_abs, gt_neg)
    dual, scale, top = _dual(q, mu, units, cost, floor_frac, bounds, terms, m > 0)
    zPz = 0.0
    for i in range(n):
        zPz += z[i] * Pz[i]
    comp = _complementarity(z, q, lam, mu, units, cost, floor_frac, bounds, sizes, scale, top,
                            Gv, Gs, zPz)  # fmt: skip
    return primal, dual, comp
