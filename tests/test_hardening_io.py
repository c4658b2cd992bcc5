"""Files, the command line and the smaller validations of issue 22."""

import json
import os
import subprocess
import sys
import zipfile

import numpy as np
import pytest

import msmpc
from msmpc import storage
from msmpc.experiments import compare_robust_horizons, sample_parameters, trajectory_cost
from msmpc.io import check_writable

SYS = msmpc.LinearSystem(A=[[0, 1], [-3.0, 0]], B=[[0], [1.0]]).discretize(0.1)


def problem(**kw):
    opts = dict(systems=[SYS], horizon=5, u_min=-1, u_max=1,
                stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[1.0]]))  # fmt: skip
    opts.update(kw)
    return msmpc.MultiStageProblem(**opts)


def test_result_files_get_the_users_umask(tmp_path):
    old = os.umask(0o022)
    try:
        path = msmpc.solve(problem(), [0.5, 0.0]).save(tmp_path / "plan.npz")
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o644


@pytest.mark.parametrize("where", ["/proc/msmpc.json", "/sys/x/y.json", "/proc/self/../x.json"])
def test_outputs_on_virtual_file_systems_are_refused(where):
    with pytest.raises(msmpc.OutputError, match="virtual file system"):
        check_writable(where)


def test_cli_refuses_proc_before_the_run():
    out = subprocess.run(
        [sys.executable, "-m", "uccd", "reproduce", "ccd", "--json", "/proc/ccd.json"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 2
    assert len(out.stderr.strip().splitlines()) == 1 and "virtual file system" in out.stderr


def test_ctrl_c_while_importing_exits_130_with_one_line():
    code = (
        "import sys\n"
        "class Interrupt:\n"
        "    def find_spec(self, name, *args):\n"
        "        if name == 'uccd.cli':\n"
        "            raise KeyboardInterrupt\n"
        "sys.meta_path.insert(0, Interrupt())\n"
        "from uccd.__main__ import run\n"
        "sys.exit(run())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 130
    assert out.stderr.strip() == "uccd: interrupted (finished results were kept)"


@pytest.mark.parametrize(
    "content",
    [
        "[" * 100_000 + "]" * 100_000,  # deeper than json can parse
        json.dumps({"complete": True, "settings": {"fast": True}}),  # another schema
        json.dumps({"complete": True, "settings": "fast", "study": "ccd"}),
        json.dumps({"complete": True, "settings": {"fast": True}, "study": "msc-wcr"}),
        "not json at all",
    ],
)
def test_resume_treats_files_it_did_not_write_as_absent(tmp_path, content):
    from uccd.cli import _finished

    path = tmp_path / "ccd.json"
    path.write_text(content)
    assert _finished(path, True, "ccd") is None


def test_receding_records_are_a_bounded_ring():
    mpc = msmpc.MPC(problem(), max_records=5)
    x = np.array([0.5, 0.0])
    for _ in range(23):
        x = SYS.A @ x + SYS.B @ mpc.step(x)
    assert [r.stage for r in mpc.records] == list(range(18, 23))
    for _ in range(40):  # long after the records were read: still bounded
        x = SYS.A @ x + SYS.B @ mpc.step(x)
    assert len(mpc._log._pending) <= 2 * 5 + 1  # unread records stay bounded too
    assert [r.stage for r in mpc.records] == list(range(58, 63))
    with pytest.raises(msmpc.ValidationError, match="max_records"):
        msmpc.MPC(problem(), max_records=0)


def test_load_says_directory_and_caps_declared_sizes(tmp_path, monkeypatch):
    with pytest.raises(msmpc.ValidationError, match="is a directory"):
        msmpc.load(tmp_path)
    path = msmpc.solve(problem(), [0.5, 0.0]).save(tmp_path / "plan.npz")
    monkeypatch.setattr(storage, "MAX_MEMBER_BYTES", 16)
    with pytest.raises(msmpc.ValidationError, match="declares"):
        msmpc.load(path)


def test_files_written_before_the_new_fields_still_load(tmp_path):
    plan = msmpc.solve(problem(), [0.5, 0.0])
    path = plan.save(tmp_path / "plan.npz")
    old = tmp_path / "old.npz"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(old, "w") as dst:
        for info in src.infolist():
            data = src.read(info.filename)
            if info.filename == "__msmpc__.npy":
                arr = np.load(__import__("io").BytesIO(data))
                meta = json.loads(arr.tobytes().decode())
                for name in ("certificate_tol", "unique"):
                    meta["fields"].pop(name)
                buf = __import__("io").BytesIO()
                np.save(buf, np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8))
                data = buf.getvalue()
            dst.writestr(info, data)
    loaded = msmpc.load(old)
    assert loaded.unique is None and np.array_equal(loaded.z, plan.z)


def test_corrupted_field_values_are_validation_errors(tmp_path):
    path = tmp_path / "bad.npz"
    meta = {"type": "msmpc.control.Plan", "format": 1, "fields": {"x": {"nested": 1}}}
    np.savez(path, __msmpc__=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8))
    with pytest.raises(msmpc.ValidationError):
        msmpc.load(path)


def test_smaller_validations():
    prob = problem()
    with pytest.raises(msmpc.ShapeError, match="trajectory_cost"):
        trajectory_cost(prob, np.zeros((4, 3)), np.zeros((3, 1)))
    with pytest.raises(msmpc.ValidationError, match="feasibility_tol"):
        msmpc.solve(prob, [0.5, 0.0], feasibility_tol=-1.0)
    with pytest.raises(msmpc.ValidationError, match="robust_horizons"):
        compare_robust_horizons(prob, [7], [SYS], [[0.5, 0.0]], 3)
    with pytest.raises(msmpc.ValidationError, match="robust_horizons"):
        compare_robust_horizons(prob, ["ful"], [SYS], [[0.5, 0.0]], 3)
    plant = msmpc.DiscreteSystem(SYS.A, SYS.B, E=[[0.0], [0.1]])
    with pytest.raises(msmpc.ShapeError, match="rows for 10 steps"):
        msmpc.closed_loop(plant, msmpc.MPC(prob), [0.5, 0.0], 10, disturbance=np.zeros((3, 1)))
    with pytest.raises(msmpc.ShapeError, match="E takes"):
        msmpc.closed_loop(plant, msmpc.MPC(prob), [0.5, 0.0], 3, disturbance=np.zeros((3, 3)))
    bad_jacobian = msmpc.NonlinearSystem(
        lambda x, u, p: np.array([x[1], -x[0] + u[0]]), nx=2, nu=1, dt=0.1,
        jacobian=lambda x, u, p: (np.eye(3), np.ones((2, 1))),
    )  # fmt: skip
    with pytest.raises(msmpc.ModelError, match="jacobian must return"):
        bad_jacobian.linearize(np.zeros(2), np.zeros(1))
    f = msmpc.NonlinearSystem(lambda x, u, p: np.array([x[1], -x[0] + u[0]]), nx=2, nu=1)
    with pytest.raises(msmpc.ValidationError, match="positive semidefinite"):
        msmpc.ContinuousPlant(f, 0.1, process_noise=[[1.0, 2.0], [2.0, 1.0]])


def test_huge_polytopes_and_thin_sobol_sets():
    H = np.vstack([np.eye(2), -np.eye(2)])
    big = msmpc.Polytope(H * 1e200, np.full(4, 1e200))
    np.testing.assert_allclose(big.vertices(), [[-1, -1], [-1, 1], [1, -1], [1, 1]])
    huge = msmpc.Polytope(H, np.full(4, 1e200))
    assert np.abs(huge.vertices()).max() == pytest.approx(1e200)
    d = 8  # a simplex fills 1/8! of its box: rejection would never finish
    simplex = msmpc.Polytope(np.vstack([-np.eye(d), np.ones((1, d))]), np.r_[np.zeros(d), 1.0])
    pts = sample_parameters(simplex, 200, method="sobol", seed=3)
    assert pts.shape == (200, d) and simplex.contains(pts).all()
    np.testing.assert_array_equal(pts, sample_parameters(simplex, 200, method="sobol", seed=3))
