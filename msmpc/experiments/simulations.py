r"""Vectorised simulation campaigns: many plants of one closed loop integrated together.

Some closed loops cannot run sample by sample through
:func:`~msmpc.experiments.run_closed_loops`: a stiff continuous-time feedback law (a
derivative gain of :math:`10^6`, say) has to be integrated implicitly *together with* its
plant, thousands of integrator steps per second of simulated time.  A *vectorised simulator*
integrates a batch of such plants at once,

.. math::
    \texttt{simulate}(P, X_0) \to (t, X), \qquad P \in \mathbb R^{b\times d},\
    X_0 \in \mathbb R^{b\times n_x},\ t \in \mathbb R^{m},\ X \in \mathbb R^{b\times m\times n_x},

row :math:`i` of ``P`` and ``X0`` being one plant's parameters and initial state, ``X[i, j]``
its state at the record time ``t[j]`` (``t[0]`` the initial time, ``X[:, 0] = X0``).  It must
treat rows independently — row :math:`i`'s numbers may not depend on the other rows — which
every elementwise NumPy integrator does; then a campaign's numbers do not depend on its
batching or its executor.

:func:`run_simulations` is the campaign: it validates the plants, splits them into batches,
runs the batches on any :class:`concurrent.futures.Executor` (in-process, local processes, a
Dask cluster) through :func:`~msmpc.executors.ordered_map` — results in input order,
progress lines, Ctrl-C keeps the finished batches — and stacks them into a
:class:`SimulationCampaignResult` (percentile bands, settling times, tables, figures,
``save`` / :func:`msmpc.load`).  :func:`run_simulation_campaigns` runs several campaigns in
one pass over the workers and reduces each as soon as it completes.  A batch whose simulator
raises an :class:`~msmpc.errors.MSMPCError` is kept with status ``"failed: <reason>"`` and NaN
trajectories, never dropped.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from .._validation import as_array, check_finite, per_row, positive_int
from ..errors import MSMPCError, ShapeError, ValidationError
from ..storage import register

__all__ = [
    "SimulationCampaign",
    "SimulationCampaignResult",
    "run_simulation_campaigns",
    "run_simulations",
    "settling_time",
]


def settling_time(t: Any, signal: Any, band: float) -> np.ndarray:
    r"""Settling time of every column of ``signal`` into a band relative to its peak.

    The record time after the last one with :math:`|s(t_j)| > \text{band}\cdot\max_j|s(t_j)|`
    (``t[-1]`` if that is the last record; ``t[0]`` when the signal never leaves the band).

    Parameters
    ----------
    t : array_like, shape (m,)
        Record times.
    signal : array_like, shape (m,) or (m, n)
        One signal per column, sampled at ``t``.
    band : float
        Band relative to each column's largest magnitude (e.g. 0.02 for 2 %), ``>= 0``.

    Returns
    -------
    ndarray, shape () or (n,)
    """
    t = np.asarray(t, dtype=float)
    v = np.abs(np.asarray(signal, dtype=float))
    if t.ndim != 1 or v.shape[:1] != t.shape or v.ndim > 2:
        raise ShapeError(f"signal must have shape ({t.size},) or ({t.size}, n), got {v.shape}")
    if isinstance(band, bool) or not isinstance(band, (int, float, np.integer, np.floating)):
        raise ValidationError(f"band must be a number >= 0, got {band!r}")
    if not band >= 0:
        raise ValidationError(f"band must be >= 0, got {band!r}")
    outside = v > band * v.max(axis=0, keepdims=True)
    last = outside.shape[0] - 1 - np.argmax(outside[::-1], axis=0)
    return np.where(outside.any(axis=0), t[np.minimum(last + 1, len(t) - 1)], t[0])


@register
@dataclass(frozen=True, eq=False)
class SimulationCampaignResult:
    """Many plants of one closed loop, simulated by a vectorised simulator.

    Attributes
    ----------
    t : ndarray, shape (m,)
        Record times (empty when every batch failed).
    x : ndarray, shape (n, m, nx)
        Trajectories, ``x[i, j]`` plant ``i`` at ``t[j]`` (NaN for a failed or interrupted
        plant).
    parameters : ndarray, shape (n, d)
    x0 : ndarray, shape (n, nx)
        What every plant was simulated with.
    status : tuple of str
        ``"ok"``, ``"failed: <reason>"`` or ``"interrupted"`` per plant.
    seed : int or None
        Seed the parameters were drawn with (as the caller states it; recorded).
    settings : dict
        Campaign settings (plants, batch size, executor kind, and the caller's own).
    """

    #: How the arrays' dimensions agree (checked on loading, :func:`msmpc.storage.check_fields`).
    SAVED_SHAPES: ClassVar[dict[str, tuple]] = {
        "t": ("m",), "x": ("n", "m", "nx"), "parameters": ("n", "d"), "x0": ("n", "nx"),
    }  # fmt: skip

    t: np.ndarray
    x: np.ndarray
    parameters: np.ndarray
    x0: np.ndarray
    status: tuple[str, ...]
    seed: int | None = None
    settings: dict = field(default_factory=dict)

    def __repr__(self) -> str:
        failed = sum(s != "ok" for s in self.status)
        return (
            f"SimulationCampaignResult(plants={self.n}, records={self.t.size}, "
            f"states={self.x.shape[2]}, failed={failed})"
        )

    @property
    def n(self) -> int:
        """Number of plants."""
        return self.x.shape[0]

    @property
    def ok(self) -> np.ndarray:
        """Boolean mask of the plants whose simulation finished."""
        return np.array([s == "ok" for s in self.status], dtype=bool)

    @property
    def final(self) -> np.ndarray:
        """Last recorded state of every plant, shape (n, nx) (NaN where none)."""
        if self.t.size == 0:
            return np.full((self.n, self.x.shape[2]), np.nan)
        return self.x[:, -1, :]

    def percentiles(self, q: Any, state: int) -> np.ndarray:
        """Pointwise percentiles ``q`` of state ``state`` over the finished plants, (len(q), m)."""
        q = check_finite("q", as_array("q", q))
        if q.ndim > 1 or np.any((q < 0) | (q > 100)):
            raise ValidationError(f"q must be percentiles in [0, 100] (a number or 1-D), got {q}")
        return np.percentile(self._finished(state), q, axis=0)

    def settling_time(self, band: float, state: int) -> np.ndarray:
        """:func:`settling_time` of state ``state`` of every plant (NaN for unfinished ones)."""
        out = np.full(self.n, np.nan)
        ok = self.ok
        if ok.any():
            out[ok] = settling_time(self.t, self._finished(state).T, band)
        return out

    def table(self) -> list[dict[str, Any]]:
        """One row per plant: index, status, parameters and final state."""
        final = self.final
        return [
            {"plant": i, "status": self.status[i]}
            | {f"p{j}": float(v) for j, v in enumerate(self.parameters[i])}
            | {f"x{j}_final": float(v) for j, v in enumerate(final[i])}
            for i in range(self.n)
        ]

    def summary(self) -> dict[str, Any]:
        """Plants, failed plants, and mean / std of every final state over finished plants."""
        final = self.final[self.ok]
        row: dict[str, Any] = {"plants": self.n, "failed": int((~self.ok).sum())}
        for j in range(self.x.shape[2]):
            col = final[:, j]
            row[f"x{j}_final_mean"] = float(col.mean()) if col.size else float("nan")
            row[f"x{j}_final_std"] = float(col.std(ddof=1)) if col.size > 1 else float("nan")
        return row

    def to_markdown(self) -> str:
        """Return the :meth:`table` as a Markdown table."""
        from .tables import markdown_table

        return markdown_table(self.table())

    def to_csv(self, path: Any) -> Any:
        """Write the :meth:`table` as CSV (atomically); returns the path."""
        from .tables import write_csv

        return write_csv(self.table(), path)

    def plot(self, path: Any = None, **kwargs: Any):
        """State fans with percentile bands over time, and histograms of the final states."""
        from ..plotting import plot_simulations

        return plot_simulations(self, path=path, **kwargs)

    def save(self, path: Any):
        """Write to ``path`` (``.npz``, see :mod:`msmpc.storage`); :func:`msmpc.load` reads it."""
        from ..storage import save

        return save(self, path)

    def _finished(self, state: int) -> np.ndarray:
        """State ``state`` of the finished plants, (plants, m) (a view when all finished)."""
        j, ok = self._state(state), self.ok
        return self.x[:, :, j] if ok.all() else self.x[ok, :, j]

    def _state(self, state: int) -> int:
        nx = self.x.shape[2]
        if isinstance(state, bool) or not isinstance(state, (int, np.integer)):
            raise ValidationError(f"state must be an integer index, got {state!r}")
        if not -nx <= state < nx:
            raise ValidationError(f"state {state} out of range for {nx} states")
        return int(state)


@dataclass(frozen=True, eq=False)
class SimulationCampaign:
    """One campaign of :func:`run_simulation_campaigns`: a simulator and its plants.

    The arguments of :func:`run_simulations` (there: ``simulate``, ``parameters``, ``x0s``,
    ``seed``, ``settings``, ``batch_size``), checked when the campaigns run.
    """

    simulate: Callable[[np.ndarray, np.ndarray], tuple[Any, Any]]
    parameters: Any
    x0s: Any
    seed: int | None = None
    settings: dict | None = None
    batch_size: int | None = None


def run_simulations(
    simulate: Callable[[np.ndarray, np.ndarray], tuple[Any, Any]],
    parameters: Any,
    x0s: Any,
    *,
    executor: Any = None,
    batch_size: int | None = None,
    progress: bool = False,
    seed: int | None = None,
    settings: dict | None = None,
) -> SimulationCampaignResult:
    """Simulate every plant with the vectorised simulator ``simulate`` (module docstring).

    Parameters
    ----------
    simulate : callable
        ``simulate(parameters, x0s) -> (t, x)`` on a batch, shapes (b, d), (b, nx) → (m,),
        (b, m, nx); rows independent.  Picklable (a module-level function, a
        :func:`functools.partial` or a dataclass instance) to run on workers.
    parameters : array_like, shape (n, d) or (n,)
        One row per plant (a 1-D array is one parameter per plant).
    x0s : array_like, shape (nx,) or (n, nx)
        Initial states (one for all, or one per plant).
    executor : concurrent.futures.Executor, optional
        Where the batches run (default in-process).
    batch_size : int, optional
        Plants per batch; default one batch per worker of the executor
        (:func:`~msmpc.executors.worker_count`; one batch in-process).  With independent rows
        the numbers do not depend on it.
    progress : bool
        Periodic progress lines on stderr.
    seed : int, optional
        The seed the parameters were drawn with (recorded in the result).
    settings : dict, optional
        The caller's settings, recorded in the result beside the campaign's own.

    Returns
    -------
    SimulationCampaignResult

    Ctrl-C stops the campaign cleanly: the finished batches are returned, the others have
    status ``"interrupted"``.
    """
    campaign = SimulationCampaign(simulate, parameters, x0s, seed, settings, batch_size)
    return run_simulation_campaigns([campaign], executor=executor, progress=progress)[0]


def run_simulation_campaigns(
    campaigns: Sequence[SimulationCampaign],
    *,
    executor: Any = None,
    progress: bool = False,
    reduce: Callable[[SimulationCampaignResult], Any] | None = None,
) -> list[Any]:
    """Run several simulation campaigns in one pass over the executor's workers.

    The batches of all campaigns are submitted together, so a few large campaigns of a
    vectorised simulator keep every worker busy without splitting each one.  By default
    every campaign is cut into ``ceil(workers / len(campaigns))`` batches.

    Parameters
    ----------
    campaigns : sequence of SimulationCampaign
        The campaigns (each with its own simulator, plants and batch size).
    executor, progress
        As in :func:`run_simulations`.
    reduce : callable, optional
        ``reduce(result)`` is applied to each campaign's result as soon as its last batch is
        in, and kept instead of it — so the trajectories of one campaign at a time are held,
        not those of all.  A campaign of one batch is reduced on the worker that simulated
        it (its trajectories never travel; ``reduce`` must then be picklable), the others
        in this process.

    Returns
    -------
    list
        One :class:`SimulationCampaignResult` (or ``reduce`` of it) per campaign, in order.
        On Ctrl-C the unfinished campaigns have status ``"interrupted"`` where not run.
    """
    if isinstance(campaigns, SimulationCampaign) or not isinstance(campaigns, Sequence):
        raise ValidationError("campaigns must be a list of SimulationCampaign")
    if not campaigns or not all(isinstance(c, SimulationCampaign) for c in campaigns):
        raise ValidationError("campaigns must be a non-empty list of SimulationCampaign")
    if reduce is not None and not callable(reduce):
        raise ValidationError("reduce must be a callable reduce(result)")
    from ..executors import ordered_map, worker_count
    from ..progress import Progress

    checked = [_check_simulations(c, executor) for c in campaigns]
    if executor is not None and reduce is not None:  # a lambda travels by cloudpickle
        from .campaigns import portable

        reduce = portable("reduce", reduce)
    per_campaign = -(-worker_count(executor) // len(campaigns))
    kind = type(executor).__name__ if executor is not None else "in-process"
    collector = _Collector(checked, per_campaign, kind, reduce or _identity)
    n = sum(c[1].shape[0] for c in checked)
    bar = Progress(len(collector.tasks), "[simulations]", enabled=progress, every=5.0,
                   workers=worker_count(executor))  # fmt: skip
    bar.start(f"{n} plants in {len(campaigns)} campaigns, {len(collector.tasks)} batches")
    ordered_map(
        _simulate_batch, collector.tasks, executor, bar, keep_finished=True,
        on_result=collector.add,
    )  # fmt: skip
    results = collector.finish()
    bar.finish(f"{collector.done} of {n} plants simulated")
    return results


def _identity(result: SimulationCampaignResult) -> SimulationCampaignResult:
    return result


class _Collector:
    """Batches of several campaigns: assembled (and reduced) per campaign as they complete."""

    def __init__(self, checked, per_campaign: int, kind: str, reduce) -> None:
        self.tasks: list[tuple] = []
        self.owner: list[tuple[int, int]] = []
        self.parts: list[list] = []
        self.campaigns, self.reduce, self.done = [], reduce, 0
        for ci, (campaign, params, x0) in enumerate(checked):
            n = params.shape[0]
            size = (
                positive_int("batch_size", campaign.batch_size)
                if campaign.batch_size is not None
                else -(-n // per_campaign)
            )
            starts = range(0, n, size)
            settings = {"plants": n, "batch_size": size, "executor": kind}
            settings |= dict(campaign.settings or {})
            self.campaigns.append((params, x0, campaign.seed, settings))
            # one batch: assembled and reduced where it ran
            finish = (reduce, campaign.seed, settings) if len(starts) == 1 else None
            self.owner += [(ci, j) for j in range(len(starts))]
            self.parts.append([None] * len(starts))
            self.tasks += [(campaign.simulate, params[i : i + size], x0[i : i + size], finish)
                           for i in starts]  # fmt: skip
        self.left = [len(p) for p in self.parts]
        self.results: list[Any] = [None] * len(checked)

    def add(self, i: int, part: dict[str, Any]) -> None:
        """Keep batch ``i``; assemble and reduce its campaign when it is complete."""
        ci, j = self.owner[i]
        self.done += self.tasks[i][1].shape[0]
        self.left[ci] -= 1
        if part["status"] == "reduced":  # a one-batch campaign, reduced on its worker
            self.results[ci] = part["value"]
            return
        self.parts[ci][j] = part
        if self.left[ci] == 0:
            self._close(ci)

    def finish(self) -> list[Any]:
        """Return every campaign's result (the unfinished ones with interrupted plants)."""
        if any(self.left):
            import sys

            print("[simulations] interrupted: keeping the finished plants", file=sys.stderr)
        for ci, left in enumerate(self.left):
            if left:
                self.left[ci] = 0
                self._close(ci)
        return self.results

    def _close(self, ci: int) -> None:
        params, x0, seed, settings = self.campaigns[ci]
        result = _assemble(self.parts[ci], params, x0, seed, settings)
        self.parts[ci] = []
        self.results[ci] = self.reduce(result)


def _check_simulations(campaign: SimulationCampaign, executor: Any):
    """Validate one campaign; return it with ``parameters`` (n, d) and ``x0s`` (n, nx)."""
    simulate, seed, settings = campaign.simulate, campaign.seed, campaign.settings
    if not callable(simulate):
        raise ValidationError("simulate must be a callable simulate(parameters, x0s) -> (t, x)")
    params = check_finite("parameters", as_array("parameters", campaign.parameters))
    if params.ndim == 1:
        params = params[:, None]
    if params.ndim != 2 or params.shape[0] == 0:
        raise ShapeError(f"parameters must have shape (n, d) with n >= 1, got {params.shape}")
    x0 = per_row("x0s", campaign.x0s, params.shape[0])
    if seed is not None and (
        isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0
    ):
        raise ValidationError(f"seed must be None or a non-negative integer, got {seed!r}")
    if settings is not None and not isinstance(settings, dict):
        raise ValidationError(f"settings must be a dict, got {type(settings).__name__}")
    if campaign.batch_size is not None:
        positive_int("batch_size", campaign.batch_size)
    if executor is not None:  # a lambda travels by cloudpickle
        from dataclasses import replace

        from .campaigns import portable

        carried = portable("simulate", simulate)
        if carried is not simulate:
            campaign = replace(campaign, simulate=carried)
    return campaign, params, np.ascontiguousarray(x0)


def _simulate_batch(task: tuple[Any, ...]) -> dict[str, Any]:
    """Run one batch (a pure function for any worker); a raised MSMPCError is its status.

    A batch that is its whole campaign comes with ``(reduce, seed, settings)`` and returns
    the reduced campaign result instead of its trajectories.
    """
    *_, finish = task
    part = _simulated(*task[:3])
    if finish is None:
        return part
    reduce, seed, settings = finish
    return {
        "status": "reduced",
        "value": reduce(_assemble([part], task[1], task[2], seed, settings)),
    }


def _simulated(simulate: Any, params: np.ndarray, x0: np.ndarray) -> dict[str, Any]:
    """Simulate one batch: its trajectories, or its failure."""
    try:
        t, x = simulate(params, x0)
    except MSMPCError as exc:
        return {"status": f"failed: {exc}"}
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    b, nx = x0.shape
    if t.ndim != 1 or t.size == 0 or x.shape != (b, t.size, nx):
        raise ShapeError(
            f"simulate returned t {t.shape} and x {x.shape} for a batch of {b} plants with "
            f"{nx} states; it must return t (m,) and x ({b}, m, {nx})"
        )
    if not (np.isfinite(t).all() and np.all(np.diff(t) > 0)):
        raise ValidationError(
            f"simulate returned record times that are not finite and increasing: {t}"
        )
    return {"status": "ok", "t": t, "x": x}


def _assemble(parts, params, x0, seed, settings) -> SimulationCampaignResult:
    """Stack one campaign's batches (NaN for failed and interrupted ones) into its result."""
    finished = [p for p in parts if p is not None and p["status"] == "ok"]
    t = finished[0]["t"] if finished else np.empty(0)
    for p in finished[1:]:
        if not np.array_equal(p["t"], t):
            raise ShapeError("simulate returned different record times for different batches")
    n, nx = x0.shape
    size = settings["batch_size"]
    rows = [slice(j * size, min((j + 1) * size, n)) for j in range(len(parts))]
    status = [
        s for part, r in zip(parts, rows, strict=True)
        for s in [part["status"] if part is not None else "interrupted"] * (r.stop - r.start)
    ]  # fmt: skip
    if len(finished) == len(parts):  # all finished: no NaN rows to fill
        x = finished[0]["x"] if len(parts) == 1 else np.concatenate([p["x"] for p in parts])
    else:
        x = np.full((n, t.size, nx), np.nan)
        for part, r in zip(parts, rows, strict=True):
            if part is not None and part["status"] == "ok":
                x[r] = part["x"]
    return SimulationCampaignResult(
        t=t, x=x, parameters=params, x0=x0, status=tuple(status),
        seed=None if seed is None else int(seed), settings=settings,
    )  # fmt: skip
