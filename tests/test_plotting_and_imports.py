import subprocess
import sys

import numpy as np

import msmpc
from msmpc import plotting


def test_import_is_light():
    code = "import sys, msmpc; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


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
