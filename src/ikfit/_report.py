"""The quality report of a run: one self-contained HTML file (plots embedded, the 3-D viewer
embedded) and a JSON file with the same numbers for scripts.

``result_numbers(run)`` is the single source of the numbers; the HTML is drawn from them.
The JSON's frame lists are 0-based indices (what the viewer's flags take), its ``first_frame``
the file's number of index 0; its text (``checks``, ``problems``, ``legs``) and the HTML say
frames by the file's own numbers, as the summary does and a lab's software shows them.
"""

from __future__ import annotations

import base64
import html
import json
import tempfile
from pathlib import Path

import numpy as np

from ._atomic import atomic_write
from ._markers import MarkerData
from ._pipeline import RunResult


def _frames(mask) -> list[int]:
    return [int(i) for i in np.flatnonzero(np.asarray(mask))]


def result_numbers(r: RunResult) -> dict:
    """Summary, per-marker table, worst frames and flagged frames of a run, as plain data."""
    f = r.fit
    res = f.residual_mm
    per_marker = []
    for k, name in enumerate(f.marker_names):
        col = res[:, k]
        ok = np.isfinite(col)
        per_marker.append({
            "marker": name,
            "rms_mm": float(np.sqrt(np.mean(col[ok] ** 2))) if ok.any() else None,
            "max_mm": float(col[ok].max()) if ok.any() else None,
            "valid_percent": float(100.0 * ok.mean()),
        })  # fmt: skip
    frame_rms = f.frame_rms_mm()
    sparse = ~f.fitted
    order = np.argsort(np.where(np.isfinite(frame_rms), -frame_rms, np.inf))[:10]
    flags = {
        "limit": _frames(f.at_limit.any(axis=1)) if f.at_limit is not None else [],
        "not_converged": _frames(~f.converged & ~sparse),
        "held_few_markers": _frames(sparse),  # fewer than 3 markers: not fitted, interpolated
    }
    p = r.prepared
    if p.jumps is not None:
        flags["jump"] = _frames(p.jumps.any(axis=1))
    flags["swap"] = sorted({int(i) for s in p.swaps for i in range(s.start, s.stop)})
    if r.legs is not None:
        flags["leg_intersection"] = _frames(r.legs.flagged)
    first = r.capture.first_frame
    legs_text = "no legs found in the skeleton" if r.legs is None else r.legs.describe(first)
    rot = r.rotations
    flags["abnormal_rotation"] = _frames(rot.flagged)
    return {
        "input": str(r.input or r.capture.source),
        "output": str(r.output) if r.output else None,
        "config": r.config.name or str(r.config.path),
        "method": f.method,
        "frames": f.n_frames,
        "first_frame": first,  # the file's number of frame index 0
        "rate_hz": r.rate,
        "marker_rms_mm": f.rms_mm(),
        "marker_max_mm": f.max_mm(),
        "worst_markers": [{"marker": n, "rms_mm": v} for n, v in f.worst_markers(3)],
        "markers": per_marker,
        "worst_frames": [
            {"frame": int(i), "rms_mm": float(frame_rms[i])}
            for i in order
            if np.isfinite(frame_rms[i])
        ],  # fmt: skip
        "limit_hits": [
            {"joint": j, "channel": c, "frames": [int(x) for x in fr]}
            for j, c, fr in f.limit_hits()
        ],  # fmt: skip
        "legs": legs_text,
        "rotations": rot.describe(),
        "flags": flags,
        "verdict": "ok" if r.ok else "implausible",
        "problems": list(r.problems),
        "checks": list(r.checks),
        "seconds": r.seconds,
    }


def _png(draw) -> str:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "plot.png"
        draw(path)
        return base64.b64encode(path.read_bytes()).decode("ascii")


def report_html(r: RunResult, numbers: dict) -> str:
    from ._render import plot_angles, plot_gaps, plot_residuals
    from ._viewer import viewer_html

    f, sk = r.fit, r.skeleton
    labels = sk.channel_labels()
    shown = [i for i in f.free]
    limits = {(j, c): v for j, chans in r.config.limits.items() for c, v in chans.items()}
    angle_png = _png(lambda p: plot_angles(f.channels[:, shown], [labels[i] for i in shown], p,
                                           limits={labels[i]: limits[labels[i]] for i in shown
                                                   if labels[i] in limits} or None,
                                           rate=r.rate))  # fmt: skip
    resid_png = _png(lambda p: plot_residuals(f.residual_mm, f.marker_names, p, rate=r.rate))
    gaps_png = _png(lambda p: plot_gaps(np.isfinite(f.residual_mm), f.marker_names, p, rate=r.rate))
    measured = MarkerData(f.marker_names, r.prepared.positions, r.rate, unit=sk.unit, up="y",
                          source=numbers["input"], first_frame=numbers["first_frame"])  # fmt: skip
    viewer = viewer_html(
        _bvh(r), markers=measured, model_markers=np.asarray(f.model_markers, dtype=float),
        flags={k: v for k, v in numbers["flags"].items()
               if k not in ("not_converged", "held_few_markers")},  # fmt: skip
        unit=sk.unit, title=Path(numbers["input"]).name,
    )  # fmt: skip
    e = html.escape

    def table(rows, cols):
        head = "".join(f"<th>{e(c)}</th>" for c in cols)
        body = "".join("<tr>" + "".join(f"<td>{e(_fmt(row.get(c)))}</td>" for c in cols) + "</tr>"
                       for row in rows)  # fmt: skip
        return f"<table><tr>{head}</tr>{body}</table>"

    first = numbers["first_frame"]  # the HTML says frames by the file's numbers
    flag_rows = [{"flag": k, "frames": len(v),
                  "first frames": ", ".join(str(first + i) for i in v[:12])
                  + (" ..." if len(v) > 12 else "")} for k, v in numbers["flags"].items()]  # fmt: skip
    worst_rows = [{**w, "frame": first + w["frame"]} for w in numbers["worst_frames"]]
    summary = [
        ("input", numbers["input"]), ("config", numbers["config"]), ("method", numbers["method"]),
        ("frames", f"{numbers['frames']} at {numbers['rate_hz']:g} Hz"),
        ("marker RMS / max", f"{numbers['marker_rms_mm']:.2f} mm / {numbers['marker_max_mm']:.2f} mm"),
        ("legs", numbers["legs"]), ("rotations", numbers["rotations"]),
        *(("check", c) for c in numbers["checks"]),
        ("verdict", "ok" if not numbers["problems"]
         else "IMPLAUSIBLE: " + "; ".join(numbers["problems"])),
    ]  # fmt: skip
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>ikfit report: {e(Path(numbers["input"]).name)}</title>
<style>
body {{ font: 14px/1.4 system-ui, sans-serif; margin: 24px; color: #222; max-width: 1200px; }}
h1 {{ font-size: 20px; }} h2 {{ font-size: 16px; margin-top: 28px; }}
table {{ border-collapse: collapse; margin: 8px 0; }}
td, th {{ border: 1px solid #ccc; padding: 3px 8px; text-align: left; }}
th {{ background: #f2f2f2; }} img {{ max-width: 100%; border: 1px solid #eee; }}
iframe {{ width: 100%; height: 640px; border: 1px solid #ccc; }}
</style></head><body>
<h1>ikfit report: {e(Path(numbers["input"]).name)}</h1>
<table>{"".join(f"<tr><th>{e(k)}</th><td>{e(str(v))}</td></tr>" for k, v in summary)}</table>
<h2>3-D view</h2>
<iframe title="viewer" srcdoc="{e(viewer, quote=True)}"></iframe>
<h2>Flagged frames</h2>
{table(flag_rows, ["flag", "frames", "first frames"])}
<h2>Markers</h2>
{table(numbers["markers"], ["marker", "rms_mm", "max_mm", "valid_percent"])}
<h2>Worst frames</h2>
{table(worst_rows, ["frame", "rms_mm"])}
<h2>Joint angles (limits shaded)</h2>
<img alt="joint angles" src="data:image/png;base64,{angle_png}">
<h2>Marker residuals</h2>
<img alt="residuals" src="data:image/png;base64,{resid_png}">
<h2>Gaps</h2>
<img alt="gaps" src="data:image/png;base64,{gaps_png}">
<p>Frames are numbered as the file numbers them (its first is {first}). The JSON file beside
this report holds the same numbers, its frame lists as indices from 0.</p>
</body></html>
"""


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.2f}"
    return "" if v is None else str(v)


def _bvh(r: RunResult):
    from .io._bvh import Bvh

    return Bvh(r.skeleton, np.asarray(r.fit.channels, dtype=float), 1.0 / r.rate)


def write_report(r: RunResult, html_path, json_path=None) -> tuple[Path, Path]:
    """Write the HTML report and its JSON (default: beside it, ``.json``), atomically."""
    html_path = Path(html_path)
    json_path = Path(json_path) if json_path else html_path.with_suffix(".json")
    numbers = result_numbers(r)
    protect = (r.input,)
    with atomic_write(json_path, protect=protect) as fh:
        json.dump(numbers, fh, indent=1)
        fh.write("\n")
    with atomic_write(html_path, protect=protect) as fh:
        fh.write(report_html(r, numbers))
    return html_path, json_path
