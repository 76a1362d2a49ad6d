"""TRC marker files, in OpenSim's layout (what OpenSim, Motion Analysis and most converters write).

::

    PathFileType  4  (X/Y/Z)  walk.trc
    DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  OrigNum...
    60.00     60.00       151        41          mm     60.00         1                   151
    Frame#  Time  R.ASIS        L.ASIS  ...
                  X1  Y1  Z1    X2  Y2  Z2 ...
    (an optional blank line)
    1  0.000000  617.24762  1055.27502  170.78198  ...

The header rows are read as OpenSim 4 reads them. The keys and values rows (lines 2 and 3) are
paired by position after splitting on runs of whitespace, so the padding real files carry (runs of
tabs, values padded with spaces: ``  100.0\t\t  100.0\t\t    238\t\t     41\t\t mm``, trailing
tabs) does not matter; the two rows must hold as many values as keys, and ``DataRate``,
``NumFrames``, ``NumMarkers`` and ``Units`` must be among the keys (``OrigDataStartFrame`` and the
other keys may be absent, where OpenSim 4.6 wants all eight). The names row is split on tabs and its
empty cells dropped (names may contain spaces). Blank lines before the data and frame numbers that
do not start at 1 are read as they are.

Cells are tab separated; a file with no tab in its names row may use commas, or runs of spaces
when no marker name contains a space and no cell is empty (gaps then must be written ``NaN``).

Gaps: an empty cell or ``NaN``; an exact ``(0, 0, 0)`` also reads as a gap. A data row may stop
early (writers that drop trailing empty cells) only at a marker boundary: the markers it leaves
out are gaps. A row that stops inside a marker's X/Y/Z triple is cut short, an error.

The header is authoritative: the rate is ``DataRate`` (the time column is checked against it and a
disagreement warns), the unit ``Units``, ``first_frame`` the first row's ``Frame#``. ``NumFrames``
one off from the rows present warns and the rows win; more than one off is an error. Marker names
must be unique (an error names the repeats).

Axes. TRC does not say which axis is up. OpenSim's convention is Y (``UP_CONVENTION``, carried in
``meta["up_convention"]``), but lab exports are often Z up, so the reader leaves ``up`` unstated
(``None``) unless the caller gives it, and the pipeline tells it from the markers as for any file
that does not say (``ikfit._up_axis``). The writer keeps the convention: it writes Y up, turning
data whose ``up`` is another axis, and data that does not state one by the axis its head and foot
markers say (with a warning when that is not Y); data without such markers is written as given.
So a TRC that ikfit writes reads back, and fits, as the data it came from.
"""

from __future__ import annotations

import math
import re
import warnings
from pathlib import Path

import numpy as np

from .._atomic import atomic_write
from .._errors import IkfitError, IkfitWarning
from .._markers import MarkerData
from .._units import normalize_unit
from .._up_axis import guess_up
from ._tabular import (
    LineCells,
    TextLines,
    check_grid,
    check_names_writable,
    check_rate,
    check_up,
    decimals,
    format_rate,
    format_rows,
    half_digit,
    normalize_gaps,
    parse_frame_number,
    parse_number,
)

_KEYS = (
    "DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units",
    "OrigDataRate", "OrigDataStartFrame", "OrigNumFrames",
)  # fmt: skip
_AXIS_LABEL = re.compile(r"([XYZ])(\d*)", re.IGNORECASE)
UP_CONVENTION = "y"  # OpenSim's for TRC; the file itself does not say


def _splitter(names_line: str):
    if "\t" in names_line:
        return lambda s: s.split("\t"), "tab"
    if "," in names_line:
        return lambda s: s.split(","), "comma"
    return lambda s: s.split(), "whitespace"


def _header_cells(line: str, delimiter: str) -> list[str]:
    """The non-empty cells of a keys or values row: split on commas in a comma-separated file,
    else on runs of whitespace (OpenSim splits on tabs and drops the empty cells)."""
    if delimiter == "comma":
        return [c.strip() for c in line.split(",") if c.strip()]
    return line.split()


def read_trc(path, *, up: str | None = None) -> MarkerData:
    """Read a TRC file; ``up`` is the caller's, else unstated (``None``): TRC does not say, and
    its Y-up convention (``meta["up_convention"]``) is not what every lab exports."""
    path = Path(path)
    up = check_up(up, path)
    lines = TextLines(path)  # walked from the file, never held whole
    if not any(line.strip() for line in lines):
        raise IkfitError("empty file; expected a TRC header starting with PathFileType", path=path)
    if len(lines) < 5:
        raise IkfitError(
            f"TRC header cut short: {len(lines)} line(s); expected 5 header lines "
            "(PathFileType, keys, values, names, X/Y/Z)",
            path=path,
            line=len(lines),
        )
    if not lines[0].strip().lower().startswith("pathfiletype"):
        raise IkfitError(
            f"expected a TRC file starting with 'PathFileType', got {lines[0][:40]!r}",
            path=path,
            line=1,
        )
    split, delimiter = _splitter(lines[3])

    # Lines 2-3: keys and values, paired by position (see the module docstring).
    keys = _header_cells(lines[1], delimiter)
    values = _header_cells(lines[2], delimiter)
    for key in ("DataRate", "NumFrames", "NumMarkers", "Units"):
        if key not in keys:
            raise IkfitError(
                f"TRC key row has no {key}; expected {' '.join(_KEYS)}", path=path, line=2
            )
    if len(values) != len(keys):
        raise IkfitError(
            f"TRC values row has {len(values)} values for the {len(keys)} keys of the key row "
            f"({' '.join(keys)}); expected one value under each key",
            path=path,
            line=3,
        )
    header = dict(zip(keys, values, strict=True))
    rate = check_rate(header["DataRate"], path, line=3, what="DataRate")
    try:
        unit = normalize_unit(header["Units"])
    except IkfitError:
        raise IkfitError(
            f"Units {header['Units']!r}: unknown length unit; expected mm, cm, m or in",
            path=path,
            line=3,
        ) from None
    n_frames_header = _count(header["NumFrames"], "NumFrames", path)
    n_markers = _count(header["NumMarkers"], "NumMarkers", path)

    # Line 4: Frame# Time NAME (empty) (empty) NAME ...
    cells = [c.strip() for c in split(lines[3])]
    if len(cells) < 2 or not cells[0].lower().startswith("frame") or cells[1].lower() != "time":
        raise IkfitError("TRC names row must start with 'Frame#' and 'Time'", path=path, line=4)
    names = [c for c in cells[2:] if c]
    if len(names) != n_markers:
        raise IkfitError(
            f"names row has {len(names)} marker names but NumMarkers is {n_markers}"
            + (
                " (in a file without tabs, names cannot contain spaces)"
                if delimiter == "whitespace"
                else ""
            ),
            path=path,
            line=4,
        )
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise IkfitError(
            f"marker name(s) {', '.join(map(repr, repeated))} appear more than once "
            "in the names row; expected unique names",
            path=path,
            line=4,
        )

    # Line 5: X1 Y1 Z1 X2 ...
    labels = [c for c in (c.strip() for c in split(lines[4])) if c]
    for j in range(max(len(labels), 3 * n_markers)):
        name = names[j // 3] if j // 3 < n_markers else None
        want = "XYZ"[j % 3]
        got = labels[j] if j < len(labels) else None
        match = _AXIS_LABEL.fullmatch(got) if got else None
        if name is None or match is None or match.group(1).upper() != want:
            if name is None:
                message = f"{n_markers} markers need only {3 * n_markers} X/Y/Z labels"
            else:
                message = (
                    f"expected {want}{j // 3 + 1} for marker {name!r} (its X/Y/Z triple "
                    "is incomplete)"
                )
            raise IkfitError(
                f"coordinate row: column {j + 3} is {got!r}; {message}",
                path=path,
                line=5,
            )

    # Data rows, parsed straight into one array: no row's cells are kept (an hour's capture is
    # half a billion of them), so an infinite cell is found again from its line.
    width = 3 * n_markers
    room = max(len(lines) - 5, 0)  # a row a line at most (blank lines are none)
    coords = np.empty((room, width))
    times = np.full(room, np.nan)  # NaN: a row without a time
    frames = np.empty(room, dtype=np.int64)
    line_numbers = np.empty(room, dtype=np.int64)
    places = 0  # the most decimals a time cell prints: the times' resolution
    i = 0
    for number, line in enumerate(lines[5:], start=6):
        if not line.strip():
            continue
        if i == room:
            raise IkfitError("the file changed while it was read", path=path, line=number)
        row = split(line)
        if len(row) < 2 or not row[0].strip():
            raise IkfitError(
                "data row must start with a frame number and a time", path=path, line=number
            )
        frames[i] = parse_frame_number(row[0], path=path, line=number)
        t = parse_number(row[1], path=path, line=number, what="time")
        if not math.isnan(t):
            times[i] = t
            places = max(places, decimals(row[1]))
        values = _row_values(row, names, delimiter, path, number)
        coords[i] = _floats(values, names, path, number)
        line_numbers[i] = number
        i += 1
    n_rows = i
    coords, times, frames, line_numbers = (a[:n_rows] for a in (coords, times, frames,
                                                                line_numbers))  # fmt: skip
    bad = np.flatnonzero(np.isinf(coords).any(axis=1))
    if bad.size:  # one check of the whole array, not one a cell; the cell named from its line
        number = int(line_numbers[bad[0]])
        _cell_error(_row_values(split(lines[number - 1]), names, delimiter, path, number), names,
                    path, number)  # fmt: skip

    if n_rows != n_frames_header:
        message = f"NumFrames is {n_frames_header} but the file has {n_rows} data rows"
        if abs(n_rows - n_frames_header) > 1:
            raise IkfitError(message, path=path, line=3)
        warnings.warn(f"{path}:3: {message}; using the rows", IkfitWarning, stacklevel=2)
    positions = coords.reshape(n_rows, n_markers, 3)
    skips = np.flatnonzero(np.diff(frames) != 1) + 1
    if skips.size:
        i = int(skips[0])
        warnings.warn(
            f"{path}:{line_numbers[i]}: frame {frames[i]} follows frame "
            f"{frames[i - 1]}; the rows are read as evenly spaced frames",
            IkfitWarning,
            stacklevel=2,
        )
    timed = np.flatnonzero(~np.isnan(times))
    if timed.size > 1:
        check_grid(
            times[timed],
            rate,
            LineCells(lines, line_numbers[timed], split, 1),  # read again for a message only
            line_numbers[timed],
            path=path,
            fatal=False,
            half=half_digit(places),
            rows=timed,
        )
    zero_gaps = normalize_gaps(positions, names, path=path)
    meta = {
        "format": "trc",
        "delimiter": delimiter,
        "header": header,
        "path_file_type": lines[0].strip(),
        "start_time": float(times[0]) if n_rows and not math.isnan(times[0]) else None,
        "zero_gaps": zero_gaps,
        "up_convention": UP_CONVENTION,
    }
    return MarkerData(
        names=tuple(names),
        positions=positions,
        rate=rate,
        unit=unit,
        up=up,
        first_frame=int(frames[0]) if n_rows else 1,
        source=str(path),
        meta=meta,
    )


def _count(cell: str, key: str, path) -> int:
    try:
        value = int(cell)
    except ValueError:
        value = -1
    if value < 0:
        raise IkfitError(f"{key} {cell!r}: expected a whole number", path=path, line=3)
    return value


def _row_values(row: list[str], names, delimiter: str, path, number: int) -> list[str]:
    """A data row's coordinate cells, ``3 x markers`` of them: trailing empty cells dropped,
    trailing markers left out read as gaps (tab- or comma-separated files); too many values, or
    a row cut short inside a triple or without tabs, raise."""
    width = 3 * len(names)
    values = row[2:]
    if len(values) > width:
        extra = [v for v in values[width:] if v.strip()]
        if extra:
            raise IkfitError(
                f"data row has {len(values)} coordinate cells; the header "
                f"declares {len(names)} markers ({width} cells)",
                path=path,
                line=number,
            )
        return values[:width]
    if len(values) < width:
        if delimiter == "whitespace" or len(values) % 3:
            where = (
                f"inside marker {names[len(values) // 3]!r}'s X/Y/Z"
                if len(values) % 3
                else f"at marker {names[len(values) // 3]!r}"
            )
            raise IkfitError(
                f"data row cut short {where}: {len(values)} of {width} coordinate cells"
                + (" (a file without tabs must write gaps as NaN)"
                   if delimiter == "whitespace" else ""),
                path=path,
                line=number,
            )  # fmt: skip
        return values + [""] * (width - len(values))  # trailing markers left out: gaps
    return values


def _floats(values: list[str], names, path, number: int) -> list[float]:
    """A data row's coordinates (an empty cell: NaN); text raises here, with the cell named,
    an infinity later (one check of the whole array, not one a cell)."""
    try:
        return [float(v) if v else math.nan for v in values]  # float() skips the padding
    except ValueError:
        pass
    try:
        return [float(v) if v.strip() else math.nan for v in values]  # a cell of spaces: a gap
    except ValueError:
        _cell_error(values, names, path, number)


def _cell_error(values: list[str], names, path, number: int):
    for j, v in enumerate(values):  # the slow path: find the cell and say which one
        parse_number(v, path=path, line=number, what=f"marker {names[j // 3]!r} {'XYZ'[j % 3]}")


def write_trc(path, data: MarkerData, *, precision: int = 5, protect=()) -> None:
    """Write ``data`` as a TRC file in OpenSim's layout, Y up; NaN gaps as empty cells.

    Y up (TRC's convention): data whose ``up`` is another axis is turned by ``to_y_up``; data
    that does not state its axis is turned by the axis its head and foot markers say (a warning
    says so when that is not Y), and written as given without such markers (see ``_y_up``). Deterministic: the same data gives the same bytes. Times are ``(frame - 1) /
    rate`` with at least 6 decimals; coordinates have ``precision`` decimals in ``data.unit``.
    """
    path = Path(path)
    check_names_writable(data.names, path, forbidden="\t\n\r")
    data = _y_up(data, path)
    n, m = data.n_frames, data.n_markers
    rate = format_rate(data.rate)
    rows = format_rows(data.first_frame, data.rate, data.positions, precision, "\t")
    head = [
        f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
        "\t".join(_KEYS),
        "\t".join([rate, rate, str(n), str(m), data.unit, rate, str(data.first_frame), str(n)]),
        "Frame#\tTime\t" + "".join(f"{name}\t\t\t" for name in data.names),
        "\t\t" + "".join(f"{a}{i}\t" for i in range(1, m + 1) for a in "XYZ"),
        "",
    ]
    # Like OpenSim, every row after the key rows ends with a tab.
    with atomic_write(path, protect=protect) as f:
        f.write("\n".join(head + [row + "\t" for row in rows]) + "\n")


def _y_up(data: MarkerData, path: Path) -> MarkerData:
    """``data`` turned Y up for writing (see ``write_trc``). Unstated axes are taken only from
    head and foot markers (``guess_up``'s "markers" rule), which say Y again once turned: a file
    written, read and written again is the same file. The extent rule is not used here: on data
    as wide as it is tall it need not come back to Y."""
    if data.up is not None:
        return data.to_y_up()
    try:
        guess = guess_up(data)
    except IkfitError:  # too few markers to tell: as given
        return data
    if guess.method != "markers" or guess.sign < 0 or guess.axis == "y":
        return data
    warnings.warn(
        f"{path}: the data does not say which axis is up and its markers say {guess.axis} "
        f"({guess.detail}); written turned Y up, TRC's convention",
        IkfitWarning,
        stacklevel=3,
    )
    return data.to_y_up(guess.axis)
