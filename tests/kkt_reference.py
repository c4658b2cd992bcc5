"""The polish's active-set KKT system as it was built before ``msmpc.qp._kkt_system``.

The reference of ``tests/test_kkt_system.py`` and ``benchmarks/polish.py``: sparse products,
``bmat`` and ``K + diags``.
"""

import numpy as np
import scipy.sparse as sp


def sparse_products(qp, bal, rows, bnd, row_f, regularisation):
    """Build the polish's KKT system by sparse products and ``bmat``: ``(K, K_reg, delta)``."""
    n = qp.n_variables
    eye = sp.csr_matrix((np.ones(bnd.size), (np.arange(bnd.size), bnd)), shape=(bnd.size, n))
    D, R = sp.diags(bal.d), sp.diags(row_f)
    C = (R @ sp.vstack([qp.A, qp.G[rows], eye]) @ D).tocsc()
    K = sp.bmat([[bal.cost * (D @ qp.P @ D), C.T], [C, None]], format="csc")
    delta = regularisation * float(np.abs(K.data).max(initial=1.0))
    m = C.shape[0]
    reg = sp.diags(np.concatenate([np.full(n, delta), np.full(m, -delta)]), format="csc")
    return K, K + reg, delta
