"""The report section of every uccd study, and the explanation of its summary row.

One function per study turns its JSON data into Markdown lines (:data:`SECTIONS`); the
summary table's explanations (:func:`explain`) are computed from the same data.  Tables are
written by msmpc's :func:`~msmpc.experiments.tables.markdown_table`.
"""

from __future__ import annotations

from typing import Any

from msmpc.experiments.tables import markdown_table

__all__ = ["SECTIONS", "explain", "fmt", "markdown"]


def fmt(v: Any) -> str:
    """Return a report cell's text: None as "—", floats to 6 significant digits."""
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def markdown(headers: list[str], rows: list[list[Any]]) -> str:
    """Return a Markdown table of ``rows`` under ``headers`` (cells by :func:`fmt`)."""
    return markdown_table(rows, headers, fmt=fmt)


def _campaign_lines(c: dict[str, Any]) -> list[str]:
    """Format the robust-horizon campaign table (msmpc.experiments.compare_robust_horizons)."""
    rows = [r for r in c["rows"] if r.get("status") == "ok"]
    table = markdown(
        ["robust horizon", "S", "QP vars", "cost mean", "cost max", "max violation",
         "fallback steps", "median step [ms]"],
        [[r["robust_horizon"], r["n_scenarios"], r["qp_variables"], r["cost_mean"],
          r["cost_max"], r["violation_max"], r["infeasible_steps"],
          1e3 * r["step_time_median"]] for r in rows],
    )  # fmt: skip
    return [
        f"\nClosed-loop campaign at the MSC-WCR design μk = {c['design_mu_k']:.4f}: "
        f"{c['plants']} true plants, (k, J) {c['sampling']} (seed {c['seed']}), by "
        "`msmpc.experiments.compare_robust_horizons`; cost = the problem's expected "
        "-ξ1(tf) + 100 ξ2(tf)² on the realised trajectory (lower is better).\n",
        table,
    ]


def _ccd(data: dict[str, Any]) -> list[str]:
    """Return the ccd study's report lines."""
    lines: list[str] = []
    c = data["continuous"]
    lines.append(
        f"grid switching time (first grid point with u <= 0): {data['t_switch_grid']:.4f} s"
    )
    lines.append(
        f"continuous-time optimum: {c['objective']:.6f} at mu_k "
        f"= {c['mu_k']:.6f} (t_switch {c['t_switch']:.4f})"
    )
    lines.append(
        markdown(
            ["nt", "objective", "mu_k", "objective error", "mu_k error"],
            [
                [r["nt"], r["objective"], r["mu_k"], r["objective_error"], r["mu_k_error"]]
                for r in data["mesh_convergence"]
            ],
        )
    )
    return lines


def _olmc_wcr(data: dict[str, Any]) -> list[str]:
    """Return the olmc-wcr study's report lines."""
    lines: list[str] = []
    lines.append(
        markdown(
            ["vertex (Δk, ΔJ, Δξ2,0)", "mu_k", "k", "objective", "t_switch"],
            [
                [
                    tuple(round(v, 3) for v in r["vertex"]),
                    r["mu_k"],
                    r["k"],
                    r["objective"],
                    r["t_switch"],
                ]
                for r in data["per_vertex"]
            ],
        )
    )
    mm = data["max_min"]
    lines.append("")
    lines.append(
        "true max-min design (one mu_k for all vertices): "
        f"objective {mm['objective']:.6f} at mu_k = {mm['mu_k']:.6f}"
    )
    return lines


def _msc_wcr(data: dict[str, Any]) -> list[str]:
    """Return the msc-wcr study's report lines."""
    lines: list[str] = []
    lines.append(
        f"true-plant final state: xi1 = {data['x_final'][0]:.6f}, "
        f"xi2 = {data['x_final'][1]:.3e}; "
        f"fallback steps: {data['fallback_steps']}; "
        f"closed-loop evaluations: {data['evaluations']}"
    )
    lines.append(
        f"our closed loop at the paper's mu_k: {fmt(data['objective_at_paper_mu_k'])}; "
        "stiffest-vertex bound 1/(mu_k + 0.6) at the optimum: "
        f"{fmt(data['stiffest_vertex_bound_at_optimum'])}"
    )
    return lines


def _olsc_wcr(data: dict[str, Any]) -> list[str]:
    """Return the olsc-wcr study's report lines."""
    lines: list[str] = []
    lines.append(
        f"max |xi2(tf)| over vertices: {data['max_abs_terminal_velocity']:.4f} "
        f"(bound {data['terminal_velocity_bound']})"
    )
    return lines


def _robust_horizon(data: dict[str, Any]) -> list[str]:
    """Return the robust-horizon study's report lines."""
    lines: list[str] = []
    lines.append(
        markdown(
            [
                "robust horizon",
                "branching",
                "S",
                "open-loop obj.",
                "mu_k",
                "max|ξ2(tf)|",
                "QP vars",
                "time [s]",
                "closed-loop obj.",
                "closed-loop mu_k",
                "fallbacks",
            ],
            [
                [
                    r["robust_horizon"],
                    r["branching"],
                    r["scenarios"],
                    r["objective"],
                    r["mu_k"],
                    r["worst_terminal_velocity"],
                    r["qp_variables"],
                    r["time_s"] + (r["closed_loop_time_s"] or 0.0),
                    fmt(r["closed_loop_objective"])
                    + (" †" if r.get("closed_loop_multimodal") else ""),
                    r["closed_loop_mu_k"],
                    r["closed_loop_fallback_steps"],
                ]
                for r in data["rows"]
            ],
        )
    )
    lines.append(f"\nopen-loop objective monotone OLMC → OLSC: {data['open_loop_monotone']}")
    multi = [r for r in data["rows"] if r.get("closed_loop_multimodal")]
    if multi:
        lines.append(
            "\n† platform-dependent: the closed-loop objective has several local maxima "
            "within 2 % of the best among the outer loop's evaluations, so the one it "
            "converges to can change with BLAS/platform rounding; spread of those maxima: "
            + ", ".join(
                f"r = {r['robust_horizon']} ({r['branching']}): {r['closed_loop_spread']:.2e}"
                for r in multi
            )
        )
    if data.get("campaign"):
        lines += _campaign_lines(data["campaign"])
    return lines


def _closed_loop(data: dict[str, Any]) -> list[str]:
    """Return the closed-loop study's report lines."""
    lines: list[str] = []
    paper = {(r["system"], r["samples"]): r for r in data["paper"]["rows"]}
    table_rows = []
    for r in data["rows"]:
        p = paper.get((r["system"], r["samples"]), {})
        table_rows.append(
            [
                r["system"],
                r["samples"],
                r["sampling"],
                r["mean"],
                p.get("mean"),
                r["std"],
                p.get("std"),
                r["t_settle"],
                r["t_settle_band_0.02pct"],
                p.get("t_settle"),
            ]
        )
    lines.append(
        markdown(
            [
                "system",
                "samples",
                "sampling",
                "mean ξ1(5)",
                "paper",
                "σ",
                "paper σ",
                "t_settle (2 %)",
                "t_settle (0.02 %)",
                "paper t_settle",
            ],
            table_rows,
        )
    )
    return lines


def _uncertainty_scale(data: dict[str, Any]) -> list[str]:
    """Return the uncertainty-scale study's report lines."""
    lines: list[str] = []
    for key in ("s_f", "k_s"):
        lines.append(
            markdown(
                [key, "objective", "mu_k", "k", "max-min objective", "max-min mu_k"],
                [
                    [
                        r[key],
                        r["objective"],
                        r["mu_k"],
                        r["k"],
                        r["max_min_objective"],
                        r["max_min_mu_k"],
                    ]
                    for r in data[key]
                ],
            )
        )
        lines.append("")
    return lines


SECTIONS = {
    "ccd": _ccd,
    "olmc-wcr": _olmc_wcr,
    "msc-wcr": _msc_wcr,
    "olsc-wcr": _olsc_wcr,
    "robust-horizon": _robust_horizon,
    "closed-loop": _closed_loop,
    "uncertainty-scale": _uncertainty_scale,
}


def explain(name: str, d: dict[str, Any]) -> str:
    """Return the explanation of the summary row ``name`` from its study's data ``d``."""
    if name == "ccd":
        c = d["continuous"]
        return (
            f"agrees to the paper's 3 printed digits; TR nt=100 vs continuous optimum "
            f"{c['objective']:.6f} at {c['mu_k']:.5f} (mesh "
            f"error {d['objective'] - c['objective']:.1e}); "
            f"paper t_switch is the first grid point with u <= 0 ({d['t_switch_grid']:.4f})"
        )
    if name == "olmc-se-mcs":
        pc = d.get("paper_correlated")
        if pc is None:
            return f"{d['sampling']} sampling; run with --convergence for the paper-correlated row"
        return (
            "default independent sampling gives μk "
            f"{d['mu_k']:.3f}; the paper's row is reproduced with "
            "its one-stream sampling (`paper-correlated`): "
            f"{pc['objective']:.5f} at {pc['mu_k']:.4f}"
        )
    if name == "olmc-se-mcs (paper-correlated)":
        return "same sampling as the paper's code; differences are Monte Carlo/outer-loop tolerance"
    if name == "olmc-se-gpc":
        ref = d["grid_refinement"][-1]
        same_grid = d["grid"] == [10, 10, 10]
        head = (
            "reproduced on the paper's 10^3 grid" if same_grid else f"grid {d['grid']} (paper 10^3)"
        )
        return (
            f"{head}; E is flat in μk, so μk* moves with the grid (q={ref['q']}: "
            f"{ref['objective']:.5f} at {ref['mu_k']:.3f}); "
            "the paper's t_switch definition is unknown"
        )
    if name == "msc-wcr":
        return (
            "exact QP solves vs the paper's inexact MPC (our loop "
            f"at its μk: {d['objective_at_paper_mu_k']:.4f}); "
            f"our outer loop reaches the cliff where ξ1(tf) meets the stiffest vertex bound "
            f"{d['stiffest_vertex_bound_at_optimum']:.5f}"
        )
    if name == "olmc-wcr":
        mm = d["max_min"]
        return (
            f"per-vertex worst case as in the paper (paper rounds); one design for all vertices "
            f"(max-min) gives {mm['objective']:.5f} at μk {mm['mu_k']:.4f}"
        )
    return ""
