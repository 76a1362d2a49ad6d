"""Choose a marker-file reader from the file's content (its first bytes and lines).

=============  =========================================================  =====================
format         how it is recognised                                        reader
=============  =========================================================  =====================
``c3d``        binary; header byte 2 (the parameter signature) is 0x50     ``read_c3d``
``trc``        first line starts with ``PathFileType``                     ``_trc.read_trc``
``vicon-csv``  a ``Trajectories``/``TRAJECTORIES`` line in the first 50,   ``read_vicon_csv``
               or a first line ``Devices`` / ``Model Outputs``
``qtm-tsv``    first line starts with ``NO_OF_FRAMES``                     ``read_qtm_tsv``
``motive-csv`` first cell is ``Format Version``                            ``read_motive_csv``
``csv``        other text whose first line has 4+ ``,``/``;``/tab cells    ``_csv.read_csv``
=============  =========================================================  =====================

The extension is not consulted: a ``.csv`` that holds a Vicon export reads as one.
"""

from __future__ import annotations

import re
from pathlib import Path

from .._errors import IkfitError
from .._markers import MarkerData

FORMATS = ("c3d", "trc", "vicon-csv", "qtm-tsv", "motive-csv", "csv")
_VICON_FIRST = ("devices", "trajectories", "model outputs")


def detect_format(path: str | Path) -> str:
    """One of ``FORMATS`` for the file at ``path``; IkfitError when it is none of them."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            head = f.read(65536)
    except OSError as e:
        raise IkfitError(f"cannot read file ({e.strerror})", path=path) from None
    tried = ", ".join(FORMATS)
    if not head.strip():
        raise IkfitError(f"file is empty; expected a marker file ({tried})", path=path)
    if len(head) >= 512 and head[1] == 0x50:
        return "c3d"
    if b"\x00" in head:
        raise IkfitError(f"binary content that is not C3D; formats tried: {tried}", path=path)
    try:
        text = head.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        if e.start < len(head) - 4:  # not just a character cut at the 64 KiB boundary
            text = head.decode("cp1252", errors="replace")
        else:
            text = head[: e.start].decode("utf-8-sig")
    lines = text.splitlines()[:50]
    first = lines[0].strip() if lines else ""
    if first.startswith("PathFileType"):
        return "trc"
    if first.startswith("NO_OF_FRAMES"):
        return "qtm-tsv"
    first_cell = re.split(r"[,\t]", first, maxsplit=1)[0].strip()
    if first_cell == "Format Version":
        return "motive-csv"
    if first_cell.lower() in _VICON_FIRST or any(
        re.split(r"[,\t]", ln, maxsplit=1)[0].strip() in ("Trajectories", "TRAJECTORIES")
        for ln in lines
    ):
        return "vicon-csv"
    if len(re.split(r"[,;\t]", first)) >= 4 and _printable(text):
        return "csv"
    raise IkfitError(
        f"not a marker file: first line {first[:40]!r}; formats tried: {tried}", path=path
    )


def _printable(text: str) -> bool:
    bad = sum(1 for ch in text if not (ch.isprintable() or ch in "\r\n\t"))
    return bad <= len(text) // 100


def read_markers(path: str | Path, **options) -> MarkerData:
    """Read any supported marker file; ``options`` go to the chosen reader.

    The chosen format is also recorded as ``meta["format"]``.
    """
    fmt = detect_format(path)
    if fmt == "c3d":
        from ._c3d import read_c3d as reader
    elif fmt == "trc":
        from ._trc import read_trc as reader
    elif fmt == "vicon-csv":
        from ._vicon_csv import read_vicon_csv as reader
    elif fmt == "qtm-tsv":
        from ._qualisys import read_qtm_tsv as reader
    elif fmt == "motive-csv":
        from ._optitrack import read_motive_csv as reader
    else:
        from ._csv import read_csv as reader
    data = reader(path, **options)
    if data.meta.get("format") != fmt:
        data = data.replace(meta={**data.meta, "format": fmt})
    return data
