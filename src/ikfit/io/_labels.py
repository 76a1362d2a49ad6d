"""Marker labels shared by the readers: subject/asset prefixes and points that are not markers.

Capture software stores more than markers as "points": joint angles, forces, joint centres,
segment axes, virtual markers. A marker here is a point a camera system tracked on the skin.
``classify_non_markers`` names, for each label that is not a marker, why (the rules, in order):

1. declared: the label is listed in a C3D ``POINT`` group parameter (``ANGLES``, ``FORCES``,
   ``MOMENTS``, ``POWERS``, ``SCALARS``, ``REACTIONS``, ``MODELED_MARKERS`` and whatever
   ``POINT:TYPE_GROUPS`` names);
2. segment axis: ``STEM+O``, ``STEM+A``, ``STEM+L`` and ``STEM+P`` are *all four* present
   (Plug-in Gait / pyCGM2 origin, anterior, lateral, proximal points: ``PELO PELA PELL PELP``);
3. name patterns: ``*Angle(s)``, ``*Force``, ``*GRF``, ``*Moment``, ``*Power`` (kinetic and angle
   outputs stored as points), joint centres ``[mid][L|R]XJC[_...]`` (``LHJC``, ``RKJC_CGM_2.4``),
   pyCGM2 midpoints ``mid*`` (``midASIS``), centre of mass ``CentreOfMass*``/``CenterOfMass*``,
   any other pyCGM2 output ``*_CGM_*``;
4. virtual (Motion Analysis Cortex): the label starts with ``V_`` or the point's description
   starts with ``V_`` (Cortex writes ``V_Mid_ASIS``, ``V_R.Hip_JC`` there). A leading ``V``
   alone is *not* enough: ``VSAC`` (description ``V.Sacral``) is a real sacral marker;
5. unlabelled: Vicon's ``*12`` trajectories, Motive's ``Unlabeled 1000``.

Angles, forces, moments, powers, scalars and reactions are not positions at all; the others are
positions a model computed (``POSITIONAL`` says which), which readers keep on request.
"""

from __future__ import annotations

import os
import re
import warnings
from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from .._errors import IkfitWarning
from .._markers import MarkerData

DECLARED_GROUPS = (
    "ANGLES",
    "FORCES",
    "MOMENTS",
    "POWERS",
    "SCALARS",
    "REACTIONS",
    "MODELED_MARKERS",
)

# reason -> whether the point is a position (a model-made one) rather than an angle or a load
POSITIONAL = {
    "angle": False,
    "force": False,
    "moment": False,
    "power": False,
    "scalar": False,
    "reaction": False,
    "modelled marker": True,
    "segment axis": True,
    "joint centre": True,
    "centre of mass": True,
    "model output": True,
    "virtual": True,
    "unlabelled": True,
}

_GROUP_REASON = {
    "ANGLES": "angle",
    "ANGLE": "angle",
    "FORCES": "force",
    "FORCE": "force",
    "MOMENTS": "moment",
    "MOMENT": "moment",
    "POWERS": "power",
    "POWER": "power",
    "SCALARS": "scalar",
    "SCALAR": "scalar",
    "REACTIONS": "reaction",
    "REACTION": "reaction",
    "MODELED_MARKERS": "modelled marker",
    "MODELED_MARKER": "modelled marker",
}

_PATTERNS = (
    (re.compile(r"Angles?$"), "angle"),
    (re.compile(r"(Force|GRF)$"), "force"),
    (re.compile(r"Moment$"), "moment"),
    (re.compile(r"Power$"), "power"),
    (re.compile(r"^(mid)?[LR]?[A-Z]{1,3}JC(_.*)?$"), "joint centre"),
    (re.compile(r"^mid[A-Z]"), "model output"),
    (re.compile(r"^(Centre|Center)OfMass"), "centre of mass"),
)
_CGM_SUFFIX = re.compile(r"_CGM_.*$")
_UNLABELLED = re.compile(r"^(\*\d+|Unlabell?ed\b.*)$", re.IGNORECASE)
_AXIS_SUFFIXES = ("O", "A", "L", "P")


def label_key(name: str) -> str:
    """The comparison key of a marker name: no subject prefix, no surrounding space, casefolded
    (``Sub01:LASI`` and ``lasi`` compare equal)."""
    return name.rsplit(":", 1)[-1].strip().casefold()


def bare_names(names: Sequence[str]) -> list[str]:
    """The names without a subject prefix (``Sub01:LASI``), nor one set off by another separator
    that every name shares (``pat_LASI``, ``Sub01-RKNE``, ``S1 LTOE``: ``shared_prefix``); case
    kept."""
    short = [n.rsplit(":", 1)[-1].strip() for n in names]
    cut = len(shared_prefix(short))
    return [s[cut:] for s in short]


def label_keys(names: Sequence[str]) -> list[str]:
    """The comparison keys of a capture's (or a config's) marker names, one a name: ``label_key``
    without the prefix they all share (``bare_names``): ``pat_LASI`` beside ``pat_RASI`` is
    ``lasi``."""
    return [b.casefold() for b in bare_names(names)]


_PREFIX_SEPS = "_.- "
_SIDE_WORDS = {"l", "r", "lt", "rt", "left", "right"}


def shared_prefix(names: Sequence[str]) -> str:
    """What every one of four names or more begins with, up to and with a separator (``_``,
    ``-``, ``.``, a space; the case of its letters aside), when that is a prefix and not a part of
    the names: it leaves no name empty and says no side (a one-sided set's ``L_ASI``, ``L_KNE``
    keeps its ``L_``; ``pat_R_`` is cut back to ``pat_``). "" where the names share none."""
    if len(set(names)) < 4:
        return ""
    common = os.path.commonprefix([n.casefold() for n in names])
    cut = len(common)
    while True:
        cut = max((i for i, c in enumerate(common[:cut]) if c in _PREFIX_SEPS), default=-1) + 1
        if cut == 0:
            return ""
        head = names[0][:cut].rstrip(_PREFIX_SEPS)
        words = re.split(r"[_.\- ]+", head.casefold())
        if head and side_and_stem(head)[0] is None and not _SIDE_WORDS & set(words):
            return names[0][:cut] if all(len(n) > cut for n in names) else ""
        cut -= 1  # the side is the names', not the prefix's: cut back to the separator before


def reason_for_group(group: str) -> str:
    """Reason for a C3D POINT group parameter name (``ANGLES`` -> ``"angle"``)."""
    return _GROUP_REASON.get(group.upper(), "model output")


def classify_non_markers(
    labels: Sequence[str],
    *,
    declared: Mapping[str, str] | None = None,
    descriptions: Sequence[str] | None = None,
) -> dict[int, str]:
    """Index -> reason for each label that is not a marker (see the module docstring).

    ``declared`` maps a label to a reason taken from the file's own parameters; ``descriptions``
    (one a label, C3D ``POINT:DESCRIPTIONS``) feeds the Motion Analysis virtual-marker rule.
    """
    declared = declared or {}
    present = set(labels)
    out: dict[int, str] = {}
    for i, name in enumerate(labels):
        desc = descriptions[i] if descriptions is not None and i < len(descriptions) else ""
        reason = _classify(name, present, declared, desc)
        if reason is not None:
            out[i] = reason
    return out


def _classify(name: str, present: set[str], declared: Mapping[str, str], desc: str) -> str | None:
    if name in declared:
        return declared[name]
    if len(name) >= 2 and name[-1] in _AXIS_SUFFIXES:
        stem = name[:-1]
        if all(stem + s in present for s in _AXIS_SUFFIXES):
            return "segment axis"
    base = _CGM_SUFFIX.sub("", name)
    for pattern, reason in _PATTERNS:
        if pattern.search(base) or pattern.search(name):
            return reason
    if "_CGM_" in name:
        return "model output"
    if name.startswith("V_") or desc.strip().startswith("V_"):
        return "virtual"
    if _UNLABELLED.match(name.strip()):
        return "unlabelled"
    return None


def strip_prefixes(labels: Iterable[str], *, source: str = "") -> list[str]:
    """``Subject:LASI`` -> ``LASI`` for every label, unless that makes two subjects' labels equal.

    With several prefixes (two subjects, or two Motive assets each with a ``Marker1``) whose
    stripped labels would collide, the labels are returned unchanged and an IkfitWarning says why.
    """
    labels = list(labels)
    split = [lab.rsplit(":", 1) if ":" in lab else ["", lab] for lab in labels]
    owner: dict[str, str] = {}
    for prefix, short in split:
        if owner.setdefault(short, prefix) != prefix:
            where = f"{source}: " if source else ""
            warnings.warn(
                f"{where}labels {owner[short]}:{short} and {prefix}:{short} would both become "
                f"{short!r}; subject prefixes kept",
                IkfitWarning,
                stacklevel=3,
            )
            return labels
    return [short.strip() for _, short in split]


def select_markers(
    labels: Sequence[str],
    n_valid: Sequence[int],
    non_markers: Mapping[int, str],
    *,
    keep_non_markers: bool = False,
    source: str = "",
) -> tuple[list[int], dict[str, str], tuple[str, ...], tuple[str, ...]]:
    """Which points to keep: ``(indices, skipped, empty, duplicates)``.

    Non-markers are skipped (``skipped``: label -> reason; with ``keep_non_markers`` the
    positional ones are kept). Of a label that occurs more than once, the copy with the most valid
    samples is kept (the first on a tie) and an IkfitWarning names the counts; a label whose best
    copy has no valid sample at all goes to ``empty``. ``indices`` are in file order.
    """
    skipped: dict[str, str] = {}
    by_name: dict[str, list[int]] = {}
    for i, name in enumerate(labels):
        reason = non_markers.get(i)
        if reason is not None and not (keep_non_markers and POSITIONAL[reason]):
            skipped.setdefault(name, reason)
        else:
            by_name.setdefault(name, []).append(i)
    empty: list[str] = []
    duplicates: list[str] = []
    chosen: list[int] = []
    where = f"{source}: " if source else ""
    for name, idx in by_name.items():
        best = max(idx, key=lambda i: (n_valid[i], -i))
        if len(idx) > 1:
            duplicates.append(name)
            others = ", ".join(str(int(n_valid[i])) for i in idx if i != best)
            warnings.warn(
                f"{where}label {name!r} appears {len(idx)} times; kept the copy with "
                f"{int(n_valid[best])} valid frames (the others have {others})",
                IkfitWarning,
                stacklevel=4,  # the reader's caller (reader -> labelled_points -> here)
            )
        if n_valid[best] == 0:
            empty.append(name)
        else:
            chosen.append(best)
    chosen.sort()
    return chosen, skipped, tuple(empty), tuple(duplicates)


def labelled_points(labels: Sequence[str], positions: np.ndarray, non_markers: Mapping[int, str],
                    *, keep_non_markers: bool = False, source: str = "", meta: dict,
                    skipped: Mapping[str, str] | None = None, **fields) -> MarkerData:  # fmt: skip
    """A reader's MarkerData from every labelled point of a file (``positions``: (frames,
    points, 3), NaN gaps): the points ``select_markers`` keeps, valid samples counted from
    ``positions``; ``meta`` gains ``skipped`` (after the reader's own ``skipped``), ``empty`` and
    ``duplicates``; ``fields`` are MarkerData's others (rate, unit, up, first_frame ...)."""
    n_valid = np.isfinite(positions).all(axis=2).sum(axis=0)
    chosen, dropped, empty, duplicates = select_markers(
        labels, n_valid, non_markers, keep_non_markers=keep_non_markers, source=source
    )
    meta = {**meta, "skipped": {**(skipped or {}), **dropped}, "empty": empty,
            "duplicates": duplicates}  # fmt: skip
    return MarkerData(names=tuple(labels[i] for i in chosen), positions=positions[:, chosen],
                      source=source, meta=meta, **fields)  # fmt: skip


# -- left and right in a joint or marker name ----------------------------------------------------

_SEP = r"[\s_.\-:]"
_SIDE_PATTERNS = (
    re.compile(rf"^(?i:(left|right)){_SEP}*"),  # Left Thigh, LeftUpLeg, right_knee
    re.compile(rf"^([LRlr]){_SEP}+"),  # L_Thigh, r.knee
    re.compile(r"^([LR])(?=[A-Z])"),  # LThigh, RKnee (a capital after the letter)
    re.compile(rf"{_SEP}+(?i:(left|right|l|r))$"),  # Thigh_L, thigh.l, knee-right
    re.compile(r"(?<=[a-z])(Left|Right|L|R)$"),  # ThighL, KneeRight
)


def side_and_stem(name: str) -> tuple[str | None, str]:
    """("left" / "right" / None, the name without its side marker, lower case, no separators)."""
    for pattern in _SIDE_PATTERNS:
        m = pattern.search(name)
        if m:
            side = "left" if m.group(1).lower().startswith("l") else "right"
            stem = name[: m.start()] + name[m.end() :]
            return side, re.sub(_SEP, "", stem).lower()
    return None, re.sub(_SEP, "", name).lower()
