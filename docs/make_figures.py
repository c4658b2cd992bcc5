"""Regenerate the figures used in docs/ (scenario trees, offset-free tracking) from the library.

python docs/make_figures.py
"""

import subprocess
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import msmpc
from msmpc.plotting import plot_tree

OUT = Path(__file__).resolve().parent / "figures"

if __name__ == "__main__":
    plot_tree(msmpc.ScenarioTree(4, horizon=6, robust_horizon=2), path=OUT / "tree_delayed_r2.png")
    plot_tree(msmpc.ScenarioTree(4, horizon=6, robust_horizon=None), path=OUT / "tree_olmc.png")
    plot_tree(msmpc.ScenarioTree(4, horizon=6, robust_horizon="full"), path=OUT / "tree_olsc.png")
    stagewise = msmpc.ScenarioTree.stagewise(3, horizon=5, robust_horizon=2)
    plot_tree(stagewise, path=OUT / "tree_stagewise_r2.png")
    example = OUT.parents[1] / "examples" / "offset_free_tracking.py"
    subprocess.run([sys.executable, str(example), "--out", str(OUT)], check=True)
    print(f"figures in {OUT}")
