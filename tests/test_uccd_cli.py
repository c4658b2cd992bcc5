"""The uccd command end to end on fast settings (JSON contract, figures, bad arguments)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from uccd.cli import main

COMMON = {"study", "objective", "mu_k", "time_s", "settings", "paper"}


def run_cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "uccd.cli", *args], capture_output=True, text=True, timeout=600
    )


@pytest.mark.parametrize(
    "study, extra_keys",
    [
        ("ccd", {"t_switch", "continuous", "mesh_convergence"}),
        ("olmc-wcr", {"per_vertex", "max_min"}),
        ("msc-wcr", {"x_final"}),
        ("olsc-wcr", {"terminal_velocity_bound"}),
        ("robust-horizon", {"rows"}),
        ("uncertainty-scale", {"s_f", "k_s"}),
        (
            "olmc-se-mcs",
            {"std", "t_switch", "n_samples", "sampling", "seed", "paper_correlated", "convergence"},
        ),
        ("olmc-se-gpc", {"std", "t_switch", "grid", "sampling", "seed", "grid_refinement"}),
        ("closed-loop", {"rows", "samples", "seed"}),
    ],
)
def test_reproduce_json_contract(study, extra_keys, tmp_path):
    out = tmp_path / f"{study}.json"
    assert (
        main(
            [
                "reproduce",
                study,
                "--fast",
                "--quiet",
                "--json",
                str(out),
                "--plots",
                str(tmp_path / "fig"),
            ]
        )
        == 0
    )
    data = json.loads(out.read_text())
    assert COMMON | extra_keys <= set(data)
    assert data["study"] == study
    assert {"nt", "discretisation", "solver", "tolerances", "seed"} <= set(data["settings"])
    assert data["objective"] > 0
    assert data["figures"] and all(
        (tmp_path / "fig").joinpath(p.split("/")[-1]).exists() for p in data["figures"]
    )
    if study == "olmc-wcr":
        assert len(data["per_vertex"]) == 8
        assert {"vertex", "mu_k", "objective"} <= set(data["per_vertex"][0])
        assert {"mu_k", "objective"} <= set(data["max_min"])
    if study == "msc-wcr":
        assert len(data["x_final"]) == 2
    if study == "closed-loop":
        assert {"system", "samples", "mean", "std", "t_settle"} <= set(data["rows"][0])
        assert {r["system"] for r in data["rows"]} == {
            "DET-SYS",
            "SE-SYS-10",
            "SE-SYS-50",
            "SE-SYS-90",
            "SE-SYS-100",
            "WCR-SYS",
        }
    if study == "robust-horizon":
        assert {"robust_horizon", "branching", "objective", "mu_k", "time_s"} <= set(
            data["rows"][0]
        )
        assert {r["branching"] for r in data["rows"]} == {"delayed", "stagewise"}
        assert data["open_loop_monotone"] is True


def test_fixed_design_and_readable_table():
    run = run_cli("reproduce", "ccd", "--mu-k", "3.0", "--quiet")
    assert run.returncode == 0, run.stderr
    assert "paper" in run.stdout and "| objective |" in run.stdout
    assert "| mu_k | 3 |" in run.stdout or "| mu_k | 3.0 |" in run.stdout


@pytest.mark.parametrize(
    "args, message",
    [
        (["reproduce", "nonsense"], "invalid choice"),
        (["reproduce", "ccd", "--mu-k", "-1"], "--mu-k must be a finite number > 0"),
        (["reproduce", "ccd", "--mu-k", "abc"], "--mu-k must be a number"),
        (["reproduce", "msc-wcr", "--mu-k", "0.5"], "plant bound"),
        (["reproduce", "ccd", "--workers", "0"], "--workers must be >= 1"),
        (["reproduce", "ccd", "--bogus"], "unrecognized arguments"),
        ([], "required"),
    ],
)
def test_bad_arguments_one_line_exit_2(args, message):
    run = run_cli(*args)
    assert run.returncode == 2
    lines = [ln for ln in run.stderr.strip().splitlines() if ln]
    assert len(lines) == 1 and message in lines[0], run.stderr


@pytest.mark.slow
def test_reproduce_all_fast_writes_report(tmp_path):
    out = tmp_path / "repro"
    assert main(["reproduce", "all", "--fast", "--quiet", "--out", str(out)]) == 0
    report = (out / "REPORT.md").read_text()
    for needle in (
        "Summary table",
        "Closed-loop table",
        "OLMC-SE-gPC",
        "MSC-WCR",
        "explanation",
        "Fast settings",
    ):
        assert needle in report
    assert (out / "json" / "closed-loop.json").exists()
    # every study names the figures it drew; those are the files, each a PNG and a PDF
    studies = [json.loads(f.read_text()) for f in sorted((out / "json").glob("*.json"))]
    named = {Path(path).name for study in studies for path in study["figures"]}
    assert all(study["figures"] for study in studies) and len(studies) == 9
    assert named == {f.name for f in (out / "figures").iterdir()}
    assert {Path(n).stem for n in named if n.endswith(".png")} == {
        Path(n).stem for n in named if n.endswith(".pdf")
    }


def test_reproduce_all_subset_writes_each_study_and_resumes(tmp_path):
    """CI substitute of the slow full run: the same machinery on two studies."""
    out = tmp_path / "repro"
    args = ["reproduce", "all", "--fast", "--only", "ccd,msc-wcr", "--out", str(out)]
    first = run_cli(*args)
    assert first.returncode == 0, first.stderr
    assert (out / "REPORT.md").exists()
    for name in ("ccd", "msc-wcr"):
        data = json.loads((out / "json" / f"{name}.json").read_text())
        assert data["complete"] is True and data["study"] == name
    assert not list(out.rglob(".*.json*")), "temporary files left behind"
    second = run_cli(*args, "--resume")
    assert second.returncode == 0, second.stderr
    assert second.stderr.count("done earlier, skipped") == 2
    assert "REPORT.md" in second.stdout
    # a truncated JSON (an interrupted writer) is not taken as finished
    (out / "json" / "ccd.json").write_text('{"study": "ccd", "settings": {"fast": true}')
    third = run_cli(*args, "--resume", "--quiet")
    assert third.returncode == 0 and json.loads((out / "json" / "ccd.json").read_text())["complete"]


def test_help_lists_all():
    run = run_cli("reproduce", "--help")
    assert run.returncode == 0 and "all" in run.stdout and "--resume" in run.stdout


@pytest.mark.parametrize(
    "make_args, message",
    [
        (lambda p: ["reproduce", "ccd", "--json", str(p)], "is a directory"),
        (lambda p: ["reproduce", "ccd", "--json", ""], "the path is empty"),
        (lambda p: ["reproduce", "ccd", "--json", str(p / "f.txt" / "x.json")], "cannot create"),
        (lambda p: ["reproduce", "ccd", "--plots", str(p / "f.txt")], "not a directory"),
        (lambda p: ["reproduce", "ccd", "--json", "/dev/null"], "not a regular file"),
        (lambda p: ["reproduce", "ccd", "--scheduler", "tcp://127.0.0.1:1"], "cannot reach"),
        (lambda p: ["reproduce", "ccd", "--samples", "100"], "olmc-se-mcs only"),
        (lambda p: ["reproduce", "olmc-se-mcs", "--samples", "5"], "--samples must lie"),
        (lambda p: ["reproduce", "ccd", "--resume"], "apply to 'all' only"),
        (lambda p: ["reproduce", "all", "--only", "ccd,bogus"], "--only takes study names"),
    ],
)
def test_bad_paths_and_scheduler_one_line_exit_2(make_args, message, tmp_path):
    (tmp_path / "f.txt").write_text("a file")
    import time

    t0 = time.perf_counter()
    run = run_cli(*make_args(tmp_path))
    assert run.returncode == 2, run.stderr
    lines = [ln for ln in run.stderr.strip().splitlines() if ln]
    assert len(lines) == 1 and message in lines[0], run.stderr
    assert "Traceback" not in run.stderr
    assert time.perf_counter() - t0 < 15  # an unreachable scheduler fails fast (5 s timeout)


def test_no_solver_banner_on_stdout(tmp_path):
    run = run_cli(
        "reproduce", "olmc-se-gpc", "--fast", "--quiet", "--json", str(tmp_path / "g.json")
    )
    assert run.returncode == 0, run.stderr
    assert run.stdout == "" and "HiGHS" not in run.stderr


def test_resume_names_a_skipped_closed_loop_study_too(capsys):
    """Each study done earlier gets its line, the closed-loop study as well (issue 27)."""
    from uccd.registry import iter_all

    ran = list(iter_all(progress=True, skip={"ccd", "closed-loop"}, only={"ccd", "closed-loop"}))
    err = capsys.readouterr().err
    assert ran == [] and "ccd: done earlier, skipped" in err
    assert "closed-loop: done earlier, skipped" in err


def test_a_given_design_is_not_compared_as_an_optimum_or_a_speed_up():
    """--mu-k evaluates one design: no μk difference, no speed-up against a whole search."""
    from uccd.report import comparison_rows

    data = {"objective": 0.3, "mu_k": 3.3, "time_s": 0.01, "settings": {"mu_k_fixed": 3.3},
            "paper": {"objective": 0.301, "mu_k": 3.326, "time_s": 1.59}}  # fmt: skip
    rows = {r[0]: r for r in comparison_rows(data)}
    assert rows["mu_k"][3:] == ("—", "given (--mu-k)")
    assert rows["time_s"][3:] == ("—", "one evaluation, not a search")
    assert rows["objective"][4] == "0.33 %"  # the objective still compares
    searched = {r[0]: r for r in comparison_rows({**data, "settings": {}})}
    assert searched["time_s"][4] == "159× faster"
