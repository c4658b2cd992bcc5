"""``uccd`` as a console script: Ctrl-C at any moment, import time included, exits 130."""

from __future__ import annotations

import sys


def run() -> int:
    """Import the command line (numpy, scipy, msmpc) and run it; one line on Ctrl-C."""
    try:
        from .cli import main

        return main()
    except KeyboardInterrupt:
        print("uccd: interrupted (finished results were kept)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(run())
