"""Issue 26: outer searches that find the global optimum, perturbation runs, the report check."""

import math
import os
from pathlib import Path

import numpy as np
import pytest

import msmpc
from uccd.cli import main
from uccd.outer import (
    Lattice,
    OuterResult,
    bracket_maxima,
    maximize_scalar,
    scan_grid,
    scan_maxima,
)
from uccd.perturbation import (
    ENV_SCAN_OFFSET,
    ENV_TOLERANCE_SCALE,
    Perturbation,
    applied,
    current,
)
from uccd.report import environment_lines
from uccd.report_check import MASK, masked_lines, report_differences

ROOT = Path(__file__).resolve().parents[1]


def two_near_equal_peaks(x: float) -> float:
    """A narrower global maximum (1.0 at 3.1) beside a broader lower one (0.999 at 1.0).

    A scan step of 0.5 sees both (each is a local maximum of every such scan).
    """
    return max(0.999 - 0.3 * (x - 1.0) ** 2, 1.0 - 4.0 * (x - 3.1) ** 2)


def test_refining_several_scan_maxima_finds_the_narrow_global_one():
    # the coarse scan sees the broad peak higher than the narrow one's nearest grid point
    grid = scan_grid(0.0, 4.0, 9)
    vals = np.array([two_near_equal_peaks(x) for x in grid])
    assert grid[np.argmax(vals)] == pytest.approx(1.0)
    one = maximize_scalar(two_near_equal_peaks, 0.0, 4.0, n_scan=9, n_refine=1, xatol=1e-9)
    assert one.x == pytest.approx(1.0, abs=1e-6)  # refining only the best cell is trapped
    best = maximize_scalar(two_near_equal_peaks, 0.0, 4.0, n_scan=9, n_refine=3, xatol=1e-9)
    assert best.x == pytest.approx(3.1, abs=1e-6) and best.f == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("offset", [0.0, 0.25, 0.5, 0.75])
def test_the_optimum_does_not_move_with_the_scan_offset(offset):
    res = maximize_scalar(two_near_equal_peaks, 0.0, 4.0, n_scan=9, xatol=1e-9,
                          scan_offset=offset)  # fmt: skip
    assert res.x == pytest.approx(3.1, abs=1e-6)
    assert res.scan_x[0] == 0.0 and res.scan_x[-1] == 4.0  # the bounds, whatever the offset
    assert res.scan_x[1] == pytest.approx(offset * 0.5 if offset else 0.5)


@pytest.mark.parametrize("offset", [0.0, 0.25, 0.5, 0.75])
def test_an_optimum_on_a_bound_is_found_on_every_offset_grid(offset):
    def f(x: float) -> float:  # the global maximum at the lower bound, a broad one at 3
        return max(1.0 - 10.0 * x, 0.5 - (x - 3.0) ** 2)

    res = maximize_scalar(f, 0.0, 4.0, n_scan=9, xatol=1e-9, scan_offset=offset)
    assert res.x == 0.0 and res.f == 1.0


def random_sawtooth(seed: int):
    """Ramps 0.125–0.4 wide, each rising at 0.07 to a cliff — the MSC closed loops' shape.

    The cliffs' values lie on a broad peak at 3.5 with ±0.01 of seeded noise (measured on
    the r = 10 and 25 closed loops at a step of 0.025: ramps of that width and slope, maxima
    within 1 % of each other).  Returns the function, the best cliff and its value.
    """
    rng = np.random.default_rng(seed)
    cliffs = np.cumsum(rng.uniform(0.125, 0.4, 60))
    cliffs = np.append(cliffs[cliffs < 8.0], 8.0)
    tops = 0.2 - 0.02 * np.abs(cliffs - 3.5) + rng.uniform(-0.01, 0.01, cliffs.size)

    def f(x: float) -> float:
        k = min(int(np.searchsorted(cliffs, x)), cliffs.size - 1)  # the ramp (c_{k-1}, c_k]
        return float(tops[k] - 0.07 * (cliffs[k] - x))

    return f, float(cliffs[np.argmax(tops)]), float(tops.max())


SAWTOOTH_LATTICE = Lattice(step=0.05, window=0.64, snap=2e-4)
OFFSETS = (0.0, 0.25, 0.5, 0.75)


def test_a_lattice_search_reports_one_design_whatever_the_scan_offset():
    # the refinement of the scan's maxima moves with the offset on most of these sawtooths;
    # on the absolute lattices the same design (bit for bit) on all but one of 40, and the
    # global maximum (to the snap lattice) in all but one of the 160 searches
    moved, same, found = 0, 0, 0
    for seed in range(40):
        f, _cliff, top = random_sawtooth(seed)
        plain = {round(maximize_scalar(f, 0.6, 8.0, n_scan=24, xatol=2e-4, scan_offset=o).x, 3)
                 for o in OFFSETS}  # fmt: skip
        res = [maximize_scalar(f, 0.6, 8.0, n_scan=24, n_refine=2, scan_offset=o,
                               lattice=SAWTOOTH_LATTICE) for o in OFFSETS]  # fmt: skip
        moved += len(plain) > 1
        same += len({(r.x, r.f) for r in res}) == 1
        found += sum(r.f >= top - 0.07 * 2e-4 - 1e-12 for r in res)
        for r in res:  # a design on the snap lattice, its neighbours there no better
            assert r.x == round(round(r.x / 2e-4) * 2e-4, 12)
            assert f(r.x) == r.f and f(r.x - 2e-4) <= r.f and f(r.x + 2e-4) <= r.f
    assert moved == 28 and same >= 39 and found >= 159  # 95 evaluations a search, 79 before


def test_a_lattice_search_refines_the_window_and_records_it():
    f, cliff, _top = random_sawtooth(3)
    res = maximize_scalar(f, 0.6, 8.0, n_scan=24, n_refine=2, lattice=SAWTOOTH_LATTICE)
    xs = [x for x, _ in res.window]
    assert xs == sorted(xs) and max(xs) - min(xs) <= 2 * 0.64 + 1e-12
    assert all(x == round(round(x / 0.05) * 0.05, 12) for x in xs)  # the fine lattice
    assert len(res.refined) == 2 and (res.x, res.f) == max(res.refined, key=lambda c: c[1])
    assert abs(res.x - cliff) <= 2e-4 and res.f == f(res.x)
    assert dict(res.history)[res.x] == res.f  # every evaluation is in the history


def narrow_sawtooth(seed: int):
    """Ramps 0.002–0.008 wide rising at 10 to their cliffs: features the fine lattice misses.

    The r = 90 and "full" closed loops next to μk = 8, measured 2026-12-24: values jump by
    5e-3 between designs 3e-5 apart and their tops lie 4e-3 apart within 0.01 of μk.
    """
    rng = np.random.default_rng(seed)
    cliffs = np.cumsum(rng.uniform(0.002, 0.008, 4000))
    cliffs = np.append(cliffs[cliffs < 8.0], 8.0)
    tops = 0.2 - 0.02 * np.abs(cliffs - 3.5) + rng.uniform(-0.01, 0.01, cliffs.size)

    def f(x: float) -> float:
        k = min(int(np.searchsorted(cliffs, x)), cliffs.size - 1)
        return float(tops[k] - 10.0 * (cliffs[k] - x))

    return f


def test_ramps_narrower_than_the_fine_lattice_are_measured_not_ranked():
    # ramps the lattice resolves: one maximum within a fine step of the design, every seed
    for seed in range(40):
        f, _cliff, _top = random_sawtooth(seed)
        res = maximize_scalar(f, 0.6, 8.0, n_scan=24, n_refine=2, lattice=SAWTOOTH_LATTICE)
        assert len(bracket_maxima(res, SAWTOOTH_LATTICE)) == 1
    # ramps 10-50x narrower than its step: several distinct maxima beside the design, and
    # their spread covers how far the searches at the other scan offsets end (39 of 40)
    flagged, covered = 0, 0
    for seed in range(40):
        f = narrow_sawtooth(seed)
        runs = [maximize_scalar(f, 0.6, 8.0, n_scan=24, n_refine=2, scan_offset=o,
                                lattice=SAWTOOTH_LATTICE) for o in OFFSETS]  # fmt: skip
        tops = bracket_maxima(runs[0], SAWTOOTH_LATTICE)
        assert all(abs(x - runs[0].x) <= 0.05 + 1e-9 and f(x) == v for x, v in tops)
        values = [v for _, v in tops] + [runs[0].f]
        flagged += len(tops) >= 2
        covered += all(abs(r.f - runs[0].f) <= max(values) - min(values) for r in runs)
    assert flagged >= 39 and covered >= 39


def test_bracket_maxima_leave_out_the_offset_dependent_scan_points():
    # three ramps' tops within a step of the design; the one at 2.02 is an interior scan
    # point off the fine lattice (another offset does not evaluate it), the bound is kept
    history = ((1.95, 0.5), (1.98, 0.9), (1.99, 0.1), (2.0, 0.95), (2.01, 0.2), (2.02, 0.93),
               (2.03, 0.1), (2.05, 0.4))  # fmt: skip
    res = OuterResult(x=2.0, f=0.95, n_evaluations=8, n_infeasible=0,
                      scan_x=np.array([0.0, 2.02, 4.0]), scan_f=np.array([0.0, 0.93, 0.0]),
                      history=history, time_s=0.0)  # fmt: skip
    assert bracket_maxima(res, SAWTOOTH_LATTICE) == ((1.98, 0.9), (2.0, 0.95))
    # tops not separated by a drop of more than 2 % of the scale are one ramp's
    flat = tuple((x, 0.95 - 0.001 * (i % 2)) for i, (x, _) in enumerate(history))
    res = OuterResult(**{**res.__dict__, "history": flat})
    assert len(bracket_maxima(res, SAWTOOTH_LATTICE)) == 1


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (("not a result", SAWTOOTH_LATTICE), "OuterResult and a Lattice"),
        ((None, 0.05), "OuterResult and a Lattice"),
        ((None, SAWTOOTH_LATTICE, 1.5), "within must be"),
        ((None, SAWTOOTH_LATTICE, math.nan), "within must be"),
        ((None, SAWTOOTH_LATTICE, True), "within must be"),
    ],
)
def test_bracket_maxima_checks_its_arguments(args, match):
    res = maximize_scalar(lambda x: -x * x, -1.0, 1.0, n_scan=5, lattice=SAWTOOTH_LATTICE)
    with pytest.raises(msmpc.ValidationError, match=match):
        bracket_maxima(*(res if a is None else a for a in args[:1]), *args[1:])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(step=0.0, window=1.0, snap=1e-3), "Lattice.step"),
        (dict(step=0.1, window=math.inf, snap=1e-3), "Lattice.window"),
        (dict(step=0.1, window=1.0, snap=0.1), "finer"),
    ],
)
def test_a_lattice_is_checked(kwargs, match):
    with pytest.raises(msmpc.ValidationError, match=match):
        Lattice(**kwargs)


def test_a_lattice_too_fine_for_its_search_is_refused_before_it_evaluates():
    with pytest.raises(msmpc.ValidationError, match="window / step"):
        Lattice(step=1e-3, window=100.0, snap=1e-4)  # 1e5 window points
    calls = []
    fine = Lattice(step=1e-5, window=0.05, snap=1e-6)  # 32,000 points in a scan cell of 0.32

    def f(x: float) -> float:
        calls.append(x)
        return -x

    with pytest.raises(msmpc.ValidationError, match="scan cell"):
        maximize_scalar(f, 0.6, 8.0, n_scan=24, lattice=fine)
    assert len(calls) == 24  # the scan only


def test_a_lattice_coarser_than_the_interval_falls_back_to_the_scanned_points():
    # no multiple of 0.05 inside [0.001, 0.009]: the window is the bounds and the best scan
    # point, and the design still lands on the snap lattice at the maximum
    res = maximize_scalar(lambda x: -((x - 0.005) ** 2), 0.001, 0.009, n_scan=9,
                          lattice=Lattice(step=0.05, window=0.1, snap=1e-4))  # fmt: skip
    assert res.x == pytest.approx(0.005, abs=1e-12) and res.refined


def test_scan_grid_and_maxima_by_definition():
    assert np.allclose(scan_grid(0.0, 1.0, 5), [0, 0.25, 0.5, 0.75, 1.0])
    assert np.allclose(scan_grid(0.0, 1.0, 5, 0.5), [0, 0.125, 0.375, 0.625, 0.875, 1.0])
    vals = np.array([0.0, 2.0, 1.0, 3.0, -math.inf, 2.5, 2.5, 1.0])
    assert scan_maxima(vals, 5) == [3, 6, 1]  # a plateau counts once (its last point)
    assert scan_maxima(np.array([-math.inf, 1.0, -math.inf]), 3) == [1]
    with pytest.raises(msmpc.ValidationError, match="n_refine"):
        scan_maxima(vals, 0)
    with pytest.raises(msmpc.ValidationError, match="offset"):
        scan_grid(0.0, 1.0, 5, 1.0)


def test_the_perturbation_is_validated_and_reaches_worker_environments(monkeypatch):
    monkeypatch.delenv(ENV_SCAN_OFFSET, raising=False)
    monkeypatch.delenv(ENV_TOLERANCE_SCALE, raising=False)
    assert current().is_default and current().piqp_options == {}
    with applied(Perturbation(0.5, 10.0)) as p:
        assert os.environ[ENV_SCAN_OFFSET] == "0.5" and current() == p
        assert p.piqp_options == {"eps_abs": pytest.approx(1e-7), "eps_rel": pytest.approx(1e-8)}
        assert p.feasibility_tol == pytest.approx(1e-5)
    assert ENV_SCAN_OFFSET not in os.environ and current().is_default
    for bad in (dict(scan_offset=1.0), dict(scan_offset=-0.1), dict(tolerance_scale=0.0),
                dict(tolerance_scale=math.inf)):  # fmt: skip
        with pytest.raises(msmpc.ValidationError):
            Perturbation(**bad)
    monkeypatch.setenv(ENV_TOLERANCE_SCALE, "ten")
    with pytest.raises(msmpc.ValidationError, match=ENV_TOLERANCE_SCALE):
        current()


def test_a_scaled_tolerance_reaches_the_inner_solves():
    from uccd.formulations import inner_solve_options
    from uccd.inner import InnerLP

    assert inner_solve_options() == {} and InnerLP(nt=10).solver_options == {}
    with applied(Perturbation(0.0, 0.1)):
        opts = inner_solve_options()
        assert opts["solver_options"]["eps_abs"] == pytest.approx(1e-9)
        assert opts["feasibility_tol"] == pytest.approx(1e-7)
        assert InnerLP(nt=10).solver_options["eps_rel"] == pytest.approx(1e-10)


REPORT = """# Report

Computed by `uccd reproduce all` in 353.0 s on this machine.

| formulation | õ ours | \\|Δõ\\| | time here [s] | explanation |
|---|---|---|---|---|
| CCD | 0.300693 | 0.000307 | 0.126433 | agrees |

### ccd  (0.13 s here)

| quantity | ours |
|---|---|
| objective | 0.300693 |
| time_s | 0.126433 |

## Timings

| study | main run here [s] |
|---|---|
| ccd | 0.126 |

## Environment

Python 3.11.7; numpy 2.4.6.

## Every study

objective 0.160632 at mu_k = 1.3113, 13× faster
"""


def test_the_report_check_masks_timings_and_the_environment_only():
    other = (
        REPORT.replace("353.0 s", "12.5 s").replace("0.126433 | agrees", "9.9 | agrees")
        .replace("0.13 s here", "2.50 s here").replace("| ccd | 0.126 |", "| ccd | 7 |")
        .replace("numpy 2.4.6", "numpy 1.24.0").replace("13× faster", "2× faster")
        .replace("| time_s | 0.126433 |", "| time_s | 5 |")
    )  # fmt: skip
    assert report_differences(REPORT, other) == []
    masked = dict(masked_lines(REPORT))
    assert masked[7] == f"| CCD | 0.300693 | 0.000307 | {MASK} | agrees |"  # escaped \\| kept
    wrong = REPORT.replace("1.3113", "1.4606")
    (diff,) = report_differences(REPORT, wrong)
    assert "1.3113" in diff.committed and "1.4606" in diff.fresh
    shorter = REPORT.replace("objective 0.160632 at mu_k = 1.3113, 13× faster\n", "")
    (missing,) = report_differences(REPORT, shorter)
    assert missing.fresh_line == 0


def test_check_report_command(tmp_path, capsys):
    a, b = tmp_path / "a.md", tmp_path / "b.md"
    a.write_text(REPORT)
    b.write_text(REPORT.replace("353.0 s", "1.0 s"))
    assert main(["check-report", str(a), str(b)]) == 0
    b.write_text(REPORT.replace("0.300693 | 0.000307", "0.300893 | 0.000107"))
    assert main(["check-report", str(a), str(b)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "differs" in err[0] and "1 line" in err[0]
    assert main(["check-report", str(tmp_path / "missing.md"), str(b)]) == 2


def test_the_report_records_versions_machine_and_perturbation():
    text = "\n".join(environment_lines({}))
    for name in ("Python", "numpy", "scipy", "piqp", "daqp", "highspy", "qpsolvers", "BLAS"):
        assert name in text
    assert "Perturbed" not in text
    data = {"x": {"settings": {"perturbation": {"scan_offset": 0.5, "tolerance_scale": 1.0}}}}
    assert "--scan-offset 0.5" in "\n".join(environment_lines(data))


def test_the_committed_report_is_a_whole_report_of_the_command():
    """docs/reproduction.md is REPORT.md verbatim (CI compares it with a fresh run)."""
    text = (ROOT / "docs" / "reproduction.md").read_text(encoding="utf-8")
    assert text.startswith("# Reproduction report — Azad & Herber, SASA UCCD\n")
    for heading in ("## Summary table", "## Closed-loop table", "## Timings",
                    "## Environment", "## Every study"):  # fmt: skip
        assert f"\n{heading}" in text
    assert "--fast" not in text.split("## Summary")[0]  # the full settings, not the smoke test


def _numbers(text: str) -> list[str]:
    import re

    return re.findall(r"(?<![\w.])-?\d+\.\d+(?![\w.])", text)


def test_the_readme_quotes_only_numbers_of_the_committed_report():
    """Every 'ours' number in the README's reproduction table is printed in the report.

    docs/reproduction.md is compared with a fresh run in CI, so the README cannot go stale.
    """
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    report = (ROOT / "docs" / "reproduction.md").read_text(encoding="utf-8")
    section = readme.split("## Reproducing the paper")[1].split("\n## ")[0]
    rows = [ln for ln in section.splitlines() if ln.startswith("| `")]
    assert len(rows) >= 8
    printed = set(_numbers(report))
    for row in rows:
        ours = row.strip("|").split("|")[1]
        for token in _numbers(ours):
            assert token in printed, (token, row)  # the report's digits, not a re-rounding


def test_a_row_prints_only_the_digits_its_measured_spread_determines():
    from uccd.sections import determined

    assert determined(0.2426236, 3.4e-3) == "0.24"
    assert determined(0.2515315, 3.5e-4) == "0.252"
    assert determined(3.4192, 0.0375) == "3.4"
    assert determined(0.25289969, 0.0) == "0.2529"  # one maximum: 6 significant digits
    assert determined(None, 1e-3) == "—"
    assert determined(0.000844, 5e-3) == "n.d." and determined(6.77, 1.3) == "n.d."


def test_closed_loop_notes_attribute_differences_by_the_other_sampling():
    from uccd.report import closed_loop_note

    def row(sampling, std, mu_k=2.5, system="SE-SYS-10"):
        return {"system": system, "samples": "stochastic", "sampling": sampling,
                "std": std, "mu_k": mu_k}  # fmt: skip

    paper = {"std": 0.008}
    narrow, twin = row("independent", 0.0046, 2.46), row("paper-correlated", 0.0080, 2.70)
    note = closed_loop_note(narrow, paper, [narrow, twin])
    assert "43% narrower" in note and "the sampling" in note and "within 0.0%" in note
    assert "reproduced" in closed_loop_note(twin, paper, [narrow, twin])
    wide = [row("independent", 0.0358, system="SE-SYS-100"),
            row("paper-correlated", 0.0356, system="SE-SYS-100")]  # fmt: skip
    note = closed_loop_note(wide[0], {"std": 0.0236}, wide)
    assert "under both samplings" in note and "not the sampling" in note and "open" in note


def test_the_lowest_requirements_pin_every_runtime_dependency_at_its_lower_bound():
    import runpy
    from importlib import metadata

    lowest = runpy.run_path(str(ROOT / ".ci" / "lowest_requirements.py"))["lowest"]
    pins = dict(p.split("==") for p in lowest())
    core = [r.split(">=")[0].strip() for r in metadata.requires("msmpc") if ";" not in r]
    assert set(core) <= set(pins) and {"highspy", "numba", "cloudpickle"} <= set(pins)
    assert pins["numpy"] == "1.24" and pins["highspy"] == "1.7.1"
    assert not {"pytest", "sphinx", "do-mpc"} & set(pins)  # tools, not runtime


def test_report_lines_agree_to_their_printed_digits_and_insertions_stay_local():
    from uccd.report_check import lines_agree

    assert lines_agree("| k | 9.92359 |", "| k | 9.9236 |")  # within rounding of a boundary
    assert lines_agree("0.00018563 at 5.79981", "0.00018562 at 5.79981")
    assert not lines_agree("0.000844164 at 6.76683", "0.000734034 at 6.3913")
    assert not lines_agree("r = 5: 0.24", "r = 6: 0.24") and not lines_agree("a 1", "b 1")
    extra = REPORT.replace("| CCD | 0.300693", "| OLMC | 0.2 | 0.1 | 1 | x |\n| CCD | 0.300693")
    (inserted,) = report_differences(REPORT, extra)
    assert inserted.committed_line == 0 and "OLMC" in inserted.fresh


def test_near_equal_maxima_are_found_within_the_objectives_scale():
    from uccd.studies import _scan_peaks

    x = np.arange(7.0)
    f = np.array([-0.3, 0.0008, -0.1, 0.0007, -0.2, -0.01, -0.3])
    peaks = _scan_peaks(x, f, 0.0008)  # 2 % of the scale 0.3: both near-zero maxima count
    assert [p[0] for p in peaks] == [1.0, 3.0]
    assert _scan_peaks(x, f, 0.0008, within=1e-5) == [(1.0, 0.0008)]


def test_the_tolerance_spread_re_evaluates_the_design_and_restores_the_environment():
    from uccd.formulations import MSCEvaluator
    from uccd.sasa import SASAUncertainty
    from uccd.studies import tolerance_spread

    value = MSCEvaluator(SASAUncertainty(), 30, robust_horizon=1).evaluate(3.2).objective
    out = tolerance_spread(3.2, 30, 1, "delayed", value)
    # off the cliff, r = 1: the solver's digits are far below 6, and no step is softened
    assert 0.0 <= out["closed_loop_tolerance_spread"] < 1e-6
    assert out["closed_loop_softened_range"] == [0, 0] and out["closed_loop_softened_steps"] == []
    assert current().is_default and ENV_TOLERANCE_SCALE not in os.environ


def test_cells_the_report_declares_undetermined_are_compared_to_the_digits_they_claim():
    table = "| r | obj |\n|---|---|\n| 5 | {} |\n\n† spreads: r = 5: {}\n"
    a = table.format("0.24 †", "3.4e-03")
    assert report_differences(a, table.format("0.25 †", "5.1e-03")) == []  # note skipped
    assert report_differences(a, table.format("0.2426", "0")) == []  # finer, within 0.01
    assert report_differences(table.format("n.d. †", "1"), table.format("0.9", "0")) == []
    (moved,) = report_differences(a, table.format("0.27 †", "3.4e-03"))
    assert "0.24" in moved.committed and "0.27" in moved.fresh


def test_the_flat_width_of_a_maximum_follows_from_curvature_slope_and_accuracy():
    from uccd.studies import flat_width

    def parabola(x):
        return 1.0 - (x - 1.0) ** 2  # curvature 2, value 1: δ = 1e-6, w = sqrt(2δ/2)

    assert flat_width(parabola, 1.0, 1.0, (0.0, 2.0), 1e-9) == pytest.approx(1e-3, rel=1e-6)
    ramp = lambda x: 0.5 * x  # noqa: E731 - the maximum is the bound's: w = δ / slope
    assert flat_width(ramp, 2.0, 1.0, (0.0, 2.0), 1e-9) == pytest.approx(2e-6, rel=1e-6)
    kink = lambda x: 1.0 - 10.0 * abs(x - 1.0)  # noqa: E731
    assert flat_width(kink, 1.0, 1.0, (0.0, 2.0), 1e-5) == pytest.approx(1e-5)  # xatol floor


def _closed_loop_row(objective: float, tolerance_spread: float, peaks: list) -> dict:
    return {
        "closed_loop_objective": objective, "closed_loop_mu_k": 6.65,
        "closed_loop_xatol": 2e-4, "closed_loop_local_maxima": peaks,
        "closed_loop_spread": 0.0, "closed_loop_tolerance_spread": tolerance_spread,
        "closed_loop_softened_range": [0, 0],
    }  # fmt: skip


def test_a_closed_loop_design_is_printed_only_as_far_as_its_objective_is_determined():
    from uccd.sections import NOT_DETERMINED, _closed_loop_cells

    one_peak = [(6.65, 0.0017)]
    # determined: six significant digits, the design to twice the search's tolerance
    assert _closed_loop_cells(_closed_loop_row(0.25243448, 1e-9, one_peak))[:2] == [
        "0.252434", "6.65"]  # fmt: skip
    # a tolerance spread of 1e-5 leaves 4 decimals of the objective, the design its own
    cells = _closed_loop_cells(_closed_loop_row(0.24399765, 1.2e-5, one_peak))
    assert cells == ["0.2440 †", "6.65 †", f"{NOT_DETERMINED} †"]
    # no digit of the objective survives (r = 50: spread 1.7e-2 on 0.0017): no design either
    cells = _closed_loop_cells(_closed_loop_row(0.0016732, 1.7e-2, one_peak))
    assert cells == [f"{NOT_DETERMINED} †"] * 3
    # ramps narrower than the fine lattice beside the design (the r = 90 closed loop,
    # 2026-12-24): their spread 4.5e-3 leaves 2 decimals, their designs' 2.9e-3 two of μk
    row = _closed_loop_row(-0.0234918, 2.1e-7, one_peak) | {
        "closed_loop_mu_k": 7.9878,
        "closed_loop_bracket_maxima": [(7.98477, -0.027942), (7.98763, -0.023473)],
    }
    assert _closed_loop_cells(row) == ["-0.02 †", "7.99 †", f"{NOT_DETERMINED} †"]
