"""What the QP modules share about compressed sparse columns: entries' places, mirrored halves.

Public names of a private module, so the equilibration, the condensed and the reduced forms
read a CSC matrix's entries the same way without importing each other.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["csc_entries", "symmetric_from_upper", "upper_entries"]


def csc_entries(M: sp.csc_matrix, nonzero: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Return the rows and columns of ``M``'s stored entries, in its storage order.

    With ``nonzero`` only the entries whose value is not zero (explicit zeros dropped).
    """
    cols = np.repeat(np.arange(M.shape[1]), np.diff(M.indptr))
    if not nonzero:
        return M.indices, cols
    nz = M.data != 0
    return M.indices[nz], cols[nz]


def upper_entries(M: sp.csc_matrix) -> int:
    """Return how many stored entries of ``M`` lie on or above the diagonal.

    ``scipy.sparse.triu(M).nnz`` without building the triangle (another format is converted).
    """
    rows, cols = csc_entries(sp.csc_matrix(M) if M.format != "csc" else M)
    return int(np.count_nonzero(rows <= cols))


def symmetric_from_upper(U: sp.csc_matrix) -> sp.csc_matrix:
    r"""Return the symmetric matrix :math:`U + \operatorname{triu}(U, 1)^\top` of an upper triangle.

    ``U`` holds entries on and above the diagonal only, with sorted row indices (canonical
    CSC).  Column ``j`` of the result is ``U``'s column ``j`` followed by row ``j`` of
    ``U`` right of the diagonal, so a stable sort on the column alone gives sorted rows:
    the same matrix as ``(U + sp.triu(U, k=1).T).tocsc()`` (values, indices, pointers),
    without scipy's transposes, COO conversions and sparse addition.
    """
    rows, cols = csc_entries(U)
    strict = rows < cols
    major = np.concatenate([cols, rows[strict]])
    minor = np.concatenate([rows, cols[strict]])
    data = np.concatenate([U.data, U.data[strict]])
    order = np.argsort(major, kind="stable")
    n = U.shape[1]
    indptr = np.zeros(n + 1, dtype=U.indptr.dtype)
    np.cumsum(np.bincount(major, minlength=n), out=indptr[1:])
    return sp.csc_matrix((data[order], minor[order].astype(U.indices.dtype), indptr),
                         shape=U.shape)  # fmt: skip
