"""What a marker file holds, per marker: how much of it is valid and its longest gap.

``format_inspection`` is the plain-text table ``ikfit inspect`` prints.
"""

from __future__ import annotations

import numpy as np

from ._errors import IkfitError
from ._markers import MarkerData
from ._up_axis import guess_up


def _longest_run(mask: np.ndarray) -> int:
    """Length of the longest run of True in a 1-D boolean array."""
    if not mask.any():
        return 0
    padded = np.concatenate(([False], mask, [False])).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return int((edges[1::2] - edges[0::2]).max())


def marker_summary(data: MarkerData) -> list[dict]:
    """One dict a marker, in file order.

    Keys: ``name``; ``valid_percent`` (0-100, frames where the marker was seen);
    ``valid_frames``; ``longest_gap_frames`` (the longest run of consecutive missing frames,
    leading and trailing runs included); ``longest_gap_s`` (that run in seconds, frames / rate).
    """
    valid = data.valid
    n = max(data.n_frames, 1)
    out = []
    for k, name in enumerate(data.names):
        gap = _longest_run(~valid[:, k])
        out.append(
            {
                "name": name,
                "valid_frames": int(valid[:, k].sum()),
                "valid_percent": 100.0 * float(valid[:, k].sum()) / n,
                "longest_gap_frames": gap,
                "longest_gap_s": gap / data.rate,
            }
        )
    return out


def _unstated_up(data: MarkerData) -> str:
    """The up-axis line of a file that does not state one: what the fit will take."""
    convention = data.meta.get("up_convention")
    said = f" (the format's convention: {convention})" if convention else ""
    try:
        guess = guess_up(data)
    except IkfitError:
        return f"not stated{said}; the markers cannot tell: set [input] up"
    return f"not stated{said}; the markers say {guess.label} ({guess.detail})"


def format_inspection(data: MarkerData, fmt: str, *, preset_match: str | None = None,
                      proposal=None) -> str:  # fmt: skip
    """A readable plain-text report of ``data`` read as ``fmt``.

    ``preset_match`` is the line the preset matcher supplies (for example
    ``"plug-in-gait: 35 of 39 markers"``); without it the line says ``not checked``.
    ``proposal``: where no preset matches, the markers placed by their names
    (``ikfit._clusters.Proposal``), said and written out as a config after the table.
    """
    duration = data.n_frames / data.rate
    skipped = data.meta.get("skipped", {})
    empty = data.meta.get("empty", ())
    duplicates = data.meta.get("duplicates", ())
    fields = [
        ("file", data.source or "-"),
        ("format", fmt),
        ("rate", f"{data.rate:g} Hz"),
        ("frames", f"{data.n_frames} (first frame {data.first_frame})"),
        ("duration", f"{duration:.3f} s (frames / rate)"),
        ("units", data.unit),
        ("up axis", data.up or _unstated_up(data)),
        ("events", str(len(data.events))),
        ("markers", str(data.n_markers)),
        # filled in by the preset matcher (ikfit inspect --preset ...)
        ("matches preset", preset_match if preset_match is not None else "not checked"),
    ]
    lines = [f"{label:<15} {value}" for label, value in fields] + [""]
    rows = marker_summary(data)
    width = max([len("marker")] + [len(r["name"]) for r in rows])
    lines.append(f"{'marker':<{width}}  {'valid %':>7}  {'longest gap':>11}  {'(s)':>7}")
    for r in rows:
        lines.append(
            f"{r['name']:<{width}}  {r['valid_percent']:7.1f}  {r['longest_gap_frames']:11d}  "
            f"{r['longest_gap_s']:7.3f}"
        )
    lines.append("")
    if skipped:
        by_reason: dict[str, list[str]] = {}
        for name, reason in skipped.items():
            by_reason.setdefault(reason, []).append(name)
        lines.append(f"skipped as non-markers: {len(skipped)}")
        for reason, names in by_reason.items():
            lines.append(f"  {reason} ({len(names)}): {' '.join(names)}")
    else:
        lines.append("skipped as non-markers: none")
    if empty:
        lines.append(f"dropped, no valid sample ({len(empty)}): {' '.join(empty)}")
    if duplicates:
        lines.append(f"duplicate labels resolved ({len(duplicates)}): {' '.join(duplicates)}")
    if proposal is not None:
        lines += [""] + _proposal_lines(proposal)
    return "\n".join(lines) + "\n"


def _proposal_lines(proposal) -> list[str]:
    """The markers placed by name: one line of what went where, whether ``ikfit run`` takes it
    by itself, and the config (empty of markers: a line saying none was recognised)."""
    if not proposal.placed:
        return [f"by name: {proposal.shortfall()}"]
    head = f"by name: {proposal.placement()}"
    use = ("ikfit run uses this config by itself when given no -c; to edit it, save it as "
           "a .toml and run with -c FILE.toml --calibrate"
           if proposal.placed_well
           else f"ikfit run does not use it by itself: {proposal.shortfall()}; save it as a "
           ".toml, complete it and run with -c FILE.toml --calibrate")  # fmt: skip
    return [head, use, "", proposal.toml().rstrip("\n")]
