"""A Levenberg-Marquardt solver composed from optimistix's parts, for small dense problems whose
residual function also returns its exact Jacobian.

optimistix's stock least-squares solvers (``LevenbergMarquardt``, ``GaussNewton``, ``Dogleg``)
linearise ``fn`` with ``jax.linearize`` and materialise the Jacobian column by column at every
step, with a trust-region search and a Cauchy termination that take 8-27 steps per warm-started
frame (``shared/notes/performance.md``). Here the problem is tiny (tens of unknowns) and the
Jacobian is known in closed form, so this solver:

- takes ``fn(y, args) -> (residual, (jacobian, aux))`` (use ``optx.least_squares(..., has_aux=True)``),
  where ``jacobian`` may also be the normal equations themselves (:class:`NormalEquations`,
  ``J^T J`` and ``J^T r`` formed without ``J``: ikfit's fit forms them from its tree's structure),
- forms the normal equations ``(J^T J + (mu + eps) D) dy = -(J^T r + eps D (y - y0))`` and solves
  them with lineax's Cholesky on a positive-definite operator,
- accepts a step only if it lowers the cost, else raises the damping ``mu`` tenfold and tries
  again; a step the Cholesky cannot give (a float32 matrix that is not numerically definite:
  NaN) is a rejected step, never a zero one;
- after every accepted step (and at the start) solves for the Gauss-Newton step at the initial
  damping ``damping0``, ``(J^T J + (eps + damping0) D) dy = -g`` (the prior's gradient
  included), and **stops when that step would move the markers by less than** ``atol`` (RMS per
  marker, ``sqrt(dy^T (J^T J + eps D) dy / n)``, in the residuals' unit, the prior's stiffness
  counted as marker motion): a test of optimality, of the gradient in marker units, at the
  point it holds -- not of the last step taken (a rejected or heavily damped step is small far
  from the optimum too). Otherwise that very step is the next one tried (one Cholesky an
  accepted step, none wasted): the damping returns to ``damping0`` after every success;
- stops, not optimal, once the damping passes ``1e12`` (no step lowers the cost: stalled) or at
  ``max_steps``. ``postprocess`` reports ``optimal`` and the final step's motion
  (``gn_motion``) in the stats, and adds that last, sub-tolerance step to an optimal answer.

``D`` is a fixed diagonal scaling (``scale**2``) and ``eps`` a small prior toward ``y0``: the
starting point, or ``options["prior_center"]`` (ikfit passes the previous frame's pose while it
starts from an extrapolation): it holds directions the residuals do not see (unobservable
channels) where they were and keeps the normal matrix definite, so every frame's problem is well
posed. ``options["prior_extra"]`` (per unknown) adds to ``eps`` where a frame must hold some
unknowns harder (ikfit: channels whose markers are gone). It runs inside optimistix's own
iteration loop, with its max_steps and RESULTS.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import equinox as eqx
import equinox.internal as eqxi
import jax
import jax.numpy as jnp
import lineax as lx
import optimistix as optx
from jaxtyping import Array, Bool, Float, Int

STALLED_DAMPING = 1e12


class NormalEquations(eqx.Module):
    """``J^T J`` and ``J^T r`` of a residual function's rows, handed to the solver in place of
    ``J`` (``fn``'s "jacobian")."""

    matrix: Float[Array, "n n"]
    grad: Float[Array, " n"]


class _State(eqx.Module):
    y0: Array
    prior: Array  # (n,) weight of the pull toward y0 per unknown (relative to D)
    cost: Float[Array, ""]
    normal: Float[Array, "n n"]  # J^T J at the accepted y
    grad: Float[Array, " n"]  # J^T r at the accepted y (without the prior)
    damping: Float[Array, ""]
    aux: Any
    gn_step: Float[Array, " n"]  # the step at damping0 from the accepted y (zeros if unsolvable)
    factor: Float[Array, "n n"]  # its Cholesky factor (upper): reused by ``predict``
    gn_motion: Float[Array, ""]  # its marker motion (inf if unsolvable)
    terminate: Bool[Array, ""]
    num_accepted: Int[Array, ""]
    n_residuals: int = eqx.field(static=True, default=1)


class NormalLevenbergMarquardt(optx.AbstractLeastSquaresSolver):
    """Levenberg-Marquardt on the normal equations with an exact Jacobian from ``fn``'s aux.

    ``atol``: the optimality tolerance, in marker motion (the residuals' unit); ``rtol`` is kept
    for optimistix's solver signature and not used."""

    rtol: float = 1e-4
    atol: float = 1e-4
    scale: Array | None = None  # per-unknown scale of the damping and prior (None: ones)
    prior: float | Array = 1e-6  # weight of the pull toward y0, relative to the damping scale
    damping0: float = 1e-3
    norm: Callable = optx.rms_norm

    def _d(self, y):
        return jnp.ones_like(y) if self.scale is None else jnp.asarray(self.scale, y.dtype) ** 2

    def _evaluate(self, fn, y, args):
        residual, (jac, aux) = fn(y, args)
        residual = residual.reshape(-1)
        n_rows = max(residual.size // 3, 1)  # ~ markers (3 rows each)
        if isinstance(jac, NormalEquations):
            return jnp.sum(residual**2), jac.matrix, jac.grad, (jac, aux), n_rows
        jac2 = jac.reshape(residual.shape[0], -1)
        return jnp.sum(residual**2), jac2.T @ jac2, jac2.T @ residual, (jac, aux), n_rows

    def _cost(self, cost_markers, y, y0, prior):
        dy = y - y0
        return cost_markers + jnp.sum(prior * self._d(y) * dy * dy)

    def _factor(self, y, prior, normal, damping):
        """The upper Cholesky factor of ``J^T J + (damping + prior) D`` (lineax's; NaN where the
        matrix is not numerically definite)."""
        lhs = normal + jnp.diag((damping + prior) * self._d(y))
        operator = lx.MatrixLinearOperator(lhs, lx.positive_semidefinite_tag)
        return lx.Cholesky().init(operator, {})[0]

    @staticmethod
    def _solve(factor, rhs):
        """``lhs^-1 rhs`` from ``_factor``'s factor (lineax's Cholesky state is the upper factor
        and whether the operator was negative definite: never here)."""
        return lx.Cholesky().compute((factor, eqxi.Static(False)), rhs, {})[0]

    def _step(self, y, y0, prior, normal, grad, damping):
        """The damped step from ``y`` (NaN where the Cholesky fails)."""
        return self._solve(self._factor(y, prior, normal, damping),
                           -(grad + prior * self._d(y) * (y - y0)))  # fmt: skip

    def _gauss_newton(self, y, y0, prior, normal, grad, n_residuals: int):
        """The step at ``damping0`` from ``y``, its motion, ``sqrt(dy^T (J^T J + eps D) dy /
        n)`` (inf, and a zero step, where the Cholesky fails): ~0 at an optimum, and its
        factor."""
        factor = self._factor(y, prior, normal, jnp.asarray(self.damping0, y.dtype))
        dy = self._solve(factor, -(grad + prior * self._d(y) * (y - y0)))
        stiff = normal + jnp.diag(prior * self._d(y))
        motion = jnp.sqrt(jnp.maximum(dy @ (stiff @ dy), 0.0) / n_residuals)
        ok = jnp.all(jnp.isfinite(dy)) & jnp.isfinite(motion)
        return jnp.where(ok, dy, 0.0), jnp.where(ok, motion, jnp.inf), factor

    def predict(self, y, factor, grad):
        """The Gauss-Newton step from ``y`` on another frame's normal equations, given as the
        factor of its last optimality test (``_State.factor``: ``J^T J + (damping0 + eps) D`` at
        its answer, its prior and held channels included), the prior centred on ``y``, and
        this frame's ``J^T r``: a warm start, no new factorisation (NaN where that failed)."""
        return y + self._solve(factor, -grad)

    def gauss_newton_motion(self, fn, y, args, options=None):
        """The optimality test's figure at ``y`` (the prior centred on
        ``options["prior_center"]``, default ``y``), for judging an answer from elsewhere."""
        options = options or {}
        _, normal, grad, _, n_res = self._evaluate(fn, y, args)
        prior = self.prior * jnp.ones_like(y)
        return self._gauss_newton(y, options.get("prior_center", y), prior, normal, grad, n_res)[1]

    def init(self, fn, y, args, options, f_struct, aux_struct, tags) -> _State:
        cost, normal, grad, aux, n_res = self._evaluate(fn, y, args)
        y0 = options.get("prior_center", y)  # the prior's centre: by default the start
        prior = self.prior + jnp.asarray(options.get("prior_extra", 0.0), y.dtype) * jnp.ones_like(y)
        gn_step, gn, factor = self._gauss_newton(y, y0, prior, normal, grad, n_res)
        return _State(
            y0=y0,
            prior=prior,
            cost=cost,
            normal=normal,
            grad=grad,
            damping=jnp.asarray(self.damping0, y.dtype),
            aux=aux,
            gn_step=gn_step,
            factor=factor,
            gn_motion=gn,
            terminate=gn < self.atol,  # the start may be optimal already: no step at all
            num_accepted=jnp.array(0),
            n_residuals=n_res,
        )

    def step(self, fn, y, args, options, state: _State, tags):
        # After a success (or at the start) the step at damping0 is known already.
        dy = jax.lax.cond(
            state.damping <= self.damping0,
            lambda: state.gn_step,
            lambda: self._step(y, state.y0, state.prior, state.normal, state.grad, state.damping),
        )
        solved = jnp.all(jnp.isfinite(dy)) & jnp.isfinite(state.gn_motion)
        dy = jnp.where(solved, dy, 0.0)
        y_try = y + dy
        cost_try, normal_try, grad_try, aux_try, _ = self._evaluate(fn, y_try, args)
        old = self._cost(state.cost, y, state.y0, state.prior)
        new = self._cost(cost_try, y_try, state.y0, state.prior)
        accept = solved & jnp.isfinite(new) & (new <= old)
        gn_step, gn, factor = self._gauss_newton(y_try, state.y0, state.prior, normal_try,
                                                 grad_try, state.n_residuals)  # fmt: skip
        damping = jnp.where(accept, jnp.asarray(self.damping0, y.dtype), state.damping * 10.0)

        def pick(a, b):
            return jnp.where(accept, a, b)

        gn = pick(gn, state.gn_motion)
        state = _State(
            y0=state.y0,
            prior=state.prior,
            cost=pick(cost_try, state.cost),
            normal=pick(normal_try, state.normal),
            grad=pick(grad_try, state.grad),
            damping=damping,
            aux=_tree_pick(accept, aux_try, state.aux),
            gn_step=pick(gn_step, state.gn_step),
            factor=pick(factor, state.factor),
            gn_motion=gn,
            terminate=(gn < self.atol) | (damping > STALLED_DAMPING),
            num_accepted=state.num_accepted + accept.astype(state.num_accepted.dtype),
            n_residuals=state.n_residuals,
        )
        return pick(y_try, y), state, state.aux

    def terminate(self, fn, y, args, options, state: _State, tags):
        return state.terminate, optx.RESULTS.successful

    def postprocess(self, fn, y, aux, args, options, state: _State, tags, result):
        optimal = state.gn_motion < self.atol
        stats = {"num_accepted": state.num_accepted, "cost": state.cost,
                 "gn_motion": state.gn_motion, "optimal": optimal}  # fmt: skip
        # At an optimum the pending step is below the tolerance: take it (known already, and
        # near the optimum it shrinks the error quadratically).
        return jnp.where(optimal, y + state.gn_step, y), aux, stats


def _tree_pick(pred, a, b):
    return jax.tree_util.tree_map(lambda x, y: jnp.where(pred, x, y), a, b)
