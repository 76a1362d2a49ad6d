"""Compiled programs kept across processes as serialized ``jax.export`` programs, so that a repeat
run skips tracing and lowering, not only XLA's compile.

JAX's persistent compilation cache (``ikfit._cache``) is keyed on the lowered program, so every
process still traces the Python code and lowers it to StableHLO before it can look the compiled
program up: for a fit's scan that is ~2-3 s of a whole ``ikfit run`` (2026-12-18, this machine:
the gait2354 walk's first chunk, 3.3 s through the persistent cache, 1.0 s from its exported
program). :func:`filter_jit` is ``eqx.filter_jit`` (arrays traced, everything else static) that
looks a call up by a key of everything the traced program depends on and, while the persistent
cache is on (:func:`keep_in`; the CLI and batch workers turn it on), otherwise exports the
program once and writes it beside the compilation cache (``exported/``); with the cache off it
jits the program in memory. Either way the program compiles with :func:`compiler_options`.
Calling a deserialized program lowers only the call to it, whose compile the persistent cache
then finds.

The key (:func:`program_key`) is the SHA-256 of: the function's name; the static part of the
arguments, pickled (an equinox module's static fields, the solver's settings, numpy arrays held
as static data: by value); each traced leaf's path, shape, dtype and weak type; the source of
ikfit's modules and the versions of ikfit, JAX, jaxlib, equinox, lineax, optimistix and numpy;
JAX's x64 flag and the backend. Anything whose pickle is not the same in every process (a lambda, a set,
an object without a value-based pickle) gives no key, and the call runs as plain
``eqx.filter_jit``: a program is only ever looked up by what fully determines it.
"""

from __future__ import annotations

import functools
import hashlib
import pickle
import pickletools
import time
from collections.abc import Callable
from importlib import metadata
from pathlib import Path

import equinox as eqx
import jax
from jax import export

from ._atomic import atomic_write
from ._errors import IkfitError

_FOLDER: Path | None = None
# (start, end) wall times (time.time()) of the work that makes programs ready: JAX's monitoring
# spans of tracing, lowering and XLA's compile (or its persistent-cache load), and this module's
# reading or exporting of a program (compile_seconds)
_SPANS: list[tuple[float, float]] = []
_COMPILE_EVENTS = frozenset({
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
})  # fmt: skip
_UNORDERED = {"EMPTY_SET", "ADDITEMS", "FROZENSET"}  # pickle opcodes of sets
_PROGRAMS: dict[str, Callable | None] = {}  # key -> the jitted call of its program (None: none)


def _span(event: str, start: float, end: float, **_) -> None:
    if event in _COMPILE_EVENTS:
        _SPANS.append((start, end))


jax.monitoring.register_event_time_span_listener(_span)


def compile_seconds(since: float, until: float) -> float:
    """Wall seconds between ``since`` and ``until`` (``time.time()``) that this process spent
    making compiled programs ready -- tracing, lowering, XLA's compile or its persistent-cache
    load, reading or exporting a program -- each moment counted once (spans nest: a function
    traced inside another). What a first call cost beyond running the program."""
    spans = sorted((max(a, since), min(b, until)) for a, b in _SPANS if b > since and a < until)
    total, reached = 0.0, since
    for a, b in spans:
        if b > reached:
            total += b - max(a, reached)
            reached = b
    return total


def keep_in(folder: Path | None) -> None:
    """Keep exported programs in ``folder`` (None: keep none; :func:`filter_jit` is then plain
    ``eqx.filter_jit``)."""
    global _FOLDER
    _FOLDER = None if folder is None else Path(folder)


@functools.cache
def _environment() -> bytes:
    """What every key shares: ikfit's source and the versions of what traces and lowers it."""
    h = hashlib.sha256()
    root = Path(__file__).resolve().parent
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    for dist in ("ikfit", "jax", "jaxlib", "equinox", "lineax", "optimistix", "numpy"):
        try:
            h.update(f"{dist}={metadata.version(dist)};".encode())
        except metadata.PackageNotFoundError:
            h.update(f"{dist}=?;".encode())
    return h.digest()


def program_key(fun: Callable, args: tuple) -> str | None:
    """The key of ``fun(*args)``'s traced program (module docstring), None where the arguments'
    static part has no pickle that is the same in every process."""
    dynamic, static = eqx.partition(args, eqx.is_array)
    try:
        blob = pickle.dumps(static, protocol=5)
    except Exception:  # noqa: BLE001 -- a lambda, a local class ...: no key, plain jit
        return None
    if any(op.name in _UNORDERED for op, _, _ in pickletools.genops(blob)):
        return None  # a set's pickle follows its iteration order, which hashing randomises
    h = hashlib.sha256(_environment())
    h.update(f"{fun.__module__}.{fun.__qualname__};".encode())
    h.update(blob)
    for path, leaf in jax.tree_util.tree_flatten_with_path(dynamic)[0]:
        weak = bool(getattr(leaf, "weak_type", False))
        h.update(f"{jax.tree_util.keystr(path)}:{leaf.shape}:{leaf.dtype}:{weak};".encode())
    h.update(f"x64={jax.config.jax_enable_x64};{jax.default_backend()}".encode())
    return h.hexdigest()


def _flat(fun, args):
    """``fun`` as a function of the array leaves of arguments like ``args`` (their static part
    held), and those leaves: what a program is traced from, exported or in memory."""
    dynamic, static = eqx.partition(args, eqx.is_array)
    leaves, treedef = jax.tree_util.tree_flatten(dynamic)

    def flat(*xs):
        return fun(*eqx.combine(jax.tree_util.tree_unflatten(treedef, xs), static))

    flat.__name__ = flat.__qualname__ = fun.__name__
    return flat, leaves


def _export(fun, args):
    flat, leaves = _flat(fun, args)
    avals = [jax.ShapeDtypeStruct(x.shape, x.dtype, weak_type=bool(getattr(x, "weak_type", False)))
             for x in leaves]  # fmt: skip
    return export.export(jax.jit(flat))(*avals)


def _program(key: str, fun, args) -> Callable | None:
    """The jitted call of ``key``'s program: read from the folder, else exported and written;
    None where it cannot be exported (the caller runs plain jit)."""
    path = _FOLDER / "exported" / f"{key}.exported"
    exported = None
    try:
        exported = export.deserialize(bytearray(path.read_bytes()))
    except FileNotFoundError:
        pass
    except Exception:  # noqa: BLE001 -- a damaged or foreign file: export it afresh
        path.unlink(missing_ok=True)
    if exported is None:
        try:
            exported = _export(fun, args)
            data = exported.serialize()
        except Exception:  # noqa: BLE001 -- a host callback, an unexportable primitive ...
            return None
        try:  # all or nothing: a crash leaves no half-written program
            path.parent.mkdir(parents=True, exist_ok=True)
            with atomic_write(path, mode="wb") as f:
                f.write(bytes(data))
        except (OSError, IkfitError):
            pass  # a read-only cache folder: this process still uses the program

    def program(*xs):
        return exported.call(*xs)

    program.__name__ = program.__qualname__ = f"{fun.__name__}_exported"  # for JAX's logs
    return jax.jit(program, compiler_options=compiler_options())


def _in_memory(fun, args) -> Callable:
    """The jitted call of ``fun``'s program for arguments like ``args`` (their static part held,
    their array leaves its arguments) in this process only: what :func:`filter_jit` runs while
    no folder keeps programs, compiled with :func:`compiler_options` as a kept one is."""
    return jax.jit(_flat(fun, args)[0], compiler_options=compiler_options())


# XLA's CPU backend hands each matrix product to the YNNPACK library, and by default (jaxlib
# 0.10.2) also fuses the elementwise and reduction work around it into YNNPACK graphs. On a fit's
# products (tens of rows: the tree's normal equations, 96 x 18 x 96 on the CMU body) those graphs
# run slower than XLA's own loop fusions. With the products alone in YNNPACK (2026-12-22, this
# machine, steady frames/s of `fit`, 8,192 frames, processes alternated; benchmarks/README.md,
# "Start-up without scipy.linalg, XLA's fusions for small products") the paper's 10 markers went
# from 14,272-18,867 to 20,471-22,538 frames/s and the CMU body's 62 markers, plain least
# squares, from 2,571-3,359 to 2,635-3,645 (the robust default even: 2,783-2,812 against
# 2,791-2,891), with the same answers (marker RMS to 4 digits). An XLA without the option
# compiles with its defaults.
_CPU_OPTIONS = {"xla_cpu_experimental_ynn_fusion_type": "LIBRARY_FUSION_TYPE_INDIVIDUAL_DOT"}


@functools.cache
def compiler_options() -> dict[str, str]:
    """XLA options every ikfit program compiles with: ``_CPU_OPTIONS`` on the CPU where this XLA
    knows them (one trivial compile tells: an unknown option is an error), else none."""
    if jax.default_backend() != "cpu":
        return {}
    try:
        jax.jit(_option_probe, compiler_options=_CPU_OPTIONS).lower(1.0).compile()
    except Exception:  # noqa: BLE001 -- an XLA without the option: its defaults
        return {}
    return dict(_CPU_OPTIONS)


def _option_probe(x):
    return x + 1


def filter_jit(fun: Callable) -> Callable:
    """``eqx.filter_jit(fun)`` (positional arguments), its programs kept across processes while
    :func:`keep_in` names a folder (module docstring)."""
    jitted = eqx.filter_jit(fun)
    if "<" in fun.__qualname__:  # a lambda or a nested function: its name is no key
        return jitted

    @functools.wraps(fun)
    def call(*args):
        key = program_key(fun, args)
        if key is None:
            return jitted(*args)
        kept = _FOLDER is not None
        if key not in _PROGRAMS:
            start = time.time()
            _PROGRAMS[key] = _program(key, fun, args) if kept else _in_memory(fun, args)
            _SPANS.append((start, time.time()))
            first = True
        else:
            first = False
        program = _PROGRAMS[key]
        if program is None:
            return jitted(*args)
        leaves = _committed(jax.tree_util.tree_leaves(eqx.filter(args, eqx.is_array)))
        if kept or not first:
            return program(*leaves)
        try:  # an in-memory program's first call traces it: what jax.jit cannot take ...
            return program(*leaves)
        except Exception:  # noqa: BLE001 -- ... (outputs no arrays) runs as eqx.filter_jit
            _PROGRAMS[key] = None
            return jitted(*args)
    return call


def _committed(leaves: list) -> list:
    """``leaves`` all committed to the default device. A jitted call compiles once per pattern
    of committed and uncommitted arguments (``jax.device_put`` without a device gives the
    second, a deserialized program's results the first), so a fit's chunk fed the last chunk's
    carry, or a calibration solve fed the last solve's answer, compiled its program a second time
    -- each a lowering and a persistent-cache load (0.15-0.28 s on the full body, 2026-12-19)."""
    device = jax.config.jax_default_device or jax.devices()[0]
    return jax.device_put(leaves, device)


def forget() -> None:
    """Drop this process's loaded programs (``ikfit._cache.release_compiled_if_crowded``)."""
    _PROGRAMS.clear()
    _SPANS.clear()
