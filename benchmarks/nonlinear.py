"""Nonlinear multi-stage MPC: msmpc's successive linearisation and SQP versus do-mpc's NLP.

The case is do-mpc's own CSTR example (``examples/CSTR``: model, bounds, weights, 9
scenarios of (alpha, beta), N = 20, n_robust = 1, collocation Radau degree 2, IPOPT), run in
closed loop on the same true plant (the nonlinear model integrated by ``solve_ivp``, see
``examples/cstr.py``) from do-mpc's initial state, for the nominal plant and for a plant at a
corner of the parameter range.  Reported side by side, per plant: closed-loop cost (do-mpc's
objective evaluated on the realised trajectory) and its relative difference from the NLP
closed loop (do-mpc with IPOPT's tolerance 1e-12: the multi-stage NLP solved to rounding),
T_R violation of its soft bound, per-step wall time and the speed-up over do-mpc as it is
shipped (IPOPT's default tolerance), and msmpc's per-step breakdown (linearise + update, QP
solve) of the one-QP controller.

msmpc's controllers: "SQP" — the collocation step map (do-mpc's discretisation) with
``iterations="converge"`` (re-linearised at every node until the QP returns its own point);
"SQP k=3" — three QPs per step; "RTI colloc." — one QP per step on the same map; "SL" — one
QP per step on the ZOH of each linearisation (the cheapest); "LTI" — one linearisation
about the initial point kept.

Table 2 — the cost of successive linearisation per step: the linearisation (9 models,
complex-step Jacobians, ZOH) and the QP update, against the QP solve itself.

    pip install -e ".[bench]"   # do-mpc, casadi
    python benchmarks/nonlinear.py [--steps 50] [--repeat 3] [--json PATH]

Each msmpc loop runs ``--repeat`` times (the loops are deterministic) and the run with the
fastest median step is reported; do-mpc runs once (its steps are 20x longer than the noise).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import dompc_modules, limit_blas_threads, machine, table, write_json

import msmpc

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
import cstr

PLANTS = {"nominal": (1.0, 1.0), "corner": (1.05, 0.9)}
COMPARISON_COLUMNS = [
    ("plant", "plant", ""), ("tool", "tool", ""), ("cost", "closed-loop cost", ".6f"),
    ("cost_vs_nlp", "cost / NLP − 1", ".1e"), ("qps_median", "QPs per step", ".0f"),
    ("max_T_R", "max T_R", ".2f"),
    ("final_C_b", "final C_b", ".4f"), ("step_ms_median", "step median (ms)", ".2f"),
    ("step_ms_p95", "step p95 (ms)", ".2f"), ("speedup_vs_dompc", "speed-up", ".1f"),
]  # fmt: skip
BREAKDOWN_COLUMNS = [
    ("plant", "plant", ""), ("linearize_ms", "linearise + update (ms)", ".3f"),
    ("other_ms", "rest of step (ms)", ".3f"), ("qp_solve_ms", "PIQP solve (ms)", ".3f"),
    ("step_ms", "SL step (ms)", ".3f"), ("fixed_other_ms", "LTI rest of step (ms)", ".3f"),
    ("added_over_solve", "added by SL / solve", ".1%"),
    ("iterations_median", "PIQP iterations", ".0f"),
]  # fmt: skip


def build_dompc(ipopt_tol: float | None = None):
    """do-mpc's CSTR MPC exactly as its example's template_model / template_mpc.

    ``ipopt_tol`` tightens IPOPT's tolerance (default: do-mpc's, IPOPT's 1e-8), to compare
    solutions of the same NLP rather than of IPOPT's stopping point.
    """
    ca, do_mpc = dompc_modules()
    model = do_mpc.model.Model("continuous", "SX")
    x = [model.set_variable("_x", n) for n in ("C_a", "C_b", "T_R", "T_K")]
    u = [model.set_variable("_u", n) for n in ("F", "Q_dot")]
    p = [model.set_variable("_p", n) for n in ("alpha", "beta")]
    f = _casadi_rhs(ca, x, u, p)
    for name, expr in zip(("C_a", "C_b", "T_R", "T_K"), f, strict=True):
        model.set_rhs(name, expr)
    model.setup()
    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon = cstr.HORIZON
    mpc.settings.n_robust = 1
    mpc.settings.open_loop = 0
    mpc.settings.t_step = cstr.DT
    mpc.settings.state_discretization = "collocation"
    mpc.settings.collocation_type = "radau"
    mpc.settings.collocation_deg = 2
    mpc.settings.collocation_ni = 1
    mpc.settings.store_full_solution = False
    mpc.settings.supress_ipopt_output()
    if ipopt_tol is not None:
        mpc.settings.nlpsol_opts["ipopt.tol"] = ipopt_tol
    mpc.scaling["_x", "T_R"] = 100
    mpc.scaling["_x", "T_K"] = 100
    mpc.scaling["_u", "Q_dot"] = 2000
    mpc.scaling["_u", "F"] = 100
    term = (model.x["C_b"] - cstr.C_B_REF) ** 2
    mpc.set_objective(mterm=term, lterm=term)
    mpc.set_rterm(F=cstr.RTERM[0], Q_dot=cstr.RTERM[1])
    for i, name in enumerate(("C_a", "C_b", "T_R", "T_K")):
        mpc.bounds["lower", "_x", name] = cstr.X_MIN[i]
        if np.isfinite(cstr.X_MAX[i]):
            mpc.bounds["upper", "_x", name] = cstr.X_MAX[i]
    for i, name in enumerate(("F", "Q_dot")):
        mpc.bounds["lower", "_u", name] = cstr.U_MIN[i]
        mpc.bounds["upper", "_u", name] = cstr.U_MAX[i]
    mpc.set_nl_cons(
        "T_R", model.x["T_R"], ub=cstr.T_R_MAX, soft_constraint=True,
        penalty_term_cons=cstr.T_R_PENALTY,
    )  # fmt: skip
    mpc.set_uncertainty_values(alpha=np.array(cstr.ALPHAS), beta=np.array(cstr.BETAS))
    mpc.setup()
    return mpc


def _casadi_rhs(ca, x, u, p):
    c_a, c_b, t_r, t_k = x
    f_in, q_dot = u
    alpha, beta = p
    k_1 = beta * cstr.K0_AB * ca.exp(-cstr.E_A_AB / (t_r + 273.15))
    k_2 = cstr.K0_BC * ca.exp(-cstr.E_A_BC / (t_r + 273.15))
    k_3 = cstr.K0_AD * ca.exp(-alpha * cstr.E_A_AD / (t_r + 273.15))
    t_dif = t_r - t_k
    return [
        f_in * (cstr.C_A0 - c_a) - k_1 * c_a - k_3 * c_a**2,
        -f_in * c_b + k_1 * c_a - k_2 * c_b,
        (k_1 * c_a * cstr.H_R_AB + k_2 * c_b * cstr.H_R_BC + k_3 * c_a**2 * cstr.H_R_AD)
        / (-cstr.RHO * cstr.CP)
        + f_in * (cstr.T_IN - t_r)
        + (cstr.K_W * cstr.A_R * (-t_dif)) / (cstr.RHO * cstr.CP * cstr.V_R),
        (q_dot + cstr.K_W * cstr.A_R * t_dif) / (cstr.M_K * cstr.CP_K),
    ]


class DompcController:
    """do-mpc's MPC behind the ``step(x)`` protocol of ``msmpc.closed_loop``."""

    def __init__(self, ipopt_tol: float | None = None) -> None:
        self.mpc = build_dompc(ipopt_tol)
        self.reset()

    def reset(self) -> None:
        """Start do-mpc from the example's initial state and guess."""
        self.mpc.reset_history()
        self.mpc.x0 = cstr.X0
        self.mpc.u0 = cstr.U0
        self.mpc.set_initial_guess()

    def step(self, x, **_ignored) -> np.ndarray:
        """One ``make_step`` (the reference is part of do-mpc's objective)."""
        return np.asarray(self.mpc.make_step(np.asarray(x).reshape(-1, 1))).ravel()


def run(controller, plant, steps: int, repeat: int = 1):
    """Run the closed loop ``repeat`` times (deterministic); keep the fastest median step.

    Returns the result and the controller's linearisation times of that run.
    """
    best = None
    for _ in range(repeat):
        res = msmpc.closed_loop(plant, controller, cstr.X0, steps, reference=cstr.x_reference())
        lin = list(getattr(controller, "linearize_time", []))
        if best is None or np.median(res.step_time) < np.median(best[0].step_time):
            best = (res, lin)
    return best


def compare(steps: int, repeat: int) -> tuple[list[dict], list[dict]]:
    """Run the three controllers on each plant; tabulate them and msmpc's per-step breakdown."""
    rows, breakdown = [], []
    sqp = dict(linearization="current", method="collocation")
    controllers = {
        "msmpc SQP": cstr.build_controller(**sqp, iterations="converge"),
        "msmpc SQP k=3": cstr.build_controller(**sqp, iterations=3),
        "msmpc RTI colloc.": cstr.build_controller(**sqp),
        "msmpc SL": cstr.build_controller("current"),
        "msmpc LTI": cstr.build_controller("fixed"),
        "do-mpc": DompcController(),
        "do-mpc, IPOPT 1e-12": DompcController(ipopt_tol=1e-12),
    }
    for name, (alpha, beta) in PLANTS.items():
        plant = cstr.true_plant(alpha, beta)
        results = {
            tool: run(ctrl, plant, steps, 1 if tool.startswith("do-mpc") else repeat)
            for tool, ctrl in controllers.items()
        }
        rows += [_row(name, tool, res, controllers[tool]) for tool, (res, _) in results.items()]
        (sl, lin), (fixed, _) = results["msmpc SL"], results["msmpc LTI"]
        breakdown.append(_breakdown(name, lin, sl, fixed))
    _add_margins(rows)
    return rows, breakdown


def _row(plant: str, tool: str, res, controller) -> dict:
    sqp = getattr(controller, "sqp_records", [])
    return {
        "plant": plant,
        "tool": tool,
        "cost": cstr.closed_loop_cost(res.x, res.u),
        "qps_median": float(np.median([r.qp_solves for r in sqp])) if sqp else 1.0,
        "sqp_converged": all(r.converged for r in sqp) if sqp else None,
        "max_T_R": float(res.x[:, 2].max()),
        "T_R_violation": float(max(0.0, res.x[:, 2].max() - cstr.T_R_MAX)),
        "final_C_b": float(res.x[-1, 1]),
        "step_ms_median": 1e3 * float(np.median(res.step_time)),
        "step_ms_p95": 1e3 * float(np.percentile(res.step_time, 95)),
        "x": res.x.tolist(),
    }


def _add_margins(rows: list[dict]) -> None:
    peer = {r["plant"]: r for r in rows if r["tool"] == "do-mpc"}
    nlp = {r["plant"]: r for r in rows if r["tool"] == "do-mpc, IPOPT 1e-12"}
    for r in rows:
        ref = peer[r["plant"]]
        r["cost_vs_nlp"] = r["cost"] / nlp[r["plant"]]["cost"] - 1.0
        r["speedup_vs_dompc"] = ref["step_ms_median"] / r["step_ms_median"]


def _breakdown(plant: str, linearize_time, res, fixed) -> dict:
    """Medians per step: linearise + update_systems, the rest of the step, the PIQP solve.

    ``added`` is what successive linearisation costs on top of a plain MPC step with fixed
    matrices: the SL loop's non-solver time minus the LTI loop's, over the QP solve.
    """
    lin = 1e3 * float(np.median(linearize_time))
    solve = 1e3 * float(np.median(res.solve_time + res.setup_time))
    rest = 1e3 * float(np.median(res.step_time - res.solve_time - res.setup_time))
    rest_fixed = 1e3 * float(np.median(fixed.step_time - fixed.solve_time - fixed.setup_time))
    return {
        "plant": plant,
        "linearize_ms": lin,
        "other_ms": rest - lin,
        "qp_solve_ms": solve,
        "step_ms": 1e3 * float(np.median(res.step_time)),
        "fixed_other_ms": rest_fixed,
        "added_over_solve": (rest - rest_fixed) / solve,
        "iterations_median": float(np.median(res.iterations)),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--repeat", type=int, default=3, help="msmpc runs per loop (best kept)")
    parser.add_argument("--json", type=Path, default=Path("results/benchmarks/nonlinear.json"))
    args = parser.parse_args(argv)
    threads = limit_blas_threads()
    t0 = time.perf_counter()
    rows, breakdown = compare(args.steps, args.repeat)
    print(table(rows, COMPARISON_COLUMNS))
    print()
    print(table(breakdown, BREAKDOWN_COLUMNS))
    write_json(
        args.json,
        {"machine": machine(), "threads": threads, "steps": args.steps,
         "repeat": args.repeat, "rows": rows,
         "breakdown": breakdown, "seconds": time.perf_counter() - t0},
    )  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
