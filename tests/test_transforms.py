"""The QP transforms as one family: applies_to, forward, inverse, and their compositions.

Each chain — a single transform, or equilibration composed with another — is solved on its
last form and mapped back; the mapped point must be a KKT point of the tree QP as stated
(primal and dual residuals of the certificate, so the multipliers map too) with the
objective of an independent formulation (``reference_qp``, Clarabel).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fuzz_trees import draw_case
from reference_qp import solve_reference
from test_vocabulary import random_instance

import msmpc
from msmpc.qp import kkt_residuals, step_data, step_qp
from msmpc.qp.transforms import TRANSFORMS, QPTransform, build_transform, solve_through
from msmpc.solvers.piqp_backend import solve_standard

TIGHT = {"eps_abs": 1e-13, "eps_rel": 1e-13}
CHAINS = [
    ("equilibrate",),
    ("reduce",),
    ("condense",),
    ("node_form",),
    ("equilibrate", "reduce"),
    ("equilibrate", "condense"),
    ("equilibrate", "node_form"),
]
SYS = msmpc.LinearSystem(A=[[0, 1], [-3.0, 0]], B=[[0], [1.0]]).discretize(0.1)


def _solver_of(chain):
    if chain[-1] == "node_form":
        from msmpc.solvers.tree_ipm import solve_node_qp

        if "tree" not in msmpc.available_solvers():
            pytest.skip("no numba: the node form's solver is compiled")
        return lambda node_qp, b: solve_node_qp(node_qp)
    return lambda qp, b: solve_standard(qp, b, **TIGHT)


def _stepped(seed, kw):
    problem, spec, data = random_instance(seed, **kw)
    x0 = data.pop("x0")
    qp = step_qp(msmpc.qp.assemble(problem), step_data(problem, x0, **data))
    return spec, data, x0, qp


def _cases(n, seed=2212):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        kw = dict(draw_case(rng))
        out.append((kw.pop("seed"), kw))
    return out


@pytest.mark.parametrize("chain", CHAINS, ids="+".join)
def test_every_chain_maps_back_to_the_tree_qps_optimum(chain):
    solve = _solver_of(chain)
    checked = 0
    for seed, kw in _cases(30):
        spec, data, x0, qp = _stepped(seed, kw)
        try:
            obj, _u, _ = solve_reference(spec, x0, data["x_ref"], data["u_ref"], data["u_prev"])
        except AssertionError:  # an infeasible draw
            continue
        b = qp.b
        try:
            sol = solve_through(chain, qp, b, solve)
        except msmpc.ValidationError as exc:  # a form this tree does not have
            assert "node form" in str(exc) or "does not apply" in str(exc), exc
            continue
        if sol.status != "optimal":
            continue  # a solver's own trouble on the last form, not the transform's
        res = kkt_residuals(qp, b, sol.z, sol.y, sol.lam, sol.mu)
        assert res.primal < 1e-8 and res.dual < 1e-7, (seed, chain, res)
        if not res.holds(1e-6):
            continue  # complementarity left by the last form's solver (its tolerances)
        assert qp.objective(sol.z) == pytest.approx(obj, rel=1e-6, abs=1e-9), (seed, chain)
        checked += 1
    assert checked >= 20, checked  # most of the 30 trees reach the check on every chain


def _small_qp(x0=(0.5, 0.0), **kw):
    other = msmpc.DiscreteSystem(SYS.A * 1.02, SYS.B * 0.9)
    opts = dict(horizon=6, u_min=-1, u_max=1, x_max=[0.6, 5.0], robust_horizon=1,
                stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[0.1]]))  # fmt: skip
    opts.update(kw)
    problem = msmpc.MultiStageProblem([SYS, other], **opts)
    qp = msmpc.qp.assemble(problem)
    return qp, qp.with_initial_state(np.array(x0))


@pytest.mark.parametrize("name", sorted(TRANSFORMS))
def test_every_member_has_the_familys_methods_and_name(name):
    qp, b = _small_qp()
    transform = build_transform(name, qp, b)
    assert isinstance(transform, QPTransform) and transform.name == name
    assert transform.applies_to(qp, b)


def test_applies_to_tells_another_qp_from_its_own():
    qp, b = _small_qp()
    other, b2 = _small_qp(u_max=2.0, x_max=[0.7, 5.0])
    changed, _ = _small_qp(stage_cost=msmpc.QuadraticCost(Q=2 * np.eye(2), R=[[0.1]]))
    assert not build_transform("equilibrate", qp, b).applies_to(changed, b)
    assert not build_transform("condense", qp, b).applies_to(changed, b)
    reduced = build_transform("reduce", qp, b)
    if reduced.eliminated.size:  # a cost on an eliminated state: the reduction is not exact
        q = qp.q.copy()
        q[reduced.eliminated[0]] = 1.0
        from dataclasses import replace

        assert not reduced.applies_to(replace(qp, q=q), b)
    form = build_transform("node_form", qp, b)
    assert form.applies_to(qp, b)
    per_scenario = qp.with_initial_state(np.array([[0.5, 0.0], [0.4, 0.0]]))
    assert not form.applies_to(qp, per_scenario)  # merged scenarios must start alike
    assert build_transform("equilibrate", other, b2).applies_to(other, b2)


def test_chains_are_checked_before_anything_is_solved():
    qp, b = _small_qp()

    def never(*_):
        raise AssertionError("solved")

    with pytest.raises(msmpc.ValidationError, match="only 'equilibrate' may come before"):
        solve_through(("reduce", "equilibrate"), qp, b, never)
    with pytest.raises(msmpc.ValidationError, match="unknown QP transform 'scale'"):
        solve_through(("scale",), qp, b, never)
    with pytest.raises(msmpc.ValidationError, match="sequence of transform names"):
        solve_through("reduce", qp, b, never)


def test_equilibration_first_is_what_makes_an_odd_units_reduction_solvable():
    """States x1e6, inputs x1e-4, cost x1e-8: reduce alone vs equilibrate then reduce."""
    T, Tu = np.diag([1e6, 1e6]), np.array([[1e-4]])
    A, B = T @ SYS.A @ np.linalg.inv(T), T @ SYS.B @ np.linalg.inv(Tu)
    Ti, Tui = np.linalg.inv(T), np.linalg.inv(Tu)
    problem = msmpc.MultiStageProblem(
        [msmpc.DiscreteSystem(A, B), msmpc.DiscreteSystem(1.01 * A, 0.9 * B)], horizon=6,
        u_min=-1e4, u_max=1e4, x_max=[6e5, 5e6], robust_horizon=1,
        stage_cost=msmpc.QuadraticCost(Q=1e-8 * Ti @ Ti, R=1e-9 * Tui @ Tui),
    )  # fmt: skip
    qp = msmpc.qp.assemble(problem)
    b = qp.with_initial_state(np.array([5e5, 0.0]))
    piqp = lambda q, bb: solve_standard(q, bb)  # noqa: E731  PIQP's default tolerances
    plain = solve_through(("reduce",), qp, b, piqp)
    scaled = solve_through(("equilibrate", "reduce"), qp, b, piqp)
    res_plain = kkt_residuals(qp, b, plain.z, plain.y, plain.lam, plain.mu)
    res_scaled = kkt_residuals(qp, b, scaled.z, scaled.y, scaled.lam, scaled.mu)
    assert res_scaled.holds(1e-6), res_scaled
    assert not res_plain.holds(1e-6), res_plain  # absolute tolerances in odd units
    reference = msmpc.solve(problem, [5e5, 0.0])
    assert qp.objective(scaled.z) == pytest.approx(reference.objective, rel=1e-6)
