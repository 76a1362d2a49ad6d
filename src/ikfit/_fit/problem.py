"""One frame's least-squares problem: ``_Problem`` (its static layout and arrays), the residual
rows (weighted marker distances, then the limits' penalties) with their exact Jacobian, and the
optimistix solver that solves it (``_make_solver``, ``_solve_frame``)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array

from .._kinematics import MarkerModel, forward_kinematics, marker_jacobian, marker_positions
from .._skeleton import channel_axis, is_rotation
from .channels import body_root
from .normal_lm import NormalLevenbergMarquardt
from .options import SolverOptions


class _Static:
    """Hashable wrapper so numpy arrays can sit in static fields."""

    def __init__(self, a):
        self.a = np.asarray(a)
        self._h = hash((self.a.shape, self.a.tobytes()))

    def __hash__(self):
        return self._h

    def __eq__(self, other):
        return isinstance(other, _Static) and np.array_equal(self.a, other.a)

    def __reduce__(self):  # by value, without the process's hash (``ikfit._exported``'s keys)
        return (_Static, (self.a,))


@dataclasses.dataclass(frozen=True)
class _Align:
    """Static layout of a rigid realignment (``_realign``): the body root and where its channels
    sit in the vector of free channels (-1: not fitted)."""

    node: int  # the body root
    parent: int  # its parent (-1: a root)
    order: str  # its rotation channels' order ("ZYX" ...), "" when it has not three
    rot: tuple[int, ...]  # free-vector index of each of those rotation channels, in order
    pos_node: int  # the node whose position channels carry the translation
    pos_parent: int
    pos: tuple[int, int, int]  # free-vector index of its X, Y, Z position channel


def to_device(dtype) -> Callable:
    """``a -> a`` as a device array of ``dtype``, converted on the host. ``jnp.asarray(a,
    dtype)`` of a numpy array of another dtype, a Python scalar or a 0-d array runs a one-op XLA
    program compiled per shape and dtype (a cast or a copy, ~20 ms each with its lowering: half
    a second of a calibrated run whose fit programs all come from the cache);
    ``jax.device_put`` of a numpy array compiles nothing."""

    def cast(a):
        if isinstance(a, jax.Array):
            return a if a.dtype == dtype else a.astype(dtype)
        return jax.device_put(np.asarray(a, dtype))

    return cast


def _align_layout(model: MarkerModel, free: np.ndarray) -> _Align:
    sk = model.skeleton
    e = body_root(model)
    where = {int(c): k for k, c in enumerate(free)}
    start = sk.channel_start
    rot_chans = [(k, c) for k, c in enumerate(sk.channels[e]) if is_rotation(c)]
    order = "".join(c[0] for _, c in rot_chans) if len(rot_chans) == 3 else ""
    rot = tuple(where.get(int(start[e]) + k, -1) for k, _ in rot_chans) if order else ()
    node = e if sum(not is_rotation(c) for c in sk.channels[e]) == 3 else sk.ancestors(e)[-1]
    pos = [-1, -1, -1]
    for k, c in enumerate(sk.channels[node]):
        if not is_rotation(c):
            pos[channel_axis(c)] = where.get(int(start[node]) + k, -1)
    return _Align(e, sk.parents[e], order, rot, node, sk.parents[node], tuple(pos))


class _Problem(eqx.Module):
    """Everything one frame's solve needs that is not per frame (static structure + arrays)."""

    model: MarkerModel
    mask: _Static = eqx.field(static=True)  # (markers, channels) bool, see channel_mask
    free: tuple[int, ...] = eqx.field(static=True)
    lower: Array  # (free,) joint limits of the free channels (-inf / +inf where none)
    upper: Array
    limit_k: Array  # (free,): penalty residual per degree beyond a limit (skeleton units)
    has_limits: bool = eqx.field(static=True)
    extrapolate: float = eqx.field(static=True, default=1.0)  # warm start: y + extrapolate * v
    rotation: tuple[bool, ...] = eqx.field(static=True, default=())  # free channel is a rotation
    slack: Array | None = None  # (markers,) soft-tissue slack, skeleton units (ikfit._soft_tissue)
    has_slack: bool = eqx.field(static=True, default=False)
    leverage: Array | None = None  # (markers, free) |d marker / d channel|^2 at the start pose
    leverage_all: Array | None = None  # (free,) leverage with every marker present
    hold: float = eqx.field(static=True, default=0.0)
    hold_below: float = eqx.field(static=True, default=0.0)
    align: _Align | None = eqx.field(static=True, default=None)
    # (free,) True where the limit is hard (the answer is clipped onto it); a soft one is only a
    # penalty: calibration's pull of a knee's ab/adduction and twist toward 0 is a soft [0, 0]
    hard: Array | None = None

    def hold_weights(self, w_sqrt):
        """(free,) extra prior weight on channels with less than ``hold_below`` of their marker
        leverage left in this frame (``w_sqrt``: the frame's marker weights, zero for gaps)."""
        if self.leverage is None or not self.hold:
            return None
        left = (w_sqrt**2) @ self.leverage
        return jnp.where(left < self.hold_below * self.leverage_all, self.hold, 0.0)

    def full(self, y, base):
        """The whole frame vector: the free channels from ``y``, the others from ``base``."""
        where = {c: k for k, c in enumerate(self.free)}
        return jnp.stack([y[where[c]] if c in where else base[c] for c in range(base.shape[0])])

    def markers(self, y, base):
        """Model marker positions (markers, 3) at the free-channel vector ``y``."""
        q = self.full(y, base)
        return marker_positions(self.model, forward_kinematics(self.model.skeleton, q))


def _residual_and_jacobian(y, args):
    r, jac, _ = frame_rows(y, args)
    return r, (jac, None)


def frame_rows(y, args):
    """One frame's residual rows (weighted marker distances, then the limits' penalties), their
    Jacobian in the free channels ``y``, and the frame's Pose (what calibration differentiates
    its subject parameters through)."""
    problem, base, measured, w_sqrt = args
    q = problem.full(y, base)
    pose = forward_kinematics(problem.model.skeleton, q)
    p = marker_positions(problem.model, pose)
    r = ((p - measured) * w_sqrt[:, None]).reshape(-1)
    jac = marker_jacobian(problem.model, pose, p, mask=problem.mask.a, channels=problem.free)
    jac = (jac * w_sqrt[:, None, None]).reshape(r.size, -1)
    if problem.has_limits:
        # Joint limits as penalty residuals: zero inside, k * (degrees beyond) outside. A
        # penalty keeps the problem smooth for the stock solvers too (optimistix takes no
        # bounds; a change of variables would flatten the gradient at the limit, a projection
        # would break the cost-decrease test); the result is clipped onto the limits after.
        over = jnp.maximum(y - problem.upper, 0.0)
        under = jnp.maximum(problem.lower - y, 0.0)
        r = jnp.concatenate([r, problem.limit_k * (over - under)])
        # at the limit counts as beyond it: a frame that starts there (clipped) sees the limit
        active = ((y >= problem.upper) | (y <= problem.lower)).astype(y.dtype)
        jac = jnp.concatenate([jac, jnp.diag(problem.limit_k * active)])
    return r, jac, pose


@jax.custom_jvp
def _residual(y, args):
    return _residual_and_jacobian(y, args)[0]


@_residual.defjvp
def _residual_jvp(primals, tangents):
    y, args = primals
    y_dot = tangents[0]
    r, (jac, _) = _residual_and_jacobian(y, args)
    return r, jac @ y_dot


def _stock_fn(y, args):
    return _residual(y, args), None


def _make_solver(options: SolverOptions, scale: np.ndarray, dtype, tol_unit: float = 1.0):
    """The optimistix solver and the residual function it takes; ``tol_unit`` converts mm to
    skeleton units."""
    tol = dict(rtol=options.rtol, atol=options.atol)
    if options.solver == "lm":
        return NormalLevenbergMarquardt(
            rtol=options.rtol,
            atol=options.tol_mm * tol_unit,
            scale=to_device(dtype)(scale),
            prior=to_device(dtype)(options.prior),  # an argument: a new prior compiles nothing
        ), _residual_and_jacobian
    if options.solver == "optx-lm":
        return optx.LevenbergMarquardt(**tol, norm=optx.rms_norm), _stock_fn
    if options.solver == "gn":
        return optx.GaussNewton(**tol, norm=optx.rms_norm), _stock_fn
    return optx.Dogleg(**tol, norm=optx.rms_norm), _stock_fn


def _solve_frame(solver, fn, max_steps, y0, args, center=None, hold=None):
    options = {}
    if isinstance(solver, NormalLevenbergMarquardt):  # the stock solvers take no prior
        if center is not None:
            options["prior_center"] = center
        if hold is not None:
            options["prior_extra"] = hold
    sol = optx.least_squares(
        fn, solver, y0, args, options=options, has_aux=True, max_steps=max_steps, throw=False
    )
    # Converged: ikfit's solver's optimality test (a Gauss-Newton step from the answer would
    # move the markers less than the tolerance); the stock solvers' own termination.
    ok = sol.stats.get("optimal", sol.result == optx.RESULTS.successful)
    finite = jnp.all(jnp.isfinite(sol.value))
    y = jnp.where(finite, sol.value, y0)
    return y, ok & finite, sol.stats["num_steps"]
