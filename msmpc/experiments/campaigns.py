r"""Closed-loop campaigns: one controller design on many true plants; robust-horizon comparisons.

:func:`run_closed_loops` runs :func:`~msmpc.experiments.closed_loop` for every (plant, initial
state, disturbance sequence) of a campaign.  The loops are split into batches; each batch
builds its controller once with ``make_controller()`` and reuses it — its assembled QPs and
solver workspaces — across the batch (only data change between loops).  Batches run
in-process, on local processes or on a Dask cluster (any
:class:`concurrent.futures.Executor`, :func:`msmpc.executors.executor_for`); results come
back in input order, so every executor gives the serial run's numbers.  Random disturbance
sequences are drawn per loop from ``numpy.random.default_rng([seed, i])`` — the same
whatever the batching or the number of workers.  A loop that fails (an infeasible step
without a fallback, a solver error) is kept with its status and NaN trajectories, never
dropped.

Metrics per loop, from the realised trajectory and the controller's own problem:

* ``cost`` — the problem's stage cost summed over the steps plus its terminal cost at the
  last state, :math:`\sum_{k<T} \ell(x_k, u_k) + V_f(x_T)` (``½`` factors as in
  :class:`~msmpc.problem.QuadraticCost`, in deviations from the campaign's ``reference`` /
  ``input_reference`` when given, input changes against the previous applied input
  from the second step on);
* ``violation`` — the largest violation of the problem's stage-1 state bounds by
  :math:`x_1..x_T` and of its input bounds by :math:`u_0..u_{T-1}` (absolute, 0 if none), and
  ``violation_steps`` the number of steps violating by more than :data:`VIOLATION_TOL`;
* ``fallback_steps`` (soft-constraint re-solves), ``step_time`` per step, and the
  ``settling_step``: the first step after which :math:`\|x_k - x_{ref,k}\|_\infty` stays
  within :data:`SETTLING_BAND` of its largest value (the origin without a reference; -1
  when the loop has not settled by its last step, or failed).

:func:`compare_robust_horizons` runs one campaign per robust horizon of a problem and tables
them with the open-loop tree objective, the number of scenarios and the QP size.

Failures: Ctrl-C stops a campaign cleanly — the finished batches are returned, the others
have status ``"interrupted"``.  A loop that raises (a solver's verdict, an exception in a
user's plant) fails alone; a worker that dies (``os._exit``, a segfault, an OOM kill; Dask's
``KilledWorker``) costs only the loops it had not finished — every finished loop is
returned, the lost ones are named in :attr:`CampaignResult.failures` with the reason, and
:meth:`CampaignResult.rerun_failed` runs just those.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import numpy as np

from .._validation import as_array, check_finite, one_of, per_row, positive_int
from ..errors import MSMPCError, ShapeError, ValidationError
from ..storage import register
from .tables import markdown_table, write_csv

__all__ = [
    "SAMPLING_METHODS",
    "SETTLING_BAND",
    "VIOLATION_TOL",
    "CampaignResult",
    "ComparisonResult",
    "compare_robust_horizons",
    "run_closed_loops",
    "sample_parameters",
    "trajectory_cost",
    "tree_size",
]

#: How :func:`sample_parameters` draws points of an uncertainty set.
SAMPLING_METHODS = ("vertices", "uniform", "sobol", "gaussian")

#: Violations above this (absolute) count as a violating step.
VIOLATION_TOL = 1e-6

#: Settling band, relative to the largest :math:`\|x_k\|_\infty` of the loop.
SETTLING_BAND = 0.02


@register
@dataclass(frozen=True, eq=False)
class CampaignResult:
    """Many closed loops of one controller design.

    Attributes
    ----------
    x : ndarray, shape (n, steps+1, nx)
    u : ndarray, shape (n, steps, nu)
        Trajectories (NaN from the step a failed loop stopped at).
    cost, violation : ndarray, shape (n,)
    violation_steps, fallback_steps, settling_step : ndarray of int, shape (n,)
    step_time : ndarray, shape (n, steps)
        Wall time of each controller step (s).
    status : tuple of str
        ``"ok"``, ``"failed: <reason>"``, or ``"interrupted"`` (not run: Ctrl-C stopped the
        campaign, which keeps the finished loops).
    seed : int
    settings : dict
        Campaign settings (steps, number of loops, batch size, executor kind).
    """

    #: How the arrays' dimensions agree (checked on loading, :func:`msmpc.storage.check_fields`).
    SAVED_SHAPES: ClassVar[dict[str, tuple]] = {
        "x": ("n", "steps+1", "nx"), "u": ("n", "steps", "nu"), "cost": ("n",),
        "violation": ("n",), "violation_steps": ("n",), "fallback_steps": ("n",),
        "settling_step": ("n",), "step_time": ("n", "steps"),
    }  # fmt: skip

    x: np.ndarray
    u: np.ndarray
    cost: np.ndarray
    violation: np.ndarray
    violation_steps: np.ndarray
    fallback_steps: np.ndarray
    settling_step: np.ndarray
    step_time: np.ndarray
    status: tuple[str, ...]
    seed: int
    settings: dict = field(default_factory=dict)

    def __repr__(self) -> str:
        failed = sum(not s.startswith("ok") for s in self.status)
        return (
            f"CampaignResult(loops={self.n}, steps={self.u.shape[1]}, failed={failed}, "
            f"cost_mean={np.nanmean(self.cost) if self.n > failed else float('nan'):.6g}, "
            f"violation_max={np.nanmax(self.violation, initial=0.0):.3g})"
        )

    @property
    def n(self) -> int:
        """Number of closed loops."""
        return self.x.shape[0]

    @property
    def failures(self) -> dict[int, str]:
        """Map each failed loop's index to why it has no result.

        A solver's verdict, an exception, a dead worker or an interruption: every loop
        whose status is neither ``"ok"`` nor ``"not run"``.
        """
        return {i: s for i, s in enumerate(self.status) if s != "ok" and s != NOT_RUN}

    @property
    def lost_to_dead_workers(self) -> int:
        """Number of loops whose worker process died before finishing them."""
        return sum(s.startswith(LOST_PREFIX) for s in self.status)

    def merged(self, other: CampaignResult) -> CampaignResult:
        """Return these loops with every loop that ``other`` ran replaced by its result."""
        if other.n != self.n or other.x.shape[1:] != self.x.shape[1:]:
            raise ValidationError(
                f"merged needs a campaign of the same loops: {other.n} loops of shape "
                f"{other.x.shape[1:]} against {self.n} of {self.x.shape[1:]}"
            )
        ran = np.array([s != NOT_RUN for s in other.status])
        fields = {}
        for name in ("x", "u", "cost", "violation", "violation_steps", "fallback_steps",
                     "settling_step", "step_time"):  # fmt: skip
            mine = getattr(self, name).copy()
            mine[ran] = getattr(other, name)[ran]
            fields[name] = mine
        status = tuple(o if r else s for s, o, r in zip(self.status, other.status, ran,
                                                         strict=True))  # fmt: skip
        return replace(self, status=status, **fields)

    def rerun_failed(self, make_controller: Callable[[], Any], plants: Sequence[Any],
                     x0s: Any, **kwargs: Any) -> CampaignResult:  # fmt: skip
        """Run the failed loops again (the same inputs as the first run) and merge them in.

        ``kwargs`` are :func:`run_closed_loops`' (the same ``steps``, ``disturbances``,
        ``seed``, ... as the first run; ``executor`` may be a fresh one after a dead
        worker broke the first).
        """
        steps = kwargs.pop("steps", self.u.shape[1])
        if not self.failures:
            return self
        again = run_closed_loops(make_controller, plants, x0s, steps,
                                 only=sorted(self.failures), **kwargs)  # fmt: skip
        return self.merged(again)

    def table(self) -> list[dict[str, Any]]:
        """One row per loop: index, status, cost, violation, fallbacks, settling, step time."""
        return [
            {
                "loop": i,
                "status": self.status[i],
                "cost": float(self.cost[i]),
                "violation": float(self.violation[i]),
                "violation_steps": int(self.violation_steps[i]),
                "fallback_steps": int(self.fallback_steps[i]),
                "settling_step": int(self.settling_step[i]),
                "step_time_median": float(np.nanmedian(self.step_time[i]))
                if np.isfinite(self.step_time[i]).any()
                else float("nan"),
            }
            for i in range(self.n)
        ]

    def summary(self) -> dict[str, Any]:
        """Campaign statistics (the row :func:`compare_robust_horizons` tables)."""
        return _summary(self)

    def to_markdown(self) -> str:
        """Return the :meth:`table` as a Markdown table."""
        return markdown_table(self.table())

    def to_csv(self, path: Any) -> Any:
        """Write the :meth:`table` as CSV (atomically); returns the path."""
        return write_csv(self.table(), path)

    def plot(self, path: Any = None, **kwargs: Any):
        """Trajectory fan with percentile bands, cost and violation histograms, step times."""
        from ..plotting import plot_campaign

        return plot_campaign(self, path=path, **kwargs)

    def save(self, path: Any):
        """Write to ``path`` (``.npz``, see :mod:`msmpc.storage`); :func:`msmpc.load` reads it."""
        from ..storage import save

        return save(self, path)


@register
@dataclass(frozen=True, eq=False)
class ComparisonResult:
    """One campaign per robust horizon: ``rows`` (list of dicts) and the settings."""

    rows: list
    settings: dict = field(default_factory=dict)

    def __repr__(self) -> str:
        settings = [r["robust_horizon"] for r in self.rows]
        return f"ComparisonResult({len(self.rows)} robust horizons: {settings})"

    def table(self) -> list[dict[str, Any]]:
        """Return the rows (one per robust horizon)."""
        return [dict(r) for r in self.rows]

    def to_markdown(self) -> str:
        """Return the rows as a Markdown table."""
        return markdown_table(self.rows)

    def to_csv(self, path: Any) -> Any:
        """Write the rows as CSV (atomically); returns the path."""
        return write_csv(self.rows, path)

    def plot(self, path: Any = None, **kwargs: Any):
        """Closed-loop cost, violation and step time against the robust horizon."""
        from ..plotting import plot_comparison

        return plot_comparison(self, path=path, **kwargs)

    def save(self, path: Any):
        """Write to ``path`` (``.npz``, see :mod:`msmpc.storage`); :func:`msmpc.load` reads it."""
        from ..storage import save

        return save(self, path)


# ---- sampling --------------------------------------------------------------------------------
def sample_parameters(
    uncertainty: Any, n: int | None = None, *, method: str = "uniform", seed: int = 0,
    std: Any = None,
) -> np.ndarray:  # fmt: skip
    r"""Points of a :class:`~msmpc.model.Box` or :class:`~msmpc.model.Polytope`.

    Parameters
    ----------
    uncertainty : Box or Polytope
        The set the points lie in.
    n : int
        Number of points (not used by ``"vertices"``).
    method : {"vertices", "uniform", "sobol", "gaussian"}
        The vertices; independent uniform points; a scrambled Sobol sequence on the bounding
        box (rejected outside a polytope, drawn on until ``n`` are inside — a polytope
        filling less than 5 % of its box gets :meth:`Polytope.sample`'s exact uniform
        points instead, as rejection would practically never accept); or a Gaussian
        around the centre, standard deviation ``std`` (default a sixth of the bounding box's
        width per dimension), truncated to the set by redrawing the points outside it.
    seed : int
        Seed of every random draw (the same points for the same seed).
    std : array_like, shape (d,), optional
        Standard deviation of ``"gaussian"`` per dimension.

    Returns
    -------
    ndarray, shape (n, d)
    """
    from ..model.uncertainty import Box, Polytope

    if not isinstance(uncertainty, (Box, Polytope)):
        raise ValidationError(
            f"uncertainty must be a Box or a Polytope, got {type(uncertainty).__name__}"
        )
    if method not in SAMPLING_METHODS:
        raise ValidationError(f"method must be one of {SAMPLING_METHODS}, got {method!r}")
    if method == "vertices":
        return uncertainty.vertices()
    n = positive_int("n", n)
    if method == "uniform":
        return uncertainty.sample(n, seed=seed)
    box = uncertainty if isinstance(uncertainty, Box) else uncertainty.bounding_box()
    lo, width = box.lower, box.upper - box.lower
    rng = np.random.default_rng(seed)
    if method == "sobol" and isinstance(uncertainty, Polytope):
        from ..model.uncertainty import THIN_FILL

        if uncertainty.box_fill() < THIN_FILL:  # rejection would draw without end
            return uncertainty.sample(n, seed=rng)
    if method == "sobol":
        from scipy.stats import qmc

        engine = qmc.Sobol(d=lo.size, scramble=True, rng=rng)

        drawn = [0]

        def draw(m):  # doubling keeps every total a power of two: the sequence stays balanced
            k = max(int(np.ceil(np.log2(m))), int(np.log2(drawn[0])) if drawn[0] else 0)
            drawn[0] += 2**k
            return lo + width * engine.random_base2(k)
    else:
        sd = width / 6.0 if std is None else check_finite("std", as_array("std", std))
        centre = lo + width / 2.0

        def draw(m):
            return centre + sd * rng.standard_normal((m, lo.size))

    return _draw_inside(uncertainty, draw, n)


def _draw_inside(uncertainty: Any, draw: Callable[[int], np.ndarray], n: int) -> np.ndarray:
    """Return the first ``n`` points of ``draw`` inside the set (at most 1000 rounds)."""
    points: list[np.ndarray] = []
    count = 0
    for _ in range(1000):
        batch = draw(max(n, 64))
        batch = batch[np.asarray(uncertainty.contains(batch), dtype=bool)]
        points.append(batch)
        count += batch.shape[0]
        if count >= n:
            return np.concatenate(points)[:n]
    raise ValidationError(
        f"could not draw {n} points inside the set in 1000 rounds (it is very thin against "
        "its bounding box or the Gaussian is far too wide); use method='uniform'"
    )


# ---- metrics -------------------------------------------------------------------------------
def trajectory_cost(
    problem: Any, x: np.ndarray, u: np.ndarray, u_prev: Any = None, *, x_ref: Any = None,
    u_ref: Any = None,
) -> float:  # fmt: skip
    r"""Cost of a realised trajectory under ``problem``'s stage and terminal costs.

    :math:`\sum_{k<T} \tfrac12 \tilde x_k^\top Q \tilde x_k + \tfrac12 \tilde u_k^\top R
    \tilde u_k + \tilde x_k^\top S \tilde u_k + q^\top \tilde x_k + r^\top \tilde u_k +
    \tfrac12 \Delta u_k^\top R_\Delta \Delta u_k` plus :math:`\tfrac12 \tilde x_T^\top Q_N
    \tilde x_T + q_N^\top \tilde x_T`, with :math:`\tilde x_k = x_k - x_{ref,k}`,
    :math:`\tilde u_k = u_k - u_{ref,k}` (references as the QP applies them; zero when not
    given; ``x_ref`` (nx,), (T, nx) — the terminal state then uses the last row — or
    (T+1, nx); ``u_ref`` (nu,) or (T, nu)); output terms folded in, as the QP sees them; the
    change at k = 0 against ``u_prev`` only when given.  NaN for a trajectory with NaN (a
    failed loop) or a controller without a problem.
    """
    from ..problem.multistage import MultiStageProblem

    if not isinstance(problem, MultiStageProblem):
        return float("nan")
    x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
    if x.ndim != 2 or u.ndim != 2 or x.shape[1] != problem.nx or u.shape[1] != problem.nu \
            or x.shape[0] != u.shape[0] + 1:  # fmt: skip
        raise ShapeError(
            f"trajectory_cost needs x of shape (T+1, nx={problem.nx}) and u of shape "
            f"(T, nu={problem.nu}), got {x.shape} and {u.shape}"
        )
    if not np.isfinite(x).all():
        return float("nan")
    T = u.shape[0]
    if x_ref is not None:
        ref = np.asarray(x_ref, dtype=float)
        ref = np.broadcast_to(ref, (T + 1, x.shape[1])) if ref.ndim == 1 else ref
        ref = np.vstack([ref, ref[-1:]]) if ref.shape[0] == T else ref[: T + 1]
        x = x - ref
    applied = u  # input changes are of the applied inputs, whatever the reference
    if u_ref is not None:
        u = u - np.broadcast_to(np.asarray(u_ref, dtype=float), u.shape)
    xs, total = x[:T], 0.0
    sc, tc = problem.stage_cost, problem.terminal_cost
    if sc is not None:
        e = sc.expanded(problem.nx, problem.nu)
        terms = (
            (e["Q"], lambda M: 0.5 * np.einsum("ki,ij,kj->", xs, M, xs)),
            (e["R"], lambda M: 0.5 * np.einsum("ki,ij,kj->", u, M, u)),
            (e["S"], lambda M: np.einsum("ki,ij,kj->", xs, M, u)),
            (e["q"], lambda v: float(np.sum(xs @ v))),
            (e["r"], lambda v: float(np.sum(u @ v))),
        )
        total += sum(fn(M) for M, fn in terms if M is not None)
        if sc.R_delta is not None:
            du = np.diff(applied, axis=0)
            if u_prev is not None:
                du = np.vstack([applied[0] - np.ravel(u_prev), du])
            total += 0.5 * np.einsum("ki,ij,kj->", du, sc.R_delta, du)
    if tc is not None:
        e = tc.expanded(problem.nx, None)
        if e["Q"] is not None:
            total += 0.5 * x[T] @ e["Q"] @ x[T]
        if e["q"] is not None:
            total += x[T] @ e["q"]
    return float(total)


def _violation(problem: Any, x: np.ndarray, u: np.ndarray) -> tuple[float, int]:
    """Largest bound violation and the number of violating steps (module docstring)."""
    if not np.isfinite(x).all():
        return float("nan"), -1
    x_lo, x_up = (b[0, 0] for b in problem.state_bounds)
    u_lo, u_up = (b[0] for b in problem.input_bounds)
    vx = np.maximum(x[1:] - x_up, x_lo - x[1:]).max(axis=1)
    vu = np.maximum(u - u_up, u_lo - u).max(axis=1)
    per_step = np.maximum(np.maximum(vx, vu), 0.0)
    return float(per_step.max(initial=0.0)), int(np.count_nonzero(per_step > VIOLATION_TOL))


def _settling_step(x: np.ndarray, x_ref: np.ndarray | None = None) -> int:
    """First step after which ``|x_k - x_ref,k|_inf`` stays within the band (module docstring)."""
    if not np.isfinite(x).all():
        return -1
    if x_ref is not None:
        ref = np.asarray(x_ref, dtype=float)
        ref = np.broadcast_to(ref, x.shape) if ref.ndim == 1 else np.vstack([ref, ref[-1:]])
        x = x - ref[: x.shape[0]]
    size = np.abs(x).max(axis=1)
    outside = np.flatnonzero(size > SETTLING_BAND * size.max(initial=0.0))
    if outside.size and outside[-1] == size.size - 1:
        return -1  # still outside the band at the last step: not settled
    return int(outside[-1] + 1) if outside.size else 0


# ---- running -------------------------------------------------------------------------------
def _run_batch(task: tuple[Any, ...]) -> list[dict[str, Any]]:
    """Run the loops of one batch with one controller (a pure function for any worker)."""
    from .loop import closed_loop, own_reference

    make_controller, loops, steps, refs, feedback = task
    controller = make_controller()
    loop_options = dict(refs)
    if feedback["make_estimator"] is not None:
        loop_options["estimator"] = feedback["make_estimator"](controller)
        loop_options["measurement"] = feedback["measurement"]
    out: list[dict[str, Any]] = []
    for plant, x0, w in loops:
        try:
            res = closed_loop(plant, controller, x0, steps, disturbance=w, **loop_options)
        except MSMPCError as exc:
            out.append({"status": f"failed: {exc}"})
            continue
        except Exception as exc:  # a user's plant or estimator: this loop fails, not all
            out.append({"status": f"failed: {type(exc).__name__} in the loop: {exc}"})
            continue
        problem = getattr(controller, "problem", None)  # (re-linearised ones change)
        u_ref = _input_references(refs.get("input_reference"), steps)
        if u_ref is None:  # the reference the controller's problem set, if it sets one
            own = [own_reference(controller, k, which=1) for k in range(steps)]
            u_ref = np.array(own) if own and own[0] is not None else None
        cost = trajectory_cost(
            problem, res.x, res.u, getattr(controller, "initial_input", None), x_ref=res.x_ref,
            u_ref=u_ref,
        )  # fmt: skip
        viol, n_viol = _violation(problem, res.x, res.u) if problem is not None else (np.nan, -1)
        out.append({
            "status": "ok", "x": res.x, "u": res.u, "cost": cost, "violation": viol,
            "violation_steps": n_viol, "fallback_steps": res.n_fallbacks,
            "settling_step": _settling_step(res.x, res.x_ref), "step_time": res.step_time,
        })  # fmt: skip
    return out


def _input_references(input_reference: Any, steps: int) -> np.ndarray | None:
    """Return the input reference of each step (first row of its window), or None."""
    from .loop import check_signal, reference_window

    if input_reference is None:
        return None
    signal = check_signal("input_reference", input_reference, None)
    rows = [np.asarray(reference_window(signal, k, None), dtype=float) for k in range(steps)]
    return np.array([r[0] if r.ndim == 2 else r for r in rows])


def _loops(plants, x0s, steps, disturbances, seed):
    """Validate the campaign's inputs and pair them per loop: (plant, x0, w)."""
    if isinstance(plants, (str, bytes)) or not isinstance(plants, Sequence) or not plants:
        raise ValidationError("plants must be a non-empty list of DiscreteSystem or callables")
    n = len(plants)
    x0s = per_row("x0s", x0s, n)
    if disturbances is None:
        ws = [None] * n
    elif callable(disturbances):
        ws = [disturbances(i, np.random.default_rng([seed, i])) for i in range(n)]
    else:
        arr = check_finite("disturbances", as_array("disturbances", disturbances))
        if arr.ndim == 2:
            arr = np.broadcast_to(arr, (n, *arr.shape))
        if arr.ndim != 3 or arr.shape[:2] != (n, steps):
            raise ShapeError(
                f"disturbances must have shape ({steps}, nw) or ({n}, {steps}, nw), got "
                f"{arr.shape}; or pass a callable (i, rng) -> ({steps}, nw)"
            )
        ws = list(arr)
    return [(plants[i], x0s[i].copy(), ws[i]) for i in range(n)]


def run_closed_loops(
    make_controller: Callable[[], Any],
    plants: Sequence[Any],
    x0s: Any,
    steps: int,
    *,
    disturbances: Any = None,
    executor: Any = None,
    seed: int = 0,
    batch_size: int | None = None,
    progress: bool = False,
    x_ref: Any = None,
    u_ref: Any = None,
    make_estimator: Callable[[Any], Any] | None = None,
    measurement: Any = None,
    only: Sequence[int] | None = None,
    reference: Any = None,
    input_reference: Any = None,
) -> CampaignResult:
    """Run one closed loop per plant (module docstring).

    Parameters
    ----------
    make_controller : callable
        ``make_controller()`` returns a fresh controller (e.g. ``functools.partial(MPC,
        problem)``); it must be picklable for a process pool or a Dask cluster.
    plants : list of DiscreteSystem or callable
        The true plants (as :func:`~msmpc.experiments.closed_loop` takes them).
    x0s : array_like, shape (nx,) or (n, nx)
        Initial states (one for all, or one per plant).
    steps : int
        Steps of every loop.
    disturbances : array_like (steps, nw) or (n, steps, nw), or callable, optional
        Disturbance sequences; a callable ``disturbances(i, rng)`` draws loop ``i``'s from
        the generator ``numpy.random.default_rng([seed, i])``.
    executor : concurrent.futures.Executor, optional
        Where the batches run (default in-process).
    seed : int
        Seed of the random disturbance sequences (recorded in the result).
    batch_size : int, optional
        Loops per batch (one controller each, reused across the batch); default: at most 8
        batches, whatever the executor (so every executor gives the same numbers).
    progress : bool
        Periodic progress lines on stderr.
    x_ref, u_ref : optional
        The state / input references of every loop, as :func:`~msmpc.experiments.closed_loop`
        takes them (constant, a (T, n) schedule, or a picklable callable of the step); the
        cost and the settling step are measured from them.
    make_estimator : callable, optional
        Output feedback: ``make_estimator(controller)`` returns the estimator of a batch's
        controller (a fresh :class:`~msmpc.control.KalmanFilter`, or ``attrgetter("estimator")``
        for an :class:`~msmpc.control.OffsetFreeMPC`), reset at the start of every loop.
    measurement : callable, optional
        ``measurement(x, u, k)`` of the loops (default: the controller's or the estimator's
        own, as :func:`~msmpc.experiments.closed_loop` chooses); e.g. a seeded
        :class:`~msmpc.control.LinearMeasurement`.
    only : sequence of int, optional
        Run only these loops (the others ``"not run"``; :meth:`CampaignResult.rerun_failed`).
    reference, input_reference : optional
        The former names of ``x_ref``, ``u_ref``.
    """
    steps, seed = positive_int("steps", steps), _checked_seed(seed, make_controller)
    reference, input_reference = _references(x_ref, reference, u_ref, input_reference)
    all_loops = _loops(plants, x0s, steps, disturbances, seed)
    chosen = _chosen(only, len(all_loops))
    loops = [all_loops[i] for i in chosen]
    _check_campaign(make_controller, loops, steps, executor)
    extras = (reference, input_reference, make_estimator, measurement)
    size, parts = _run_campaign(make_controller, loops, steps, executor, batch_size, progress,
                                extras)  # fmt: skip
    settings = _campaign_settings(steps, len(loops), size, executor, extras)
    rows = [r for part in parts for r in part]
    if len(chosen) != len(all_loops):  # the loops not run keep their places
        rows, loops = _in_place(rows, chosen, len(all_loops)), all_loops
        settings["only"] = [int(i) for i in chosen]
    return _assemble(rows, loops, steps, seed, settings)


def _campaign_settings(steps: int, n: int, size: int, executor: Any, extras: tuple) -> dict:
    """Return the settings a campaign records (which references and estimator it had)."""
    return {
        "steps": steps, "loops": n, "batch_size": size,
        "executor": type(executor).__name__ if executor is not None else "in-process",
        **{k: v is not None for k, v in zip(("reference", "input_reference", "estimator"),
                                            extras, strict=False)},
    }  # fmt: skip


def _references(x_ref: Any, reference: Any, u_ref: Any, input_reference: Any) -> tuple:
    """Return the state and input references, given by their names or their former ones."""
    return (one_of("x_ref", x_ref, "reference", reference),
            one_of("u_ref", u_ref, "input_reference", input_reference))  # fmt: skip


def _checked_seed(seed: Any, make_controller: Any) -> int:
    if not callable(make_controller):
        raise ValidationError("make_controller must be a callable returning a controller")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValidationError(f"seed must be a non-negative integer, got {seed!r}")
    return int(seed)


#: Status of a loop a campaign was asked not to run (``only=``).
NOT_RUN = "not run"


def _run_campaign(make_controller, loops, steps, executor, batch_size, progress, extras):
    """Run the loops in batches; returns the batch size and each batch's rows.

    ``extras`` are ``(reference, input_reference, make_estimator, measurement)``; a batch
    an interrupt kept from running has rows of status ``"interrupted"``.
    """
    reference, input_reference, make_estimator, measurement = extras
    n = len(loops)
    # at most 8 batches by default whatever the executor: the same batches give bitwise the
    # same loops in-process, on processes and on Dask (a reused controller's solver updates
    # round differently from a fresh one's set-ups)
    size = positive_int("batch_size", batch_size) if batch_size is not None else -(-n // 8)
    batches = [loops[i : i + size] for i in range(0, n, size)]
    from ..executors import worker_count
    from ..progress import Progress

    bar = Progress(len(batches), "[campaign]", enabled=progress, every=5.0,
                   workers=worker_count(executor))  # fmt: skip
    bar.start(f"{n} closed loops of {steps} steps in {len(batches)} batches")
    refs, feedback, make_controller, batches = _portable_tasks(
        make_controller, batches, executor, reference, input_reference, make_estimator,
        measurement,
    )  # fmt: skip
    tasks = [(make_controller, b, steps, refs, feedback) for b in batches]
    parts = _run_batches(tasks, executor, bar)
    done = sum(len(p) for p in parts if p is not None)
    bar.finish(f"{done} of {n} closed loops done")
    parts = [p if p is not None else [{"status": "interrupted"}] * len(b)
             for p, b in zip(parts, batches, strict=True)]  # fmt: skip
    return size, parts


def _in_place(rows: list, chosen: list[int], n: int) -> list[dict[str, Any]]:
    """Return the rows of the chosen loops at their places among ``n``, the others not run."""
    full: list[dict[str, Any]] = [{"status": NOT_RUN} for _ in range(n)]
    for i, row in zip(chosen, rows, strict=True):
        full[i] = row
    return full


def _portable_tasks(make_controller, batches, executor, reference, input_reference,
                    make_estimator, measurement):  # fmt: skip
    """Return references, feedback, controller factory and batches, checked and portable.

    On an executor, lambdas and closures travel by cloudpickle (:func:`portable`).
    """
    refs = {k: v for k, v in (("reference", reference), ("input_reference", input_reference))
            if v is not None}  # fmt: skip
    feedback = {"make_estimator": make_estimator, "measurement": measurement}
    if make_estimator is not None and not callable(make_estimator):
        raise ValidationError("make_estimator must be a callable make_estimator(controller)")
    if measurement is not None and make_estimator is None:
        raise ValidationError("measurement was given without make_estimator")
    if executor is not None:
        refs = _check_picklable(refs)
        feedback.update(_check_picklable({k: v for k, v in feedback.items() if v is not None}))
        make_controller = portable("make_controller", make_controller)
        batches = [[(portable(f"plants[{i}]", p), x0, w) for i, (p, x0, w) in enumerate(b)]
                   for b in batches]  # fmt: skip
    return refs, feedback, make_controller, batches


def _chosen(only: Any, n: int) -> list[int]:
    """Return the loop indices to run: all, or ``only`` (validated, sorted, unique)."""
    if only is None:
        return list(range(n))
    if isinstance(only, (str, bytes)) or not isinstance(only, Sequence):
        raise ValidationError(f"only must be a sequence of loop indices, got {only!r}")
    picked = sorted({int(i) for i in only})
    bad = [i for i in picked if not 0 <= i < n]
    if bad or not picked or any(isinstance(i, bool) for i in only):
        raise ValidationError(
            f"only must hold loop indices in 0..{n - 1} (at least one), got {list(only)!r}"
        )
    return picked


def _check_campaign(make_controller, loops, steps: int, executor: Any) -> None:
    """Bad input raises here, before any loop runs (a failed loop is a solver's verdict)."""
    from ..model.systems import DiscreteSystem

    probe = make_controller()
    if not callable(getattr(probe, "step", None)):
        raise ValidationError(
            f"make_controller() must return a controller with step(x), got {type(probe).__name__}"
        )
    problem = getattr(probe, "problem", None)
    nx = loops[0][1].size
    if problem is not None and nx != problem.nx:
        raise ShapeError(f"x0s have {nx} states, the controller's problem {problem.nx}")
    if getattr(probe, "mode", None) == "shrinking" and steps > problem.horizon:
        raise ValidationError(
            f"steps={steps} exceeds the shrinking horizon {problem.horizon} of the controller"
        )
    for i, (plant, _, _) in enumerate(loops):
        if isinstance(plant, DiscreteSystem):
            if plant.nx != nx or (problem is not None and plant.nu != problem.nu):
                raise ShapeError(
                    f"plants[{i}] has nx={plant.nx}, nu={plant.nu}; the campaign needs "
                    f"nx={nx}" + (f", nu={problem.nu}" if problem is not None else "")
                )
        elif not callable(plant):
            raise ValidationError(
                f"plants[{i}] must be a DiscreteSystem or a callable, got {type(plant).__name__}"
            )


class CloudPickled:
    """A callable (a lambda, a closure) carried to worker processes by cloudpickle.

    Plain pickle refuses lambdas and local functions; cloudpickle serialises them by value
    (as loky and Dask do).  Calling the wrapper calls the function, loaded on first use.
    """

    def __init__(self, payload: bytes) -> None:
        self.payload = payload
        self._fn: Any = None

    def __getstate__(self) -> dict[str, Any]:
        return {"payload": self.payload}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.payload, self._fn = state["payload"], None

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        if self._fn is None:
            import cloudpickle

            self._fn = cloudpickle.loads(self.payload)
        return self._fn(*args, **kwargs)


def portable(name: str, value: Any) -> Any:
    """Return ``value`` ready for a worker process: as it is if it pickles, else cloudpickled.

    Raises :class:`~msmpc.errors.ValidationError` when neither works (cloudpickle not
    installed, or a value cloudpickle cannot carry either).
    """
    import pickle

    try:
        pickle.dumps(value)
        return value
    except (pickle.PicklingError, AttributeError, TypeError) as exc:
        first = exc
    try:
        import cloudpickle
    except ImportError:
        raise ValidationError(
            f"{name} must be picklable to run on worker processes or a Dask cluster "
            f"({first}): install cloudpickle (pip install 'msmpc[parallel]') to send "
            "lambdas and closures, or use a module-level function or functools.partial"
        ) from first
    if not callable(value):
        raise ValidationError(f"{name} cannot be sent to a worker process ({first})") from first
    try:
        return CloudPickled(cloudpickle.dumps(value))
    except Exception as exc:  # cloudpickle's own failure: whatever it raises
        raise ValidationError(f"{name} cannot be sent to a worker process ({exc})") from exc


def _check_picklable(refs: dict[str, Any]) -> dict[str, Any]:
    return {name: portable(name, value) for name, value in refs.items()}


def _run_batches(tasks: list, executor: Any, bar: Any) -> list:
    """Results per batch; on Ctrl-C the finished batches are kept (the rest are ``None``)."""
    from ..executors import ordered_map

    def lost(i: int, exc: BaseException) -> list[dict[str, Any]]:
        reason = f"failed: {_worker_failure(exc)}"
        return [{"status": reason}] * len(tasks[i][1])

    parts = ordered_map(_run_batch, tasks, executor, bar, keep_finished=True, on_error=lost)
    if any(part is None for part in parts):
        import sys

        print("[campaign] interrupted: keeping the finished loops", file=sys.stderr)
    return parts


#: Status prefix of a loop lost with the worker process that ran it.
LOST_PREFIX = "failed: the worker running it died"


def _worker_failure(exc: BaseException) -> str:
    """Name why a batch came back without results (a dead worker, or what it raised)."""
    name = type(exc).__name__
    if name in ("BrokenProcessPool", "BrokenExecutor", "KilledWorker"):
        return (
            f"{LOST_PREFIX[len('failed: ') :]} ({name}: {exc}); the finished loops are kept, "
            "re-run the failed ones with result.rerun_failed(...)"
        )
    return f"{name}: {exc}"


def _assemble(rows, loops, steps, seed, settings) -> CampaignResult:
    """Stack the per-loop rows (NaN for failed loops) into a :class:`CampaignResult`."""
    n = len(rows)
    nx = loops[0][1].size
    nu = next((r["u"].shape[1] for r in rows if "u" in r), 1)
    x = np.full((n, steps + 1, nx), np.nan)
    u = np.full((n, steps, nu), np.nan)
    step_time = np.full((n, steps), np.nan)
    stats = {k: np.full(n, np.nan) for k in ("cost", "violation")}
    ints = {k: np.full(n, -1) for k in ("violation_steps", "fallback_steps", "settling_step")}
    for i, r in enumerate(rows):
        if "x" not in r:
            continue
        x[i], u[i], step_time[i] = r["x"], r["u"], r["step_time"]
        for k in stats:
            stats[k][i] = r[k]
        for k in ints:
            ints[k][i] = r[k]
    return CampaignResult(
        x=x, u=u, step_time=step_time, status=tuple(r["status"] for r in rows), seed=seed,
        settings=settings, **stats, **ints,
    )  # fmt: skip


def _summary(c: CampaignResult) -> dict[str, Any]:
    ok = np.array([s == "ok" for s in c.status])
    times = c.step_time[ok].ravel()

    def stat(fn, arr):
        arr = arr[np.isfinite(arr)]
        return float(fn(arr)) if arr.size else float("nan")

    return {
        "loops": c.n,
        "failed": int((~ok).sum()),
        "cost_mean": stat(np.mean, c.cost),
        "cost_max": stat(np.max, c.cost),
        "violation_max": stat(np.max, c.violation),
        "violating_steps": int(c.violation_steps[ok].sum()),
        "fallback_steps": int(c.fallback_steps[ok].sum()),
        "settling_step_median": stat(np.median, c.settling_step[ok].astype(float)),
        "step_time_median": stat(np.median, times),
        "step_time_p95": stat(functools.partial(np.percentile, q=95), times),
        "step_time_max": stat(np.max, times),
    }


# ---- robust-horizon comparison ---------------------------------------------------------------
def tree_size(problem: Any) -> dict[str, int]:
    """Return the scenarios and assembled QP size of a tree problem.

    Keys ``n_scenarios``, ``qp_variables`` and ``qp_constraints`` (equality plus inequality
    rows; simple bounds are not counted).  Used by :func:`compare_robust_horizons` and by
    uccd's robust-horizon study.
    """
    from ..problem.multistage import MultiStageProblem
    from ..qp.assembly import assemble

    if not isinstance(problem, MultiStageProblem):
        raise ValidationError(f"problem must be a MultiStageProblem, got {type(problem).__name__}")
    qp = assemble(problem)
    return {
        "n_scenarios": problem.n_scenarios,
        "qp_variables": qp.n_variables,
        "qp_constraints": qp.n_equalities + qp.n_inequalities,
    }


def _make_mpc(problem: Any, mode: str, initial_input: Any, options: dict | None = None) -> Any:
    from ..control.mpc import MPC

    options = dict(options or {})
    tol = options.pop("feasibility_tol", None)
    ctrl = MPC(problem, mode=mode, on_infeasible="soften", initial_input=initial_input, **options)
    if tol is not None:
        ctrl.feasibility_tol = tol
    return ctrl


def compare_robust_horizons(
    problem: Any,
    robust_horizons: Sequence[Any],
    plants: Sequence[Any],
    x0s: Any,
    steps: int,
    *,
    mode: str = "receding",
    executor: Any = None,
    disturbances: Any = None,
    initial_input: Any = None,
    seed: int = 0,
    x_ref: Any = None,
    u_ref: Any = None,
    reference: Any = None,
    input_reference: Any = None,
    mpc_options: dict[str, Any] | None = None,
) -> ComparisonResult:
    """Run the same campaign for every robust horizon of ``problem`` (module docstring).

    Every setting gets ``MPC(problem.with_options(robust_horizon=r), mode=mode,
    on_infeasible="soften", **mpc_options)`` (``mpc_options``: e.g. ``solver``,
    ``solver_options``; ``feasibility_tol`` sets the controller's certificate tolerance).
    Rows: ``robust_horizon``, ``n_scenarios``, ``qp_variables``, ``qp_constraints``
    (:func:`tree_size`), ``open_loop_objective`` (the tree objective from the first initial state),
    ``cost_mean``, ``cost_max``, ``violation_max``, ``infeasible_steps`` (steps that needed
    the fallback), ``failed`` loops, ``step_time_median`` / ``_p95`` / ``_max`` and the
    median settling step.  A setting the controller cannot run (several scenarios without a
    shared first control: ``None`` or 0) is kept as a row with its ``status``.
    ``x_ref`` / ``u_ref`` drive every loop (:func:`run_closed_loops`; ``reference`` /
    ``input_reference``: their former names).
    """
    from ..control.open_loop import solve

    reference, input_reference = _references(x_ref, reference, u_ref, input_reference)
    options = _checked_mpc_options(mpc_options)
    _check_comparison(problem, robust_horizons)
    x_first = check_finite("x0s", as_array("x0s", x0s)).reshape(-1, problem.nx)[0]
    rows, checked = [], False
    for r in robust_horizons:
        label = r if r is None or isinstance(r, str) else int(r)
        try:
            prob = problem.with_options(robust_horizon=r)
        except MSMPCError as exc:  # e.g. a stagewise tree without a robust horizon
            rows.append({"robust_horizon": label, "status": f"not applicable: {exc}"})
            continue
        row: dict[str, Any] = {"robust_horizon": label, **tree_size(prob)}
        if prob.n_scenarios > 1 and prob.tree.shared_stages < 1:
            note = "not applicable: no shared first control (MPC needs r >= 1)"
            rows.append(row | {"status": note})
            continue
        row["open_loop_objective"] = _open_loop(
            solve, prob, x_first, _first_window(reference, prob.horizon + 1),
            _first_window(input_reference, prob.horizon),
        )  # fmt: skip
        make = functools.partial(_make_mpc, prob, mode, initial_input, options)
        if options and not checked:  # a bad name or value raises here, not in the workers
            make()
            checked = True
        camp = run_closed_loops(
            make, plants, x0s, steps, disturbances=disturbances, executor=executor, seed=seed,
            reference=reference, input_reference=input_reference,
        )  # fmt: skip
        s = camp.summary()
        lost = camp.lost_to_dead_workers
        extra = {"lost_loops": lost} if lost else {}  # loops a dead worker took with it
        rows.append(row | {"status": "ok", "infeasible_steps": s.pop("fallback_steps")} | s
                    | extra)  # fmt: skip
    settings = {"mode": mode, "steps": positive_int("steps", steps), "loops": len(plants),
                "seed": int(seed), "reference": reference is not None}  # fmt: skip
    return ComparisonResult(rows=rows, settings=settings)


def _check_comparison(problem: Any, robust_horizons: Any) -> None:
    """Raise unless ``problem`` is a tree problem and ``robust_horizons`` its valid settings."""
    from ..problem.multistage import MultiStageProblem

    if not isinstance(problem, MultiStageProblem):
        raise ValidationError(f"problem must be a MultiStageProblem, got {type(problem).__name__}")
    if isinstance(robust_horizons, (str, bytes)) or not robust_horizons:
        raise ValidationError("robust_horizons must be a non-empty list, e.g. [1, 2, 'full']")
    for r in robust_horizons:
        integer = isinstance(r, (int, np.integer)) and not isinstance(r, bool)
        if not (r is None or r == "full" or (integer and 0 <= r <= problem.horizon)):
            raise ValidationError(
                f"robust_horizons entries must be None, 'full' or an integer 0..N = "
                f"{problem.horizon}, got {r!r}"
            )


def _checked_mpc_options(options: Any) -> dict[str, Any]:
    """Validate ``mpc_options``' form (MPC checks names and values at the first setting)."""
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise ValidationError(f"mpc_options must be a dict, got {type(options).__name__}")
    reserved = sorted({"mode", "on_infeasible", "initial_input"} & set(options))
    if reserved:
        raise ValidationError(f"mpc_options may not set {reserved}: they are arguments here")
    tol = options.get("feasibility_tol")
    if tol is not None and not (isinstance(tol, (int, float)) and 0 < tol < 1):
        raise ValidationError(f"mpc_options['feasibility_tol'] must be in (0, 1), got {tol!r}")
    return dict(options)


def _open_loop(solve, prob, x0, x_ref=None, u_ref=None) -> float:
    try:
        return float(solve(prob, x0, x_ref=x_ref, u_ref=u_ref).objective)
    except MSMPCError:
        return math.nan


def _first_window(reference: Any, rows: int) -> Any:
    """Return the reference the controller gets at step 0 (as ``closed_loop`` windows it)."""
    from .loop import check_signal, reference_window

    if reference is None:
        return None
    return reference_window(check_signal("reference", reference, None), 0, rows)
