"""One BLAS thread in the processes ikfit runs itself (the CLI and ``ikfit batch``'s workers).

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

VARIABLE = "OPENBLAS_NUM_THREADS"


def one_thread(env: MutableMapping[str, str] = os.environ) -> None:
    """Ask for one OpenBLAS thread in ``env`` (this process's environment, or a child's), unless
    the user chose a number."""
    env.setdefault(VARIABLE, "1")
