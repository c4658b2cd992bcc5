"""Figures of plans, closed loops and scenario trees (matplotlib is imported lazily here).

Nothing in the engine imports this module; :meth:`Plan.plot` and
:meth:`ClosedLoopResult.plot` import it when called.  Every function returns the
:class:`matplotlib.figure.Figure` and, given ``path``, saves it (format from the suffix).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "plot_campaign",
    "plot_closed_loop",
    "plot_comparison",
    "plot_plan",
    "plot_simulations",
    "plot_tree",
]


def _figure(nrows: int, ncols: int = 1, **kwargs: Any):
    import matplotlib.pyplot as plt

    return plt.subplots(nrows, ncols, squeeze=False, layout="constrained", **kwargs)


def _save(fig, path: Any) -> None:
    if path is not None:
        from .io import atomic_savefig

        atomic_savefig(fig, Path(path), dpi=150)


def plot_plan(
    plan: Any,
    *,
    dt: float | None = None,
    state_labels: list[str] | None = None,
    input_labels: list[str] | None = None,
    time_unit: str = "s",
    path: Any = None,
):
    """Scenario fan: every scenario's predicted states and controls, one panel per signal.

    ``dt`` (the sampling time, in ``time_unit``) puts time on the x axis, else stages.
    """
    S, n1, nx = plan.x.shape
    nu = plan.u.shape[2]
    t = np.arange(n1) * (dt or 1.0)
    xlabel = f"time [{time_unit}]" if dt else "stage k"
    fig, axes = _figure(nx + nu, 1, figsize=(7, 1.9 * (nx + nu)), sharex=True)
    colors = [f"C{s % 10}" for s in range(S)]
    for i in range(nx):
        ax = axes[i, 0]
        for s in range(S):
            ax.plot(
                t,
                plan.x[s, :, i],
                color=colors[s],
                lw=1.2,
                alpha=0.85,
                label=f"scenario {s}" if i == 0 and S <= 10 else None,
            )
        ax.set_ylabel(state_labels[i] if state_labels else f"$x_{{{i + 1}}}$")
        ax.grid(alpha=0.3)
    tu = t[: plan.u.shape[1]]
    for j in range(nu):
        ax = axes[nx + j, 0]
        for s in range(S):
            ax.step(tu, plan.u[s, :, j], where="post", color=colors[s], lw=1.2, alpha=0.85)
        ax.set_ylabel(input_labels[j] if input_labels else f"$u_{{{j + 1}}}$")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel(xlabel)
    fig.suptitle(f"Plan: {S} scenarios, objective {plan.objective:.4g} ({plan.status})")
    if S <= 10:  # below the panels, never over the title
        fig.legend(fontsize="small", ncol=min(S, 5), loc="outside lower center")
    _save(fig, path)
    return fig


def plot_closed_loop(
    result: Any,
    *,
    state_labels: list[str] | None = None,
    input_labels: list[str] | None = None,
    time_unit: str = "s",
    tracked: Any = None,
    path: Any = None,
):
    """Closed-loop states, controls and per-step controller time.

    Parameters
    ----------
    result : ClosedLoopResult
        The run to draw.
    state_labels, input_labels : list of str, optional
        Axis labels (default :math:`x_i`, :math:`u_j`).
    time_unit : str
        Unit of the result's ``dt`` on the time axis (``"h"`` for a model in hours).
    tracked : sequence of int, optional
        States whose reference is drawn; default: those whose reference is not zero
        throughout (an untracked state gets no zero line).
    path : path-like, optional
        Where to save the figure (atomically).

    Notes
    -----
    The first step's time holds the controller's set-up (assembly, factorisations); it is
    marked and annotated, and the time axis is scaled to the later steps.
    """
    steps, nu = result.u.shape
    nx = result.x.shape[1]
    t = np.arange(steps + 1) * (result.dt or 1.0)
    xlabel = f"time [{time_unit}]" if result.dt else "step k"
    fig, axes = _figure(nx + nu + 1, 1, figsize=(7, 1.8 * (nx + nu + 1)), sharex=True)
    _closed_loop_states(axes, result, t, state_labels, tracked)
    for j in range(nu):
        axes[nx + j, 0].step(t[:-1], result.u[:, j], where="post", color="C1")
        axes[nx + j, 0].set_ylabel(input_labels[j] if input_labels else f"$u_{{{j + 1}}}$")
        axes[nx + j, 0].grid(alpha=0.3)
    _step_times(axes[-1, 0], result, t)
    axes[-1, 0].set_xlabel(xlabel)
    _save(fig, path)
    return fig


def _closed_loop_states(axes, result: Any, t: np.ndarray, labels: Any, tracked: Any) -> None:
    """Draw the state panels, the tracked states' references and the disturbance."""
    nx = result.x.shape[1]
    x_ref: Any = getattr(result, "x_ref", None)
    if x_ref is not None and tracked is None:
        tracked = [i for i in range(nx) if np.any(x_ref[:, i] != 0.0)]
    drawn = set(tracked or []) if x_ref is not None else set()
    for i in range(nx):
        axes[i, 0].plot(t, result.x[:, i], color="C0", label="state")
        if i in drawn:
            axes[i, 0].step(
                t[:-1], x_ref[:, i], where="post", color="k", ls="--", lw=0.8, label="reference"
            )
            axes[i, 0].legend(fontsize="small", loc="best")
        axes[i, 0].set_ylabel(labels[i] if labels else f"$x_{{{i + 1}}}$")
        axes[i, 0].grid(alpha=0.3)
    w = getattr(result, "disturbance", None)
    if w is not None:
        twin = axes[nx, 0].twinx()
        twin.step(t[:-1], w[:, 0], where="post", color="C4", lw=0.8, alpha=0.7)
        twin.set_ylabel("disturbance", color="C4")


def _step_times(ax, result: Any, t: np.ndarray) -> None:
    """Draw the time per step: the first (set-up) step marked, the scale the later steps'."""
    ms = 1e3 * result.step_time
    ax.plot(t[1:-1], ms[1:], ".", color="C2", label="controller step")
    if np.all(np.isfinite(result.solve_time)):
        ax.plot(t[1:-1], 1e3 * result.solve_time[1:], ".", color="C3", label="QP solve")
    fb = np.flatnonzero(result.fallback)
    if fb.size:
        ax.plot(t[fb], ms[fb], "x", color="k", label="soft fallback")
    later = ms[1:][np.isfinite(ms[1:])]
    if ms.size and np.isfinite(ms[0]):
        top = 1.3 * float(np.percentile(later, 99)) if later.size else 1.3 * ms[0]
        ax.set_ylim(0.0, max(top, 1e-3))
        ax.plot(t[0], min(ms[0], 0.95 * ax.get_ylim()[1]), "^", color="C2")
        note = f"first step (set-up) {ms[0]:.3g} ms"
        ax.annotate(note, (t[0], 0.95 * ax.get_ylim()[1]), fontsize="small", va="top",
                    xytext=(6, 0), textcoords="offset points")  # fmt: skip
    ax.set_ylabel("time [ms]")
    ax.legend(fontsize="small", loc="lower right")
    ax.grid(alpha=0.3)


def plot_campaign(result: Any, *, percentiles=(5, 50, 95), path: Any = None):
    """Plot a campaign: state and input fans with percentile bands, cost, violation, time."""
    ok = np.array([s == "ok" for s in result.status])
    x, u = result.x[ok], result.u[ok]
    nx, nu = result.x.shape[2], result.u.shape[2]
    fig, axes = _figure(nx + nu + 1, 2, figsize=(10, 1.8 * (nx + nu + 1)))
    lo, mid, hi = percentiles
    for i, (data, label) in enumerate(
        [(x[:, :, j], f"$x_{{{j + 1}}}$") for j in range(nx)]
        + [(u[:, :, j], f"$u_{{{j + 1}}}$") for j in range(nu)]
    ):
        ax = axes[i, 0]
        k = np.arange(data.shape[1])
        if data.size:
            ax.plot(k, data.T, color="C0", lw=0.3, alpha=0.15)
            p = np.percentile(data, [lo, mid, hi], axis=0)
            ax.fill_between(k, p[0], p[2], color="C1", alpha=0.3, label=f"{lo}–{hi} %")
            ax.plot(k, p[1], color="C1", label="median")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize="small", loc="upper right")
    axes[-1, 0].axis("off")
    axes[-2 if nx + nu > 1 else -1, 0].set_xlabel("step k")
    panels = [
        (result.cost[np.isfinite(result.cost)], "closed-loop cost"),
        (result.violation[np.isfinite(result.violation)], "max constraint violation"),
        (1e3 * result.step_time[np.isfinite(result.step_time)], "step time [ms]"),
    ]
    for i, (vals, label) in enumerate(panels):
        ax = axes[i, 1]
        if vals.size:
            ax.hist(vals, bins=min(40, max(5, vals.size // 5)), color=f"C{i + 2}")
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    for ax in axes[len(panels) :, 1]:
        ax.axis("off")
    failed = int((~ok).sum())
    fig.suptitle(f"{result.n} closed loops, {failed} failed")
    _save(fig, path)
    return fig


def plot_simulations(result: Any, *, percentiles=(10, 50, 90), max_lines: int = 200, path=None):
    """Plot a simulation campaign: state fans with percentile bands, final-state histograms.

    Per state, the trajectories over time with the ``percentiles`` band and median (left;
    at most ``max_lines`` plants drawn) and the histogram of its final values (right).
    """
    ok = result.ok
    x, t = result.x[ok], result.t
    nx = result.x.shape[2]
    fig, axes = _figure(nx, 2, figsize=(10, 2.2 * nx))
    lo, mid, hi = percentiles
    step = max(1, x.shape[0] // max_lines)
    for j in range(nx):
        ax, hist = axes[j, 0], axes[j, 1]
        if x.size:
            ax.plot(t, x[::step, :, j].T, color="C0", lw=0.3, alpha=0.15)
            p = np.percentile(x[:, :, j], [lo, mid, hi], axis=0)
            ax.fill_between(t, p[0], p[2], color="C1", alpha=0.3, label=f"{lo}–{hi} %")
            ax.plot(t, p[1], color="C1", label="median")
            final = x[:, -1, j]
            hist.hist(final, bins=min(40, max(5, final.size // 5)), color="C2")
        ax.set_ylabel(f"$x_{{{j + 1}}}$")
        hist.set_xlabel(f"final $x_{{{j + 1}}}$")
        for a in (ax, hist):
            a.grid(alpha=0.3)
    axes[0, 0].legend(fontsize="small", loc="upper right")
    axes[-1, 0].set_xlabel("t")
    fig.suptitle(f"{result.n} plants, {int((~ok).sum())} failed")
    _save(fig, path)
    return fig


#: The panels of :func:`plot_comparison`: the row keys drawn and the panel's title.
COMPARISON_PANELS = (
    (("cost_mean", "cost_max"), "closed-loop cost"),
    (("violation_max",), "largest constraint violation"),
    (("step_time_median", "step_time_p95"), "step time [ms]"),
)

#: Legend words of the comparison rows' keys.
COMPARISON_LABELS = {
    "cost_mean": "mean over plants",
    "cost_max": "worst plant",
    "violation_max": "largest",
    "step_time_median": "median",
    "step_time_p95": "95th percentile",
}


def plot_comparison(result: Any, *, path: Any = None):
    """Closed-loop cost, violation and step time per robust horizon of a comparison."""
    rows = [r for r in result.rows if r.get("status") == "ok"]
    labels = [str(r["robust_horizon"]) for r in rows]
    fig, axes = _figure(1, 3, figsize=(11, 3.2))
    pos = np.arange(len(rows))
    for ax, (keys, title) in zip(axes[0], COMPARISON_PANELS, strict=True):
        for j, key in enumerate(keys):
            vals = np.array([r[key] for r in rows], dtype=float)
            if "time" in key:
                vals = 1e3 * vals
            ax.bar(pos + 0.4 * j, vals, width=0.4, label=COMPARISON_LABELS[key], color=f"C{j}")
        ax.set_xticks(pos + 0.2 * (len(keys) - 1), labels)
        if keys == ("violation_max",):
            top = float(np.nanmax([r["violation_max"] for r in rows], initial=0.0))
            ax.set_ylim(0.0, max(1.1 * top, 1e-6))
            if not top > 0.0:  # say it, instead of an empty panel
                ax.text(0.5, 0.5, "no constraint violated", transform=ax.transAxes,
                        ha="center", va="center")  # fmt: skip
        ax.set_xlabel("robust horizon")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        if len(keys) > 1:  # below the bars, never over them
            ax.legend(fontsize="small", ncol=len(keys), loc="upper center",
                      bbox_to_anchor=(0.5, -0.22))  # fmt: skip
    _save(fig, path)
    return fig


def plot_tree(tree: Any, *, max_stage: int | None = None, path: Any = None):
    """Draw a :class:`~msmpc.problem.ScenarioTree`: nodes by stage, width = scenarios sharing."""
    import networkx as nx

    g = tree.graph
    last = tree.horizon if max_stage is None else min(max_stage, tree.horizon)
    sub = g.subgraph([n for n, d in g.nodes(data=True) if d["stage"] <= last])
    pos = {}
    S = tree.n_scenarios
    for n, d in sub.nodes(data=True):
        scen = d["scenarios"]
        pos[n] = (d["stage"], -(min(scen) + max(scen)) / 2.0)
    sizes = [60 + 240 * len(d["scenarios"]) / S for _, d in sub.nodes(data=True)]
    shared = ["C3" if len(d["scenarios"]) > 1 else "C0" for _, d in sub.nodes(data=True)]
    fig, axes = _figure(1, 1, figsize=(max(5.0, min(2 + 0.6 * last, 12)), min(1.8 + 0.35 * S, 8)))
    ax = axes[0, 0]
    nx.draw_networkx(
        sub,
        pos=pos,
        ax=ax,
        node_size=sizes,
        node_color=shared,
        with_labels=False,
        arrows=False,
        width=0.8,
    )
    ax.set_xlabel("stage k")
    ax.set_yticks([-s for s in range(S)])
    ax.set_yticklabels([f"s={s}" for s in range(S)])
    ax.tick_params(left=True, bottom=True, labelleft=True, labelbottom=True)
    ax.set_title(
        f"{tree.branching} tree, S={S}, robust horizon {tree.shared_stages}\n"
        "red: nodes whose scenarios share the control",
        fontsize=10,
    )
    _save(fig, path)
    return fig
