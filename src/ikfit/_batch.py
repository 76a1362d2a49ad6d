"""Many trials at once: ``ikfit batch``. Each trial is one :func:`ikfit.run` (read, fit, write the
BVH atomically) in a worker; a bad file becomes a failed row with its one-line error and never
stops the batch.

Where trials run:

- ``workers=1``: in this process, one after the other (the compiled scan is reused by every trial
  of the same skeleton, marker set and length bucket);
- ``workers=N`` (default: the CPU count, at most the number of trials): a local process pool with
  the ``spawn`` start method (JAX's threads do not survive ``fork``); each worker compiles once;
- ``scheduler="tcp://HOST:PORT"``: a Dask distributed cluster (``pip install "dask[distributed]"``).
  Workers read the inputs and write the outputs themselves, so the paths must be visible to them
  (a shared file system).

If the calling process has JAX's persistent compilation cache on (:func:`ikfit._cache.
enable_compilation_cache`, as the CLI does), local workers use the same folder and cluster
workers their own default one, so only the first worker to meet a kind of trial compiles it.

Resuming: a trial whose output BVH is newer than its input (and than the config file, when one is
given), and whose extra outputs asked for exist, is skipped (``status="skipped"``) unless
``force``. The summary is written to
``OUT_DIR/ikfit_batch.csv`` (atomically) after every batch.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import glob
import io
import math
import os
import time
import warnings
from collections.abc import Callable, Iterable
from pathlib import Path

from ._atomic import atomic_write
from ._config import Config
from ._errors import IkfitError, IkfitWarning

SUMMARY_NAME = "ikfit_batch.csv"
MARKER_SUFFIXES = (".c3d", ".trc", ".csv", ".tsv")  # what a folder given as input contributes
STATUSES = ("ok", "skipped", "failed")


@dataclasses.dataclass(frozen=True)
class TrialRow:
    """One trial of a batch. Figures are NaN / 0 where the trial was skipped or failed."""

    input: str
    output: str
    status: str  # "ok", "skipped" (output up to date) or "failed" (an error, or an implausible fit)
    preset: str = ""
    frames: int = 0
    rms_mm: float = math.nan
    max_mm: float = math.nan
    not_converged: int = 0
    seconds: float = 0.0  # wall time of the trial in its worker (read + fit + write)
    compile_seconds: float = 0.0  # making the run's programs ready (calibration's, the fit's)
    error: str = ""  # the one-line IkfitError of a failed trial
    warnings: tuple[str, ...] = ()  # IkfitWarnings the trial raised (missing markers ...)

    @property
    def ok(self) -> bool:
        return self.status != "failed"


COLUMNS = tuple(f.name for f in dataclasses.fields(TrialRow))


def expand_inputs(inputs: Iterable, *, exclude: Path | None = None) -> list[Path]:
    """Files, folders (their marker files, not recursive) and globs (``**`` recursive) -> unique
    files in the order given. A path that does not exist or a glob that matches nothing is an
    error (a bad argument, before any work starts). Files under ``exclude`` are left out."""
    out: list[Path] = []
    seen: set[Path] = set()
    ex = exclude.resolve() if exclude is not None else None

    def add(p: Path) -> None:
        r = p.resolve()
        if r in seen or (ex is not None and (r == ex or ex in r.parents)):
            return
        seen.add(r)
        out.append(p)

    for item in inputs:
        text = str(item)
        p = Path(text)
        if p.is_dir():
            for f in sorted(p.iterdir()):
                if f.is_file() and f.suffix.lower() in MARKER_SUFFIXES and f.name != SUMMARY_NAME:
                    add(f)
        elif p.is_file():
            add(p)
        elif glob.has_magic(text):
            hits = sorted(Path(h) for h in glob.glob(text, recursive=True) if Path(h).is_file())
            if not hits:
                raise IkfitError(f"no files match {text!r}")
            for h in hits:
                add(h)
        else:
            raise IkfitError("input not found (expected a file, a folder or a glob)", path=p)
    if not out:
        raise IkfitError("no marker files to convert in the inputs given")
    return out


def output_paths(inputs: list[Path], out_dir: Path) -> list[Path]:
    """``OUT_DIR/<stem>.bvh``; where two inputs share a stem, ``<folder>-<name>.bvh`` (and a
    counter if that still collides), so no trial overwrites another's output."""
    stems: dict[str, int] = {}
    for p in inputs:
        stems[p.stem.lower()] = stems.get(p.stem.lower(), 0) + 1
    taken: set[str] = set()
    out = []
    for p in inputs:
        name = f"{p.stem}.bvh" if stems[p.stem.lower()] == 1 else f"{p.parent.name}-{p.name}.bvh"
        base, k = name[:-4], 1
        while name.lower() in taken:
            k += 1
            name = f"{base}-{k}.bvh"
        taken.add(name.lower())
        out.append(out_dir / name)
    return out


def up_to_date(inp: Path, out: Path, config_path: Path | None) -> bool:
    """The output exists and is newer than the input and the config file."""
    try:
        t_out = out.stat().st_mtime_ns
        if t_out <= inp.stat().st_mtime_ns:
            return False
        return config_path is None or t_out > config_path.stat().st_mtime_ns
    except OSError:
        return False


def _config_file(config) -> Path | None:
    """The TOML file behind a config argument (None for a preset name or an in-memory Config)."""
    if config is None:
        return None
    if isinstance(config, Config):
        return config.path
    p = Path(config)
    return p if p.is_file() else None


def run_trial(inp: str, out: str, config=None, cache: str | bool | None = None,
              options=None, extras: dict | None = None) -> TrialRow:  # fmt: skip
    """Convert one trial and describe it as a row; any error becomes a failed row (this is what
    a worker runs; ``cache``: a compilation cache folder to use, ``True`` for the worker's
    default one, ``None`` to leave JAX's setting alone; ``options``: the ``RunOptions`` of
    every trial; ``extras``: the other outputs to write beside the BVH, see :func:`batch`)."""
    t0 = time.perf_counter()
    if cache is not None:  # a worker process (or the CLI's): set up as ikfit run sets up
        from ._blas import scipy_lapack_alone
        from ._cache import enable_compilation_cache, return_freed_memory

        scipy_lapack_alone()
        return_freed_memory()
        try:
            enable_compilation_cache(None if cache is True else cache)
        except IkfitError:
            pass  # no cache folder: the trial still runs, it only compiles
    from ._pipeline import run, write_extras

    caught: list[str] = []
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always", IkfitWarning)
        try:
            r = run(inp, config=config, output=out,
                    **(options.run_kwargs() if options is not None else {}))  # fmt: skip
            write_extras(r, **extra_paths(Path(out), extras or {}))
        except Exception as e:  # noqa: BLE001 - a trial's failure is reported, never fatal
            msg = (
                str(e) if isinstance(e, IkfitError) else f"internal error: {type(e).__name__}: {e}"
            )
            return TrialRow(
                str(inp), str(out), "failed", seconds=time.perf_counter() - t0,
                error=" ".join(msg.split()), warnings=_messages(seen),
            )  # fmt: skip
        caught = _messages(seen)
    f = r.fit
    sparse = ~f.fitted
    return TrialRow(
        input=str(inp),
        output=str(out),
        # an implausible fit is written (for inspection) but is no success
        status="ok" if r.ok else "failed",
        error="" if r.ok else "implausible fit: " + "; ".join(" ".join(p.split())
                                                              for p in r.problems),
        preset=r.chosen.preset if r.chosen is not None else (r.config.name or str(r.config.path)),
        frames=f.n_frames,
        rms_mm=f.rms_mm(),
        max_mm=f.max_mm(),
        not_converged=int((~f.converged & ~sparse).sum()),
        seconds=time.perf_counter() - t0,
        compile_seconds=r.compile_seconds,
        warnings=caught,
    )


EXTRA_FORMATS = {"angles": ("csv", "mot"), "markers_out": ("trc", "csv")}


def extra_paths(bvh: Path, extras: dict) -> dict:
    """``write_extras``' paths for one trial of a batch, beside its BVH: ``<trial>.csv`` or
    ``.mot`` (angles), ``<trial>.markers.trc`` or ``.csv`` (fitted markers), ``<trial>.osim``,
    ``<trial>.html`` (+ ``.json``, the report)."""
    unknown = set(extras) - {"angles", "markers_out", "osim", "report"}
    if unknown:
        raise IkfitError(f"batch extras: unknown {', '.join(sorted(unknown))}")
    paths = {}
    for key, formats in EXTRA_FORMATS.items():
        fmt = extras.get(key)
        if fmt is None:
            continue
        if fmt not in formats:
            raise IkfitError(f"batch extras: {key} {fmt!r} is not one of {', '.join(formats)}")
        middle = ".markers" if key == "markers_out" else ""
        paths[key] = bvh.with_suffix(f"{middle}.{fmt}")
    if extras.get("osim"):
        paths["osim"] = bvh.with_suffix(".osim")
    if extras.get("report"):
        paths["report"] = bvh.with_suffix(".html")
    return paths


def _messages(seen) -> tuple[str, ...]:
    return tuple(
        " ".join(str(w.message).split()) for w in seen if issubclass(w.category, IkfitWarning)
    )


def _active_cache_dir() -> str | None:
    """The persistent compilation cache folder this process uses, if any."""
    import jax

    return jax.config.jax_compilation_cache_dir or None


def batch(
    inputs: Iterable,
    out_dir,
    *,
    config=None,
    workers: int | None = None,
    scheduler: str | None = None,
    force: bool = False,
    progress: Callable[[int, int, TrialRow], None] | None = None,
    options=None,
    extras: dict | None = None,
) -> list[TrialRow]:
    """Convert every marker file of ``inputs`` (files, folders, globs) to ``out_dir/<stem>.bvh``;
    returns one row per trial in input order and writes them to ``out_dir/ikfit_batch.csv``.

    ``config``: a preset name, a TOML path or a Config for every trial (default: each trial's
    best-matching preset). ``progress(done, total, row)`` is called as each trial finishes (skipped
    ones first). ``options``: the ``ikfit.RunOptions`` of every trial (``ikfit run``'s options;
    default: ``run``'s defaults, so each trial's subject model identified from the trial itself).
    ``extras``: the other outputs :func:`ikfit._pipeline.write_extras` writes, per trial beside
    its BVH: ``{"angles": "csv" | "mot", "markers_out": "trc" | "csv", "osim": bool,
    "report": bool}`` (absent or None/False: not written; see :func:`extra_paths`). Bad
    arguments (no inputs, a bad config or extra, a missing static trial, an output folder that
    cannot be made) raise IkfitError before any trial runs; a bad trial is a failed row.
    """
    out_dir = Path(out_dir)
    if workers is not None and workers < 1:
        raise IkfitError(f"--workers must be at least 1, got {workers}")
    if out_dir.exists() and not out_dir.is_dir():
        raise IkfitError("output folder is a file", path=out_dir)
    files = expand_inputs(inputs, exclude=out_dir)
    extra_paths(out_dir / "trial.bvh", extras or {})  # a bad extra fails before any work
    if options is not None and options.static is not None:
        static = Path(options.static)
        if not static.is_file():
            raise IkfitError("static trial not found", path=static)
        options = dataclasses.replace(options, static=str(static.resolve()))  # for any worker
    if config is not None:  # a bad config is a bad argument: fail before any work
        from ._pipeline import resolve_config

        resolve_config(config)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise IkfitError(f"cannot create the output folder: {e.strerror}", path=out_dir) from None
    outs = output_paths(files, out_dir)
    cfg_file = _config_file(config)
    cfg_arg = str(config) if isinstance(config, Path) else config

    rows: list[TrialRow | None] = [None] * len(files)
    todo = []
    done = 0
    for k, (inp, out) in enumerate(zip(files, outs, strict=True)):
        wanted = extra_paths(out, extras or {}).values()  # an extra asked for now is made
        if not force and up_to_date(inp, out, cfg_file) and all(p.is_file() for p in wanted):
            rows[k] = TrialRow(str(inp), str(out), "skipped")
            done += 1
            if progress:
                progress(done, len(files), rows[k])
        else:
            todo.append(k)

    def finished(k: int, row: TrialRow) -> None:
        nonlocal done
        rows[k] = row
        done += 1
        if progress:
            progress(done, len(files), row)

    if todo:
        cache = _active_cache_dir()
        jobs = [(str(files[k]), str(outs[k]), cfg_arg) for k in todo]
        if scheduler is not None:
            _run_dask(scheduler, todo, jobs, cache is not None, finished, options, extras)
        elif (workers or 0) == 1 or len(todo) == 1 and workers is None:
            for k, job in zip(todo, jobs, strict=True):
                finished(k, run_trial(*job, None, options, extras))
        else:
            n = min(workers or os.cpu_count() or 1, len(todo))
            _run_pool(n, todo, jobs, cache, finished, options, extras)
    result = [r for r in rows if r is not None]
    write_summary_csv(out_dir / SUMMARY_NAME, result)
    return result


@contextlib.contextmanager
def _worker_environment():
    """The environment spawned workers start with: one OpenBLAS thread (``ikfit._blas``: a
    worker's spinning BLAS threads slowed the others' trials 4-20x on two cores), unless set."""
    from ._blas import VARIABLE, one_thread

    before = os.environ.get(VARIABLE)
    one_thread()
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(VARIABLE, None)


def _run_pool(n: int, todo, jobs, cache, finished, options=None, extras=None) -> None:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = multiprocessing.get_context("spawn")
    with _worker_environment(), ProcessPoolExecutor(max_workers=n, mp_context=ctx) as pool:
        futures = {
            pool.submit(run_trial, *job, cache, options, extras): k
            for k, job in zip(todo, jobs, strict=True)
        }
        for fut in as_completed(futures):
            k = futures[fut]
            try:
                row = fut.result()
            except Exception as e:  # noqa: BLE001 - a worker that died (out of memory, a signal)
                inp, out, _ = jobs[todo.index(k)]
                row = TrialRow(inp, out, "failed", error=f"worker failed: {type(e).__name__}: {e}")
            finished(k, row)


def _run_dask(address: str, todo, jobs, cache: bool, finished, options=None,
              extras=None) -> None:  # fmt: skip
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise IkfitError(
            '--scheduler needs Dask: pip install "dask[distributed]" (or ikfit[cluster])'
        ) from None
    try:
        client = Client(address, timeout=30)
    except (OSError, TimeoutError) as e:
        raise IkfitError(f"cannot reach the Dask scheduler {address}: {e}") from None
    with client:
        futures = {
            client.submit(run_trial, *job, True if cache else None, options, extras, pure=False): k
            for k, job in zip(todo, jobs, strict=True)
        }
        for fut in as_completed(list(futures)):
            k = futures[fut]
            try:
                row = fut.result()
            except Exception as e:  # noqa: BLE001 - a worker lost by the cluster
                inp, out, _ = jobs[todo.index(k)]
                row = TrialRow(inp, out, "failed", error=f"worker failed: {type(e).__name__}: {e}")
            finished(k, row)


def write_summary_csv(path, rows: list[TrialRow]) -> None:
    """One line per trial, :data:`COLUMNS` in order (warnings joined with ``"; "``)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for r in rows:
        d = dataclasses.asdict(r)
        d["warnings"] = "; ".join(r.warnings)
        w.writerow([_cell(d[c]) for c in COLUMNS])
    with atomic_write(path) as f:
        f.write(buf.getvalue())


def _cell(v) -> str:
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.4f}"
    return str(v)


def format_table(rows: list[TrialRow]) -> str:
    """The end-of-batch table a user reads, and a totals line."""
    head = ("file", "preset", "frames", "RMS mm", "max mm", "not conv", "seconds", "status")
    body = []
    for r in rows:
        num = r.status == "ok"
        body.append((
            Path(r.input).name,
            r.preset,
            str(r.frames) if num else "",
            f"{r.rms_mm:.2f}" if num else "",
            f"{r.max_mm:.2f}" if num else "",
            str(r.not_converged) if num else "",
            f"{r.seconds:.2f}" if r.status != "skipped" else "",
            "up to date" if r.status == "skipped" else r.status,
        ))  # fmt: skip
    widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
    right = {2, 3, 4, 5, 6}

    def line(cells):
        return "  ".join(
            c.rjust(widths[i]) if i in right else c.ljust(widths[i]) for i, c in enumerate(cells)
        ).rstrip()

    lines = [line(head), line(["-" * w for w in widths]), *(line(b) for b in body)]
    for r in rows:
        if r.status == "failed":
            lines.append(f"failed  {r.error}")
    n = {s: sum(r.status == s for r in rows) for s in STATUSES}
    frames = sum(r.frames for r in rows)
    lines.append(
        f"{len(rows)} trials: {n['ok']} converted ({frames} frames), "
        f"{n['skipped']} up to date, {n['failed']} failed"
    )
    return "\n".join(lines)
