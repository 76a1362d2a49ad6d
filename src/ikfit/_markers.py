"""Marker trajectories (what a capture file holds) and marker sets (where markers sit on a skeleton).

``MarkerData.positions`` is ``(frames, markers, 3)`` float64 in ``unit``, in the lab axes of the
file (``up`` says which axis is vertical, ``None`` when the file does not say); NaN marks a gap.
Readers turn a file's own gap conventions (empty cells, ``(0, 0, 0)``) into NaN.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from ._errors import IkfitError
from ._units import normalize_unit, unit_scale, up_rotation


@dataclasses.dataclass(frozen=True, eq=False)
class MarkerData:
    """Marker trajectories with the metadata that travels with them."""

    names: tuple[str, ...]
    # (frames, markers, 3), NaN = gap, in `unit`, lab axes: float64 as the readers give it;
    # float32 kept as given (a long trial's prepared markers, ``select(..., dtype=)``)
    positions: np.ndarray
    rate: float  # frames per second
    unit: str = "mm"
    up: str | None = None  # "x", "y" or "z"; None when the file does not say
    first_frame: int = 1
    source: str = ""  # the file it came from, for messages
    events: tuple[tuple[str, float], ...] = ()  # (label, time in s), e.g. ("Left Foot Strike", 1.2)
    meta: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        pos = float_array(self.positions)
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "unit", normalize_unit(self.unit, path=self.source or None))
        if pos.ndim != 3 or pos.shape[2] != 3 or pos.shape[1] != len(self.names):
            raise IkfitError(
                f"marker data must be (frames, {len(self.names)} markers, 3), got {pos.shape}",
                path=self.source or None,
            )
        if not np.isfinite(self.rate) or self.rate <= 0:
            raise IkfitError(
                f"frame rate must be positive, got {self.rate}", path=self.source or None
            )
        if np.isinf(pos).any():
            raise IkfitError("marker coordinates contain Inf", path=self.source or None)

    @property
    def n_frames(self) -> int:
        return self.positions.shape[0]

    @property
    def n_markers(self) -> int:
        return len(self.names)

    @property
    def times(self) -> np.ndarray:
        """Time of each frame in seconds, frame 0 at 0."""
        return np.arange(self.n_frames) / self.rate

    @property
    def start_time(self) -> float:
        """The first frame's time on the file's clock, seconds: a TRC's or CSV's first time
        cell where it has one (``meta["start_time"]``), else frame ``first_frame`` at
        ``(first_frame - 1) / rate`` (a C3D from frame 63 at 100 Hz starts at 0.62 s)."""
        t = self.meta.get("start_time")
        return float(t) if t is not None else (self.first_frame - 1) / self.rate

    @property
    def valid(self) -> np.ndarray:
        """(frames, markers) True where the marker was seen."""
        return np.isfinite(self.positions).all(axis=2)

    def header(self) -> MarkerData:
        """The same capture with no frames (names, rate, unit, up, source, events, meta):
        what describes a capture without holding its markers."""
        return self.replace(positions=np.empty((0, self.n_markers, 3)))

    def replace(self, **changes) -> MarkerData:
        return dataclasses.replace(self, **changes)

    def to_unit(self, unit: str) -> MarkerData:
        unit = normalize_unit(unit)
        return self.replace(positions=self.positions * unit_scale(self.unit, unit), unit=unit)

    def to_y_up(self, up: str | None = None) -> MarkerData:
        """Rotate into the BVH's Y-up axes (see ``ikfit._units`` for the exact rotation)."""
        up = up or self.up
        if up is None:
            raise IkfitError(
                "up axis unknown: set [input] up in the config", path=self.source or None
            )
        return self.replace(positions=turned_y_up(self.positions.copy(), up), up="y")

    def select(self, names: Sequence[str], *, dtype=None) -> MarkerData:
        """These markers (a copy), in ``dtype`` if given: copied a marker at a time, so that
        a float32 selection of a long float64 trial makes no float64 copy on the way."""
        idx = [self.index(n) for n in names]
        if dtype is None:
            return self.replace(names=tuple(names), positions=self.positions[:, idx])
        out = np.empty((self.n_frames, len(idx), 3), dtype=dtype)
        for j, k in enumerate(idx):
            out[:, j] = self.positions[:, k]
        return self.replace(names=tuple(names), positions=out)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise IkfitError(f"no marker {name!r}", path=self.source or None) from None


@dataclasses.dataclass(frozen=True)
class Marker:
    """Where one marker sits: on ``joint``, at ``offset`` in that joint's frame (skeleton units).

    ``weight`` scales the marker's residual in the fit. ``stiffness`` is how firmly calibration
    holds the offset at this nominal placement (1: the prior weighs like a tenth of the
    calibration frames; anatomical landmarks stiffer, tracking and cluster markers softer).
    ``slack_mm`` is how far the skin under the marker may slide around its offset during the
    trial at little cost (0: none; see ``ikfit._soft_tissue``). ``tracking``: a wand or cluster
    marker, not a bony landmark: calibration lets it turn freely about its segment's long axis
    (where it sits around the thigh is a placement, not anatomy). ``estimated``: the offset is
    unknown (a marker only named in the config): calibration finds it from the data."""

    name: str
    joint: str
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    weight: float = 1.0
    stiffness: float = 1.0
    slack_mm: float = 0.0
    tracking: bool = False
    estimated: bool = False


def float_array(x) -> np.ndarray:
    """``x`` as an array of float32 or float64, kept as it is (not copied: a long trial's
    float32 markers or motion); any other dtype as float64."""
    a = np.asarray(x)
    return a if a.dtype in (np.float32, np.float64) else a.astype(np.float64)


Y_UP_BLOCK = 8192  # frames turned at once (bounded temporaries on long trials)


def turned_y_up(positions: np.ndarray, up: str) -> np.ndarray:
    """``positions`` (frames, markers, 3) turned from ``up`` vertical into Y-up axes, in place,
    ``Y_UP_BLOCK`` frames at a time (the rotation only permutes the axes and flips signs, so
    blocks give what one product would); returns them. ``MarkerData.to_y_up`` on a copy;
    ``prepare`` on its own."""
    turn = up_rotation(up).T
    for start in range(0, len(positions), Y_UP_BLOCK):
        positions[start : start + Y_UP_BLOCK] = positions[start : start + Y_UP_BLOCK] @ turn
    return positions
