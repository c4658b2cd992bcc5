"""Build the HTML documentation site (warnings are errors).

    pip install -e ".[docs]"
    python docs/build_site.py [--out DIR]      # default docs/_build/html

Sphinx with furo builds docs/ (``docs/conf.py``): the Markdown pages, the getting-started
notebook executed by myst-nb, the example gallery (sphinx-gallery runs every example with
``--fast``) and the API reference (autodoc, nitpicky).  Open ``DIR/index.html``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def build(out: Path) -> Path:
    """Run Sphinx's HTML builder (-W: any warning fails) and return the site's index.html."""
    from sphinx.cmd.build import build_main

    code = build_main(["-E", "-W", "--keep-going", "-q", "-b", "html", str(HERE), str(out)])
    if code != 0:
        raise SystemExit(f"sphinx build failed (exit {code}): fix the warnings above")
    return out / "index.html"


def main() -> None:
    """Build the site into --out (default docs/_build/html)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=HERE / "_build" / "html")
    args = parser.parse_args()
    print(f"wrote {build(args.out)}")


if __name__ == "__main__":
    sys.exit(main())
