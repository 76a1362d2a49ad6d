"""Pictures of a motion: the skeleton as a stick figure (animated or as a strip of frames) and
plots of joint angles, marker residuals and marker gaps. matplotlib (Agg) is imported lazily;
without it every function raises an :class:`IkfitError` naming ``pip install "ikfit[plot]"``.

Axes. Everything is drawn in the BVH world (Y up), in ``unit`` (default the skeleton's). The
figure's facing is the root's world rotation applied to +Z (the BVH convention, which the
``paper`` preset and CMU files follow), averaged over the frames and flattened onto the floor:
``forward``. ``left = Y x forward``. The views:

- ``front``: looking at the figure's face; screen right = the figure's left, up = Y.
- ``side``: looking from the figure's right; screen right = forward (it walks to the right),
  up = Y. The right limbs (nearer the viewer) are drawn over the left ones.
- ``3d``: plot axes (forward, left, up), a right-handed frame, so nothing is mirrored.

Colours: left limbs blue, right limbs red, the trunk black, by the sign of each bone's rest
position along X (the BVH figure's left is +X), not by names. Measured markers are hollow
circles, the model's markers filled dots.

Markers. ``markers`` is :class:`ikfit.MarkerData` in any unit and lab axes; it is drawn in the BVH
world (the frame the fitters work in) through ``ikfit._up_axis.markers_in_bvh_world``, as the
viewer draws it: the file's up axis, else the one the markers say. ``model_markers`` is an
array (frames, markers, 3) in the skeleton's unit, BVH world, or a :class:`ikfit.MarkerModel`
whose markers are computed from the motion.

Files go through a temporary file beside the target and a rename (``ikfit._atomic``). GIF frame
delays are whole hundredths of a second and players clamp delays under 0.02 s, so a GIF plays at
50 frames/s at most (a 60 Hz capture at 5/6 speed; pass ``step=2`` for real time at 30 frames/s);
MP4 keeps the exact rate.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ._atomic import atomic_path, atomic_write
from ._errors import IkfitError
from ._fk import model_markers_batch, motion_poses
from ._markers import MarkerData
from ._skeleton import Skeleton, is_rotation
from ._units import normalize_unit, unit_scale
from ._up_axis import markers_in_bvh_world

__all__ = ["plot_angles", "plot_gaps", "plot_residuals", "render_animation", "render_strip"]

VIEWS = ("3d", "front", "side", "all")
SIDE_COLOURS = {"left": "#1f5fbf", "right": "#c8102e", "centre": "#222222"}
SIDE_ZORDER = {"left": 2, "centre": 3, "right": 4}  # the right side faces the side view
MEASURED_COLOUR = "#2a9d3a"
MODEL_COLOUR = "#e08a00"
GIF_MAX_FPS = 50.0


def _pyplot():
    """matplotlib.pyplot on the Agg backend, or an IkfitError saying how to install it."""
    try:
        import matplotlib
    except ImportError:
        raise IkfitError('plotting needs matplotlib: pip install "ikfit[plot]"') from None
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


# -- the motion in world coordinates ------------------------------------------------------------


def _load(bvh, file_unit: str):
    from .io._bvh import Bvh, read_bvh

    if isinstance(bvh, Bvh):
        return bvh
    if isinstance(bvh, (str, os.PathLike)):
        return read_bvh(bvh, unit=file_unit)
    raise IkfitError(f"expected a Bvh or the path of a BVH file, got {type(bvh).__name__}")


def _world(skeleton: Skeleton, motion: np.ndarray):
    """(positions (frames, nodes, 3), root rotations (frames, 3, 3)) in the skeleton's unit."""
    root = next(i for i, p in enumerate(skeleton.parents) if p < 0)
    rot, pos = motion_poses(skeleton, motion)
    return pos, rot[:, root]


def _model_marker_positions(model_markers, motion, n_frames) -> np.ndarray | None:
    if model_markers is None:
        return None
    kinematics = sys.modules.get("ikfit._kinematics")  # a MarkerModel exists only once it is loaded
    if kinematics is not None and isinstance(model_markers, kinematics.MarkerModel):
        return model_markers_batch(model_markers, motion)
    arr = np.asarray(model_markers, dtype=float)
    if arr.ndim != 3 or arr.shape[0] != n_frames or arr.shape[2] != 3:
        raise IkfitError(f"model_markers must be ({n_frames} frames, markers, 3), got {arr.shape}")
    return arr


def _measured_positions(markers, skeleton_unit: str, n_frames: int) -> np.ndarray | None:
    if markers is None:
        return None
    if not isinstance(markers, MarkerData):
        raise IkfitError(f"markers must be MarkerData, got {type(markers).__name__}")
    if markers.n_frames != n_frames:
        raise IkfitError(
            f"markers have {markers.n_frames} frames, the motion {n_frames}",
            path=markers.source or None,
        )
    return markers_in_bvh_world(markers, skeleton_unit).positions


def _facing(root_rotations: np.ndarray) -> np.ndarray:
    """Unit forward direction on the floor (XZ plane): the root's +Z, averaged over frames."""
    f = root_rotations[:, :, 2].mean(axis=0)
    f[1] = 0.0
    n = np.linalg.norm(f)
    return f / n if n > 1e-9 else np.array([0.0, 0.0, 1.0])


def _basis(forward: np.ndarray) -> np.ndarray:
    """Rows (forward, left, up) in BVH world coordinates: right-handed."""
    up = np.array([0.0, 1.0, 0.0])
    left = np.cross(up, forward)
    return np.stack([forward, left, up])


def _bone_sides(skeleton: Skeleton) -> list[tuple[int, int, str]]:
    """(parent, child, side) for every bone; side from the child's rest X (the figure's left +X)."""
    rest = skeleton.rest_positions()
    eps = 1e-3 * max(skeleton.height(), 1e-9)
    bones = []
    for i, p in enumerate(skeleton.parents):
        if p < 0:
            continue
        x = rest[i, 0]
        side = "left" if x > eps else "right" if x < -eps else "centre"
        bones.append((p, i, side))
    return bones


def _segments(pos: np.ndarray, bones) -> dict[str, np.ndarray]:
    """Per side, the (frames, 3 * bones, 3) polyline with NaN breaks between bones."""
    out = {}
    for side in SIDE_COLOURS:
        pairs = [(a, b) for a, b, s in bones if s == side]
        if not pairs:
            continue
        idx = np.array(pairs)  # (k, 2)
        seg = np.full((pos.shape[0], len(pairs), 3, 3), np.nan)
        seg[:, :, 0] = pos[:, idx[:, 0]]
        seg[:, :, 1] = pos[:, idx[:, 1]]
        out[side] = seg.reshape(pos.shape[0], -1, 3)
    return out


class _Scene:
    """The motion in view coordinates (forward, left, up), in the drawing unit."""

    def __init__(self, bvh, markers, model_markers, unit, step=1, start=0, stop=None):
        sk = bvh.skeleton
        unit = normalize_unit(unit or sk.unit)
        rows = np.arange(bvh.n_frames)[start:stop:step]
        if rows.size == 0:
            raise IkfitError(f"no frames to draw (the motion has {bvh.n_frames})")
        self.rows = rows
        self.rate = bvh.rate
        self.unit = unit
        self.skeleton = sk
        pos, root_rot = _world(sk, bvh.motion[rows])
        scale = unit_scale(sk.unit, unit)
        self.basis = _basis(_facing(root_rot))
        to_view = self.basis.T * scale  # row vectors: p_view = p_world @ to_view

        self.joints = pos @ to_view  # (frames, nodes, 3)
        meas = _measured_positions(markers, sk.unit, bvh.n_frames)
        self.measured = None if meas is None else meas[rows] @ to_view
        model = _model_marker_positions(model_markers, bvh.motion, bvh.n_frames)
        self.model = None if model is None else model[rows] @ to_view
        self.bones = _bone_sides(sk)
        self.segments = _segments(self.joints, self.bones)
        self.height = sk.height() * scale

    def all_points(self) -> np.ndarray:
        parts = [self.joints.reshape(-1, 3)]
        for m in (self.measured, self.model):
            if m is not None:
                parts.append(m.reshape(-1, 3))
        pts = np.concatenate(parts)
        return pts[np.isfinite(pts).all(axis=1)]


# -- drawing ----------------------------------------------------------------------------------

# Screen (horizontal, vertical) axes of each 2-D view in (forward, left, up) coordinates, and
# the sign of the horizontal one: front view: screen right = the figure's left.
_VIEW_AXES = {"front": (1, 2), "side": (0, 2)}


def _equal_limits(points: np.ndarray, axes: Sequence[int], pad: float = 0.06):
    lo = points[:, axes].min(axis=0)
    hi = points[:, axes].max(axis=0)
    centre = (lo + hi) / 2
    half = max(float((hi - lo).max()) / 2, 1e-9) * (1 + pad)
    return [(c - half, c + half) for c in centre]


class _ViewArtists:
    """The artists of one view, updated in place with ``set_data`` for each frame."""

    def __init__(self, fig, spec, view: str, scene: _Scene):
        self.view = view
        self.scene = scene
        pts = scene.all_points()
        if view == "3d":
            ax = fig.add_subplot(spec, projection="3d")
            lims = _equal_limits(pts, (0, 1, 2))
            ax.set_xlim(*lims[0])
            ax.set_ylim(*lims[1])
            ax.set_zlim(*lims[2])
            ax.set_box_aspect((1, 1, 1))
            ax.set_xlabel(f"forward ({scene.unit})")
            ax.set_ylabel(f"left ({scene.unit})")
            ax.set_zlabel(f"up ({scene.unit})")
            ax.view_init(elev=12, azim=-60)
            from matplotlib.ticker import MaxNLocator

            for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
                axis.set_major_locator(MaxNLocator(4))
            ax.tick_params(labelsize=7)
        else:
            ax = fig.add_subplot(spec)
            h, v = _VIEW_AXES[view]
            lims = _equal_limits(pts, (h, v))
            ax.set_xlim(*lims[0])
            ax.set_ylim(*lims[1])
            ax.set_aspect("equal", adjustable="box")
            ax.set_xlabel(("left" if view == "front" else "forward") + f" ({scene.unit})")
            ax.set_ylabel(f"up ({scene.unit})")
            ax.grid(True, linewidth=0.3, alpha=0.5)
        ax.set_title({"3d": "3-D", "front": "front", "side": "side (right)"}[view], fontsize=10)
        self.ax = ax
        self.lines = {}
        for side, seg in scene.segments.items():
            (line,) = self._plot(seg[0], color=SIDE_COLOURS[side], linewidth=2.2,
                                 solid_capstyle="round", zorder=SIDE_ZORDER[side])  # fmt: skip
            self.lines[side] = line
        (self.joint_dots,) = self._plot(scene.joints[0], linestyle="none", marker="o",
                                        markersize=2.5, color="#555555", zorder=5)  # fmt: skip
        self.measured = self.model = None
        if scene.measured is not None:
            (self.measured,) = self._plot(scene.measured[0], linestyle="none", marker="o",
                                          markersize=6, markerfacecolor="none",
                                          markeredgecolor=MEASURED_COLOUR, markeredgewidth=1.3,
                                          zorder=6, label="measured")  # fmt: skip
        if scene.model is not None:
            (self.model,) = self._plot(scene.model[0], linestyle="none", marker="o",
                                       markersize=3, color=MODEL_COLOUR, zorder=7,
                                       label="model")  # fmt: skip

    def _plot(self, p, **kw):
        if self.view == "3d":
            return self.ax.plot(p[:, 0], p[:, 1], p[:, 2], **kw)
        h, v = _VIEW_AXES[self.view]
        return self.ax.plot(p[:, h], p[:, v], **kw)

    def _set(self, artist, p):
        if self.view == "3d":
            artist.set_data_3d(p[:, 0], p[:, 1], p[:, 2])
        else:
            h, v = _VIEW_AXES[self.view]
            artist.set_data(p[:, h], p[:, v])

    def artists(self) -> list:
        return [*self.lines.values(), self.joint_dots] + [
            a for a in (self.measured, self.model) if a is not None
        ]

    def update(self, k: int):
        s = self.scene
        for side, line in self.lines.items():
            self._set(line, s.segments[side][k])
        self._set(self.joint_dots, s.joints[k])
        if self.measured is not None:
            self._set(self.measured, s.measured[k])
        if self.model is not None:
            self._set(self.model, s.model[k])


class _Blitter:
    """Draw the still parts (axes, ticks, panes) once; each frame restores them and draws only
    the moving artists: about ten times faster than redrawing the figure."""

    def __init__(self, fig, moving):
        self.fig = fig
        self.moving = list(moving)
        for a in self.moving:
            a.set_animated(True)
        fig.canvas.draw()
        self.background = fig.canvas.copy_from_bbox(fig.bbox)

    def frame_rgb(self) -> np.ndarray:
        canvas = self.fig.canvas
        canvas.restore_region(self.background)
        for a in self.moving:
            (a.axes if a.axes is not None else self.fig).draw_artist(a)
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def _ffmpeg() -> str:
    with contextlib.suppress(ImportError, RuntimeError):
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe()
    exe = shutil.which("ffmpeg")
    if exe is None:
        raise IkfitError(
            'writing MP4 needs ffmpeg: pip install "ikfit[plot]" (imageio-ffmpeg) or install '
            "ffmpeg on the PATH; or write a .gif"
        )
    return exe


class _Mp4Writer:
    """Frames piped into ffmpeg (H.264, yuv420p, MP4 container) writing ``path`` (the temporary
    file of ``atomic_path``)."""

    def __init__(self, path: Path, size: tuple[int, int], fps: float, target: Path):
        import subprocess

        self.target = target  # the output the messages name
        w, h = size
        cmd = [_ffmpeg(), "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
               "-s", f"{w}x{h}", "-r", f"{fps:.6g}", "-i", "-", "-an", "-vcodec", "libx264",
               "-pix_fmt", "yuv420p", "-crf", "20", "-movflags", "+faststart", "-f", "mp4",
               str(path)]  # fmt: skip
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)

    def add(self, rgb: np.ndarray):
        self.proc.stdin.write(np.ascontiguousarray(rgb, dtype=np.uint8).tobytes())

    def close(self, ok: bool):
        """Finish the file; with ``ok`` an ffmpeg failure is an IkfitError (the caller's
        ``atomic_path`` then leaves nothing behind)."""
        self.proc.stdin.close()
        err = self.proc.stderr.read().decode(errors="replace").strip()
        code = self.proc.wait()
        if ok and code != 0:
            raise IkfitError(f"ffmpeg failed ({code}): {err[-300:]}", path=self.target)


def render_animation(
    bvh,
    out_path,
    *,
    markers: MarkerData | None = None,
    model_markers=None,
    view: str = "3d",
    fps: float | None = None,
    step: int = 1,
    unit: str | None = None,
    file_unit: str = "cm",
    size_px: int = 480,
    dpi: int = 100,
) -> Path:
    """Animate the motion as a stick figure and write ``out_path`` (``.gif`` or ``.mp4``).

    ``bvh``: a :class:`ikfit.io._bvh.Bvh` or a BVH path (read with ``file_unit``). ``view``:
    ``3d``, ``front``, ``side`` or ``all`` (the three side by side). ``fps``: playback frames per
    second, default the capture's rate over ``step`` (real time); every ``step``-th frame is drawn.
    ``unit``: the drawing's length unit (default the skeleton's). Returns the path written.
    """
    out_path = Path(out_path)
    kind = out_path.suffix.lower()
    if kind not in (".gif", ".mp4"):
        raise IkfitError(f"animation must be .gif or .mp4, got {out_path.suffix!r}", path=out_path)
    if view not in VIEWS:
        raise IkfitError(f"view must be one of {', '.join(VIEWS)}, got {view!r}")
    if int(step) < 1:
        raise IkfitError(f"step must be a positive integer, got {step}")
    plt = _pyplot()
    bvh = _load(bvh, file_unit)
    scene = _Scene(bvh, markers, model_markers, unit, step=int(step))
    fps = float(fps) if fps is not None else bvh.rate / int(step)
    if not (math.isfinite(fps) and fps > 0):
        raise IkfitError(f"fps must be positive, got {fps}")

    views = ["front", "side", "3d"] if view == "all" else [view]
    # Pixel sizes divisible by 16 (H.264 macro blocks): no rescaling by ffmpeg.
    h_px = int(round(size_px / 16)) * 16
    w_px = h_px * len(views)
    fig = plt.figure(figsize=(w_px / dpi, h_px / dpi), dpi=dpi)
    try:
        grid = fig.add_gridspec(1, len(views), left=0.09 / len(views) + 0.02, right=0.98,
                                bottom=0.1, top=0.9, wspace=0.3)  # fmt: skip
        panels = [_ViewArtists(fig, grid[0, k], v, scene) for k, v in enumerate(views)]
        if scene.measured is not None or scene.model is not None:
            panels[0].ax.legend(loc="upper right", fontsize=7, framealpha=0.7)
        n = len(scene.rows)
        counter = fig.text(0.01, 0.985, "", ha="left", va="top", fontsize=9, family="monospace")

        blitter = _Blitter(fig, [a for p in panels for a in p.artists()] + [counter])

        def draw(k: int) -> np.ndarray:
            row = int(scene.rows[k])
            for p in panels:
                p.update(k)
            counter.set_text(f"frame {row + 1}/{bvh.n_frames}  t = {row / bvh.rate:6.3f} s")
            return blitter.frame_rgb()

        if kind == ".gif":
            from PIL import Image

            delay_ms = 10 * max(2, round(100.0 / fps))  # whole centiseconds, >= 0.02 s
            first = Image.fromarray(draw(0)).quantize(colors=64, method=Image.Quantize.MEDIANCUT)
            palette = first
            rest = []
            for k in range(1, n):
                img = Image.fromarray(draw(k)).quantize(palette=palette, dither=Image.Dither.NONE)
                rest.append(img)
            with atomic_write(out_path, mode="wb") as f:
                first.save(f, format="GIF", save_all=True, append_images=rest,
                           duration=delay_ms, loop=0, disposal=1, optimize=False)  # fmt: skip
        else:
            with atomic_path(out_path) as tmp:
                writer = _Mp4Writer(tmp, (w_px, h_px), fps, out_path)
                ok = False
                try:
                    for k in range(n):
                        writer.add(draw(k))
                    ok = True
                finally:
                    writer.close(ok)
    finally:
        plt.close(fig)
    return out_path


def render_strip(
    bvh,
    out_png,
    *,
    n: int = 20,
    start: int = 0,
    step: int = 1,
    rows: int | None = None,
    markers: MarkerData | None = None,
    unit: str | None = None,
    file_unit: str = "cm",
    dpi: int = 120,
) -> Path:
    """``n`` frames side by side in the side view (the seed paper's Figure 5: the first 20 of 300
    frames), each figure centred on its root and shifted along the walking direction so none
    overlaps, labelled with its frame number; wrapped into ``rows`` rows (default 10 a row)."""
    out_png = Path(out_png)
    if int(n) < 1 or int(step) < 1 or int(start) < 0:
        raise IkfitError(f"strip needs n >= 1, step >= 1, start >= 0 (got {n}, {step}, {start})")
    plt = _pyplot()
    bvh = _load(bvh, file_unit)
    stop = int(start) + int(n) * int(step)
    if stop - int(step) >= bvh.n_frames:
        raise IkfitError(
            f"strip of {n} frames from {start} every {step} needs {stop - step + 1} frames; "
            f"the motion has {bvh.n_frames}"
        )
    scene = _Scene(bvh, markers, None, unit, step=int(step), start=int(start), stop=stop)
    count = len(scene.rows)
    rows = int(rows) if rows else max(1, math.ceil(count / 10))
    per_row = math.ceil(count / rows)
    root = next(i for i, p in enumerate(scene.skeleton.parents) if p < 0)
    fwd = scene.joints[:, :, 0] - scene.joints[:, root : root + 1, 0]  # centred on the root
    pts = [fwd]
    if scene.measured is not None:
        pts.append(scene.measured[:, :, 0] - scene.joints[:, root : root + 1, 0])
    allx = np.concatenate([p.reshape(p.shape[0], -1) for p in pts], axis=1)
    width = float(np.nanmax(allx) - np.nanmin(allx))
    spacing = 1.3 * width
    up = scene.joints[:, :, 2]
    floor, top = float(np.nanmin(up)), float(np.nanmax(up))
    row_height = 1.25 * (top - floor)

    fig_w = max(6.0, min(18.0, 1.05 * per_row * spacing / (row_height / 2.6)))
    fig_h = fig_w * (rows * row_height) / (per_row * spacing) + 0.6
    fig, ax = plt.subplots(figsize=(fig_w, fig_h), dpi=dpi)
    try:
        for k in range(count):
            r, c = divmod(k, per_row)
            dx = c * spacing - float(np.nanmin(allx))
            dy = -r * row_height
            shift = np.array([dx, dy])
            j = scene.joints[k]
            base = j[root, 0]
            for side, seg in scene.segments.items():
                s = seg[k]
                ax.plot(s[:, 0] - base + shift[0], s[:, 2] + shift[1], color=SIDE_COLOURS[side],
                        linewidth=1.8, solid_capstyle="round",
                        zorder=SIDE_ZORDER[side])  # fmt: skip
            if scene.measured is not None:
                m = scene.measured[k]
                ax.plot(m[:, 0] - base + shift[0], m[:, 2] + shift[1], linestyle="none",
                        marker="o", markersize=3, markerfacecolor="none",
                        markeredgecolor=MEASURED_COLOUR, zorder=6)  # fmt: skip
            ax.text(c * spacing + width / 2, floor + dy - 0.06 * (top - floor),
                    f"{int(scene.rows[k]) + 1}", ha="center", va="top", fontsize=8,
                    color="#333333")  # fmt: skip
            ax.plot([c * spacing, c * spacing + width], [floor + dy] * 2, color="#bbbbbb",
                    linewidth=0.8, zorder=1)  # fmt: skip
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlim(-0.04 * spacing, per_row * spacing)
        ax.set_ylim(
            floor - (rows - 1) * row_height - 0.2 * (top - floor), top + 0.05 * (top - floor)
        )
        ax.set_axis_off()
        ax.set_title(
            f"frames {int(scene.rows[0]) + 1}-{int(scene.rows[-1]) + 1} of {bvh.n_frames}"
            f" (every {step}, {bvh.rate:g} frames/s), side view, walking to the right",
            fontsize=9,
        )
        _save_png(fig, out_png)
    finally:
        plt.close(fig)
    return out_png


# -- curves -----------------------------------------------------------------------------------


def _save_png(fig, out_png: Path):
    out_png = Path(out_png)
    if out_png.suffix.lower() != ".png":
        raise IkfitError(f"expected a .png path, got {out_png.suffix!r}", path=out_png)
    with atomic_write(out_png, mode="wb") as f:
        fig.savefig(f, format="png", bbox_inches="tight")


def _label(label) -> tuple[str, str]:
    if isinstance(label, str):
        joint, _, chan = label.rpartition(" ")
        return (joint, chan) if joint else (label, "")
    joint, chan = label
    return str(joint), str(chan)


def _check_rate(rate) -> float:
    rate = float(rate)
    if not (math.isfinite(rate) and rate > 0):
        raise IkfitError(f"rate must be positive frames per second, got {rate}")
    return rate


def plot_angles(
    channels,
    labels: Sequence,
    out_png,
    *,
    limits=None,
    rate: float,
    columns: int = 4,
    dpi: int = 110,
) -> Path:
    """Joint-angle curves, one panel per joint, one curve per channel, against time in seconds.

    ``channels``: (frames, k) values, rotations in degrees. ``labels``: k ``(joint, channel)``
    pairs (``Skeleton.channel_labels()``) or ``"joint channel"`` strings. ``limits``: optional
    (k, 2) array of (low, high) or a mapping from a label to (low, high); each channel's allowed
    range is shaded in its colour (NaN or a missing entry: no shading).
    """
    values = np.asarray(channels, dtype=float)
    labels = [_label(x) for x in labels]
    if values.ndim != 2 or values.shape[1] != len(labels):
        raise IkfitError(f"channels must be (frames, {len(labels)} labels), got {values.shape}")
    rate = _check_rate(rate)
    lim = np.full((len(labels), 2), np.nan)
    if limits is not None:
        if isinstance(limits, dict):
            for key, (lo, hi) in limits.items():
                jc = _label(key)
                if jc not in labels:
                    raise IkfitError(f"limit for {jc} matches no plotted channel")
                lim[labels.index(jc)] = (lo, hi)
        else:
            lim = np.asarray(limits, dtype=float)
            if lim.shape != (len(labels), 2):
                raise IkfitError(f"limits must be ({len(labels)}, 2), got {lim.shape}")
    plt = _pyplot()
    groups: dict[tuple[str, bool], list[int]] = {}
    for k, (joint, chan) in enumerate(labels):
        groups.setdefault((joint, is_rotation(chan) or not chan.endswith("position")), []).append(k)
    keys = list(groups)
    cols = max(1, min(int(columns), len(keys)))
    nrows = math.ceil(len(keys) / cols)
    t = np.arange(values.shape[0]) / rate
    fig, axes = plt.subplots(nrows, cols, figsize=(3.3 * cols, 2.3 * nrows), dpi=dpi,
                             sharex=True, squeeze=False)  # fmt: skip
    colours = {"X": "#c8102e", "Y": "#2a9d3a", "Z": "#1f5fbf"}
    try:
        for a, (joint, rotational) in zip(axes.flat, keys, strict=False):
            for k in groups[(joint, rotational)]:
                chan = labels[k][1]
                colour = colours.get(chan[:1], "#444444")
                a.plot(t, values[:, k], color=colour, linewidth=1.2, label=chan or "value")
                lo, hi = lim[k]
                if np.isfinite(lo) and np.isfinite(hi):
                    a.axhspan(lo, hi, color=colour, alpha=0.13, linewidth=0, zorder=0)
            a.set_title(joint if rotational else f"{joint} position", fontsize=9)
            a.set_ylabel("degrees" if rotational else "position", fontsize=8)
            a.tick_params(labelsize=7)
            a.grid(True, linewidth=0.3, alpha=0.5)
            shown = values[:, groups[(joint, rotational)]]
            if np.isfinite(shown).any() and np.nanmax(shown) - np.nanmin(shown) < 1e-6:
                mid = float(np.nanmean(shown))  # a constant channel: a readable +-1 range
                a.set_ylim(mid - 1.0, mid + 1.0)
        for a in axes.flat[len(keys) :]:
            a.set_axis_off()
        for a in axes[-1]:
            a.set_xlabel("time (s)", fontsize=8)
        for c in range(cols):  # the bottom panel of a column may be empty: label the last used
            used = [r for r in range(nrows) if r * cols + c < len(keys)]
            if used:
                axes[used[-1], c].xaxis.set_tick_params(labelbottom=True)
                axes[used[-1], c].set_xlabel("time (s)", fontsize=8)
        from matplotlib.lines import Line2D

        chans = sorted({c for _, c in labels}, key=lambda c: (not is_rotation(c), c))
        handles = [Line2D([], [], color=colours.get(c[:1], "#444444"), label=c) for c in chans]
        if any(np.isfinite(lim).all(axis=1)):
            from matplotlib.patches import Patch

            handles.append(Patch(color="#888888", alpha=0.3, label="limits"))
        fig.tight_layout(rect=(0, 0, 1, 1 - 0.35 / (2.3 * nrows)))
        fig.legend(handles=handles, loc="upper center", ncol=len(handles), fontsize=8,
                   frameon=False)  # fmt: skip
        _save_png(fig, out_png)
    finally:
        plt.close(fig)
    return Path(out_png)


def plot_methods(
    curves: Mapping[str, np.ndarray],
    labels: Sequence,
    out_png,
    *,
    rate: float,
    truth=None,
    columns: int = 3,
    dpi: int = 110,
) -> Path:
    """The same channels fitted by several methods: one panel per channel, one curve per method
    (``curves``: method name -> (frames, k) values, degrees for rotations), the truth dashed
    black when given ((frames, k)). ``labels`` as for ``plot_angles``."""
    labels = [_label(x) for x in labels]
    rate = _check_rate(rate)
    arrays = {name: np.asarray(v, dtype=float) for name, v in curves.items()}
    if truth is not None:
        truth = np.asarray(truth, dtype=float)
    for name, v in [*arrays.items(), *([("truth", truth)] if truth is not None else [])]:
        if v.ndim != 2 or v.shape[1] != len(labels):
            raise IkfitError(
                f"{name}: curves must be (frames, {len(labels)} labels), got {v.shape}"
            )
    if not arrays:
        raise IkfitError("no method curves to plot")
    plt = _pyplot()
    cols = max(1, min(int(columns), len(labels)))
    nrows = math.ceil(len(labels) / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(3.6 * cols, 2.4 * nrows), dpi=dpi,
                             squeeze=False)  # fmt: skip
    palette = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    try:
        for k, (a, (joint, chan)) in enumerate(zip(axes.flat, labels, strict=False)):
            for i, (name, v) in enumerate(arrays.items()):
                t = np.arange(v.shape[0]) / rate
                a.plot(t, v[:, k], color=palette[i % len(palette)], linewidth=1.1, label=name)
            if truth is not None:
                a.plot(np.arange(truth.shape[0]) / rate, truth[:, k], color="black",
                       linewidth=1.0, linestyle="--", label="truth")  # fmt: skip
            a.set_title(f"{joint} {chan}", fontsize=9)
            a.set_ylabel("degrees" if is_rotation(chan) else "position", fontsize=8)
            a.set_xlabel("time (s)", fontsize=8)
            a.tick_params(labelsize=7)
            a.grid(True, linewidth=0.3, alpha=0.5)
        for a in axes.flat[len(labels) :]:
            a.set_axis_off()
        handles, names = axes.flat[0].get_legend_handles_labels()
        fig.tight_layout(rect=(0, 0, 1, 1 - 0.35 / (2.4 * nrows)))
        fig.legend(handles, names, loc="upper center", ncol=len(names), fontsize=8,
                   frameon=False)  # fmt: skip
        _save_png(fig, out_png)
    finally:
        plt.close(fig)
    return Path(out_png)


def _marker_names(names, count: int) -> list[str]:
    names = [str(x) for x in names]
    if len(names) != count:
        raise IkfitError(f"{count} markers but {len(names)} names")
    return names


def plot_residuals(residual_mm, names: Sequence[str], out_png, *, rate: float, dpi: int = 110):
    """Marker residuals (fitted model marker to measured marker, mm): a frames x markers map
    over time (gaps grey), and each marker's RMS and maximum."""
    res = np.asarray(residual_mm, dtype=float)
    if res.ndim != 2:
        raise IkfitError(f"residuals must be (frames, markers), got {res.shape}")
    names = _marker_names(names, res.shape[1])
    rate = _check_rate(rate)
    plt = _pyplot()
    m = res.shape[1]
    h = max(3.0, 0.22 * m + 1.4)
    fig, (a_map, a_bar) = plt.subplots(1, 2, figsize=(11, h), dpi=dpi, sharey=True,
                                       gridspec_kw={"width_ratios": [3.2, 1]})  # fmt: skip
    try:
        cmap = plt.get_cmap("viridis").copy()
        cmap.set_bad("#cccccc")
        vmax = float(np.nanpercentile(res, 99)) if np.isfinite(res).any() else 1.0
        t_end = res.shape[0] / rate
        img = a_map.imshow(np.ma.masked_invalid(res.T), aspect="auto", cmap=cmap,
                           interpolation="nearest", vmin=0.0, vmax=max(vmax, 1e-9),
                           extent=(0.0, t_end, m - 0.5, -0.5))  # fmt: skip
        a_map.set_yticks(range(m), names, fontsize=7)
        a_map.set_xlabel("time (s)")
        a_map.set_title("residual per marker and frame (grey: gap)", fontsize=9)
        fig.colorbar(img, ax=a_map, label="mm", pad=0.01, fraction=0.04)
        with np.errstate(invalid="ignore"), contextlib.suppress(RuntimeWarning):
            import warnings

            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                rms = np.sqrt(np.nanmean(res**2, axis=0))
                mx = np.nanmax(res, axis=0)
        y = np.arange(m)
        a_bar.barh(y - 0.2, mx, height=0.4, color="#f0a35e", label="max")
        a_bar.barh(y + 0.2, rms, height=0.4, color="#3b6fb6", label="RMS")
        a_bar.set_xlabel("mm")
        a_bar.set_title("per marker", fontsize=9)
        a_bar.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2,
                     frameon=False)  # fmt: skip
        a_bar.grid(True, axis="x", linewidth=0.3, alpha=0.5)
        fig.tight_layout()
        _save_png(fig, out_png)
    finally:
        plt.close(fig)
    return Path(out_png)


def plot_gaps(valid, names: Sequence[str], out_png, *, rate: float, dpi: int = 110):
    """Where each marker was seen (light) and missing (red) over time, with the share seen."""
    ok = np.asarray(valid, dtype=bool)
    if ok.ndim != 2:
        raise IkfitError(f"valid must be (frames, markers), got {ok.shape}")
    names = _marker_names(names, ok.shape[1])
    rate = _check_rate(rate)
    plt = _pyplot()
    from matplotlib.colors import ListedColormap

    m = ok.shape[1]
    fig, ax = plt.subplots(figsize=(10, max(2.2, 0.22 * m + 1.2)), dpi=dpi)
    try:
        t_end = ok.shape[0] / rate
        ax.imshow(~ok.T, aspect="auto", interpolation="nearest",
                  cmap=ListedColormap(["#dde8f3", "#d62828"]), vmin=0, vmax=1,
                  extent=(0.0, t_end, m - 0.5, -0.5))  # fmt: skip
        share = 100.0 * ok.mean(axis=0) if ok.shape[0] else np.zeros(m)
        ax.set_yticks(range(m), [f"{n} ({s:.1f}%)" for n, s in zip(names, share, strict=True)],
                      fontsize=7)  # fmt: skip
        ax.set_xlabel("time (s)")
        missing = int((~ok).sum())
        ax.set_title(f"marker gaps (red): {missing} of {ok.size} marker-frames missing", fontsize=9)
        fig.tight_layout()
        _save_png(fig, out_png)
    finally:
        plt.close(fig)
    return Path(out_png)
