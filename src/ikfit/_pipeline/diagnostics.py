"""The verdict on a fit: why it cannot be trusted (a unit error, an RMS no matching marker set
leaves, frames not converged or far off, a marker far from its place in most frames), what a
user should check although the fit stands (a marker far off in a stretch of frames), and the
seed paper's two problems (legs that intersect, abnormal rotations) measured on the motion."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np

from .._errors import IkfitError
from .._fit.result import FRAME_BLOCK, FitResult
from .._kinematics import model_markers_batch
from .._markers import MarkerData
from .._metrics import abnormal_rotations, find_legs, leg_intersections
from .._skeleton import Skeleton
from .._units import METRES_PER_UNIT, unit_scale
from .inputs import Prepared, few

# A fit of a marker set that matches its capture leaves a few mm to a few tens of mm (skin
# markers on a nominal, unscaled skeleton: up to ~40 mm on the real captures of the tests). Far
# beyond that, or markers that span a very different size from the skeleton, the output is
# garbage with a cause a user can fix: the unit, the marker-to-joint table, the preset.
IMPLAUSIBLE_RMS_MM = 60.0
PLAUSIBLE_SCALE = (0.5, 2.0)  # measured marker spread / the skeleton's, at rest
_SCALE_FRAMES = 200  # frames sampled for the spread


def marker_scale(prepared: Prepared) -> float:
    """How many times larger the measured markers spread than the skeleton's markers at rest
    (median over marker pairs of the median measured distance over their rest distance); NaN
    with fewer than two markers seen together."""
    model = prepared.model
    rest = model_markers_batch(model, model.skeleton.zero_frame()[None])[0]
    pos = prepared.positions
    if pos.shape[1] < 2:
        return float("nan")
    pos = np.asarray(pos[np.unique(np.linspace(0, len(pos) - 1, _SCALE_FRAMES).astype(int))], float)
    d0 = np.linalg.norm(rest[:, None] - rest[None], axis=-1)
    with warnings.catch_warnings(), np.errstate(invalid="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)  # pairs never seen together: NaN
        d = np.nanmedian(np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1), axis=0)
        pairs = np.triu(d0 > 0.05 * d0.max(), 1) & np.isfinite(d)
        return float(np.median(d[pairs] / d0[pairs])) if pairs.any() else float("nan")


def unit_mismatch(prepared: Prepared) -> bool:
    """The markers span a size unlike the skeleton's (``PLAUSIBLE_SCALE``): a unit error."""
    scale = marker_scale(prepared)
    return bool(np.isfinite(scale) and not PLAUSIBLE_SCALE[0] <= scale <= PLAUSIBLE_SCALE[1])


def plausibility_warning(prepared: Prepared, result: FitResult, data: MarkerData) -> str | None:
    """One line naming the likely cause when the fit cannot be right, else None: markers that
    span a size unlike the skeleton's (the file's unit is wrong; the unit that would fit is
    named), or an RMS no matching marker set leaves (markers on the wrong joints, wrong preset)."""
    rms = result.rms_mm()
    where = f"{data.source}: " if data.source else ""
    scale = marker_scale(prepared)
    lo, hi = PLAUSIBLE_SCALE
    if np.isfinite(scale) and not lo <= scale <= hi:
        said = "as assumed" if data.meta.get("unit_assumed") else "as the file says"
        guess = min(METRES_PER_UNIT, key=lambda u: abs(np.log(scale / unit_scale(data.unit, u))))
        fits = abs(np.log(scale / unit_scale(data.unit, guess))) < np.log(1.5)
        cause = (
            f"the coordinates look like {guess}, not {data.unit} {said} (set [input] unit "
            "or fix the file's unit)"
            if fits and guess != data.unit
            else "check the file's unit and the skeleton's"
        )
        return (
            f"{where}the markers span {scale:.3g} times the skeleton's size: {cause}; "
            f"fit RMS {rms:.0f} mm, the output is likely garbage"
        )
    if np.isfinite(rms) and rms > IMPLAUSIBLE_RMS_MM:
        worst = ", ".join(f"{n} {v:.0f} mm" for n, v in result.worst_markers(3))
        return (
            f"{where}fit RMS {rms:.0f} mm is implausible for a marker set that matches the "
            f"capture (expected under ~{IMPLAUSIBLE_RMS_MM:.0f} mm): markers on the wrong "
            f"joints or the wrong preset? worst: {worst}"
        )
    return None


NOT_CONVERGED_MAX = 0.05  # a fit with more of its fitted frames not converged is implausible
IMPLAUSIBLE_FRAMES_MAX = 0.05  # ... or with more frames whose RMS is beyond IMPLAUSIBLE_RMS_MM


def fit_problems(prepared: Prepared, result: FitResult, data: MarkerData,
                 off: list[MarkerOff] | None = None) -> tuple[str, ...]:  # fmt: skip
    """Why a fit cannot be trusted, one line each (empty: plausible): the markers' size against
    the skeleton's (a unit error), an RMS no matching marker set leaves, more than
    ``NOT_CONVERGED_MAX`` of the fitted frames not converged (after their retries), more than
    ``IMPLAUSIBLE_FRAMES_MAX`` of them fitting worse than ``IMPLAUSIBLE_RMS_MM``, or no frame
    with the markers a pose needs."""
    out = []
    message = plausibility_warning(prepared, result, data)
    if message:
        out.append(message)
    where = f"{data.source}: " if data.source else ""
    fitted = np.ones(result.n_frames, bool) if result.sparse is None else ~result.sparse
    n_fit = int(fitted.sum())
    if n_fit == 0:
        out.append(f"{where}no frame has the 3 markers a pose needs; nothing was fitted")
        return tuple(out)
    bad = np.flatnonzero(fitted & ~result.converged)
    if bad.size > NOT_CONVERGED_MAX * n_fit:
        out.append(f"{where}{bad.size} of {n_fit} fitted frames did not converge (first: "
                   f"{few(bad.tolist(), 6)}), after retries from a fresh start")  # fmt: skip
    fr = result.frame_rms_mm()
    high = np.flatnonzero(fitted & (np.nan_to_num(fr) > IMPLAUSIBLE_RMS_MM))
    if high.size > IMPLAUSIBLE_FRAMES_MAX * n_fit:
        k = high[np.argmax(fr[high])]
        out.append(f"{where}{high.size} of {n_fit} fitted frames are over "
                   f"{IMPLAUSIBLE_RMS_MM:.0f} mm RMS (worst {fr[k]:.0f} mm, frame {k})")  # fmt: skip
    misplaced = [m for m in (markers_off(result) if off is None else off) if m.misplaced]
    if misplaced:
        its = "its" if len(misplaced) == 1 else "their"
        out.append(f"{where}{_listed(misplaced, far=True)} from {its} place on the model in most "
                   "frames where seen, far beyond skin motion or a misplaced offset: a wrong "
                   "label, or a marker on the wrong joint?")  # fmt: skip
    return tuple(out)


# One marker far off leaves a trial's RMS plausible (a thigh marker labelled as the shank's, 250
# mm off, moved the 41-marker gait2354 walk's RMS from 17.8 to 47.8 mm, verdict "ok" until this
# check), so each marker is judged on its own too. Beyond WRONG_PLACE_MM in more than half the
# frames where it is seen, a marker is not where the config puts it (implausible: on the shared
# captures, with or without calibration, no marker's median exceeds 82 mm); beyond
# IMPLAUSIBLE_RMS_MM in more than IMPLAUSIBLE_FRAMES_MAX of them, at least OFF_FRAMES_MIN frames,
# the fit stands but the marker's segment may be in a wrong pose there (a thumb turned over for a
# stretch of frames), or the marker moves on its own: a check, said and listed, not a failure.
WRONG_PLACE_MM = 2.0 * IMPLAUSIBLE_RMS_MM
OFF_FRAMES_MIN = 3


@dataclasses.dataclass(frozen=True)
class MarkerOff:
    """A marker that the fit leaves beyond ``IMPLAUSIBLE_RMS_MM`` in more than
    ``IMPLAUSIBLE_FRAMES_MAX`` of the fitted frames where it is seen."""

    name: str
    seen: int  # fitted frames where the marker is present
    off: np.ndarray  # those frames where it is beyond IMPLAUSIBLE_RMS_MM
    far: int  # of them, beyond WRONG_PLACE_MM
    worst_mm: float
    worst_frame: int

    @property
    def misplaced(self) -> bool:
        """Beyond ``WRONG_PLACE_MM`` in more than half its frames: not where the config puts it."""
        return self.far > 0.5 * self.seen

    def describe(self, far: bool = False) -> str:
        """'R.Thigh.Front (151 of 151 frames from frame 0, worst 262 mm at frame 40)': the frames
        beyond ``WRONG_PLACE_MM`` (``far``) or ``IMPLAUSIBLE_RMS_MM``."""
        n = self.far if far else self.off.size
        return (f"{self.name} ({n} of {self.seen} frames from frame {self.off[0]}, worst "
                f"{self.worst_mm:.0f} mm at frame {self.worst_frame})")  # fmt: skip


def markers_off(result: FitResult) -> list[MarkerOff]:
    """The markers far from the model in more than ``IMPLAUSIBLE_FRAMES_MAX`` of the fitted
    frames where each is seen (held frames not counted), worst first; counted a block of frames
    at a time (no trial-sized temporaries)."""
    n = result.residual_mm.shape[1]
    fitted = np.ones(result.n_frames, bool) if result.sparse is None else ~result.sparse
    seen, far = np.zeros(n, int), np.zeros(n, int)
    off: list[list[np.ndarray]] = [[] for _ in range(n)]
    worst, at = np.full(n, -np.inf), np.zeros(n, int)
    for start in range(0, result.n_frames, FRAME_BLOCK):
        r = np.asarray(result.residual_mm[start : start + FRAME_BLOCK], float)
        r = np.where(fitted[start : start + len(r), None], r, np.nan)
        ok = np.isfinite(r)
        seen += ok.sum(axis=0)
        r = np.where(ok, r, -np.inf)
        far += (r > WRONG_PLACE_MM).sum(axis=0)
        for k in np.flatnonzero((r > IMPLAUSIBLE_RMS_MM).any(axis=0)):
            off[k].append(start + np.flatnonzero(r[:, k] > IMPLAUSIBLE_RMS_MM))
        top = r.argmax(axis=0)
        better = r.max(axis=0) > worst
        worst, at = np.where(better, r.max(axis=0), worst), np.where(better, start + top, at)
    out = []
    for k, name in enumerate(result.marker_names):
        frames = np.concatenate(off[k]) if off[k] else np.zeros(0, int)
        if frames.size >= OFF_FRAMES_MIN and frames.size > IMPLAUSIBLE_FRAMES_MAX * seen[k]:
            out.append(MarkerOff(name, int(seen[k]), frames, int(far[k]), float(worst[k]),
                                 int(at[k])))  # fmt: skip
    return sorted(out, key=lambda m: -m.off.size / m.seen)


def fit_checks(result: FitResult, data: MarkerData,
               off: list[MarkerOff] | None = None) -> tuple[str, ...]:  # fmt: skip
    """What a user should check although the fit is plausible, one line each (empty: nothing):
    markers the fit leaves beyond ``IMPLAUSIBLE_RMS_MM`` in a stretch of the frames where each
    is seen (more than ``IMPLAUSIBLE_FRAMES_MAX`` of them; a marker misplaced in most frames is
    one of ``fit_problems`` instead). ``off``: ``markers_off(result)`` where known already."""
    off = [m for m in (markers_off(result) if off is None else off) if not m.misplaced]
    if not off:
        return ()
    where = f"{data.source}: " if data.source else ""
    them, its = ("it", "its segment") if len(off) == 1 else ("them", "their segments")
    return (f"{where}{_listed(off)} from the model: the fit does not follow {them} there ({its} "
            "in a wrong pose, or the marker moving on the skin or mislabelled); look at those "
            "frames",)  # fmt: skip


def _listed(markers: list[MarkerOff], far: bool = False, shown: int = 4) -> str:
    """'marker R.Thigh.Front (151 of 151 frames from frame 0, worst 262 mm at frame 40) is over
    120 mm' (``far``: beyond ``WRONG_PLACE_MM``, else ``IMPLAUSIBLE_RMS_MM``)."""
    names = ", ".join(m.describe(far) for m in markers[:shown])
    more = f" and {len(markers) - shown} more" if len(markers) > shown else ""
    verb = "is" if len(markers) == 1 else "are"
    mm = WRONG_PLACE_MM if far else IMPLAUSIBLE_RMS_MM
    return f"marker{'s' if len(markers) > 1 else ''} {names}{more} {verb} over {mm:.0f} mm"


def measure_problems(skeleton: Skeleton, channels: np.ndarray, limits: dict):
    """The seed paper's two problems on a motion: (LegReport or None where the skeleton has no
    recognisable legs, RotationReport: jumps > 30 degrees between frames, limits left)."""
    try:
        find_legs(skeleton)
        legs = leg_intersections(skeleton, channels)
    except IkfitError:
        legs = None
    return legs, abnormal_rotations(skeleton, channels, limits=limits)
