"""A loaded Plan's certificate is recomputed from the QP and point the file holds (issue 22).

No edit of a file can make a plan claim more than its data show: the residuals, the
status, the trajectories and the objective are re-derived on :func:`msmpc.load`.
"""

import io
import json
import zipfile

import numpy as np
import pytest

import msmpc
from msmpc.control.plan import UNVERIFIED

SYS = msmpc.LinearSystem(A=[[0, 1], [-3.0, 0]], B=[[0], [1.0]]).discretize(0.1)
META = "__msmpc__.npy"


def problem(systems=(SYS,), **kw):
    opts = dict(systems=list(systems), horizon=6, u_min=-1, u_max=1, x_max=[0.6, 5.0],
                stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[0.1]]))  # fmt: skip
    opts.update(kw)
    return msmpc.MultiStageProblem(**opts)


def rewrite(path, out, fields=None, arrays=None):
    """Copy the result file ``path`` to ``out``, editing JSON fields and array members."""
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            data = src.read(info.filename)
            if info.filename == META and fields:
                meta = json.loads(np.load(io.BytesIO(data)).tobytes().decode())
                fields(meta["fields"])
                data = _npy(np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8))
            name = info.filename[2:-4] if info.filename.startswith("a/") else None
            if arrays and name in arrays:
                data = _npy(arrays[name](np.load(io.BytesIO(data))))
            dst.writestr(info, data)
    return out


def _npy(arr):
    buf = io.BytesIO()
    np.save(buf, arr)
    return buf.getvalue()


def members(path):
    with zipfile.ZipFile(path) as zf:
        return {n[2:-4] for n in zf.namelist() if n.startswith("a/")}


def test_a_saved_plan_loads_certified_with_the_residuals_recomputed(tmp_path):
    plan = msmpc.solve(problem(), [0.5, 0.0])
    path = plan.save(tmp_path / "plan.npz")
    loaded = msmpc.load(path)
    assert loaded.status == "optimal" and loaded.is_optimal()
    assert np.array_equal(loaded.u, plan.u) and np.array_equal(loaded.x, plan.x)
    assert loaded.objective == plan.objective
    res = loaded.kkt.residuals()
    assert (res.primal, res.dual, res.complementarity) == (
        loaded.primal_residual,
        loaded.dual_residual,
        loaded.complementarity,
    )
    # the plan's z and the point's z are one array, stored once; the QP's matrices as CSC
    assert "z" in members(path) and "kkt.z" not in members(path)
    assert {"kkt.P.data", "kkt.A.indices", "kkt.G.indptr"} <= members(path)


def test_a_file_that_claims_optimal_for_a_wrong_point_loads_inaccurate(tmp_path):
    plan = msmpc.solve(problem(), [0.5, 0.0])
    path = plan.save(tmp_path / "plan.npz")
    wrong_u = plan.kkt.u_index[0, 0, 0]

    def push(z):
        z = z.copy()
        z[wrong_u] += 0.05
        return z

    def claim(fields):  # the stated residuals say all is well
        for name in ("primal_residual", "dual_residual", "complementarity"):
            fields[name] = {"float": "0.0"}

    loaded = msmpc.load(rewrite(path, tmp_path / "edited.npz", claim, {"z": push}))
    assert loaded.status == "inaccurate" and not loaded.is_optimal()
    assert max(loaded.primal_residual, loaded.dual_residual) > loaded.certificate_tol
    assert loaded.u[0, 0, 0] == pytest.approx(plan.u[0, 0, 0] + 0.05)


def test_edited_trajectories_are_rederived_from_the_certified_point(tmp_path):
    plan = msmpc.solve(problem(), [0.5, 0.0])
    path = plan.save(tmp_path / "plan.npz")
    edited = rewrite(path, tmp_path / "edited.npz", arrays={"u": lambda u: u + 1.0,
                                                            "x": lambda x: 0 * x})  # fmt: skip
    loaded = msmpc.load(edited)
    assert loaded.is_optimal() and np.array_equal(loaded.u, plan.u)
    assert np.array_equal(loaded.x, plan.x)


def test_a_loose_certificate_tolerance_in_the_file_is_refused(tmp_path):
    path = msmpc.solve(problem(), [0.5, 0.0]).save(tmp_path / "plan.npz")

    def loosen(fields):
        fields["certificate_tol"] = {"float": "1e300"}

    with pytest.raises(msmpc.ValidationError, match="certificate_tol"):
        msmpc.load(rewrite(path, tmp_path / "edited.npz", loosen))


@pytest.mark.parametrize(
    "member, edit, match",
    [
        ("kkt.A.indices", lambda a: a + 10**6, "corrupted|readable"),
        ("kkt.q", lambda q: q[:-1], r"kkt\.q has shape"),
        ("kkt.u_index", lambda i: i + 10**6, r"kkt\.u_index must hold variable indices"),
        ("kkt.y", lambda v: v[:-1], r"kkt\.y has shape"),
    ],
)
def test_a_point_that_does_not_fit_its_qp_is_refused(tmp_path, member, edit, match):
    path = msmpc.solve(problem(), [0.5, 0.0]).save(tmp_path / "plan.npz")
    with pytest.raises(msmpc.ValidationError, match=match):
        msmpc.load(rewrite(path, tmp_path / "edited.npz", arrays={member: edit}))


def test_claims_the_file_cannot_back_load_unverified(tmp_path):
    path = msmpc.solve(problem(), [0.5, 0.0]).save(tmp_path / "plan.npz")

    def verdict(fields):
        fields["status"] = {"value": "infeasible"}

    loaded = msmpc.load(rewrite(path, tmp_path / "infeasible.npz", verdict))
    assert loaded.status == UNVERIFIED and "saved as 'infeasible'" in loaded.solver_status

    def no_qp(fields):
        fields.pop("kkt")

    loaded = msmpc.load(rewrite(path, tmp_path / "old.npz", no_qp))
    assert loaded.status == UNVERIFIED and not loaded.is_optimal()
    assert "holds no QP" in loaded.solver_status


def test_a_non_claim_is_kept_as_saved(tmp_path):
    path = msmpc.solve(problem(), [0.5, 0.0]).save(tmp_path / "plan.npz")

    def budget(fields):
        fields["status"] = {"value": "max_iter"}

    assert msmpc.load(rewrite(path, tmp_path / "budget.npz", budget)).status == "max_iter"


@pytest.mark.parametrize("solver", ["auto", "piqp", "daqp"])
def test_controller_plans_in_odd_units_load_certified(tmp_path, solver):
    """States x1e6, inputs x1e-4, cost x1e-8: the recomputed certificate is the same."""
    T, Tu = np.diag([1e6, 1e6]), np.array([[1e-4]])
    A = T @ SYS.A @ np.linalg.inv(T)
    B = T @ SYS.B @ np.linalg.inv(Tu)
    scaled = msmpc.DiscreteSystem(A, B)
    other = msmpc.DiscreteSystem(A * 1.01, B * 0.9)
    Ti, Tui = np.linalg.inv(T), np.linalg.inv(Tu)
    cost = msmpc.QuadraticCost(Q=1e-8 * Ti @ Ti, R=1e-9 * Tui @ Tui)
    prob = problem(
        (scaled, other), u_min=-1e4, u_max=1e4, x_max=[6e5, 5e6], stage_cost=cost, robust_horizon=1
    )
    mpc = msmpc.MPC(prob, solver=solver)
    mpc.step([5e5, 0.0])
    plan = mpc.last_plan
    loaded = msmpc.load(plan.save(tmp_path / "plan.npz"))
    assert plan.is_optimal() and loaded.is_optimal()
    assert np.array_equal(loaded.u, plan.u)
    assert loaded.primal_residual == plan.primal_residual


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda f: f.__setitem__("status", {"int": 5}), "'status' of Plan holds .* 'int', not str"),
        (lambda f: f.__setitem__("objective", {"value": "1"}), "'objective' .* not float"),
        (lambda f: f.__setitem__("unique", {"value": "yes"}), "'unique' .* not bool | None"),
        (lambda f: f.__setitem__("weights", f["z"]), r"'weights' of Plan has shape \(20,\)"),
        (lambda f: f.__setitem__("slack_owner", {"value": "x"}), "'slack_owner' .* ndarray"),
    ],
)
def test_fields_of_the_wrong_type_or_shape_are_refused(tmp_path, edit, match):
    path = msmpc.solve(problem(), [0.5, 0.0]).save(tmp_path / "plan.npz")
    with pytest.raises(msmpc.ValidationError, match=match):
        msmpc.load(rewrite(path, tmp_path / "edited.npz", edit))


def test_a_closed_loop_whose_arrays_disagree_is_refused(tmp_path):
    res = msmpc.closed_loop(SYS, msmpc.MPC(problem()), [0.5, 0.0], steps=5)
    path = res.save(tmp_path / "loop.npz")
    assert msmpc.load(path).steps == 5
    shorter = rewrite(path, tmp_path / "edited.npz", arrays={"solve_time": lambda t: t[:-1]})
    with pytest.raises(msmpc.ValidationError, match=r"'solve_time' .* shape \(4,\)"):
        msmpc.load(shorter)
