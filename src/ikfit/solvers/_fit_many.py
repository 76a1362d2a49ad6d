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

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._errors import IkfitError
from .._kinematics import MarkerModel
from ._least_squares import (
    FitResult,
    SolverOptions,
    _Outputs,
    _scan_chunk,
    _setup,
    chunk_length,
)


@eqx.filter_jit
def _fit_chunks(solver, fn, max_steps, problem, base, y_start, measured, w_sqrt, robust):
    """``_scan_chunk`` over a leading trials axis of ``base``, ``y_start``, ``measured``,
    ``w_sqrt``; the solver and the problem are shared."""
    return jax.vmap(
        lambda b, y, m, w: _scan_chunk(solver, fn, max_steps, problem, b, y, m, w, robust)
    )(base, y_start, measured, w_sqrt)


def fit_many(
    model: MarkerModel,
    positions: Sequence[np.ndarray],
    options: SolverOptions | None = None,
    *,
    weights: Sequence[float] | np.ndarray | None = None,
    q_inits: Sequence[np.ndarray | None] | None = None,
) -> list[FitResult]:
    """Fit each array of ``positions`` (each (frames, markers, 3), skeleton units, BVH axes, NaN
    gaps, columns in ``model.names`` order; lengths may differ) as :func:`fit` would, all in one
    vmapped scan. ``weights`` are shared; ``q_inits`` gives each trial's frame-0 start (default:
    a rigid alignment of the root). ``seconds`` and ``compile_seconds`` of each result are the
    whole batch's."""
    t0 = time.perf_counter()
    options = options if options is not None else SolverOptions()
    positions = list(positions)
    if not positions:
        raise IkfitError("fit_many: no trials")
    inits = list(q_inits) if q_inits is not None else [None] * len(positions)
    if len(inits) != len(positions):
        raise IkfitError(f"fit_many: {len(inits)} q_inits for {len(positions)} trials")
    setups = [_setup(model, p, weights, q, options) for p, q in zip(positions, inits, strict=True)]
    s0 = setups[0]
    cast = lambda a: jnp.asarray(a, s0.dtype)  # noqa: E731
    total = max(s.n_rows for s in setups)
    chunk = chunk_length(total, options)
    outs = [_Outputs(s, model.skeleton.n_channels) for s in setups]
    base = cast(np.stack([s.base for s in setups]))
    starts = [s.start(cast) for s in setups]
    y_last = tuple(jnp.stack([st[k] for st in starts]) for k in range(3))
    compile_s = 0.0
    done = 0
    while done < total:
        parts = []
        for s in setups:
            n = max(min(chunk, s.n_rows - done), 0)
            parts.append(s.chunk_inputs(done, chunk, n))
        meas = cast(np.stack([m for m, _, _ in parts]))
        ws = cast(np.stack([w for _, w, _ in parts]))
        t_c = time.perf_counter()
        y_next, q, p, ok, st, lim = _fit_chunks(
            s0.solver, s0.fn, options.max_steps, s0.problem, base, y_last, meas, ws, s0.robust
        )
        if done == 0:
            jax.block_until_ready(q)
            compile_s = time.perf_counter() - t_c
        # Trials that filled this chunk carry the scan's last state; a trial that ended inside
        # it has nothing left to fit, so what it carries is never used.
        y_last = y_next
        q_np, p_np, ok_np, st_np, lim_np = (np.asarray(a) for a in (q, p, ok, st, lim))
        del q, p, ok, st, lim
        for k, (out, (_, _, frames)) in enumerate(zip(outs, parts, strict=True)):
            if frames.size:
                out.put(done, frames, q_np[k], p_np[k], ok_np[k], st_np[k], lim_np[k])
        done += chunk
    seconds = time.perf_counter() - t0
    return [o.result(model, options, seconds, compile_s) for o in outs]
