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
    # (frames,) bool: fewer than MIN_MARKERS markers, the pose held (not fitted, not converged)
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

    def rms_mm(self) -> float:
        """Root mean square of every present marker residual over the trial, in mm."""
        r = self.residual_mm[np.isfinite(self.residual_mm)]
        return float(np.sqrt(np.mean(r**2))) if r.size else float("nan")

    def max_mm(self) -> float:
        r = self.residual_mm[np.isfinite(self.residual_mm)]
        return float(r.max()) if r.size else float("nan")

    def frame_rms_mm(self) -> np.ndarray:
        """(frames,) RMS over the markers present in each frame (NaN where none)."""
        r = self.residual_mm
        n = np.isfinite(r).sum(axis=1)
        s = np.nansum(r**2, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(n > 0, np.sqrt(s / np.maximum(n, 1)), np.nan)

    def marker_rms_mm(self) -> dict[str, float]:
        out = {}
        for k, name in enumerate(self.marker_names):
            r = self.residual_mm[:, k]
            r = r[np.isfinite(r)]
            out[name] = float(np.sqrt(np.mean(r**2))) if r.size else float("nan")
        return out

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


def residual_mm(model_markers: np.ndarray, measured: np.ndarray, to_mm: float) -> np.ndarray:
    """(..., markers) distance of each model marker from its measured one, in mm (``to_mm``:
    the skeleton's unit in mm); NaN where the measured marker is missing. ``FitResult``'s
    residuals, however the channels were found."""
    dist = np.linalg.norm(model_markers - measured, axis=-1) * to_mm
    return np.where(np.isfinite(measured).all(axis=-1), dist, np.nan)
