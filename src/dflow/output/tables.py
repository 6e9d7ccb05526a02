"""Markdown tables, for the commands that print one, and CSV tables, for the files they write."""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any


def markdown_table(head: Sequence[str], rows: Sequence[Sequence[Any]], numeric: Sequence[bool] | None = None) -> str:
    """A GitHub markdown table; numeric columns (all but the first, by default) are right-aligned."""
    numeric = list(numeric) if numeric is not None else [False] + [True] * (len(head) - 1)
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---:" if n else "---" for n in numeric) + "|"]
    lines += ["| " + " | ".join(str(cell) for cell in row) + " |" for row in rows]
    return "\n".join(lines)


def table_cell(value: Any, fmt: str) -> str:
    """`value` in `fmt`; "n/a" for None or NaN (a score the run did not measure)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    return fmt.format(value)


def write_csv_rows(path: Path, fields: Sequence[str], rows: Iterable[dict[str, Any]], **options: Any) -> None:
    """A CSV file with a header of `fields` and a line per row; `options` go to csv.DictWriter."""
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=fields, **options)
        writer.writeheader()
        writer.writerows(rows)
