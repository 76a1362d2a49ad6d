"""Cell plumbing the vendor CSV/TSV readers share: cells, numbers, gap rules (their files are
read by ``._tabular.read_lines``, as the TRC and plain-CSV readers' are).

Every error is an IkfitError naming the file, the 1-based line and, for a cell, the column.
"""

from __future__ import annotations

import math

import numpy as np

from .._errors import IkfitError


def split_cells(line: str, sep: str) -> list[str]:
    return [c.strip() for c in line.split(sep)]


def is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def parse_rate(cell: str, *, path, line: int, field: str) -> float:
    """A frame rate: a finite positive number, else an IkfitError naming the field."""
    try:
        rate = float(cell)
    except ValueError:
        raise IkfitError(
            f"{field}: {cell!r} is not a number; expected the frame rate in Hz",
            path=path,
            line=line,
        ) from None
    if not math.isfinite(rate) or rate <= 0:
        raise IkfitError(
            f"{field}: frame rate {cell!r}; expected a positive number of Hz", path=path, line=line
        )
    return rate


def parse_row(
    cells: list[str], columns: list[int], *, path, line: int, column_names: list[str]
) -> np.ndarray:
    """Floats from ``cells`` at ``columns``; an empty cell is NaN; text or Inf raise."""
    out = np.empty(len(columns))
    for k, j in enumerate(columns):
        cell = cells[j] if j < len(cells) else ""
        if cell == "":
            out[k] = np.nan
            continue
        try:
            v = float(cell)
        except ValueError:
            raise IkfitError(
                f"column {j + 1} ({column_names[k]}): {cell!r} is not a number",
                path=path,
                line=line,
            ) from None
        if math.isinf(v):
            raise IkfitError(
                f"column {j + 1} ({column_names[k]}): {cell!r} is infinite; expected a coordinate",
                path=path,
                line=line,
            )
        out[k] = v
    return out


def gaps_to_nan(positions: np.ndarray, *, zeros_are_gaps: bool) -> np.ndarray:
    """A sample with any NaN coordinate (or, optionally, exactly (0, 0, 0)) becomes all NaN."""
    pos = np.array(positions, dtype=float)
    gap = np.isnan(pos).any(axis=-1)
    if zeros_are_gaps:
        gap |= (pos == 0.0).all(axis=-1)
    pos[gap] = np.nan
    return pos
