"""A Levenberg-Marquardt solver composed from optimistix's parts, for small dense problems whose
residual function also returns its exact Jacobian.

optimistix's stock least-squares solvers (``LevenbergMarquardt``, ``GaussNewton``, ``Dogleg``)
linearise ``fn`` with ``jax.linearize`` and materialise the Jacobian column by column at every
step, with a trust-region search and a Cauchy termination that take 8-27 steps per warm-started
frame (``shared/notes/performance.md``). Here the problem is tiny (tens of unknowns) and the
Jacobian is known in closed form, so this solver:

- takes ``fn(y, args) -> (residual, (jacobian, aux))`` (use ``optx.least_squares(..., has_aux=True)``),
- forms the normal equations ``(J^T J + (mu + eps) D) dy = -(J^T r + eps D (y - y0))`` and solves
  them with lineax's Cholesky on a positive-definite operator,
- accepts a step only if it lowers the cost (else raises the damping ``mu`` tenfold), lowering
  ``mu`` after a success: the classical Levenberg-Marquardt control, with no search object;
- stops when the step is small: with a ``scale``, when the step moves the markers by less than
  ``atol`` (``rms(dy * scale) < atol``, skeleton units); without, ``rms(dy / (atol + rtol |y|)) < 1``.

``D`` is a fixed diagonal scaling (``scale**2``) and ``eps`` a small prior toward ``y0``: the
starting point, or ``options["prior_center"]`` (ikfit passes the previous frame's pose while it
starts from an extrapolation): it holds directions the residuals do not see (unobservable
channels) where they were and keeps the normal matrix definite, so every frame's problem is well
posed. ``options["prior_extra"]`` (per unknown) adds to ``eps`` where a frame must hold some
unknowns harder (ikfit: channels whose markers are gone). It runs inside optimistix's own iteration loop, with its max_steps and RESULTS.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import optimistix as optx
from jaxtyping import Array, Bool, Float, Int


class _State(eqx.Module):
    y0: Array
    prior: Array  # (n,) weight of the pull toward y0 per unknown (relative to D)
    cost: Float[Array, ""]
    normal: Float[Array, "n n"]  # J^T J at the accepted y
    grad: Float[Array, " n"]  # J^T r at the accepted y (without the prior)
    damping: Float[Array, ""]
    aux: Any
    terminate: Bool[Array, ""]
    num_accepted: Int[Array, ""]
    n_residuals: int = eqx.field(static=True, default=1)


class NormalLevenbergMarquardt(optx.AbstractLeastSquaresSolver):
    """Levenberg-Marquardt on the normal equations with an exact Jacobian from ``fn``'s aux."""

    rtol: float = 1e-4
    atol: float = 1e-4
    scale: Array | None = None  # per-unknown scale of the damping and prior (None: ones)
    prior: float = 1e-6  # weight of the pull toward y0, relative to the damping scale
    damping0: float = 1e-3
    norm: Callable = optx.rms_norm

    def _d(self, y):
        return jnp.ones_like(y) if self.scale is None else jnp.asarray(self.scale, y.dtype) ** 2

    def _evaluate(self, fn, y, args):
        residual, (jac, aux) = fn(y, args)
        residual = residual.reshape(-1)
        jac2 = jac.reshape(residual.shape[0], -1)
        return jnp.sum(residual**2), jac2.T @ jac2, jac2.T @ residual, (jac, aux)

    def _cost(self, cost_markers, y, y0, prior):
        dy = y - y0
        return cost_markers + jnp.sum(prior * self._d(y) * dy * dy)

    def init(self, fn, y, args, options, f_struct, aux_struct, tags) -> _State:
        cost, normal, grad, aux = self._evaluate(fn, y, args)
        return _State(
            y0=options.get("prior_center", y),  # the prior's centre: by default the start
            prior=self.prior
            + jnp.asarray(options.get("prior_extra", 0.0), y.dtype) * jnp.ones_like(y),
            cost=cost,
            normal=normal,
            grad=grad,
            damping=jnp.asarray(self.damping0, y.dtype),
            aux=aux,
            terminate=jnp.array(False),
            num_accepted=jnp.array(0),
            n_residuals=max(int(aux[0].shape[0]) // 3, 1),  # ~ markers (3 rows each)
        )

    def step(self, fn, y, args, options, state: _State, tags):
        d = self._d(y)
        lhs = state.normal + jnp.diag((state.damping + state.prior) * d)
        rhs = -(state.grad + state.prior * d * (y - state.y0))
        operator = lx.MatrixLinearOperator(lhs, lx.positive_semidefinite_tag)
        dy = lx.linear_solve(operator, rhs, lx.Cholesky(), throw=False).value
        dy = jnp.where(jnp.isfinite(dy), dy, 0.0)
        y_try = y + dy
        cost_try, normal_try, grad_try, aux_try = self._evaluate(fn, y_try, args)
        old = self._cost(state.cost, y, state.y0, state.prior)
        new = self._cost(cost_try, y_try, state.y0, state.prior)
        accept = jnp.isfinite(new) & (new <= old)
        if self.scale is None:
            small = self.norm(dy / (self.atol + self.rtol * jnp.abs(y))) < 1.0
        else:
            # In marker motion: how far the step moves the residuals, |J dy| (RMS over the
            # residual entries), from the normal matrix: a tolerance that means the same for
            # degrees and lengths, for a hip and for a finger.
            n_res = jnp.asarray(state.n_residuals, y.dtype)
            moved = jnp.sqrt(jnp.maximum(dy @ (state.normal @ dy), 0.0) / n_res)
            small = moved < self.atol

        def pick(a, b):
            return jnp.where(accept, a, b)

        y_new = pick(y_try, y)
        state = _State(
            y0=state.y0,
            prior=state.prior,
            cost=pick(cost_try, state.cost),
            normal=pick(normal_try, state.normal),
            grad=pick(grad_try, state.grad),
            damping=jnp.where(accept, jnp.maximum(state.damping * 0.3, 1e-7), state.damping * 10.0),
            aux=_tree_pick(accept, aux_try, state.aux),
            terminate=small,
            num_accepted=state.num_accepted + accept.astype(state.num_accepted.dtype),
            n_residuals=state.n_residuals,
        )
        return y_new, state, state.aux

    def terminate(self, fn, y, args, options, state: _State, tags):
        return state.terminate, optx.RESULTS.successful

    def postprocess(self, fn, y, aux, args, options, state: _State, tags, result):
        return y, aux, {"num_accepted": state.num_accepted, "cost": state.cost}


def _tree_pick(pred, a, b):
    return jax.tree_util.tree_map(lambda x, y: jnp.where(pred, x, y), a, b)
