"""What a fit returns: ``FitResult``, per-frame numpy arrays, and the summaries read off it
(RMS, worst markers, limit hits)."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from .._kinematics import MarkerModel, model_markers_batch


@dataclasses.dataclass(frozen=True, eq=False)
class FitResult:
    """Per-frame output of a fit (numpy). Lengths in the skeleton's unit unless named ``_mm``."""

    model: MarkerModel
    # the fit's own precision: float32 from the default scan (its answers hold no more digits)
    channels: np.ndarray  # (frames, channels) BVH channel values
    residual_mm: np.ndarray  # (frames, markers) distance model-measured in mm; NaN where missing
    converged: np.ndarray  # (frames,) bool: optimistix reported success within max_steps
    steps: np.ndarray  # (frames,) solver steps taken
    free: np.ndarray  # indices of the fitted channels
    method: str = "lm"  # how it was solved: "lm+cauchy"; run() prefixes the method, "robust/..."
    at_limit: np.ndarray | None = None  # (frames, channels) bool: on a joint limit
    retried: np.ndarray | None = None  # frames solved again from a fresh start (not converged)
    seconds: float = 0.0  # wall time of the fit, compilation included
    compile_seconds: float = 0.0  # of them, making the scan's program ready (not running it)
    # frames/s of the chunks after the first (compiled; None for a trial of one chunk, whose
    # first call compiles and runs the whole scan, inseparably)
    steady_fps: float | None = None
    # (frames,) bool: fewer than MIN_MARKERS markers, not fitted (the pose interpolated, not
    # converged)
    sparse: np.ndarray | None = None

    @functools.cached_property
    def model_markers(self) -> np.ndarray:
        """(frames, markers, 3) the model's markers in the fitted poses, skeleton units, BVH axes
        (float64). Computed from ``channels`` when first asked, not held by every fit: a long
        trial's would be 12 bytes a marker a frame that the summary never reads."""
        return model_markers_batch(self.model, self.channels)

    @property
    def marker_names(self) -> tuple[str, ...]:
        return self.model.names

    @property
    def n_frames(self) -> int:
        return self.channels.shape[0]

    @property
    def fitted(self) -> np.ndarray:
        """(frames,) bool: the frames fitted, not held for want of markers (``sparse``)."""
        return np.ones(self.n_frames, bool) if self.sparse is None else ~np.asarray(self.sparse)

    def _square_sums(self) -> tuple[np.ndarray, np.ndarray]:
        """(markers,) sums of the squared residuals present (float64) and their counts, taken
        a block of frames at a time: no trial-sized temporaries on long captures."""
        n = self.residual_mm.shape[1]
        total, count = np.zeros(n), np.zeros(n, dtype=int)
        for r in frame_blocks(self.residual_mm):
            ok = np.isfinite(r)
            total += np.square(np.where(ok, r, 0.0), dtype=float).sum(axis=0)
            count += ok.sum(axis=0)
        return total, count

    def rms_mm(self) -> float:
        """Root mean square of every present marker residual over the trial, in mm."""
        total, count = self._square_sums()
        return float(np.sqrt(total.sum() / count.sum())) if count.sum() else float("nan")

    def max_mm(self) -> float:
        peaks = [np.nanmax(r, initial=-np.inf) for r in frame_blocks(self.residual_mm)]
        peak = float(max(peaks, default=-np.inf))
        return peak if np.isfinite(peak) else float("nan")

    def frame_rms_mm(self) -> np.ndarray:
        """(frames,) RMS over the markers present in each frame (NaN where none)."""
        out = np.empty(self.n_frames)
        start = 0
        for r in frame_blocks(self.residual_mm):
            n = np.isfinite(r).sum(axis=1)
            s = np.nansum(np.square(r, dtype=float), axis=1)
            with np.errstate(invalid="ignore", divide="ignore"):
                out[start : start + len(r)] = np.where(n > 0, np.sqrt(s / np.maximum(n, 1)), np.nan)
            start += len(r)
        return out

    def marker_rms_mm(self) -> dict[str, float]:
        total, count = self._square_sums()
        with np.errstate(invalid="ignore", divide="ignore"):
            rms = np.where(count > 0, np.sqrt(total / np.maximum(count, 1)), np.nan)
        return {name: float(v) for name, v in zip(self.marker_names, rms, strict=True)}

    def limit_hits(self) -> list[tuple[str, str, np.ndarray]]:
        """(joint, channel, frames) for every channel on a joint limit in some frame."""
        if self.at_limit is None:
            return []
        labels = self.model.skeleton.channel_labels()
        return [(*labels[c], np.flatnonzero(self.at_limit[:, c]))
                for c in np.flatnonzero(self.at_limit.any(axis=0))]  # fmt: skip

    def worst_markers(self, n: int = 3) -> list[tuple[str, float]]:
        items = [(k, v) for k, v in self.marker_rms_mm().items() if np.isfinite(v)]
        return sorted(items, key=lambda kv: -kv[1])[:n]


MIN_MARKERS = 3  # fewer markers than this in a frame: not fitted, the pose interpolated
FRAME_BLOCK = 8192  # frames a block for the whole-trial summaries


def frame_blocks(a: np.ndarray):
    for start in range(0, a.shape[0], FRAME_BLOCK):
        yield a[start : start + FRAME_BLOCK]


def residual_mm(model_markers: np.ndarray, measured: np.ndarray, to_mm: float) -> np.ndarray:
    """(..., markers) distance of each model marker from its measured one, in mm (``to_mm``:
    the skeleton's unit in mm); NaN where the measured marker is missing. ``FitResult``'s
    residuals, however the channels were found."""
    measured = np.asarray(measured, dtype=float)  # a chunk's: float32 prepared markers too
    dist = np.linalg.norm(model_markers - measured, axis=-1) * to_mm
    return np.where(np.isfinite(measured).all(axis=-1), dist, np.nan)
