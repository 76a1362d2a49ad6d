"""The browser viewer: one self-contained HTML file that plays a BVH with its markers, offline.

``write_viewer`` embeds the skeleton (names, parents, channel orders, offsets), the channel values,
the measured and model markers and the flagged frames into ``ikfit/viewer/viewer.html`` (the
page's own Canvas-2D code: no network, no CDN, no third-party code) and writes one file that opens
from ``file://``. The page does forward kinematics itself from the hierarchy and the channel
values, in ikfit's convention (``ikfit._skeleton``: nodes in topological order, ``T(t) @ R`` with
position channels replacing the OFFSET components, rotation channels intrinsic in the order
listed, degrees, Y up), so what the viewer draws is an independent check of the BVH.

Arrays travel compactly (``_pack``): frame 0 exactly, then integer differences between frames
in quanta of 1e-6 (degrees or skeleton units: what a BVH printed with 6 decimals holds) for the
channels and of 1 micrometre for markers, as int32, byte planes shuffled, zlib, base64; float32
when a difference overflows int32. The page inflates them with the browser's own
``DecompressionStream("deflate")`` (Chromium 80+, Firefox 113+, Safari 16.4+) and sums the
differences in float64. Marker gaps (NaN) travel as a bit mask, stay NaN and are not drawn.

A 10-minute capture (72,000 frames at 120 Hz, 31 joints, 96 channels) is decoded once, at load,
and showing a frame does the same work whatever the capture's length (tests/test_viewer.py counts
it); its page size, load time and time a frame are ``benchmarks/bench_viewer.py``'s.

For tests and scripts the page exposes ``window.ikfitViewer``: ``isReady``, ``frameCount``,
``nodeNames``, ``unit``, ``frameTime``, ``setFrame(n)``, ``frame()``, ``jointPositions(n)``
(one ``[x, y, z]`` a node, node order, skeleton units, Y up) and ``markerPositions(n)`` /
``modelMarkerPositions(n)``, ``camera()``, ``gridLabel``.
"""

from __future__ import annotations

import base64
import html
import http.server
import json
import zlib
from importlib import resources
from pathlib import Path

import numpy as np

from ._atomic import atomic_write
from ._errors import IkfitError
from ._markers import MarkerData
from ._skeleton import is_rotation
from ._units import unit_scale
from ._up_axis import markers_in_bvh_world
from .io._bvh import Bvh, read_bvh

__all__ = ["read_result_flags", "viewer_html", "viewer_server", "write_viewer"]

_DATA_SLOT = "/*IKFIT_DATA*/"
_TITLE_SLOT = "<!--IKFIT_TITLE-->"
FLAG_KINDS = ("limit", "swap", "jump", "intersection")  # the ones the page has colours for
MOTION_QUANTUM = 1e-6  # degrees / skeleton units: what a BVH printed with 6 decimals holds
MARKER_QUANTUM_MM = 1e-3  # a micrometre, far below any capture's noise


def _shuffle_zlib_b64(a: np.ndarray) -> str:
    """4-byte little-endian values, byte planes shuffled (all first bytes, then all second ...),
    zlib, base64."""
    planes = np.ascontiguousarray(a).reshape(-1).view(np.uint8).reshape(-1, 4).T.copy()
    return base64.b64encode(zlib.compress(planes.tobytes(), 6)).decode("ascii")


def _pack(array: np.ndarray, quantum: float) -> dict:
    """An array of frames (axis 0) for the page, in the smallest of two encodings:

    ``"qdelta"``: frame 0 exactly (``first``, float64 JSON), then ``round(x / quantum)``
    differenced along the frames, channel-major (every frame of column 0, then column 1 ...),
    int32, shuffled, zlib, base64; NaN (a marker gap) is carried by a separate bit mask, the
    column holding its last value. The page sums the differences in float64 (exact integers) and
    adds them to frame 0: error at most ``quantum`` (half from frame 0's rounding, half from
    frame f's).
    ``"f32"``: float32 (6e-8 of each value), shuffled, zlib, base64; used when a difference does
    not fit in int32 (a quantum too fine for the range).
    """
    a = np.asarray(array, dtype=np.float64)
    frames = a.shape[0]
    flat = a.reshape(frames, -1)
    gaps = ~np.isfinite(flat)
    filled = flat.copy()
    if gaps.any():  # carry the last seen value through a gap (0 before the first)
        idx = np.where(gaps, 0, np.arange(frames)[:, None])
        np.maximum.accumulate(idx, axis=0, out=idx)
        filled = np.take_along_axis(np.where(gaps, 0.0, flat), idx, axis=0)
        filled[np.cumsum(~gaps, axis=0) == 0] = 0.0
    ints = np.round(filled / quantum)
    deltas = np.diff(ints, axis=0, prepend=ints[:1])  # frame 0 differs from itself by 0
    out: dict = {"shape": list(a.shape)}
    if deltas.size and np.abs(deltas).max() >= 2**31 - 1:
        out.update(encoding="f32", data=_shuffle_zlib_b64(flat.astype("<f4")))
        return out
    out.update(encoding="qdelta", quantum=quantum, first=filled[0].tolist(),
               data=_shuffle_zlib_b64(np.ascontiguousarray(deltas.T).astype("<i4")))  # fmt: skip
    if gaps.any():
        bits = np.packbits(gaps.T.reshape(-1), bitorder="little")
        out["gaps"] = base64.b64encode(zlib.compress(bits.tobytes(), 6)).decode("ascii")
    return out


def _as_bvh(bvh_or_path, unit: str) -> Bvh:
    if isinstance(bvh_or_path, Bvh):
        return bvh_or_path
    if isinstance(bvh_or_path, str | Path):
        return read_bvh(bvh_or_path, unit=unit)
    raise IkfitError(f"write_viewer: expected a BVH path or an ikfit Bvh, got {type(bvh_or_path)}")


def _clean_flags(flags: dict | None, n_frames: int) -> dict[str, list[int]]:
    out: dict[str, list[int]] = {}
    for kind, frames in (flags or {}).items():
        arr = np.asarray(list(frames), dtype=float).reshape(-1)
        if arr.size and (not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr))):
            raise IkfitError(f"flags[{kind!r}]: expected whole frame numbers (0-based)")
        idx = arr.astype(np.int64)
        bad = idx[(idx < 0) | (idx >= n_frames)]
        if bad.size:
            raise IkfitError(
                f"flags[{kind!r}]: frame {int(bad[0])} is outside 0..{n_frames - 1} (0-based)"
            )
        out[str(kind)] = sorted(set(int(i) for i in idx))
    return out


def _default_plot_channels(bvh: Bvh, k: int = 3) -> list[int]:
    """``k`` rotation channels to plot first: the largest spread (standard deviation) weighted by
    how many nodes the joint carries, so hips and knees come before thumbs."""
    sk = bvh.skeleton
    labels = sk.channel_labels()
    rot = np.array([is_rotation(c) for _, c in labels], dtype=bool)
    if not rot.any():
        return []
    carried = sk.descendant_matrix().sum(axis=1)
    owner = np.repeat(np.arange(sk.n_nodes), [len(c) for c in sk.channels])
    score = np.where(rot, np.std(bvh.motion, axis=0) * carried[owner], -1.0)
    best = np.argsort(-score, kind="stable")[: min(k, int(rot.sum()))]
    return sorted(int(i) for i in best)


def viewer_html(
    bvh_or_path,
    *,
    markers: MarkerData | None = None,
    model_markers: np.ndarray | None = None,
    model_marker_names: tuple[str, ...] | None = None,
    flags: dict | None = None,
    unit: str = "cm",
    title: str | None = None,
) -> str:
    """The viewer page as a string; see :func:`write_viewer`."""
    bvh = _as_bvh(bvh_or_path, unit)
    sk = bvh.skeleton
    n_frames = bvh.n_frames
    if n_frames == 0:
        raise IkfitError("write_viewer: the BVH has no frames to show", path=bvh.source or None)
    if not np.isfinite(bvh.motion).all():
        raise IkfitError("write_viewer: the motion contains NaN or Inf", path=bvh.source or None)

    data: dict = {
        "version": 1,
        "title": title or (Path(bvh.source).name if bvh.source else "ikfit viewer"),
        "unit": sk.unit,
        "frameTime": bvh.frame_time,
        "frameCount": n_frames,
        # the number the info line says for frame index 0: the markers file's own numbering
        # (a C3D from frame 63, a TRC from 1) where markers are given, else 0 (a BVH numbers none)
        "firstFrame": int(markers.first_frame) if isinstance(markers, MarkerData) else 0,
        "skeleton": {
            "names": list(sk.names),
            "parents": list(sk.parents),
            "channels": [list(c) for c in sk.channels],
            "endSite": list(sk.end_site),
            "offsets": np.asarray(sk.offsets, dtype=float).tolist(),  # float64, exact
            "height": sk.height(),
        },
        "motion": _pack(bvh.motion, MOTION_QUANTUM),
        "markers": None,
        "modelMarkers": None,
        "flags": _clean_flags(flags, n_frames),
        "plotChannels": _default_plot_channels(bvh),
    }
    names = None
    marker_quantum = MARKER_QUANTUM_MM * unit_scale("mm", sk.unit)
    if markers is not None:
        if not isinstance(markers, MarkerData):
            raise IkfitError(f"write_viewer: markers must be MarkerData, got {type(markers)}")
        m = markers_in_bvh_world(markers, sk.unit)
        names = m.names
        data["markers"] = {"names": list(m.names), **_pack(m.positions, marker_quantum)}
    if model_markers is not None:
        mm = np.asarray(model_markers, dtype=float)
        if mm.ndim != 3 or mm.shape[2] != 3:
            raise IkfitError(f"model markers must be (frames, markers, 3), got {mm.shape}")
        mm_names = tuple(model_marker_names) if model_marker_names is not None else names
        if mm_names is not None and len(mm_names) != mm.shape[1]:
            raise IkfitError(
                f"model markers: {mm.shape[1]} markers, but {len(mm_names)} names "
                "(the measured markers' names are used when none are given)"
            )
        if mm_names is None:
            mm_names = tuple(f"model {i}" for i in range(mm.shape[1]))
        data["modelMarkers"] = {"names": list(mm_names), **_pack(mm, marker_quantum)}

    payload = json.dumps(data, separators=(",", ":"), allow_nan=False)
    # Inside <script>: nothing may close the element or open a comment.
    payload = payload.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")
    template = resources.files("ikfit").joinpath("viewer/viewer.html").read_text("utf-8")
    page = template.replace(_TITLE_SLOT, html.escape(data["title"]))
    return page.replace(_DATA_SLOT, payload, 1)


def write_viewer(
    bvh_or_path,
    out_html,
    *,
    markers: MarkerData | None = None,
    model_markers: np.ndarray | None = None,
    flags: dict | None = None,
    unit: str = "cm",
    title: str | None = None,
    model_marker_names: tuple[str, ...] | None = None,
) -> Path:
    """Write the viewer for a BVH (a path, read with ``unit``, or an ikfit ``Bvh``) to
    ``out_html``, atomically; returns the path.

    ``markers``: measured markers in any unit and up axis, drawn where the fit puts them: in
    the skeleton's unit and turned Y up by their file's up axis, else the one their markers say
    (``ikfit._up_axis.markers_in_bvh_world``, which the renderer shares). ``model_markers``: ``(frames, markers, 3)`` in the skeleton's unit and BVH axes,
    paired with the measured markers by index (residual lines are drawn where both exist; their
    names are the measured ones unless ``model_marker_names`` says). Marker frame i is drawn with
    motion frame i. ``flags``: ``{"limit": [frames], "swap": [...], "jump": [...],
    "intersection": [...]}`` (0-based frames; other names are shown too) marked on the timeline.
    """
    bvh = _as_bvh(bvh_or_path, unit)
    text = viewer_html(bvh, markers=markers, model_markers=model_markers, flags=flags,
                       unit=unit, title=title, model_marker_names=model_marker_names)  # fmt: skip
    protect = (bvh.source,) if bvh.source else ()
    with atomic_write(out_html, protect=protect) as f:
        f.write(text)
    return Path(out_html)


def read_result_flags(path) -> dict[str, list[int]]:
    """The ``"flags"`` object of a fit's result JSON (``{"flags": {"limit": [frames], ...}}``);
    ``{}`` when it has none."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text("utf-8"))
    except FileNotFoundError:
        raise IkfitError("no such file", path=path) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise IkfitError(f"cannot read the result JSON: {e}", path=path) from None
    flags = doc.get("flags", {}) if isinstance(doc, dict) else None
    if not isinstance(flags, dict) or not all(isinstance(v, list) for v in flags.values()):
        raise IkfitError('"flags": expected an object of frame lists', path=path)
    return {str(k): [int(x) for x in v] for k, v in flags.items()}


class _OneFileHandler(http.server.BaseHTTPRequestHandler):
    """Serves the one viewer file at ``/`` (and its name); everything else is 404."""

    body: bytes = b""
    name: str = ""

    def do_GET(self):  # noqa: N802 (http.server's name)
        if self.path.split("?")[0] not in ("/", "/" + self.name):
            self.send_error(404)
            return
        self.send_response(200)
        self.send_header("Content-Type", "text/html; charset=utf-8")
        self.send_header("Content-Length", str(len(self.body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(self.body)

    def log_message(self, format, *args):  # quiet: the CLI says what it serves
        pass


def viewer_server(html_path, *, host: str = "127.0.0.1", port: int = 8000):
    """An HTTP server for a written viewer file (for ``ikfit view --serve``; the file also opens
    from ``file://`` without one). Bound to ``host`` (localhost by default) and ``port`` (0: any
    free port); its ``url`` attribute is the address to open. Call ``serve_forever()`` on it,
    ``shutdown()`` / ``server_close()`` to stop."""
    path = Path(html_path)
    try:
        body = path.read_bytes()
    except OSError as e:
        raise IkfitError(f"cannot read the viewer: {e.strerror}", path=path) from None
    handler = type("ViewerHandler", (_OneFileHandler,), {"body": body, "name": path.name})
    try:
        server = http.server.ThreadingHTTPServer((host, port), handler)
    except OSError as e:
        raise IkfitError(f"cannot listen on {host}:{port}: {e.strerror}") from None
    server.url = f"http://{host}:{server.server_address[1]}/"
    return server
