r"""The KKT matrix of a tree QP on an active set, in balanced units, built from its entries.

With :math:`D`, the row factors :math:`R` and the cost factor :math:`c` of a balance
(:class:`~msmpc.qp.equilibration.Balance`), the active rows :math:`G_a` and the active
bounds :math:`I_a` (one unit row per bound),

.. math::
    K = \begin{bmatrix} c\,DPD & C^\top \\ C & 0 \end{bmatrix}, \qquad
    C = R \begin{bmatrix} A \\ G_a \\ I_a \end{bmatrix} D,

and :math:`K + \operatorname{diag}(\delta I, -\delta I)`, its quasi-definite regularisation.
The entries are computed one product at a time, in the order of the sparse products
``c * (D @ P @ D)`` and ``R @ vstack([A, G_a, I_a]) @ D`` (so bit for bit the same values),
and, like those products, an entry whose product is an exact zero is not stored: the two
matrices are those :func:`scipy.sparse.bmat` and ``K + diags(...)`` give, array for array
(``tests/test_kkt_system.py``), without the sparse constructors' fixed costs (about 1.3 of
1.4 ms on a 444-row system).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .equilibration import Balance

__all__ = ["active_set_kkt"]


def _entries(mat: sp.spmatrix) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows, columns and values of a matrix's stored entries (CSC order)."""
    csc = mat if mat.format == "csc" else mat.tocsc()
    cols = np.repeat(np.arange(csc.shape[1]), np.diff(csc.indptr))
    return csc.indices.astype(np.int64), cols, csc.data


def _constraint_entries(qp, rows, bounds, row_factors, d):
    """Entries of :math:`C = R [A; G_a; I_a] D` (exact zeros dropped)."""
    parts = [_entries(qp.A)]
    n_eq = qp.A.shape[0]
    if rows.size:
        g_r, g_c, g_v = _entries(qp.G[rows])
        parts.append((g_r + n_eq, g_c, g_v))
    first = n_eq + rows.size
    parts.append((np.arange(bounds.size, dtype=np.int64) + first, bounds.astype(np.int64),
                  np.ones(bounds.size)))  # fmt: skip
    r, c, v = (np.concatenate(p) for p in zip(*parts, strict=True))
    v = (row_factors[r] * v) * d[c]
    keep = v != 0
    return r[keep], c[keep], v[keep]


def active_set_kkt(qp, balance: Balance, rows: np.ndarray, bounds: np.ndarray,
                   row_factors: np.ndarray, regularisation: float) -> tuple:  # fmt: skip
    r"""Return :math:`K`, its regularisation :math:`K_\delta` (both CSC) and :math:`\delta`.

    Parameters
    ----------
    qp : TreeQP
        The QP (``P`` its full symmetric Hessian).
    balance : Balance
        Its balanced units (``d``, ``cost``).
    rows, bounds : ndarray of int
        The active inequality rows and the variables of the active bounds (upper, then lower).
    row_factors : ndarray
        :math:`R`: the factors of the equality rows, the active rows and the bound rows.
    regularisation : float
        :math:`\delta` relative to the largest entry of :math:`|K|` (at least 1).

    Returns
    -------
    K, K_reg : scipy.sparse.csc_matrix
        The system and its regularisation :math:`K + \operatorname{diag}(\delta I_n,
        -\delta I_m)` (an entry that sums to zero there is dropped, as ``K + diags`` does).
    delta : float
    """
    n, d = qp.n_variables, balance.d
    p_r, p_c, p_v = _entries(qp.P)
    p_v = (d[p_r] * p_v) * d[p_c]
    keep = p_v != 0
    p_r, p_c, p_v = p_r[keep], p_c[keep], balance.cost * p_v[keep]
    c_r, c_c, c_v = _constraint_entries(qp, rows, bounds, row_factors, d)
    size = n + qp.A.shape[0] + rows.size + bounds.size
    r = np.concatenate([p_r, c_c, c_r + n])
    c = np.concatenate([p_c, c_r + n, c_c])
    v = np.concatenate([p_v, c_v, c_v])
    K = sp.csc_matrix((v, (r, c)), shape=(size, size))
    delta = regularisation * float(np.abs(K.data).max(initial=1.0))
    return K, _regularised(K, n, delta), delta


def _regularised(K: sp.csc_matrix, n: int, delta: float) -> sp.csc_matrix:
    r"""``K + diag(delta I_n, -delta I_m)`` from the entries: a stored diagonal gets the sum."""
    size = K.shape[0]
    reg = np.where(np.arange(size) < n, delta, -delta)
    rows, cols = K.indices, np.repeat(np.arange(size), np.diff(K.indptr))
    on_diag = rows == cols
    data = K.data.copy()
    data[on_diag] = data[on_diag] + reg[cols[on_diag]]
    missing = np.ones(size, dtype=bool)
    missing[cols[on_diag]] = False
    new = np.flatnonzero(missing)
    r = np.concatenate([rows, new])
    c = np.concatenate([cols, new])
    v = np.concatenate([data, 0.0 + reg[new]])
    keep = v != 0
    return sp.csc_matrix((v[keep], (r[keep], c[keep])), shape=K.shape)
