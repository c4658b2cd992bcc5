"""Figures of the uccd studies (matplotlib imported inside the functions).

Every function takes a :class:`~uccd.studies.StudyResult` and a directory, writes PNG and PDF
files and returns their paths.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "fig_ccd",
    "fig_closed_loop",
    "fig_msc_wcr",
    "fig_olmc_se_gpc",
    "fig_olmc_se_mcs",
    "fig_olmc_wcr",
    "fig_olsc_wcr",
    "fig_robust_horizon",
    "fig_uncertainty_scale",
]

LABELS = {
    "x1": r"$\xi_1$ (displacement) [rad]",
    "x2": r"$\xi_2$ (velocity) [rad/s]",
    "u": r"$u$ (moment) [N m]",
}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, out: Path, name: str) -> list[str]:
    from msmpc.io import atomic_savefig

    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for ext in ("png", "pdf"):
        p = out / f"{name}.{ext}"
        atomic_savefig(fig, p, dpi=150)
        paths.append(str(p))
    _plt().close(fig)
    return paths


def fig_ccd(result: Any, out: Path) -> list[str]:
    """Draw the CCD design's trajectories into ``out``; returns the written paths."""
    plt = _plt()
    sol = result.artefacts["ccd"].solution
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.2), layout="constrained")
    for ax, y, key in zip(
        axes, [sol.x[:, 0], sol.x[:, 1], sol.u[:, 0]], ["x1", "x2", "u"], strict=True
    ):
        ax.plot(sol.t, y, color="k")
        ax.set_xlabel("time [s]")
        ax.set_ylabel(LABELS[key])
        ax.grid(alpha=0.3)
    axes[2].axvline(
        sol.t_switch, color="C3", ls="--", label=f"$t_{{switch}}$ = {sol.t_switch:.3f} s"
    )
    axes[2].legend(loc="lower left")
    d = result.data
    fig.suptitle(
        rf"Deterministic CCD: $\xi_1(t_f)$ = {d['objective']:.4f} at $\mu_k$ = {d['mu_k']:.4f}"
    )
    paths = _save(fig, out, "ccd_trajectories")
    conv = d["mesh_convergence"]
    fig, ax = plt.subplots(figsize=(5, 3.4), layout="constrained")
    nts = [c["nt"] for c in conv]
    ax.loglog(nts, [abs(c["objective_error"]) for c in conv], "o-", label=r"|objective error|")
    ax.loglog(nts, [abs(c["mu_k_error"]) for c in conv], "s-", label=r"$|\mu_k$ error|")
    ax.set_xlabel("time points $n_t$ (trapezoidal)")
    ax.set_ylabel("error vs continuous optimum")
    ax.grid(alpha=0.3, which="both")
    # the mesh sizes as plain ticks (log-axis minor labels overlap on a short decade range)
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter, NullLocator

    ax.xaxis.set_major_locator(FixedLocator(nts))
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.xaxis.set_minor_locator(NullLocator())
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.legend()
    return paths + _save(fig, out, "ccd_mesh_convergence")


def fig_olmc_wcr(result: Any, out: Path) -> list[str]:
    """Draw the OLMC-WCR vertices' designs into ``out``; returns the written paths."""
    plt = _plt()
    res = result.artefacts["olmc_wcr"]
    d = result.data
    worst = d["worst_vertex"]
    fig = plt.figure(figsize=(13, 3.4), layout="constrained")
    ax0 = fig.add_subplot(1, 4, 1, projection="3d")
    verts = np.array([r["vertex"] for r in d["per_vertex"]])
    is_worst = np.all(np.isclose(verts, worst), axis=1)
    ax0.scatter(verts[~is_worst, 0], verts[~is_worst, 1], verts[~is_worst, 2], color="0.5", s=25)
    ax0.scatter(
        verts[is_worst, 0],
        verts[is_worst, 1],
        verts[is_worst, 2],
        color="C3",
        s=60,
        label="worst vertex",
    )
    ax0.set_xlabel(r"$\Delta k$", labelpad=-2, fontsize=8)
    ax0.set_ylabel(r"$\Delta J$", labelpad=-2, fontsize=8)
    ax0.set_zlabel(r"$\xi_{2,0}$", labelpad=-2, fontsize=8)
    for axis in (ax0.xaxis, ax0.yaxis, ax0.zaxis):  # two ticks per axis: the vertices' values
        axis.set_major_locator(plt.MaxNLocator(2))
    ax0.tick_params(labelsize=7, pad=0)
    ax0.set_title("uncertainty polytope", fontsize=10)
    ax0.legend(loc="upper left", fontsize=8)
    for j, key in enumerate(["x1", "x2", "u"]):
        ax = fig.add_subplot(1, 4, j + 2)
        for sol, w in zip(res.solutions, is_worst, strict=True):
            y = sol.u[:, 0] if key == "u" else sol.x[:, j]
            ax.plot(
                sol.t, y, color="C3" if w else "0.6", lw=2.0 if w else 1.0, zorder=3 if w else 1
            )
        ax.set_xlabel("time [s]")
        ax.set_ylabel(LABELS[key])
        ax.grid(alpha=0.3)
    fig.suptitle(
        f"OLMC-WCR at the 2³ vertices (red: worst, objective {d['objective']:.4f}, "
        f"$\\mu_k$ = {d['mu_k']:.3f}, k = {d['k']:.3f})"
    )
    return _save(fig, out, "olmc_wcr_vertices")


def fig_msc_wcr(result: Any, out: Path) -> list[str]:
    """Draw the MSC-WCR closed loop and its outer loop into ``out``; returns the written paths."""
    plt = _plt()
    res = result.artefacts["msc_wcr"]
    ev = res.evaluation
    cl = ev.result
    N = cl.u.shape[0]
    t = np.linspace(0.0, 1.0, N + 1)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4), layout="constrained")
    plan = ev.first_plan
    for s in range(plan.n_scenarios):
        axes[0].plot(
            t,
            plan.x[s, :, 0],
            color=f"C{s}",
            lw=0.9,
            ls=":",
            label=f"plant {s + 1} prediction (t=0)",
        )
        axes[1].plot(t, plan.x[s, :, 1], color=f"C{s}", lw=0.9, ls=":")
        axes[2].step(t[:-1], plan.u[s, :, 0], where="post", color=f"C{s}", lw=0.9, ls=":")
    axes[0].plot(t, cl.x[:, 0], color="k", lw=2, label="closed loop, true plant")
    axes[1].plot(t, cl.x[:, 1], color="k", lw=2)
    axes[2].step(t[:-1], cl.u[:, 0], where="post", color="k", lw=2)
    for ax, key in zip(axes, ["x1", "x2", "u"], strict=True):
        ax.set_xlabel("time [s]")
        ax.set_ylabel(LABELS[key])
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper left")
    d = result.data
    fig.suptitle(
        f"MSC-WCR (robust horizon 1 step, nt = {N + 1}): objective {d['objective']:.4f} at "
        f"$\\mu_k$ = {d['mu_k']:.4f}"
    )
    paths = _save(fig, out, "msc_wcr_closed_loop")
    paths += _fig_msc_coarse(d["mu_k"], out)
    fig, ax = plt.subplots(figsize=(6, 3.5), layout="constrained")
    hist = np.array(sorted(res.outer.history))
    ax.plot(hist[:, 0], hist[:, 1], ".-", color="C0", label="closed-loop objective")
    ax.axvline(d["mu_k"], color="C3", ls="--", label=rf"optimum $\mu_k$ = {d['mu_k']:.3f}")
    ax.set_xlabel(r"$\mu_k$")
    ax.set_ylabel(r"$\xi_1(t_f) - 100\,\xi_2(t_f)^2$")
    ax.grid(alpha=0.3)
    ax.legend()
    return paths + _save(fig, out, "msc_wcr_outer_scan")


def _fig_msc_coarse(mu_k: float, out: Path) -> list[str]:
    """MSC at nt = 10 (the paper's coarse case) with each plant's prediction per step."""
    from .formulations import MSCEvaluator

    plt = _plt()
    ev = MSCEvaluator(nt=10).evaluate(mu_k, keep_plan=True)
    cl, plan = ev.result, ev.first_plan
    N = cl.u.shape[0]
    t = np.linspace(0.0, 1.0, N + 1)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4), layout="constrained")
    for s in range(plan.n_scenarios):
        axes[0].plot(
            t,
            plan.x[s, :, 0],
            ":",
            color=f"C{s}",
            marker=".",
            label=f"plant {s + 1} prediction (t=0)",
        )
        axes[1].plot(t, plan.x[s, :, 1], ":", color=f"C{s}", marker=".")
        axes[2].step(t[:-1], plan.u[s, :, 0], ":", where="post", color=f"C{s}")
    axes[0].plot(t, cl.x[:, 0], "k-o", ms=3, label="closed loop, true plant")
    axes[1].plot(t, cl.x[:, 1], "k-o", ms=3)
    axes[2].step(t[:-1], cl.u[:, 0], "k", where="post", lw=2)
    for ax, key in zip(axes, ["x1", "x2", "u"], strict=True):
        ax.set_xlabel("time [s]")
        ax.set_ylabel(LABELS[key])
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper left")
    fig.suptitle(
        f"MSC-WCR with nt = 10 at $\\mu_k$ = {mu_k:.3f}: closed-loop objective {ev.objective:.4f}"
    )
    return _save(fig, out, "msc_wcr_closed_loop_nt10")


def fig_robust_horizon(result: Any, out: Path) -> list[str]:
    """Draw the robust-horizon comparison into ``out``; returns the written paths."""
    plt = _plt()
    rows = result.data["rows"]
    delayed = [r for r in rows if r["branching"] == "delayed"]
    labels = [str(r["robust_horizon"]) for r in delayed]
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6), layout="constrained")
    x = np.arange(len(delayed))
    axes[0].plot(
        x, [r["objective"] for r in delayed], "o-", label="open-loop tree (optimal $\\mu_k$)"
    )
    cl = [
        r["closed_loop_objective"] if r["closed_loop_objective"] is not None else np.nan
        for r in delayed
    ]
    axes[0].plot(x, cl, "s-", label="MSC closed loop (optimal $\\mu_k$)")
    for r in rows:
        if r["branching"] == "stagewise" and r["closed_loop_objective"] is not None:
            xi = labels.index(str(r["robust_horizon"]))
            axes[0].plot(xi, r["closed_loop_objective"], "x", color="C3", ms=9)
    axes[0].plot([], [], "x", color="C3", label="stagewise tree, closed loop")
    axes[0].set_xticks(x, labels)
    axes[0].set_xlabel("robust horizon (OLMC → MSC(r) → OLSC)")
    axes[0].set_ylabel(r"objective  $\xi_1(t_f) - 100\,\xi_2(t_f)^2$")
    axes[0].grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[1].plot(x, [r["mu_k"] for r in delayed], "o-", label="open loop")
    axes[1].plot(
        x,
        [r["closed_loop_mu_k"] if r["closed_loop_mu_k"] is not None else np.nan for r in delayed],
        "s-",
        label="closed loop",
    )
    axes[1].set_xticks(x, labels)
    axes[1].set_xlabel("robust horizon")
    axes[1].set_ylabel(r"optimal $\mu_k$")
    axes[1].grid(alpha=0.3)
    axes[1].legend(fontsize=8)
    paths = _save(fig, out, "robust_horizon_tradeoff")
    campaign = result.data.get("campaign")
    if campaign:
        from msmpc.experiments import ComparisonResult
        from msmpc.plotting import plot_comparison

        comparison = ComparisonResult(rows=campaign["rows"], settings=campaign["settings"])
        fig = plot_comparison(comparison)
        fig.suptitle(
            f"robust horizons at the MSC-WCR design $\\mu_k$ = {campaign['design_mu_k']:.3f}, "
            f"{campaign['plants']} sampled true plants"
        )
        paths += _save(fig, out, "robust_horizon_campaign")
    return paths


def fig_uncertainty_scale(result: Any, out: Path) -> list[str]:
    """Draw the uncertainty-scale sweeps into ``out``; returns the written paths."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6), layout="constrained")
    for ax, key, rows in (
        (axes[0], "s_f", result.data["s_f"]),
        (axes[1], "k_s", result.data["k_s"]),
    ):
        xs = [r[key] for r in rows]
        ax.plot(
            xs, [r["objective"] for r in rows], "o-", color="C0", label=r"worst-vertex $\xi_1(t_f)$"
        )
        ax.plot(
            xs,
            [r["max_min_objective"] for r in rows],
            "--",
            color="C0",
            alpha=0.6,
            label="max–min design",
        )
        ax.set_xlabel(r"$s_f$ (σ scale)" if key == "s_f" else r"$k_s$ (set size)")
        ax.set_ylabel(r"objective $\xi_1(t_f)$ [rad]", color="C0")
        ax.grid(alpha=0.3)
        ax2 = ax.twinx()
        ax2.plot(xs, [r["mu_k"] for r in rows], "s-", color="C1", label=r"$\mu_k$ (worst vertex)")
        ax2.set_ylabel(r"$\mu_k$", color="C1")
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        ax.legend(h1 + h2, l1 + l2, fontsize=8, loc="center left")
    return _save(fig, out, "olmc_wcr_uncertainty_scale")


def fig_olsc_wcr(result: Any, out: Path) -> list[str]:
    """Draw the OLSC-WCR plan into ``out``; returns the written paths."""
    plt = _plt()
    plan = result.artefacts["olsc_wcr"].plan
    N = plan.x.shape[1] - 1
    t = np.linspace(0.0, 1.0, N + 1)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.3), layout="constrained")
    for s in range(plan.n_scenarios):
        axes[0].plot(t, plan.x[s, :, 0], color="0.5", lw=1)
        axes[1].plot(t, plan.x[s, :, 1], color="0.5", lw=1)
    axes[2].plot(t[: plan.u.shape[1]], plan.u[0, :, 0], color="k", lw=2)
    for ax, key in zip(axes, ["x1", "x2", "u"], strict=True):
        ax.set_xlabel("time [s]")
        ax.set_ylabel(LABELS[key])
        ax.grid(alpha=0.3)
    # a terminal bound holds at t_f only: drawn there, not as a path constraint
    axes[1].errorbar([t[-1]], [0.0], yerr=[[0.3], [0.3]], color="C3", capsize=6, lw=1.5,
                     fmt="none", label=r"relaxed $|\xi_2(t_f)| \leq 0.3$ (at $t_f$)")  # fmt: skip
    axes[1].legend(fontsize=8)
    d = result.data
    fig.suptitle(
        "OLSC-WCR: one control for all 8 vertices, worst-case "
        f"objective {d['objective']:.4f} at $\\mu_k$ = {d['mu_k']:.3f}"
    )
    return _save(fig, out, "olsc_wcr")


def _fig_se(result: Any, out: Path, name: str, label: str) -> list[str]:
    from .formulations import deterministic_ccd

    plt = _plt()
    bands = result.artefacts["bands"]
    det = deterministic_ccd(100).solution
    t, mean, std = bands["t"], bands["mean"], bands["std"]
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4), layout="constrained")
    det_y = [det.x[:, 0], det.x[:, 1], det.u[:, 0]]
    for j, (ax, key) in enumerate(zip(axes, ["x1", "x2", "u"], strict=True)):
        ax.fill_between(
            t,
            mean[:, j] - std[:, j],
            mean[:, j] + std[:, j],
            color="C0",
            alpha=0.25,
            label=r"mean $\pm\sigma$",
        )
        ax.plot(t, mean[:, j], color="C0", lw=2, label=f"{label} mean")
        ax.plot(det.t, det_y[j], color="k", ls="--", lw=1.2, label="deterministic CCD")
        ax.set_xlabel("time [s]")
        ax.set_ylabel(LABELS[key])
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper left")
    d = result.data
    fig.suptitle(
        f"OLMC-SE ({label}): E[$\\xi_1(t_f)$] = {d['objective']:.4f} at $\\mu_k$ = {d['mu_k']:.3f}"
    )
    return _save(fig, out, name)


def fig_olmc_se_mcs(result: Any, out: Path) -> list[str]:
    """Draw the MCS bands into ``out``; returns the written paths."""
    return _fig_se(result, out, "olmc_se_mcs_bands", f"MCS, {result.data['n_samples']} samples")


def fig_olmc_se_gpc(result: Any, out: Path) -> list[str]:
    """Draw the gPC bands into ``out``; returns the written paths."""
    return _fig_se(result, out, "olmc_se_gpc_bands", f"gPC, {result.data['n_nodes']} nodes")


def fig_closed_loop(result: Any, out: Path) -> list[str]:
    """Draw the closed-loop tracking systems into ``out``; returns the written paths."""
    plt = _plt()
    paths = []
    stats, tasks = result.artefacts["stats"], result.artefacts["tasks"]
    for sampling in ("independent", "paper-correlated"):
        sel = [(t, s) for t, s in zip(tasks, stats, strict=True) if t[2] == sampling]
        fig, axes = plt.subplots(
            len(sel), 2, figsize=(10, 2.1 * len(sel)), layout="constrained", squeeze=False
        )
        for row, (task, st) in enumerate(sel):
            ax = axes[row, 0]
            p10, p50, p90 = st.percentiles_x1
            ax.fill_between(
                st.percentiles_t, p10, p90, color="C0", alpha=0.3, label="10–90th percentile"
            )
            ax.plot(st.percentiles_t, p50, color="C0", lw=1.5, label="50th percentile")
            ax.set_ylabel(r"$\xi_1$ [rad]")
            ax.set_title(f"{task[0]} ({task[1]} samples)", fontsize=9, loc="left")
            ax.grid(alpha=0.3)
            ax = axes[row, 1]
            w = np.full(st.final.size, 1.0 / st.final.size)
            ax.hist(st.final, bins=40, weights=w, color="C1")
            ax.set_ylabel("probability")
            ax.set_title(
                rf"$\xi_1(5)$: μ = {st.mean:.4f}, σ = {st.std:.4f}", fontsize=9, loc="left"
            )
            ax.grid(alpha=0.3)
        axes[0, 0].legend(fontsize=7, loc="lower right")
        axes[-1, 0].set_xlabel("time [s]")
        axes[-1, 1].set_xlabel(r"$\xi_1(t = 5\,s)$ [rad]")
        fig.suptitle(f"Closed-loop tracking systems, {sel[0][1].n} samples, sampling: {sampling}")
        paths += _save(fig, out, f"closed_loop_{sampling.replace('-', '_')}")
    return paths
