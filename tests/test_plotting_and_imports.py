import subprocess
import sys

import numpy as np
import pytest

import msmpc
from msmpc import plotting


def test_import_is_light():
    code = "import sys, msmpc; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def _fresh(code):
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return out.stdout.strip()


def test_import_loads_no_engine():
    # ``import msmpc`` is the namespace and the errors; every name is imported on first use
    loaded = _fresh("import sys, msmpc; print(sorted(m for m in sys.modules if m.startswith(("
                    "'scipy', 'networkx', 'matplotlib', 'qpsolvers', 'piqp', 'msmpc.'))))")  # fmt: skip
    assert loaded == "['msmpc._version', 'msmpc.errors']"


def test_lazy_names_are_the_real_objects():
    from msmpc.control.mpc import MPC
    from msmpc.qp import assemble

    assert msmpc.MPC is MPC and msmpc.qp.assemble is assemble
    assert set(msmpc._LAZY) <= set(msmpc.__all__)
    for name in msmpc.__all__:
        assert getattr(msmpc, name).__name__ == name or name == "__version__"
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        msmpc.nope  # noqa: B018


def test_native_solve_never_imports_qpsolvers_or_networkx():
    code = (
        "import sys, msmpc\n"
        "sys_ = msmpc.LinearSystem([[0, 1], [0, 0]], [[0], [1]]).discretize(0.1)\n"
        "p = msmpc.MultiStageProblem([sys_, sys_], horizon=5, robust_horizon=1, u_min=-1, u_max=1)\n"
        "msmpc.MPC(p, solver='piqp').step([1, 0]); msmpc.MPC(p).step([1, 0])\n"
        "print('qpsolvers' in sys.modules, 'networkx' in sys.modules)"
    )
    assert _fresh(code) == "False False"


def test_public_namespace_is_explicit():
    assert set(msmpc.__all__) <= set(dir(msmpc))
    assert "plotting" not in msmpc.__all__


def test_figures_are_written(tmp_path, sasa_problem):
    prob = sasa_problem(robust_horizon=2, horizon=20)
    plan = msmpc.solve(prob, [0.0, 0.0])
    fig = plan.plot(
        tmp_path / "plan.png",
        dt=1 / 20,
        state_labels=[r"$\xi_1$ [rad]", r"$\xi_2$ [rad/s]"],
        input_labels=["u [N m]"],
    )
    assert len(fig.axes) == 3
    sys_ = msmpc.LinearSystem([[0, 1], [-3.0, 0]], [[0], [1.0]]).discretize(1 / 20)
    res = msmpc.closed_loop(sys_, msmpc.MPC(prob, mode="shrinking"), [0.0, 0.0], 20)
    res.plot(tmp_path / "loop.pdf")
    plotting.plot_tree(
        msmpc.ScenarioTree.stagewise(3, horizon=4, robust_horizon=2), path=tmp_path / "tree.png"
    )
    for name in ("plan.png", "loop.pdf", "tree.png"):
        assert (tmp_path / name).stat().st_size > 5000
    import matplotlib.pyplot as plt

    plt.close("all")
    assert np.isfinite(plan.objective)


def test_closed_loop_figures_say_what_the_data_are(tmp_path):
    """Time in the model's unit, references only where tracked, set-up apart (issue 27)."""
    import matplotlib.pyplot as plt

    sys_ = msmpc.LinearSystem([[0, 1], [-3.0, 0]], [[0], [1.0]]).discretize(0.005)
    prob = msmpc.MultiStageProblem(
        [sys_], horizon=10, u_min=-5, u_max=5,
        stage_cost=msmpc.QuadraticCost(Q=np.diag([1.0, 0.0]), R=[[0.01]]),
    )  # fmt: skip
    res = msmpc.closed_loop(sys_, msmpc.MPC(prob), [0.0, 0.0], 12, x_ref=[0.5, 0.0])
    fig = res.plot(tmp_path / "loop.png", time_unit="h")
    axes = fig.axes
    assert axes[-1].get_xlabel() == "time [h]"
    assert [line.get_label() for line in axes[0].lines] == ["state", "reference"]
    assert [line.get_label() for line in axes[1].lines] == ["state"]  # untracked: no zero line
    texts = [t.get_text() for t in axes[-1].texts]
    assert len(texts) == 1 and texts[0].startswith("first step (set-up)")
    later = 1e3 * res.step_time[1:]
    assert axes[-1].get_ylim()[1] == pytest.approx(1.3 * np.percentile(later, 99))
    plt.close("all")


def test_a_comparison_figure_labels_its_bars_in_words(tmp_path):
    import matplotlib.pyplot as plt

    from msmpc.experiments import compare_robust_horizons

    sys_ = msmpc.DiscreteSystem([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]])
    plants = [msmpc.DiscreteSystem(sys_.A, g * sys_.B) for g in (0.9, 1.1)]
    prob = msmpc.MultiStageProblem(
        plants, horizon=6, robust_horizon=1, u_min=-1, u_max=1,
        stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[0.1]]),
    )  # fmt: skip
    result = compare_robust_horizons(prob, [1, 2], plants, [0.5, 0.0], 5)
    fig = result.plot(tmp_path / "cmp.png")
    cost, violation = fig.axes[:2]
    assert [t.get_text() for t in cost.get_legend().get_texts()] == [
        "mean over plants", "worst plant"
    ]  # fmt: skip
    assert [t.get_text() for t in violation.texts] == ["no constraint violated"]
    assert cost.get_legend().get_bbox_to_anchor().y0 < cost.get_window_extent().y0  # below
    assert (tmp_path / "cmp.png").stat().st_size > 5000
    plt.close("all")
