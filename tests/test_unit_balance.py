"""The certificate frame's balance (``unit_balance``) against a dense formulation of its math.

``unit_balance`` works on the log magnitudes of the nonzero entries through cached index
tables of the pattern.  The reference below writes the docstring's passes on dense
matrices of log magnitudes (NaN where an entry is zero): per pass, every column's
(min, max) over its constraint entries (half the Hessian's for a column without any),
widened to its unit group's, centred to the nearest power of two; then every row's.  Both
perform the same floating-point operations on every entry (integer exponents added in the
same order, minima, maxima and rounding exact), so they must agree to the bit — on tree QPs
and on patterns chosen to reach every branch (explicit zeros, empty rows and columns,
Hessian-only columns, a long line, no inequality rows, an LP).
"""

import numpy as np
import pytest
import scipy.sparse as sp
from conftest import random_problem

from msmpc.qp import assemble
from msmpc.qp.equilibration import unit_balance, unit_groups


def _centre(lo, hi):
    out = np.zeros(hi.shape)
    ok = np.isfinite(hi)
    out[ok] = np.round(-0.5 * (lo[ok] + hi[ok]))
    return out


def _ranges(log, axis):
    """(min, max) of each line of a dense log matrix (NaN: no entry); (inf, -inf) if empty."""
    empty = np.all(np.isnan(log), axis=axis)
    lo = np.where(empty, np.inf, np.min(np.where(np.isnan(log), np.inf, log), axis=axis))
    hi = np.where(empty, -np.inf, np.max(np.where(np.isnan(log), -np.inf, log), axis=axis))
    return lo, hi


def _dense_log(M):
    out = np.full(M.shape, np.nan)
    C = M.tocoo()
    nz = C.data != 0
    out[C.row[nz], C.col[nz]] = np.log2(np.abs(C.data[nz]))
    return out


def reference_balance(P, A, G, q, groups=(), passes=2):
    """The passes of ``unit_balance``'s docstring on dense log matrices."""
    n = P.shape[0]
    Pl, Kl = _dense_log(P), _dense_log(sp.vstack([A, G]).tocsc())
    label = np.arange(n) + n * (len(groups) + 1)
    for gid, idx in enumerate(groups):
        flat = np.asarray(idx).reshape(-1, np.asarray(idx).shape[-1])
        label[flat] = gid * n + np.arange(flat.shape[1])
    d_exp, k_exp = np.zeros(n), np.zeros(Kl.shape[0])
    for _ in range(passes):
        lo, hi = _ranges(Kl, axis=0)
        free = np.all(np.isnan(Kl), axis=0)
        p_lo, p_hi = _ranges(Pl, axis=0)
        lo[free], hi[free] = 0.5 * p_lo[free], 0.5 * p_hi[free]
        for g in np.unique(label):
            cols = label == g
            lo[cols], hi[cols] = lo[cols].min(), hi[cols].max()
        dd = _centre(lo, hi)
        Pl += dd[:, None] + dd[None, :]
        Kl += dd[None, :]
        dk = _centre(*_ranges(Kl, axis=1))
        Kl += dk[:, None]
        d_exp, k_exp = d_exp + dd, k_exp + dk
        if not (dd.any() or dk.any()):
            break
    d = np.exp2(d_exp)
    C = P.tocoo()
    hessian = np.ldexp(C.data, (d_exp[C.row] + d_exp[C.col]).astype(np.int64))
    size = np.abs(hessian).max(initial=0.0)
    size = size if size > 1e-300 else np.abs(d * q).max(initial=0.0)
    cost = (
        float(np.exp2(np.round(np.log2(np.clip(1 / size, 2.0**-40, 2.0**40)))))
        if size > 1e-300
        else 1.0
    )
    return d, np.exp2(k_exp[: A.shape[0]]), np.exp2(k_exp[A.shape[0] :]), cost


def assert_same(P, A, G, q, groups=(), passes=2):
    got = unit_balance(P, A, G, q, groups, passes=passes)
    d, e, f, cost = reference_balance(P, A, G, q, groups, passes)
    np.testing.assert_array_equal(got.d, d)
    np.testing.assert_array_equal(got.e, e)
    np.testing.assert_array_equal(got.f, f)
    assert got.cost == cost


@pytest.mark.parametrize("passes", [1, 2, 4])
@pytest.mark.parametrize("seed", range(4))
def test_tree_qps_balance_as_the_dense_formulation(seed, passes):
    kw = dict(robust_horizon=seed % 3, n_scenarios=1 + seed, horizon=4 + seed)
    prob, _ = random_problem(100 + seed, **kw)
    qp = assemble(prob)
    scale = np.exp2(np.random.default_rng(seed).integers(-30, 30, size=qp.P.shape[0]))
    for P, A, G in ((qp.P, qp.A, qp.G),  # as assembled, and in badly chosen column units
                    (qp.P.multiply(np.outer(scale, scale)).tocsc(), (qp.A @ sp.diags(scale)).tocsc(),
                     (qp.G @ sp.diags(scale)).tocsc())):  # fmt: skip
        assert_same(P, A, G, qp.q, unit_groups(qp), passes)


def _random_pattern(rng, n, m_eq, m_in, density):
    def mat(m):
        M = sp.random(m, n, density=density, random_state=rng, format="csc")
        M.data = rng.choice([-1.0, 1.0], M.nnz) * np.exp2(rng.uniform(-40, 40, M.nnz))
        if M.nnz:
            M.data[rng.random(M.nnz) < 0.1] = 0.0  # explicit zeros are no entries
        return M

    H = mat(n)
    return (H + H.T).tocsc(), mat(m_eq), mat(m_in)


@pytest.mark.parametrize("seed", range(12))
def test_every_branch_of_the_pattern_tables(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 40))
    P, A, G = _random_pattern(rng, n, int(rng.integers(1, 30)), int(rng.integers(0, 30)),
                              float(rng.uniform(0.02, 0.3)))  # fmt: skip
    if seed % 3 == 0:  # a long row: the tables fall back to reduceat
        A = sp.vstack([A, sp.csc_matrix(np.exp2(rng.uniform(-9, 9, (1, n))))]).tocsc()
    if seed % 4 == 1:  # an LP
        P = sp.csc_matrix((n, n))
    groups = [rng.permutation(n)[: 3 * (n // 6)].reshape(-1, 3)] if seed % 2 else []
    q = rng.normal(size=n)
    for passes in (1, 2, 5):
        assert_same(P, A, G, q, groups, passes)


def test_a_qp_without_inequality_rows_or_constraint_entries():
    P = sp.csc_matrix(np.diag([4.0, 2.0**-20, 1.0]))
    A = sp.csc_matrix(np.array([[1e6, 0.0, 0.0]]))
    G = sp.csc_matrix((0, 3))
    assert_same(P, A, G, np.ones(3), [], 3)
    b = unit_balance(P, A, G, np.ones(3), [], passes=3)
    assert b.f.shape == (0,)
    assert b.d[1] ** 2 * 2.0**-20 == 1.0  # a Hessian-only column: its entry centred on one


def test_the_pattern_tables_stay_within_their_budget(monkeypatch):
    """Index tables are kept within a byte budget (oldest first); a larger one is not kept."""
    from msmpc.qp import equilibration as eq

    rng = np.random.default_rng(7)
    mats = [_random_pattern(rng, n, 12, 4, 0.2) for n in (10, 11, 12, 13, 400)]
    sizes = [eq._build_balance_pattern(*m, []).nbytes() for m in mats]
    cache = eq._BoundedCache(max_items=100, max_bytes=sum(sizes[:3]))
    monkeypatch.setattr(eq, "_BALANCE_PATTERNS", cache)
    for P, A, G in mats:
        assert_same(P, A, G, np.ones(P.shape[0]))  # kept or not, the same balance
        assert cache._bytes <= cache.max_bytes
    # the 4th pushed the oldest out until it fit; the 5th alone is over the budget
    assert sizes[4] > cache.max_bytes and len(cache._items) == 2
    assert cache._bytes == sum(sizes[2:4])
