"""read -> prepare -> fit -> write, as one function the CLI and scripts share.

Data flows one way: file -> MarkerData -> (markers of the config, in the skeleton's unit and
Y-up axes) -> fit (analytic or least squares) -> FitResult -> BVH (written atomically).
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ._atomic import atomic_write
from ._clusters import Proposal, propose
from ._config import Config, load_config, method_config, preset_config, with_overrides
from ._detect_preset import choose_preset
from ._errors import IkfitError, IkfitWarning
from ._kinematics import MarkerModel, model_markers_batch
from ._markers import MarkerData
from ._skeleton import Skeleton

if TYPE_CHECKING:  # the types of RunResult's reports; their modules load where they are made
    from ._calibrate import Subject
    from ._detect_preset import PresetMatch
    from ._metrics import LegReport, RotationReport
from ._fit.analytic import PAPER_MARKERS, solve_analytic
from ._fit.channels import channel_limits, free_channels, held_channels
from ._fit.driver import fit, optimality_mm
from ._fit.result import FitResult
from ._units import METRES_PER_UNIT, unit_scale
from ._up_axis import UpGuess, resolve_up


@dataclasses.dataclass(frozen=True, eq=False)
class Prepared:
    """The capture restricted to the config's markers, in the skeleton's unit and axes."""

    model: MarkerModel
    positions: np.ndarray  # (frames, markers, 3) skeleton units, Y up, NaN gaps
    weights: np.ndarray  # (markers,)
    missing: tuple[str, ...]  # config markers the file lacks (left out of the fit)
    unused: tuple[str, ...]  # file markers the config does not use
    rate: float
    up: str
    jumps: np.ndarray | None = None  # (frames, markers) samples left out as jumps
    swaps: tuple = ()  # Swap(a, b, start, stop): label swaps left out while they last
    lowpass_hz: float | None = None
    slack_mm: np.ndarray | None = None  # (markers,) soft-tissue slack of each marker, mm
    up_guess: UpGuess | None = None  # the markers' guess, where they decided the up axis


@dataclasses.dataclass(frozen=True, eq=False)
class RunResult:
    """What ``run`` did: the fit, where it wrote, and what a summary needs."""

    fit: FitResult
    skeleton: Skeleton  # the skeleton written to the BVH
    data: MarkerData
    prepared: Prepared
    config: Config
    input: Path | None
    output: Path | None
    seconds: float
    # the PresetMatch (or, for markers only named, the Proposal) when the config was chosen
    chosen: PresetMatch | Proposal | None = None
    legs: LegReport | None = None  # of the written motion (None: no recognisable legs)
    rotations: RotationReport | None = None  # of the written motion
    problems: tuple[str, ...] = ()  # why the fit is implausible (fit_problems); () when fine
    subject: Subject | None = None  # identified from the data (None: not calibrated here)
    calibration: str = ""  # where the skeleton and markers came from, for the summary

    @property
    def rate(self) -> float:
        return self.prepared.rate

    @property
    def ok(self) -> bool:
        """The verdict: False when the fit is implausible (see ``problems``). Its outputs are
        written all the same, for inspection; ``ikfit run`` then exits with EXIT_IMPLAUSIBLE."""
        return not self.problems


@dataclasses.dataclass(frozen=True)
class RunOptions:
    """How one capture is converted, beyond its input, config and output: what ``ikfit run``'s
    options say, shared by :func:`run` (``run(path, **options.run_kwargs())``), ``ikfit batch``
    (every trial) and the CLI, which builds it once from either command's arguments. None: the
    config's or ``run``'s default. ``static`` is a static trial's path (for a batch: one subject's
    trials, all calibrated from it)."""

    method: str | None = None
    rate: float | None = None
    up: str | None = None
    calibrate: bool | None = None  # run's ``self_calibrate``
    static: str | None = None
    robust: str | None = None
    prior: float | None = None
    lowpass_hz: float | None = None

    def run_kwargs(self) -> dict:
        kw = dataclasses.asdict(self)
        kw["self_calibrate"] = kw.pop("calibrate")
        return kw


def resolve_config(config: Config | str | Path | None) -> Config:
    """A Config from an object, a preset name or a TOML path (default: the ``paper`` preset)."""
    if config is None:
        return preset_config("paper")
    if isinstance(config, Config):
        return config
    p = Path(config)
    if p.suffix.lower() == ".toml" or p.exists():
        return load_config(p)
    return preset_config(str(config))


def choose_config(data: MarkerData) -> tuple[Config, object]:
    """No config given: the preset whose marker names match best (``choose_preset``; its
    ``PresetMatch`` is the second item), else, where the names place the markers well on a
    preset's skeleton (``ikfit._clusters``: a cluster set), that proposal (a ``Proposal``,
    markers only named, calibrated on the trial). IkfitError, one line, when neither does."""
    try:
        match = choose_preset(data)
    except IkfitError as e:
        proposal = propose(data.names)
        if not proposal.placed_well:
            raise IkfitError(f"{e}; by their names, {proposal.shortfall()}") from None
        return proposal.config(), proposal
    return preset_config(match.preset), match


def read_input(path, config: Config | None, *, rate: float | None = None) -> MarkerData:
    """Read a marker file of any supported format, using the config's [input] where the file
    says nothing (rate and unit for a plain CSV)."""
    from .io._detect import detect_format, read_markers

    path = Path(path)
    if not path.is_file():
        raise IkfitError("input file not found", path=path)
    if rate is not None and not (np.isfinite(rate) and rate > 0):
        raise IkfitError(f"rate {rate!r}: expected a positive number of frames per second")
    fmt = detect_format(path)
    options = {}
    if fmt == "csv":
        options = {
            "rate": rate if rate is not None else (config.input_rate if config else None),
            "unit": config.input_unit if config else None,
        }
    data = read_markers(path, **options)
    if rate is not None and fmt != "csv" and abs(rate - data.rate) > 1e-9:
        warnings.warn(
            f"{path}: --rate {rate} overrides the file's {data.rate} Hz", IkfitWarning, stacklevel=2
        )
        data = data.replace(rate=float(rate))
    return data


def prepare(data: MarkerData, config: Config, *, up: str | None = None,
            clean: bool | None = None, lowpass_hz: float | None = None) -> Prepared:  # fmt: skip
    """Select the config's markers (missing ones warned about and left out), convert to the
    skeleton's unit and to Y up (``up``: argument, else config [input] up, else the file's,
    else the markers': ``ikfit._up_axis.resolve_up``). ``clean`` (default: config [input]
    clean, on) leaves out samples that jump (an acceleration gate) and markers while their
    labels are swapped; ``lowpass_hz`` (default: config [input] lowpass_hz, off) low-passes the
    trajectories (zero-lag Butterworth)."""
    if not data.valid.any():
        raise IkfitError(
            f"every marker is missing in every frame ({data.n_frames} frames x "
            f"{data.n_markers} markers, all gaps); nothing to fit",
            path=data.source or None,
        )
    up, up_guess = resolve_up(data, up or config.input_up)  # else the file's, else the markers'
    by_key = {n.lower(): n for n in data.names}  # preset names match the file's case-insensitively
    rename = {m.name: by_key[m.name.lower()] for m in config.markers if m.name.lower() in by_key}
    if any(k != v for k, v in rename.items()):
        data = data.replace(
            names=tuple({v: k for k, v in rename.items()}.get(n, n) for n in data.names)
        )
    names = set(data.names)
    present = [m for m in config.markers if m.name in names]
    missing = tuple(m.name for m in config.markers if m.name not in names)
    if not present:
        raise IkfitError(
            f"none of the config's markers are in the file (file has {_few(data.names)}; "
            f"config {config.name or 'given'} expects {_few([m.name for m in config.markers])})",
            path=data.source or None,
        )
    if not data.select([m.name for m in present]).valid.any():
        raise IkfitError(
            f"the config's markers in the file ({_few([m.name for m in present])}) are missing "
            "in every frame (all gaps); nothing to fit",
            path=data.source or None,
        )
    if missing:
        warnings.warn(
            f"{data.source}: markers missing from the file, left out of the fit: "
            f"{', '.join(missing)}",
            IkfitWarning,
            stacklevel=2,
        )
    used = {m.name for m in present}
    unused = tuple(n for n in data.names if n not in used)
    sel = data.select([m.name for m in present])
    jumps, swaps = None, ()
    if config.input_clean if clean is None else clean:
        from ._gaps_swaps import detect_jumps, detect_swaps

        jumps = detect_jumps(sel.positions, sel.rate, unit=sel.unit)
        swaps = tuple(detect_swaps(sel.names, sel.positions, sel.rate, unit=sel.unit))
        pos = np.where(jumps[..., None], np.nan, sel.positions)
        for sw in swaps:
            for name in (sw.a, sw.b):
                pos[sw.start : sw.stop, sel.index(name)] = np.nan
        sel = sel.replace(positions=pos)
    cutoff = config.input_lowpass_hz if lowpass_hz is None else lowpass_hz
    if cutoff:
        from ._filter import filter_markers

        sel = filter_markers(sel, cutoff)
    conv = sel.to_unit(config.skeleton.unit).to_y_up(up)
    return Prepared(
        model=MarkerModel.build(config.skeleton, present),
        positions=conv.positions,
        weights=np.array([m.weight for m in present]),
        slack_mm=np.array([m.slack_mm for m in present]),
        missing=missing,
        unused=unused,
        rate=data.rate,
        up=up,
        jumps=jumps,
        swaps=swaps,
        lowpass_hz=cutoff or None,
        up_guess=up_guess,
    )


def _few(names, n: int = 10) -> str:
    names = [str(x) for x in names]
    return ", ".join(names[:n]) + (", ..." if len(names) > n else "")


def analytic_applies(prepared: Prepared) -> bool:
    """The paper's analytic solver needs its skeleton and all 10 of its markers on their joints."""
    from ._presets import paper_skeleton

    sk = prepared.model.skeleton
    if sk.names != paper_skeleton().names:
        return False
    have = {
        (n, sk.names[j]) for n, j in zip(prepared.model.names, prepared.model.joints, strict=True)
    }
    return all((m.name, m.joint) in have for m in PAPER_MARKERS)


def calibrated(data: MarkerData, prepared: Prepared, config: Config, *,
               static: Prepared | None = None):  # fmt: skip
    """The subject's model identified from the data (``ikfit._calibrate.calibrate``) on the
    trial itself, or on ``static`` (a static trial, prepared with the same config): ``(config
    with the subject's skeleton and markers, the trial prepared for it, the Subject)``. Where the
    calibrated model fits its frames worse than the nominal one, the nominal one is kept
    (warned about, Subject None)."""
    from ._calibrate import calibrate
    from ._fit.driver import trial_chunk

    source = static if static is not None else prepared
    subject = calibrate(source.model, source.positions, options=config.solver,
                        limits=config.limits, markers=config.markers,
                        chunk=trial_chunk(len(prepared.positions), config.solver))  # fmt: skip
    if not subject.rms_mm <= subject.nominal_rms_mm:
        warnings.warn(f"{data.source}: calibration did not fit its frames better "
                      f"({subject.nominal_rms_mm:.1f} -> {subject.rms_mm:.1f} mm); the nominal "
                      "model is used", IkfitWarning, stacklevel=3)  # fmt: skip
        return config, prepared, None
    config = subject.config(config)
    # The subject's config differs from the nominal one only in its skeleton's OFFSETs and the
    # markers' offsets (same markers, unit, input settings): the trial as prepared (selected,
    # cleaned, filtered, converted) stands, with the subject's model; the markers it lacks
    # stay reported.
    rows = {m.name: m for m in config.markers}
    rows = [rows[name] for name in prepared.model.names]
    again = dataclasses.replace(prepared, model=MarkerModel.build(config.skeleton, rows),
                                weights=np.array([m.weight for m in rows]),
                                slack_mm=np.array([m.slack_mm for m in rows]))  # fmt: skip
    return config, again, subject


def self_calibrated(data: MarkerData, prepared: Prepared, config: Config
                    ) -> tuple[Config, Prepared]:  # fmt: skip
    """Calibrate on the trial itself (``calibrated``): the config and the data prepared for it."""
    config, prepared, _ = calibrated(data, prepared, config)
    return config, prepared


def calibrates_by_default(config: Config) -> bool:
    """The default fit identifies the subject's model from the data: the robust and OpenSim
    methods on a config not calibrated already (``lsq`` and ``analytic`` are baselines on the
    nominal model)."""
    return config.method in ("robust", "opensim") and not config.calibrated


def fit_prepared(
    prepared: Prepared,
    config: Config,
    *,
    method: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[FitResult, Skeleton]:
    """Fit with the config's method (or ``method``: the solver family; the config is used as
    given, as ``method_config`` made it); returns the fit and the skeleton it is for."""
    method = method or config.method
    model = prepared.model
    if method == "analytic":
        if not analytic_applies(prepared):
            raise IkfitError(
                "method analytic needs the paper preset's skeleton and its 10 markers "
                f"({', '.join(m.name for m in PAPER_MARKERS)})"
            )
        t0 = time.perf_counter()
        res = solve_analytic(model.skeleton, model.names, prepared.positions)
        result = _result_from_channels(
            MarkerModel.build(res.skeleton, model.markers()), _fill_gaps(res.frames), prepared,
            method, time.perf_counter() - t0, converged=np.isfinite(res.frames).all(axis=1),
            free=np.flatnonzero(res.determined))  # fmt: skip
        if progress:
            progress(result.n_frames, result.n_frames)
        return result, res.skeleton
    if method == "opensim":
        from ._opensim import fit_opensim

        channels, seconds = fit_opensim(model, prepared.positions, prepared.rate,
                                        weights=prepared.weights,
                                        held=held_channels(model, config.solver),
                                        limits=config.limits)  # fmt: skip
        lo, hi = channel_limits(model.skeleton, config.limits)
        at_limit = (channels >= hi - 1e-3) | (channels <= lo + 1e-3)
        # converged: OpenSim's answer passes the optimality test ikfit's own frames must pass
        gn_mm = optimality_mm(model, prepared.positions, channels, weights=prepared.weights,
                              options=config.solver, limits=config.limits)  # fmt: skip
        sparse = np.isnan(gn_mm)
        result = _result_from_channels(model, channels, prepared, method, seconds,
                                       converged=~sparse & (np.nan_to_num(gn_mm) < OPENSIM_TOL_MM),
                                       free=free_channels(model, config.solver),
                                       at_limit=at_limit, sparse=sparse)  # fmt: skip
        if progress:
            progress(result.n_frames, result.n_frames)
        return result, model.skeleton
    if method not in ("robust", "lsq"):
        raise IkfitError(f"unknown method {method!r}; expected robust, lsq, analytic or opensim")
    q_init = None
    if analytic_applies(prepared) and np.isfinite(prepared.positions[0]).all():
        # frame 0 from the paper's solution where it sees every marker; else a fresh start
        first = solve_analytic(model.skeleton, model.names, prepared.positions[:1]).frames[0]
        if np.isfinite(first).all():
            q_init = first
    result = fit(
        model,
        prepared.positions,
        weights=prepared.weights,
        q_init=q_init,
        options=config.solver,
        limits=config.limits,
        progress=progress,
        slack_mm=prepared.slack_mm,
        rate=prepared.rate,
    )
    return dataclasses.replace(result, method=f"{method}/{result.method}"), model.skeleton


# OpenSim's IK answers, judged by ikfit's optimality test (mm of marker motion a Gauss-Newton step
# from the answer would still make). At its default accuracy (1e-5) OpenSim stops short of the
# optimum by up to ~1 mm of it (gait2354 walk: median 0.42, 99th percentile 1.07 mm; the demo:
# 0.18 / 0.38 mm): a frame further than this did not converge.
OPENSIM_TOL_MM = 2.0


def _result_from_channels(model: MarkerModel, channels, prepared: Prepared, method: str,
                          seconds: float, *, converged, free, at_limit=None,
                          sparse=None) -> FitResult:  # fmt: skip
    """A FitResult for channel values found by another solver (the paper's, OpenSim's): model
    markers and residuals measured the way ikfit's fitter measures its own."""
    p = model_markers_batch(model, channels)
    dist = np.linalg.norm(p - prepared.positions, axis=2) * unit_scale(model.skeleton.unit, "mm")
    dist = np.where(np.isfinite(prepared.positions).all(axis=2), dist, np.nan)
    return FitResult(model=model, channels=channels, model_markers=p, residual_mm=dist,
                     converged=np.asarray(converged), steps=np.zeros(len(channels), dtype=int),
                     free=np.asarray(free), method=method, seconds=seconds,
                     at_limit=at_limit, sparse=sparse)  # fmt: skip


def _fill_gaps(frames: np.ndarray) -> np.ndarray:
    """Channels the analytic solver could not compute (gaps) hold their last value (else 0):
    no NaN ever reaches a BVH."""
    out = np.array(frames, dtype=float)
    for c in range(out.shape[1]):
        col = out[:, c]
        bad = ~np.isfinite(col)
        if bad.all():
            col[:] = 0.0
        elif bad.any():
            idx = np.where(~bad, np.arange(len(col)), 0)
            np.maximum.accumulate(idx, out=idx)
            first = np.flatnonzero(~bad)[0]
            col[:] = col[idx]
            col[:first] = col[first]
    return out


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
    pos = pos[np.unique(np.linspace(0, len(pos) - 1, _SCALE_FRAMES).astype(int))]
    d0 = np.linalg.norm(rest[:, None] - rest[None], axis=-1)
    with warnings.catch_warnings(), np.errstate(invalid="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)  # pairs never seen together: NaN
        d = np.nanmedian(np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1), axis=0)
        pairs = np.triu(d0 > 0.05 * d0.max(), 1) & np.isfinite(d)
        return float(np.median(d[pairs] / d0[pairs])) if pairs.any() else float("nan")


def _unit_mismatch(prepared: Prepared) -> bool:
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


def fit_problems(prepared: Prepared, result: FitResult, data: MarkerData) -> tuple[str, ...]:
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
                   f"{_few(bad.tolist(), 6)}), after retries from a fresh start")  # fmt: skip
    fr = result.frame_rms_mm()
    high = np.flatnonzero(fitted & (np.nan_to_num(fr) > IMPLAUSIBLE_RMS_MM))
    if high.size > IMPLAUSIBLE_FRAMES_MAX * n_fit:
        k = high[np.argmax(fr[high])]
        out.append(f"{where}{high.size} of {n_fit} fitted frames are over "
                   f"{IMPLAUSIBLE_RMS_MM:.0f} mm RMS (worst {fr[k]:.0f} mm, frame {k})")  # fmt: skip
    return tuple(out)


def write_result_bvh(
    path, skeleton: Skeleton, result: FitResult, rate: float, *, protect=()
) -> None:
    from .io._bvh import write_bvh

    write_bvh(path, skeleton, result.channels, 1.0 / rate, protect=protect)  # refuses NaN/Inf


def calibrate_file(static_path, *, config=None, output=None, rate=None, up=None, progress=None):
    """``ikfit calibrate``: fit scales and marker offsets on a static (or any) trial and write
    ``output`` (a complete subject config, TOML) with its skeleton BVH beside it."""
    from ._calibrate import calibrate, subject_toml
    from .io._bvh import write_bvh

    cfg = resolve_config(config) if config is not None else None
    data = read_input(static_path, cfg, rate=rate)
    if cfg is None:
        cfg, _ = choose_config(data)
    prepared = prepare(data, cfg, up=up)
    subject = calibrate(prepared.model, prepared.positions, options=cfg.solver, limits=cfg.limits,
                        markers=cfg.markers)  # fmt: skip
    if output is not None:
        out = Path(output)
        bvh = out.with_suffix(".bvh")
        write_bvh(bvh, subject.skeleton, subject.skeleton.zero_frame()[None], 1.0 / prepared.rate,
                  protect=(static_path,))  # fmt: skip
        write_text(out, subject_toml(subject, cfg, bvh.name), protect=(static_path,))
    return subject, cfg


def run(
    input_path=None,
    *,
    config: Config | str | Path | None = None,
    output=None,
    method: str | None = None,
    rate: float | None = None,
    up: str | None = None,
    data: MarkerData | None = None,
    self_calibrate: bool | None = None,
    progress: Callable[[int, int], None] | None = None,
    robust: str | None = None,
    prior: float | None = None,
    lowpass_hz: float | None = None,
    static=None,
) -> RunResult:
    """Convert one capture: read ``input_path`` (or use ``data``), fit, write ``output`` (BVH;
    default: the input with ``.bvh``; ``None`` with ``data`` writes nothing).

    ``config``: a Config, preset name or TOML path; default: the preset whose marker names match
    best, else the markers placed by their names (``choose_config``: a cluster set, whose
    markers are only named). ``method`` (default: the config's, ``robust``) is one of
    ``ikfit._config.METHODS``; ``robust``, ``prior`` and ``lowpass_hz`` override the config's
    (chosen or given).

    The subject's model (segment scales, marker offsets) is identified from the data first
    (``calibrated``): from ``static`` (a static trial's path or MarkerData) when given, else from
    the trial itself -- by default for the robust and OpenSim methods on a config that is not a
    subject's already (``calibrates_by_default``), and always for markers placed by name (they
    have no offsets to fit with until calibration finds them); ``self_calibrate`` True or False
    forces it on or off. The result's ``ok`` / ``problems`` say whether the fit is plausible; an
    implausible fit is still written (for inspection) and warned about."""
    t0 = time.perf_counter()
    chosen = None
    if config is None:  # the preset whose marker names match best (else by name), and say why
        if data is None:
            if input_path is None:
                raise IkfitError("no input file given")
            data = read_input(input_path, None, rate=rate)
        cfg, chosen = choose_config(data)
    else:
        cfg = resolve_config(config)
    if data is None:
        if input_path is None:
            raise IkfitError("no input file given")
        data = read_input(input_path, cfg, rate=rate)
    inp = Path(input_path) if input_path is not None else None
    out = Path(output) if output is not None else (inp.with_suffix(".bvh") if inp else None)
    if out is not None and inp is not None and out.resolve() == inp.resolve():
        raise IkfitError(f"output {out} is the input file; choose another output path")
    if out is not None and not out.parent.resolve().is_dir():
        what = "is a file, not a folder" if out.parent.exists() else "does not exist"
        raise IkfitError(f"output folder {out.parent} {what}", path=out)
    cfg = with_overrides(cfg, robust=robust, prior=prior, lowpass_hz=lowpass_hz)
    anatomical = cfg.limits  # what the result is scored against, whatever the method enforces
    cfg = method_config(cfg, method)
    prepared = prepare(data, cfg, up=up)
    subject, calibration = None, "nominal (the preset's figure)" if not cfg.calibrated else \
        "the config's (a calibrated subject)"  # fmt: skip
    named = [m.name for m in cfg.markers if m.estimated and m.name in set(prepared.model.names)]
    if static is not None:
        static_data = static if isinstance(static, MarkerData) else read_input(static, cfg,
                                                                               rate=rate)  # fmt: skip
        static_prep = prepare(static_data, cfg, up=up)
        cfg, prepared, subject = calibrated(data, prepared, cfg, static=static_prep)
        where = f"the static trial {static_data.source or ''}".rstrip()
    elif (self_calibrate or isinstance(chosen, Proposal)
          or (self_calibrate is None and calibrates_by_default(cfg))):  # fmt: skip
        if _unit_mismatch(prepared):  # scales would absorb part of it and hide the cause
            calibration = ("nominal: not calibrated, the markers' size is unlike the "
                           "skeleton's (see the verdict)")  # fmt: skip
        else:
            cfg, prepared, subject = calibrated(data, prepared, cfg)
            where = "the trial itself"
    if subject is not None:
        calibration = f"calibrated on {where}, {subject.describe()}" + (
            f"; {len(named)} of {len(prepared.model.names)} markers only named, their offsets "
            "estimated" if named else "")  # fmt: skip
    result, skeleton = fit_prepared(prepared, cfg, progress=progress)
    problems = fit_problems(prepared, result, data)
    for message in problems:
        warnings.warn(message, IkfitWarning, stacklevel=2)
    if out is not None:
        write_result_bvh(out, skeleton, result, prepared.rate, protect=(inp,))
    legs, rotations = measure_problems(skeleton, result.channels, anatomical)
    return RunResult(
        chosen=chosen,
        legs=legs,
        rotations=rotations,
        fit=result,
        skeleton=skeleton,
        data=data,
        prepared=prepared,
        config=cfg,
        input=inp,
        output=out,
        seconds=time.perf_counter() - t0,
        problems=problems,
        subject=subject,
        calibration=calibration,
    )


def format_summary(r: RunResult) -> str:
    """The end-of-run summary a user reads: frames, rate, method, RMS/max, worst markers..."""
    f = r.fit
    lines = [
        f"input      {r.input if r.input else r.data.source}"
        f"  ({r.data.meta.get('format', 'data')}, {r.data.n_markers} markers, {r.data.unit}, "
        f"{r.prepared.up.upper()} up)",
        *([f"preset     chosen automatically: {r.chosen.describe()}"] if r.chosen else []),
        *_up_lines(r),
        f"config     {r.config.name or r.config.path}  ({len(r.prepared.model.names)} markers used, "
        f"skeleton {len(r.skeleton.joint_names)} joints, {r.skeleton.unit})",
        *([f"subject    {r.calibration}"] if r.calibration else []),
        f"frames     {f.n_frames} at {r.rate:g} Hz ({f.n_frames / r.rate:.2f} s)",
        f"method     {f.method}",
        f"marker RMS {f.rms_mm():.2f} mm   max {f.max_mm():.2f} mm",
        "worst      " + ", ".join(f"{n} {v:.2f} mm" for n, v in f.worst_markers(3)),
    ]
    sparse = np.zeros(f.n_frames, bool) if f.sparse is None else f.sparse
    bad = np.flatnonzero(~f.converged & ~sparse)
    lines.append(
        f"not converged  {bad.size} of {f.n_frames - int(sparse.sum())} fitted frames"
        + (f" (first: {_few(bad.tolist(), 8)})" if bad.size else "")
        + (
            f"; {len(f.retried)} retried from a fresh start"
            if f.retried is not None and len(f.retried)
            else ""
        )  # fmt: skip
    )
    if sparse.any():
        lines.append(f"held       {int(sparse.sum())} frames with fewer than 3 markers (first: "
                     f"{_few(np.flatnonzero(sparse).tolist(), 4)}): the pose held, not fitted")  # fmt: skip
    p = r.prepared
    if p.jumps is not None:
        lines.append(f"left out  {int(p.jumps.sum())} jump samples"
                     + (", swaps: " + ", ".join(f"{s.a}/{s.b} frames {s.start}-{s.stop - 1}"
                                                 for s in p.swaps) if p.swaps else ", no label swaps"))  # fmt: skip
    if p.lowpass_hz:
        lines.append(f"low-pass   {p.lowpass_hz:g} Hz (zero-lag Butterworth)")
    lines.extend(quality_lines(r))
    hits = f.limit_hits()
    if hits:
        n = int(f.at_limit.any(axis=1).sum())
        shown = ", ".join(f"{j} {c} ({len(fr)})" for j, c, fr in hits[:4])
        lines.append(f"at a limit {n} frames: {shown}" + (", ..." if len(hits) > 4 else ""))
    else:
        lines.append("at a limit 0 frames")
    if r.prepared.missing:
        lines.append(f"missing    {', '.join(r.prepared.missing)} (left out of the fit)")
    if r.output is not None:
        lines.append(f"wrote      {r.output}")
    lines.append("verdict    " + ("ok" if r.ok else "IMPLAUSIBLE: " + "; ".join(r.problems)))
    # "compile" is the first chunk's call (compiling, then running it); frames/s after it only
    # where later chunks ran (a trial of one chunk compiles and runs it in one call)
    steady = "" if f.steady_fps is None else f"; {f.steady_fps:,.0f} frames/s after compilation"
    lines.append(
        f"wall time  {r.seconds:.2f} s (fit {f.seconds:.2f} s, of which compile "
        f"{f.compile_seconds:.2f} s{steady})"
    )
    return "\n".join(lines)


def _up_lines(r: RunResult) -> list[str]:
    """A line when the markers overruled the format's up-axis convention (a TRC is Y up by
    convention, but a lab's Z-up export says so only through its markers)."""
    guess, convention = r.prepared.up_guess, r.data.meta.get("up_convention")
    if guess is None or convention is None or guess.axis == convention:
        return []
    fmt = str(r.data.meta.get("format", "the file")).upper()
    return [f"up axis    {guess.axis.upper()}, from the markers ({guess.detail}), not "
            f"{convention.upper()} as {fmt}'s convention has it; --up or [input] up to say "
            "otherwise"]  # fmt: skip


def measure_problems(skeleton: Skeleton, channels: np.ndarray, limits: dict):
    """The seed paper's two problems on a motion: (LegReport or None where the skeleton has no
    recognisable legs, RotationReport: jumps > 30 degrees between frames, limits left)."""
    from ._metrics import abnormal_rotations, find_legs, leg_intersections

    try:
        find_legs(skeleton)
        legs = leg_intersections(skeleton, channels)
    except IkfitError:
        legs = None
    return legs, abnormal_rotations(skeleton, channels, limits=limits)


def quality_lines(r: RunResult) -> list[str]:
    """The summary's lines for the two problems (measured once, in ``run``)."""
    out = [] if r.legs is None else ["legs       " + r.legs.describe()]
    return out + ["rotations  " + r.rotations.describe()]


def write_extras(r: RunResult, *, angles=None, markers_out=None, osim=None,
                 report=None) -> list[Path]:  # fmt: skip
    """The other outputs labs open: the channel values as a joint-angle table (``.csv`` or
    OpenSim ``.mot``), the fitted model markers (``.trc`` or ``.csv``, mm, given the capture's
    axes as read, so they overlay the input; a ``.trc`` is written turned Y up, its convention),
    the skeleton with its markers as an OpenSim model (``.osim``: the ``.mot``'s coordinates,
    the fit's held channels locked, its limits) and the HTML quality report (its JSON beside).
    Each is a path or None (not written)."""
    from .io._angles import write_angles_csv, write_mot

    written = []
    protect = (r.input,)
    if angles is not None:
        a = Path(angles)
        writer = write_mot if a.suffix.lower() == ".mot" else write_angles_csv
        writer(a, r.skeleton, r.fit.channels, r.rate, protect=protect)
        written.append(a)
    if markers_out is not None:
        from ._units import up_rotation
        from .io._csv import write_csv
        from .io._trc import write_trc

        m = Path(markers_out)
        p = np.asarray(r.fit.model_markers, dtype=float) * unit_scale(r.skeleton.unit, "mm")
        p = p @ up_rotation(r.prepared.up)  # Y up -> the capture's axes (inverse rotation)
        data = MarkerData(r.prepared.model.names, p, r.rate, unit="mm", up=r.prepared.up,
                          source=str(m))  # fmt: skip
        (write_trc if m.suffix.lower() == ".trc" else write_csv)(m, data, protect=protect)
        written.append(m)
    if osim is not None:
        from ._opensim import write_osim

        o = Path(osim)
        model = MarkerModel.build(r.skeleton, r.prepared.model.markers())
        markers = [dataclasses.replace(mk, weight=float(w))
                   for mk, w in zip(model.markers(), r.prepared.weights, strict=True)]  # fmt: skip
        held = held_channels(model, r.config.solver)
        write_osim(o, r.skeleton, markers, held=held, limits=r.config.limits,
                   name=Path(r.output or o).stem, protect=protect)  # fmt: skip
        written.append(o)
    if report is not None:
        from ._report import write_report

        written.extend(write_report(r, report))
    return written


def write_text(path, text: str, *, protect=()) -> None:
    with atomic_write(path, protect=protect) as fh:
        fh.write(text)
