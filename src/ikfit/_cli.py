"""``ikfit run | inspect``: argument parsing over the pipeline, nothing more.

Bad input prints one line (``ikfit: error: ...``) and exits with code 2; nothing is written.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

from ._errors import IkfitError, IkfitWarning

PROGRESS_MIN_FRAMES = 2000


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


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="ikfit", description="Motion-capture markers to BVH joint angles.")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="fit a capture and write a BVH")
    r.add_argument("input", nargs="?", help="marker file (.trc, .csv, .c3d, .tsv ...)")
    r.add_argument(
        "-c",
        "--config",
        help="config TOML or preset name (default: the preset whose markers match the file best)",
    )
    r.add_argument("-o", "--output", help="output BVH (default: INPUT with .bvh)")
    r.add_argument("--method", choices=("lsq", "analytic"), help="override [solver] method")
    r.add_argument("--rate", type=float, help="frame rate in Hz where the file has none")
    r.add_argument("--up", choices=("x", "y", "z"), help="up axis of the marker file")
    r.add_argument(
        "--demo",
        action="store_true",
        help="make the built-in treadmill walk (CSV beside the BVH) and fit it",
    )
    i = sub.add_parser("inspect", help="describe a marker file")
    i.add_argument("input")
    v = sub.add_parser("view", help="write an offline HTML 3-D viewer of a BVH and its markers")
    v.add_argument("bvh")
    v.add_argument("--markers", help="the marker file the BVH was fitted to")
    v.add_argument("--result", help="a result JSON with flagged frames")
    v.add_argument("-o", "--output", help="viewer HTML (default: BVH with .html)")
    v.add_argument(
        "--unit",
        default=None,
        help="the BVH's length unit (default: in for the paper skeleton, else cm)",
    )
    v.add_argument("--up", choices=("x", "y", "z"), help="up axis of the marker file")
    v.add_argument("--serve", action="store_true", help="serve it on localhost and open a browser")
    v.add_argument("--port", type=int, default=8000)
    return p


def main(argv: list[str] | None = None) -> int:
    try:
        args = _parser().parse_args(argv)
    except _UsageError as e:
        print(f"ikfit: error: {_one_line(str(e))}", file=sys.stderr)
        return 2
    with warnings.catch_warnings():
        warnings.simplefilter("always", IkfitWarning)
        warnings.showwarning = _show_warning
        try:
            if args.command == "run":
                return _run(args)
            if args.command == "view":
                return _view(args)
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


def _run(args) -> int:
    from ._pipeline import format_summary, run

    if args.demo:
        if args.input:
            raise IkfitError("--demo takes no input file")
        return _demo(args)
    if not args.input:
        raise IkfitError("ikfit run needs an input file (or --demo)")
    result = run(
        args.input,
        config=args.config,
        output=args.output,
        method=args.method,
        rate=args.rate,
        up=args.up,
        progress=_Progress(),
    )
    print(format_summary(result))
    return 0


def _demo(args) -> int:
    from ._demo import demo_markers
    from ._pipeline import format_summary, run
    from .io._csv import write_csv

    out = Path(args.output or "ikfit_demo.bvh")
    if out.suffix.lower() != ".bvh":
        raise IkfitError(f"demo output {out} should end in .bvh")
    csv_path = out.with_suffix(".csv")
    data, _ = demo_markers()
    write_csv(csv_path, data)
    print(
        f"demo: synthetic treadmill walk (10 markers, 60 fps, 300 frames, 5.6 km/h) -> {csv_path}"
    )
    result = run(
        csv_path,
        config=args.config or "paper",
        output=out,
        method=args.method,
        rate=60.0,
        progress=_Progress(),
    )
    print(format_summary(result))
    return 0


def _inspect(args) -> int:
    from ._inspect import format_inspection
    from .io._detect import detect_format, read_markers

    path = Path(args.input)
    if not path.is_file():
        raise IkfitError("input file not found", path=path)
    from ._detect_preset import match_presets

    fmt = detect_format(path)
    data = read_markers(path)
    matches = match_presets(data.names)
    print(format_inspection(data, fmt, preset_match=matches[0].describe() if matches else None))
    return 0


def _view(args) -> int:
    import webbrowser

    from ._viewer import read_result_flags, viewer_server, write_viewer
    from .io._bvh import read_bvh
    from .io._detect import read_markers

    bvh = read_bvh(args.bvh, unit=args.unit or "cm")
    unit = args.unit or ("in" if "Left Collar" in bvh.skeleton.names else "cm")
    markers = read_markers(args.markers) if args.markers else None
    if markers is not None and (args.up or markers.up is None):
        from ._detect_preset import detect_up

        markers = markers.replace(up=args.up or detect_up(markers))
    flags = read_result_flags(args.result) if args.result else None
    out = Path(args.output) if args.output else Path(args.bvh).with_suffix(".html")
    write_viewer(args.bvh, out, markers=markers, flags=flags, unit=unit)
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
