"""Tables of result rows (one dict per row): Markdown for reports, CSV files written atomically."""

from __future__ import annotations

from typing import Any

__all__ = ["markdown_table", "write_csv"]


# ---- tables --------------------------------------------------------------------------------
def markdown_table(rows: list[dict[str, Any]]) -> str:
    """Return ``rows`` as a Markdown table (columns: every key, in first-seen order)."""
    if not rows:
        return ""
    keys = list(dict.fromkeys(k for r in rows for k in r))

    def cell(v):
        if isinstance(v, float):
            return f"{v:.6g}"
        return str(v).replace("|", "\\|")

    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(cell(r.get(k, "")) for k in keys) + " |" for r in rows]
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
