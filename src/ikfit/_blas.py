"""One BLAS thread in the processes ikfit runs itself (the CLI and ``ikfit batch``'s workers),
and scipy's LAPACK loaded there without ``scipy.linalg`` (:func:`scipy_lapack_alone`).

numpy and scipy bring OpenBLAS, and JAX's CPU LAPACK calls (the Cholesky factors of the
calibration's joint solve, a few dozen rows each) run on scipy's. OpenBLAS starts a thread per
core and its idle threads spin while they wait for work; on matrices this small they never help,
and where the cores are shared -- two batch workers on two cores, or any other busy process --
the spinning threads take the time the working ones need. Measured on this 2-core machine
(2026-12-19, the gait2354 walk's default run, four trials in a row in each of two processes at
once): 4-27 s a trial with OpenBLAS's default, 0.6-2.1 s with one thread; alone 0.6-1.0 s with
either. The variable is read when the library loads, so it is set before numpy is imported; a
value the user set is kept.
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping
from pathlib import Path

VARIABLE = "OPENBLAS_NUM_THREADS"


def one_thread(env: MutableMapping[str, str] = os.environ) -> None:
    """Ask for one OpenBLAS thread in ``env`` (this process's environment, or a child's), unless
    the user chose a number."""
    env.setdefault(VARIABLE, "1")


LAPACK_MODULES = ("cython_blas", "cython_lapack")


def scipy_lapack_alone() -> None:
    """Load scipy's two Cython BLAS/LAPACK modules without the ``scipy.linalg`` package around
    them, in a process ikfit runs itself, before JAX lowers its first LAPACK call.

    JAX's CPU LAPACK kernels are scipy's: the first lowering of a Cholesky or a triangular solve
    imports ``scipy.linalg.cython_blas`` and ``cython_lapack`` for their function tables, and
    that import runs ``scipy.linalg``'s ``__init__`` first -- 0.11-0.12 s of a warm run's
    "compiling", for modules ikfit never calls (measured 2026-12-22: ``prepare_lapack_call``
    0.113-0.123 s, 0.000 s after this, which itself takes 0.010-0.011 s). Loaded here under
    their own names, JAX finds them in ``sys.modules``; a later ``import scipy.linalg`` works as
    before (its compiled modules find the same two). Anything unexpected (no scipy, another
    layout, already loaded) leaves the import to JAX, as without this."""
    import importlib.machinery
    import importlib.util
    import sys

    if any(f"scipy.linalg.{name}" in sys.modules for name in LAPACK_MODULES):
        return
    try:
        import scipy

        folder = Path(scipy.__path__[0]) / "linalg"
        specs = []
        for name in LAPACK_MODULES:
            found = [folder / (name + s) for s in importlib.machinery.EXTENSION_SUFFIXES
                     if (folder / (name + s)).is_file()]  # fmt: skip
            if not found:
                return
            specs.append(importlib.util.spec_from_file_location(f"scipy.linalg.{name}", found[0]))
        for spec in specs:
            module = importlib.util.module_from_spec(spec)
            sys.modules[spec.name] = module
            try:
                spec.loader.exec_module(module)
            except Exception:
                del sys.modules[spec.name]
                raise
    except Exception:  # noqa: BLE001 -- an optimisation only: JAX imports them itself
        return
