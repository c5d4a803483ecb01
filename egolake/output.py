"""Printing and saving query results: one place for the CLI's table/csv/json output and --out files."""
from __future__ import annotations

import io
import json
import sys
from pathlib import Path

import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from egolake.errors import EgolakeError

FORMATS = ("table", "csv", "json")
OUT_FORMATS = {".csv": "csv", ".json": "json", ".parquet": "parquet"}


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.4g}"
    text = str(value)
    return text if len(text) <= 60 else text[:57] + "..."


def to_json(table: pa.Table) -> str:
    return json.dumps(table.to_pylist(), default=str, indent=1)


def to_csv(table: pa.Table) -> str:
    buf = io.BytesIO()
    pacsv.write_csv(_flatten_for_csv(table), buf)
    return buf.getvalue().decode()


def _flatten_for_csv(table: pa.Table) -> pa.Table:
    """CSV has no nested types: nested columns are written as JSON text."""
    columns = []
    for col in table.columns:
        if pa.types.is_nested(col.type):
            columns.append(pa.array([json.dumps(v, default=str) for v in col.to_pylist()], pa.string()))
        else:
            columns.append(col)
    return pa.table(columns, names=table.column_names)


def print_table(table: pa.Table, title: str | None = None, fmt: str = "table") -> None:
    if fmt == "csv":
        sys.stdout.write(to_csv(table))
    elif fmt == "json":
        sys.stdout.write(to_json(table) + "\n")
    else:
        from rich.console import Console
        from rich.table import Table

        console = Console(width=200)
        if title:  # above the table, not as its caption: a caption wraps at the table's width
            console.print(f"[bold]{title}[/bold]")
        view = Table(show_lines=False)
        for name in table.column_names:
            view.add_column(name, overflow="fold")
        for row in table.to_pylist():
            view.add_row(*(_cell(row[name]) for name in table.column_names))
        console.print(view)
        if not table.num_rows:
            print("(no rows)")


def save(table: pa.Table, out: str | Path) -> Path:
    out = Path(out)
    fmt = OUT_FORMATS.get(out.suffix.lower())
    if fmt is None:
        raise EgolakeError(f"--out {out}: unknown extension; use one of {', '.join(OUT_FORMATS)}")
    out.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "parquet":
        pq.write_table(table, out)
    else:
        out.write_text(to_csv(table) if fmt == "csv" else to_json(table))
    return out
