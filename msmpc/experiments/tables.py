"""Tables of result rows (one dict per row): Markdown for reports, CSV files written atomically."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from ..errors import ValidationError

__all__ = ["markdown_table", "write_csv"]


_MISSING = object()


def _default_cell(v: Any) -> str:
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def markdown_table(
    rows: Sequence[Any], headers: Sequence[str] | None = None, *, fmt: Callable | None = None
) -> str:
    """Return ``rows`` as a Markdown table ("" without rows and headers).

    ``rows`` are dicts (columns: ``headers``, default every key in first-seen order; a
    missing key is an empty cell) or sequences (one cell per header).  ``fmt`` turns a
    value into its cell text (default: floats to 6 significant digits, else ``str``);
    ``|`` is escaped and a newline becomes a space, so any text stays one cell.
    """
    fmt = fmt or _default_cell
    if headers is None:
        if not rows:
            return ""
        headers = list(dict.fromkeys(k for r in rows for k in r))
    keys = list(headers)

    def cell(text: Any) -> str:
        return str(text).replace("|", "\\|").replace("\n", " ")

    def cells(i: int, r: Any) -> list[str]:
        values = [r.get(k, _MISSING) for k in keys] if isinstance(r, dict) else list(r)
        if len(values) != len(keys):
            raise ValidationError(
                f"markdown_table: row {i} has {len(values)} cells for {len(keys)} headers "
                f"{keys}; give one cell per header (or a dict)"
            )
        return ["" if v is _MISSING else cell(fmt(v)) for v in values]

    lines = ["| " + " | ".join(cell(k) for k in keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(cells(i, r)) + " |" for i, r in enumerate(rows)]
    return "\n".join(lines)


def write_csv(rows: list[dict[str, Any]], path: Any) -> Any:
    """Write ``rows`` to the CSV file ``path`` atomically; returns the path."""
    import csv
    import io as _io

    from ..io import atomic_write_text

    keys = list(dict.fromkeys(k for r in rows for k in r))
    buf = _io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=keys)
    writer.writeheader()
    writer.writerows(rows)
    return atomic_write_text(path, buf.getvalue())
