"""The API reference builds with Sphinx, warnings as errors (the docs extra)."""

import pathlib
import runpy

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.mark.filterwarnings("ignore")  # Sphinx-internal deprecations; docstrings: sphinx -W
def test_api_reference_builds_without_warnings(tmp_path):
    pytest.importorskip("sphinx_markdown_builder", reason="docs extra not installed")
    make_api = runpy.run_path(str(ROOT / "docs" / "make_api.py"))
    api = make_api["build"](tmp_path).read_text()
    # methods, properties and math are there, no raw roles
    for needle in ("discretize", "step_qp", "is_optimal", "last_plan", "with_options", "$"):
        assert needle in api
    assert ":math:" not in api and ":class:" not in api
