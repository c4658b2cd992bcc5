"""The tree interior point's factorisation in numba against the same loops in C (gcc -O3).

The backward Riccati sweep of ``msmpc.solvers._tree_kernels._factor`` (blocks, Cholesky of
the decision blocks, Schur complement, the ``E' P E`` push into the parents) written in C
with ``restrict`` pointers (``benchmarks/tree_factor.c``), compiled here by ``gcc -O3
-march=native`` into a temporary shared library and called through ctypes on the same
batched layout (the rotating masses' 20-step loop, S = 9 and 81) with the same random
inequality weights, alternating with the numba kernel in one process.  A measure of what
the numba kernels leave on the table, not code msmpc ships: the sweep reads three
lane-major streams per multiply-add, so both are bound by the second-level cache, and C
gains nothing measurable (docs/benchmarks.md).  Needs a C compiler (``cc``); without one
it says so and exits 0.

    python benchmarks/tree_kernel_c.py [--repeat 200] [--json PATH]
"""

from __future__ import annotations

import argparse
import ctypes
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import limit_blas_threads, machine, table, write_json

C_SOURCE = Path(__file__).with_name("tree_factor.c")

COLUMNS = [("S", "S", ""), ("nodes", "nodes", ""), ("numba_ms", "numba ms", ".3f"),
           ("c_ms", "C (gcc -O3 -march=native) ms", ".3f"), ("ratio", "numba / C", ".2f"),
           ("diff", "max rel. diff", ".1e")]  # fmt: skip


def _library(where: Path):
    compiler = shutil.which("cc") or shutil.which("gcc")
    if compiler is None:
        return None
    src, lib = where / "factor.c", where / "libfactor.so"
    src.write_text(C_SOURCE.read_text())
    subprocess.run([compiler, "-O3", "-march=native", "-fPIC", "-shared", "-o", str(lib),
                    str(src)], check=True)  # fmt: skip
    out = ctypes.CDLL(str(lib))
    out.factor.restype = ctypes.c_int
    return out


def _row(lib, robust_horizon: int, repeat: int) -> dict:
    import tree_solver

    from msmpc.solvers import _tree_kernels as kernels

    lay, _ = tree_solver._loop_node_qps(robust_horizon)
    L = lay.kernel
    M, Pm, S, Q, acc = kernels.new_work(L, lay.max_lanes, lay.max_nv)[:5]
    rng = np.random.default_rng(7)
    W_r, W_b = rng.uniform(0.1, 10.0, int(L[22][-1])), rng.uniform(0.1, 10.0, L[19].size)
    delta = 1e-11 * lay.hessian_scale
    if W_r.size:
        raise SystemExit("the C port covers bounds only (these trees have no rows)")
    M2, P2, S2, Q2, acc2 = (np.zeros_like(a) for a in (M, Pm, S, Q, acc))

    def ptr(a):
        return a.ctypes.data_as(ctypes.c_void_p)

    args = ([ctypes.c_int64(L[1].size)] + [ptr(L[i]) for i in (0, 1, 2, 3, 4, 5, 6, 7, 10, 11,
            12, 13, 14, 16, 17)] + [ctypes.c_int64(L[18].size), ptr(L[18]), ptr(W_b),
            ctypes.c_double(delta), ptr(M2), ptr(P2), ptr(S2), ptr(Q2), ptr(acc2)])  # fmt: skip

    def numba_call():
        kernels._factor(L, W_r, W_b, delta, M, Pm, S, Q, acc)

    def c_call():
        lib.factor(*args)

    times = {"numba": [], "c": []}
    for _ in range(3):
        for name, fn in (("numba", numba_call), ("c", c_call)):
            fn()
            t0 = time.perf_counter()
            for _ in range(repeat):
                fn()
            times[name].append((time.perf_counter() - t0) / repeat)
    t_numba, t_c = np.median(times["numba"]), np.median(times["c"])
    scale = max(float(np.abs(M).max()), 1.0)
    diff = max(float(np.abs(M - M2).max()), float(np.abs(Pm - P2).max())) / scale
    return {
        "S": robust_horizon and 9**robust_horizon,
        "nodes": int(L[24].size),
        "numba_ms": 1e3 * t_numba,
        "c_ms": 1e3 * t_c,
        "ratio": t_numba / t_c,
        "diff": diff,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=200)
    parser.add_argument("--json", type=Path, default=Path("results/benchmarks/tree_kernel_c.json"))
    args = parser.parse_args()
    if args.repeat < 1:
        parser.error("--repeat must be at least 1")
    blas = limit_blas_threads()
    with tempfile.TemporaryDirectory() as tmp:
        lib = _library(Path(tmp))
        if lib is None:
            print("no C compiler (cc, gcc) on this machine: nothing to compare")
            return
        rows = [_row(lib, r, args.repeat) for r in (1, 2)]
    print(table(rows, COLUMNS))
    write_json(args.json, {"machine": machine(), "blas": blas, "rows": rows})


if __name__ == "__main__":
    main()
