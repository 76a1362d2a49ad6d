"""C3D reader (with ezc3d): markers only, gaps as NaN, events, rate, units, first frame.

What comes back:

- labels from ``POINT:LABELS`` (+ ``LABELS2``, ...), subject prefixes stripped (``A22:LASI`` ->
  ``LASI``) unless that would merge two subjects' markers;
- the frame rate from ``POINT:RATE`` (the header's rate when absent), the unit from
  ``POINT:UNITS`` (``mm`` when absent), the first frame from ``TRIAL:ACTUAL_START_FIELD`` (else
  the header's, 1-based);
- gaps as NaN, whichever way the file stores them: NaN, a negative residual, or ``(0, 0, 0)``;
- points that are not markers (``ikfit.io._labels`` lists the rules) skipped, named with the
  reason in ``meta["skipped"]``; points with no valid sample in ``meta["empty"]``; of labels
  that occur twice, the copy with the most valid samples is kept (IkfitWarning), the others are
  named in ``meta["duplicates"]``;
- events ``EVENT:CONTEXTS`` + ``EVENT:LABELS`` at ``EVENT:TIMES`` (``("Left Foot Strike", 1.08)``),
  on the file's clock (frame ``first_frame`` at ``(first_frame - 1) / rate`` s), sorted by time;
- ``up`` from ``POINT:Y_SCREEN`` (the axis drawn upwards: ``+Z`` -> ``"z"``), ``"z"`` when the
  file does not say.
"""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import numpy as np

from .._errors import IkfitError
from .._markers import MarkerData
from ._labels import (
    DECLARED_GROUPS,
    classify_non_markers,
    labelled_points,
    reason_for_group,
    strip_prefixes,
)


def _ezc3d():
    try:
        import ezc3d
    except ImportError:
        raise IkfitError(
            'reading C3D files needs ezc3d: pip install "ikfit[c3d]" (or pip install ezc3d)'
        ) from None
    return ezc3d


# ezc3d (C++) crashes the interpreter (SIGSEGV) or allocates without bound on some corrupt files
# (a flipped byte in the parameter section is enough). Before reading in this process, the file
# is opened once by ezc3d in a child interpreter: a child killed by a signal, or one that takes
# longer than this (ezc3d loops forever on some), means a damaged file, reported as an IkfitError
# instead of a crash or a hang. Reading takes well under a second per 10 MB.
PROBE_TIMEOUT_S = 10.0
PROBE_SECONDS_PER_MB = 1.0
_PROBE = "import sys, ezc3d\ntry:\n    ezc3d.c3d(sys.argv[1])\nexcept Exception:\n    pass\n"


def _probe_in_child(path: Path) -> None:
    if not sys.executable:  # embedded interpreter: no child to run, read directly
        return
    limit = PROBE_TIMEOUT_S + PROBE_SECONDS_PER_MB * path.stat().st_size / 1e6
    try:
        child = subprocess.run(
            [sys.executable, "-c", _PROBE, str(path)],
            capture_output=True,
            timeout=limit,
        )
    except subprocess.TimeoutExpired:
        raise IkfitError(
            f"not a readable C3D file: the C3D library did not finish reading it in "
            f"{limit:.0f} s (a corrupt count or size field?)",
            path=path,
        ) from None
    except OSError:
        return  # cannot start a child: read directly
    if child.returncode < 0:
        try:
            name = signal.Signals(-child.returncode).name
        except ValueError:
            name = f"signal {-child.returncode}"
        raise IkfitError(
            f"not a readable C3D file: the C3D library (ezc3d) crashed on it ({name}); "
            "the file is damaged",
            path=path,
        )


def _param(params, group: str, name: str, default=None):
    try:
        return params[group][name]["value"]
    except KeyError:
        return default


def _strings(params, group: str, name: str) -> list[str]:
    """A string-list parameter with its continuations (``LABELS``, ``LABELS2``, ...)."""
    out: list[str] = []
    value = _param(params, group, name)
    k = 2
    while value is not None:
        out += [str(v).strip() for v in value]
        value = _param(params, group, f"{name}{k}")
        k += 1
    return out


def read_c3d(
    path: str | Path, *, strip_prefix: bool = True, keep_non_markers: bool = False
) -> MarkerData:
    """Read the markers of a C3D file; see the module docstring for what is kept and how.

    ``keep_non_markers=True`` keeps the positions a model computed (joint centres, segment axes,
    virtual markers, unlabelled trajectories) beside the markers; angles, forces, moments,
    powers, scalars and reactions are never positions and are always skipped.
    """
    ezc3d = _ezc3d()
    path = Path(path)
    if not path.is_file():
        raise IkfitError("no such file; expected a C3D file", path=path)
    with path.open("rb") as f:
        head = f.read(512)
    if len(head) < 512 or head[1] != 0x50:
        raise IkfitError(
            "not a C3D file (expected a 512-byte header whose second byte is 0x50)", path=path
        )
    _probe_in_child(path)
    try:
        c3d = ezc3d.c3d(str(path))
    except Exception as e:  # ezc3d raises RuntimeError/IndexError/... on corrupt files
        raise IkfitError(f"not a readable C3D file: {e}", path=path) from None

    params = c3d["parameters"]
    header = c3d["header"]["points"]
    raw_labels = _strings(params, "POINT", "LABELS")
    descriptions = _strings(params, "POINT", "DESCRIPTIONS")
    xyz = np.asarray(c3d["data"]["points"], dtype=float)[:3]  # (3, points, frames)
    residuals = np.asarray(c3d["data"]["meta_points"]["residuals"], dtype=float)
    n_points = xyz.shape[1]
    if len(raw_labels) < n_points:
        raise IkfitError(
            f"POINT:LABELS names {len(raw_labels)} points, the data holds {n_points}", path=path
        )
    raw_labels = raw_labels[:n_points]
    n_declared = _header_frames(path)  # ezc3d rewrites its header to the frames it could read
    if n_declared is not None and xyz.shape[2] < n_declared:
        raise IkfitError(
            f"C3D data cut short: the header declares {n_declared} frames, the file holds "
            f"{xyz.shape[2]} (a truncated copy?)",
            path=path,
        )

    rate = _rate(params, header, path)
    unit = _param(params, "POINT", "UNITS", ["mm"])
    unit = str(unit[0]).strip() if len(unit) and str(unit[0]).strip() else "mm"
    first_frame = _first_frame(params, header)
    up = _up(params)

    labels = strip_prefixes(raw_labels, source=str(path)) if strip_prefix else list(raw_labels)
    declared: dict[str, str] = {}
    groups = list(DECLARED_GROUPS)
    type_groups = _strings(params, "POINT", "TYPE_GROUPS")
    groups += [g for g in type_groups[0::2] if g and g not in groups]
    for group in groups:
        for lab in _strings(params, "POINT", group):
            short = lab.rsplit(":", 1)[-1] if strip_prefix else lab
            declared.setdefault(short, reason_for_group(group))
            declared.setdefault(lab, reason_for_group(group))
    non_markers = classify_non_markers(labels, declared=declared, descriptions=descriptions)

    pos = np.moveaxis(xyz, 0, -1).transpose(1, 0, 2)  # (frames, points, 3)
    pos = np.array(pos)
    gap = np.isnan(pos).any(axis=2) | (pos == 0.0).all(axis=2)
    if residuals.size:
        gap |= residuals[0].T < 0
    pos[gap] = np.nan
    manufacturer = " ".join(
        str(v[0]).strip()
        for g in ("MANUFACTURER",)
        for k in ("COMPANY", "Company", "SOFTWARE", "Software")
        if (v := _param(params, g, k)) is not None and len(v)
    )
    return labelled_points(
        labels, pos, non_markers, keep_non_markers=keep_non_markers, source=str(path),
        rate=rate, unit=unit, up=up, first_frame=first_frame, events=_events(params),
        meta={"format": "c3d", "labels_in_file": tuple(raw_labels), "manufacturer": manufacturer},
    )  # fmt: skip


def _header_frames(path: Path) -> int | None:
    """Frames the file's own 512-byte header declares (words 4 and 5: first and last frame, in
    the byte order of the processor type the parameter section names); None where it cannot
    say (a count at the 16-bit limit, an unreadable parameter block)."""
    with path.open("rb") as f:
        head = f.read(512)
        f.seek(max(head[0] - 1, 0) * 512 + 3)
        proc = f.read(1)
    order = ">" if proc == b"\x56" else "<"  # 86 (0x56): MIPS, big-endian; 84/85 little
    first, last = np.frombuffer(head[6:10], dtype=f"{order}u2")
    if last >= 0xFFFF or last < first:
        return None
    return int(last) - int(first) + 1


def _rate(params, header, path) -> float:
    value = _param(params, "POINT", "RATE")
    rate = float(value[0]) if value is not None and len(value) else float(header["frame_rate"])
    if not np.isfinite(rate) or rate <= 0:
        raise IkfitError(f"POINT:RATE is {rate}; expected a positive frame rate", path=path)
    return rate


def _first_frame(params, header) -> int:
    start = _param(params, "TRIAL", "ACTUAL_START_FIELD")
    if start is not None and len(start):
        words = [int(w) & 0xFFFF for w in np.ravel(start)]
        frame = words[0] + (words[1] << 16 if len(words) > 1 else 0)
        if frame > 0:
            return frame
    return int(header["first_frame"]) + 1  # ezc3d reports the header's 1-based frame minus one


def _up(params) -> str:
    screen = _param(params, "POINT", "Y_SCREEN")
    if screen is not None and len(screen):
        s = str(screen[0]).strip().upper()
        if s in ("+X", "+Y", "+Z"):
            return s[1].lower()
    return "z"


def _events(params) -> tuple[tuple[str, float], ...]:
    used = _param(params, "EVENT", "USED")
    times = _param(params, "EVENT", "TIMES")
    if used is None or times is None or int(np.ravel(used)[0]) <= 0:
        return ()
    n = int(np.ravel(used)[0])
    times = np.asarray(times, dtype=float).reshape(2, -1) if np.size(times) else np.zeros((2, 0))
    contexts = _strings(params, "EVENT", "CONTEXTS")
    names = _strings(params, "EVENT", "LABELS")
    events = []
    for k in range(min(n, times.shape[1])):
        parts = [p[k] for p in (contexts, names) if k < len(p) and p[k]]
        label = " ".join(parts) or "Event"
        # stored as float32: round to the microsecond so 1.08 reads back as 1.08
        events.append((label, round(float(60.0 * times[0, k] + times[1, k]), 6)))
    events.sort(key=lambda e: e[1])
    return tuple(events)
