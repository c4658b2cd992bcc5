"""Sphinx configuration of the HTML documentation site.

    python docs/build_site.py            # builds docs/_build/html; warnings are errors

The pages are docs/*.md (MyST), the getting-started notebook (executed at build time by
myst-nb), the example gallery (sphinx-gallery runs examples/*.py with ``--fast`` and shows
their figures) and the API reference (autodoc, the same sections and settings as the
Markdown reference of ``docs/sphinx``, nitpicky).  The theme is furo.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

_HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(_HERE))  # _gallery_argv, by name: the configuration stays picklable
_API: dict = {"__file__": str(_HERE / "sphinx" / "conf.py")}
exec(compile((_HERE / "sphinx" / "conf.py").read_text(), "docs/sphinx/conf.py", "exec"), _API)

project = "msmpc"
author = "msmpc maintainers"
root_doc = "index"
extensions = [
    "myst_nb",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx_gallery.gen_gallery",
]
# the autodoc settings of the Markdown API reference, shared
for _name in (
    "napoleon_google_docstring", "napoleon_numpy_docstring", "napoleon_use_rtype",
    "napoleon_use_ivar", "napoleon_use_param", "napoleon_use_keyword",
    "autodoc_default_options", "autodoc_typehints", "autodoc_class_signature",
    "add_module_names", "nitpicky", "nitpick_ignore_regex",
):  # fmt: skip
    globals()[_name] = _API[_name]

html_theme = "furo"
html_title = "msmpc"
exclude_patterns = ["_build", "sphinx", "api.md", "_gallery_argv.py", "gallery/*.ipynb",
                    "gallery/*.py", "gallery/*.zip", "gallery/*.json",
                    "**.ipynb_checkpoints"]  # fmt: skip
myst_enable_extensions = ["dollarmath"]
smartquotes = False  # options such as --fast stay as written
myst_heading_anchors = 3
nb_execution_mode = "force"
nb_execution_timeout = 600
nb_execution_raise_on_error = True

sphinx_gallery_conf = {
    "examples_dirs": str(_HERE.parent / "examples"),
    "gallery_dirs": str(_HERE / "gallery"),
    "filename_pattern": r".*\.py",  # run every example
    # every example runs on its reduced settings, writing its files out of the tree
    "reset_argv": "_gallery_argv.reset_argv",
    "abort_on_example_error": True,
    "download_all_examples": False,
    "remove_config_comments": True,
    "within_subsection_order": "FileNameSortKey",
}

#: Links of the GitHub-readable pages that have another target on the site.
SITE_LINKS = {"(api.md)": "(reference.rst)"}


def _site_links(app, docname, source):
    """Point the pages' links to the Markdown API reference at the site's HTML one."""
    text = source[0]
    for old, new in SITE_LINKS.items():
        text = text.replace(old, new)
    source[0] = re.sub(r"\]\(\.\./examples/([a-z_]+)\.py\)", r"](gallery/\1.rst)", text)


def setup(app):
    """Install the API reference's handlers and the site's link rewrites."""
    _API["setup"](app)
    app.connect("source-read", _site_links)
