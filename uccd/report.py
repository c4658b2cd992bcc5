"""Readable tables: our numbers beside the paper's, with absolute and relative differences."""

from __future__ import annotations

from typing import Any

__all__ = ["comparison_rows", "format_study"]


def _fmt(v: Any) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def comparison_rows(data: dict[str, Any]) -> list[tuple[str, Any, Any, str, str]]:
    """(quantity, ours, paper, |Δ|, relative Δ) for every number the paper reports."""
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


def _markdown(headers: list[str], rows: list[list[Any]]) -> str:
    out = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    out += ["| " + " | ".join(_fmt(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def format_study(data: dict[str, Any]) -> str:
    """Human-readable summary of one study's JSON data."""
    lines = [f"## {data['study']}  ({data['time_s']:.2f} s here)", ""]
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
                        r["closed_loop_objective"],
                        r["closed_loop_mu_k"],
                        r["closed_loop_fallback_steps"],
                    ]
                    for r in data["rows"]
                ],
            )
        )
        lines.append(f"\nopen-loop objective monotone OLMC → OLSC: {data['open_loop_monotone']}")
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
