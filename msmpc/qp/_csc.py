"""What the QP modules share about compressed sparse columns: each stored entry's place.

Public names of a private module, so the equilibration, the condensed and the reduced forms
read a CSC matrix's entries the same way without importing each other.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["csc_entries"]


def csc_entries(M: sp.csc_matrix, nonzero: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Return the rows and columns of ``M``'s stored entries, in its storage order.

    With ``nonzero`` only the entries whose value is not zero (explicit zeros dropped).
    """
    cols = np.repeat(np.arange(M.shape[1]), np.diff(M.indptr))
    if not nonzero:
        return M.indices, cols
    nz = M.data != 0
    return M.indices[nz], cols[nz]
