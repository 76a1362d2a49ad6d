"""The verdict on a fit: why it cannot be trusted (a unit error, an RMS no matching marker set
leaves, frames not converged or far off, a marker far from its place in most frames), what a
user should check although the fit stands (a marker far off in a stretch of frames), and the
seed paper's two problems (legs that intersect, abnormal rotations) measured on the motion."""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Sequence

import numpy as np

from .._calibrate import FIGURE_RANGE
from .._errors import IkfitError
from .._fit.channels import channel_limits, locked_channels, marker_moves, unseen_frames
from .._fit.result import FRAME_BLOCK, MIN_MARKERS, FitResult, frame_blocks
from .._fk import world_transforms
from .._kinematics import MarkerModel, model_markers_batch
from .._markers import MarkerData
from .._metrics import abnormal_rotations, find_legs, leg_intersections
from .._rotations import DEG, kabsch
from .._skeleton import Skeleton, is_rotation
from .._units import METRES_PER_UNIT, unit_scale
from .inputs import Prepared, few

# A fit of a marker set that matches its capture leaves a few mm to a few tens of mm (skin
# markers on a nominal, unscaled skeleton: up to ~40 mm on the real captures of the tests). Far
# beyond that, or markers that span a very different size from the skeleton, the output is
# garbage with a cause a user can fix: the unit, the marker-to-joint table, the preset.
IMPLAUSIBLE_RMS_MM = 60.0
# measured marker spread / the skeleton's, at rest: a body calibration can scale to, else a unit
# error (a toddler to beyond any adult)
PLAUSIBLE_SCALE = FIGURE_RANGE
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


# A mirrored capture (left and right labels swapped throughout, or left-handed axes) has no
# right answer: the nominal pelvis and legs do not turn onto it, their mirror image does. Its
# signature is the pelvis's landmarks and the centroid of the legs' markers (the legs hang below
# the pelvis in any pose a gait lab records), aligned to the nominal model's at rest (scale
# free): on the shared captures 3-22 mm as labelled and 151-169 mm mirrored, and the reverse
# with their labels or an axis flipped (benchmarks/README.md).
MIRROR_RATIO = 0.5  # the mirror image fits in less than this share of the labelled residual
MIRROR_MIN_MM = 50.0  # ... and the labelled one is worse than this
_MIRROR_FRAMES = 50  # frames sampled, spread over the trial


def _aligned_rms(a: np.ndarray, b: np.ndarray) -> float:
    """RMS of ``a`` (n, 3) onto ``b`` after the best proper turn and uniform scale."""
    a0, b0 = a - a.mean(axis=0), b - b.mean(axis=0)
    a0 = a0 * np.sqrt((b0**2).sum() / max((a0**2).sum(), 1e-12))
    rot = np.asarray(kabsch(np, a0, b0, np.ones(len(a0)))[0])
    return float(np.sqrt(np.mean(np.sum((a0 @ rot.T - b0) ** 2, axis=1))))


def _pelvis_and_legs(model, markers) -> tuple[list[int], np.ndarray] | None:
    """``(pelvis, legs)``: the indices (in ``model.names``) of the markers on the pelvis with a
    known place (``markers``: the config's rows; those only named left out) and of those on the
    legs; None without legs, or with fewer than 3 such pelvis markers or no leg marker."""
    sk = model.skeleton
    try:
        legs = find_legs(sk)
    except IkfitError:
        return None
    hips = [sk.index(legs[side][0][0]) for side in ("left", "right")]
    pelvis = max(set(sk.ancestors(hips[0])) & set(sk.ancestors(hips[1])),
                 key=lambda i: len(sk.ancestors(i)), default=None)  # fmt: skip
    if pelvis is None:
        return None
    named = {m.name for m in markers if m.estimated}
    joints = np.asarray(model.joints)
    below = np.asarray(sk.descendant_matrix())[hips].any(axis=0)  # the legs' nodes
    below[hips] = True
    root = [k for k, n in enumerate(model.names) if joints[k] == pelvis and n not in named]
    leg = np.flatnonzero(below[joints])
    return None if len(root) < 3 or leg.size == 0 else (root, leg)


def _columns_swapped(names: Sequence[str], swap: tuple[str, str] | None) -> np.ndarray:
    """The marker columns in order, ``swap``'s two exchanged where given (labels traded)."""
    cols = np.arange(len(names))
    if swap is not None:
        i, j = (list(names).index(n) for n in swap)
        cols[i], cols[j] = j, i
    return cols


def mirror_fits(prepared: Prepared, markers,
                swap: tuple[str, str] | None = None) -> tuple[float, float, int] | None:  # fmt: skip
    """``(as labelled, mirrored, frames)``: the median RMS (mm) of the pelvis's markers with a
    known place (at least 3, ``markers``: the config's rows, those only named left out) and the
    centroid of the legs' markers aligned to the nominal model at rest (``_aligned_rms``), as
    they are and mirrored, over up to ``_MIRROR_FRAMES`` frames, with ``swap``'s two labels
    traded first where given; None without legs or with fewer pelvis markers."""
    model = prepared.model
    parts = _pelvis_and_legs(model, markers)
    if parts is None:
        return None
    root, leg = parts
    sk = model.skeleton
    rest = model_markers_batch(model, sk.zero_frame()[None])[0]
    pos = prepared.positions
    cols = _columns_swapped(model.names, swap)
    flip = np.array([-1.0, 1.0, 1.0])
    fits = []
    for f in np.unique(np.linspace(0, len(pos) - 1, _MIRROR_FRAMES).astype(int)):
        at = np.asarray(pos[f], float)[cols]
        seen = np.isfinite(at).all(axis=1)
        r, g = [k for k in root if seen[k]], leg[seen[leg]]
        if len(r) < 3 or g.size == 0:
            continue
        a = np.vstack([at[r], at[g].mean(axis=0)])
        b = np.vstack([rest[r], rest[g].mean(axis=0)])
        fits.append((_aligned_rms(a, b), _aligned_rms(a * flip, b)))
    if not fits:
        return None
    mm = unit_scale(sk.unit, "mm")
    labelled, mirror = (float(np.median(x)) * mm for x in zip(*fits, strict=True))
    return labelled, mirror, len(fits)


def legs_on_their_sides(prepared: Prepared, markers, swap: tuple[str, str] | None = None) -> float:
    """The share of up to ``_MIRROR_FRAMES`` frames in which the left leg's markers (their
    centroid) lie left of the right leg's, and each on the side of the pelvis its leg hangs at
    rest, in the pelvis's frame, the pelvis's markers (with
    ``swap``'s two labels traded, where given) aligned to the nominal model at rest as in
    ``mirror_fits``; NaN where no frame sees both legs and three pelvis markers."""
    model = prepared.model
    parts = _pelvis_and_legs(model, markers)
    if parts is None:
        return float("nan")
    root, _ = parts
    sk = model.skeleton
    legs = find_legs(sk)
    hips = {side: sk.index(legs[side][0][0]) for side in ("left", "right")}
    below = np.asarray(sk.descendant_matrix())
    joints = np.asarray(model.joints)
    side = {k: np.flatnonzero(below[h][joints]) for k, h in hips.items()}
    nodes = sk.rest_positions()
    lateral = nodes[hips["left"]] - nodes[hips["right"]]  # the model's right-to-left at rest
    rest = model_markers_batch(model, sk.zero_frame()[None])[0]
    cols = _columns_swapped(model.names, swap)
    pos = prepared.positions
    agree = []
    for f in np.unique(np.linspace(0, len(pos) - 1, _MIRROR_FRAMES).astype(int)):
        at = np.asarray(pos[f], float)[cols]
        seen = np.isfinite(at).all(axis=1)
        r = [k for k in root if seen[k]]
        lr = [g[seen[g]] for g in (side["left"], side["right"])]
        if len(r) < 3 or not all(g.size for g in lr):
            continue
        rot, ca, cb = kabsch(np, at[r], rest[r], np.ones(len(r)))
        left, right = (np.asarray(rot) @ (at[g].mean(axis=0) - ca) for g in lr)
        down = [rest[g].mean(axis=0) - cb for g in lr]  # where each leg hangs at rest
        agree.append(float((left - right) @ lateral) > 0.0
                     and float(left @ down[0]) > 0.0 and float(right @ down[1]) > 0.0)
    return float(np.mean(agree)) if agree else float("nan")


# The share of frames ``mirror_trades`` wants the legs on their sides in: 1.00 on the shared
# captures as read and with a pelvis pair traded back right; 0.30-0.70 with a wrong pair traded
# back, or with a mirrored capture's one pelvis pair (Helen Hayes, vicon370: the triangle of
# three pelvis landmarks fits after either).
LEGS_SIDES_SHARE = 0.8


def mirror_trades(prepared: Prepared, markers) -> list[tuple[str, str]]:
    """The pairs of pelvis markers whose labels, traded, make a capture found mirrored fit as
    labelled (``mirror_fits`` under ``MIRROR_MIN_MM`` and better than its mirror image) with
    its legs on their sides (``legs_on_their_sides`` beyond ``LEGS_SIDES_SHARE``), best first. Two of three
    pelvis landmarks traded are the triangle's mirror image (vicon370's LASI/SACR, Helen Hayes'
    RASI/LASI); a capture mirrored throughout has its legs' labels swapped too, and with one
    pelvis pair traded back its left leg lies right of its right."""
    parts = _pelvis_and_legs(prepared.model, markers)
    if parts is None:
        return []
    names = [prepared.model.names[k] for k in parts[0]]
    out = {}
    for k, a in enumerate(names):
        for b in names[k + 1:]:
            fits = mirror_fits(prepared, markers, swap=(a, b))
            if fits is not None and fits[0] < min(MIRROR_MIN_MM, fits[1]) \
                    and legs_on_their_sides(prepared, markers, swap=(a, b)) > LEGS_SIDES_SHARE:  # fmt: skip
                out[(a, b)] = fits[0]
    return sorted(out, key=out.get)


def mirror_problem(prepared: Prepared, markers, data: MarkerData) -> str | None:
    """One line when the capture is the mirror image of the model (``mirror_fits``: the mirror
    image fits in less than ``MIRROR_RATIO`` of the labelled residual, itself beyond
    ``MIRROR_MIN_MM``), else None."""
    fits = mirror_fits(prepared, markers)
    if fits is None:
        return None
    labelled, mirror, frames = fits
    if not (labelled > MIRROR_MIN_MM and mirror < MIRROR_RATIO * labelled):
        return None
    where = f"{data.source}: " if data.source else ""
    return (f"{where}the capture is mirrored: its pelvis and legs match the model's mirror image "
            f"({mirror:.0f} mm, as labelled {labelled:.0f} mm; median of {frames} frames): its "
            "left and right labels are swapped throughout, or its axes are left-handed; relabel "
            "the sides or flip one axis")  # fmt: skip


NOT_CONVERGED_MAX = 0.05  # a fit with more of its fitted frames not converged is implausible
IMPLAUSIBLE_FRAMES_MAX = 0.05  # ... or with more frames whose RMS is beyond IMPLAUSIBLE_RMS_MM


def fit_problems(prepared: Prepared, result: FitResult, data: MarkerData,
                 off: list[MarkerOff] | None = None, mirrored: str | None = None
                 ) -> tuple[str, ...]:  # fmt: skip
    """Why a fit cannot be trusted, one line each (empty: plausible): the markers' size against
    the skeleton's (a unit error), an RMS no matching marker set leaves, more than
    ``NOT_CONVERGED_MAX`` of the fitted frames not converged (after their retries), more than
    ``IMPLAUSIBLE_FRAMES_MAX`` of them fitting worse than ``IMPLAUSIBLE_RMS_MM``, or no frame
    with the markers a pose needs; ``mirrored`` (``mirror_problem``'s line, judged on the
    nominal model before calibration) first."""
    out = [mirrored] if mirrored else []
    message = plausibility_warning(prepared, result, data)
    if message:
        out.append(message)
    where = f"{data.source}: " if data.source else ""
    first = data.first_frame  # frames are said by the file's numbers (fit frame 0 is its first)
    fitted = result.fitted
    n_fit = int(fitted.sum())
    if n_fit == 0:
        out.append(f"{where}no frame has the 3 markers a pose needs; nothing was fitted")
        return tuple(out)
    bad = np.flatnonzero(fitted & ~result.converged)
    if bad.size > NOT_CONVERGED_MAX * n_fit:
        out.append(f"{where}{bad.size} of {n_fit} fitted frames did not converge (first: "
                   f"{few((first + bad).tolist(), 6)}), after retries from a fresh "
                   "start")  # fmt: skip
    fr = result.frame_rms_mm()
    high = np.flatnonzero(fitted & (np.nan_to_num(fr) > IMPLAUSIBLE_RMS_MM))
    if high.size > IMPLAUSIBLE_FRAMES_MAX * n_fit:
        k = high[np.argmax(fr[high])]
        out.append(f"{where}{high.size} of {n_fit} fitted frames are over "
                   f"{IMPLAUSIBLE_RMS_MM:.0f} mm RMS (worst {fr[k]:.0f} mm, "
                   f"frame {first + k})")  # fmt: skip
    misplaced = [m for m in (markers_off(result) if off is None else off) if m.misplaced]
    if misplaced:
        its = "its" if len(misplaced) == 1 else "their"
        out.append(f"{where}{_listed(misplaced, first, far=True)} from {its} place on the model "
                   "in most frames where seen, far beyond skin motion or a misplaced offset: a "
                   "wrong label, or a marker on the wrong joint?")  # fmt: skip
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

    def describe(self, first: int = 0, far: bool = False) -> str:
        """'R.Thigh.Front (151 of 151 frames from frame 1, worst 262 mm at frame 41)': the frames
        beyond ``WRONG_PLACE_MM`` (``far``) or ``IMPLAUSIBLE_RMS_MM``, numbered from ``first``
        (the file's number of the fit's frame 0)."""
        n = self.far if far else self.off.size
        return (f"{self.name} ({n} of {self.seen} frames from frame {first + self.off[0]}, "
                f"worst {self.worst_mm:.0f} mm at frame {first + self.worst_frame})")  # fmt: skip


def markers_off(result: FitResult) -> list[MarkerOff]:
    """The markers far from the model in more than ``IMPLAUSIBLE_FRAMES_MAX`` of the fitted
    frames where each is seen (held frames not counted), worst first; counted a block of frames
    at a time (no trial-sized temporaries)."""
    n = result.residual_mm.shape[1]
    fitted = result.fitted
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


# A marker that fits far worse than the trial's others over the whole trial, not in a stretch
# of it (those are MarkerOff): its RMS beyond OUTLIER_RATIO x the median of the markers' RMS and
# beyond OUTLIER_MM. Two labels swapped for the whole trial on one segment or across a joint
# (LASI/LPSI, LTHI/LKNE, LANK/LTIB) are partly absorbed by calibrating the offsets on the trial:
# the run read "ok" at 8.5-31 mm RMS with neither marker named, the two 6.9-22.8x the median,
# 21-89 mm. traded_labels and FAR_PLACED_MM below name most trades more precisely; this is what
# they leave (Helen Hayes' LTHI/LKNE, a foot marker named as a shank cluster's). On the shared
# captures as read the worst marker is 1.9-3.1x the median (the gait2354 walk's Top.Head 6.3x,
# 37 mm, its head on a trunk without a neck, named by markers_off already). benchmarks/README.md,
# "Markers that fit far worse than the others". Judged where at least OUTLIER_MARKERS_MIN
# markers give the median.
OUTLIER_RATIO = 5.0
OUTLIER_MM = 20.0
OUTLIER_MARKERS_MIN = 6


def markers_outlying(result: FitResult,
                     skip: Sequence[str] = ()) -> tuple[list[tuple[str, float]], float]:  # fmt: skip
    """``([(marker, RMS mm)], median RMS mm)``: the markers (not in ``skip``) whose RMS over the
    trial is beyond ``OUTLIER_RATIO`` x the median of the markers' and beyond ``OUTLIER_MM``,
    worst first; none where fewer than ``OUTLIER_MARKERS_MIN`` markers have an RMS."""
    rms = {k: v for k, v in result.marker_rms_mm().items() if np.isfinite(v)}
    if len(rms) < OUTLIER_MARKERS_MIN:
        return [], float("nan")
    median = float(np.median(list(rms.values())))
    out = [(k, v) for k, v in rms.items()
           if k not in skip and v > max(OUTLIER_MM, OUTLIER_RATIO * median)]  # fmt: skip
    return sorted(out, key=lambda kv: -kv[1]), median


# Two labels traded for the whole trial, told apart from a marker placed elsewhere: at the fitted
# poses each marker runs nearer where the config puts the other (its nominal place, before
# calibration) than its own, by TRADE_RATIO at least, its own place beyond TRADE_MM, and each is
# the other's nearest. Calibration takes much of a trade up (LANK/LHEE: 2.6 and 6.9 mm RMS after
# it, so markers_outlying cannot see it; the ankle against Plug-in Gait's angles 5.9 deg RMS
# instead of 3.6), but it moves the two landmarks onto each other's places, not anywhere else.
# A marker placed differently by a lab (the gait2354 walk's R.Acromium, 61 mm) is near no other
# marker's place. Measured: benchmarks/README.md, "Markers that fit far worse than the others".
TRADE_RATIO = 0.5
TRADE_MM = 30.0
_TRADE_SAMPLE = 100  # fitted frames sampled, spread over the trial


@dataclasses.dataclass(frozen=True)
class Traded:
    """Two labels that look traded throughout (``traded_labels``): median distances, mm."""

    a: str
    b: str
    own_mm: tuple[float, float]  # each marker from its own nominal place
    other_mm: tuple[float, float]  # each from the other's

    def describe(self) -> str:
        return (f"{self.a} and {self.b} (each {max(self.other_mm):.0f} mm or less from the "
                f"other's place, {min(self.own_mm):.0f} mm or more from its own)")  # fmt: skip


def _spread_frames(fitted: np.ndarray, n: int) -> np.ndarray:
    """Up to ``n`` of the ``fitted`` frames, spread over the trial, in order."""
    frames = np.flatnonzero(fitted)
    if frames.size == 0:
        return frames
    return frames[np.unique(np.linspace(0, frames.size - 1, n).round().astype(int))]


def place_distances(result: FitResult, nominal,
                    positions: np.ndarray) -> tuple[list[str], np.ndarray]:  # fmt: skip
    """``(names, d)``: ``d[i, j]`` the median distance (mm) of marker ``names[i]`` as seen from
    where ``nominal`` (the config's marker rows before calibration; only those with a place: a
    marker only named has none) puts marker ``names[j]`` at the fitted poses; ``positions``
    the fitted markers (the skeleton's unit, NaN: not seen); on up to ``_TRADE_SAMPLE`` fitted
    frames. NaN: never seen there; ``([], empty)`` with fewer than two such markers."""
    model = result.model
    rows = {m.name: m for m in nominal if not m.estimated and m.joint in model.skeleton.names}
    keep = [k for k, n in enumerate(model.names) if n in rows]
    frames = _spread_frames(result.fitted, _TRADE_SAMPLE)
    if len(keep) < 2 or frames.size == 0:
        return [], np.zeros((0, 0))
    places = MarkerModel.build(model.skeleton, [rows[model.names[k]] for k in keep])
    at = model_markers_batch(places, np.asarray(result.channels[frames], float))  # (F, K, 3)
    seen = np.asarray(positions[frames][:, keep], float)  # (F, K, 3)
    dist = np.linalg.norm(seen[:, :, None] - at[:, None], axis=3)  # (F, measured, place)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a marker never seen there: NaN
        d = np.nanmedian(dist, axis=0) * unit_scale(model.skeleton.unit, "mm")
    return [model.names[k] for k in keep], d


def traded_labels(result: FitResult, nominal, positions: np.ndarray) -> list[Traded]:
    """The pairs of markers whose labels look traded for the whole trial (``TRADE_RATIO``,
    ``TRADE_MM``), by ``place_distances`` (its arguments)."""
    return _traded(*place_distances(result, nominal, positions))


def _traded(names: list[str], d: np.ndarray) -> list[Traded]:
    """``traded_labels`` from ``place_distances``' answer."""
    own = np.diag(d).copy()
    off = np.where(np.eye(len(names), dtype=bool), np.inf, np.nan_to_num(d, nan=np.inf))
    near = off.argmin(axis=1) if names else []
    out = []
    for i, j in enumerate(near):
        if i < j and near[j] == i and min(own[i], own[j]) > TRADE_MM \
                and off[i, j] < TRADE_RATIO * own[i] and off[j, i] < TRADE_RATIO * own[j]:  # fmt: skip
            out.append(Traded(names[i], names[j], (float(own[i]), float(own[j])),
                              (float(off[i, j]), float(off[j, i]))))  # fmt: skip
    return out


# A bony landmark calibration placed further than this from the config's place: palpation misses
# a bony point by a centimetre or two, a lab's own convention by up to ~60 mm (the gait2354
# walk's R.Acromium 61 mm, the Vicon static's RBAK 52, the largest on the shared captures; 48
# synthetic trials of bench_motions: 20 mm, 51 with three landmarks 50 mm further off). A toe
# traded with the heel or the ankle for the whole trial: LTOE 167-233 mm, the other 105
# (benchmarks/README.md, "Markers that fit far worse than the others"). Markers only named have
# no place to leave.
FAR_PLACED_MM = 100.0


# At most this many trades of labels are fitted back (``trades_to_try``): each is a whole run.
MAX_TRADE_TRIES = 3
# A landmark placed beyond BACK_IN_PLACE_MM but not FAR_PLACED_MM is tried only with a marker
# that, traded, would sit with it at most this much further from the two places than as
# labelled (the gain ``trades_to_try`` ranks by). A trade between neighbours leaves the landmark
# there (Helen Hayes' RANK/RHEE 71-81 mm, gain -96 to -88; full-body RWRA/RFIN 67-92 mm, gain
# 50-61, on bench_swaps' synthetic truth), where a lab's own placement is near no other
# marker's place (the gait2354 walk's R.Acromium 61 mm and L.Acromium 53: gain 400 at best).
NEAR_TRADE_GAIN_MM = 150.0
# Two landmarks on one segment that mirror each other about its axis (a wrist bar's WRA and WRB)
# traded throughout leave every marker near its place: the segment is fitted turned half a turn,
# which calibration cannot tell from the truth (the full-body static's LWRA/LWRB: 1.146 mm RMS
# against 1.140 as read, each 7-12 mm from its place), and the joint above holds at its limit
# (LeftElbow 100 % of the frames). A channel held so in more than this share of the fitted frames
# has the pairs of landmarks on one joint at or below it tried (``held_pairs``).
HELD_TRADE_SHARE = 0.5


def trades_to_try(result: FitResult, nominal, positions: np.ndarray,
                  moved_mm: dict[str, float] | None,
                  traded: Sequence[Traded]) -> list[tuple[tuple[str, str], ...]]:  # fmt: skip
    """The trades of labels worth fitting back, most likely first, each a tuple of pairs, at
    most ``MAX_TRADE_TRIES``; [] where nothing looks traded. The pairs ``traded_labels`` found
    (``traded``), all at once; else one pair a try, of a marker placed far or misplaced
    (``suspects``' first list; one that only fits badly, the gait2354 walk's head, is no sign of
    a trade) and any other, or of a landmark placed beyond ``BACK_IN_PLACE_MM`` and one that
    would gain less than ``NEAR_TRADE_GAIN_MM``; those first that traded would sit nearest their
    places at the fitted poses (``place_distances``: the sum of each's distance from the other's
    place less the sum of each's from its own). The fitted poses have met the trade part of
    the way (a toe traded with the heel turns the foot to meet them halfway; a hand turns to put a finger marker traded with a wrist marker near the
    wrist's place), so the right pair need not gain there, only rank high: the Vicon static's
    RFIN/RWRB ranks second, after RWRB and the wrist bar's other marker.
    Arguments as ``place_distances``', ``moved_mm`` as ``suspects``'."""
    if traded:
        return [tuple((t.a, t.b) for t in traded)]
    marked, _ = suspects(result, moved_mm)
    off = [k for k, mm in (moved_mm or {}).items()
           if BACK_IN_PLACE_MM < mm <= FAR_PLACED_MM and k not in marked]  # fmt: skip
    names, d = place_distances(result, nominal, positions)
    scored = {}
    for a in marked + off:
        if a not in names:
            continue
        i = names.index(a)
        for j, b in enumerate(names):
            gain = d[i, j] + d[j, i] - d[i, i] - d[j, j]
            if j != i and np.isfinite(gain) and (a in marked or gain < NEAR_TRADE_GAIN_MM):
                scored[tuple(sorted((a, b)))] = float(gain)
    pairs = sorted(scored, key=scored.get) + [p for p in held_pairs(result, nominal) if p not in scored]
    return [(p,) for p in pairs[:MAX_TRADE_TRIES]]


def held_pairs(result: FitResult, nominal) -> list[tuple[str, str]]:
    """The pairs of fitted landmarks (not ``tracking``, with a place in ``nominal``) on one joint
    at or below a channel held at its limit in more than ``HELD_TRADE_SHARE`` of the fitted
    frames, nearest places first (``HELD_TRADE_SHARE``'s note)."""
    sk = result.model.skeleton
    held = [sk.index(j) for j, _, share, _ in held_at_limits(result) if share > HELD_TRADE_SHARE]
    if not held:
        return []
    below = np.asarray(sk.descendant_matrix(), dtype=bool)[held].any(axis=0)
    rows = [m for m in nominal if not m.estimated and not m.tracking and m.joint in sk.names
            and m.name in result.model.names and below[sk.index(m.joint)]]  # fmt: skip
    apart = {(a.name, b.name) if a.name < b.name else (b.name, a.name):
             float(np.linalg.norm(np.subtract(a.offset, b.offset)))
             for k, a in enumerate(rows) for b in rows[k + 1:] if a.joint == b.joint}  # fmt: skip
    return sorted(apart, key=apart.get)


def suspects(result: FitResult, moved_mm: dict[str, float] | None) -> tuple[list[str], list[str]]:
    """``(marked, odd)``: the markers a label trade would explain, most likely first -- those
    calibration placed beyond ``FAR_PLACED_MM`` (``moved_mm``, ``Subject.moved_mm``) and those
    the fit leaves beyond ``WRONG_PLACE_MM`` in most frames (``MarkerOff.misplaced``) -- and
    those that fit far worse than the others (``markers_outlying``)."""
    far = [k for mm, k in sorted(((mm, k) for k, mm in (moved_mm or {}).items()
                                  if mm > FAR_PLACED_MM), reverse=True)]  # fmt: skip
    wrong = [m.name for m in sorted(markers_off(result), key=lambda m: -m.worst_mm)
             if m.misplaced and m.name not in far]  # fmt: skip
    return far + wrong, [k for k, _ in markers_outlying(result)[0]]


# A trade of labels traded back is the answer only where calibration then places each of its
# landmarks within this of the config's place: as far as a lab's own convention moves one (the
# gait2354 walk's R.Acromium 61 mm, the largest on the shared captures). Traded back right, the
# shared captures' landmarks land 2-42 mm from their places; a wrong trade back that lowered
# marker RMS (the Vicon static's RFIN/RWRB traded, RWRA/RWRB tried: 1.3 -> 1.2 mm) left RWRA
# 100 mm off.
BACK_IN_PLACE_MM = 60.0


def own_place_mm(result: FitResult, nominal, positions: np.ndarray) -> dict[str, float]:
    """Each marker's median distance (mm) from its own place before calibration, at the fitted
    poses (``place_distances``' diagonal; its arguments)."""
    names, d = place_distances(result, nominal, positions)
    return {n: float(d[k, k]) for k, n in enumerate(names)}


def explains_trade(result: FitResult, nominal, positions: np.ndarray,
                   moved_mm: dict[str, float] | None, names: Sequence[str],
                   before_mm: dict[str, float], before_held: Sequence = (),
                   before_far: Sequence[str] = ()) -> bool:  # fmt: skip
    """Whether a fit with ``names``' labels traded back leaves none of them looking traded
    (``traded_labels``, ``suspects``), places each landmark within ``BACK_IN_PLACE_MM`` of the
    config's place (``moved_mm``), sees them, together, nearer their places than the fit
    as labelled did (``own_place_mm``: ``before_mm`` that fit's), holds no channel at its
    limit that fit did not (``held_at_limits``: ``before_held`` that fit's), and places no
    landmark beyond ``FAR_PLACED_MM`` that fit did not (``before_far``: a mirrored capture with
    one pelvis pair traded back has its legs crossed, and calibration moves their landmarks
    110-163 mm to fit them). A marker calibration leaves
    free (a cluster's, a wand) has no ``moved_mm``: copied onto a free thigh marker, a shank
    marker's track fits it near the knee, and nothing but the places says that trade is wrong
    (the gait2354 walk's R.Thigh.Front carrying R.Shank.Upper's track, traded with R.Thigh.Rear:
    136 + 177 mm from their places, against 276 + 21 as labelled). Arguments as
    ``trades_to_try``'s."""
    marked, odd = suspects(result, moved_mm)
    dist = place_distances(result, nominal, positions)
    still = {n for t in _traded(*dist) for n in (t.a, t.b)}
    placed = {k for k, mm in (moved_mm or {}).items() if mm > BACK_IN_PLACE_MM}
    after = {n: float(dist[1][k, k]) for k, n in enumerate(dist[0])}  # own_place_mm
    nearer = sum(after.get(n, 0.0) for n in names) < sum(before_mm.get(n, 0.0) for n in names)
    was = {h[:2] for h in before_held}
    held = [h for h in held_at_limits(result) if h[:2] not in was]
    far = {k for k, mm in (moved_mm or {}).items() if mm > FAR_PLACED_MM} - set(before_far)
    return nearer and not held and not far \
        and not (still | set(marked) | set(odd) | placed) & set(names)  # fmt: skip


# A segment whose turn the markers barely determine. Its spread: the standard deviation of its
# world orientation (the largest, over the axes it may turn about) for MARKER_ERROR_MM of
# independent error on every marker coordinate, from the normal equations at the answer, the
# joint limits counted as what they are, a uniform prior over their range (a knee's twist held
# within +-30 deg is known to +-17 at worst). Segments that carry markers are judged, by their
# world orientation and not channel by channel: two joints at one place (CMU's LHipJoint and
# LeftHip) split a turn between them as they please, and the segment below is where it is all
# the same. A segment with a spread beyond SPREAD_DEG in more than SPREAD_FRAMES of the fitted
# frames is named: there its turn follows the limits and the frames before it more than the
# markers. Measured (benchmarks/README.md, "Motions it was not tuned on"): a nearly straight
# elbow leaves the upper arm's turn about its long axis to one lateral elbow marker, 20-35 deg in
# 50-100 % of the frames, 20-45 deg from the truth; with the elbow flexed 70-90 deg it is not
# named, nor on the shared lab captures.
MARKER_ERROR_MM = 10.0
SPREAD_DEG = 15.0
SPREAD_FRAMES = 0.25
_SPREAD_SAMPLE = 100  # fitted frames sampled, spread over the trial


@dataclasses.dataclass(frozen=True)
class Undetermined:
    """A segment (the node ``joint``, which carries markers) whose turn the markers barely
    determine: its median spread over the sampled frames (deg, for MARKER_ERROR_MM of marker
    error), the fraction of them beyond SPREAD_DEG, and whether the turn is about its bone."""

    joint: str
    spread_deg: float
    fraction: float
    about_bone: bool = False

    def describe(self) -> str:
        about = " about its bone" if self.about_bone else ""
        return (f"{self.joint}{about} (+-{self.spread_deg:.0f} deg, "
                f"{100 * self.fraction:.0f} % of frames)")  # fmt: skip


def undetermined_segments(result: FitResult, positions: np.ndarray, weights=None,
                          limits: dict | None = None) -> list[Undetermined]:  # fmt: skip
    """The segments carrying markers whose spread (``MARKER_ERROR_MM``, ``SPREAD_DEG``) is beyond
    ``SPREAD_DEG`` in more than ``SPREAD_FRAMES`` of up to ``_SPREAD_SAMPLE`` fitted frames,
    worst first: ``positions`` the fitted markers (NaN: not seen), ``weights`` theirs, ``limits``
    the fit's. Each frame's normal matrix sums ``w_m J_m^T J_m`` over the markers it sees
    (``marker_moves``: the closed-form Jacobian in numpy, nothing compiled), plus, for a limited
    channel, ``12 (e / range)^2``; a segment's orientation moves with the world axes ``A`` of
    the rotation channels at and above it, and its spread is ``e sqrt(largest eigenvalue of A
    N^-1 A^T)``."""
    model, free = result.model, np.asarray(result.free, dtype=int)
    sk = model.skeleton
    frames = _spread_frames(result.fitted, _SPREAD_SAMPLE)
    if free.size == 0 or frames.size == 0 or not model.joints:
        return []
    q = np.asarray(result.channels[frames], float)
    move = marker_moves(model, q, free) * unit_scale(sk.unit, "mm")  # (F, M, K, 3) mm per unit
    seen = np.isfinite(np.asarray(positions[frames], float)).all(axis=2)
    w = (np.ones(seen.shape[1]) if weights is None else np.asarray(weights, float))[None] * seen
    jw = (move * np.sqrt(w)[:, :, None, None]).transpose(0, 1, 3, 2).reshape(len(q), -1, free.size)
    normal = np.matmul(jw.transpose(0, 2, 1), jw)  # (F, K, K): sum over markers of w J^T J
    lower, upper = channel_limits(sk, limits or {})
    width = (upper - lower)[free]
    normal += np.diag(np.where(np.isfinite(width),
                               12.0 * (MARKER_ERROR_MM / np.maximum(width, 1e-9)) ** 2, 0.0))
    normal += 1e-9 * np.trace(normal, axis1=1, axis2=2).max() * np.eye(free.size)
    cov = np.linalg.inv(normal) * MARKER_ERROR_MM**2  # (F, K, K) unit^2
    rotations, _, axes, _ = world_transforms(sk, q)
    labels = sk.channel_labels()
    node_of = np.repeat(np.arange(sk.n_nodes), [len(c) for c in sk.channels])[free]
    rot = np.array([is_rotation(labels[c][1]) for c in free])
    above = sk.descendant_matrix()  # above[a, j]: node a is j or above it
    out = []
    for j in sorted(set(int(n) for n in model.joints)):
        k = np.flatnonzero(rot & above[node_of, j])
        if k.size == 0:
            continue
        a = axes[:, free[k]] * DEG  # (F, k, 3) rad per degree
        c = np.einsum("fkd,fkl,fle->fde", a, cov[:, k[:, None], k[None, :]], a)
        vals, vecs = np.linalg.eigh(c)
        spread = np.degrees(np.sqrt(np.maximum(vals[:, -1], 0.0)))
        beyond = float(np.mean(spread > SPREAD_DEG))
        if beyond <= SPREAD_FRAMES:
            continue
        kids = [i for i in sk.children(j) if np.linalg.norm(sk.offsets[i]) > 0]
        bone = False
        if len(kids) == 1:  # its bone: toward its one child (an End Site is a node too)
            d = np.einsum("fij,j->fi", rotations[:, j], np.asarray(sk.offsets[kids[0]], float))
            d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
            bone = bool(np.median(np.abs(np.sum(d * vecs[:, :, -1], axis=1))) > 0.9)
        out.append(Undetermined(sk.names[j], float(np.median(spread)), beyond, bone))
    return sorted(out, key=lambda u: -u.spread_deg)


# A channel on its joint limit in more than this share of the fitted frames (and at least
# HELD_FRAMES_MIN of them) is a check: the shared lab captures' defaults hold none there (0 %,
# benchmarks/README.md); a fit that leans on a limit that often is fighting its markers.
HELD_SHARE_MAX = 0.10
HELD_FRAMES_MIN = 10


def held_at_limits(result: FitResult) -> list[tuple[str, str, float, int]]:
    """(joint, channel, share of the fitted frames, first frame) of every channel on its joint
    limit in more than ``HELD_SHARE_MAX`` of the fitted frames, the most held first."""
    fitted = result.fitted
    n = max(int(fitted.sum()), 1)
    out = [(j, c, frames.size / n, int(frames[0])) for j, c, frames in result.limit_hits()
           if frames.size >= HELD_FRAMES_MIN and frames.size > HELD_SHARE_MAX * n]  # fmt: skip
    return sorted(out, key=lambda h: -h[2])


def unmeasured_joints(markers, prepared: Prepared, options) -> tuple[list[str], list[str]]:
    """``(joints, missing)``: the joints whose rotation no marker of the capture measures (none at
    or below them) although the config's ``markers`` would (the file lacks them all), or which
    are a leg's hip, knee or ankle (``find_legs``; a set placed by name lists only what the file
    has), and the config's markers at or below them that the file lacks. The fit holds those
    joints' free channels at rest (``free_channels``: a channel no marker moves is not varied),
    so their written angles are zeros, not data. Locked channels are left out (the config holds
    them)."""
    sk = prepared.model.skeleton
    desc = np.asarray(sk.descendant_matrix(), dtype=bool)
    owner = np.repeat(np.arange(sk.n_nodes), [len(c) for c in sk.channels])

    def seen(joints) -> np.ndarray:  # (channels,) a marker on or below the channel's joint
        j = np.asarray(list(joints), dtype=int)
        return desc[owner][:, j].any(axis=1) if j.size else np.zeros(len(owner), bool)

    rows = {m.name: sk.index(m.joint) for m in markers if m.joint in sk.names}
    wanted = seen(rows.values())
    try:
        legs = find_legs(sk)
        wanted |= np.isin(owner, [sk.index(n) for side in legs.values() for seg in side for n in seg])
    except IkfitError:
        pass
    lost = wanted & ~seen(prepared.model.joints)
    lost[locked_channels(prepared.model, options)] = False
    nodes = sorted(set(owner[lost].tolist()))
    gone = [n for n in prepared.missing if n in rows and desc[nodes, rows[n]].any()] if nodes else []
    return [sk.names[j] for j in nodes], gone


UNSEEN_RUN_S = 0.1  # a joint no marker sees for this long in a row is named (shorter: a gap fill)


@dataclasses.dataclass(frozen=True)
class Unseen:
    """A joint no marker on or below it sees in some fitted frames (``unseen_stretches``)."""

    joint: str | None  # None: the whole figure, frames with too few markers to fit at all
    frames: int  # fitted frames without a marker seen on or below the joint (None: not fitted)
    first: int  # the first of them
    longest_s: float  # the longest run of them, seconds

    def describe(self, first: int = 0) -> str:
        """Its frames numbered from ``first`` (the file's number of the fit's frame 0)."""
        where = f"{self.frames} frames from frame {first + self.first}"
        if self.joint is None:
            return f"{where} (the longest run {self.longest_s:.2f} s)"
        return f"{self.joint} ({where}, the longest {self.longest_s:.2f} s)"


def _longest_run(mask: np.ndarray) -> int:
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return int((np.flatnonzero(edges < 0) - np.flatnonzero(edges > 0)).max())


def unseen_stretches(result: FitResult, positions: np.ndarray, rate: float) -> list[Unseen]:
    """The joints whose free channels move no marker seen in a run of fitted frames of at least
    ``UNSEEN_RUN_S`` (``positions``: the fitted markers, NaN where not seen): their values there
    are interpolated from the frames that see them (the scan's ``finish``), not measured. A
    joint below one named for the same frames is not named again. First, as joint None, the
    frames not fitted at all (fewer than ``MIN_MARKERS`` markers: a subject out of the volume,
    every marker gone) where they run that long: the whole pose there is interpolated."""
    valid = (np.isfinite(b).all(axis=2) for b in frame_blocks(positions))
    fitted = result.fitted
    labels = result.model.skeleton.channel_labels()
    sk = result.model.skeleton
    out: list[Unseen] = []
    if not fitted.all() and (longest := _longest_run(~fitted)) / rate >= UNSEEN_RUN_S:
        out.append(Unseen(None, int((~fitted).sum()), int(np.argmin(fitted)), longest / rate))
    named: list[tuple[int, np.ndarray]] = []
    for cols, seen in unseen_frames(result.model.channel_mask(), valid, result.free):
        gap = fitted & ~seen
        if not gap.any():
            continue
        j = sk.index(labels[cols[0]][0])
        if any(a in sk.ancestors(j) and not (gap & ~g).any() for a, g in named):
            continue
        longest = _longest_run(gap)
        if longest / rate >= UNSEEN_RUN_S:
            named.append((j, gap))
            out.append(Unseen(sk.names[j], int(gap.sum()), int(np.argmax(gap)), longest / rate))
    return out


def fit_checks(result: FitResult, data: MarkerData, off: list[MarkerOff] | None = None,
               undetermined: list[Undetermined] | None = None, unmeasured: Sequence[str] = (),
               missing: Sequence[str] = (), unseen: Sequence[Unseen] = (),
               traded: Sequence[Traded] = (),
               moved_mm: dict[str, float] | None = None) -> tuple[str, ...]:  # fmt: skip
    """What a user should check although the fit is plausible, one line each (empty: nothing):
    markers the fit leaves beyond ``IMPLAUSIBLE_RMS_MM`` in a stretch of the frames where each
    is seen (more than ``IMPLAUSIBLE_FRAMES_MAX`` of them; a marker misplaced in most frames is
    one of ``fit_problems`` instead); labels traded for the whole trial (``traded``); landmarks
    calibration placed beyond ``FAR_PLACED_MM`` (``moved_mm``); markers that fit far worse than
    the others over the whole trial (``markers_outlying``), each marker in one of those three at
    most; channels held at a joint limit (``held_at_limits``); segments whose turn the markers
    barely determine. ``off``: ``markers_off(result)`` where known already.
    ``undetermined``: ``undetermined_segments``' answer, the segments whose turn the markers
    barely determine. ``unmeasured``, ``missing``: ``unmeasured_joints``' answer, joints written
    at rest for want of markers and the config's markers there that the file lacks.
    ``unseen``: ``unseen_stretches``' answer, joints no marker sees for a while. ``traded``:
    ``traded_labels``' answer, pairs whose labels look traded throughout. ``moved_mm``: how far
    calibration placed each landmark from the config's place (``Subject.moved_mm``), those
    beyond ``FAR_PLACED_MM`` said. Frames are said by the file's own numbers (``data.first_frame``
    is the fit's frame 0), as a lab's software shows them."""
    out = []
    where = f"{data.source}: " if data.source else ""
    first = data.first_frame  # frames are said by the file's numbers (fit frame 0 is its first)
    every = markers_off(result) if off is None else off
    off = [m for m in every if not m.misplaced]
    if off:
        them, its = ("it", "its segment") if len(off) == 1 else ("them", "their segments")
        out.append(f"{where}{_listed(off, first)} from the model: the fit does not follow "
                   f"{them} there ({its} in a wrong pose, or the marker moving on the skin or "
                   "mislabelled); look at those frames")  # fmt: skip
    if traded:
        pairs = "; ".join(t.describe() for t in traded)
        out.append(f"{where}labels traded for the whole trial? {pairs}, where the fit ran; "
                   "calibration took part of it up as a placement, but the angles near them "
                   "are not the subject's: check the labels")  # fmt: skip
    named = {n for t in traded for n in (t.a, t.b)} | {m.name for m in every}
    far = sorted(((mm, k) for k, mm in (moved_mm or {}).items()
                  if mm > FAR_PLACED_MM and k not in named), reverse=True)  # fmt: skip
    if far:
        shown = _and_more([f"{k} {mm:.0f} mm" for mm, k in far])
        out.append(f"{where}calibration placed landmark{'s' * (len(far) > 1)} {shown} "
                   "from the config's place, further than a bony point is missed: a label on "
                   "another marker (a toe and a heel traded), or a marker set up elsewhere than "
                   "the config says? The angles near them rest on where calibration put "
                   "them")  # fmt: skip
        named |= {k for _, k in far}
    outlying, median = markers_outlying(result, skip=sorted(named))  # each said once
    if outlying:
        shown = _and_more([f"{k} ({v:.0f} mm RMS)" for k, v in outlying])
        them = "it" if len(outlying) == 1 else "them"
        out.append(f"{where}marker{'s' * (len(outlying) > 1)} {shown} "
                   f"fit{'s' * (len(outlying) == 1)} far worse than the trial's other markers "
                   f"(median {median:.1f} mm RMS) over the whole trial: a label swapped with "
                   "another marker's throughout, a marker on another segment than the config "
                   f"puts it, or a part of the body the skeleton lacks; look at {them}")  # fmt: skip
    held = held_at_limits(result)
    if held:
        shown = _and_more([f"{j}:{c} ({100 * share:.0f} % of frames from frame {first + k})"
                           for j, c, share, k in held])  # fmt: skip
        out.append(f"{where}held at a joint limit: {shown}: the markers pull past the "
                   "joint's range there (the joint turned the wrong way, a marker misplaced, "
                   "or a range too narrow for this subject); look at those frames")  # fmt: skip
    if undetermined:
        shown = _and_more([u.describe() for u in undetermined])
        out.append(f"{where}the markers barely determine the turn of {shown} (the "
                   f"spread for {MARKER_ERROR_MM:.0f} mm of marker error): there its angles "
                   "follow the joint limits and the frames before more than the markers; read "
                   "them with care, or add a marker that sees the turn")  # fmt: skip
    if unmeasured:
        gone = f" (missing from the file: {few(missing, 6)})" if missing else ""
        out.append(f"{where}no marker sits on or below {few(unmeasured, 6)}{gone}: their angles "
                   "are written at rest (0), not measured")  # fmt: skip
    if unseen and unseen[0].joint is None:
        out.append(f"{where}fewer than {MIN_MARKERS} markers are seen in "
                   f"{unseen[0].describe(first)}: the whole pose there is interpolated from the "
                   "frames around them (held before the first fitted frame and after the last), "
                   "not measured")  # fmt: skip
        unseen = unseen[1:]
    if unseen:
        shown = _and_more([u.describe(first) for u in unseen])
        out.append(f"{where}no marker is seen on or below {shown}: the angles there are "
                   "interpolated from the frames around them, not measured")  # fmt: skip
    return tuple(out)


def _and_more(items: Sequence[str], shown: int = 4) -> str:
    """'a, b, c, d and 2 more': the first ``shown`` of ``items``, and how many are left."""
    more = f" and {len(items) - shown} more" if len(items) > shown else ""
    return ", ".join(items[:shown]) + more


def _listed(markers: list[MarkerOff], first: int, far: bool = False, shown: int = 4) -> str:
    """'marker R.Thigh.Front (151 of 151 frames from frame 1, worst 262 mm at frame 41) is over
    120 mm' (``far``: beyond ``WRONG_PLACE_MM``, else ``IMPLAUSIBLE_RMS_MM``; ``first``: the
    file's number of the fit's frame 0)."""
    names = ", ".join(m.describe(first, far) for m in markers[:shown])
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
