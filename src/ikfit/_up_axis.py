"""Which axis of a capture is up, and the markers in the BVH world (Y up, the skeleton's unit).

The BVH world is Y up (``ikfit._units.up_rotation`` turns lab axes into it). A marker file's up
axis is, in this order: what the user says (``--up``, the config's ``[input] up``), what the file
states (C3D, Vicon and QTM exports: ``MarkerData.up``), else what the markers say (``guess_up``).
TRC and plain CSV state none: TRC's convention is Y up (OpenSim's), but lab exports are often Z up,
so a TRC's axis is detected like any other's and the run summary says when the markers overrule
the convention.

``guess_up``: the axis along which the head, shoulder, trunk and pelvis markers (``HEAD``, ``FHD``,
``C7``, ``SHO``, ``ASI``, ``Acromium``, ``Sternum``, ``SACR``, ...) sit above the foot markers
(``HEE``, ``TOE``, ``ANK``, ``Heel``, ``Toe``, ``.TO``): per frame the mean of the upper group minus
the mean of the lower group, the median over frames; the axis of its largest component is up and
that component's sign says whether the lab's up is that axis or its negative. Without both groups,
the fallback is the axis of largest median per-frame extent (a standing or walking person is taller
than wide or deep), whose sign cannot be told and is assumed positive. ``UpGuess.method`` says
which rule decided. A lab whose vertical is a *negative* axis (the head at lower coordinates than
the feet) is reported by ``guess_up`` with ``sign = -1``; ``resolve_up`` and ``detect_up`` refuse
it with an error, as ikfit's ``up`` (``to_y_up``, the config's ``[input] up``) takes a positive
axis only and such a file needs its axes flipped first.
"""

from __future__ import annotations

import dataclasses
import re
import warnings
from collections.abc import Sequence

import numpy as np

from ._errors import IkfitError
from ._markers import MarkerData
from .io._labels import label_keys

__all__ = ["UpGuess", "detect_up", "guess_up", "markers_in_bvh_world", "resolve_up"]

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
    for k, key in enumerate(label_keys(names)):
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


def resolve_up(data: MarkerData, up: str | None = None) -> tuple[str, UpGuess | None]:
    """The up axis to turn ``data`` Y up with, and the guess when the markers decided it: ``up``
    when given (the user's), else the file's ``data.up``, else ``guess_up``'s axis (IkfitError
    when the markers say the lab's up is a negative axis)."""
    if up is not None:
        key = str(up).strip().lower()
        if key not in ("x", "y", "z"):
            raise IkfitError(f"up axis {up!r}: expected x, y or z", path=data.source or None)
        return key, None
    if data.up is not None:
        return data.up, None
    guess = guess_up(data)
    if guess.sign < 0:
        raise IkfitError(
            f"the markers say up is {guess.label} ({guess.detail}): the lab's vertical points "
            f"down its {guess.axis} axis, which ikfit's up (x, y or z) cannot express; flip that "
            "axis of the data (and another, to keep the axes right-handed) first",
            path=data.source or None,
        )
    return guess.axis, guess


def detect_up(data: MarkerData, *, trust_file: bool = True) -> str:
    """``"x"``, ``"y"`` or ``"z"``: the file's own ``up`` when it states one (and ``trust_file``),
    else ``guess_up``'s axis (``resolve_up``)."""
    return resolve_up(data if trust_file else data.replace(up=None))[0]


def markers_in_bvh_world(data: MarkerData, unit: str, *, up: str | None = None) -> MarkerData:
    """``data`` where the BVH world holds it: in ``unit`` (the skeleton's) and turned Y up from
    the axis ``resolve_up(data, up)`` gives (the user's, else the file's, else the markers').
    What the viewer and the renderer draw over a figure; the fit's ``prepare`` turns its markers
    by the same rule."""
    axis, _ = resolve_up(data, up)
    return data.to_unit(unit).to_y_up(axis)
