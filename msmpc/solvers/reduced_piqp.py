"""PIQP on the reduced QP (the unobserved states eliminated): set up once, then updated."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ..errors import ValidationError
from ..qp.assembly import TreeQP
from ..qp.reduced import ReducedQP, ReducedSolution
from .piqp_backend import PIQP_STATUS, new_piqp_solver

__all__ = ["ReducedWorkspace"]


class ReducedWorkspace:
    """PIQP set up once on a :class:`ReducedQP`, then only updated (vectors that changed).

    Parameters
    ----------
    reduced : ReducedQP
    settings : dict
        PIQP settings (validated by the caller, as for :class:`~msmpc.solvers.PIQPWorkspace`).
    """

    def __init__(self, reduced: ReducedQP, settings: dict[str, Any]) -> None:
        if not isinstance(reduced, ReducedQP):
            raise ValidationError(
                f"reduced must be a ReducedQP (msmpc.qp.reduce_qp), got {type(reduced).__name__}"
            )
        if not isinstance(settings, dict):
            raise ValidationError(f"settings must be a dict of PIQP settings, got {settings!r}")
        self.reduced = reduced
        self._settings = {"verbose": False, **settings}
        self._solver: Any = None
        self._data: dict[str, Any] = {}
        self.n_setups = 0
        self.n_updates = 0

    def solve(self, qp: TreeQP, b: np.ndarray) -> ReducedSolution:
        """Solve the reduced QP of ``qp`` with right-hand side ``b`` (certify it next).

        A status other than ``"optimal"`` is PIQP's on the reduced QP; verdicts belong to
        the tree QP (the controller asks it).
        """
        t0 = time.perf_counter()
        red = self.reduced
        vec = red.vectors(qp, b)
        if self._solver is None:
            self._setup(vec)
        else:
            old: dict[str, Any] = self._data
            changed = {k: v for k, v in vec.items() if v is not None and v is not old[k]
                       and not np.array_equal(v, old[k])}  # fmt: skip
            if "h_u" in changed:
                changed["h_l"] = vec["h_l"]  # type: ignore[assignment]  # both rows given
            if changed:
                self._solver.update(**changed)
                self.n_updates += 1
        self._data = vec
        t1 = time.perf_counter()
        status = self._solver.solve()
        t2 = time.perf_counter()
        res = self._solver.result
        raw = status.name
        red = self.reduced
        lam_g = np.asarray(res.z_u) - np.asarray(res.z_l) if red.n_g else np.zeros(0)
        return ReducedSolution(
            np.array(res.x), lam_g, np.asarray(res.z_bu) - np.asarray(res.z_bl), red, qp, b,
            vec["b"], vec["x_l"], vec["x_u"], vec["h_u"], vec["c"], np.array(res.y),
            PIQP_STATUS.get(raw, "failed"), raw,
            t2 - t1, t1 - t0, int(res.info.iter),
        )  # fmt: skip

    def _setup(self, vec: dict[str, Any]) -> None:
        red = self.reduced
        solver = new_piqp_solver(self._settings)
        m = red.n_g
        solver.setup(
            P=red.P, c=vec["c"], A=red.A, b=vec["b"], G=red.G if m else None,
            h_l=vec["h_l"], h_u=vec["h_u"], x_l=vec["x_l"], x_u=vec["x_u"],
        )  # fmt: skip
        self._solver = solver
        self.n_setups += 1
