"""Sphinx configuration of the API reference (built to Markdown: docs/api.md).

python docs/make_api.py          # writes docs/api.md; warnings are errors
"""

project = "msmpc + uccd"
extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx_markdown_builder",
]
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_rtype = False
napoleon_use_ivar = True
napoleon_use_param = False
napoleon_use_keyword = False
autodoc_default_options = {
    "members": True,
    "undoc-members": False,
    "show-inheritance": True,
    "member-order": "bysource",
}
autodoc_typehints = "signature"
autodoc_class_signature = "separated"
add_module_names = False
nitpicky = False
suppress_warnings = ["ref.python", "autodoc.import_object"]
exclude_patterns = ["_build"]
markdown_anchor_signatures = False


def _visit_abbreviation(self, node):
    """Write an abbreviation (e.g. the ``*`` of a keyword-only marker) as its text."""
    self.add(node.astext())
    from docutils import nodes

    raise nodes.SkipNode


def setup(app):
    """Teach the Markdown builder the one node type it lacks."""
    from docutils import nodes

    app.add_node(nodes.abbreviation, override=True, markdown=(_visit_abbreviation, None))
