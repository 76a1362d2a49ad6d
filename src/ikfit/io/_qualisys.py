"""Qualisys Track Manager (QTM) 3D TSV export.

Layout (tab separated; the ``Frame``/``Time`` columns and their header row are optional, as in
QTM's export options)::

    NO_OF_FRAMES	300
    NO_OF_CAMERAS	8
    NO_OF_MARKERS	3
    FREQUENCY	100
    NO_OF_ANALOG	0
    ANALOG_FREQUENCY	0
    DESCRIPTION	--
    TIME_STAMP	2019-05-02, 10:20:30.123	12345.678
    DATA_INCLUDED	3D
    EVENT	Left Foot Strike	121	1.200     <- optional, one a line
    MARKER_NAMES	LASI	RASI	SACR
    TRAJECTORY_TYPES	Measured	Measured	Gap-filled
    Frame	Time	LASI X	LASI Y	LASI Z	...
    1	0.00000	231.412	-1052.221	932.700	...

Coordinates are in mm; a ``0.000 0.000 0.000`` triple (or empty cells) is a gap. QTM lets a lab
choose its axes and the TSV does not record them: ``up`` is ``None`` unless given.
``NO_OF_FRAMES`` and ``NO_OF_MARKERS`` must agree with the data (a shorter file is truncated).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .._errors import IkfitError
from .._markers import MarkerData
from ._labels import classify_non_markers, labelled_points
from ._tabular import check_rate, gaps_to_nan, is_number, parse_row, read_lines, split_cells

_WHAT = "a QTM 3D TSV export (NO_OF_FRAMES, FREQUENCY, MARKER_NAMES ... then data)"
_KEY = re.compile(r"^[A-Z][A-Z0-9_]*$")


def read_qtm_tsv(
    path: str | Path, *, keep_non_markers: bool = False, up: str | None = None
) -> MarkerData:
    """Read the 3D trajectories of a QTM TSV export (see the module docstring)."""
    lines = read_lines(path, what=_WHAT)
    header: dict[str, list[str]] = {}
    key_line: dict[str, int] = {}
    events: list[tuple[str, float]] = []
    i = 0
    while i < len(lines):
        cells = lines[i].rstrip("\t").split("\t")
        key = cells[0].strip()
        if not _KEY.match(key):
            break
        if key == "EVENT":
            if len(cells) < 4 or not is_number(cells[3]):
                raise IkfitError(
                    "EVENT line: expected EVENT<tab>label<tab>frame<tab>time", path=path, line=i + 1
                )
            events.append((cells[1].strip(), float(cells[3])))
        else:
            header[key] = [c.strip() for c in cells[1:]]
            key_line[key] = i + 1
        i += 1
    for key in ("NO_OF_FRAMES", "FREQUENCY", "MARKER_NAMES"):
        if key not in header:
            raise IkfitError(f"no {key} line in the header; expected {_WHAT}", path=path)

    def one(key: str) -> str:
        if not header[key]:
            raise IkfitError(f"{key} has no value", path=path, line=key_line[key])
        return header[key][0]

    rate = check_rate(one("FREQUENCY"), path, line=key_line["FREQUENCY"], what="FREQUENCY")
    try:
        n_frames_header = int(one("NO_OF_FRAMES"))
    except ValueError:
        raise IkfitError(
            f"NO_OF_FRAMES {one('NO_OF_FRAMES')!r} is not an integer",
            path=path,
            line=key_line["NO_OF_FRAMES"],
        ) from None
    included = header.get("DATA_INCLUDED", ["3D"])
    if included and included[0].upper() != "3D":
        raise IkfitError(
            f"DATA_INCLUDED is {included[0]!r}; expected 3D (export 3D data, not 6DOF/skeleton)",
            path=path,
            line=key_line["DATA_INCLUDED"],
        )
    names = [n for n in header["MARKER_NAMES"] if n != ""]
    if not names:
        raise IkfitError("MARKER_NAMES lists no marker", path=path, line=key_line["MARKER_NAMES"])
    if "NO_OF_MARKERS" in header and one("NO_OF_MARKERS") != str(len(names)):
        raise IkfitError(
            f"NO_OF_MARKERS is {one('NO_OF_MARKERS')} but MARKER_NAMES lists {len(names)}",
            path=path,
            line=key_line["NO_OF_MARKERS"],
        )

    n = len(names)
    lead = None  # number of columns before the coordinates (0, or 2 for Frame and Time)
    if i < len(lines) and split_cells(lines[i], "\t")[0].lower() == "frame":
        col_header = split_cells(lines[i], "\t")
        try:
            lead = col_header.index(f"{names[0]} X")
        except ValueError:
            raise IkfitError(
                f"column header row has no '{names[0]} X' column", path=path, line=i + 1
            ) from None
        i += 1
    columns_base = None
    column_names = [f"{m} {a}" for m in names for a in "XYZ"]
    rows: list[np.ndarray] = []
    frames: list[int] = []
    for k in range(i, len(lines)):
        cells = split_cells(lines[k], "\t")
        if not any(cells):
            continue
        if lead is None:
            filled = len(cells)
            while filled and cells[filled - 1] == "":
                filled -= 1  # a trailing tab
            if filled == 3 * n:
                lead = 0
            elif filled == 3 * n + 2:
                lead = 2
            else:
                raise IkfitError(
                    f"{filled} cells; expected {3 * n} coordinates for {n} markers "
                    f"(or {3 * n + 2} with Frame and Time)",
                    path=path,
                    line=k + 1,
                )
        if columns_base is None:
            columns_base = list(range(lead, lead + 3 * n))
        if len(cells) < lead + 3 * n:
            raise IkfitError(
                f"truncated row: {len(cells)} cells, expected {lead + 3 * n}", path=path, line=k + 1
            )
        if lead:
            if not is_number(cells[0]):
                raise IkfitError(
                    f"column 1 (Frame): {cells[0]!r} is not a frame number", path=path, line=k + 1
                )
            frames.append(int(float(cells[0])))
        rows.append(
            parse_row(cells, columns_base, path=path, line=k + 1, column_names=column_names)
        )
    if len(rows) != n_frames_header:
        raise IkfitError(
            f"NO_OF_FRAMES is {n_frames_header} but the file holds {len(rows)} data rows"
            + (" (truncated?)" if len(rows) < n_frames_header else ""),
            path=path,
            line=key_line["NO_OF_FRAMES"],
        )
    if not rows:
        raise IkfitError("no data rows", path=path)

    pos = gaps_to_nan(np.stack(rows).reshape(len(rows), n, 3), zeros_are_gaps=True)
    return labelled_points(
        names, pos, classify_non_markers(names), keep_non_markers=keep_non_markers,
        source=str(path), rate=rate, unit="mm", up=up, first_frame=frames[0] if frames else 1,
        events=tuple(sorted(events, key=lambda e: e[1])),
        meta={"format": "qtm-tsv", "labels_in_file": tuple(names),
              "trajectory_types": tuple(header.get("TRAJECTORY_TYPES", ())),
              "cameras": header.get("NO_OF_CAMERAS", [""])[0],
              "time_stamp": " ".join(header.get("TIME_STAMP", []))},
    )  # fmt: skip
