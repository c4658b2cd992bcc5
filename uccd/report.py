"""Readable tables: our numbers beside the paper's, with absolute and relative differences."""

from __future__ import annotations

from typing import Any

from .paper import PAPER
from .sections import SECTIONS, difference, explain, fmt, markdown

__all__ = ["comparison_rows", "environment_lines", "format_study", "write_report"]


def comparison_rows(data: dict[str, Any]) -> list[tuple[str, Any, Any, str, str]]:
    """Rows (quantity, ours, paper, ``|Δ|``, relative Δ) for every number the paper reports.

    At a design given by ``--mu-k`` (``settings.mu_k_fixed``) nothing was optimised: the
    paper's optimum design and its whole optimisation time are no counterpart of one
    evaluation, so those rows say so instead of a difference or a speed-up.
    """
    paper = data.get("paper", {})
    fixed = (data.get("settings") or {}).get("mu_k_fixed") is not None
    rows = []
    for key in ("objective", "mu_k", "k", "t_switch", "time_s"):
        if key in paper and key in data:
            ours, ref = data[key], paper[key]
            if fixed and key in ("mu_k", "k", "time_s"):
                what = {"mu_k": "given (--mu-k)", "k": "follows from the given mu_k",
                        "time_s": "one evaluation, not a search"}[key]  # fmt: skip
                rows.append((key, ours, ref, "—", what))
                continue
            if key == "time_s":  # a speed-up, not an error
                rows.append((key, ours, ref, "—", f"{ref / ours:.0f}× faster" if ours else "—"))
                continue
            diff = abs(ours - ref) if isinstance(ours, (int, float)) and ours is not None else None
            rel = f"{100 * diff / abs(ref):.2f} %" if diff is not None and ref else "—"
            rows.append((key, ours, ref, difference(diff), rel))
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
    lines += environment_lines(results)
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


#: The packages whose versions the report records (absent ones are reported as such).
RECORDED_PACKAGES = (
    "numpy", "scipy", "piqp", "daqp", "highspy", "qpsolvers", "numba", "networkx", "matplotlib",
)  # fmt: skip


def _blas() -> str:
    import numpy as np

    try:  # numpy >= 1.26 records its build configuration
        blas = np.__config__.CONFIG["Build Dependencies"]["blas"]  # type: ignore[attr-defined]
        return f"{blas.get('name', '?')} {blas.get('version', '')}".strip()
    except (AttributeError, KeyError, TypeError):
        return "not recorded by this numpy"


def _cpu() -> str:
    import os
    import platform

    name = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            name = next(
                (ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")), name
            )
    except OSError:
        pass
    return f"{name}, {os.cpu_count()} logical cores"


def environment_lines(results: dict) -> list[str]:
    """Return the ``## Environment`` section: Python, the packages, BLAS, the machine, perturbation.

    Skipped by :func:`uccd.report_check.report_differences` (it differs between machines by
    design; the numbers above it must not).
    """
    import platform
    from importlib import metadata

    versions = []
    for name in RECORDED_PACKAGES:
        try:
            versions.append(f"{name} {metadata.version(name)}")
        except metadata.PackageNotFoundError:
            versions.append(f"{name} (not installed)")
    lines = [
        "## Environment",
        "",
        f"Python {platform.python_version()} ({platform.python_implementation()}) on "
        f"{platform.platform()}; {_cpu()}.",
        f"Packages: {', '.join(versions)}; BLAS: {_blas()}.",
    ]
    perturbations = {
        json_key: d["settings"]["perturbation"]
        for json_key, d in results.items()
        if d.get("settings", {}).get("perturbation", {}).get("tolerance_scale", 1.0) != 1.0
        or d.get("settings", {}).get("perturbation", {}).get("scan_offset", 0.0) != 0.0
    }
    if perturbations:
        first = next(iter(perturbations.values()))
        lines.append(
            f"**Perturbed run** (`--scan-offset {first['scan_offset']:g} --tolerance-scale "
            f"{first['tolerance_scale']:g}`): a stability check, not the reproduction."
        )
    return [*lines, ""]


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


def _twin(row: dict, rows: list[dict]) -> dict | None:
    """Return the same system and samples under the other sampling, if that row ran."""
    other = "independent" if row["sampling"] == "paper-correlated" else "paper-correlated"
    key = (row["system"], row["samples"], other)
    return next((r for r in rows if (r["system"], r["samples"], r["sampling"]) == key), None)


#: A closed-loop statistic within this relative distance of the paper's counts as reproduced.
REPRODUCED_WITHIN = 0.10


def closed_loop_note(row: dict, paper: dict, rows: list[dict]) -> str:
    """Why a closed-loop row differs from the paper's, from the numbers of both samplings.

    The paper's code draws k, J and ξ2,0 from one random stream; a row is attributed to the
    sampling when the same system under that sampling (its twin) reproduces the paper's σ
    within :data:`REPRODUCED_WITHIN` and this row does not.
    """
    rel = row["std"] / paper["std"] - 1.0
    shape = f"σ {abs(rel):.0%} {'wider' if rel > 0 else 'narrower'} than the paper's"
    twin = _twin(row, rows)
    twin_rel = None if twin is None else twin["std"] / paper["std"] - 1.0
    design = f"design μk {row['mu_k']:.4f}"
    if abs(rel) <= REPRODUCED_WITHIN:
        return f"{design}; μ and σ reproduced (σ within {REPRODUCED_WITHIN:.0%})"
    if row["sampling"] == "independent" and twin_rel is not None \
            and abs(twin_rel) <= REPRODUCED_WITHIN:  # fmt: skip
        own = "" if twin["mu_k"] == row["mu_k"] else " (and the independent MCS design)"
        return (
            f"{design}; {shape}: the sampling — independent draws{own} instead of the "
            f"paper's one stream; with the paper's sampling (design μk {twin['mu_k']:.4f}) "
            f"σ = {twin['std']:.3g}, within {abs(twin_rel):.1%}"
        )
    if twin_rel is not None and abs(twin_rel) > REPRODUCED_WITHIN:
        return f"{design}; {shape} under both samplings (σ {row['std']:.3g} and " + (
            f"{twin['std']:.3g}), so not the sampling; {_envelope_note(row, rows, paper['std'])}"
            if row["system"] == "SE-SYS-100"
            else f"{twin['std']:.3g}) — open"
        )
    return f"{design}; {shape}"


def _envelope_note(row: dict, rows: list[dict], paper_std: float) -> str:
    """SE-SYS-100's σ against references at slightly lower envelope percentiles (measured)."""
    below = [r for r in rows if r["sampling"] == "paper-correlated"
             and r["system"].startswith("SE-SYS-99")]  # fmt: skip
    if not below:
        return "the 100th-percentile reference is the envelope of the extreme samples — open"
    sigmas = [r["std"] for r in below] + [row["std"]]
    inside = min(sigmas) <= paper_std <= max(sigmas)
    listed = ", ".join(f"{r['system'].removeprefix('SE-SYS-')}th {r['std']:.3g}" for r in below)
    return (
        "the reference is the pointwise maximum of the sample controls, set by the extreme "
        f"samples; with the reference at lower envelope percentiles (paper's sampling) σ is "
        f"{listed}: it changes {max(sigmas) / min(sigmas):.1f}× within the envelope's last "
        f"percent, and the paper's {paper_std:g} lies {'inside' if inside else 'outside'} "
        "that range — the paper does not state how it took the maximum, so this row is not "
        "reproducible from its text"
    )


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
            note = closed_loop_note(r, p, d["rows"] + d.get("envelope_rows", []))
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
        *_work_lines(results),
    ]


def _work_lines(results: dict) -> list[str]:
    """How much work a search did: like its time, it moves with where the search evaluates."""
    evaluations = (results.get("msc-wcr") or {}).get("evaluations")
    if evaluations is None:
        return []
    return [f"msc-wcr's outer search evaluated {evaluations} closed loops.", ""]
