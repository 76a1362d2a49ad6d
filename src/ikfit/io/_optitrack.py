"""OptiTrack Motive CSV export: labelled marker positions only.

Layout (Motive 2.x/3.x; the row labels sit in the first or second cell, data columns start at
the third)::

    Format Version,1.23,Take Name,walk,...,Export Frame Rate,120.000000,...,Length Units,Meters,...

    ,Type,Rigid Body,Rigid Body,...,Marker,Marker,Marker,...
    ,Name,Pelvis,Pelvis,...,Skeleton:LASI,Skeleton:LASI,Skeleton:LASI,...
    ,ID,1,1,...,1:1001,1:1001,1:1001,...
    ,Parent,...                                   <- optional
    ,,Rotation,Rotation,...,Position,Position,Position,...
    Frame,Time (Seconds),X,Y,Z,W,...,X,Y,Z,...
    0,0.000000,...

Kept: columns of ``Type`` ``Marker`` whose ``Position`` X, Y, Z are given, the asset prefix
stripped (``Skeleton:LASI`` -> ``LASI``). Skipped into ``meta["skipped"]``: rigid bodies, bones,
their *solved* markers (``Rigid Body Marker``, ``Bone Marker``: where the asset says a marker
should be, not where a camera saw it) and ``Unlabeled ...`` markers. Empty cells are gaps.
The unit is the metadata's ``Length Units``; Motive's world is Y up.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .._errors import IkfitError
from .._markers import MarkerData
from .._units import normalize_unit
from ._labels import classify_non_markers, labelled_points, strip_prefixes
from ._tabular import check_rate, gaps_to_nan, is_number, parse_row, read_lines, split_cells

_WHAT = "an OptiTrack Motive CSV export (Format Version metadata row, Type/Name/ID rows, data)"
_ROW_LABELS = ("Type", "Name", "ID", "Parent")


def read_motive_csv(
    path: str | Path,
    *,
    strip_prefix: bool = True,
    keep_non_markers: bool = False,
    up: str | None = "y",
) -> MarkerData:
    """Read the labelled marker positions of a Motive CSV export (see the module docstring)."""
    lines = read_lines(path, what=_WHAT)
    first = split_cells(lines[0], ",")
    if first[0] != "Format Version":
        raise IkfitError(f"first cell is {first[0][:30]!r}; expected {_WHAT}", path=path, line=1)
    meta_kv = {first[k]: first[k + 1] for k in range(0, len(first) - 1, 2) if first[k]}
    rate_key = next((k for k in ("Export Frame Rate", "Capture Frame Rate") if k in meta_kv), None)
    if rate_key is None:
        raise IkfitError("metadata row has no 'Export Frame Rate'", path=path, line=1)
    rate = check_rate(meta_kv[rate_key], path, line=1, what=rate_key)
    if "Length Units" not in meta_kv:
        raise IkfitError("metadata row has no 'Length Units'", path=path, line=1)
    unit = normalize_unit(meta_kv["Length Units"], path=path, field="Length Units")
    if meta_kv.get("Up Axis"):
        up = meta_kv["Up Axis"].strip().lower()

    header_i = next((i for i, ln in enumerate(lines) if split_cells(ln, ",")[0] == "Frame"), None)
    if header_i is None:
        raise IkfitError("no 'Frame,Time (Seconds),X,Y,Z,...' row", path=path)
    rows_by_label: dict[str, list[str]] = {}
    kind: list[str] | None = None
    for i in range(1, header_i):
        cells = split_cells(lines[i], ",")
        label = next((c for c in cells[:2] if c), "")
        if label in _ROW_LABELS:
            rows_by_label[label] = cells
        elif any(cells):
            kind = cells  # the Position/Rotation row
    for label in ("Type", "Name"):
        if label not in rows_by_label:
            raise IkfitError(f"no {label!r} row above line {header_i + 1}", path=path)
    if kind is None:
        raise IkfitError(f"no Position/Rotation row above line {header_i + 1}", path=path)
    comp = split_cells(lines[header_i], ",")
    types, names = rows_by_label["Type"], rows_by_label["Name"]

    def cell(row: list[str], j: int) -> str:
        return row[j] if j < len(row) else ""

    marker_cols: list[int] = []
    raw_names: list[str] = []
    skipped: dict[str, str] = {}
    for j in range(2, len(comp)):
        t, nm = cell(types, j), cell(names, j)
        if t != "Marker":
            if t and nm:
                skipped.setdefault(nm, t.lower())
            continue
        if cell(kind, j) == "Position" and comp[j] == "X":
            if [cell(kind, j + k) for k in range(3)] != ["Position"] * 3 or comp[j : j + 3] != [
                "X",
                "Y",
                "Z",
            ]:
                raise IkfitError(
                    f"marker {nm!r}: expected Position X,Y,Z in columns {j + 1}-{j + 3}",
                    path=path,
                    line=header_i + 1,
                )
            marker_cols.append(j)
            raw_names.append(nm)
    if not marker_cols:
        raise IkfitError("no Marker Position columns", path=path, line=header_i + 1)

    columns = [j + k for j in marker_cols for k in range(3)]
    column_names = [f"{n} {a}" for n in raw_names for a in "XYZ"]
    need = max(columns) + 1
    data: list[np.ndarray] = []
    frames: list[int] = []
    for i in range(header_i + 1, len(lines)):
        cells = split_cells(lines[i], ",")
        if not any(cells):
            continue
        if not is_number(cells[0]):
            raise IkfitError(
                f"column 1 (Frame): {cells[0]!r} is not a frame number", path=path, line=i + 1
            )
        if len(cells) < need:
            raise IkfitError(
                f"truncated row: {len(cells)} cells, expected {need}", path=path, line=i + 1
            )
        frames.append(int(float(cells[0])))
        data.append(parse_row(cells, columns, path=path, line=i + 1, column_names=column_names))
    if not data:
        raise IkfitError("no data rows", path=path, line=header_i + 2)
    total = meta_kv.get("Total Exported Frames", "")
    if total.isdigit() and len(data) < int(total):
        raise IkfitError(
            f"Total Exported Frames is {total} but the file holds {len(data)} rows (truncated?)",
            path=path,
            line=1,
        )

    pos = gaps_to_nan(np.stack(data).reshape(len(data), len(raw_names), 3), zeros_are_gaps=False)
    labels = strip_prefixes(raw_names, source=str(path)) if strip_prefix else raw_names
    return labelled_points(
        labels, pos, classify_non_markers(labels), keep_non_markers=keep_non_markers,
        source=str(path), skipped=skipped, rate=rate, unit=unit, up=up, first_frame=frames[0],
        meta={"format": "motive-csv", "labels_in_file": tuple(raw_names),
              "take": meta_kv.get("Take Name", ""),
              "format_version": meta_kv.get("Format Version", "")},
    )  # fmt: skip
