"""The polish's active-set KKT matrix (msmpc.qp._kkt_system) against the sparse products.

``active_set_kkt`` builds the matrix from its entries; the reference here is the
construction it replaces, written with scipy's sparse products and ``bmat``.  Both must
give the same CSC arrays bit for bit (so the LU, the refinement and every polished answer
are unchanged): on the fuzz run's random trees in five unit systems with random active sets
(empty, some rows, bounds on both sides), and on a QP with explicitly stored zeros.
"""

import numpy as np
import pytest
from fuzz_trees import draw_case
from kkt_reference import sparse_products as _reference
from rescale import rescaled_instance
from test_vocabulary import random_instance

from msmpc.qp import certificate
from msmpc.qp._kkt_system import active_set_kkt
from msmpc.qp.assembly import assemble
from msmpc.qp.stepping import step_data, step_qp
from msmpc.solvers.certified import POLISH_REGULARISATION, polish, solve_qp

UNITS = [(1.0, 1.0, 1.0), (1e8, 1.0, 1.0), (1.0, 1e-8, 1.0), (1.0, 1.0, 1e-8),
         (1e6, 1e8, 1e-8)]  # fmt: skip


def _same(a, b):
    a, b = a.tocsc(), b.tocsc()
    assert a.shape == b.shape
    assert np.array_equal(a.indptr, b.indptr) and np.array_equal(a.indices, b.indices)
    assert np.array_equal(a.data.view(np.int64), b.data.view(np.int64))  # bit for bit


def _check(qp, rows, up_b, lo_b):
    bal = certificate.qp_frame(qp).balance
    bnd = np.concatenate([up_b, lo_b]).astype(np.int64)
    row_f = np.concatenate([bal.e, bal.f[rows], 1.0 / bal.d[bnd]])
    K, K_reg, delta = active_set_kkt(qp, bal, rows, bnd, row_f, POLISH_REGULARISATION)
    K0, K0_reg, delta0 = _reference(qp, bal, rows, bnd, row_f, POLISH_REGULARISATION)
    _same(K, K0)
    _same(K_reg, K0_reg)
    assert delta == delta0


def _instances(n_cases, seed):
    rng = np.random.default_rng(seed)
    for _ in range(n_cases):
        kw = draw_case(rng)
        s = kw.pop("seed")
        for units in UNITS:
            problem, _, data = random_instance(s, **kw)
            problem, data = rescaled_instance(problem, data, *units)
            qp = step_qp(assemble(problem), step_data(
                problem, data["x0"], u_prev=data["u_prev"], x_ref=data["x_ref"],
                u_ref=data["u_ref"]))  # fmt: skip
            yield qp


@pytest.mark.parametrize("seed", [3, 17])
def test_the_kkt_matrix_is_the_sparse_products_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    n_checked = 0
    for qp in _instances(4, seed):
        sol = solve_qp(qp, qp.b, solver="piqp")
        rows, up_b, lo_b = certificate.active_sets(qp, qp.b, sol)
        _check(qp, rows, up_b, lo_b)  # the answer's own active set
        n = qp.n_variables
        fin_up, fin_lo = np.flatnonzero(np.isfinite(qp.ub)), np.flatnonzero(np.isfinite(qp.lb))
        pick = rng.random(qp.n_inequalities) < 0.3
        _check(qp, np.flatnonzero(pick), rng.permutation(fin_up)[: fin_up.size // 3],
               rng.permutation(fin_lo)[: fin_lo.size // 4])  # fmt: skip
        empty = np.zeros(0, dtype=np.int64)
        _check(qp, empty, empty, empty)
        assert n > 0
        n_checked += 1
    assert n_checked == 4 * len(UNITS)


def test_stored_zeros_are_dropped_as_the_products_drop_them():
    qp = next(_instances(1, 5))
    P, A = qp.P.tocsc().copy(), qp.A.tocsc().copy()
    P.data[::7] = 0.0  # stored zeros: the products drop them, the builder must too
    A.data[::5] = 0.0
    from dataclasses import replace

    zeroed = replace(qp, P=P, A=A)
    rows = np.arange(min(3, qp.n_inequalities))
    ub = np.flatnonzero(np.isfinite(qp.ub))[:4]
    _check(zeroed, rows, ub, np.zeros(0, dtype=np.int64))


def test_polished_answers_are_those_of_the_sparse_products(monkeypatch):
    import msmpc.solvers.certified as certified

    answers = []
    for qp in _instances(2, 11):
        sol = solve_qp(qp, qp.b, solver="piqp")
        answers.append((qp, sol, polish(qp, qp.b, sol, correct=True)))
    monkeypatch.setattr(certified, "active_set_kkt", _reference)
    for qp, sol, new in answers:
        old = polish(qp, qp.b, sol, correct=True)
        assert old.status == new.status and old.iterations == new.iterations
        for a, b in ((old.z, new.z), (old.y, new.y), (old.lam, new.lam), (old.mu, new.mu)):
            assert np.array_equal(a, b)
