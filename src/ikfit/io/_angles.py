"""Joint-angle tables: the fitted channel values as a CSV and as an OpenSim-style ``.mot``.

Both hold one row per frame: the time in seconds, then every channel of the skeleton in BVH order
(degrees for rotations), named ``Joint:Channel`` in the CSV and ``Joint_Channel`` (spaces as
underscores) in the ``.mot``, whose header is OpenSim's Storage layout (``name``, ``version=1``,
``nRows``, ``nColumns``, ``inDegrees=yes``, ``endheader``). Positions are in the skeleton's unit
in the CSV and in metres in the ``.mot`` (OpenSim's unit): its columns are the coordinates of the
OpenSim model ``ikfit run --osim`` writes (``ikfit._opensim``), so the pair loads in OpenSim.
The readers return ``(labels, times, values)`` so tables round-trip.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .._atomic import atomic_write
from .._errors import IkfitError
from .._skeleton import Skeleton, is_rotation
from .._units import unit_scale


def _check(skeleton: Skeleton, channels: np.ndarray, rate: float, path) -> np.ndarray:
    q = np.asarray(channels, dtype=float)
    if q.ndim != 2 or q.shape[1] != skeleton.n_channels:
        raise IkfitError(
            f"angles must be (frames, {skeleton.n_channels}), got {q.shape}", path=path
        )
    if not np.isfinite(q).all():
        raise IkfitError("angles contain NaN or Inf; nothing written", path=path)
    if not rate > 0:
        raise IkfitError(f"rate must be positive, got {rate}", path=path)
    return q


def _row(t: float, values: np.ndarray, sep: str, precision: int) -> str:
    cells = [f"{t:.6f}"] + [f"{v:.{precision}f}" for v in values]
    return sep.join("0" + c[2:] if c.startswith("-0") and float(c) == 0 else c for c in cells)


def write_angles_csv(path, skeleton: Skeleton, channels, rate: float, *, precision: int = 4,
                     protect=(), start: float = 0.0) -> None:  # fmt: skip
    """``Time,Joint:Channel,...`` one row per frame, the first at ``start`` seconds (the
    capture's clock: ``MarkerData.start_time``)."""
    q = _check(skeleton, channels, rate, path)
    labels = [f"{j}:{c}" for j, c in skeleton.channel_labels()]
    with atomic_write(path, protect=protect) as f:
        f.write(",".join(["Time"] + [f'"{x}"' if "," in x else x for x in labels]) + "\n")
        for k, row in enumerate(q):
            f.write(_row(start + k / rate, row, ",", precision) + "\n")


def write_mot(path, skeleton: Skeleton, channels, rate: float, *, precision: int = 6,
              protect=(), start: float = 0.0) -> None:  # fmt: skip
    """OpenSim Storage (``.mot``): header, ``endheader``, then ``time`` and every channel
    (rotations in degrees, positions in metres); the first row at ``start`` seconds (the
    capture's clock, as OpenSim's IK of the same markers writes it)."""
    q = _check(skeleton, channels, rate, path).copy()
    pos = [k for k, (_, c) in enumerate(skeleton.channel_labels()) if not is_rotation(c)]
    q[:, pos] *= unit_scale(skeleton.unit, "m")
    labels = [f"{j}_{c}".replace(" ", "_") for j, c in skeleton.channel_labels()]
    with atomic_write(path, protect=protect) as f:
        f.write(f"{Path(path).stem}\nversion=1\nnRows={q.shape[0]}\nnColumns={q.shape[1] + 1}\n")
        f.write("inDegrees=yes\nendheader\n")
        f.write("\t".join(["time"] + labels) + "\n")
        for k, row in enumerate(q):
            f.write(_row(start + k / rate, row, "\t", precision) + "\n")


def read_angles(path) -> tuple[list[str], np.ndarray, np.ndarray]:
    """``(labels, times (frames,), values (frames, columns))`` from a file of either writer."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8-sig").splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise IkfitError(f"cannot read angle table: {e}", path=path) from None
    start = 0
    if "endheader" in lines:
        start = lines.index("endheader") + 1
    sep = "\t" if "\t" in lines[start] else ","
    labels = [c.strip('"') for c in lines[start].split(sep)][1:]
    try:
        rows = np.array(
            [[float(c) for c in ln.split(sep)] for ln in lines[start + 1 :] if ln.strip()]
        )
    except ValueError as e:
        raise IkfitError(f"non-numeric cell in angle table: {e}", path=path) from None
    if rows.size == 0:
        rows = np.zeros((0, len(labels) + 1))
    return labels, rows[:, 0], rows[:, 1:]


def read_c3d_angles(path) -> dict[str, np.ndarray]:
    """The joint angles a gait model stored in a C3D as points (Vicon's and pyCGM2's
    ``LKneeAngles``, ``RHipAngles_CGM_2.4`` ...): ``{label: (frames, 3) degrees}`` for every
    point label ending in ``Angles`` (before any ``_`` suffix), NaN in the frames the model left
    at 0, 0, 0 (it computed nothing there). Needs ezc3d; the labels as ``read_c3d`` reads them
    (``LABELS2`` ... after ``LABELS``)."""
    from ._c3d import _ezc3d, _strings

    c3d = _ezc3d().c3d(str(path))
    labels = _strings(c3d["parameters"], "POINT", "LABELS")
    points = c3d["data"]["points"]
    out = {}
    for k, label in enumerate(labels):
        if label.split("_", 1)[0].endswith("Angles"):
            values = np.asarray(points[:3, k, :], dtype=float).T
            values[(values == 0.0).all(axis=1)] = np.nan
            out[label] = values
    return out


# ikfit's plug-in-gait presets against Plug-in Gait's sagittal angles (the first column of
# ``LHipAngles`` ...: hip and knee flexion, ankle dorsiflexion positive): the knee's +Xrotation is
# flexion, the hip's and ankle's +Xrotation extension and plantarflexion
PIG_FLEXION = (("Hip", "HipAngles", -1.0), ("Knee", "KneeAngles", 1.0),
               ("Ankle", "AnkleAngles", -1.0))  # fmt: skip


def plug_in_gait_flexion(skeleton: Skeleton, channels, stored: dict[str, np.ndarray],
                         suffix: str = "") -> dict[str, tuple[np.ndarray, np.ndarray]]:  # fmt: skip
    """``{joint: (ikfit's flexion in Plug-in Gait's sign, the stored one)}`` for each side's hip,
    knee and ankle (``PIG_FLEXION``), the stored ``{L,R}{label}{suffix}`` of ``stored``
    (``read_c3d_angles``) cut to the fit's frames."""
    q = np.asarray(channels, dtype=float)
    out = {}
    for side, prefix in (("Left", "L"), ("Right", "R")):
        for joint, label, sign in PIG_FLEXION:
            ref = stored[f"{prefix}{label}{suffix}"][: len(q), 0]
            out[f"{side}{joint}"] = (sign * q[:, skeleton.channel_index(f"{side}{joint}", "Xrotation")], ref)
    return out


def plug_in_gait_rotation(skeleton: Skeleton, channels, stored: dict[str, np.ndarray],
                          suffix: str = "") -> dict[str, tuple[np.ndarray, np.ndarray]]:  # fmt: skip
    """``{joint: (ikfit's rotation about the long axis in Plug-in Gait's sign, the stored one)}``
    for each side's hip and knee: the third column of ``{L,R}{Hip,Knee}Angles{suffix}``
    (internal rotation positive) against ikfit's ``Yrotation``, turned on the left (the
    plug-in-gait presets' +Y turns the left leg outward and the right inward)."""
    q = np.asarray(channels, dtype=float)
    out = {}
    for side, prefix, sign in (("Left", "L", -1.0), ("Right", "R", 1.0)):
        for joint in ("Hip", "Knee"):
            ref = stored[f"{prefix}{joint}Angles{suffix}"][: len(q), 2]
            out[f"{side}{joint}"] = (sign * q[:, skeleton.channel_index(f"{side}{joint}", "Yrotation")], ref)
    return out
