"""The report section of every uccd study, and the explanation of its summary row.

One function per study turns its JSON data into Markdown lines (:data:`SECTIONS`); the
summary table's explanations (:func:`explain`) are computed from the same data.  Tables are
written by msmpc's :func:`~msmpc.experiments.tables.markdown_table`.
"""

from __future__ import annotations

import math
from typing import Any

from msmpc.experiments.tables import markdown_table

__all__ = ["SECTIONS", "determined", "difference", "explain", "fmt", "markdown"]


def fmt(v: Any) -> str:
    """Return a report cell's text: None as "—", floats to 6 significant digits."""
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def difference(v: float | None) -> str:
    """Return a difference of two nearly equal numbers to 3 significant digits.

    Six digits of a difference would print the rounding of the numbers it is taken from.
    """
    return "—" if v is None else f"{v:.3g}"


#: What a value prints as when its measured spread leaves no digit of it.
NOT_DETERMINED = "n.d."


def determined(value: float | None, spread: float) -> str:
    """Return ``value`` to the digits a measured ``spread`` leaves determined.

    ``spread > 0`` (near-equal optima that differ by this much) keeps
    ``floor(-log10(spread))`` decimals — the digits that every one of them shares up to a
    rounding of the last — when that is fewer digits than :func:`fmt`'s 6 significant
    ones (which ``spread == 0`` gives); :data:`NOT_DETERMINED` when not one digit after
    the decimal point survives (a spread of 1 or more, or a value that rounds to zero).
    """
    if value is None or not spread > 0:
        return fmt(value)
    decimals = math.floor(-math.log10(spread))
    if decimals < 1:
        return NOT_DETERMINED
    short = f"{value:.{decimals}f}"
    if float(short) == 0.0:
        return NOT_DETERMINED  # not one digit survives the spread
    return short if len(short.lstrip("-0.")) < len(fmt(value).lstrip("-0.")) else fmt(value)


def markdown(headers: list[str], rows: list[list[Any]]) -> str:
    """Return a Markdown table of ``rows`` under ``headers`` (cells by :func:`fmt`)."""
    return markdown_table(rows, headers, fmt=fmt)


def _campaign_lines(c: dict[str, Any]) -> list[str]:
    """Format the robust-horizon campaign table (msmpc.experiments.compare_robust_horizons)."""
    rows = [r for r in c["rows"] if r.get("status") == "ok"]
    table = markdown(
        ["robust horizon", "S", "QP vars", "cost mean", "cost max", "max violation",
         "fallback steps", "median step [ms]"],
        [[r["robust_horizon"], r["n_scenarios"], r["qp_variables"],
          _spread_cell(r["cost_mean"], r.get("cost_mean_spread")),
          _spread_cell(r["cost_max"], r.get("cost_max_spread")), r["violation_max"],
          r["infeasible_steps"], 1e3 * r["step_time_median"]] for r in rows],
    )  # fmt: skip
    return [
        f"\nClosed-loop campaign at the MSC-WCR design to 3 decimals, μk = "
        f"{c['design_mu_k']:.3f} (the design sits on the cliff of its stiffest vertex, where "
        "sampled plants' loops change with designs 1e-8 apart): "
        f"{c['plants']} true plants, (k, J) {c['sampling']} (seed {c['seed']}), by "
        "`msmpc.experiments.compare_robust_horizons`; cost = the problem's expected "
        "-ξ1(tf) + 100 ξ2(tf)² on the realised trajectory (lower is better).\n",
        table,
        *_campaign_spread_note(c, rows),
    ]


def _spread_cell(value: float, spread: float | None) -> str:
    """Return a campaign cost to the digits its measured spread leaves († when fewer than 6)."""
    text = determined(value, spread or 0.0)
    return text if text == fmt(value) else f"{text} †"


def _campaign_spread_note(c: dict[str, Any], rows: list[dict[str, Any]]) -> list[str]:
    """Return the campaign's † note: what moved each cost, measured."""
    measured = [r for r in rows if "cost_mean_spread" in r]
    if not measured or "spread_runs" not in c:
        return []
    parts = [
        f"r = {r['robust_horizon']}: mean {difference(r['cost_mean_spread'])}, max "
        f"{difference(r['cost_max_spread'])}, fallback steps {r['fallback_range'][0]}–"
        f"{r['fallback_range'][1]}"
        for r in measured
    ]
    runs = c["spread_runs"]
    factors = ", ".join(f"×{f:g}" for f in runs["tolerance_factors"])
    return [
        f"\n† printed to the digits that the same campaign with {runs['solver'].upper()} alone "
        f"at tolerances {factors} (certificate tolerance likewise) leaves: the shrinking "
        "loops' degenerate late tails (a terminal-only cost) have many optimal controls, and "
        "which one a solver returns moves a sampled plant's realised cost. Largest change of "
        "each cost over those runs: " + "; ".join(parts)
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
                [
                    r["nt"],
                    r["objective"],
                    r["mu_k"],
                    difference(r["objective_error"]),
                    difference(r["mu_k_error"]),
                ]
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
        f"xi2 = {data['x_final'][1]:.1e} (the design's search stops within 1e-6, which moves "
        "this residual velocity in its third digit); "
        f"fallback steps: {data['fallback_steps']} (the search's work: under Timings)"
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
                    determined(r["mu_k"], 2 * (r.get("mu_k_flat_width") or 0.0)),
                    difference(r["worst_terminal_velocity"]),
                    r["qp_variables"],
                    r["time_s"] + (r["closed_loop_time_s"] or 0.0),
                    *_closed_loop_cells(r),
                ]
                for r in data["rows"]
            ],
        )
    )
    lines.append(f"\nopen-loop objective monotone OLMC → OLSC: {data['open_loop_monotone']}")
    lines += [
        f"\nr = {r['robust_horizon']} ({r['branching']}): the tree of r = "
        f"{r['same_tree_as']['robust_horizon']} ({r['same_tree_as']['branching']}) "
        "(`msmpc.ScenarioTree.same_structure`: every QP the same), its row computed once"
        for r in data["rows"]
        if r.get("same_tree_as")
    ]
    lines.append(
        "\nopen-loop mu_k: to the digits twice its flat width leaves (two runs may stop "
        "anywhere within ± the width of the designs whose objective the certified solves, "
        "accurate to 1e-6 relative, cannot tell from the optimum's — `uccd.studies."
        "flat_width` — and never closer than the search's xatol); closed-loop mu_k likewise "
        "to twice its search's xatol; max|ξ2(tf)| of the open-loop design to 3 digits"
    )
    lines += _undetermined_lines([r for r in data["rows"] if _undetermined(r)])
    lines += _fallback_lines([r for r in data["rows"] if not _undetermined(r)])
    edge = [r for r in data["rows"]
            if r.get("closed_loop_mu_k_at_search_bound") and not _undetermined(r)]  # fmt: skip
    if edge:
        lines.append(
            "\nat the search interval's upper end μk = 8 (the closed loop still improves with "
            "stiffness there, so the row is the best design up to 8, not an interior "
            "optimum): " + ", ".join(f"r = {r['robust_horizon']} ({r['branching']})" for r in edge)
        )
    if data.get("campaign"):
        lines += _campaign_lines(data["campaign"])
    return lines


def _closed_loop_cells(r: dict[str, Any]) -> list[Any]:
    """Closed-loop objective, design and softened steps of a row (each † when undetermined)."""
    stop = 2 * (r.get("closed_loop_xatol") or 0.0)  # two searches stop up to 2 xatol apart
    if not _undetermined(r):
        return [fmt(r["closed_loop_objective"]), determined(r["closed_loop_mu_k"], stop),
                _softened(r)]  # fmt: skip
    objective = determined(r["closed_loop_objective"], _value_spread(r))
    # an objective of which not one digit survives its spread has no determined maximiser
    # either: any design whose objective lies within that spread could be it
    mu_k = (NOT_DETERMINED if objective == NOT_DETERMINED
            else determined(r["closed_loop_mu_k"], max(_mu_k_spread(r), stop)))  # fmt: skip
    # which evaluation softens which step: in the † note
    return [f"{objective} †", f"{mu_k} †", f"{NOT_DETERMINED} †"]


def _undetermined_lines(rows: list[dict[str, Any]]) -> list[str]:
    """Return the † note: why those rows are not determined, with every spread measured."""
    if not rows:
        return []
    return [
        "\n† not determined to 6 digits, so printed to the digits the measured spreads "
        "leave (n.d.: none) and compared by CI's report check to those digits only: the "
        "closed-loop objective has several local maxima within 2 % of its scale among the "
        "designs its search compares (its fine lattice around the best and the refined "
        "maxima; a closed loop whose active sets change from design to design is a sawtooth "
        "of ramps ending in cliffs: spread of their values and designs), or ramps narrower "
        "than the fine lattice's step next to the found design (distinct maxima, separated "
        "by a drop of more than 2 %, among the refinement's evaluations within one step of "
        "it: the lattice cannot rank them, and another run may stop on another; their "
        "spread), or the objective at the found design changes when the inner tolerances "
        "are scaled by 0.1 and 10 (tolerance spread; the softened steps are those of any of "
        "these evaluations): " + "; ".join(_undetermined_detail(r) for r in rows)
    ]


def _undetermined_detail(r: dict[str, Any]) -> str:
    """One row's measured spreads in the † note."""
    soft = r.get("closed_loop_softened_steps") or []
    peaks_mu = _peaks_mu_k_spread(r)
    tops = r.get("closed_loop_bracket_maxima") or []
    value, design = _bracket_spreads(r)
    return (
        f"r = {r['robust_horizon']} ({r['branching']}): maxima spread "
        f"{r.get('closed_loop_spread') or 0.0:.1e} (μk {peaks_mu:.1e}), "
        + (f"{len(tops)} ramps within a fine step, spread {value:.1e} (μk {design:.1e}), "
           if len(tops) > 1 else "")
        + f"tolerance spread {r.get('closed_loop_tolerance_spread') or 0.0:.1e}"
        + (f", softened steps {', '.join(map(str, soft))}" if soft else "")
        + (", best design at the search bound μk = 8"
           if r.get("closed_loop_mu_k_at_search_bound") else "")
    )  # fmt: skip


def _softened(row: dict[str, Any]) -> Any:
    """Softened steps of a row: the range over its base and tolerance-scaled evaluations."""
    counts = row.get("closed_loop_softened_range")
    if counts is None:
        return row.get("closed_loop_fallback_steps")
    return counts[0] if counts[0] == counts[1] else f"{counts[0]}–{counts[1]}"


def _value_spread(row: dict[str, Any]) -> float:
    """Return the largest of a row's maxima spread, tolerance spread and bracket spread."""
    peaks, tol = row.get("closed_loop_spread"), row.get("closed_loop_tolerance_spread")
    return max(peaks or 0.0, tol or 0.0, _bracket_spreads(row)[0])


def _bracket_spreads(row: dict[str, Any]) -> tuple[float, float]:
    """Value and design spread of the distinct maxima within one fine step of the design.

    Two or more (:func:`uccd.outer.bracket_maxima`): ramps narrower than the fine lattice,
    which its search cannot rank; ``(0, 0)`` for one or none.
    """
    tops = row.get("closed_loop_bracket_maxima") or []
    if len(tops) < 2:
        return 0.0, 0.0
    values = [f for _, f in tops] + [row["closed_loop_objective"]]
    designs = [x for x, _ in tops] + [row["closed_loop_mu_k"]]
    return max(values) - min(values), max(designs) - min(designs)


def _undetermined(row: dict[str, Any]) -> bool:
    """Whether a closed-loop row's objective is printed to fewer than 6 digits."""
    value = row.get("closed_loop_objective")
    return value is not None and determined(value, _value_spread(row)) != fmt(value)


def _mu_k_spread(row: dict[str, Any]) -> float:
    """Spread of the designs of a closed loop's near-equal or unranked maxima (0 for one)."""
    return max(_peaks_mu_k_spread(row), _bracket_spreads(row)[1])


def _peaks_mu_k_spread(row: dict[str, Any]) -> float:
    """Spread of the designs of a closed loop's near-equal local maxima (0 for one)."""
    peaks = row.get("closed_loop_local_maxima") or []
    return max(x for x, _ in peaks) - min(x for x, _ in peaks) if len(peaks) > 1 else 0.0


def _fallback_lines(rows: list[dict[str, Any]]) -> list[str]:
    """Return which step of which closed loop was softened (``on_infeasible="soften"``)."""
    cliffs = [r for r in rows if r.get("closed_loop_softened_steps")]
    if not cliffs:
        counted = [r for r in rows if r.get("closed_loop_fallback_steps") is not None]
        return [f"\nsoftened steps at the reported designs: none ({len(counted)} closed loops)"]
    where = "; ".join(
        f"r = {r['robust_horizon']} ({r['branching']}): step "
        + ", ".join(str(k) for k in r["closed_loop_softened_steps"])
        for r in cliffs
    )
    return [
        "\nsoftened steps at the reported designs, over the evaluations with the inner "
        "tolerances ×0.1, ×1 and ×10 (a step whose tree QP is infeasible for the plant's "
        "state is solved again with soft constraints: the loop sits on the cliff where the "
        "terminal bound of a vertex stops being reachable; whether a given evaluation "
        f"crosses it is the solver's rounding): {where}"
    ]


def _closed_loop(data: dict[str, Any]) -> list[str]:
    """Return the closed-loop study's report lines."""
    lines: list[str] = []
    paper = {(r["system"], r["samples"]): r for r in data["paper"]["rows"]}
    table_rows = []
    for r in data["rows"] + data.get("envelope_rows", []):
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


#: Why the OLMC-SE switching times differ (the paper does not define its SE t_switch).
_SE_SWITCH = (
    "t_switch is the probability-weighted mean of each sample's interpolated first +→− "
    "crossing; the paper does not say how it post-processes its SE t_switch (it notes "
    "optimiser by-products in its SE controls), so the 5–8 % difference stays open"
)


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
            f"{pc['objective']:.5f} at {pc['mu_k']:.4f}; {_SE_SWITCH}"
        )
    if name == "olmc-se-mcs (paper-correlated)":
        return (
            "same sampling as the paper's code; differences are Monte Carlo/outer-loop "
            f"tolerance; {_SE_SWITCH}"
        )
    if name == "olmc-se-gpc":
        ref = d["grid_refinement"][-1]
        same_grid = d["grid"] == [10, 10, 10]
        head = (
            "reproduced on the paper's 10^3 grid" if same_grid else f"grid {d['grid']} (paper 10^3)"
        )
        return (
            f"{head}; E is flat in μk, so μk* moves with the grid (q={ref['q']}: "
            f"{ref['objective']:.5f} at {ref['mu_k']:.3f}); {_SE_SWITCH}"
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
            f"per-vertex worst case as in the paper (paper rounds); the paper's table prints "
            f"6.4 in its μk column: the worst vertex's realised stiffness k = μk + Δk (ours "
            f"{d['k']:.4f} at μk {d['mu_k']:.4f}, Δk = {d['k'] - d['mu_k']:+.1f}), so μk is "
            f"compared with 6.4 − 0.6 = 5.8; one design for all vertices (max-min) gives "
            f"{mm['objective']:.5f} at μk {mm['mu_k']:.4f}"
        )
    return ""
