"""The HTML documentation site builds (warnings as errors) and loads in a real browser.

The site is built once (``docs/build_site.py``: furo, MyST pages, the getting-started
notebook executed, the example gallery run with ``--fast``, the nitpicky API reference),
served locally, and its index, API reference, a gallery page and the notebook are loaded in
headless Chromium: a page that logs anything to the console, or asks the server for a file
it does not have, fails.  Without Chromium the browser checks skip — unless
``MSMPC_REQUIRE_BROWSER=1`` (``.ci/run`` sets it, installing Debian's chromium first).
"""

from __future__ import annotations

import functools
import http.server
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path
from typing import ClassVar

import pytest

ROOT = Path(__file__).resolve().parents[1]
for _module in ("sphinx", "furo", "sphinx_gallery", "myst_nb"):
    pytest.importorskip(_module)

#: The pages loaded in the browser, and a text each must show.
PAGES = {
    "index.html": "msmpc + uccd documentation",
    "reference.html": "API reference",
    "reference/qp.html": "msmpc.qp.transforms",
    "gallery/cstr.html": "successive linearisation",
    "getting_started.html": "Getting started",
}


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("site")
    run = subprocess.run([sys.executable, str(ROOT / "docs" / "build_site.py"), "--out", str(out)],
                         capture_output=True, text=True, timeout=1200)  # fmt: skip
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    return out


def test_the_site_has_every_page_and_the_gallery_its_figures(site):
    for page in ("index.html", "reference.html", "getting_started.html", "gallery/index.html",
                 "concepts.html", "reproduction.html"):  # fmt: skip
        assert (site / page).is_file(), page
    examples = sorted(p.stem for p in (ROOT / "examples").glob("*.py"))
    for name in examples:
        html = (site / "gallery" / f"{name}.html").read_text()
        assert "sphx_glr_" in html and "<img" in html, f"{name}: no figure in its gallery page"
    notebook = (site / "getting_started.html").read_text()
    assert "optimal" in notebook and notebook.count("<img") >= 3  # outputs of the executed cells


class _Recorder(http.server.SimpleHTTPRequestHandler):
    """Serve the site and remember every request's path and status."""

    requests: ClassVar[list[tuple[str, int]]] = []

    def log_request(self, code="-", size="-"):
        self.requests.append((self.path, int(code)))

    def log_message(self, *args):
        pass


def _chromium() -> str | None:
    found = shutil.which("chromium") or shutil.which("chromium-browser")
    if found is None and os.environ.get("MSMPC_REQUIRE_BROWSER") == "1":
        pytest.fail("MSMPC_REQUIRE_BROWSER=1 but no chromium on PATH")
    return found


@pytest.mark.parametrize("page", sorted(PAGES))
def test_a_page_loads_in_chromium_without_console_errors_or_missing_files(site, page):
    browser = _chromium()
    if browser is None:
        pytest.skip("no chromium (apt-get install chromium); .ci/run installs it")
    handler = functools.partial(_Recorder, directory=str(site))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    _Recorder.requests = []
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}/{page}"
        run = subprocess.run(
            [browser, "--headless=new", "--no-sandbox", "--disable-gpu", "--no-first-run",
             "--enable-logging=stderr", "--v=0", "--virtual-time-budget=5000", "--dump-dom",
             url],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
    finally:
        server.shutdown()
        server.server_close()
    assert run.returncode == 0, run.stderr[-2000:]
    assert PAGES[page] in run.stdout  # the rendered DOM, after the scripts ran
    console = [ln for ln in run.stderr.splitlines() if ":CONSOLE" in ln]
    assert not console, console
    missing = [(p, c) for p, c in _Recorder.requests if c >= 400 and p != "/favicon.ico"]
    assert not missing, missing
    assert len(_Recorder.requests) >= 5  # the page, its style sheets, scripts and images
