"""Which built-in preset a marker file was captured with.

Presets (``match_presets``, ``choose_preset``): a file's marker names are compared with each
preset's ``[markers]`` names, case-insensitively and without a subject prefix (``Sub01:LASI`` is
``LASI``; readers strip these already; so is a prefix set off otherwise that all the file's names
share, ``pat_LASI``: ``label_keys``). For each preset:

- ``coverage`` = matched / the preset's markers (how much of the preset the file holds);
- ``score`` = 2 matched / (the preset's markers + the file's markers), the Dice coefficient: it is
  1 only when file and preset hold the same names, so a full-body file prefers the full-body
  preset over the lower-body one that it also covers, and a lower-body file the other way round.

Matches are sorted by score, then coverage, then fewer unmatched file markers, then name.
``choose_preset`` takes the best one whose coverage is at least ``MIN_COVERAGE`` (60 %: enough of
the set for a fit; missing markers are tolerated, the fit weighs them zero) and raises
:class:`IkfitError` when none is. The ``paper`` preset is never chosen automatically: its names
(``LTHI``, ``LKNE``, ...) are Plug-in Gait's but its markers sit on the joint centres.

Which axis of a file is up: ``ikfit._up_axis``.
"""

from __future__ import annotations

import dataclasses
import functools
import tomllib
from collections.abc import Iterable, Sequence
from pathlib import Path

from ._config import configs_dir, preset_names
from ._errors import IkfitError
from ._markers import MarkerData
from .io._labels import label_key, label_keys

MIN_COVERAGE = 0.6
NOT_AUTO = ("paper",)  # presets whose names collide with real marker sets but not their meaning

__all__ = ["MIN_COVERAGE", "PresetMatch", "choose_preset", "match_presets", "preset_marker_names"]


@dataclasses.dataclass(frozen=True)
class PresetMatch:
    """How well a file's marker names fit one preset (see the module docstring)."""

    preset: str
    matched: tuple[str, ...]  # the file's names that the preset has, in file order
    missing: tuple[str, ...]  # the preset's names the file lacks, in preset order
    unmatched: tuple[str, ...]  # the file's names the preset lacks, in file order
    n_preset: int

    @property
    def coverage(self) -> float:
        """Matched markers / the preset's markers, 0 to 1."""
        return len(self.matched) / self.n_preset if self.n_preset else 0.0

    @property
    def score(self) -> float:
        """The Dice coefficient 2 matched / (preset markers + file markers), 0 to 1."""
        total = self.n_preset + len(self.matched) + len(self.unmatched)
        return 2.0 * len(self.matched) / total if total else 0.0

    def describe(self) -> str:
        """One line, e.g. ``plug-in-gait-lower: 16 of 17 markers (94 %), 12 not in the preset``."""
        return (
            f"{self.preset}: {len(self.matched)} of {self.n_preset} markers "
            f"({100 * self.coverage:.0f} %), {len(self.unmatched)} not in the preset"
        )


@functools.cache
def _marker_names(path: Path, mtime_ns: int) -> tuple[str, ...]:
    with path.open("rb") as f:
        doc = tomllib.load(f)
    return tuple(doc.get("markers", {}))


def preset_marker_names(name: str) -> tuple[str, ...]:
    """The marker names of the built-in preset ``name`` (its TOML ``[markers]`` keys, in order)."""
    path = configs_dir() / f"{name}.toml"
    if not path.is_file():
        raise IkfitError(f"unknown preset {name!r}; known: {', '.join(preset_names())}")
    return _marker_names(path, path.stat().st_mtime_ns)


def auto_presets() -> list[str]:
    """The presets ``match_presets`` considers by default (every built-in one but ``paper``)."""
    return [n for n in preset_names() if n not in NOT_AUTO]


def match_presets(names: Iterable[str], presets: Sequence[str] | None = None) -> list[PresetMatch]:
    """Every preset (default ``auto_presets()``) against the marker ``names``, best first."""
    names = list(dict.fromkeys(names))  # a duplicate label counts once
    key = dict(zip(names, label_keys(names), strict=True))  # pat_LASI is LASI where all are pat_
    file_keys = set(key.values())
    out = []
    for preset in auto_presets() if presets is None else presets:
        wanted = preset_marker_names(preset)
        keys = {label_key(n) for n in wanted}
        out.append(
            PresetMatch(
                preset=preset,
                matched=tuple(n for n in names if key[n] in keys),
                missing=tuple(n for n in wanted if label_key(n) not in file_keys),
                unmatched=tuple(n for n in names if key[n] not in keys),
                n_preset=len(wanted),
            )
        )
    out.sort(key=lambda m: (-m.score, -m.coverage, len(m.unmatched), m.preset))
    return out


def choose_preset(data: MarkerData, presets: Sequence[str] | None = None) -> PresetMatch:
    """The best preset for ``data``'s markers with coverage >= ``MIN_COVERAGE``; IkfitError (one
    line naming the file's first markers and the presets tried) when there is none."""
    if presets is None:  # the paper's set too, but only when every one of its markers is there
        presets = auto_presets() + sorted(NOT_AUTO)
    matches = match_presets(data.names, presets)
    for m in matches:
        if m.coverage >= (1.0 if m.preset in NOT_AUTO else MIN_COVERAGE):
            return m
    shown = ", ".join(data.names[:10]) + (", …" if len(data.names) > 10 else "")
    best = f"; best {matches[0].describe()}" if matches else ""
    raise IkfitError(
        f"no preset matches the file's {len(data.names)} markers ({shown or 'none'}): a preset "
        f"needs {100 * MIN_COVERAGE:.0f} % of its markers present{best}; presets tried: "
        f"{', '.join(m.preset for m in matches) or 'none'}; write a config with your own "
        "[markers] instead",
        path=data.source or None,
    )
