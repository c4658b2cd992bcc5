"""msmpc's default step against TinyMPC on TinyMPC's own cart-pole and quadrotor, one run.

TinyMPC (``tinympc`` from PyPI, 0.0.8) needs numpy < 2, which msmpc's environment cannot
take, so it runs in a venv of its own (``--tinympc-python``; made on first use with
``python -m venv`` and ``pip install tinympc==0.0.8``), called by this script as a worker
on the same data in the same run, with its examples' settings (cart-pole ρ = 1 and the
default tolerances, quadrotor ρ = 5 and ``max_iter`` 100).  Two caches: the C++ set-up's,
and the one ``compute_cache_terms()`` sets (its Riccati iterated to 1e-10).

The QP on msmpc's side (:func:`same_qp`).  TinyMPC's ``N`` counts knot points (``N - 1``
inputs); its primal step runs the cached gains of a Riccati recursion, whose matrix ``P∞``
is the terminal Hessian of that step (ADMM's terminal augmentation ``ρI`` included) with
the linear term ``-P∞ x_ref``, and its stage costs are the ones its set-up stored, which
are ``Q + ρI`` and ``R + ρI`` (read in ``tiny_api.cpp``: the set-up adds ``ρI`` to the
costs, and its Riccati adds ``ρI`` again).  So the QP its ADMM converges to has those
stage costs on the deviations from the references and the terminal cost
``½ x_Nᵀ (P∞ - ρI) x_N - x_refᵀ P∞ x_N``; ``compute_cache_terms()`` replaces ``P∞`` and
the gains by those of ``Q + ρI``, ``R + ρI`` but leaves the stored costs, so its QP has
the stage Hessians ``Q``, ``R`` with the linear terms of ``Q + ρI``.  msmpc solves each by
its default ``MPC`` step (condensed DAQP, certified), and so does the bare DAQP floor of
``small_problems.py``; the closed loops agree to what TinyMPC's tolerance (1e-3 by
default) leaves.  With ``compute_cache_terms()`` the unstable cart-pole's loop diverges —
TinyMPC's and the exact solution's of that QP alike — and TinyMPC needs ~1 ms a step.

Columns: median µs per step (TinyMPC: ``set_x0`` + ``solve`` from Python), the loops'
largest state difference, how far msmpc's loop ends from the reference, and TinyMPC's
largest cost excess along its loop (the QP's optimum with TinyMPC's first input fixed,
minus the optimum, relative to the first state's optimal cost).

    python benchmarks/vs_tinympc.py [--repeat 5] [--tinympc-python PATH] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
VENV = HERE.parent / "results" / "tinympc-venv"
TINYMPC = "tinympc==0.0.8"
#: TinyMPC's example settings per case: (rho, setup keyword arguments).
SETTINGS = {"cart-pole (TinyMPC)": (1.0, {}), "quadrotor (TinyMPC)": (5.0, {"max_iter": 100})}


# ---- the worker: runs in TinyMPC's venv (numpy and tinympc only) ----------------------------
def _tinympc_loop(s, settings: dict, recompute: bool):
    """One closed loop of TinyMPC: per-step seconds, states, controls, ``P∞``."""
    import tinympc

    A, B = s["A"], s["B"]
    m = tinympc.TinyMPC()
    m.setup(A, B, s["Q"], s["R"], int(s["N"]), rho=float(s["rho"]), u_min=s["u_min"],
            u_max=s["u_max"], **settings)  # fmt: skip
    if recompute:
        m.compute_cache_terms()
    m.set_x_ref(s["x_ref"])
    times, x, xs, us = [], s["x0"].copy(), [s["x0"].copy()], []
    for _k in range(int(s["steps"])):
        t0 = time.perf_counter()
        m.set_x0(x)
        u = m.solve()["controls"]
        times.append(time.perf_counter() - t0)
        x = A @ x + B @ u
        xs.append(x)
        us.append(u)
    return float(np.median(times)), np.array(xs), np.array(us)


def worker(spec_path: str, out_path: str) -> None:
    """Run TinyMPC's loops of the spec (npz), both caches; write times, states, controls, P∞."""
    import tinympc

    s = np.load(spec_path)
    settings = json.loads(str(s["settings"]))
    out = {}
    for name, recompute in (("setup", False), ("recomputed", True)):
        runs = [_tinympc_loop(s, settings, recompute) for _ in range(int(s["repeat"]) + 1)]
        out[f"{name}_step_s"] = min(r[0] for r in runs[1:])  # the first loop warms up
        out[f"{name}_xs"], out[f"{name}_us"] = runs[-1][1], runs[-1][2]
    m = tinympc.TinyMPC()  # P∞ to 1e-10 (compute_cache_terms' own iteration)
    m.setup(s["A"], s["B"], s["Q"], s["R"], int(s["N"]), rho=float(s["rho"]))
    out["recomputed_Pinf"] = m.compute_cache_terms()[1]
    rho, n_x, n_u = float(s["rho"]), len(s["Q"]), len(s["R"])
    # the set-up keeps Q + ρI, R + ρI as its costs and adds ρI again in its Riccati
    out["setup_Pinf"] = setup_pinf(s["A"], s["B"], s["Q"] + rho * np.eye(n_x),
                                   s["R"] + rho * np.eye(n_u), rho)  # fmt: skip
    np.savez(out_path, **out)


def setup_pinf(A, B, Q, R, rho: float) -> np.ndarray:
    """Return the ``P∞`` of TinyMPC's C++ set-up (``tiny_api.cpp``, 0.0.8), recomputed here.

    The Riccati recursion with ``Q + ρI``, ``R + ρI`` from ``P = ρI``, stopped when the gain
    moves by less than 1e-5 in one step (at most 1000 steps): on the unstable cart-pole
    that stops before the fixed point, so the set-up's terminal cost is another matrix than
    ``compute_cache_terms``' (which iterates to 1e-10).
    """
    Q1, R1 = Q + rho * np.eye(len(Q)), R + rho * np.eye(len(R))
    P, K_prev = rho * np.eye(len(Q)), np.zeros((B.shape[1], len(Q)))
    for _ in range(1000):
        K = np.linalg.solve(R1 + B.T @ P @ B, B.T @ P @ A)
        P_new = Q1 + A.T @ P @ (A - B @ K)
        if np.abs(K - K_prev).max() < 1e-5:
            return P_new
        K_prev, P = K, P_new
    return P_new


# ---- the parent: msmpc's side ------------------------------------------------------------
def tinympc_python(path: Path | None) -> Path:
    """Return a Python that imports tinympc, making the venv at ``VENV`` when needed."""
    python = path or VENV / "bin" / "python"
    if python.exists() and subprocess.run([str(python), "-c", "import tinympc"],
                                          capture_output=True).returncode == 0:  # fmt: skip
        return python
    if path is not None:
        raise SystemExit(f"{python} cannot import tinympc; pip install {TINYMPC} there")
    print(f"[tinympc] making {VENV} ({TINYMPC}, about a minute) ...", file=sys.stderr)
    subprocess.run([sys.executable, "-m", "venv", str(VENV)], check=True)
    subprocess.run([str(python), "-m", "pip", "install", "-q", TINYMPC], check=True)
    return python


def tinympc_data(name: str, repeat: int) -> dict:
    """TinyMPC's problem data of a case (small_problems' builders hold its example's data)."""
    import small_problems as sp

    prob, x0, steps = sp.PEERS[name]()
    rho, settings = SETTINGS[name]
    x_ref = np.zeros(prob.nx) if prob.references[0] is None else prob.references[0][0]
    return {"A": prob.A[0, 0], "B": prob.B[0, 0], "Q": prob.stage_cost.Q, "R": prob.stage_cost.R,
            "N": prob.horizon, "rho": rho, "u_min": prob.input_bounds[0][0],
            "u_max": prob.input_bounds[1][0], "x_ref": x_ref, "x0": x0, "steps": steps,
            "repeat": repeat, "settings": json.dumps(settings)}  # fmt: skip


def run_worker(python: Path, data: dict, tmp: Path) -> dict:
    spec, out = tmp / "spec.npz", tmp / "out.npz"
    np.savez(spec, **data)
    # TinyMPC prints a line per solve to stdout: sent to /dev/null (not timed against it)
    subprocess.run([str(python), __file__, "--worker", str(spec), str(out)], check=True,
                   stdout=subprocess.DEVNULL)  # fmt: skip
    with np.load(out) as r:
        return {k: r[k] for k in r.files}


def same_qp(data: dict, Pinf: np.ndarray, variant: str):
    """Return the QP TinyMPC's ADMM converges to, as an msmpc problem (module docstring).

    TinyMPC's set-up stores ``Q + ρI``, ``R + ρI`` as its costs (their linear terms are
    ``-(Q + ρI) x_ref``) and caches the Riccati of ``Q + 2ρI``, ``R + 2ρI``: its QP has the
    stage costs ``Q + ρI``, ``R + ρI``.  ``compute_cache_terms()`` caches the Riccati of
    ``Q + ρI``, ``R + ρI`` but leaves the stored costs: stage Hessians ``Q``, ``R`` with
    the linear term ``-(Q + ρI) x_ref`` (a reference moved by ``ρ Q⁻¹ x_ref``).
    """
    import msmpc

    rho, x_ref = data["rho"], data["x_ref"]
    eye_x, eye_u = np.eye(len(x_ref)), np.eye(len(data["R"]))
    if variant == "setup":
        stage = msmpc.QuadraticCost(Q=data["Q"] + rho * eye_x, R=data["R"] + rho * eye_u)
    else:
        stage = msmpc.QuadraticCost(Q=data["Q"], R=data["R"], q=-rho * x_ref)
    return msmpc.MultiStageProblem(
        systems=[msmpc.DiscreteSystem(data["A"], data["B"])], horizon=data["N"] - 1,
        stage_cost=stage,
        terminal_cost=msmpc.QuadraticCost(Q=Pinf - rho * eye_x, q=-rho * x_ref),
        u_min=data["u_min"], u_max=data["u_max"], x_ref=x_ref,
    )  # fmt: skip


def cost_gap(prob, xs: np.ndarray, us: np.ndarray) -> float:
    """Largest cost excess of TinyMPC's applied inputs along its loop, over the first optimum.

    At each state of TinyMPC's loop: the QP's optimum with the first input fixed to
    TinyMPC's minus the QP's optimum, relative to the first state's optimal cost.
    """
    import msmpc

    scale = max(abs(msmpc.solve(prob, xs[0]).objective), 1e-12)
    worst = 0.0
    for x, u in zip(xs[:-1], us, strict=True):
        if not np.all(np.isfinite(x)) or np.abs(x).max() > 1e6:
            return float("inf")  # the loop diverged
        worst = max(worst, _plan_cost(prob, x, u) - msmpc.solve(prob, x).objective)
    return worst / scale


def main() -> None:
    if len(sys.argv) == 4 and sys.argv[1] == "--worker":
        worker(sys.argv[2], sys.argv[3])
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--tinympc-python", type=Path, default=None)
    parser.add_argument("--json", type=Path, default=Path("results/benchmarks/vs_tinympc.json"))
    args = parser.parse_args()
    sys.path.insert(0, str(HERE))
    from _common import limit_blas_threads, machine, table, write_json

    limit_blas_threads()
    rows = case_rows(tinympc_python(args.tinympc_python), args.repeat)
    print(table(rows, COLUMNS))
    write_json(args.json, {"machine": machine(), "settings": {"repeat": args.repeat,
               "tinympc": TINYMPC}, "rows": rows})  # fmt: skip


COLUMNS = [("case", "case", ""), ("tinympc", "TinyMPC cache", ""),
           ("floor_us", "DAQP floor µs", ".1f"), ("msmpc_us", "msmpc µs", ".1f"),
           ("tinympc_us", "TinyMPC µs", ".1f"), ("tiny_over_msmpc", "TinyMPC / msmpc", ".2f"),
           ("msmpc_over_floor", "msmpc / floor", ".2f"), ("dx", "loops max |Δx|", ".1e"),
           ("final", "msmpc loop's final |x - x_ref|", ".1e"),
           ("gap", "TinyMPC cost gap", ".1e")]  # fmt: skip


def case_rows(python: Path, repeat: int) -> list[dict]:
    import tempfile

    import small_problems as sp

    import msmpc

    rows = []
    for name in SETTINGS:
        data = tinympc_data(name, repeat)
        with tempfile.TemporaryDirectory() as tmp:
            tiny = run_worker(python, data, Path(tmp))
        plant = (data["A"], data["B"])
        for variant, label in (("setup", "set-up cache"), ("recomputed", "compute_cache_terms()")):
            prob = same_qp(data, tiny[f"{variant}_Pinf"], variant)
            makers = {"floor": lambda p=prob: sp.floor_controller(p),
                      "msmpc": lambda p=prob: msmpc.MPC(p)}  # fmt: skip
            t, _ = sp.interleaved_medians(makers, data["x0"], data["steps"], plant, repeat)
            xs = sp.timed_loop(msmpc.MPC(prob).step, data["x0"], data["steps"], plant)[1]
            step = float(tiny[f"{variant}_step_s"])
            rows.append({
                "case": name, "tinympc": label, "floor_us": 1e6 * t["floor"],
                "msmpc_us": 1e6 * t["msmpc"], "tinympc_us": 1e6 * step,
                "tiny_over_msmpc": step / t["msmpc"], "msmpc_over_floor": t["msmpc"] / t["floor"],
                "dx": float(np.abs(xs - tiny[f"{variant}_xs"]).max()),
                "final": float(np.abs(xs[-1] - data["x_ref"]).max()),
                "gap": cost_gap(prob, tiny[f"{variant}_xs"], tiny[f"{variant}_us"]),
            })  # fmt: skip
            print(f"[tinympc] {name}, {label}: TinyMPC {1e6 * step:.1f} µs, msmpc "
                  f"{1e6 * t['msmpc']:.1f} µs", file=sys.stderr)  # fmt: skip
    return rows


def _plan_cost(prob, x0: np.ndarray, u_first: np.ndarray) -> float:
    """Return the QP's optimal cost with the first input fixed to ``u_first`` (TinyMPC's)."""
    import msmpc

    lo, up = (b.copy() for b in prob.input_bounds)
    lo[0], up[0] = u_first, u_first
    return msmpc.solve(prob.with_options(u_min=lo, u_max=up), x0).objective


if __name__ == "__main__":
    main()
