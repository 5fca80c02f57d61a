"""The results table, DIR/runs.csv: cells written so that pandas and polars read them back
exactly, rows appended as runs finish, read back checked (a last row cut short is set aside)."""

from __future__ import annotations

import csv
import io
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from ciddp.controller.sweep.errors import SweepError

TABLE_NAME = "runs.csv"
RECORD_COLUMNS = ("run", "scenario_hash", "seed", "success")     # every row of a sweep has them
TEXT_COLUMNS = ("scenario_hash", "failed", "error", "log", "overrides")   # read back as text, never as numbers
_HASH = re.compile(r"sha256:[0-9a-f]{16}")
_CONDITION_COLUMN = re.compile(r"condition_\d+")


def format_cell(value) -> str:
    """A CSV cell that pandas and polars read back as the value (floats exactly)."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "True" if value else "False"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple, dict)):
        return json.dumps(value)
    return str(value)


def parse_cell(text: str):
    """format_cell's inverse for numbers, booleans and empty cells; other text stays text."""
    if text == "":
        return None
    if text in ("True", "False"):
        return text == "True"
    if re.fullmatch(r"-?\d+", text):
        return int(text)
    try:
        return float(text)
    except ValueError:
        return text


def _is_count(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _is_override_list(text) -> bool:
    try:
        value = json.loads(text)
    except (TypeError, ValueError):
        return False
    return isinstance(value, list) and all(isinstance(v, str) for v in value)


def _optional(check: Callable[[Any], bool]) -> Callable[[Any], bool]:
    return lambda value: value is None or check(value)


# What the cells the sweep and its report read back must hold: (check, what it expects).
_CELL_CHECKS = {
    "run": (_is_count, "an integer >= 0"),
    "seed": (_is_count, "an integer >= 0"),
    "scenario_hash": (lambda v: isinstance(v, str) and _HASH.fullmatch(v) is not None,
                      "a hash like sha256:0123456789abcdef"),
    "success": (lambda v: isinstance(v, bool), "True or False"),
    "conditions_failed": (_optional(_is_count), "an integer >= 0 or empty"),
    "margin": (_optional(lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)), "a number or empty"),
    "overrides": (_is_override_list, 'a JSON list of "key=value" strings'),
}
_CONDITION_CHECK = (_optional(lambda v: isinstance(v, bool)), "True, False or empty")


def _parse_row(path: Path, line: int, columns: list[str], cells: list[str]) -> dict:
    row = {}
    for column, text in zip(columns, cells):
        value = (text or None) if column in TEXT_COLUMNS else parse_cell(text)
        check = _CELL_CHECKS.get(column) or (_CONDITION_CHECK if _CONDITION_COLUMN.fullmatch(column) else None)
        if check is not None and not check[0](value):
            raise SweepError(f"{path}: line {line}: column {column!r}: expected {check[1]}, got {text!r}")
        row[column] = value
    return row


@dataclass(frozen=True)
class _TableText:
    """runs.csv as read: its header, its complete rows and the row a stopped sweep left incomplete."""

    columns: list[str]
    rows: list[tuple[int, list[str]]]     # (line number, cells), every row as long as the header
    incomplete_line: int | None           # the last row, cut short while it was written
    complete_bytes: int                   # the file's length without that row


def _csv_records(path: Path, lines: list[str]) -> list[tuple[int, list[str]]]:
    """(line number, cells) of every non-blank record; a record's line is where it starts."""
    reader = csv.reader(lines)
    records = []
    while True:
        line = reader.line_num + 1
        try:
            cells = next(reader)
        except StopIteration:
            return records
        except csv.Error as e:
            raise SweepError(f"{path}: line {line}: not CSV: {e}") from None
        if cells:
            records.append((line, cells))


def _cut_short(last_cells: list[str], columns: list[str], text: str) -> bool:
    """Each row is appended whole and ends with a line break: a last row without one, or with fewer
    cells than the header, is one the sweep was writing when it was stopped."""
    if len(last_cells) > len(columns):
        return False
    return not text.endswith("\n") or len(last_cells) < len(columns)


def _read_table(path: Path) -> _TableText:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return _TableText([], [], None, 0)
    except OSError as e:
        raise SweepError(f"{path}: cannot read: {e.strerror or e}") from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = data[:e.start].count(b"\n") + 1
        raise SweepError(f"{path}: line {line}: not UTF-8 text (byte {e.start}): not a table ciddp wrote, "
                         f"or damaged since") from None
    lines = list(io.StringIO(text, newline=""))
    records = _csv_records(path, lines)
    if not records:
        return _TableText([], [], None, len(data))
    (_, columns), rows = records[0], records[1:]
    repeated = next((c for c in columns if columns.count(c) > 1), None)
    if repeated is not None:
        raise SweepError(f"{path}: line 1: the column {repeated!r} appears twice")
    incomplete_line, complete_bytes = None, len(data)
    if rows and _cut_short(rows[-1][1], columns, text):
        incomplete_line = rows.pop()[0]
        start = sum(len(text_line) for text_line in lines[:incomplete_line - 1])
        complete_bytes = len(data) - len(text[start:].encode())
    for line, cells in rows:
        if len(cells) != len(columns):
            raise SweepError(f"{path}: line {line}: {len(cells)} cells, but the header has {len(columns)} columns")
    return _TableText(columns, rows, incomplete_line, complete_bytes)


class RunTable:
    """DIR/runs.csv: one row per finished run, appended and flushed as it finishes.

    Columns are fixed by the first row and widened when a later row brings new ones (the
    file is then rewritten whole, atomically). A last row cut short (the sweep was stopped
    while writing it) is not read, and the next append replaces it."""

    def __init__(self, path: Path):
        self.path = path
        self._read()

    def _read(self) -> _TableText:
        text = _read_table(self.path)
        self.columns: list[str] = text.columns
        self.incomplete_line = text.incomplete_line
        self._complete_bytes = text.complete_bytes
        return text

    def numbered_rows(self) -> list[tuple[int, dict]]:
        """(line number, row) of every complete row; SweepError naming the file, the line and the
        column of a cell that is not what the sweep wrote there."""
        text = self._read()
        missing = [c for c in RECORD_COLUMNS if c not in text.columns]
        if text.columns and missing:
            raise SweepError(f"{self.path}: line 1: no column {missing[0]!r}: not a table of ciddp sweep")
        numbered = [(line, _parse_row(self.path, line, text.columns, cells)) for line, cells in text.rows]
        first_line = {}
        for line, row in numbered:
            if row["run"] in first_line:  # counted twice, it would inflate every rate and interval
                raise SweepError(f"{self.path}: line {line}: run {row['run']} again (first on line "
                                 f"{first_line[row['run']]})")
            first_line[row["run"]] = line
        return numbered

    def rows(self) -> list[dict]:
        return [row for _, row in self.numbered_rows()]

    def append(self, row: dict) -> None:
        self._drop_incomplete_row()
        cells = {k: format_cell(v) for k, v in row.items()}
        new = [k for k in cells if k not in self.columns]
        if new:
            old_rows = self._raw_rows()
            self.columns += new
            tmp = self.path.with_suffix(".csv.tmp")
            with open(tmp, "w", newline="", encoding="utf-8") as f:
                writer = csv.DictWriter(f, self.columns)
                writer.writeheader()
                writer.writerows(old_rows)
            os.replace(tmp, self.path)
        with open(self.path, "a", newline="", encoding="utf-8") as f:
            csv.DictWriter(f, self.columns).writerow(cells)

    def _drop_incomplete_row(self) -> None:
        # Appended after it, the next row would continue its line: one garbled row for two runs.
        if self.incomplete_line is not None:
            os.truncate(self.path, self._complete_bytes)
            self.incomplete_line = None

    def _raw_rows(self) -> list[dict]:
        """The complete rows as the file has them: every cell a string."""
        text = _read_table(self.path)
        return [dict(zip(text.columns, cells)) for _, cells in text.rows]
