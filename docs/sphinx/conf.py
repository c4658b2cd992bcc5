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
nitpicky = True
exclude_patterns = ["_build"]
markdown_anchor_signatures = False


def _visit_abbreviation(self, node):
    """Write an abbreviation (e.g. the ``*`` of a keyword-only marker) as its text."""
    self.add(node.astext())
    from docutils import nodes

    raise nodes.SkipNode


# Nitpicky for msmpc and uccd: every reference to them must resolve.  Other targets (numpy,
# scipy, the standard library) are not documented here, and the build runs offline, so
# intersphinx inventories cannot be fetched: those are the only ones let through.
nitpick_ignore_regex = [(r"py:.*", r"(?!msmpc\b|uccd\b).*")]


def _documented(target: str) -> str | None:
    """Return where the object ``target`` (``msmpc.qp.TreeQP.P``, ...) is documented."""
    import importlib

    parts = target.split(".")
    for cut in range(len(parts) - 1, 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for name in parts[cut:-1]:
            obj = getattr(obj, name, None)
        if obj is None:
            return None
        inner = getattr(obj, parts[-1], None)
        if (
            inner is not None
            and getattr(inner, "__module__", None)
            and hasattr(inner, "__qualname__")
        ):
            return f"{inner.__module__}.{inner.__qualname__}"
        home = getattr(obj, "__module__", None) if cut < len(parts) - 1 else None
        qual = getattr(obj, "__qualname__", None)
        return f"{home}.{qual}.{parts[-1]}" if home and qual else None
    return None


def _resolve_reexport(app, env, node, contnode):
    """Resolve ``msmpc.<layer>.Name`` (a re-export) to where ``Name`` is documented."""
    target = node.get("reftarget", "")
    if node.get("refdomain") != "py" or not target.startswith(("msmpc.", "uccd.")):
        return None
    home = _documented(target)
    if home is None or home == target:
        return None
    node["reftarget"] = home
    return env.get_domain("py").resolve_xref(
        env, node["refdoc"], app.builder, node["reftype"], home, node, contnode
    )


def _literal_shapes(app, what, name, obj, options, lines):
    """Keep the shapes in numpydoc types, ``(S, N+1, nx)``, literal: sizes, not classes."""
    import re

    for i, line in enumerate(lines):
        if line.startswith((":vartype ", ":type ", ":rtype:")):
            lines[i] = re.sub(r"\(([^()`]*)\)", r"``(\1)``", line)


def setup(app):
    """Teach the Markdown builder the one node type it lacks; resolve msmpc's re-exports."""
    from docutils import nodes

    app.add_node(nodes.abbreviation, override=True, markdown=(_visit_abbreviation, None))
    app.connect("missing-reference", _resolve_reexport)
    app.connect("autodoc-process-docstring", _literal_shapes, priority=600)
