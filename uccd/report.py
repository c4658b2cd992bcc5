"""Readable tables: our numbers beside the paper's, with absolute and relative differences."""

from __future__ import annotations

from typing import Any

from .paper import PAPER
from .sections import SECTIONS, explain, fmt, markdown

__all__ = ["comparison_rows", "format_study", "write_report"]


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
            rows.append((key, ours, ref, fmt(diff), rel))
    return rows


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
            markdown(["quantity", "ours", "paper", "|Δ|", "rel. Δ"], [list(r) for r in comp])
        )
        lines.append("")
    if not comp and "objective" in data:
        lines.append(f"objective {fmt(data['objective'])} at mu_k = {fmt(data['mu_k'])}")
    section = SECTIONS.get(data["study"])
    if section is not None:
        lines += section(data)
    return "\n".join(lines)


def _diff(ours: Any, ref: Any) -> tuple[str, str]:
    if ours is None or ref is None:
        return "—", "—"
    d = abs(ours - ref)
    return f"{d:.3g}", (f"{100 * d / abs(ref):.2f} %" if ref else "—")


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

    from msmpc.io import atomic_write_text

    lines = _header_lines(results, total_time_s, resumed)
    lines += _summary_lines(results)
    lines += _closed_loop_lines(results)
    lines += _timing_lines(results)
    lines += ["## Every study", ""]
    for d in results.values():
        lines += [format_study(d, level=3), ""]
    return atomic_write_text(Path(out_dir) / "REPORT.md", "\n".join(lines))


def _header_lines(results: dict, total_time_s: float, resumed: list[str] | None) -> list[str]:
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
    return lines


#: The rows of the summary table (paper Table 3): the study's key and the row's label.
SUMMARY_ROWS = (
    ("ccd", "CCD"),
    ("olmc-se-mcs", "OLMC-SE-MCS (independent, default)"),
    ("olmc-se-mcs (paper-correlated)", "OLMC-SE-MCS (paper-correlated)"),
    ("olmc-se-gpc", "OLMC-SE-gPC"),
    ("msc-wcr", "MSC-WCR"),
    ("olmc-wcr", "OLMC-WCR"),
)


def _summary_lines(results: dict) -> list[str]:
    """Return the summary table (paper Table 3) and the true max-min OLMC-WCR design."""
    rows = [r for key, label in SUMMARY_ROWS if (r := _summary_row(results, key, label))]
    lines = [
        "## Summary table (paper Table 3)",
        "",
        markdown(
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
    return lines


def _summary_row(results: dict, key: str, label: str) -> list[Any] | None:
    """One summary row: ours, the paper's, the differences and why (None: not run)."""
    base = key.split(" ")[0]
    if base not in results:
        return None
    d = results[base]
    paper = d["paper"]
    if key.endswith("(paper-correlated)"):
        pc = d.get("paper_correlated")
        if pc is None:
            return None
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
    return [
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
        explain(key if "correlated" in key else base, d),
    ]


def _closed_loop_lines(results: dict) -> list[str]:
    """Return the closed-loop table (paper Table 4), if that study ran."""
    lines: list[str] = []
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
            markdown(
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
    return lines


def _timing_lines(results: dict) -> list[str]:
    """Every study's time here beside the paper's."""
    return [
        "## Timings",
        "",
        "`main run` is the study's own result (the number compared with the paper's time); "
        "`with convergence runs` adds the reference runs that `all` makes.",
        "",
        markdown(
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
