"""The benchmark scripts keep working (tiny settings; timings are not asserted)."""

import json
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_tree_qp_benchmark_tiny(tmp_path):
    out = tmp_path / "tree_qp.json"
    run = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "tree_qp.py"),
            "--tiny",
            "--repeat",
            "1",
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    data = json.loads(out.read_text())
    assert data["rows"][0]["variables"] == 128 and "machine" in data


def test_closed_loop_benchmark_short(tmp_path):
    out = tmp_path / "cl.json"
    run = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "sasa_closed_loop.py"),
            "--repeat",
            "1",
            "--horizon",
            "20",
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    data = json.loads(out.read_text())
    assert data["result"]["max_state_diff_vs_naive"] < 1e-6


def test_se_scaling_benchmark_tiny(tmp_path):
    out = tmp_path / "se.json"
    run = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "se_scaling.py"),
            "--samples",
            "200",
            "--repeat",
            "1",
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    rows = json.loads(out.read_text())["rows"]
    assert {r["executor"] for r in rows} >= {"in-process", "local processes"}


def test_uccd_studies_benchmark_fast(tmp_path):
    out = tmp_path / "u.json"
    run = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "uccd_studies.py"),
            "--fast",
            "--repeat",
            "1",
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    assert len(json.loads(out.read_text())["rows"]) == 4


def test_scaling_benchmark_tiny(tmp_path):
    out = tmp_path / "scaling.json"
    run = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "scaling.py"), "--tiny", "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    rows = json.loads(out.read_text())["rows"]
    assert [r["S"] for r in rows] == [4, 16] and all(r["peak_rss_mb"] > 0 for r in rows)
