"""The benchmark scripts keep working (tiny settings; timings are not asserted)."""

import json
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def run_benchmark(script, tmp_path, *args):
    """Run ``benchmarks/script`` with ``args`` and ``--json``; return the parsed JSON."""
    out = tmp_path / f"{script}.json"
    run = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / script), *args, "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    return json.loads(out.read_text())


def test_tree_qp_benchmark_tiny(tmp_path):
    data = run_benchmark("tree_qp.py", tmp_path, "--tiny", "--repeat", "1")
    assert data["rows"][0]["variables"] == 128 and "machine" in data


def test_closed_loop_benchmark_short(tmp_path):
    data = run_benchmark("sasa_closed_loop.py", tmp_path, "--repeat", "1", "--horizon", "20")
    assert data["result"]["max_state_diff_vs_naive"] < 1e-6


def test_se_scaling_benchmark_tiny(tmp_path):
    rows = run_benchmark("se_scaling.py", tmp_path, "--samples", "200", "--repeat", "1")["rows"]
    assert {r["executor"] for r in rows} >= {"in-process", "local processes"}


def test_uccd_studies_benchmark_fast(tmp_path):
    data = run_benchmark("uccd_studies.py", tmp_path, "--fast", "--repeat", "1")
    assert len(data["rows"]) == 4


def test_scaling_benchmark_tiny(tmp_path):
    tables = run_benchmark("scaling.py", tmp_path, "--tiny")["tables"]
    rows = tables["sizes"]
    assert [r["S"] for r in rows] == [4, 16] and all(r["peak_rss_mb"] > 0 for r in rows)
    chain, star = tables["coupling"]
    assert (chain["coupling"], star["coupling"]) == ("chain", "star")
    assert chain["status"] == star["status"] == "optimal"
    assert chain["variables"] == star["variables"] and chain["peak_rss_mb"] > 0


def test_small_problems_benchmark_nominal(tmp_path):
    rows = run_benchmark("small_problems.py", tmp_path, "--table", "nominal", "--repeat", "1")
    rows = rows["tables"]["nominal"]
    assert [r["path"] for r in rows] == ["daqp"] * 3  # auto condenses the nominal set
    assert all(r["max_state_diff"] <= 1e-6 for r in rows)  # floor, auto, PIQP: one loop


def test_campaigns_benchmark_tiny(tmp_path):
    rows = run_benchmark("campaigns.py", tmp_path, "--tiny")["rows"]
    assert {r["runner"].split(",")[0] for r in rows} == {"bare closed_loop", "campaign"}
    assert all(r["loops"] in (4, 8) for r in rows)


def test_simulations_benchmark_tiny(tmp_path):
    rows = run_benchmark("simulations.py", tmp_path, "--tiny")["rows"]  # asserts bitwise inside
    runners = [r["runner"] for r in rows]
    assert runners[0] == "direct simulate_tracking" and len(runners) == 6
    assert all(r["seconds"] > 0 for r in rows if "not installed" not in r["runner"])


def test_nonlinear_benchmark_short(tmp_path):
    data = run_benchmark("nonlinear.py", tmp_path, "--steps", "3", "--repeat", "1")
    tools = {r["tool"] for r in data["rows"]}
    assert tools == {"msmpc SQP", "msmpc SQP k=3", "msmpc RTI colloc.", "msmpc SL", "msmpc LTI",
                     "do-mpc", "do-mpc, IPOPT 1e-12"}  # fmt: skip
    assert all(r["cost"] > 0 for r in data["rows"]) and len(data["breakdown"]) == 2
    sqp = [r for r in data["rows"] if r["tool"] == "msmpc SQP"]
    assert all(r["sqp_converged"] and abs(r["cost_vs_nlp"]) < 1e-5 for r in sqp)


def test_units_certificate_benchmark_tiny(tmp_path):
    data = run_benchmark("units_certificate.py", tmp_path, "--trees", "3")
    rows = {r["path"]: r for r in data["rows"]}
    assert rows["solve piqp"]["optimal"] > 0 and all(r["wrong"] == 0 for r in rows.values())


def test_small_problems_breakdown_table(tmp_path):
    rows = run_benchmark("small_problems.py", tmp_path, "--table", "breakdown", "--repeat", "1")
    rows = rows["tables"]["breakdown"]
    assert rows and all(r["n_w"] and r["solve_us"] > 0 for r in rows)


def test_cold_start_benchmark_one_case(tmp_path):
    # old = a worktree of HEAD, new = this checkout: both import their own msmpc (checked)
    data = run_benchmark("cold_start.py", tmp_path, "--base", "HEAD", "--cases",
                         "oscillating-r1", "--repeat", "1")  # fmt: skip
    rows = data["rows"]
    assert [r["commit"] for r in rows] == ["old", "new"]
    assert all(r["first_loop_s"] >= r["first_step_s"] > 0 and r["steps"] == 50 for r in rows)


def test_small_problems_peers_table(tmp_path):
    rows = run_benchmark("small_problems.py", tmp_path, "--table", "peers", "--repeat", "1")
    rows = rows["tables"]["peers"]
    assert len(rows) == 4 and all(r["path"] == "daqp" for r in rows)
    assert all(r["max_state_diff"] <= 1e-6 for r in rows)  # auto gives the floor's loop


def test_reproduction_stability_compares_earlier_runs(tmp_path):
    """--only with no name runs nothing: the script compares the variants' earlier reports."""
    report = (
        "# R\n\nComputed by `uccd reproduce all` in 1.0 s.\n\n| a | b |\n|---|---|\n| x | {} |\n"
    )
    for name, value in (("as_is", "0.25"), ("tolerances_x0.1", "0.25"), ("tolerances_x10", "0.27")):
        (tmp_path / "runs" / name).mkdir(parents=True)
        (tmp_path / "runs" / name / "REPORT.md").write_text(report.format(value))
    md = tmp_path / "stability.md"
    data = run_benchmark("reproduction_stability.py", tmp_path, "--out", str(tmp_path / "runs"),
                         "--only", "", "--markdown", str(md))  # fmt: skip
    runs = {r["name"]: r for r in data["runs"]}
    assert set(runs) == {"as is", "tolerances x0.1", "tolerances x10"}  # no offset run: left out
    assert runs["tolerances x0.1"]["differences"] == []
    assert len(runs["tolerances x10"]["differences"]) == 1
    assert "| tolerances x10 | 0 | 10 | 1 | earlier run |" in md.read_text()


def test_mhe_benchmark_short(tmp_path):
    rows = run_benchmark("mhe_vs_dompc.py", tmp_path, "--steps", "12")["rows"]
    assert [r["tool"] for r in rows] == ["msmpc MHE", "do-mpc, IPOPT 1e-12", "do-mpc"]
    assert rows[0]["max_state_diff"] < 1e-7 and rows[0]["step_ms_median"] > 0


def test_tree_solver_certificate_table(tmp_path):
    pytest.importorskip("numba")
    rows = run_benchmark("tree_solver.py", tmp_path, "--table", "certificate", "--repeat", "1")
    rows = rows["certificate"]
    assert [r["S"] for r in rows] == [9, 9, 27, 81, 81, 243]
    assert all(r["diff"] <= 1e-12 and r["compiled_ms"] > 0 for r in rows)


def test_tree_solver_loop_table_alternates_rounds(tmp_path):
    pytest.importorskip("numba")
    data = run_benchmark("tree_solver.py", tmp_path, "--table", "loop", "--steps", "3",
                         "--rounds", "2")  # fmt: skip
    rows = data["loop"]
    assert [(r["S"], r["solver"]) for r in rows] == [
        (s, b) for s in (9, 81) for b in ("tree", "piqp", "auto")
    ]
    for r in rows:
        assert r["speedup_lo"] <= r["speedup"] <= r["speedup_hi"] and r["median_ms"] > 0
        assert r["dx"] <= 1e-6  # the same closed loop as PIQP's


def test_polish_benchmark_one_design(tmp_path):
    data = run_benchmark("polish.py", tmp_path, "--designs", "1", "--rounds", "1")
    assert data["polish"][0]["same"] and data["evaluation"][0]["same"]
    assert data["polish"][0]["polishes"] > 0


def test_tree_kernel_c_benchmark(tmp_path):
    import shutil

    pytest.importorskip("numba")
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler")
    rows = run_benchmark("tree_kernel_c.py", tmp_path, "--repeat", "2")["rows"]
    assert [r["S"] for r in rows] == [9, 81]
    assert all(r["diff"] < 1e-12 and r["c_ms"] > 0 for r in rows)  # the same factorisation
