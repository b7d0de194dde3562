"""Columns of text read by header name, and their conversion to numbers.

Logger apps reorder their columns between platforms and versions, so nothing here relies on a
column's position: a `Table` is a mapping from header name to the column's cells. CSV files and
the record lists of JSON exports both become tables.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation

import numpy as np

from app.importers.result import LoggerFormatError

MISSING_TOKENS = frozenset({"", "-", "nan", "NaN", "null", "None"})


@dataclass
class Table:
    """Text columns keyed by header name.

    Attributes
    ----------
    name : where the table came from (a file name), for messages.
    columns : header name -> cells, all of length `n_rows`.
    n_rows : number of data rows.
    """

    name: str
    columns: dict[str, list[str]]
    n_rows: int

    def has(self, *names: str) -> bool:
        return all(n in self.columns for n in names)

    def require(self, *names: str) -> None:
        """Raise a `LoggerFormatError` naming the columns this table lacks."""
        missing = [n for n in names if n not in self.columns]
        if missing:
            have = ", ".join(list(self.columns)[:12])
            raise LoggerFormatError(
                f"{self.name}: missing column{'s' if len(missing) > 1 else ''} "
                f"{', '.join(repr(m) for m in missing)} (it has: {have})"
            )

    def floats(self, name: str, *, decimal_comma: bool = False) -> np.ndarray:
        """A column as float64; empty cells and ``-`` become NaN, other text is an error."""
        self.require(name)
        return to_floats(self.columns[name], self.name, name, decimal_comma=decimal_comma)

    def ns_ints(self, name: str) -> np.ndarray:
        """An integer nanosecond column as int64, parsed exactly (never through a float)."""
        self.require(name)
        return to_int64(self.columns[name], self.name, name)


def to_floats(
    cells: Sequence[str], table: str, column: str, *, decimal_comma: bool = False
) -> np.ndarray:
    """Convert text cells to float64 (missing markers -> NaN)."""
    values = [c.replace(",", ".") for c in cells] if decimal_comma else list(cells)
    try:
        # fast path: numpy parses the strings itself
        return np.array(values, dtype=np.float64)
    except ValueError:
        pass
    out = np.empty(len(values), dtype=np.float64)
    for i, cell in enumerate(values):
        s = cell.strip()
        if s in MISSING_TOKENS:
            out[i] = np.nan
            continue
        try:
            out[i] = float(s)
        except ValueError:
            raise LoggerFormatError(
                f"{table}: column {column!r} row {i + 2} holds {cell[:40]!r}, not a number"
            ) from None
    return out


def to_int64(cells: Sequence[str], table: str, column: str) -> np.ndarray:
    """Convert integer text cells to int64 exactly.

    Nanosecond epoch stamps (~1.7e18) exceed 2**53, so a detour through float would round them
    to 256 ns steps; numpy's integer parser and `int` keep every digit. A cell written in
    exponent notation (some spreadsheet round trips) is read through `Decimal`.
    """
    try:
        return np.array(cells, dtype=np.int64)
    except (ValueError, OverflowError):
        pass
    out = np.empty(len(cells), dtype=np.int64)
    for i, cell in enumerate(cells):
        s = cell.strip()
        try:
            out[i] = int(s)
        except ValueError:
            try:
                out[i] = int(Decimal(s))
            except (InvalidOperation, ValueError, OverflowError):
                raise LoggerFormatError(
                    f"{table}: column {column!r} row {i + 2} holds {cell[:40]!r}, "
                    "not an integer time stamp"
                ) from None
    return out


def decode_text(data: bytes, name: str) -> str:
    """UTF-8 text (a byte-order mark is dropped); anything else is an error."""
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise LoggerFormatError(
            f"{name}: not UTF-8 text ({exc.reason} at byte {exc.start})"
        ) from exc


def parse_csv(
    text: str,
    name: str,
    *,
    delimiter: str = ",",
    notes: list[str] | None = None,
    skip_repeated_header: bool = False,
    number_repeated_names: bool = False,
) -> Table:
    """Parse CSV text whose first row is the header.

    Header names are stripped of surrounding blanks (Torque writes ``" Device Time"``). Rows
    with a different number of cells than the header (typically the last, cut-off line of a
    recording that ended abruptly) are dropped and counted in `notes`. A repeated column name
    is an error unless `number_repeated_names`, which renames the second ``Time (s)`` to
    ``Time (s) #2`` and so on (phyphox writes one time column per buffer).
    """
    reader = csv.reader(io.StringIO(text, newline=""), delimiter=delimiter)
    try:
        header_row = next(reader, None)
        if header_row is None:
            raise LoggerFormatError(f"{name}: the file is empty")
        header = [h.strip() for h in header_row]
        width = len(header)
        rows: list[list[str]] = []
        n_bad = 0
        n_headers = 0
        for row in reader:
            if len(row) != width:
                if row:
                    n_bad += 1
                continue
            if skip_repeated_header and [c.strip() for c in row] == header:
                n_headers += 1
                continue
            rows.append(row)
    except csv.Error as exc:
        raise LoggerFormatError(f"{name}: malformed CSV ({exc})") from exc
    if len(set(header)) != width:
        if not number_repeated_names:
            dup = sorted({h for h in header if header.count(h) > 1})
            raise LoggerFormatError(f"{name}: duplicated column names {dup}")
        seen: dict[str, int] = {}
        for i, h in enumerate(header):
            seen[h] = seen.get(h, 0) + 1
            if seen[h] > 1:
                header[i] = f"{h} #{seen[h]}"
    if notes is not None and n_bad:
        notes.append(f"{name}: dropped {n_bad} rows whose number of cells differs from the header")
    if notes is not None and n_headers:
        notes.append(f"{name}: skipped {n_headers} repeated header rows")
    if rows:
        columns = {h: list(col) for h, col in zip(header, zip(*rows, strict=True), strict=True)}
    else:  # a header and no data (a sensor that never delivered)
        columns = {h: [] for h in header}
    return Table(name, columns, len(rows))


def records_to_table(records: Iterable[Mapping[str, object]], name: str) -> Table:
    """A table from flat records (JSON objects); a key missing from a record is an empty cell.

    Values are kept as text: JSON exports write numbers as strings, and integers given as JSON
    numbers become their exact decimal digits.
    """
    recs = list(records)
    keys: dict[str, None] = {}
    for r in recs:
        for k in r:
            keys.setdefault(k, None)
    columns: dict[str, list[str]] = {}
    for k in keys:
        col: list[str] = []
        for r in recs:
            v = r.get(k)
            col.append("" if v is None else v if isinstance(v, str) else _text(v))
        columns[k] = col
    return Table(name, columns, len(recs))


def _text(v: object) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float) and v.is_integer() and abs(v) < 2**53:
        return str(int(v))
    return str(v)
