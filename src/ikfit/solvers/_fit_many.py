"""Many trials of one skeleton and marker set fitted at once: the per-trial scan of
:func:`ikfit.solvers._least_squares.fit` under ``jax.vmap``, trials padded (zero weights) to the
same length, chunk by chunk, each trial carrying its own warm start.

Every frame's solve is a small problem (tens of channels), so one trial leaves a CPU's vector
units and a GPU mostly idle; vmapping puts the trials side by side in every operation. The
batched solver loop runs until the slowest trial of the batch has converged at that frame (the
others take masked steps that change nothing), so results equal trial-by-trial fits to the
solver's tolerance, not bit for bit. On a GPU this is where the batch dimension belongs (with
``jax.device_put`` of the batch to the accelerator; nothing here is CPU-specific).
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from .._errors import IkfitError
from .._kinematics import MarkerModel
from ._least_squares import FitResult, _setup, drive
from ._options import SolverOptions


def fit_many(
    model: MarkerModel,
    positions: Sequence[np.ndarray],
    options: SolverOptions | None = None,
    *,
    weights: Sequence[float] | np.ndarray | None = None,
    q_inits: Sequence[np.ndarray | None] | None = None,
    limits: dict | None = None,
    slack_mm: Sequence[float] | np.ndarray | None = None,
    rate: float | None = None,
) -> list[FitResult]:
    """Fit each array of ``positions`` (each (frames, markers, 3), skeleton units, BVH axes, NaN
    gaps, columns in ``model.names`` order; lengths may differ) as :func:`fit` would -- the same
    problem (limits, slack, fresh starts, retries), through the same chunk loop
    (``ikfit.solvers._least_squares.drive``) -- all in one vmapped scan. ``weights``, ``limits``
    ``slack_mm`` and ``rate`` are shared; ``q_inits`` gives each trial's frame-0 start (default: a rigid
    alignment of the body root). ``seconds`` and ``compile_seconds`` of each result are the
    whole batch's."""
    t0 = time.perf_counter()
    options = options if options is not None else SolverOptions()
    positions = list(positions)
    if not positions:
        raise IkfitError("fit_many: no trials")
    inits = list(q_inits) if q_inits is not None else [None] * len(positions)
    if len(inits) != len(positions):
        raise IkfitError(f"fit_many: {len(inits)} q_inits for {len(positions)} trials")
    setups = [_setup(model, p, weights, q, options, limits, slack_mm, rate=rate)
              for p, q in zip(positions, inits, strict=True)]  # fmt: skip
    outs, compile_s, _ = drive(setups, options)
    seconds = time.perf_counter() - t0
    return [o.result(model, options, seconds, compile_s) for o in outs]
