"""Which built-in preset a marker file was captured with, and which of its axes is up.

Presets (``match_presets``, ``choose_preset``): a file's marker names are compared with each
preset's ``[markers]`` names, case-insensitively and without a subject prefix (``Sub01:LASI`` is
``LASI``; readers strip these already). For each preset:

- ``coverage`` = matched / the preset's markers (how much of the preset the file holds);
- ``score`` = 2 matched / (the preset's markers + the file's markers), the Dice coefficient: it is
  1 only when file and preset hold the same names, so a full-body file prefers the full-body
  preset over the lower-body one that it also covers, and a lower-body file the other way round.

Matches are sorted by score, then coverage, then fewer unmatched file markers, then name.
``choose_preset`` takes the best one whose coverage is at least ``MIN_COVERAGE`` (60 %: enough of
the set for a fit; missing markers are tolerated, the fit weighs them zero) and raises
:class:`IkfitError` when none is. The ``paper`` preset is never chosen automatically: its names
(``LTHI``, ``LKNE``, ...) are Plug-in Gait's but its markers sit on the joint centres.

Up axis (``guess_up``, ``detect_up``): the axis along which the head, shoulder, trunk and pelvis
markers (``HEAD``, ``FHD``, ``C7``, ``SHO``, ``ASI``, ``Acromium``, ``Sternum``, ``SACR``, ...) sit
above the foot markers (``HEE``, ``TOE``, ``ANK``, ``Heel``, ``Toe``, ``.TO``): per frame the
mean of the upper group minus the mean of the lower group, the median over frames; the axis of
its largest component is up and that component's sign says whether the lab's up is that axis or
its negative. Without both groups, the fallback is the axis of largest median per-frame extent
(a standing or walking person is taller than wide or deep), whose sign cannot be told and is
assumed positive. ``UpGuess.method`` says which rule decided. A lab whose vertical is a
*negative* axis (the head at lower coordinates than the feet) is reported by ``guess_up`` with
``sign = -1``; ``detect_up`` refuses it with an error, as ikfit's ``up`` (``to_y_up``, the
config's ``[input] up``) takes a positive axis only and such a file needs its axes flipped first.
"""

from __future__ import annotations

import dataclasses
import functools
import re
import tomllib
import warnings
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from ._config import configs_dir, preset_names
from ._errors import IkfitError
from ._markers import MarkerData

MIN_COVERAGE = 0.6
NOT_AUTO = ("paper",)  # presets whose names collide with real marker sets but not their meaning

__all__ = [
    "MIN_COVERAGE", "PresetMatch", "UpGuess", "choose_preset", "detect_up", "guess_up",
    "match_presets", "preset_marker_names",
]  # fmt: skip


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


def _key(name: str) -> str:
    """The comparison key of a marker name: no subject prefix, no surrounding space, casefolded."""
    return name.rsplit(":", 1)[-1].strip().casefold()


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
    file_keys = {_key(n) for n in names}
    out = []
    for preset in auto_presets() if presets is None else presets:
        wanted = preset_marker_names(preset)
        keys = {_key(n) for n in wanted}
        out.append(
            PresetMatch(
                preset=preset,
                matched=tuple(n for n in names if _key(n) in keys),
                missing=tuple(n for n in wanted if _key(n) not in file_keys),
                unmatched=tuple(n for n in names if _key(n) not in keys),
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


# -- up axis ----------------------------------------------------------------------------------

_UPPER = re.compile(r"head|fhd|bhd|hea|c7|sho|acrom|asi|stern|strn|clav|t10|sacr|vsac|psi")
_LOWER = re.compile(r"hee|heel|toe|\.to$|(^|[^h])ank")  # "[^h]": shANK markers are not ankles


@dataclasses.dataclass(frozen=True)
class UpGuess:
    """What the markers say is up: ``axis`` ("x", "y" or "z") and ``sign`` (+1, or -1 for a lab
    whose up is the negative axis); ``method`` is "markers" or "extent"; ``detail`` says why."""

    axis: str
    sign: int
    method: str
    detail: str

    @property
    def label(self) -> str:
        return ("+" if self.sign > 0 else "-") + self.axis


def _quiet():
    """Silence numpy's "mean of empty slice" for all-gap frames (NaN is the answer there)."""
    return warnings.catch_warnings(action="ignore", category=RuntimeWarning)


def _groups(names: Sequence[str]) -> tuple[list[int], list[int]]:
    upper, lower = [], []
    for k, name in enumerate(names):
        key = _key(name)
        if _LOWER.search(key):
            lower.append(k)
        elif _UPPER.search(key):
            upper.append(k)
    return upper, lower


def guess_up(data: MarkerData) -> UpGuess:
    """The up axis from the markers alone (the file's own ``up`` is not consulted)."""
    pos = data.positions
    upper, lower = _groups(data.names)
    if upper and lower:
        with np.errstate(invalid="ignore"), _quiet():
            d = np.nanmean(pos[:, upper], axis=1) - np.nanmean(pos[:, lower], axis=1)
            ok = np.isfinite(d).all(axis=1)
            if ok.any():
                med = np.median(d[ok], axis=0)
                k = int(np.argmax(np.abs(med)))
                share = abs(med[k]) / max(float(np.linalg.norm(med)), 1e-300)
                return UpGuess(
                    axis="xyz"[k], sign=1 if med[k] > 0 else -1, method="markers",
                    detail=(f"{len(upper)} head/trunk/pelvis markers sit {abs(med[k]):.4g} "
                            f"{data.unit} {'above' if med[k] > 0 else 'below'} {len(lower)} foot "
                            f"markers along {'xyz'[k]} ({100 * share:.0f} % of the offset), "
                            f"median of {int(ok.sum())} frames"),
                )  # fmt: skip
    with np.errstate(invalid="ignore"), _quiet():
        extent = np.nanmax(pos, axis=1) - np.nanmin(pos, axis=1)  # (frames, 3)
        ok = np.isfinite(extent).all(axis=1)
        if not ok.any() or data.n_markers < 2:
            raise IkfitError("cannot tell the up axis: no frame has two markers; set [input] up",
                             path=data.source or None)  # fmt: skip
        med = np.median(extent[ok], axis=0)
    k = int(np.argmax(med))
    second = np.sort(med)[-2]
    return UpGuess(
        axis="xyz"[k], sign=1, method="extent",
        detail=(f"no head/foot markers recognised; {'xyz'[k]} has the largest median per-frame "
                f"extent ({med[k]:.4g} {data.unit}, next {second:.4g}); sign assumed positive"),
    )  # fmt: skip


def detect_up(data: MarkerData, *, trust_file: bool = True) -> str:
    """``"x"``, ``"y"`` or ``"z"``: the file's own ``up`` when it states one (and ``trust_file``),
    else ``guess_up``'s axis. IkfitError when the markers say the lab's up is a negative axis."""
    if trust_file and data.up is not None:
        return data.up
    guess = guess_up(data)
    if guess.sign < 0:
        raise IkfitError(
            f"the markers say up is {guess.label} ({guess.detail}): the lab's vertical points "
            f"down its {guess.axis} axis, which ikfit's up (x, y or z) cannot express; flip that "
            "axis of the data (and another, to keep the axes right-handed) first",
            path=data.source or None,
        )
    return guess.axis
