"""Vicon CSV exports: Nexus 2 ``Trajectories`` blocks and the older ``TRAJECTORIES`` layout.

Nexus 2 (other blocks, ``Devices`` before and ``Model Outputs`` after, are skipped)::

    Trajectories
    100
    ,,Subject:LASI,,,Subject:RASI,,,
    Frame,Sub Frame,X,Y,Z,X,Y,Z
    ,,mm,mm,mm,mm,mm,mm
    1,0,231.4,-1052.2,932.7,,,          <- empty cells are gaps

Workstation / Nexus 1 (mm, no units row)::

    TRAJECTORIES
    100,Hz
    ,LFHD,,,RFHD,,,
    Field #,X,Y,Z,X,Y,Z
    1,174.57,324.51,1728.94,...

The block ends at a blank line or the end of the file. Subject prefixes are stripped; the
model outputs Workstation appends to the trajectories (segment axes ``PELO PELA PELL PELP``...,
``*Angles``) and unlabelled ``*111`` trajectories are skipped by the rules of
``ikfit.io._labels`` and named in ``meta["skipped"]``; empty trajectories go to ``meta["empty"]``.
Vicon's lab frame is Z up, which the file does not restate: ``up="z"`` unless ``up`` is given.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .._errors import IkfitError
from .._markers import MarkerData
from .._units import normalize_unit
from ._labels import classify_non_markers, labelled_points, strip_prefixes
from ._tabular import check_rate, gaps_to_nan, is_number, parse_row, read_lines, split_cells

_WHAT = "a Vicon CSV export with a Trajectories block"


def read_vicon_csv(
    path: str | Path,
    *,
    strip_prefix: bool = True,
    keep_non_markers: bool = False,
    up: str | None = "z",
) -> MarkerData:
    """Read the Trajectories block of a Vicon CSV export (see the module docstring)."""
    lines = read_lines(path, what=_WHAT)
    start = next(
        (i for i, ln in enumerate(lines) if split_cells(ln, ",")[0].lower() == "trajectories"),
        None,
    )
    if start is None:
        raise IkfitError(f"no 'Trajectories' line; expected {_WHAT}", path=path)

    def row(i: int, expected: str) -> list[str]:
        if i >= len(lines):
            raise IkfitError(
                f"file ends after line {len(lines)}; expected {expected}", path=path, line=i + 1
            )
        return split_cells(lines[i], ",")

    rate_cells = row(start + 1, "the frame rate below 'Trajectories'")
    rate = check_rate(rate_cells[0], path, line=start + 2, what="Trajectories rate")
    names_row = row(start + 2, "the row of marker names")
    header = row(start + 3, "the 'Frame,Sub Frame,X,Y,Z' row")
    if header[0] not in ("Frame", "Field #"):
        raise IkfitError(
            f"expected the 'Frame,Sub Frame,X,Y,Z,...' (or 'Field #,X,Y,Z,...') row, "
            f"found {lines[start + 3][:40]!r}",
            path=path,
            line=start + 4,
        )
    x_cols = [
        j
        for j in range(len(header) - 2)
        if header[j] == "X" and header[j + 1] == "Y" and header[j + 2] == "Z"
    ]
    if not x_cols:
        raise IkfitError("no X,Y,Z columns in the header row", path=path, line=start + 4)
    raw_names = []
    for j in x_cols:
        name = names_row[j] if j < len(names_row) else ""
        if not name:
            raise IkfitError(
                f"no trajectory name above column {j + 1} (X)", path=path, line=start + 3
            )
        raw_names.append(name)

    first_data = start + 4
    unit = "mm"
    if first_data < len(lines):
        cells = split_cells(lines[first_data], ",")
        if cells[0] == "" and any(cells):  # the units row: ",,mm,mm,mm,..."
            units = {cells[j] for j in x_cols if j < len(cells) and cells[j]}
            if len(units) > 1:
                raise IkfitError(
                    f"trajectories in different units {sorted(units)}; expected one length unit",
                    path=path,
                    line=first_data + 1,
                )
            if units:
                unit = normalize_unit(units.pop(), path=path, field=f"line {first_data + 1} units")
            first_data += 1

    columns = [j + k for j in x_cols for k in range(3)]
    column_names = [f"{n} {a}" for n in raw_names for a in "XYZ"]
    need = max(columns) + 1
    rows: list[np.ndarray] = []
    frames: list[int] = []
    for i in range(first_data, len(lines)):
        cells = split_cells(lines[i], ",")
        if not any(cells):
            break  # the blank line that ends the block
        if not is_number(cells[0]):
            raise IkfitError(
                f"frame number {cells[0]!r} is not a number; expected a data row or a blank line "
                "before the next block",
                path=path,
                line=i + 1,
            )
        if len(cells) < need:
            raise IkfitError(
                f"truncated row: {len(cells)} cells, expected {need}", path=path, line=i + 1
            )
        frames.append(int(float(cells[0])))
        rows.append(parse_row(cells, columns, path=path, line=i + 1, column_names=column_names))
    if not rows:
        raise IkfitError("the Trajectories block has no data rows", path=path, line=first_data + 1)
    steps = np.diff(frames)
    if (steps != 1).any():
        k = int(np.argmax(steps != 1))
        raise IkfitError(
            f"frame {frames[k + 1]} follows frame {frames[k]}; expected consecutive frames",
            path=path,
            line=first_data + k + 2,
        )

    pos = gaps_to_nan(np.stack(rows).reshape(len(rows), len(raw_names), 3), zeros_are_gaps=True)
    names = strip_prefixes(raw_names, source=str(path)) if strip_prefix else raw_names
    layout = "nexus2" if header[0] == "Frame" else "workstation"
    return labelled_points(
        names, pos, classify_non_markers(names), keep_non_markers=keep_non_markers,
        source=str(path), rate=rate, unit=unit, up=up, first_frame=frames[0],
        meta={"format": "vicon-csv", "layout": layout, "labels_in_file": tuple(raw_names)},
    )  # fmt: skip
