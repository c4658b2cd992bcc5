"""A certificate in any units: random trees in other units on every path (issue 22).

Every tree (both branchings, soft rows, general rows, rate terms, a terminal polytope,
disturbances) is solved by the independent formulation (``reference_qp``, Clarabel) in its
own units, then rewritten in other units — states, inputs and cost each multiplied by
``10**±8`` and combined (:func:`rescale.rescaled_instance`) — and solved by every default
path and every forced backend.  An answer called optimal must be the original optimum
mapped to the new units: the objective to 1e-6 relative and the first control to 1e-5
relative to the plan's input size.  Anything else must not be called optimal.
"""

import numpy as np
import pytest
from fuzz_trees import draw_case
from reference_qp import solve_reference
from rescale import rescaled_instance
from test_vocabulary import random_instance

import msmpc

N_TREES = 200
CHUNKS = 8
UNITS = [  # (states, inputs, cost)
    (1e8, 1.0, 1.0),
    (1e-8, 1.0, 1.0),
    (1.0, 1e8, 1.0),
    (1.0, 1e-8, 1.0),
    (1.0, 1.0, 1e8),
    (1.0, 1.0, 1e-8),
    (1e6, 1e8, 1e-8),
    (1e8, 1e-8, 1e-8),
]
SOLVE_PATHS = ["piqp", "daqp", "tree", "clarabel"]
MPC_PATHS = ["auto", "piqp", "daqp", "tree"]


def trees():
    rng = np.random.default_rng(2212)
    out = []
    for _ in range(N_TREES):
        case = draw_case(rng)
        kw = dict(case)
        seed = kw.pop("seed")
        out.append((seed, kw))
    return out


TREES = trees()


def _judge(tag, status, objective, u0, ref, scale, tally):
    """Count the outcome; return a message if an optimal answer is wrong."""
    obj_ref, u_ref = ref
    _, su, sc = scale
    if status != "optimal":
        tally["honest"] += 1
        return None
    tally["optimal"] += 1
    size = max(float(np.abs(u_ref).max()), 1e-9)
    du = float(np.abs(np.asarray(u0) / su - u_ref[0, 0]).max()) / size
    dj = abs(objective / sc - obj_ref) / max(abs(obj_ref), 1e-9)
    if dj > 1e-6 or du > 1e-5:
        return f"{tag} {scale}: certified optimal but objective off {dj:.1e}, u0 off {du:.1e}"
    return None


def _check_tree(seed, kw, tally):
    problem, spec, data = random_instance(seed, **kw)
    try:
        obj, u, _ = solve_reference(spec, data["x0"], data["x_ref"], data["u_ref"], data["u_prev"])
    except AssertionError:  # infeasible draw: nothing to compare
        return []
    ref, wrong = (obj, u), []
    shared = problem.n_scenarios == 1 or problem.tree.shared_stages >= 1
    for scale in UNITS:
        new, d = rescaled_instance(problem, data, *scale)
        for solver in SOLVE_PATHS:
            if solver not in msmpc.available_solvers():
                continue
            plan = msmpc.solve(new, **d, solver=solver, raise_on_failure=False)
            assert plan.is_optimal() == (plan.status == "optimal")
            wrong.append(_judge(f"solve {solver}", plan.status, plan.objective,
                                plan.u[0, 0], ref, scale, tally))  # fmt: skip
        if not shared:
            continue
        for solver in MPC_PATHS:
            mpc = msmpc.MPC(new, solver=solver, initial_input=d["u_prev"])
            try:
                u0 = mpc.step(d["x0"], x_ref=d["x_ref"], u_ref=d["u_ref"])
                status = "optimal"
            except msmpc.SolverError:
                status, u0 = "not optimal", None
            plan = mpc.last_plan
            objective = plan.objective if plan is not None else np.nan
            wrong.append(_judge(f"MPC {solver}", status, objective, u0, ref, scale, tally))
    return [w for w in wrong if w]


@pytest.mark.parametrize("chunk", range(CHUNKS))
def test_no_certified_wrong_answer_in_any_units(chunk):
    tally = {"optimal": 0, "honest": 0}
    wrong = []
    for seed, kw in TREES[chunk::CHUNKS]:
        wrong += _check_tree(seed, kw, tally)
    assert not wrong, "\n".join(wrong[:10])
    # honest refusals are allowed, but the certificate must still certify nearly everything
    assert tally["optimal"] >= 0.95 * (tally["optimal"] + tally["honest"]), tally
