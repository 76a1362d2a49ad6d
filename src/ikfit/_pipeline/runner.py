"""``run``: one capture converted -- read, prepare, calibrate, fit, judge, write -- as the CLI,
``ikfit batch`` and scripts call it (``RunOptions``), and what it did (``RunResult``)."""

from __future__ import annotations

import dataclasses
import functools
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .. import _exported
from .._cache import release_compiled_if_crowded
from .._calibrate import Subject
from .._clusters import RIGID_RANGE_MM, Proposal, extra_markers, loose_markers
from .._config import Config, method_config, with_overrides
from .._detect_preset import PresetMatch
from .._errors import IkfitError, IkfitWarning
from .._fit.result import FitResult
from .._markers import MarkerData
from .._metrics import LegReport, RotationReport
from .._skeleton import Skeleton
from .calibration import calibrated, calibrates_by_default
from .diagnostics import (
    FAR_PLACED_MM,
    MAX_TRADE_TRIES,
    explains_trade,
    fit_checks,
    fit_problems,
    held_at_limits,
    markers_off,
    measure_problems,
    mirror_problem,
    mirror_trades,
    own_place_mm,
    traded_labels,
    trades_to_try,
    undetermined_segments,
    unit_mismatch,
    unmeasured_joints,
    unseen_stretches,
)
from .inputs import (
    Prepared,
    choose_config,
    file_names,
    prepare,
    read_input,
    resolve_config,
    select_markers,
)
from .methods import fit_prepared
from .outputs import write_result_bvh


@dataclasses.dataclass(frozen=True, eq=False)
class RunResult:
    """What ``run`` did: the fit, where it wrote, and what a summary needs."""

    fit: FitResult
    skeleton: Skeleton  # the skeleton written to the BVH
    # the capture: the MarkerData given (``run(data=...)``), or, read from ``input`` by run
    # itself, its header (names, rate, unit, up, source, meta; no frames): an hour's markers
    # would be held twice beside ``prepared``. ``data`` has the frames either way.
    capture: MarkerData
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
    checks: tuple[str, ...] = ()  # what to look at although the fit stands (fit_checks)
    subject: Subject | None = None  # identified from the data (None: not calibrated here)
    calibration: str = ""  # where the skeleton and markers came from, for the summary
    # of ``seconds``, making compiled programs ready (tracing, lowering, XLA's compile or a cache
    # load; calibration's and the fit's): ``ikfit._exported.compile_seconds``
    compile_seconds: float = 0.0
    reread: Callable[[], MarkerData] | None = None  # reads ``input`` again as run read it
    # pairs of labels that looked traded for the whole trial (``trades_to_try``) and were traded
    # back for this fit: ``capture`` holds them traded back, as fitted ((): none)
    traded_back: tuple[tuple[str, str], ...] = ()

    @functools.cached_property
    def data(self) -> MarkerData:
        """The capture as read: the MarkerData given, or ``input`` read again as run read it
        (when first asked; run keeps only the prepared copy of a file's markers)."""
        return self.capture if self.reread is None else self.reread()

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
    trade_back: bool = True  # False: ``--keep-labels``

    def run_kwargs(self) -> dict:
        kw = dataclasses.asdict(self)
        kw["self_calibrate"] = kw.pop("calibrate")
        return kw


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
    trade_back: bool = True,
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
    implausible fit is still written (for inspection) and warned about.

    Labels that look traded for the whole trial (``trades_to_try``: no cleaning can see a trade
    that never changes) are traded back and the capture fitted again, from the same options:
    that fit is the answer when it is plausible, fits the markers better, none of them looks
    traded in it and calibration places each near the config's place (``explains_trade``;
    ``traded_back`` names the pairs, and a check says so); else the first stands, its checks
    saying what looked traded and that trading back explained nothing. A capture found mirrored
    has only trades of two pelvis labels tried (``mirror_trades``: two of three pelvis
    landmarks traded are the triangle's mirror image); one mirrored throughout is left so (the
    verdict says so). ``trade_back`` False keeps the labels as they are; so do a run with a
    ``static`` trial (its calibration took the labels as the static trial has them), the
    baselines (``lsq``, ``analytic``) and a capture in another unit (the verdict says so;
    trading its labels back would hide it)."""
    t0, wall0 = time.perf_counter(), time.time()
    # a script that runs many captures in one process (each new marker set or length compiles
    # ~1,200 memory maps' worth of programs) would crash inside XLA at the kernel's map limit
    # after ~50 of them: past 60 % of it the compiled programs are dropped first
    release_compiled_if_crowded()
    chosen, reread = None, None
    cfg = None if config is None else resolve_config(config)
    if data is None:
        if input_path is None:
            raise IkfitError("no input file given")
        reread = functools.partial(read_input, input_path, cfg, rate=rate)  # [input]: a CSV's rate
        data = reread()
    if cfg is None:  # the preset whose marker names match best (else by name), and say why
        cfg, chosen = choose_config(data)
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
    extras, said_loose = (), ()
    if isinstance(chosen, PresetMatch) and static is None and (
            self_calibrate or (self_calibrate is None and calibrates_by_default(cfg))):
        # the file's markers the preset lacks, where their names place them (CGM 2.x's thigh and
        # shank markers beside Plug-in Gait's): only named, calibration finds their offsets
        extras = extra_markers(cfg, data.names)
        adrift = loose_markers(cfg, extras, data)
        if adrift:  # they do not move with the segment their names say: not fitted, and said
            drop = {name for name, _, _ in adrift}
            extras = tuple(m for m in extras if m.name not in drop)
            said_loose = (f"{data.source + ': ' if data.source else ''}markers "
                          + ", ".join(f"{n} ({mm:.0f} mm against {ref})" for n, ref, mm in adrift)
                          + f" left out of the fit: their names place them on a segment, but "
                          f"their distance to its marker ranges beyond {RIGID_RANGE_MM:.0f} mm over "
                          "the trial; a label traded, or a marker elsewhere",)  # fmt: skip
        cfg = cfg.replace(markers=cfg.markers + extras)
    selection = select_markers(data, cfg, up=up)
    if reread is not None:  # read here: the selection is all the rest needs of the frames
        data = data.header()
    prepared = prepare(selection, cfg)
    del selection  # prepared in place: its copy is the prepared markers
    subject, calibration = None, "nominal (the preset's figure)" if not cfg.calibrated else \
        "the config's (a calibrated subject)"  # fmt: skip
    named = [m.name for m in cfg.markers if m.estimated and m.name in set(prepared.model.names)]
    # judged on the nominal config: a calibrated subject's lists only the markers present, and
    # calibration could absorb part of a mirror
    mirrored = mirror_problem(prepared, cfg.markers, data)
    nominal = cfg.markers  # the places before calibration: a trade moves markers onto another's
    unmeasured, gone = unmeasured_joints(cfg.markers, prepared, cfg.solver)
    if static is not None:
        static_data = static if isinstance(static, MarkerData) else read_input(static, cfg,
                                                                               rate=rate)  # fmt: skip
        static_prep = prepare(static_data, cfg, up=up)
        cfg, prepared, subject = calibrated(data, prepared, cfg, static=static_prep)
        where = f"the static trial {static_data.source or ''}".rstrip()
    elif (self_calibrate or isinstance(chosen, Proposal)
          or (self_calibrate is None and calibrates_by_default(cfg))):  # fmt: skip
        if unit_mismatch(prepared):  # scales would absorb part of it and hide the cause
            calibration = ("nominal: not calibrated, the markers' size is unlike the "
                           "skeleton's (see the verdict)")  # fmt: skip
        elif mirrored:
            calibration = "nominal: not calibrated, the capture is mirrored (see the verdict)"
        else:
            cfg, prepared, subject = calibrated(data, prepared, cfg)
            where = "the trial itself"
        if subject is None and extras:  # not calibrated: the extras only named have no offsets
            prepared = dataclasses.replace(prepared, weights=np.where(np.isin(
                prepared.model.names, [m.name for m in extras if m.estimated]), 0.0,
                prepared.weights))  # fmt: skip
    if subject is not None:
        calibration = f"calibrated on {where}, {subject.describe()}" + (
            f"; {len(named)} of {len(prepared.model.names)} markers only named, their offsets "
            "estimated" if named else "")  # fmt: skip
    result, skeleton = fit_prepared(prepared, cfg, progress=progress)
    off = markers_off(result)  # each marker judged once, for both
    problems = fit_problems(prepared, result, data, off, mirrored)
    loose = undetermined_segments(result, prepared.positions, prepared.weights, cfg.limits)
    unseen = unseen_stretches(result, prepared.positions, prepared.rate)
    traded = traded_labels(result, nominal, prepared.positions)
    moved = subject.moved_mm if subject is not None else None
    checks = fit_checks(result, data, off, loose, unmeasured, gone, unseen, traded, moved)
    checks += said_loose
    tries = []
    if trade_back and static is None and cfg.method in ("robust", "opensim") \
            and not unit_mismatch(prepared):  # fmt: skip
        # what looks mirrored may be two of the pelvis's labels traded: only those are tried
        tries = [(p,) for p in mirror_trades(prepared, nominal)[:MAX_TRADE_TRIES]] if mirrored \
            else trades_to_try(result, nominal, prepared.positions, moved, traded)  # fmt: skip
    if tries:
        before = own_place_mm(result, nominal, prepared.positions)
        again = _fitted_traded_back(tries, data if reread is None else reread(), result,
                                    nominal, before, moved, dict(config=config, method=method, up=up,
                                         self_calibrate=self_calibrate, progress=progress,
                                         robust=robust, prior=prior,
                                         lowpass_hz=lowpass_hz))  # fmt: skip
        if isinstance(again, RunResult):
            for message in again.problems + again.checks:
                warnings.warn(message, IkfitWarning, stacklevel=2)
            if out is not None:
                write_result_bvh(out, again.skeleton, again.fit, again.rate, protect=(inp,))
            return dataclasses.replace(again, input=inp, output=out,
                                       seconds=time.perf_counter() - t0,
                                       compile_seconds=_exported.compile_seconds(
                                           wall0, time.time()))  # fmt: skip
        checks += (again,)
    for message in problems + checks:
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
        capture=data,
        reread=reread,
        prepared=prepared,
        config=cfg,
        input=inp,
        output=out,
        seconds=time.perf_counter() - t0,
        compile_seconds=_exported.compile_seconds(wall0, time.time()),
        problems=problems,
        checks=checks,
        subject=subject,
        calibration=calibration,
    )


def _fitted_traded_back(tries, data: MarkerData, first: FitResult, nominal, before: dict,
                        first_moved: dict | None, options: dict) -> RunResult | str:  # fmt: skip
    """``data`` (the capture as read) fitted again with each of ``tries``' trades of labels
    (``trades_to_try``) traded back, by ``run`` with ``options`` (its warnings held: the
    answer's are said once, by the caller). The answer is the fit of lowest marker RMS among
    those below the ``first`` fit's, plausible, that explain the trade (``explains_trade``:
    against ``nominal``, the config's places before calibration, ``before``, the markers'
    distances from them in the first fit, and ``first_moved``, its calibration's ``moved_mm``): a RunResult, its first check saying what was traded. Else the
    line that says it was tried (a str, for the first fit's checks)."""
    where = f"{data.source}: " if data.source else ""
    best, tried = None, []
    far = [k for k, mm in (first_moved or {}).items() if mm > FAR_PLACED_MM]
    for pairs in tries:
        file_name = file_names(data.names, [n for p in pairs for n in p])
        if len(file_name) < 2 * len(pairs):
            continue
        swap = {}
        for a, b in pairs:
            swap[file_name[a]], swap[file_name[b]] = file_name[b], file_name[a]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            again = run(data=data.replace(names=tuple(swap.get(n, n) for n in data.names)),
                        trade_back=False, **options)  # fmt: skip
        said = " and ".join(f"{a}/{b}" for a, b in pairs)
        tried.append(f"{said} {again.fit.rms_mm():.1f} mm")
        moved = again.subject.moved_mm if again.subject is not None else None
        if not again.problems \
                and again.fit.rms_mm() < (first.rms_mm() if best is None else best[1].fit.rms_mm()) \
                and explains_trade(again.fit, nominal, again.prepared.positions, moved,
                                   [n for p in pairs for n in p], before,
                                   held_at_limits(first), far):  # fmt: skip
            best = (pairs, again, said)
    if best is None:
        return (f"{where}labels traded back explain nothing ({', '.join(tried)}, against "
                f"{first.rms_mm():.1f} mm as labelled: no better, or a marker misfit or placed "
                "far still); the fit keeps the labels as they are")  # fmt: skip
    pairs, again, said = best
    line = (f"{where}labels {said} looked traded for the whole trial; fitted with them traded "
            f"back (marker RMS {first.rms_mm():.1f} -> {again.fit.rms_mm():.1f} mm): correct "
            "them in the file or the config, or run with --keep-labels to fit them as they "
            "are")  # fmt: skip
    return dataclasses.replace(again, checks=(line, *again.checks), traded_back=pairs)
