"""What the text formats share (TRC, plain CSV, and the Vicon, QTM and Motive exports): reading
lines, splitting and parsing cells, gaps, rates.

Numbers: a cell is a float; an empty cell or ``NaN`` is a gap; ``Inf`` and anything that is not a
number are errors naming the file, the line and the column. A marker's X/Y/Z triple is a gap as a
whole: when one or two of its cells are empty (or NaN) the whole triple becomes NaN and the reader
warns once; an exact ``(0, 0, 0)`` is the gap convention of several capture systems and also reads
as a gap (counted in ``meta["zero_gaps"]``).
"""

from __future__ import annotations

import itertools
import math
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .._errors import IkfitError, IkfitWarning

UP_AXES = ("x", "y", "z")


def read_lines(path, *, what: str | None = None) -> list[str]:
    """The file's lines as a list (``TextLines``' reading: ``\n``, ``\r\n`` or ``\r``
    endings; a UTF-8 BOM dropped; bytes that are not UTF-8 read as Windows' code page, as QTM
    and Motive may write names).

    ``what`` names the expected format (``"a Vicon CSV export"``): then an empty or binary
    file is refused here too, and the messages say what was expected.
    """
    path = Path(path)
    expected = f"; expected {what}" if what else ""
    if what is not None:
        with _opened(path, "rb", expected) as f:
            head = f.read(65536)
            if b"\x00" in head:
                raise IkfitError(f"binary content (NUL bytes){expected} as text", path=path)
            if not head.strip() and not any(c.strip() for c in iter(lambda: f.read(1 << 20), b"")):
                raise IkfitError(f"file is empty{expected}", path=path)
    return list(TextLines(path, what=what))


def _opened(path: Path, mode: str, expected: str = "", **kw):
    try:
        return open(path, mode, **kw)  # noqa: SIM115 (the caller's with closes it)
    except FileNotFoundError:
        raise IkfitError(f"file not found{expected}", path=path) from None
    except OSError as e:
        raise IkfitError(f"cannot read: {e.strerror}{expected}", path=path) from None


class TextLines(Sequence):
    """A text file's lines, read from the file each time they are walked, never held whole: a
    long capture's text is ~1.2 KB a frame (an hour's TRC at 120 Hz: half a gigabyte), more than
    the array it parses into. ``\n``, ``\r\n`` and ``\r`` end a line (dropped); a UTF-8 BOM
    is dropped; a file that is not UTF-8 is read as Windows' code page (cp1252), as QTM and
    Motive may write names -- decided by a first walk, which also counts the lines and keeps
    the first ``HEAD`` (a header's). ``lines[i]`` past those, and ``lines[a:b]`` (an iterator,
    not a list), read the file again."""

    HEAD = 64

    def __init__(self, path, *, what: str | None = None):
        self.path = Path(path)
        self._expected = f"; expected {what}" if what else ""
        for encoding, errors in (("utf-8-sig", "strict"), ("cp1252", "replace")):
            self.encoding, self.errors = encoding, errors
            head, n = [], 0
            try:
                for line in self:
                    if n < self.HEAD:
                        head.append(line)
                    n += 1
            except UnicodeDecodeError:
                continue
            break
        self._head, self._n = head, n

    def __iter__(self):
        with _opened(self.path, "r", self._expected, encoding=self.encoding, errors=self.errors,
                     newline=None) as f:  # fmt: skip
            for line in f:
                yield line[:-1] if line.endswith("\n") else line

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, i):
        if isinstance(i, slice):
            start, stop, step = i.indices(self._n)
            return itertools.islice(iter(self), start, stop, step)
        j = i + self._n if i < 0 else i
        if not 0 <= j < self._n:
            raise IndexError(i)
        if j < len(self._head):
            return self._head[j]
        return next(itertools.islice(iter(self), j, None))


def check_up(up: str | None, path) -> str | None:
    if up is None:
        return None
    key = str(up).strip().lower()
    if key not in UP_AXES:
        raise IkfitError(f"up axis {up!r}: expected x, y or z", path=path)
    return key


def check_rate(rate, path, *, line: int | None = None, what: str = "rate") -> float:
    try:
        value = float(rate)
    except (TypeError, ValueError):
        raise IkfitError(f"{what} {rate!r} is not a number", path=path, line=line) from None
    if not math.isfinite(value) or value <= 0:
        raise IkfitError(
            f"{what} must be a positive number of frames per second, got {rate!r}",
            path=path,
            line=line,
        )
    return value


def parse_number(cell: str, *, path, line: int, what: str, decimal_comma: bool = False) -> float:
    """One cell: a float, NaN for an empty cell or NaN; IkfitError for Inf or text."""
    cell = cell.strip()
    if not cell:
        return math.nan
    try:
        value = float(cell)
    except ValueError:
        if decimal_comma and cell.count(",") == 1 and "." not in cell:
            return parse_number(cell.replace(",", "."), path=path, line=line, what=what)
        raise IkfitError(f"{what}: {cell!r} is not a number", path=path, line=line) from None
    if math.isinf(value):
        raise IkfitError(
            f"{what}: {cell!r} is infinite; expected a coordinate, or an empty cell "
            "or NaN for a gap",
            path=path,
            line=line,
        )
    return value


def split_cells(line: str, sep: str) -> list[str]:
    return [c.strip() for c in line.split(sep)]


def is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def parse_row(
    cells: list[str], columns: list[int], *, path, line: int, column_names: list[str]
) -> np.ndarray:
    """Floats from ``cells`` at ``columns`` (``parse_number`` each; a missing cell is a gap),
    errors naming the column by its 1-based number and name."""
    return np.array([
        parse_number(cells[j] if j < len(cells) else "", path=path, line=line,
                     what=f"column {j + 1} ({column_names[k]})")
        for k, j in enumerate(columns)
    ], dtype=float)  # fmt: skip


def gaps_to_nan(positions: np.ndarray, *, zeros_are_gaps: bool) -> np.ndarray:
    """A sample with any NaN coordinate (or, optionally, exactly (0, 0, 0)) becomes all NaN
    (the vendor exports' gap rules; ``normalize_gaps`` is the TRC's and plain CSV's). In place
    where ``positions`` is a float array already (the readers' freshly stacked rows)."""
    pos = np.asarray(positions, dtype=float)
    gap = np.isnan(pos).any(axis=-1)
    if zeros_are_gaps:
        gap |= (pos == 0.0).all(axis=-1)
    pos[gap] = np.nan
    return pos


def parse_frame_number(cell: str, *, path, line: int) -> int:
    value = parse_number(cell, path=path, line=line, what="frame number")
    if not math.isfinite(value) or value != int(value):
        raise IkfitError(
            f"frame number {cell.strip()!r}: expected a whole number", path=path, line=line
        )
    return int(value)


def decimals(cell: str) -> int:
    """Digits after the decimal point, trailing zeros left out (0 for ``'3'``, ``'1e-3'``)."""
    cell = cell.strip().lower()
    if "e" in cell or "." not in cell:
        return 0
    return len(cell.rstrip("0")) - cell.index(".") - 1


def normalize_gaps(positions: np.ndarray, names, *, path) -> int:
    """In place: partial triples and exact (0, 0, 0) become NaN. Returns the (0, 0, 0) count.
    A block of ``GAP_BLOCK`` frames at a time: no trial-sized masks on a long capture."""
    n_partial, first, zeros = 0, None, 0
    for start in range(0, len(positions), GAP_BLOCK):
        block = positions[start : start + GAP_BLOCK]
        nan = np.isnan(block)
        partial = nan.any(axis=2) & ~nan.all(axis=2)
        if partial.any():
            if first is None:
                frames, markers = np.nonzero(partial)
                first = (int(markers[0]), start + int(frames[0]))
            n_partial += int(partial.sum())
            block[partial] = np.nan
        zero = (block == 0.0).all(axis=2)
        block[zero] = np.nan
        zeros += int(zero.sum())
    if n_partial:
        warnings.warn(
            f"{path}: {n_partial} marker sample(s) have only some of X/Y/Z (first: "
            f"{names[first[0]]!r} in data row {first[1] + 1}); read as gaps",
            IkfitWarning,
            stacklevel=3,
        )
    return zeros


GAP_BLOCK = 8192  # frames normalize_gaps masks at once


def _nearest(first: int, last: int, x: float, count: int) -> list[int]:
    """Up to ``count`` integers of ``first..last``, nearest ``x`` first."""
    centre = min(max(round(x), first), last)
    out, step = [], 0
    while len(out) < count and (centre - step >= first or centre + step <= last):
        for j in (centre - step, centre + step) if step else (centre,):
            if first <= j <= last:
                out.append(j)
        step += 1
    return sorted(out[:count], key=lambda j: abs(j - x))


def _simplest_rate(times, lo, hi, near, half, frames=None) -> float | None:
    """The rate in [lo, hi] with the fewest decimals that reproduces ``times`` to their print.

    First choice: with ``frames``, a rate that prints every time as ``(frame - 1) / rate`` (the
    writers' convention, so write -> read -> write gives the same bytes). Else: one for which some
    start time ``c`` puts every ``c + i / rate`` within ``half`` of ``times[i]``. Candidates nearer
    ``near`` are tried first.
    """
    steps = np.arange(len(times))
    slack = 2 * half * (1 + 1e-9) + 1e-12 * max(1.0, abs(times[-1]))
    tests = []
    if frames is not None:
        base = np.asarray(frames, dtype=float) - 1
        tests.append(lambda r: np.abs(base / r - times).max() <= half * (1 - 1e-6))
    tests.append(lambda r: np.ptp(times - steps / r) <= slack)
    for test in tests:
        for k in range(0, 10):
            q = 10.0**-k
            first, last = math.ceil(lo / q - 1e-9), math.floor(hi / q + 1e-9)
            for j in _nearest(first, last, near / q, 50):
                rate = round(j * q, k)
                if rate > 0 and test(rate):
                    return rate
    return None


def time_resolution(cells: list[str], scale: float = 1.0) -> float:
    """Half the last printed digit of a time column, in seconds (``scale``: file unit to s)."""
    return half_digit(max(decimals(c) for c in cells), scale)


def half_digit(places: int, scale: float = 1.0) -> float:
    """Half the last digit of numbers printed with ``places`` decimals, times ``scale``."""
    return 0.5 * 10.0**-places * scale


class LineCells:
    """Column ``column`` of the rows on lines ``numbers`` (1-based) of ``lines``, each split
    again (``split``: a line to its cells) when asked: what names a cell in a message, without
    holding every row's."""

    def __init__(self, lines, numbers, split, column: int):
        self.lines, self.numbers, self.split, self.column = lines, numbers, split, column

    def __len__(self) -> int:
        return len(self.numbers)

    def __getitem__(self, i: int) -> str:
        return self.split(self.lines[int(self.numbers[i]) - 1])[self.column]


def rate_from_times(times, cells, lines, *, path, half=None, frames=None) -> float:
    """Frames per second from an evenly spaced time column (seconds).

    The rate is ``(n - 1) / (t_last - t_first)`` — not the median of the differences, which for
    times rounded to milliseconds (OpenSim's walk: 0.017 s steps at 60 Hz) is 58.8 Hz. Each time
    must lie within a quarter frame of the even grid (else a frame was dropped). The times fix the
    rate only to within their printed resolution; the rate returned is the one with the fewest
    decimals that reproduces every time to its printed digits (``0.016667`` s steps give 60, not
    59.9988), else the estimate itself. Trailing zeros do not count as printed digits: OpenSim's
    ``0.017000`` is a time rounded to milliseconds.
    """
    n = len(times)
    steps = np.diff(times)
    bad = np.nonzero(~(steps > 0))[0]
    if bad.size:
        i = bad[0] + 1
        raise IkfitError(
            f"time {cells[i].strip()!r} does not increase from the row before; "
            "expected evenly spaced times in seconds",
            path=path,
            line=lines[i],
        )
    span = times[-1] - times[0]
    half = time_resolution(cells) if half is None else half
    check_grid(times, (n - 1) / span, cells, lines, path=path, fatal=True, half=half)
    estimate = (n - 1) / span
    lo = (n - 1) / (span + 2 * half)
    hi = (n - 1) / (span - 2 * half) if span > 2 * half else 10 * estimate
    return _simplest_rate(times, lo, hi, estimate, half, frames) or estimate


def check_grid(times, rate, cells, lines, *, path, fatal: bool, half=None, rows=None) -> bool:
    """Every time within a quarter frame (plus print rounding) of ``t0 + (row - row0) / rate``.

    ``rows`` gives each time's data-row index where some rows have no time (default 0..n-1).
    """
    half = time_resolution(cells) if half is None else half
    rows = np.arange(len(times)) if rows is None else np.asarray(rows)
    grid = times[0] + (rows - rows[0]) / rate
    off = np.abs(times - grid) > 0.25 / rate + 2 * half
    if not off.any():
        return True
    i = int(np.argmax(off))
    frames = rows[-1] - rows[0]
    implied = frames / (times[-1] - times[0]) if times[-1] > times[0] else math.nan
    message = (
        f"time {cells[i].strip()!r} is off the even {rate:g} Hz grid (the time column "
        f"implies {implied:.4g} Hz over the whole file)"
    )
    if fatal:
        raise IkfitError(
            message + "; expected evenly spaced times (a dropped frame?)", path=path, line=lines[i]
        )
    warnings.warn(f"{path}:{lines[i]}: {message}", IkfitWarning, stacklevel=3)
    return False


def format_rate(rate: float) -> str:
    """``60.0`` -> ``'60.00'`` (OpenSim's style) when exact, else the shortest exact repr."""
    text = f"{rate:.2f}"
    return text if float(text) == rate else repr(float(rate))


def format_rows(first_frame: int, rate: float, positions: np.ndarray, precision: int, sep: str):
    """Data rows ``frame sep time sep x sep y sep z ...``; NaN as an empty cell; no line ends."""
    if isinstance(precision, bool) or not isinstance(precision, int) or not 0 <= precision <= 15:
        raise IkfitError(f"precision must be a whole number of decimals 0..15, got {precision!r}")
    flat = positions.reshape(len(positions), -1)
    fmt = f"{{:.{precision}f}}".format
    time_fmt = f"{{:.{max(precision, 6)}f}}".format
    rows = []
    for i, row in enumerate(flat):
        cells = ["" if v != v else fmt(v) for v in row.tolist()]
        frame = first_frame + i
        rows.append(sep.join([str(frame), time_fmt((frame - 1) / rate), *cells]))
    return rows


def check_names_writable(names, path, *, forbidden: str) -> None:
    seen = set()
    for name in names:
        if not isinstance(name, str) or not name or name != name.strip():
            raise IkfitError(
                f"marker name {name!r}: expected a non-empty name without leading or "
                "trailing spaces",
                path=path,
            )
        if any(c in name for c in forbidden) or any(ord(c) < 32 for c in name):
            raise IkfitError(
                f"marker name {name!r} contains a tab, newline or control character", path=path
            )
        if name in seen:
            raise IkfitError(f"marker name {name!r} appears twice", path=path)
        seen.add(name)
