"""Plain CSV marker tables, what a generic motion-analysis system exports.

Two header layouts, read from the first non-blank lines:

- one header row, a column a coordinate: ``Frame,Time,LASI_X,LASI_Y,LASI_Z,...``; the axis is
  the last letter after ``_``, ``:``, ``.`` or a space (``LASI:X``, ``LASI X``, ``R.Toe.Tip.x``),
  so names may themselves hold dots and spaces;
- a names row and an X/Y/Z row: ``,LASI,,,RASI,,,`` (or each name repeated) above ``,X,Y,Z,X,...``
  (``X1 Y1 Z1`` also), optionally followed by a units row (``,mm,mm,mm,...``).

Optional ``Frame`` (``Frame#``, ``Field #``) and ``Time`` (``Time (s)``, ``Time (ms)``, ``t``)
columns; the delimiter (comma, semicolon or tab) is sniffed from the header (a semicolon file may
use decimal commas); a UTF-8 BOM and CRLF endings are fine; quoted cells are unquoted.

Gaps: empty cells, ``NaN``, a triple with only some cells filled, and an exact ``(0, 0, 0)`` are
all gaps (NaN). A data row with fewer cells than the header is cut short, an error: CSV writers
write every delimiter, so a short row is a truncated file, not trailing gaps.

Rate: the ``rate`` argument when given (a time column that disagrees with it warns), else the
evenly spaced time column, else an error asking for a rate. Unit: the ``unit`` argument, else a
hint in the header (``LASI_X (mm)``, ``[m]`` or the units row), else ``"mm"`` with
``meta["unit_assumed"] = True``. ``up`` is what the caller says, else ``None``: CSV does not say.

A marker that appears twice in the header keeps its first X/Y/Z triple; the reader warns with
the names (exports sometimes repeat a label, e.g. an empty copy).
"""

from __future__ import annotations

import csv
import io
import itertools
import math
import re
import warnings
from pathlib import Path

import numpy as np

from .._atomic import atomic_write
from .._errors import IkfitError, IkfitWarning
from .._markers import MarkerData
from .._units import UNIT_ALIASES, normalize_unit
from ._tabular import (
    LineCells,
    TextLines,
    check_grid,
    check_names_writable,
    check_rate,
    check_up,
    decimals,
    format_rows,
    half_digit,
    normalize_gaps,
    parse_frame_number,
    parse_number,
    rate_from_times,
)

_FRAME = {"frame", "frame#", "frame #", "frames", "frame number", "frame_number", "field #"}
_TIME = re.compile(r"(?:time|t)\s*(?:[(\[]\s*(s|sec|seconds|ms)\s*[)\]])?", re.IGNORECASE)
_HINT = re.compile(r"\s*[(\[]\s*([A-Za-z]+)\s*[)\]]\s*$")
_COORD = re.compile(r"(?P<name>.+)[_:. ](?P<axis>[xyz])", re.IGNORECASE)
_AXIS = re.compile(r"([xyz])\d*", re.IGNORECASE)
_DELIMITERS = ("\t", ";", ",")


def _split(line: str, delimiter: str) -> list[str]:
    return [
        c.strip() for c in next(csv.reader([line], delimiter=delimiter, skipinitialspace=True), [])
    ]


def _sniff(header: str, following: str | None) -> str:
    """The delimiter that splits the header into the most cells and the next line alike."""
    counts = {d: len(_split(header, d)) for d in _DELIMITERS}
    ranked = sorted(_DELIMITERS, key=lambda d: -counts[d])  # stable: tab, ';', ',' on a tie
    if following is not None:
        for d in ranked:
            row = _split(following, d)
            if counts[d] > 1 and (
                len(row) == counts[d] or (len(row) > counts[d] and not any(row[counts[d] :]))
            ):
                return d
    return ranked[0]


def _strip_hint(cell: str) -> tuple[str, str | None]:
    """``'LASI_X (mm)'`` -> ``('LASI_X', 'mm')``; a bracketed word that is no unit stays."""
    match = _HINT.search(cell)
    if match and match.group(1).lower() in UNIT_ALIASES:
        return cell[: match.start()].strip(), UNIT_ALIASES[match.group(1).lower()]
    return cell, None


class _Columns:
    """Which column holds what: frame, time (and its scale to seconds), marker coordinates."""

    def __init__(self, path, line: int):
        self.path, self.line = path, line
        self.frame: int | None = None
        self.time: int | None = None
        self.time_scale = 1.0
        self.coords: list[tuple[int, str, str]] = []  # (column, name, axis)
        self.hints: set[str] = set()
        self.ignored: list[int] = []

    def other(self, j: int, label: str, cells: list[str]) -> None:
        label, hint = _strip_hint(label)
        key = label.lower()
        time = _TIME.fullmatch(label)
        if key in _FRAME:
            if self.frame is not None:
                raise IkfitError(
                    f"two frame columns ({self.frame + 1} and {j + 1})",
                    path=self.path,
                    line=self.line,
                )
            self.frame = j
        elif time:
            if self.time is not None:
                raise IkfitError(
                    f"two time columns ({self.time + 1} and {j + 1})",
                    path=self.path,
                    line=self.line,
                )
            self.time = j
            self.time_scale = 1e-3 if (time.group(1) or "").lower() == "ms" else 1.0
        elif not label and not any(cells[j + 1 :]):
            self.ignored.append(j)  # trailing empty header cells (rows ending in a delimiter)
        else:
            shown = label if len(label) <= 40 else label[:40] + "..."
            raise IkfitError(
                f"column {j + 1} {shown!r}: expected Frame, Time or a marker coordinate such as "
                "NAME_X, NAME:X or NAME X",
                path=self.path,
                line=self.line,
            )
        if hint:
            raise IkfitError(
                f"column {j + 1}: a length unit on a {label!r} column",
                path=self.path,
                line=self.line,
            )

    def coord(self, j: int, name: str, axis: str, hint: str | None) -> None:
        self.coords.append((j, name, axis.upper()))
        if hint:
            self.hints.add(hint)

    def triples(self) -> tuple[list[str], list[tuple[int, int, int]]]:
        """Marker names in order of first appearance and their X, Y, Z columns."""
        groups: dict[str, list[dict[str, int]]] = {}
        for j, name, axis in self.coords:
            partial = groups.setdefault(name, [])
            slot = next((t for t in partial if axis not in t), None)
            if slot is None:
                slot = {}
                partial.append(slot)
            slot[axis] = j
        for name, partial in groups.items():
            for t in partial:
                if len(t) < 3:
                    have = ", ".join(a for a in "XYZ" if a in t)
                    lack = " or ".join(a for a in "XYZ" if a not in t)
                    raise IkfitError(
                        f"marker {name!r} has {have} but no {lack} column; expected "
                        "a complete X/Y/Z triple",
                        path=self.path,
                        line=self.line,
                    )
        repeated = [name for name, partial in groups.items() if len(partial) > 1]
        if repeated:
            warnings.warn(
                f"{self.path}:{self.line}: marker(s) {', '.join(map(repr, repeated))} "
                "appear more than once in the header; keeping the first of each",
                IkfitWarning,
                stacklevel=3,
            )
        names = list(groups)
        return names, [(g[0]["X"], g[0]["Y"], g[0]["Z"]) for g in groups.values()]


def _single_header(cells: list[str], path, line: int) -> _Columns:
    cols = _Columns(path, line)
    for j, cell in enumerate(cells):
        label, hint = _strip_hint(cell)
        match = _COORD.fullmatch(label)
        if match and not _TIME.fullmatch(label) and label.lower() not in _FRAME:
            cols.coord(j, match.group("name").strip(), match.group("axis"), hint)
        else:
            cols.other(j, cell, cells)
    return cols


def _names_row(names: list[str], axes: list[str], path, line: int) -> _Columns:
    cols = _Columns(path, line)
    width = max(len(names), len(axes))
    names = names + [""] * (width - len(names))
    axes = axes + [""] * (width - len(axes))
    current = None
    for j in range(width):
        match = _AXIS.fullmatch(axes[j])
        if match:
            label, hint = _strip_hint(names[j])
            current = label or current
            if current is None:
                raise IkfitError(
                    f"column {j + 1} ({axes[j]!r}) has no marker name above it",
                    path=path,
                    line=line - 1,
                )
            cols.coord(j, current, match.group(1), hint)
        else:
            current = None
            both = [c for c in (names[j], axes[j]) if c]
            merged = [a or n for a, n in zip(axes, names, strict=True)]
            cols.other(j, both[0] if both else "", merged)
    return cols


def read_csv(
    path, *, rate: float | None = None, unit: str | None = None, up: str | None = None
) -> MarkerData:
    """Read a CSV marker table (see the module docstring for the layouts it accepts)."""
    path = Path(path)
    up = check_up(up, path)
    if rate is not None:
        rate = check_rate(rate, path)
    if unit is not None:
        unit = normalize_unit(unit, path=path)
    lines = TextLines(path)  # walked from the file, never held whole
    filled = list(itertools.islice((i for i, line in enumerate(lines) if line.strip()), 2))
    if not filled:
        raise IkfitError(
            "empty file; expected a header row such as Frame,Time,NAME_X,NAME_Y,NAME_Z", path=path
        )
    first = filled[0]
    delimiter = _sniff(lines[first], lines[filled[1]] if len(filled) > 1 else None)
    reader = csv.reader(lines[first:], delimiter=delimiter, skipinitialspace=True)
    # (line number, stripped cells) of each row, blank lines left out; the data rows are parsed
    # as they come, none kept (an hour's capture holds half a billion cells)
    rows = ((first + reader.line_num, [c.strip() for c in cells]) for cells in reader
            if len(cells) > 1 or (cells and cells[0].strip()))  # fmt: skip
    header_rows = list(itertools.islice(rows, 3))  # the names, an X/Y/Z row, a units row
    if not header_rows:
        raise IkfitError(
            "empty file; expected a header row such as Frame,Time,NAME_X,NAME_Y,NAME_Z", path=path
        )
    (line1, head), rest = header_rows[0], header_rows[1:]
    if rest and sum(bool(_AXIS.fullmatch(c)) for c in rest[0][1]) >= 3:
        (line2, axes), rest = rest[0], rest[1:]
        cols = _names_row(head, axes, path, line2)
        header_width = max(len(head), len(axes))
    else:
        cols = _single_header(head, path, line1)
        header_width = len(head)
    if not cols.coords:
        raise IkfitError(
            f"no marker columns in the header {lines[first][:60]!r}; expected "
            "NAME_X,NAME_Y,NAME_Z columns (or a names row above an X,Y,Z row), "
            "separated by commas, semicolons or tabs",
            path=path,
            line=line1,
        )
    names, triples = cols.triples()
    if rest:  # an optional units row: ",,mm,mm,mm"
        cells = rest[0][1]
        units = {cells[j].lower() for j, _, _ in cols.coords if j < len(cells) and cells[j]}
        if units and all(u in UNIT_ALIASES for u in units):
            cols.hints |= {UNIT_ALIASES[u] for u in units}
            rest = rest[1:]

    def data_rows():  # rows of bare delimiters are data if a row follows them, else the tail
        bare = []
        for row in itertools.chain(rest, rows):
            if not any(row[1]):
                bare.append(row)
                continue
            yield from bare
            bare.clear()
            yield row

    m = len(names)
    # at most one row a line from here on (a quoted cell may span lines; a line of tabs is a
    # row of a tab-separated file)
    room = len(lines) - first - (len(header_rows) - len(rest))
    positions = np.empty((room, m, 3))
    # per row, in arrays (an hour's rows as Python numbers and strings would be ~200 B each)
    times, frames, numbers = np.empty(room), np.empty(room, dtype=np.int64), np.empty(room, int)
    places = 0  # the most decimals a time cell prints: the times' resolution
    columns = [j for t in triples for j in t]
    decimal_comma = delimiter == ";"
    n = 0
    for i, (number, cells) in enumerate(data_rows()):
        numbers[i] = number
        n = i + 1
        if len(cells) < header_width - len(cols.ignored):
            raise IkfitError(
                f"row has {len(cells)} cells but the header has {header_width} "
                "columns (a row cut short?)",
                path=path,
                line=number,
            )
        extra = [c for c in cells[header_width:] if c] + [
            cells[j] for j in cols.ignored if j < len(cells) and cells[j]
        ]
        if extra:
            raise IkfitError(
                f"row has a value {extra[0]!r} in a column the header does not name",
                path=path,
                line=number,
            )
        try:
            values = [float(cells[j]) if cells[j] else math.nan for j in columns]
        except ValueError:
            values = None
        if values is None or any(math.isinf(v) for v in values):
            values = [
                parse_number(
                    cells[j],
                    path=path,
                    line=number,
                    decimal_comma=decimal_comma,
                    what=f"marker {names[k // 3]!r} {'XYZ'[k % 3]}",
                )
                for k, j in enumerate(columns)
            ]
        positions[i] = np.reshape(values, (m, 3))
        if cols.frame is not None:
            frames[i] = parse_frame_number(cells[cols.frame], path=path, line=number)
        if cols.time is not None:
            t = parse_number(
                cells[cols.time], path=path, line=number, what="time", decimal_comma=decimal_comma
            )
            if math.isnan(t):
                raise IkfitError("no time in the time column", path=path, line=number)
            times[i] = t * cols.time_scale
            places = max(places, decimals(cells[cols.time]))
    if not n:
        raise IkfitError("no data rows below the header", path=path, line=line1)
    positions, numbers = positions[:n], numbers[:n]
    frames = frames[:n] if cols.frame is not None else None
    times = times[:n] if cols.time is not None else np.empty(0)
    def cells_of(line: str) -> list[str]:
        return next(csv.reader([line], delimiter=delimiter, skipinitialspace=True))

    time_cells = LineCells(lines, numbers, cells_of, cols.time)  # read again for a message only

    skips = np.flatnonzero(np.diff(frames) != 1) + 1 if frames is not None else []
    if len(skips):
        i = int(skips[0])
        warnings.warn(
            f"{path}:{numbers[i]}: frame {frames[i]} follows frame {frames[i - 1]}; "
            "the rows are read as evenly spaced frames",
            IkfitWarning,
            stacklevel=2,
        )
    half = half_digit(places, cols.time_scale) if times.size else 0.0
    if rate is None:
        if times.size < 2:
            raise IkfitError(
                ("no time column" if cols.time is None else "one frame only")
                + "; pass the frame rate (rate=..., the CLI's --rate)",
                path=path,
            )
        rate = rate_from_times(times, time_cells, numbers, path=path, half=half, frames=frames)
        rate_from = "time column"
    else:
        if times.size > 1:
            check_grid(times, rate, time_cells, numbers, path=path, fatal=False, half=half)
        rate_from = "argument"
    if len(cols.hints) > 1:
        raise IkfitError(
            f"the header gives several length units ({', '.join(sorted(cols.hints))})"
            "; expected one",
            path=path,
            line=line1,
        )
    unit_assumed = unit is None and not cols.hints
    unit = unit or (cols.hints.pop() if cols.hints else "mm")
    zero_gaps = normalize_gaps(positions, names, path=path)
    meta = {
        "format": "csv",
        "delimiter": delimiter,
        "rate_from": rate_from,
        "unit_assumed": unit_assumed,
        "start_time": float(times[0]) if times.size else None,
        "zero_gaps": zero_gaps,
    }
    return MarkerData(
        names=tuple(names),
        positions=positions,
        rate=rate,
        unit=unit,
        up=up,
        first_frame=int(frames[0]) if frames is not None else 1,
        source=str(path),
        meta=meta,
    )


def write_csv(path, data: MarkerData, *, precision: int = 5, protect=()) -> None:
    """Write ``Frame,Time,NAME_X (unit),NAME_Y (unit),NAME_Z (unit),...``; NaN gaps as empty cells.

    Deterministic bytes; times are ``(frame - 1) / rate`` with at least 6 decimals, coordinates
    ``precision`` decimals in ``data.unit``. Names are quoted where CSV needs it.
    """
    path = Path(path)
    check_names_writable(data.names, path, forbidden="\t\n\r")
    header = io.StringIO()
    cells = ["Frame", "Time"] + [f"{n}_{a} ({data.unit})" for n in data.names for a in "XYZ"]
    csv.writer(header, lineterminator="\n").writerow(cells)
    rows = format_rows(data.first_frame, data.rate, data.positions, precision, ",")
    with atomic_write(path, protect=protect) as f:
        f.write(header.getvalue() + "".join(row + "\n" for row in rows))
