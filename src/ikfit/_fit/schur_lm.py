"""A Levenberg-Marquardt solver composed from optimistix's parts for block-arrow problems: many
independent blocks of unknowns (the poses of a calibration's frames) coupled only through a few
shared ones (the subject's scales and marker offsets) -- the structure of bundle adjustment.

``fn(y, args) -> (residual, (jacobians, aux))`` with ``y = (blocks (K, n), shared (P,))``,
``residual = (block_rows (K, R), shared_rows (Q,))`` and ``jacobians = (d block_rows / d blocks
(K, R, n), d block_rows / d shared (a SharedJacobian), d shared_rows / d shared (Q, P))``: a
block's rows depend on its own unknowns and the shared ones, the shared rows (priors) on the
shared ones only. The normal matrix is then block-arrow,

    [ U_1          W_1 ]
    [      ...     ... ]        U_k = J_k^T J_k,  W_k = J_k^T B_k,  V = sum B_k^T B_k + C^T C
    [ W_1^T ...    V   ]

and the damped step is solved by its Schur complement: ``S = V - sum W_k^T U_k^-1 W_k``, one
P x P Cholesky and K small n x n ones (vmapped), instead of one dense (K n + P)^2 solve.

``B_k`` has a structure of its own (``SharedJacobian``): a block's first 3M rows are M markers'
x, y, z; the shared unknowns are D general ones (scales, spins) then 3 per marker (its offset),
which move that marker's rows only; the rows after the markers' (limits, knee axes) move with
none. ``W``, ``V`` and ``B^T r`` are formed from those pieces (``shared_products``), not as
dense products of ``B_k``, whose (K, R, P) entries are mostly zero: for the full body (62
markers, 96 channels, P = 208, 288 rows a frame, 40 frames) a joint-solve step went from 66 to
39 ms (2026-12-20, this machine); ``tests/test_calibrate.py`` checks the pieces against the
dense products and the solver against optimistix's stock Levenberg-Marquardt.

The control is :class:`~ikfit._fit.normal_lm.NormalLevenbergMarquardt`'s: accept a step only if
it lowers the cost (else ten times the damping), damping scaled per unknown (``scale_blocks``,
``scale_shared``), and stop on a certificate of optimality: the step just computed would move
the block rows by less than ``atol`` (RMS per row triple, the residuals' unit), its motion
times ``max(1, mu / damping0)`` (a step damped more is shorter by at most that factor), or,
not optimal, when the damping runs away (``1e12``) or at ``max_steps``. It runs inside
optimistix's own iteration loop.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Bool, Float, Int

STALLED_DAMPING = 1e12


class SharedJacobian(eqx.Module):
    """``d block_rows / d shared`` (K, R, P) by its structure (module docstring): ``dense``
    (K, 3M, D), the markers' rows in the first D shared unknowns; ``own`` (K, M, 3, 3), marker
    m's rows in its own three, ``D + 3m ... D + 3m + 2``; every other entry zero."""

    dense: Array
    own: Array

    @property
    def n_markers(self) -> int:
        return self.own.shape[1]

    def times(self, d_shared: Array, n_rows: int) -> Array:
        """``B_k d_shared`` for every block: (K, n_rows)."""
        k, m, d = self.own.shape[0], self.n_markers, self.dense.shape[2]
        moved = (jnp.einsum("krd,d->kr", self.dense, d_shared[:d])
                 + jnp.einsum("kmab,mb->kma", self.own, d_shared[d:].reshape(m, 3)).reshape(k, 3 * m))  # fmt: skip
        return jnp.concatenate([moved, jnp.zeros((k, n_rows - 3 * m), moved.dtype)], axis=1)


def shared_products(j_b: Array, b: SharedJacobian, r_b: Array) -> tuple[Array, Array, Array]:
    """``W_k = J_k^T B_k`` (K, n, P), ``sum_k B_k^T B_k`` (P, P) and ``sum_k B_k^T r_k`` (P,)
    from ``B``'s pieces (``SharedJacobian``), as the dense products of the (K, R, P) matrix would give."""
    k, m, d = b.own.shape[0], b.n_markers, b.dense.shape[2]
    j_m = j_b[:, : 3 * m]  # the markers' rows: the only ones the shared unknowns move
    r_m = r_b[:, : 3 * m]
    own_w = jnp.einsum("kmai,kmab->kimb", j_m.reshape(k, m, 3, -1), b.own)
    w = jnp.concatenate([jnp.einsum("kri,krd->kid", j_m, b.dense),
                         own_w.reshape(k, -1, 3 * m)], axis=2)  # fmt: skip
    v_dd = jnp.einsum("krd,kre->de", b.dense, b.dense)
    v_do = jnp.einsum("kmad,kmab->dmb", b.dense.reshape(k, m, 3, d), b.own).reshape(d, 3 * m)
    v_oo = jnp.einsum("kmab,kmac->mbc", b.own, b.own)  # (M, 3, 3): block-diagonal
    rows = 3 * np.arange(m)[:, None, None] + np.arange(3)[None, :, None]
    cols = 3 * np.arange(m)[:, None, None] + np.arange(3)[None, None, :]
    oo = jnp.zeros((3 * m, 3 * m), v_oo.dtype).at[rows, cols].set(v_oo)
    v = jnp.block([[v_dd, v_do], [v_do.T, oo]])
    g = jnp.concatenate([jnp.einsum("krd,kr->d", b.dense, r_m),
                         jnp.einsum("kmab,kma->mb", b.own, r_m.reshape(k, m, 3)).reshape(3 * m)])  # fmt: skip
    return w, v, g


class _Normal(eqx.Module):
    cost: Float[Array, ""]
    u: Array  # (K, n, n)
    w: Array  # (K, n, P)
    v: Array  # (P, P)
    g_blocks: Array  # (K, n)
    g_shared: Array  # (P,)
    j_blocks: Array  # (K, R, n) for the step's motion
    j_shared: SharedJacobian


class _State(eqx.Module):
    normal: _Normal
    damping: Float[Array, ""]
    motion: Float[Array, ""]
    optimal: Bool[Array, ""]
    terminate: Bool[Array, ""]
    num_accepted: Int[Array, ""]
    aux: Any


def _chol_solve(a, b):
    c = jnp.linalg.cholesky(a)
    return jax.scipy.linalg.cho_solve((c, True), b)


def _blocks_solve(u, w, g):
    """``U_k^-1 W_k`` and ``U_k^-1 g_k`` for every block: a Cholesky and a solve of the joined
    right-hand sides, block after block (``lax.map``), not as one batched LAPACK call. Batched
    calls share their batch out over a thread pool (``ParallelBatchMap``): two of them side by
    side deadlocked on a small machine (jaxlib 0.10), and with the CPU shared by other processes
    they waited longer (40 blocks of 96 x 96, 100 solves, two busy processes on the 2 cores,
    ``OPENBLAS_NUM_THREADS=1``: 0.84 s batched, 0.65 s one by one; alone 0.57 and 0.51 s;
    2026-12-19). The same answers either way (the same LAPACK routine per block)."""
    rhs = jnp.concatenate([w, g[:, :, None]], axis=2)  # (K, n, P + 1)
    x = jax.lax.map(lambda ur: _chol_solve(*ur), (u, rhs))
    return x[:, :, :-1], x[:, :, -1]


class SchurLevenbergMarquardt(optx.AbstractLeastSquaresSolver):
    """Levenberg-Marquardt on block-arrow normal equations (module docstring)."""

    rtol: float = 1e-4
    atol: float = 1e-4
    scale_blocks: Array | None = None  # (n,) per block unknown (damping ~ scale^2)
    scale_shared: Array | None = None  # (P,)
    damping0: float = 1e-3
    norm: Callable = optx.rms_norm

    def _evaluate(self, fn, y, args) -> tuple[_Normal, Any]:
        (r_b, r_s), aux = fn(y, args)  # aux: (jacobians, fn's own aux), what optimistix carries
        (j_b, b_b, c_s), _ = aux
        cost = jnp.sum(r_b**2) + jnp.sum(r_s**2)
        u = jnp.einsum("kri,krj->kij", j_b, j_b)
        w, v, g_s = shared_products(j_b, b_b, r_b)
        v = v + c_s.T @ c_s
        g_b = jnp.einsum("kri,kr->ki", j_b, r_b)
        g_s = g_s + c_s.T @ r_s
        return _Normal(cost, u, w, v, g_b, g_s, j_b, b_b), aux

    def _d(self, y):
        blocks, shared = y
        d_b = jnp.ones(blocks.shape[1:]) if self.scale_blocks is None else self.scale_blocks**2
        d_s = jnp.ones(shared.shape) if self.scale_shared is None else self.scale_shared**2
        return d_b.astype(blocks.dtype), d_s.astype(shared.dtype)

    def _step(self, y, normal: _Normal, damping):
        """The damped step by the Schur complement of the shared unknowns (NaN if a Cholesky
        fails), and its motion of the block rows."""
        d_b, d_s = self._d(y)
        u = normal.u + jax.vmap(jnp.diag)(jnp.broadcast_to(damping * d_b, normal.g_blocks.shape))
        v = normal.v + jnp.diag(damping * d_s)
        u_inv_w, u_inv_g = _blocks_solve(u, normal.w, normal.g_blocks)  # (K, n, P), (K, n)
        schur = v - jnp.einsum("kip,kiq->pq", normal.w, u_inv_w)
        rhs = -normal.g_shared + jnp.einsum("kip,ki->p", normal.w, u_inv_g)
        d_shared = _chol_solve(schur, rhs)
        d_blocks = -(u_inv_g + jnp.einsum("kip,p->ki", u_inv_w, d_shared))
        moved = (jnp.einsum("kri,ki->kr", normal.j_blocks, d_blocks)
                 + normal.j_shared.times(d_shared, normal.j_blocks.shape[1]))  # fmt: skip
        n_rows = max(moved.size // 3, 1)
        motion = jnp.sqrt(jnp.sum(moved**2) / n_rows)
        return (d_blocks, d_shared), motion

    def init(self, fn, y, args, options, f_struct, aux_struct, tags) -> _State:
        normal, aux = self._evaluate(fn, y, args)
        dtype = y[1].dtype
        return _State(normal, jnp.asarray(self.damping0, dtype), jnp.asarray(jnp.inf, dtype),
                      jnp.array(False), jnp.array(False), jnp.asarray(0, jnp.int32), aux)  # fmt: skip

    def step(self, fn, y, args, options, state: _State, tags):
        dy, motion = self._step(y, state.normal, state.damping)
        solved = jnp.all(jnp.isfinite(dy[0])) & jnp.all(jnp.isfinite(dy[1])) & jnp.isfinite(motion)
        dy = jax.tree_util.tree_map(lambda a: jnp.where(solved, a, 0.0), dy)
        y_try = (y[0] + dy[0], y[1] + dy[1])
        normal_try, aux_try = self._evaluate(fn, y_try, args)
        accept = solved & jnp.isfinite(normal_try.cost) & (normal_try.cost <= state.normal.cost)
        bound = motion * jnp.maximum(1.0, state.damping / self.damping0)
        optimal = solved & (bound < self.atol)
        damping = jnp.where(accept, jnp.maximum(state.damping * 0.3, 1e-7), state.damping * 10.0)
        damping = damping.astype(state.damping.dtype)

        def pick(a, b):
            return jax.tree_util.tree_map(lambda x, z: jnp.where(accept, x, z), a, b)

        new = _State(
            normal=pick(normal_try, state.normal),
            damping=damping,
            motion=jnp.where(solved, motion, state.motion).astype(state.motion.dtype),
            optimal=optimal,
            terminate=optimal | (damping > STALLED_DAMPING),
            num_accepted=(state.num_accepted + accept).astype(jnp.int32),
            aux=pick(aux_try, state.aux),
        )
        return pick(y_try, y), new, new.aux

    def terminate(self, fn, y, args, options, state: _State, tags):
        return state.terminate, optx.RESULTS.successful

    def postprocess(self, fn, y, aux, args, options, state: _State, tags, result):
        return y, aux, {"num_accepted": state.num_accepted, "cost": state.normal.cost,
                        "optimal": state.optimal, "motion": state.motion}  # fmt: skip
