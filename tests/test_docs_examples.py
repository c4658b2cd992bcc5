"""The README quick start and every example script run as written."""

import os
import pathlib
import re
import runpy
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


README_BLOCKS = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)


@pytest.mark.parametrize("number", range(len(README_BLOCKS)))
def test_readme_code_runs(number):
    assert len(README_BLOCKS) >= 2  # quick start and the vocabulary
    runpy.run_path(str(_write(README_BLOCKS[number])), run_name="__main__")


def _write(code):
    import tempfile

    f = tempfile.NamedTemporaryFile("w", suffix=".py", delete=False)
    f.write(code)
    f.close()
    return f.name


#: A doc block whose first line is this continues the page's blocks above it (it is run
#: after them); every other block runs on its own.
CONTINUES = "# continues the block above"
DOC_PAGES = sorted(p for p in (ROOT / "docs").glob("*.md") if p.name != "api.md")
DOC_BLOCKS = [
    (page, i)
    for page in DOC_PAGES
    for i in range(len(re.findall(r"```python\n", page.read_text())))
]


@pytest.mark.parametrize(
    "page, number", DOC_BLOCKS, ids=[f"{p.name}-{i + 1}" for p, i in DOC_BLOCKS]
)
def test_doc_block_runs_on_its_own_or_says_it_continues(page, number, tmp_path, monkeypatch):
    """Every code block of docs/*.md runs as written (issue 27), in a fresh directory."""
    blocks = re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S)
    first = number
    while blocks[first].startswith(CONTINUES):
        assert first > 0, f"{page.name} block {number + 1} continues nothing"
        first -= 1
    monkeypatch.chdir(tmp_path)  # blocks write their figures and files here
    env = dict(os.environ, MPLBACKEND="Agg")
    code = "\n".join(blocks[first : number + 1])
    run = subprocess.run([sys.executable, str(_write(code))], capture_output=True, text=True,
                         env=env, cwd=tmp_path, timeout=600)  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]


EXAMPLES = sorted((ROOT / "examples").glob("*.py"))


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_example_runs_fast(path, tmp_path):
    env = dict(os.environ, MSMPC_FAST="1", MPLBACKEND="Agg")
    out = subprocess.run(
        [sys.executable, str(path), "--fast", "--out", str(tmp_path)],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip()


GUIDE_BLOCKS = re.findall(
    r"```python\n(.*?)```", (ROOT / "docs" / "msmpc_guide.md").read_text(), flags=re.S
)


@pytest.mark.parametrize("number", range(len(GUIDE_BLOCKS)))
def test_user_guide_code_runs(number, tmp_path, monkeypatch):
    assert len(GUIDE_BLOCKS) >= 6  # one per section
    monkeypatch.chdir(tmp_path)
    runpy.run_path(str(_write(GUIDE_BLOCKS[number])), run_name="__main__")
    if number == 0:
        assert (tmp_path / "plan.png").exists() and (tmp_path / "loop.png").exists()
