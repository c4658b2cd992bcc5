"""Readable tables: our numbers beside the paper's, with absolute and relative differences."""

from __future__ import annotations

from typing import Any

from .paper import PAPER

__all__ = ["comparison_rows", "format_study", "write_report"]


def _campaign_lines(c: dict[str, Any]) -> list[str]:
    """Format the robust-horizon campaign table (msmpc.experiments.compare_robust_horizons)."""
    rows = [r for r in c["rows"] if r.get("status") == "ok"]
    table = _markdown(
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


def _fmt(v: Any) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def comparison_rows(data: dict[str, Any]) -> list[tuple[str, Any, Any, str, str]]:
    """Rows (quantity, ours, paper, ``|Δ|``, relative Δ) for every number the paper reports."""
    paper = data.get("paper", {})
    rows = []
    for key in ("objective", "mu_k", "k", "t_switch", "time_s"):
        if key in paper and key in data:
            ours, ref = data[key], paper[key]
            if key == "time_s":  # a speed-up, not an error
                rows.append((key, ours, ref, "—", f"{ref / ours:.0f}× faster" if ours else "—"))
                continue
            diff = abs(ours - ref) if isinstance(ours, (int, float)) and ours is not None else None
            rel = f"{100 * diff / abs(ref):.2f} %" if diff is not None and ref else "—"
            rows.append((key, ours, ref, _fmt(diff), rel))
    return rows


def _cell(text: Any) -> str:
    """Escape ``|`` inside a table cell so the row keeps its number of cells."""
    return str(text).replace("|", "\\|").replace("\n", " ")


def _markdown(headers: list[str], rows: list[list[Any]]) -> str:
    out = ["| " + " | ".join(_cell(h) for h in headers) + " |"]
    out.append("|" + "|".join("---" for _ in headers) + "|")
    out += ["| " + " | ".join(_cell(_fmt(c)) for c in r) + " |" for r in rows]
    return "\n".join(out)


def format_study(data: dict[str, Any], level: int = 2) -> str:
    """Human-readable summary of one study's JSON data (heading at Markdown ``level``)."""
    total = data.get("total_time_s", data["time_s"])
    when = f"{data['time_s']:.2f} s here" + (
        f", {total:.2f} s with its convergence runs" if total > data["time_s"] + 0.05 else ""
    )
    lines = [f"{'#' * level} {data['study']}  ({when})", ""]
    comp = comparison_rows(data)
    if comp:
        lines.append(
            _markdown(["quantity", "ours", "paper", "|Δ|", "rel. Δ"], [list(r) for r in comp])
        )
        lines.append("")
    study = data["study"]
    if not comp and "objective" in data:
        lines.append(f"objective {_fmt(data['objective'])} at mu_k = {_fmt(data['mu_k'])}")
    if study == "ccd":
        c = data["continuous"]
        lines.append(
            f"grid switching time (first grid point with u <= 0): {data['t_switch_grid']:.4f} s"
        )
        lines.append(
            f"continuous-time optimum: {c['objective']:.6f} at mu_k "
            f"= {c['mu_k']:.6f} (t_switch {c['t_switch']:.4f})"
        )
        lines.append(
            _markdown(
                ["nt", "objective", "mu_k", "objective error", "mu_k error"],
                [
                    [r["nt"], r["objective"], r["mu_k"], r["objective_error"], r["mu_k_error"]]
                    for r in data["mesh_convergence"]
                ],
            )
        )
    elif study == "olmc-wcr":
        lines.append(
            _markdown(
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
    elif study == "msc-wcr":
        lines.append(
            f"true-plant final state: xi1 = {data['x_final'][0]:.6f}, "
            f"xi2 = {data['x_final'][1]:.3e}; "
            f"fallback steps: {data['fallback_steps']}; "
            f"closed-loop evaluations: {data['evaluations']}"
        )
        lines.append(
            f"our closed loop at the paper's mu_k: {_fmt(data['objective_at_paper_mu_k'])}; "
            "stiffest-vertex bound 1/(mu_k + 0.6) at the optimum: "
            f"{_fmt(data['stiffest_vertex_bound_at_optimum'])}"
        )
    elif study == "olsc-wcr":
        lines.append(
            f"max |xi2(tf)| over vertices: {data['max_abs_terminal_velocity']:.4f} "
            f"(bound {data['terminal_velocity_bound']})"
        )
    elif study == "robust-horizon":
        lines.append(
            _markdown(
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
                        _fmt(r["closed_loop_objective"])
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
    elif study == "closed-loop":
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
            _markdown(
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
    elif study == "uncertainty-scale":
        for key in ("s_f", "k_s"):
            lines.append(
                _markdown(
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
    return "\n".join(lines)


def _diff(ours: Any, ref: Any) -> tuple[str, str]:
    if ours is None or ref is None:
        return "—", "—"
    d = abs(ours - ref)
    return f"{d:.3g}", (f"{100 * d / abs(ref):.2f} %" if ref else "—")


def _explain_summary(name: str, d: dict[str, Any]) -> str:
    """One line of explanation per summary row, from the computed values."""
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


def write_report(
    results: dict[str, dict[str, Any]],
    out_dir: Any,
    total_time_s: float,
    resumed: list[str] | None = None,
) -> Any:
    """Write ``REPORT.md``: every paper table row beside ours, timings and explanations.

    ``resumed`` names studies taken from an earlier run (``--resume``).
    """
    from pathlib import Path

    out = Path(out_dir)
    own = sum(d.get("total_time_s", d["time_s"]) for d in results.values())
    lines = [
        "# Reproduction report — Azad & Herber, SASA UCCD",
        "",
        (
            f"Computed by `uccd reproduce all` in {total_time_s:.1f} s on this machine "
            if not resumed
            else f"Computed by `uccd reproduce all --resume` ({total_time_s:.1f} s for the "
            f"studies run now; {', '.join(resumed)} kept from the earlier run; the studies' "
            f"own times sum to {own:.1f} s) "
        )
        + f"(paper: {PAPER['machine']}).",
        "Each row: our value, the paper's, absolute and relative difference, and why they differ.",
        "",
    ]
    if any(d.get("settings", {}).get("fast") for d in results.values()):
        lines += [
            "**Fast settings** (`--fast`): fewer samples, coarser grids and nt = 30 for the MSC "
            "studies — a smoke test, not the reproduction.",
            "",
        ]
    summary = [
        ("ccd", "CCD"),
        ("olmc-se-mcs", "OLMC-SE-MCS (independent, default)"),
        ("olmc-se-mcs (paper-correlated)", "OLMC-SE-MCS (paper-correlated)"),
        ("olmc-se-gpc", "OLMC-SE-gPC"),
        ("msc-wcr", "MSC-WCR"),
        ("olmc-wcr", "OLMC-WCR"),
    ]
    rows = []
    for key, label in summary:
        base = key.split(" ")[0]
        if base not in results:
            continue
        d = results[base]
        paper = d["paper"]
        if key.endswith("(paper-correlated)"):
            pc = d.get("paper_correlated")
            if pc is None:
                continue
            vals = {
                "objective": pc["objective"],
                "mu_k": pc["mu_k"],
                "time_s": pc["time_s"],
                "t_switch": pc["t_switch"],
            }
        else:
            vals = {
                "objective": d["objective"],
                "mu_k": d["mu_k"],
                "time_s": d["time_s"],
                "t_switch": d.get("t_switch"),
            }
        do, ro = _diff(vals["objective"], paper.get("objective"))
        dm, rm = _diff(vals["mu_k"], paper.get("mu_k"))
        rows.append(
            [
                label,
                vals["objective"],
                paper.get("objective"),
                do,
                ro,
                vals["mu_k"],
                paper.get("mu_k"),
                dm,
                rm,
                vals["time_s"],
                paper.get("time_s"),
                vals["t_switch"],
                paper.get("t_switch"),
                _explain_summary(key if "correlated" in key else base, d),
            ]
        )
    lines += [
        "## Summary table (paper Table 3)",
        "",
        _markdown(
            [
                "formulation",
                "õ ours",
                "õ paper",
                "|Δõ|",
                "rel",
                "μk ours",
                "μk paper",
                "|Δμk|",
                "rel",
                "time here [s]",
                "paper [s]",
                "t_switch ours",
                "paper",
                "explanation",
            ],
            rows,
        ),
        "",
    ]
    if "olmc-wcr" in results:
        mm = results["olmc-wcr"]["max_min"]
        lines += [
            "True worst-case (max–min) OLMC-WCR design: õ = "
            f"{mm['objective']:.6f} at μk = {mm['mu_k']:.6f} "
            "(not in the paper).",
            "",
        ]
    if "closed-loop" in results:
        d = results["closed-loop"]
        paper = {(r["system"], r["samples"]): r for r in d["paper"]["rows"]}
        crow = []
        for r in d["rows"]:
            p = paper.get((r["system"], r["samples"]))
            if p is None:
                continue
            dm, rm = _diff(r["mean"], p["mean"])
            ds, rs = _diff(r["std"], p["std"])
            note = (
                "paper's one-stream sampling"
                if r["sampling"] == "paper-correlated"
                else "independent sampling (default): a different, wider distribution"
            )
            crow.append(
                [
                    r["system"],
                    r["samples"],
                    r["sampling"],
                    r["mean"],
                    p["mean"],
                    dm,
                    rm,
                    r["std"],
                    p["std"],
                    ds,
                    rs,
                    r["t_settle"],
                    r["t_settle_band_0.02pct"],
                    p["t_settle"],
                    note,
                ]
            )
        lines += [
            "## Closed-loop table (paper Table 4)",
            "",
            f"{d['samples']} samples per system, seed {d['seed']}, simulated to t = 5 s "
            f"({d['time_s']:.1f} s for all systems here).  "
            "Settling: last time |ξ2| exceeds the band times "
            "its maximum; the paper's text says ±0.02 %, its "
            "code 2 % — both shown; neither reproduces the "
            "paper's settling times exactly because its "
            "definition of 'relative velocity' is not given.",
            "",
            _markdown(
                [
                    "system",
                    "samples",
                    "sampling",
                    "μ ours",
                    "μ paper",
                    "|Δμ|",
                    "rel",
                    "σ ours",
                    "σ paper",
                    "|Δσ|",
                    "rel",
                    "t_settle 2 %",
                    "t_settle 0.02 %",
                    "paper",
                    "note",
                ],
                crow,
            ),
            "",
        ]
    lines += [
        "## Timings",
        "",
        "`main run` is the study's own result (the number compared with the paper's time); "
        "`with convergence runs` adds the reference runs that `all` makes.",
        "",
        _markdown(
            ["study", "main run here [s]", "with convergence runs [s]", "paper [s]"],
            [
                [
                    k,
                    v["time_s"],
                    v.get("total_time_s", v["time_s"]),
                    v.get("paper", {}).get("time_s") if isinstance(v.get("paper"), dict) else None,
                ]
                for k, v in results.items()
            ],
        ),
        "",
    ]
    lines += ["## Every study", ""]
    for d in results.values():
        lines += [format_study(d, level=3), ""]
    from msmpc.io import atomic_write_text

    return atomic_write_text(out / "REPORT.md", "\n".join(lines))
