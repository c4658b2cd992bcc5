"""The order of the certificate's fallback chain (msmpc.solvers.certified._fallbacks).

An equilibrated PIQP answer that converged but missed the certificate is solved again
tight in the same units before it is solved as stated (the units msmpc judged badly
scaled); an equilibrated solve that did not converge, and an answer of a well-scaled QP,
keep the other scaling first.  The labels are read off the chain without running it; the
badly scaled QP's certified answer is the well-scaled statement's.
"""

from dataclasses import replace

import numpy as np
from rescale import rescaled

import msmpc
from msmpc.qp import is_well_scaled
from msmpc.qp.assembly import assemble
from msmpc.solvers.certified import _fallbacks, solve_certified, solve_qp


def _qp(sx):
    sys_ = msmpc.LinearSystem(A=[[0, 1], [-3.0, 0]], B=[[0], [1.0]]).discretize(0.1)
    problem = msmpc.MultiStageProblem(
        [sys_], horizon=8, stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[0.1]]),
        u_min=-0.5, u_max=0.5, x_min=[-2.0, -2.0], x_max=[2.0, 2.0],
    )  # fmt: skip
    problem, x0 = rescaled(problem, [1.0, -0.5], sx=sx)
    qp = assemble(problem)
    return qp, qp.with_initial_state(x0)


def _labels(qp, b, status):
    first = replace(solve_qp(qp, b, solver="piqp"), status=status)
    return [label for label, _ in _fallbacks(qp, b, "piqp", {}, True, first)]


def test_a_rejected_equilibrated_answer_is_solved_tight_before_as_stated():
    qp, b = _qp(1e8)
    assert not is_well_scaled(qp)
    labels = _labels(qp, b, "inaccurate")
    assert labels[:3] == ["polish", "piqp, equilibrated, tight", "piqp, as stated"]
    assert labels.index("piqp, as stated") < labels.index("daqp")


def test_a_failed_equilibrated_solve_and_a_well_scaled_qp_keep_the_other_scaling_first():
    qp, b = _qp(1e8)
    assert _labels(qp, b, "max_iter")[:2] == ["piqp, as stated", "piqp, equilibrated, tight"]
    well, b1 = _qp(1.0)
    assert is_well_scaled(well)
    assert _labels(well, b1, "inaccurate")[:3] == [
        "polish", "piqp, equilibrated", "piqp, equilibrated, tight"]  # fmt: skip


def test_the_badly_scaled_answer_is_the_well_scaled_statements():
    qp, b = _qp(1e8)
    sol = solve_certified(qp, b, solver="piqp")
    assert sol.status == "optimal"
    ref = solve_certified(*_qp(1.0), solver="piqp")
    assert np.allclose(sol.z[qp.index.u[0, 0]], ref.z[qp.index.u[0, 0]], atol=1e-6)


def test_settle_is_solve_certified_with_its_first_solve_given():
    import pytest

    from msmpc.solvers.certified import settle

    for sx in (1.0, 1e8):
        qp, b = _qp(sx)
        eq = not is_well_scaled(qp)
        first = solve_qp(qp, b, solver="piqp", equilibrate=eq)
        settled = settle(qp, b, first, solver="piqp", equilibrate=eq)
        direct = solve_certified(qp, b, solver="piqp", equilibrate=eq)
        assert settled.status == direct.status == "optimal"
        np.testing.assert_array_equal(settled.z, direct.z)
        # a rejected answer takes the fallbacks, as solve_certified's would
        bad = replace(first, z=first.z + 1e-2)
        again = settle(qp, b, bad, solver="piqp", equilibrate=eq)
        assert again.status == "optimal" and "attempts" in again.solver_status
    with pytest.raises(msmpc.ValidationError, match="answer must be"):
        settle(qp, b, "not an answer")
