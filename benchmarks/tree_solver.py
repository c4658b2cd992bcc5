"""The tree interior point (solver="tree") against PIQP and auto, side by side in one process.

Tables (``--table``, default all):

``loop``
    do-mpc's rotating masses (``examples/rotating_masses.py``: 8 states, 2 inputs, N = 20,
    9 realisations, stagewise tree) for robust horizon 1 (9 scenarios) and 2 (81): a warm
    receding loop of ``--steps`` steps per backend after one untimed loop, the backends'
    loops in turn for ``--rounds`` rounds, every step timed: median and mean step, the
    median over rounds of each round's ratio to PIQP (with the lowest and highest round),
    the backend the records name, and the closed loop's largest distance from PIQP's.
``scaling``
    One certified solve of the rotating-masses tree QP from do-mpc's start for
    S = 9, 27, 81, 243 (and 729 with ``--full``; 27 and 243 vary the first inertia only,
    3 realisations per stage): median wall time of the tree workspace and of a PIQP
    workspace over ``--repeat`` solves (set-up excluded), interior-point iterations, and
    the first-solve time of the tree (node form + multiplier map), and the node form's
    construction alone.
``chain``
    The paper's SASA plant on delayed trees (terminal-only cost, robust horizon 1,
    S = 16 … 1024): per-step time of auto (the reduced PIQP path below 256 scenarios, the
    tree from there), tree and PIQP.
``dompc``
    do-mpc's own tool on the same rotating masses (do-mpc 5, a ``discrete`` model whose
    right-hand side is the exact ZOH of the realisation its two uncertain indices select,
    ``set_uncertainty_values`` over 3 × 3 indices, n_robust 1 and 2, IPOPT tol 1e-10)
    against msmpc's ``auto`` (the tree interior point at 81 scenarios): each controller
    call's wall time over ``--steps`` closed-loop steps on the nominal plant, the two loops
    in turn for ``--rounds`` rounds (median and mean step, the median of the rounds'
    ratios), every round's loops agreeing (max |Δx| ≤ 1e-5).  Needs ``pip install -e ".[bench]"``.
``rule``
    The cases behind ``solver="auto"``'s tree rule (:func:`msmpc.solvers.auto.prefers_tree`):
    warm receding loops of tree, PIQP and auto on trees of different width and node size.
``certificate``
    The certificate (:func:`msmpc.qp.certificate.residuals_in`) of one PIQP answer on the
    rotating-masses trees from 9 to 243 scenarios and N = 5 to 20, by numpy and by the
    compiled kernels (``compiled=True``): median time of each, and the largest relative
    difference of the three residuals — behind ``COMPILED_MIN_ENTRIES``.
``kernels``
    The interior point's compiled kernels of git revision ``--against`` (loaded from git
    as a module of their own) and of this checkout, on the same node QPs (a 20-step
    rotating-masses loop, S = 9 and 81), alternating in one process: per-solve time,
    iterations, and the largest difference of the answers.  A side-by-side measure of a
    kernel change that the machine's phases do not blur.
``units``
    The random trees of the test suite (``tests/fuzz_trees.py``, seed 2212: both branchings,
    soft and general rows, rate terms, disturbances) that have a node form, in the units of
    ``tests/test_rescaling.py`` (states, inputs, cost × 10^±8 and combined): per unit system,
    how many solves the tree answers itself with a certified optimum — on the node form as
    it is (the path before balanced units) and by a fresh ``TreeWorkspace`` (as it is, then
    in the certificate's balanced units once an answer is not certified), side by side —
    and how many of those are the original optimum (first input to 1e-5).

    python benchmarks/tree_solver.py [--table loop|scaling|chain|dompc|rule|units|certificate|
                                      kernels|all] [--full] [--against REV] [--json PATH]
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import rotating_masses as rm
from _common import (
    dompc_modules,
    limit_blas_threads,
    machine,
    sasa_grid_problem,
    table,
    write_json,
)

import msmpc
from msmpc.qp.certificate import certify
from msmpc.qp.node_form import node_form
from msmpc.solvers import PIQPWorkspace, TreeWorkspace


def _loop(prob, solver: str, x0, plant, steps: int, u0=None):
    ctrl = msmpc.MPC(prob, solver=solver, initial_input=u0)
    msmpc.closed_loop(plant, ctrl, x0, steps)  # set-up and compilation, untimed
    ctrl.reset()
    t0 = time.perf_counter()
    res = msmpc.closed_loop(plant, ctrl, x0, steps)
    per_step = (time.perf_counter() - t0) / steps
    return per_step, res, sorted({r.solver for r in ctrl.records})


def _timed_steps(ctrl, plant, x0, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Run ``ctrl`` on the linear ``plant`` from ``x0``: each step's wall time and the states."""
    ctrl.reset()
    x = np.asarray(x0, dtype=float)
    xs, times = [x], np.empty(steps)
    for k in range(steps):
        t0 = time.perf_counter()
        u = ctrl.step(x)
        times[k] = time.perf_counter() - t0
        x = plant.A @ x + plant.B @ u
        xs.append(x)
    return times, np.array(xs)


def alternating_loops(prob, solvers, x0, plant, steps: int, rounds: int, u0=None) -> dict:
    """Warm loops of every backend in turn, ``rounds`` times in one process.

    Each controller runs one untimed loop first (set-up, compilation); then every round
    runs each controller's loop once, timing each step.  Per backend: the median and the
    mean step of every round, the states of the last loop and the backends the records
    name.  Ratios of one round compare loops run a second apart, so a phase of the
    machine moves both sides.
    """
    ctrls = {s: msmpc.MPC(prob, solver=s, initial_input=u0) for s in solvers}
    for ctrl in ctrls.values():
        _timed_steps(ctrl, plant, x0, steps)
    out = {s: {"median": [], "mean": []} for s in solvers}
    for _ in range(rounds):
        for s, ctrl in ctrls.items():
            times, xs = _timed_steps(ctrl, plant, x0, steps)
            out[s]["median"].append(float(np.median(times)))
            out[s]["mean"].append(float(times.mean()))
            out[s]["x"] = xs
            out[s]["used"] = sorted({r.solver for r in ctrl.records})
    return out


def _round_ratios(num: list[float], den: list[float]) -> tuple[float, float, float]:
    """Return the median, lowest and highest over rounds of ``num / den`` (each round's ratio)."""
    ratios = np.asarray(num) / np.asarray(den)
    return float(np.median(ratios)), float(ratios.min()), float(ratios.max())


def loop_rows(steps: int, rounds: int) -> list[dict]:
    rows = []
    for r in (1, 2):
        prob = rm.build_problem(r)
        out = alternating_loops(prob, ("tree", "piqp", "auto"), rm.X0, rm.plant(), steps,
                                rounds, np.zeros(2))  # fmt: skip
        ref = out["piqp"]
        for s, o in out.items():
            speedup, lowest, highest = _round_ratios(ref["median"], o["median"])
            rows.append({"S": prob.n_scenarios, "solver": s, "used": ",".join(o["used"]),
                         "median_ms": 1e3 * float(np.median(o["median"])),
                         "mean_ms": 1e3 * float(np.median(o["mean"])),
                         "speedup": speedup, "speedup_lo": lowest, "speedup_hi": highest,
                         "speedup_mean": _round_ratios(ref["mean"], o["mean"])[0],
                         "dx": float(np.abs(o["x"] - ref["x"]).max())})  # fmt: skip
    return rows


def _stagewise(b: int, r: int) -> msmpc.MultiStageProblem:
    if b == 9:
        return rm.build_problem(r)
    systems = [rm.continuous(rm.THETA * f, rm.THETA).discretize(rm.T_STEP, "zoh")
               for f in rm.FACTORS]  # fmt: skip
    return rm.build_problem(r).with_options(systems=systems)


def scaling_rows(repeat: int, full: bool) -> list[dict]:
    cases = [(9, 1), (3, 3), (9, 2), (3, 5)] + ([(9, 3)] if full else [])
    rows = []
    for b, r in cases:
        prob = _stagewise(b, r)
        qp = msmpc.qp.assemble(prob)
        bvec = qp.with_initial_state(rm.X0)
        t0 = time.perf_counter()
        node_form(qp, bvec)
        form_s = time.perf_counter() - t0
        tree, piqp = TreeWorkspace(), PIQPWorkspace()
        t0 = time.perf_counter()
        first = certify(qp, bvec, tree.solve(qp, bvec), 1e-6)
        first_s = time.perf_counter() - t0
        piqp.solve(qp, bvec)
        times = {"tree": [], "piqp": []}
        for _ in range(repeat):
            for name, ws in (("tree", tree), ("piqp", piqp)):
                t0 = time.perf_counter()
                sol = certify(qp, bvec, ws.solve(qp, bvec), 1e-6)
                times[name].append(time.perf_counter() - t0)
                if name == "tree":
                    it = sol.iterations
        t_tree, t_piqp = np.median(times["tree"]), np.median(times["piqp"])
        rows.append({"S": prob.n_scenarios, "n": qp.n_variables,
                     "nodes": tree.node_form.n_nodes, "tree_ms": 1e3 * t_tree,
                     "piqp_ms": 1e3 * t_piqp, "ratio": t_piqp / t_tree, "iters": it,
                     "first_s": first_s, "form_ms": 1e3 * form_s,
                     "status": first.status})  # fmt: skip
        print(f"S = {prob.n_scenarios}: tree {1e3 * t_tree:.1f} ms, piqp {1e3 * t_piqp:.1f} ms",
              file=sys.stderr, flush=True)  # fmt: skip
    return rows


def certificate_rows(repeat: int) -> list[dict]:
    """Time the certificate of one PIQP answer by numpy and compiled, per QP size."""
    from msmpc.qp.certificate import qp_frame, residuals_in

    cases = [(9, 1, 5), (9, 1, 20), (3, 3, 20), (9, 2, 10), (9, 2, 20), (3, 5, 20)]
    rows, first = [], None
    for b, r, N in cases:
        prob = _stagewise(b, r).with_options(horizon=N)
        qp = msmpc.qp.assemble(prob)
        bvec = qp.with_initial_state(rm.X0)
        sol = PIQPWorkspace().solve(qp, bvec)
        frame = qp_frame(qp)
        args = (frame, qp, bvec, sol.z, sol.y, sol.lam, sol.mu)
        if first is None:
            t0 = time.perf_counter()
            residuals_in(*args, compiled=True)
            first = time.perf_counter() - t0
        times: dict[bool, list[float]] = {False: [], True: []}
        out = {}
        for _ in range(repeat):
            for comp in (False, True):
                t0 = time.perf_counter()
                for _ in range(10):
                    out[comp] = residuals_in(*args, compiled=comp)
                times[comp].append((time.perf_counter() - t0) / 10)
        plain, fast = out[False], out[True]
        diff = max(abs(a - c) / max(abs(a), 1e-300) for a, c in zip(
            (plain.primal, plain.dual, plain.complementarity),
            (fast.primal, fast.dual, fast.complementarity), strict=True))  # fmt: skip
        t_np, t_c = float(np.median(times[False])), float(np.median(times[True]))
        rows.append({"S": prob.n_scenarios, "N": N, "n": qp.n_variables,
                     "entries": qp.P.nnz + qp.A.nnz + qp.G.nnz, "numpy_ms": 1e3 * t_np,
                     "compiled_ms": 1e3 * t_c, "ratio": t_np / t_c, "diff": diff,
                     "first_s": first})  # fmt: skip
    return rows


def _kernel_module(rev: str, where: Path):
    """Load the tree kernels of git revision ``rev`` as a module of their own."""
    import importlib.util
    import subprocess

    src = subprocess.run(["git", "show", f"{rev}:msmpc/solvers/_tree_kernels.py"],
                         capture_output=True, text=True, check=True,
                         cwd=Path(__file__).resolve().parents[1]).stdout  # fmt: skip
    path = where / f"tree_kernels_{rev}.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _kernel_call(mod, lay, delta):
    """Return ``data -> ipm_solve(...)`` of a kernel module (with the start's scratch or not)."""
    import inspect

    L = lay.kernel
    work = mod.new_work(L, lay.max_lanes, lay.max_nv)
    iw = mod.inequality_work(int(L[22][-1]), int(L[19].size))
    tol = (1e-10, 1e-9, 1e-14, 100, delta)
    if "start" in inspect.signature(mod.ipm_solve.py_func).parameters:
        start = mod.start_work(L)
        return lambda data: mod.ipm_solve(L, work, iw, start, data, *tol)
    return lambda data: mod.ipm_solve(L, work, iw, data, *tol)


def _loop_node_qps(robust_horizon: int):
    """Return the layout and batched vectors of the QPs of a 20-step tree loop (every other)."""
    from msmpc.control import _horizon
    from msmpc.solvers._tree_layout import tree_layout

    seen, certify_ = [], _horizon.certify

    def recording(qp, b, sol, tol):
        seen.append((qp, b))
        return certify_(qp, b, sol, tol)

    _horizon.certify = recording
    try:
        ctrl = msmpc.MPC(rm.build_problem(robust_horizon), solver="tree",
                         initial_input=np.zeros(2))  # fmt: skip
        msmpc.closed_loop(rm.plant(), ctrl, rm.X0, 20)
    finally:
        _horizon.certify = certify_
    form = next(iter(ctrl._steps.tree.values())).node_form
    lay = tree_layout(form)
    datas = []
    for qp, b in seen[::2]:
        vec = form.forward(qp, b)[0].vectors
        datas.append((lay.to_batched(vec.g), lay.to_batched(vec.e), vec.d, vec.beta))
    return lay, datas


def kernel_rows(against: str, repeat: int) -> list[dict]:
    """Time the interior point's kernels of ``against`` and of this checkout, same solves.

    The QPs of a 20-step closed loop of the rotating masses (every other step), solved
    by both kernel versions in turn in one process, ``repeat`` rounds: per-solve time
    (the fastest round), iterations and the largest difference of the primal points.
    """
    import tempfile

    from msmpc.solvers import _tree_kernels

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        old_mod = _kernel_module(against, Path(tmp))
        for r in (1, 2):
            lay, datas = _loop_node_qps(r)
            delta = 1e-11 * lay.hessian_scale
            calls = {"old": _kernel_call(old_mod, lay, delta),
                     "new": _kernel_call(_tree_kernels, lay, delta)}  # fmt: skip
            best = {k: np.inf for k in calls}
            out: dict = {}
            for rep in range(repeat + 1):  # the first round compiles and warms
                for k, call in calls.items():
                    t0 = time.perf_counter()
                    out[k] = [call(d) for d in datas]
                    if rep:
                        best[k] = min(best[k], (time.perf_counter() - t0) / len(datas))
            dv = max(float(np.abs(a[2] - b[2]).max())
                     for a, b in zip(out["old"], out["new"], strict=True))  # fmt: skip
            rows.append({"S": 9**r, "solves": len(datas), "old_ms": 1e3 * best["old"],
                         "new_ms": 1e3 * best["new"], "ratio": best["old"] / best["new"],
                         "old_iters": sum(o[1] for o in out["old"]),
                         "new_iters": sum(o[1] for o in out["new"]), "dv": dv})  # fmt: skip
    return rows


def chain_rows(steps: int) -> list[dict]:
    plant = msmpc.LinearSystem([[0, 1], [-3.0, 0]], [[0], [1.0]]).discretize(1 / 99, "zoh")
    rows = []
    for S, N in ((16, 99), (64, 99), (144, 50), (256, 50), (1024, 50)):
        prob = sasa_grid_problem(S, N, "delayed", 1)
        row = {"S": S, "N": N}
        for s in ("auto", "tree", "piqp"):
            t, _, used = _loop(prob, s, [0.0, 0.0], plant, steps)
            row[f"{s}_ms"], row[f"{s}_used"] = 1e3 * t, ",".join(used)
        rows.append(row)
    return rows


def build_dompc(robust_horizon: int):
    """do-mpc's MPC of the rotating masses (exact ZOH per realisation, see the module docstring)."""
    ca, do_mpc = dompc_modules()
    model = do_mpc.model.Model("discrete", "SX")
    x = model.set_variable("_x", "x", (8, 1))
    u = model.set_variable("_u", "u", (2, 1))
    i1, i2 = model.set_variable("_p", "i1"), model.set_variable("_p", "i2")
    nxt = 0
    for (a, f1), (b, f2) in itertools.product(enumerate(rm.FACTORS), enumerate(rm.FACTORS)):
        d = rm.continuous(rm.THETA * f1, rm.THETA * f2).discretize(rm.T_STEP, "zoh")
        nxt = nxt + (i1 == a) * (i2 == b) * (ca.DM(d.A) @ x + ca.DM(d.B) @ u)
    model.set_rhs("x", nxt)
    model.setup()
    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon, mpc.settings.n_robust = rm.HORIZON, robust_horizon
    mpc.settings.t_step, mpc.settings.store_full_solution = rm.T_STEP, False
    mpc.settings.supress_ipopt_output()
    mpc.settings.nlpsol_opts["ipopt.tol"] = 1e-10
    phi = x[0] ** 2 + x[1] ** 2 + x[2] ** 2
    mpc.set_objective(mterm=phi, lterm=phi)
    mpc.set_rterm(u=1e-2)
    x_max = np.array([2 * np.pi] * 3 + [np.inf] * 5)
    mpc.bounds["lower", "_x", "x"], mpc.bounds["upper", "_x", "x"] = -x_max, x_max
    mpc.bounds["lower", "_u", "u"], mpc.bounds["upper", "_u", "u"] = -2 * np.pi, 2 * np.pi
    mpc.set_uncertainty_values(i1=np.arange(3.0), i2=np.arange(3.0))
    mpc.setup()
    return mpc


def _dompc_loop(mpc, steps: int):
    """do-mpc's loop from do-mpc's start: each ``make_step``'s wall time and the states."""
    p = rm.plant()
    x = np.asarray(rm.X0, float).reshape(-1, 1)
    mpc.reset_history()
    mpc.x0, mpc.u0 = x, np.zeros((2, 1))
    mpc.set_initial_guess()
    xs, times = [x.ravel()], np.empty(steps)
    for k in range(steps):
        t0 = time.perf_counter()
        u = mpc.make_step(x)
        times[k] = time.perf_counter() - t0
        x = p.A @ x + p.B @ u
        xs.append(x.ravel())
    return times, np.array(xs)


def dompc_rows(steps: int, rounds: int) -> list[dict]:
    """Time msmpc's auto against do-mpc, loop for loop in turn (``rounds`` of each)."""
    rows = []
    for r in (1, 2):
        prob = rm.build_problem(r)
        t0 = time.perf_counter()
        mpc = build_dompc(r)
        setup = time.perf_counter() - t0
        ctrl = msmpc.MPC(prob, solver="auto", initial_input=np.zeros(2))
        _timed_steps(ctrl, rm.plant(), rm.X0, steps)  # set-up, compilation
        stats: dict = {"msmpc": {"median": [], "mean": []}, "dompc": {"median": [], "mean": []}}
        dx = 0.0
        for _ in range(rounds):
            t_ms, x_ms = _timed_steps(ctrl, rm.plant(), rm.X0, steps)
            t_dm, x_dm = _dompc_loop(mpc, steps)
            dx = max(dx, float(np.abs(x_ms - x_dm).max()))
            for key, t in (("msmpc", t_ms), ("dompc", t_dm)):
                stats[key]["median"].append(float(np.median(t)))
                stats[key]["mean"].append(float(t.mean()))
        if dx > 1e-5:
            raise SystemExit(f"do-mpc and msmpc disagree at n_robust {r}: max |dx| = {dx:.2e}")
        ms, dm = stats["msmpc"], stats["dompc"]
        ratio, lowest, _ = _round_ratios(dm["median"], ms["median"])
        used = ",".join(sorted({c.solver for c in ctrl.records}))
        rows.append({"S": prob.n_scenarios, "used": used,
                     "msmpc_ms": 1e3 * float(np.median(ms["median"])),
                     "dompc_ms": 1e3 * float(np.median(dm["median"])),
                     "ratio": ratio, "ratio_lo": lowest,
                     "ratio_mean": _round_ratios(dm["mean"], ms["mean"])[0],
                     "dompc_setup_s": setup, "dx": dx})  # fmt: skip
        print(f"S = {prob.n_scenarios}: msmpc {rows[-1]['msmpc_ms']:.1f} ms, do-mpc "
              f"{rows[-1]['dompc_ms']:.1f} ms", file=sys.stderr, flush=True)  # fmt: skip
    return rows


def _rule_cases():
    cost = msmpc.QuadraticCost(Q=np.eye(2), R=1e-2 * np.eye(1))
    sasa = msmpc.LinearSystem([[0, 1], [-3.0, 0]], [[0], [1.0]]).discretize(1 / 99, "zoh")
    rot = (rm.X0, rm.plant(), np.zeros(2))
    soft27 = _stagewise(3, 3).with_options(soft_state=True)
    nominal = rm.build_problem(1).with_options(systems=[rm.plant()], soft_state=True, horizon=200)
    yield "rotating masses, soft |φ|", rm.build_problem(1).with_options(soft_state=True), rot
    yield "rotating masses, soft |φ|", soft27, rot
    yield "rotating masses", rm.build_problem(2), rot
    yield "rotating masses, nominal, N = 200, soft", nominal, rot
    for S in (16, 32, 64):
        grid = sasa_grid_problem(S, 99, "delayed", 1).with_options(stage_cost=cost)
        yield "SASA with a stage cost", grid, ([0.0, 0.0], sasa, None)
    yield "SASA terminal-only", sasa_grid_problem(16, 99, "delayed", 1), ([0.0, 0.0], sasa, None)


def rule_rows(steps: int) -> list[dict]:
    rows = []
    for name, prob, (x0, plant, u0) in _rule_cases():
        out = {s: _loop(prob, s, x0, plant, steps, u0) for s in ("tree", "piqp", "auto")}
        ref = out["piqp"][1].x
        dx = max(float(np.abs(o[1].x - ref).max()) for o in out.values())
        rows.append({"case": name, "S": prob.n_scenarios, "nx": prob.nx,
                     "tree_ms": 1e3 * out["tree"][0], "piqp_ms": 1e3 * out["piqp"][0],
                     "auto_ms": 1e3 * out["auto"][0], "auto_used": ",".join(out["auto"][2]),
                     "ratio": out["piqp"][0] / out["tree"][0], "dx": dx})  # fmt: skip
        print(f"{name} S = {prob.n_scenarios}: done", file=sys.stderr, flush=True)
    return rows


def _as_is(qp, b) -> str:
    """Return the certified status of a tree solve without balanced units (the old path)."""
    from msmpc.qp.node_form import node_form
    from msmpc.solvers.tree_ipm import solve_node_qp

    form = node_form(qp, b)
    point = solve_node_qp(form.forward(qp, b)[0])
    return certify(qp, b, form.inverse(qp, b, point), 1e-6).status


def units_rows(draws: int) -> list[dict]:
    from fuzz_trees import draw_case
    from rescale import rescaled_instance
    from test_rescaling import UNITS
    from test_vocabulary import random_instance

    from msmpc.qp import step_data, step_qp
    from msmpc.qp.node_form import node_form_reason

    rng, cases = np.random.default_rng(2212), []
    for _ in range(draws):
        kw = dict(draw_case(rng))
        problem, _, data = random_instance(kw.pop("seed"), **kw)
        if node_form_reason(msmpc.qp.assemble(problem)) is None:
            try:
                cases.append((problem, data, msmpc.solve(problem, solver="piqp", **data)))
            except msmpc.InfeasibleError:
                continue
    rows = []
    for sx, su, sc in [(1.0, 1.0, 1.0), *UNITS]:
        row = {"units": f"x {sx:g}, u {su:g}, J {sc:g}", "solves": 0, "as_is": 0, "now": 0,
               "right": 0}  # fmt: skip
        for problem, data, base in cases:
            new, d = rescaled_instance(problem, data, sx, su, sc)
            x0 = d.pop("x0")
            qp = step_qp(msmpc.qp.assemble(new), step_data(new, x0, **d))
            sol = certify(qp, qp.b, TreeWorkspace().solve(qp, qp.b), 1e-6)
            u0 = sol.variable(qp.index.u[:, 0])[0] / su
            right = np.abs(u0 - base.u[0, 0]).max() <= 1e-5 * max(1.0, np.abs(base.u).max())
            row["solves"] += 1
            row["as_is"] += _as_is(qp, qp.b) == "optimal"
            row["now"] += sol.status == "optimal"
            row["right"] += bool(sol.status == "optimal" and right)
        rows.append(row)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    tables = ["loop", "scaling", "chain", "dompc", "rule", "units", "certificate", "kernels", "all"]
    parser.add_argument("--table", default="all", choices=tables)
    parser.add_argument("--draws", type=int, default=20, help="random trees of --table units")
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument(
        "--rounds", type=int, default=5, help="alternating loops of --table loop and dompc"
    )
    parser.add_argument("--full", action="store_true", help="add S = 729")
    parser.add_argument("--against", default="HEAD~1", help="git revision of --table kernels")
    parser.add_argument("--json", type=Path, default=Path("results/benchmarks/tree_solver.json"))
    args = parser.parse_args()
    limit_blas_threads()
    out: dict = {"machine": machine(), "settings": vars(args) | {"json": str(args.json)}}
    every = ["loop", "scaling", "chain", "dompc", "rule", "units", "certificate", "kernels"]
    wanted = every if args.table == "all" else [args.table]
    if "kernels" in wanted:
        out["kernels"] = kernel_rows(args.against, args.repeat)
        print(table(out["kernels"], [("S", "S", "d"), ("solves", "solves", "d"),
                                     ("old_ms", f"{args.against} ms/solve", ".2f"),
                                     ("new_ms", "this checkout ms/solve", ".2f"),
                                     ("ratio", "old / new", ".3f"),
                                     ("old_iters", "old iterations", "d"),
                                     ("new_iters", "new iterations", "d"),
                                     ("dv", "max |Δv|", ".1e")]))  # fmt: skip
    if "certificate" in wanted:
        out["certificate"] = certificate_rows(args.repeat)
        print(table(out["certificate"], [("S", "S", "d"), ("N", "N", "d"),
                                         ("n", "QP variables", "d"),
                                         ("entries", "matrix entries", "d"),
                                         ("numpy_ms", "numpy ms", ".3f"),
                                         ("compiled_ms", "compiled ms", ".3f"),
                                         ("ratio", "numpy / compiled", ".2f"),
                                         ("diff", "max rel. diff", ".1e")]))  # fmt: skip
        print(
            f"first compiled call in this process (numba import, cached kernels): "
            f"{out['certificate'][0]['first_s']:.2f} s"
        )
    if "loop" in wanted:
        out["loop"] = loop_rows(args.steps, args.rounds)
        print(table(out["loop"], [("S", "S", "d"), ("solver", "solver", ""),
                                  ("used", "records", ""), ("median_ms", "median step ms", ".1f"),
                                  ("mean_ms", "mean step ms", ".1f"),
                                  ("speedup", "PIQP / it (median)", ".2f"),
                                  ("speedup_lo", "lowest round", ".2f"),
                                  ("speedup_hi", "highest round", ".2f"),
                                  ("speedup_mean", "PIQP / it (mean)", ".2f"),
                                  ("dx", "max |Δx| vs PIQP", ".1e")]))  # fmt: skip
    if "scaling" in wanted:
        out["scaling"] = scaling_rows(args.repeat, args.full)
        print(table(out["scaling"], [("S", "S", "d"), ("n", "QP variables", "d"),
                                     ("nodes", "nodes", "d"), ("iters", "tree iters", "d"),
                                     ("tree_ms", "tree ms", ".1f"), ("piqp_ms", "PIQP ms", ".1f"),
                                     ("ratio", "PIQP / tree", ".2f"),
                                     ("first_s", "tree first solve s", ".2f"),
                                     ("form_ms", "node form ms", ".0f")]))  # fmt: skip
    if "chain" in wanted:
        out["chain"] = chain_rows(args.steps // 2)
        print(table(out["chain"], [("S", "S", "d"), ("N", "N", "d"), ("auto_ms", "auto ms", ".1f"),
                                   ("auto_used", "auto path", ""), ("tree_ms", "tree ms", ".1f"),
                                   ("piqp_ms", "PIQP ms", ".1f")]))  # fmt: skip
    if "dompc" in wanted:
        out["dompc"] = dompc_rows(args.steps, args.rounds)
        print(table(out["dompc"], [("S", "S", "d"), ("used", "msmpc records", ""),
                                   ("msmpc_ms", "msmpc median step ms", ".1f"),
                                   ("dompc_ms", "do-mpc median step ms", ".1f"),
                                   ("ratio", "do-mpc / msmpc (median)", ".1f"),
                                   ("ratio_lo", "lowest round", ".1f"),
                                   ("ratio_mean", "do-mpc / msmpc (mean)", ".1f"),
                                   ("dompc_setup_s", "do-mpc set-up s", ".1f"),
                                   ("dx", "max |Δx|", ".1e")]))  # fmt: skip
    if "rule" in wanted:
        out["rule"] = rule_rows(args.steps // 2)
        print(table(out["rule"], [("case", "case", ""), ("S", "S", "d"), ("nx", "states", "d"),
                                  ("tree_ms", "tree ms", ".2f"), ("piqp_ms", "PIQP ms", ".2f"),
                                  ("ratio", "PIQP / tree", ".2f"), ("auto_used", "auto path", ""),
                                  ("auto_ms", "auto ms", ".2f"),
                                  ("dx", "max |Δx|", ".1e")]))  # fmt: skip
    if "units" in wanted:
        out["units"] = units_rows(args.draws)
        print(table(out["units"], [("units", "units", ""), ("solves", "solves", "d"),
                                   ("as_is", "tree's own, as it is", "d"),
                                   ("now", "tree's own, now", "d"),
                                   ("right", "of those the optimum", "d")]))  # fmt: skip
    write_json(args.json, out)


if __name__ == "__main__":
    main()
