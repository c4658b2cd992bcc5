"""Shared helpers of the benchmark scripts: machine description, BLAS threads, JSON output."""

from __future__ import annotations

import json
import os
import platform
import resource
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np


def limit_blas_threads() -> dict[str, Any]:
    """Pin BLAS to one thread (small matrices; avoids thread start-up in the loop)."""
    try:
        from threadpoolctl import threadpool_info, threadpool_limits

        threadpool_limits(1)
        return {
            "threadpoolctl": [
                {k: d.get(k) for k in ("internal_api", "num_threads", "version")}
                for d in threadpool_info()
            ]
        }
    except ImportError:
        return {"threadpoolctl": "not installed (pip install '.[bench]')"}


def machine() -> dict[str, Any]:
    import piqp
    import qpsolvers
    import scipy

    return {
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "piqp": getattr(piqp, "__version__", "?"),
        "piqp_instruction_set": str(getattr(piqp, "instruction_set", "?")),
        "qpsolvers": qpsolvers.__version__,
        "OPENBLAS_CORETYPE": os.environ.get("OPENBLAS_CORETYPE"),
    }


def median_time(fn, repeat: int) -> tuple[float, Any]:
    """Median wall time of ``repeat`` calls of ``fn`` and the last result."""
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def write_json(path: Path, payload: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"created": time.strftime("%Y-%m-%dT%H:%M:%S"), **payload}
    path.write_text(json.dumps(payload, indent=2, default=float))
    print(f"wrote {path}")


def table(rows: list[dict[str, Any]], columns: list[tuple[str, str, str]]) -> str:
    """Format rows as a Markdown table; columns are (key, header, format)."""
    head = "| " + " | ".join(h for _, h, _ in columns) + " |"
    sep = "|" + "|".join("---:" for _ in columns) + "|"

    def cell(row: dict[str, Any], key: str, fmt: str) -> str:
        value = row.get(key)
        if value is None:
            return "—"
        return format(value, fmt) if fmt else str(value)

    body = ["| " + " | ".join(cell(r, k, f) for k, _, f in columns) + " |" for r in rows]
    return "\n".join([head, sep, *body])


def sasa_grid_problem(
    S: int, N: int, branching: str = "delayed", robust_horizon: int = 1, dt: float = 1 / 99
):
    r"""Build the SASA tree of the benchmarks: S scenarios on a (k, J) grid, step ``dt``.

    A stagewise tree branches over the four (k, J) box vertices.  Terminal cost
    :math:`\tfrac12 200\,\xi_2^2 - \xi_1`, :math:`|u| \le 1`, per-scenario terminal bound
    :math:`\xi_1 \le 1/k`.
    """
    import msmpc

    if branching == "stagewise":
        kj = np.array([(k, j) for k in (2.4, 3.6) for j in (0.55, 1.45)])
    else:
        nk = int(np.sqrt(S))
        ks, js = np.linspace(2.4, 3.6, nk), np.linspace(0.55, 1.45, S // nk)
        kj = np.array([(k, j) for k in ks for j in js])
    systems = [
        msmpc.LinearSystem([[0, 1], [-k / j, 0]], [[0], [1 / j]]).discretize(dt, "zoh")
        for k, j in kj
    ]
    return msmpc.MultiStageProblem(
        systems=systems,
        horizon=N,
        robust_horizon=robust_horizon,
        branching=branching,
        terminal_cost=msmpc.QuadraticCost(Q=np.diag([0.0, 200.0]), q=[-1.0, 0.0]),
        u_min=-1.0,
        u_max=1.0,
        terminal_x_max=np.column_stack([1.0 / kj[:, 0], np.full(len(kj), np.inf)]),
    )


def dompc_modules():
    """Return ``(casadi, do_mpc)`` imported quietly, casadi's legacy numpy behaviour kept."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import casadi as ca
        import do_mpc

    try:  # keep casadi's legacy numpy behaviour, without its notice on every run
        ca.GlobalOptions.setNumpyMode(-1)
    except AttributeError:
        pass
    return ca, do_mpc
