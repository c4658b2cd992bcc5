"""Print the lowest dependency versions pyproject.toml allows, as ``name==version`` lines.

CI installs them into a second venv (with the runtime extras the reproduction uses) and runs
the reproduction check there, so "the same numbers across the supported versions" is tested.
Every requirement must state its lower bound as ``>=X``; ``X`` must be a released version.
"""

from __future__ import annotations

import re
import sys
from importlib import metadata

#: Extras the reproduction uses at run time (the test and docs tools are not needed there).
RUNTIME_EXTRAS = ("highs", "tree", "parallel")

_LOWER = re.compile(r"^\s*([A-Za-z0-9_.\-]+)\s*>=\s*([0-9][0-9A-Za-z.]*)\s*$")
_EXTRA = re.compile(r"""extra\s*==\s*["']([^"']+)["']""")


def lowest(distribution: str = "msmpc") -> list[str]:
    """Return ``name==lower`` for the core dependencies and :data:`RUNTIME_EXTRAS`.

    Read from the installed project's metadata (pyproject.toml's lists, as built).
    """
    reqs = []
    for line in metadata.requires(distribution) or []:
        spec, _, marker = line.partition(";")
        extra = _EXTRA.search(marker)
        if extra is None or extra.group(1) in RUNTIME_EXTRAS:
            reqs.append(spec)
    pins = []
    for req in reqs:
        m = _LOWER.match(req)
        if m is None:
            raise SystemExit(f"lowest_requirements: {req!r} has no plain '>=' lower bound")
        pins.append(f"{m.group(1)}=={m.group(2)}")
    return pins


if __name__ == "__main__":
    print("\n".join(lowest()))
    sys.exit(0)
