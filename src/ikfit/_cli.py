"""``ikfit run | inspect | view | batch``: argument parsing over the pipeline, nothing more.

Exit status: 0 when the fit is plausible; ``EXIT_IMPLAUSIBLE`` (3) when ``ikfit run`` fitted and
wrote its outputs but the fit cannot be trusted (non-converged frames beyond a threshold, an
implausible marker RMS, a unit mismatch: ``ikfit._pipeline.fit_problems``; each said on one
line); 2 for bad input (one line, ``ikfit: error: ...``; nothing is written); 130 when
interrupted. ``ikfit batch`` exits 0 when every trial converted or was up to date, 1 when some
trials failed or were implausible (each reported in the table), 2 on bad arguments. ``run``,
``batch`` and ``calibrate`` keep compiled programs across processes (JAX's persistent
compilation cache and the exported programs beside it: ``ikfit._cache``, ``ikfit._exported``);
``IKFIT_CACHE_DIR`` moves them, ``IKFIT_CACHE=off`` turns both off.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

from . import __version__
from ._blas import one_thread, scipy_lapack_alone
from ._errors import IkfitError, IkfitWarning

one_thread()  # before anything loads numpy (ikfit._blas); batch workers inherit it

PROGRESS_MIN_FRAMES = 2000
EXIT_IMPLAUSIBLE = 3  # outputs written, but the fit is implausible (see the module docstring)


class _Progress:
    """A progress bar on stderr for long trials (updated between compiled chunks)."""

    def __init__(self, stream=sys.stderr):
        self.stream = stream
        self.t0 = time.perf_counter()
        self.shown = False

    def __call__(self, done: int, total: int) -> None:
        if total < PROGRESS_MIN_FRAMES:
            return
        width = 30
        filled = int(width * done / max(total, 1))
        rate = done / max(time.perf_counter() - self.t0, 1e-9)
        self.stream.write(
            f"\rfitting [{'#' * filled}{'.' * (width - filled)}] {done}/{total} "
            f"frames ({rate:,.0f}/s)"
        )
        self.shown = True
        if done >= total:
            self.stream.write("\n")
        self.stream.flush()


class _UsageError(Exception):
    """A bad command line (argparse's message), printed as one line like any other error."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise _UsageError(f"{message} (see {self.prog} --help)")


UNIT_HELP = ("the BVH's length unit (default: its preset's when the skeleton is a built-in "
             "preset's, in for paper and mm for the others; else cm)")  # fmt: skip


def _add_run_options(p: argparse.ArgumentParser) -> None:
    """The options of one conversion (``RunOptions``), the same for ``run`` and ``batch``."""
    p.add_argument("--method", choices=("robust", "lsq", "analytic", "opensim"),
                   help="override [solver] method: robust (default), lsq (plain least squares: "
                        "no robust loss, cleaning or limits), analytic (the paper's), opensim "
                        "(OpenSim's IK, if installed)")  # fmt: skip
    p.add_argument("--rate", type=float, help="frame rate in Hz where the file has none")
    p.add_argument("--up", choices=("x", "y", "z"), help="up axis of the marker file")
    p.add_argument("--subject", help="a subject calibration from `ikfit calibrate` (replaces -c)")
    p.add_argument("--calibrate", action=argparse.BooleanOptionalAction, default=None,
                   help="identify the subject's segment scales and marker offsets from the "
                        "trial first (default: on for the robust and opensim methods, unless "
                        "the config is a calibrated subject; --no-calibrate: the nominal model)")  # fmt: skip
    p.add_argument("--static", metavar="FILE",
                   help="identify the subject's model from this static trial instead")  # fmt: skip
    p.add_argument("--robust", choices=("none", "huber", "cauchy"),
                   help="robust marker loss (default: the config's, cauchy)")  # fmt: skip
    p.add_argument("--lowpass", type=float, metavar="HZ",
                   help="low-pass the markers first (0: off)")  # fmt: skip
    p.add_argument("--prior", type=float, metavar="W",
                   help="velocity prior toward the previous frame ([solver] prior, default 0.03)")
    p.add_argument("--keep-labels", action="store_true",
                   help="fit the labels as the file has them even where two look traded for "
                        "the whole trial (default: traded back when that fits better, and said)")  # fmt: skip


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="ikfit", description="Motion-capture markers to BVH joint angles.")
    p.add_argument("--version", action="version", version=f"ikfit {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="fit a capture and write a BVH")
    r.add_argument("input", nargs="?", help="marker file (.trc, .csv, .c3d, .tsv ...)")
    r.add_argument(
        "-c",
        "--config",
        help="config TOML or preset name (default: the preset whose markers match the file best)",
    )
    r.add_argument("-o", "--output", help="output BVH (default: INPUT with .bvh)")
    _add_run_options(r)
    r.add_argument(
        "--angles", metavar="FILE", help="also write the joint angles (.csv or OpenSim .mot)"
    )
    r.add_argument(
        "--markers-out", metavar="FILE", help="also write the fitted markers (.trc or .csv)"
    )
    r.add_argument("--osim", metavar="FILE",
                   help="also write the skeleton and markers as an OpenSim model (.osim); "
                        "it loads the --angles .mot")  # fmt: skip
    r.add_argument(
        "--report",
        action="store_true",
        help="also write an HTML quality report + JSON beside the BVH",
    )
    r.add_argument(
        "--demo",
        action="store_true",
        help="make the built-in treadmill walk (CSV beside the BVH) and fit it",
    )
    c = sub.add_parser("calibrate", help="fit segment scales and marker offsets on a static trial")
    c.add_argument("input")
    c.add_argument("-c", "--config", help="config TOML or preset name (default: best match)")
    c.add_argument("-o", "--output", required=True, help="subject TOML (its BVH is written beside)")
    c.add_argument("--rate", type=float)
    c.add_argument("--up", choices=("x", "y", "z"))
    y = sub.add_parser("synth", help="make a synthetic trial (TRC + config) from a BVH motion")
    y.add_argument("motion", help="a BVH motion (the truth)")
    y.add_argument("-o", "--output", required=True, help="trial .trc (its config .toml beside)")
    y.add_argument("-c", "--config", help="markers from this config (default: 2 per joint)")
    y.add_argument("--unit", default="cm", help="the BVH's length unit (default cm)")
    y.add_argument("--soft-tissue", type=float, default=10.0, metavar="MM")
    y.add_argument("--noise", type=float, default=1.0, metavar="MM")
    y.add_argument("--gaps", type=float, default=0.03, metavar="FRACTION")
    y.add_argument("--misplace", type=float, default=10.0, metavar="MM",
                   help="how far the config's nominal offsets are from the true ones")  # fmt: skip
    y.add_argument("--seed", type=int, default=0)
    i = sub.add_parser("inspect", help="describe a marker file")
    i.add_argument("input")
    d = sub.add_parser(
        "render", help="draw a BVH as an animation (GIF/MP4) and/or a Figure-5 strip"
    )
    d.add_argument("bvh")
    d.add_argument("--markers", help="the marker file the BVH was fitted to")
    d.add_argument("-o", "--output", required=True, help="anim.gif, anim.mp4 or strip.png")
    d.add_argument("--strip", type=int, metavar="N", help="N frames side by side (PNG)")
    d.add_argument("--view", choices=("3d", "front", "side", "all"), default="3d")
    d.add_argument("--fps", type=float, help="playback rate (default: the capture's)")
    d.add_argument("--step", type=int, default=1, help="draw every STEP-th frame")
    d.add_argument("--unit", default=None, help=UNIT_HELP)
    d.add_argument("--up", choices=("x", "y", "z"), help="up axis of the marker file")
    v = sub.add_parser("view", help="write an offline HTML 3-D viewer of a BVH and its markers")
    v.add_argument("bvh")
    v.add_argument("--markers", help="the marker file the BVH was fitted to")
    v.add_argument("--result", help="a result JSON with flagged frames")
    v.add_argument("-o", "--output", help="viewer HTML (default: BVH with .html)")
    v.add_argument("--unit", default=None, help=UNIT_HELP)
    v.add_argument("--up", choices=("x", "y", "z"), help="up axis of the marker file")
    v.add_argument("--serve", action="store_true", help="serve it on localhost and open a browser")
    v.add_argument("--port", type=int, default=8000)
    b = sub.add_parser("batch", help="convert many trials (a process pool or a Dask cluster)")
    b.add_argument("inputs", nargs="+", help="marker files, folders or globs ('**' recursive)")
    b.add_argument("-o", "--output", required=True, help="output folder (BVH files + summary CSV)")
    b.add_argument("-c", "--config", help="config TOML or preset name for every trial")
    b.add_argument("--workers", type=int, help="local worker processes (default: CPU count)")
    b.add_argument("--scheduler", help="Dask scheduler address tcp://HOST:PORT (shared files)")
    b.add_argument("--force", action="store_true", help="redo trials whose BVH is up to date")
    _add_run_options(b)  # as ikfit run's, for every trial
    b.add_argument("--angles", choices=("csv", "mot"),
                   help="also write each trial's joint angles (OUT/<trial>.csv or .mot)")
    b.add_argument("--markers-out", choices=("trc", "csv"),
                   help="also write each trial's fitted markers (OUT/<trial>.markers.trc/.csv)")
    b.add_argument("--osim", action="store_true",
                   help="also write each trial's OpenSim model (OUT/<trial>.osim)")
    b.add_argument("--report", action="store_true",
                   help="also write each trial's HTML quality report + JSON beside its BVH")
    return p


def main(argv: list[str] | None = None) -> int:
    try:
        args = _parser().parse_args(argv)
    except _UsageError as e:
        print(f"ikfit: error: {_one_line(str(e))}", file=sys.stderr)
        return 2
    except SystemExit as e:  # --help and --version print and stop here
        return int(e.code or 0)
    with warnings.catch_warnings():
        warnings.simplefilter("always", IkfitWarning)
        warnings.showwarning = _show_warning
        try:
            if args.command in ("run", "batch", "calibrate"):  # the ones that compile
                scipy_lapack_alone()  # JAX's first LAPACK lowering, 0.1 s sooner (ikfit._blas)
                _enable_cache()
            if args.command == "batch":
                return _batch(args)
            if args.command == "run":
                return _run(args)
            if args.command == "view":
                return _view(args)
            if args.command == "render":
                return _render(args)
            if args.command == "calibrate":
                return _calibrate(args)
            if args.command == "synth":
                return _synth(args)
            return _inspect(args)
        except IkfitError as e:
            print(f"ikfit: error: {_one_line(str(e))}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print("ikfit: interrupted; nothing half-written was left", file=sys.stderr)
            return 130


def _show_warning(message, category, filename, lineno, file=None, line=None):
    print(f"ikfit: warning: {_one_line(str(message))}", file=sys.stderr)


MESSAGE_MAX_CHARS = 600


def _one_line(message: str) -> str:
    """A message as one line a terminal shows whole: line breaks (a C++ library's message, a
    quoted cell) become spaces, and a message longer than ``MESSAGE_MAX_CHARS`` is cut."""
    text = " ".join(part.strip() for part in message.splitlines() if part.strip())
    if len(text) > MESSAGE_MAX_CHARS:
        text = text[: MESSAGE_MAX_CHARS - 5] + " ..."
    return text


def _enable_cache() -> None:
    from ._cache import enable_compilation_cache, return_freed_memory

    return_freed_memory()  # a long trial's temporaries go back to the system (ikfit._cache)
    if os.environ.get("IKFIT_CACHE", "").strip().lower() in ("off", "0", "no", "false"):
        return

    try:
        enable_compilation_cache()
    except IkfitError as e:
        print(f"ikfit: warning: compilation cache off: {e}", file=sys.stderr)


class _TrialProgress:
    """A progress bar over a batch's trials, on stderr."""

    def __init__(self, stream=None):
        self.stream = stream or sys.stderr
        self.failed = 0

    def __call__(self, done: int, total: int, row) -> None:
        self.failed += row.status == "failed"
        width = 30
        filled = int(width * done / max(total, 1))
        self.stream.write(
            f"\rtrials [{'#' * filled}{'.' * (width - filled)}] {done}/{total}"
            + (f" ({self.failed} failed)" if self.failed else "")
        )
        if done >= total:
            self.stream.write("\n")
        self.stream.flush()


def _config_and_options(args):
    """The config argument and the ``RunOptions`` that ``run`` and ``batch`` share, from either
    command's arguments."""
    from ._pipeline import RunOptions

    if args.subject and args.config:
        raise IkfitError("--subject already holds a config; give one of -c and --subject")
    options = RunOptions(method=args.method, rate=args.rate, up=args.up,
                         calibrate=args.calibrate, static=args.static, robust=args.robust,
                         prior=args.prior, lowpass_hz=args.lowpass,
                         trade_back=not args.keep_labels)  # fmt: skip
    return args.subject or args.config, options


def _batch(args) -> int:
    from ._batch import SUMMARY_NAME, batch, format_table

    config, options = _config_and_options(args)
    rows = batch(
        args.inputs,
        args.output,
        config=config,
        workers=args.workers,
        scheduler=args.scheduler,
        force=args.force,
        progress=_TrialProgress(),
        options=options,
        extras={"angles": args.angles, "markers_out": args.markers_out, "osim": args.osim,
                "report": args.report},  # fmt: skip
    )
    print(format_table(rows))
    print(f"summary    {Path(args.output) / SUMMARY_NAME}")
    return 1 if any(r.status == "failed" for r in rows) else 0


def _run(args) -> int:
    import dataclasses

    from ._pipeline import format_summary, run, write_extras

    if args.demo:  # the built-in walk, then the same run as for a file
        if args.input:
            raise IkfitError("--demo takes no input file")
        if not (args.config or args.subject):
            args.config = "paper"
    elif not args.input:
        raise IkfitError("ikfit run needs an input file (or --demo)")
    for opt, value, allowed in (("--angles", args.angles, (".csv", ".mot")),
                                ("--markers-out", args.markers_out, (".trc", ".csv")),
                                ("--osim", args.osim, (".osim",))):  # fmt: skip
        if value is not None and Path(value).suffix.lower() not in allowed:
            raise IkfitError(f"{opt} {value}: expected a {' or '.join(allowed)} file")
    config, options = _config_and_options(args)
    inp = args.input
    if args.demo:
        inp, options = _demo_input(args.output), dataclasses.replace(options, rate=60.0)
    result = run(inp, config=config, output=args.output, progress=_Progress(),
                 **options.run_kwargs())  # fmt: skip
    print(format_summary(result))
    report = result.output.with_suffix(".html") if args.report else None
    for extra in write_extras(result, angles=args.angles, markers_out=args.markers_out,
                              osim=args.osim, report=report):  # fmt: skip
        print(f"wrote      {extra}")
    return _verdict(result)


def _verdict(result) -> int:
    """0 for a plausible fit; else EXIT_IMPLAUSIBLE, with one closing line (each problem was
    warned about on its own line as the run found it)."""
    if result.ok:
        return 0
    print(f"ikfit: implausible fit: {len(result.problems)} problem(s) above; the outputs are "
          f"written for inspection but cannot be trusted (exit status {EXIT_IMPLAUSIBLE})",
          file=sys.stderr)  # fmt: skip
    return EXIT_IMPLAUSIBLE


def _demo_input(output) -> Path:
    """``--demo``: write the built-in treadmill walk as a CSV beside the BVH (default
    ``ikfit_demo.bvh``); its path, the run's input."""
    from ._demo import demo_markers
    from .io._csv import write_csv

    out = Path(output or "ikfit_demo.bvh")
    if out.suffix.lower() != ".bvh":
        raise IkfitError(f"demo output {out} should end in .bvh")
    csv_path = out.with_suffix(".csv")
    data, _ = demo_markers()
    write_csv(csv_path, data)
    print(
        f"demo: synthetic treadmill walk (10 markers, 60 fps, 300 frames, 5.6 km/h) -> {csv_path}"
    )
    return csv_path


def _calibrate(args) -> int:
    from ._pipeline import calibrate_file

    subject, cfg = calibrate_file(args.input, config=args.config, output=args.output,
                                  rate=args.rate, up=args.up)  # fmt: skip
    print(f"calibrated {len(subject.markers)} markers on {len(subject.frames)} frames of "
          f"{args.input} (config {cfg.name}): marker RMS {subject.rms_mm:.2f} mm")  # fmt: skip
    print("scales     " + ", ".join(f"{k} {v:.3f}" for k, v in subject.scales.items()))
    print(f"wrote      {args.output} and {Path(args.output).with_suffix('.bvh')}")
    return 0


def _synth(args) -> int:
    from ._compare import default_markers, synth
    from ._pipeline import resolve_config
    from .io._bvh import read_bvh
    from .io._trc import write_trc

    out = Path(args.output)
    if out.suffix.lower() != ".trc":
        raise IkfitError(f"synth output {out}: expected a .trc file")
    bvh = read_bvh(args.motion, unit=args.unit)
    cfg = None
    if args.config:
        cfg = resolve_config(args.config)
        if cfg.skeleton.names != bvh.skeleton.names:
            raise IkfitError(f"config {args.config}: its skeleton is not the motion's")
        markers = list(cfg.markers)
    else:
        markers = default_markers(bvh.skeleton, seed=args.seed)
    trial = synth(bvh.skeleton, bvh.motion, markers, rate=bvh.rate, soft_tissue_mm=args.soft_tissue,
                  noise_mm=args.noise, gaps=args.gaps, misplace_mm=args.misplace, seed=args.seed,
                  name=out.stem, config=cfg)  # fmt: skip
    write_trc(out, trial.data, protect=(args.motion,))
    toml = out.with_suffix(".toml")
    from ._config import config_toml
    from ._pipeline import write_text

    text = config_toml(trial.config.replace(input_up="y"), str(Path(args.motion).resolve()),
                       header=["ikfit synth: nominal (misplaced) marker offsets for " + out.name])  # fmt: skip
    write_text(toml, text, protect=(args.motion,))
    print(f"synthetic trial: {trial.data.n_frames} frames at {trial.data.rate:g} Hz, "
          f"{trial.data.n_markers} markers (soft tissue {args.soft_tissue:g} mm, noise "
          f"{args.noise:g} mm, gaps {100 * args.gaps:g} %, offsets off by {args.misplace:g} mm)")  # fmt: skip
    print(f"wrote      {out} and {toml}  (truth: {args.motion})")
    return 0


def _inspect(args) -> int:
    from ._inspect import format_inspection
    from .io._detect import detect_format, read_markers

    path = Path(args.input)
    if not path.is_file():
        raise IkfitError("input file not found", path=path)
    from ._clusters import propose
    from ._detect_preset import MIN_COVERAGE, choose_preset, match_presets

    fmt = detect_format(path)
    data = read_markers(path)
    matches = match_presets(data.names)
    line = matches[0].describe() if matches else None
    proposal = None
    try:
        match = choose_preset(data)
    except IkfitError:  # no preset: where the names say the segments, a config from them
        proposal = propose(data.names)
        need = f"a preset needs {100 * MIN_COVERAGE:.0f} % of its markers"
        line = f"none ({'best ' + line + '; ' if line else ''}{need})"
    else:  # the markers it lacks that their names place: ikfit run fits them when calibrating
        from ._clusters import extra_markers
        from ._config import preset_config

        extra = [m.name for m in extra_markers(preset_config(match.preset), data.names)]
        if extra:
            line = (f"{match.describe()}; {len(extra)} of those placed by name, fitted when "
                    f"calibrating ({', '.join(extra)})")  # fmt: skip
    print(format_inspection(data, fmt, preset_match=line, proposal=proposal))
    return 0


def _bvh_and_markers(args):
    """The BVH in its unit (``--unit``, else the unit of the preset whose skeleton it is, else
    cm: a BVH states none) and the markers, their up axis ``--up`` where given (else the file's,
    else the markers' when drawn: ``ikfit._up_axis.markers_in_bvh_world``)."""
    from ._config import preset_unit
    from .io._bvh import read_bvh
    from .io._detect import read_markers

    bvh = read_bvh(args.bvh, unit=args.unit or "cm")
    unit = args.unit or preset_unit(bvh.skeleton) or "cm"
    if unit != bvh.skeleton.unit:
        bvh = read_bvh(args.bvh, unit=unit)
    markers = read_markers(args.markers) if args.markers else None
    if markers is not None and args.up:
        markers = markers.replace(up=args.up)
    return bvh, markers


def _render(args) -> int:
    from ._render import render_animation, render_strip

    bvh, markers = _bvh_and_markers(args)
    out = Path(args.output)
    if args.strip:
        png = out if out.suffix.lower() == ".png" else out.with_suffix(".png")
        render_strip(bvh, png, n=args.strip, markers=markers)
        print(f"wrote {png}")
    if out.suffix.lower() in (".gif", ".mp4"):
        render_animation(bvh, out, markers=markers, view=args.view, fps=args.fps, step=args.step)
        print(f"wrote {out}")
    elif not args.strip:
        raise IkfitError(f"output {out}: expected .gif or .mp4 (or --strip N with a .png)")
    return 0


def _view(args) -> int:
    import webbrowser

    from ._viewer import read_result_flags, viewer_server, write_viewer

    bvh, markers = _bvh_and_markers(args)
    flags = read_result_flags(args.result) if args.result else None
    out = Path(args.output) if args.output else Path(args.bvh).with_suffix(".html")
    write_viewer(bvh, out, markers=markers, flags=flags, unit=bvh.skeleton.unit)
    print(f"wrote {out}")
    if args.serve:
        srv = viewer_server(out, port=args.port)
        print(f"serving {srv.url} (Ctrl-C stops)")
        webbrowser.open(srv.url)
        try:
            srv.serve_forever()
        except KeyboardInterrupt:
            pass
        finally:
            srv.server_close()
    return 0


if __name__ == "__main__":  # pragma: no cover
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    sys.exit(main())
