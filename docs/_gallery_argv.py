"""The gallery's command line for every example (sphinx-gallery's ``reset_argv``).

A module of its own so the Sphinx configuration stays picklable (a function defined in
``conf.py`` is not): each example runs with ``--fast`` and writes its files into a
temporary directory, never into the source tree.
"""

from __future__ import annotations

import tempfile
from typing import Any

OUT = tempfile.mkdtemp(prefix="msmpc-gallery-")


def reset_argv(gallery_conf: Any, script_vars: Any) -> list[str]:
    """Return the arguments of an example run for the gallery."""
    return ["--fast", "--out", OUT]
