"""Generate docs/api.md, the API reference, with Sphinx autodoc (warnings are errors).

    pip install -e ".[docs]"
    python docs/make_api.py [--out DIR]

Sphinx (autodoc + napoleon for the numpydoc docstrings) builds ``docs/sphinx`` with the
Markdown builder; the result is written to ``docs/api.md`` (or ``DIR/api.md``), where math
renders and every public class lists its methods and properties.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent


def build(out_dir: Path) -> Path:
    """Run Sphinx (-W: any warning fails) and return the written api.md."""
    from sphinx.cmd.build import build_main

    with tempfile.TemporaryDirectory() as tmp:
        code = build_main(
            ["-E", "-W", "--keep-going", "-q", "-b", "markdown", str(HERE / "sphinx"), tmp]
        )
        if code != 0:
            raise SystemExit(f"sphinx build failed (exit {code}): fix the docstring warnings above")
        out_dir.mkdir(parents=True, exist_ok=True)
        target = out_dir / "api.md"
        shutil.copyfile(Path(tmp) / "index.md", target)
    return target


def main() -> None:
    """Build docs/api.md (or --out DIR/api.md)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=HERE)
    args = parser.parse_args()
    print(f"wrote {build(args.out)}")


if __name__ == "__main__":
    sys.exit(main())
