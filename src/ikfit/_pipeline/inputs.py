"""The capture before the fit: the config resolved or chosen from the marker names, the file
read, and ``prepare``: the config's markers selected, cleaned (jumps, label swaps), filtered,
in the skeleton's unit and Y up (``Prepared``)."""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np

from .._clusters import propose
from .._config import Config, load_config, preset_config
from .._detect_preset import choose_preset
from .._errors import IkfitError, IkfitWarning
from .._filter import filter_markers
from .._gaps_swaps import detect_jumps, detect_swaps
from .._kinematics import MarkerModel
from .._markers import MarkerData, turned_y_up
from .._units import unit_scale
from .._up_axis import UpGuess, resolve_up
from ..io._detect import detect_format, read_markers
from ..io._labels import label_keys


@dataclasses.dataclass(frozen=True, eq=False)
class Prepared:
    """The capture restricted to the config's markers, in the skeleton's unit and axes."""

    model: MarkerModel
    positions: np.ndarray  # (frames, markers, 3) float32, skeleton units, Y up, NaN gaps
    weights: np.ndarray  # (markers,)
    missing: tuple[str, ...]  # config markers the file lacks (left out of the fit)
    unused: tuple[str, ...]  # file markers the config does not use
    rate: float
    up: str
    jumps: np.ndarray | None = None  # (frames, markers) samples left out as jumps
    swaps: tuple = ()  # Swap(a, b, start, stop): label swaps left out while they last
    lowpass_hz: float | None = None
    slack_mm: np.ndarray | None = None  # (markers,) soft-tissue slack of each marker, mm
    up_guess: UpGuess | None = None  # the markers' guess, where they decided the up axis


def resolve_config(config: Config | str | Path | None) -> Config:
    """A Config from an object, a preset name or a TOML path (default: the ``paper`` preset)."""
    if config is None:
        return preset_config("paper")
    if isinstance(config, Config):
        return config
    p = Path(config)
    if p.suffix.lower() == ".toml" or p.exists():
        return load_config(p)
    return preset_config(str(config))


def choose_config(data: MarkerData) -> tuple[Config, object]:
    """No config given: the preset whose marker names match best (``choose_preset``; its
    ``PresetMatch`` is the second item), else, where the names place the markers well on a
    preset's skeleton (``ikfit._clusters``: a cluster set), that proposal (a ``Proposal``,
    markers only named, calibrated on the trial). IkfitError, one line, when neither does."""
    try:
        match = choose_preset(data)
    except IkfitError as e:
        proposal = propose(data.names)
        if not proposal.placed_well:
            raise IkfitError(f"{e}; by their names, {proposal.shortfall()}") from None
        return proposal.config(), proposal
    return preset_config(match.preset), match


def read_input(path, config: Config | None, *, rate: float | None = None) -> MarkerData:
    """Read a marker file of any supported format, using the config's [input] where the file
    says nothing (rate and unit for a plain CSV)."""
    path = Path(path)
    if not path.is_file():
        raise IkfitError("input file not found", path=path)
    if rate is not None and not (np.isfinite(rate) and rate > 0):
        raise IkfitError(f"rate {rate!r}: expected a positive number of frames per second")
    fmt = detect_format(path)
    options = {}
    if fmt == "csv":
        options = {
            "rate": rate if rate is not None else (config.input_rate if config else None),
            "unit": config.input_unit if config else None,
        }
    data = read_markers(path, **options)
    if rate is not None and fmt != "csv" and abs(rate - data.rate) > 1e-9:
        warnings.warn(
            f"{path}: --rate {rate} overrides the file's {data.rate} Hz", IkfitWarning, stacklevel=2
        )
        data = data.replace(rate=float(rate))
    return data


@dataclasses.dataclass(frozen=True, eq=False)
class Selection:
    """The config's markers copied out of a capture (``select_markers``): all that ``prepare``
    needs of its frames, so that a caller may let the capture go before the rest. ``prepare``
    works on its copy in place: a Selection is prepared once."""

    markers: MarkerData  # the config's markers present, in its order: float32, the file's unit
    present: tuple  # their config Markers
    missing: tuple[str, ...]  # config markers the file lacks
    unused: tuple[str, ...]  # file markers the config does not use
    up: str
    up_guess: UpGuess | None


def file_names(names, wanted, *, source: str = "") -> dict[str, str]:
    """Config marker name -> the file's name for it: the same name, else the one name equal to
    it without a subject prefix and in any case (``Sub01:lasi`` or, where all the file's names
    begin so, ``pat_lasi`` for ``LASI``: ``label_keys``, as the preset was chosen). A name that two of the file's labels take (two subjects'
    ``A:LASI`` and ``B:LASI``) is an error: one subject is fitted, and mixing two is no fit."""
    exact = set(names)
    by_key: dict[str, list[str]] = {}
    for n, key in zip(names, label_keys(names), strict=True):
        by_key.setdefault(key, []).append(n)
    out = {}
    for w, key in zip(wanted, label_keys(wanted), strict=True):
        found = [w] if w in exact else by_key.get(key, [])
        if len(found) > 1:
            raise IkfitError(
                f"marker {w} is in the file {len(found)} times ({', '.join(found)}: several "
                "subjects?); ikfit fits one subject: keep one subject's markers, or name them "
                "in a config", path=source or None)  # fmt: skip
        if found:
            out[w] = found[0]
    return out


def select_markers(data: MarkerData, config: Config, *, up: str | None = None) -> Selection:
    """The first half of ``prepare``: the up axis decided (``up``: argument, else config [input]
    up, else the file's, else the markers': ``ikfit._up_axis.resolve_up``) and the config's
    markers copied out in float32 (missing ones warned about and left out)."""
    if not data.valid.any():
        raise IkfitError(
            f"every marker is missing in every frame ({data.n_frames} frames x "
            f"{data.n_markers} markers, all gaps); nothing to fit",
            path=data.source or None,
        )
    up, up_guess = resolve_up(data, up or config.input_up)  # else the file's, else the markers'
    rename = file_names(data.names, [m.name for m in config.markers], source=data.source)
    if any(k != v for k, v in rename.items()):
        data = data.replace(
            names=tuple({v: k for k, v in rename.items()}.get(n, n) for n in data.names)
        )
    names = set(data.names)
    present = [m for m in config.markers if m.name in names]
    missing = tuple(m.name for m in config.markers if m.name not in names)
    if not present:
        raise IkfitError(
            f"none of the config's markers are in the file (file has {few(data.names)}; "
            f"config {config.name or 'given'} expects {few([m.name for m in config.markers])})",
            path=data.source or None,
        )
    # the preparation's own copy (``prepare`` works on it in place), in float32: the fit's
    # precision (0.1 um at 2 m), half a float64 copy on a long trial; what judges it works in
    # float64 a block at a time
    sel = data.select([m.name for m in present], dtype=np.float32)
    if not sel.valid.any():
        raise IkfitError(
            f"the config's markers in the file ({few([m.name for m in present])}) are missing "
            "in every frame (all gaps); nothing to fit",
            path=data.source or None,
        )
    if missing:
        warnings.warn(
            f"{data.source}: markers missing from the file, left out of the fit: "
            f"{', '.join(missing)}",
            IkfitWarning,
            stacklevel=3,
        )
    used = {m.name for m in present}
    unused = tuple(n for n in data.names if n not in used)
    return Selection(sel, tuple(present), missing, unused, up, up_guess)


def prepare(data: MarkerData | Selection, config: Config, *, up: str | None = None,
            clean: bool | None = None, lowpass_hz: float | None = None) -> Prepared:  # fmt: skip
    """Select the config's markers (``select_markers``, with ``up``; unless ``data`` is its
    Selection already, whose up axis is decided), convert to the skeleton's unit and to Y up.
    ``clean`` (default: config [input]
    clean, on) leaves out samples that jump (an acceleration gate) and markers while their
    labels are swapped; ``lowpass_hz`` (default: config [input] lowpass_hz, off) low-passes the
    trajectories (zero-lag Butterworth)."""
    chosen = data if isinstance(data, Selection) else select_markers(data, config, up=up)
    sel, present = chosen.markers, list(chosen.present)
    # From here on the preparation works in place on its own copy (select_markers made it, the
    # filter makes one): a long trial's positions are copied once, not once a step.
    jumps, swaps = None, ()
    if config.input_clean if clean is None else clean:
        jumps = detect_jumps(sel.positions, sel.rate, unit=sel.unit)
        sel.positions[jumps] = np.nan  # before the swaps: two markers glitching at once, a
        # step of each nearer the other's path, are not a trade of labels
        swaps = tuple(detect_swaps(sel.names, sel.positions, sel.rate, unit=sel.unit))
        for sw in swaps:
            for name in (sw.a, sw.b):
                sel.positions[sw.start : sw.stop, sel.index(name)] = np.nan
    cutoff = config.input_lowpass_hz if lowpass_hz is None else lowpass_hz
    if cutoff:
        sel = filter_markers(sel, cutoff)
    pos = sel.positions.astype(np.float32, copy=False)  # the low-pass filter's is float64
    # to the skeleton's unit and Y up, as MarkerData.to_unit, .to_y_up
    pos *= unit_scale(sel.unit, config.skeleton.unit)
    turned_y_up(pos, chosen.up)
    return Prepared(
        model=MarkerModel.build(config.skeleton, present),
        positions=pos,
        weights=np.array([m.weight for m in present]),
        slack_mm=np.array([m.slack_mm for m in present]),
        missing=chosen.missing,
        unused=chosen.unused,
        rate=sel.rate,
        up=chosen.up,
        jumps=jumps,
        swaps=swaps,
        lowpass_hz=cutoff or None,
        up_guess=chosen.up_guess,
    )


def few(names, n: int = 10) -> str:
    names = [str(x) for x in names]
    return ", ".join(names[:n]) + (", ..." if len(names) > n else "")
