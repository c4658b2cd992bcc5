"""Packaging as users get it (issue 27): an sdist and a wheel, installed into a clean venv.

``python -m build`` makes both from a clean copy of the sources; the wheel goes into a fresh
virtual environment with no extras (the core dependencies only, from the package index),
which then runs the README's quick start and ``uccd --help``.  About half a minute.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytest.importorskip("build")


@pytest.fixture(scope="module")
def dist(tmp_path_factory) -> Path:
    """Build the sdist and the wheel from a copy of the tracked sources."""
    src = tmp_path_factory.mktemp("src")
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True)
    if files.returncode != 0:
        pytest.skip("not a git checkout: the sources to package are the tracked files")
    for name in files.stdout.splitlines():
        if (ROOT / name).is_file():
            (src / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, src / name)
    out = tmp_path_factory.mktemp("dist")
    run = subprocess.run([sys.executable, "-m", "build", "--outdir", str(out), str(src)],
                         capture_output=True, text=True, timeout=600)  # fmt: skip
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    return out


def _version() -> str:
    text = (ROOT / "msmpc" / "_version.py").read_text()
    return re.search(r'__version__ = "([^"]+)"', text).group(1)


def test_the_sdist_and_the_wheel_hold_what_users_need(dist):
    version = _version()
    wheel = dist / f"msmpc-{version}-py3-none-any.whl"
    sdist = dist / f"msmpc-{version}.tar.gz"
    assert wheel.exists() and sdist.exists(), sorted(p.name for p in dist.iterdir())
    with zipfile.ZipFile(wheel) as zf:
        names = zf.namelist()
        meta = zf.read(f"msmpc-{version}.dist-info/METADATA").decode()
    assert "msmpc/py.typed" in names and "uccd/__main__.py" in names
    assert not any(n.startswith("tests/") for n in names)
    assert f"Version: {version}" in meta and "Classifier: Typing :: Typed" in meta
    assert "License-Expression: BSD-3-Clause" in meta
    with tarfile.open(sdist) as tf:
        members = {Path(m).relative_to(f"msmpc-{version}").as_posix() for m in tf.getnames()
                   if m != f"msmpc-{version}"}  # fmt: skip
    assert {"LICENSE", "CHANGELOG.md", "README.md", "pyproject.toml"} <= members
    assert "examples/oscillating_masses.py" in members and "docs/concepts.md" in members


def test_the_wheel_in_a_clean_venv_runs_the_quick_start_and_the_cli(dist, tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    python = venv / "bin" / "python"
    wheel = next(dist.glob("msmpc-*.whl"))
    install = subprocess.run([str(python), "-m", "pip", "install", "--quiet", str(wheel)],
                             capture_output=True, text=True, timeout=900)  # fmt: skip
    assert install.returncode == 0, install.stderr[-2000:]
    quick_start = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S)[0]
    script = tmp_path / "quick_start.py"
    script.write_text(quick_start)
    run = subprocess.run([str(python), str(script)], capture_output=True, text=True,
                         cwd=tmp_path, timeout=600)  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]
    assert "optimal" in run.stdout
    cli = subprocess.run([str(venv / "bin" / "uccd"), "--help"], capture_output=True,
                         text=True, timeout=120)  # fmt: skip
    assert cli.returncode == 0 and "reproduce" in cli.stdout
    where = subprocess.run([str(python), "-c", "import msmpc; print(msmpc.__file__, "
                            "msmpc.__version__)"], capture_output=True, text=True, cwd=tmp_path)  # fmt: skip
    assert str(venv) in where.stdout and _version() in where.stdout  # the wheel, not the tree
