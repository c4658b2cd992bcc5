r"""A controller step of the condensed path on fixed buffers: data, DAQP, certificate.

A small receding controller spends most of its step outside the solver (a 20-variable
condensed QP takes DAQP 2–3 µs).  :class:`AffineKernel` is the step of one horizon length
reduced to what must happen, on buffers allocated once:

1. the condensed vectors ``[f; lower; upper] = offset + gain p`` (one product, the exact
   affine map of :func:`~msmpc.solvers.affine_data`; ``p`` is ``x`` or ``(x, u_prev)``,
   passed with a trailing 1 that multiplies the offset);
2. the warm start of ``warm_start="shift"``: the last solve's working set shifted by one
   stage (:func:`~msmpc.qp.condensed.shift_map`), or DAQP's own kept as it is after a short
   solve of the same QP (:data:`~msmpc.solvers.daqp_backend.KEEP_ITERATIONS`);
3. ``daqp.Model.update`` + ``solve`` (DAQP keeps pointers to the buffers; nothing is copied;
   bounds that no parameter moves are passed once, and again after another solve of the
   model);
4. the certificate in absolute terms: every simple bound and row of the condensed QP —
   every hard bound and row of the sparse QP — holds within ``tol``:
   :math:`\max(Dw - \text{upper},\ \text{lower} - Dw) \le \text{tol}` with
   :math:`D = [I; C]`.

Anything else — a DAQP flag other than optimal, a violation above ``tol``, a NaN — returns
``None`` and the controller takes its general path for the step, which solves the same QP
again from the same warm start (a working set this run moved is passed explicitly) and
applies the usual verdicts (a cold retry, the relative
judgement, PIQP's verdict, ``on_infeasible``).  So the kernel changes the time of a step,
never its answer: the applied input, the records and :attr:`~msmpc.control.MPC.last_plan` are
those of the general path (tested side by side).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ..errors import ValidationError
from ..qp.condensed import shift_map
from .daqp_backend import ACTIVE, LOWER, AffineData, DAQPWorkspace

__all__ = ["AffineKernel"]


#: Slack (absolute) below which a row may be active: a last solve with every row further
#: inside its bounds had an empty working set.
CLEAR = 1e-7

#: Largest ``2 m n_w`` for which the certificate is one product with ``[D^T, -D^T]``
#: (fewer NumPy calls); larger kernels multiply by ``C`` alone (fewer operations).
DENSE_CHECK_ENTRIES = 16384


class AffineKernel:
    """One horizon length's condensed step on preallocated buffers (module docstring).

    Parameters
    ----------
    workspace : DAQPWorkspace
        The workspace whose DAQP model of ``data.qp`` is already set up (the general path's
        first solve of this horizon length sets it up).
    data : AffineData
        The exact affine map from the step's parameters to the condensed vectors.
    u_min, u_max : ndarray, shape (nu,)
        Stage-0 input bounds: the applied input is clipped onto them (the certificate
        admits ``tol`` of rounding; the plant never gets more).
    moving_bounds : bool
        The parameters include bounds (a data kernel): the bounds of every step are checked
        for an empty row (then ``None``: the general path names it), and the applied input
        is clipped onto the step's own stage-0 bounds.
    """

    def __init__(
        self,
        workspace: DAQPWorkspace,
        data: AffineData,
        u_min: np.ndarray,
        u_max: np.ndarray,
        *,
        moving_bounds: bool = False,
    ) -> None:
        if not isinstance(workspace, DAQPWorkspace) or not isinstance(data, AffineData):
            raise ValidationError(
                "AffineKernel needs a DAQPWorkspace and an AffineData (msmpc.solvers.daqp_backend."
                f"affine_data), got {type(workspace).__name__} and {type(data).__name__}"
            )
        entry = workspace.entry(data.qp)
        if entry.model is None:
            raise ValidationError(
                "AffineKernel needs the workspace's DAQP model of data.qp set up: solve that QP "
                "once with the workspace first (MPC builds its kernels after such a solve)"
            )
        cq = entry.condensed
        nw = data.n_variables
        m = (data.offset.size - nw) // 2  # simple bounds of w, then the rows of C
        self.workspace, self.entry, self.condensed, self.data = workspace, entry, cq, data
        self.n_bounds = m
        # one product gives [f; lower; upper; -lower]: DAQP's data and the certificate's
        lower_rows = slice(nw, nw + m)
        gain = np.vstack([data.gain, -data.gain[lower_rows]])
        offset = np.concatenate([data.offset, -data.offset[lower_rows]])
        # transposed, with the offset as a last row: out = [p, 1] @ map (a row-vector
        # product is the faster BLAS call for these shapes)
        self.map = np.ascontiguousarray(np.vstack([gain.T, offset]))
        self.n_parameters = data.gain.shape[1]
        #: ``[0, ..., 0, 1]``: a parameter vector's template (read-only; copy it, fill it)
        self.parameter_template = np.zeros(self.n_parameters + 1)
        self.parameter_template[-1] = 1.0
        self.parameter_template.setflags(write=False)
        self.out = np.empty(offset.size)
        self.f, self.lower, self.upper = (
            self.out[:nw],
            self.out[nw : nw + m],
            self.out[nw + m : nw + 2 * m],
        )
        # the certificate: D w = [w; C w] within [lower, upper].  Small: one product with
        # [D^T, -D^T] against [upper; -lower] (fewest calls); large: C alone (fewest flops)
        self._dense = 2 * m * nw <= DENSE_CHECK_ENTRIES
        if self._dense:
            D = cq.D
            self._check = np.ascontiguousarray(np.hstack([D.T, -D.T]))
            self._limits = self.out[nw + m :]  # [upper; -lower]
        else:
            self._check = np.ascontiguousarray(cq.C)
        self._values = np.empty(m)  # [w; C w]
        self._excess = np.empty((2, m))
        self._flat = self._excess.reshape(-1)  # a view: the excess, rows after rows
        self._sense = np.zeros(m, dtype=np.int32)
        self._flag_mask = np.full(m, ACTIVE | LOWER, dtype=np.int32)  # an array: no scalar cast
        self._sources: dict[int, tuple[Any, np.ndarray]] = {}
        self._clear_lam: np.ndarray | None = None  # lam of a last run with no active row
        self._signs: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # signs, all but the last
        self.first_input = cq.first_input
        slack = data.qp.index.slack
        self.slack_w = cq.group[slack] if slack.size else None
        self.u_min, self.u_max = np.array(u_min, dtype=float), np.array(u_max, dtype=float)
        self._input_box = list(zip(self.u_min.tolist(), self.u_max.tolist(), strict=True))
        self.moving_bounds = moving_bounds
        # bounds that no parameter moves go to DAQP once: it keeps reading these buffers,
        # which every run rewrites with the same values (the affine map's offset)
        self.fixed_bounds = not moving_bounds and not data.gain[nw:].any()

    def input_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Stage-0 input bounds of the last run (the step's own when the bounds move)."""
        if not self.moving_bounds:
            return self.u_min, self.u_max
        return self.lower[self.first_input], self.upper[self.first_input]

    def clip_input(self, u: np.ndarray) -> np.ndarray:
        """Clip a certified first input onto the stage-0 input bounds (in place), return it.

        The certificate admits ``tol`` of rounding; the plant never gets more.  With fixed
        bounds the clip is a few Python comparisons, entry by entry (the values of
        ``np.minimum(np.maximum(u, u_min), u_max)``, tested), instead of two NumPy calls.
        """
        if self.moving_bounds:
            u_min, u_max = self.input_bounds()
            np.maximum(u, u_min, out=u)
            np.minimum(u, u_max, out=u)
            return u
        for i, (lo, hi) in enumerate(self._input_box):
            v = u.item(i)
            if not lo <= v <= hi:
                u[i] = min(max(v, lo), hi)
        return u

    def bounds_at(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fresh ``(lower, upper)`` of the condensed QP for ``p = [x, (u_prev,) 1]``."""
        out = p.dot(self.map)
        nw, m = self.f.size, self.n_bounds
        return out[nw : nw + m], out[nw + m : nw + 2 * m]

    def run(self, p: np.ndarray, tol: float) -> tuple[Any, ...] | None:
        """Solve for ``p = [x, (u_prev,) 1]``; return the certified answer or ``None``.

        The answer is ``(w, lam, flag, iterations, setup s, solve s, inside)``; ``inside``:
        every bound holds without rounding (nothing to clip).

        ``None``: not certified here (see the module docstring); the workspace's warm start
        is left as it was and the model's working set marked as moved, so the general path
        starts this solve where it began.
        """
        t0 = time.perf_counter()
        np.dot(p, self.map, out=self.out)
        if self.moving_bounds and (self.lower > self.upper).any():
            return None  # an empty row: the general path raises or softens, naming it
        ws, model = self.workspace, self.entry.model
        self._update(model, self._start(ws))
        t1 = time.perf_counter()
        w, _, flag, info = model.solve()
        t2 = time.perf_counter()
        worst = self._excess_of(w) if flag >= 1 else np.nan
        if not worst <= tol:  # NaN fails too
            ws.model_moved = True  # the general path starts this solve again as it began
            return None
        lam = info["lam"]
        ws.record(self.condensed, lam, info["iterations"])
        ws.n_updates += 1
        # an active row has no slack; every row 1e-7 inside its bounds: none was active
        self._clear_lam = lam if worst < -CLEAR else None
        return w, lam, flag, info["iterations"], t1 - t0, t2 - t1, worst <= 0.0

    def _start(self, ws: DAQPWorkspace) -> np.ndarray | None:
        """DAQP sense flags of the run's warm start (None: DAQP's own working set as it is)."""
        last = ws.last_active
        if last is not None and last[1] is self._clear_lam and not ws.model_moved:
            # this kernel solved last with every row strictly inside its bounds, so nothing
            # was active: the shifted working set is DAQP's own (empty) one, kept as it is
            return None
        if ws.keeps(self.condensed):
            return ws.kept_sense()
        return self._shifted_sense(last)

    def _update(self, model: Any, sense: np.ndarray | None) -> None:
        """Write the run's data into DAQP's model (the bounds only when they can differ)."""
        entry = self.entry
        if self.fixed_bounds and entry.bounds_from is self:
            if sense is None:
                model.update(f=self.f)
            else:
                model.update(f=self.f, sense=sense)
            return
        if sense is None:
            model.update(f=self.f, bupper=self.upper, blower=self.lower)
        else:
            model.update(f=self.f, bupper=self.upper, blower=self.lower, sense=sense)
        entry.bounds_from = self

    def _excess_of(self, w: np.ndarray) -> float:
        """Largest violation of the condensed bounds and rows by ``w`` (absolute)."""
        excess = self._excess
        flat = self._flat
        if self._dense:
            np.dot(w, self._check, out=flat)
            np.subtract(flat, self._limits, out=flat)
        else:
            values = self._values
            values[: w.size] = w
            np.dot(self._check, w, out=values[w.size :])
            np.subtract(values, self.upper, out=excess[0])
            np.subtract(self.lower, values, out=excess[1])
        # the largest entry by its index: the value np.max gives (a NaN first, as NaN
        # propagates there), without a ufunc reduction's fixed cost
        return flat.item(flat.argmax())

    def _shifted_sense(self, last: tuple[Any, np.ndarray] | None) -> np.ndarray:
        """DAQP sense flags: the last working set shifted one stage (zeros when cold)."""
        sense = self._sense
        if last is None:
            sense.fill(0)
            return sense
        old, lam = last
        hit = self._sources.get(id(old))
        if hit is None or hit[0] is not old:
            hit = self._sources[id(old)] = (old, shift_map(self.condensed, old))
        pair = self._signs.get(lam.size)
        if pair is None:  # the last entry stays 0: a constraint without predecessor
            signs = np.zeros(lam.size + 1, dtype=np.int32)
            pair = self._signs[lam.size] = (signs, signs[:-1])
        np.sign(lam, out=pair[1], casting="unsafe")  # -1 / 0 / +1 as int32
        pair[0].take(hit[1], out=sense)
        np.bitwise_and(sense, self._flag_mask, out=sense)  # ...11 / 0 / 1: lower / - / upper
        return sense
