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
from .._rotations import DEG
from .._skeleton import channel_axis, is_rotation
from .channels import body_root
from .normal_lm import NormalEquations, NormalLevenbergMarquardt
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
    # joints held to one axis (SolverOptions.hinge): (node, parent, free places of its rotation
    # channels, those channels) each, their unit axes (H, 3) and the rows' weight per radian
    hinges: tuple[tuple[int, int, tuple[int, ...], tuple[int, ...]], ...] = eqx.field(
        static=True, default=())
    hinge_axes: Array | None = None
    # an array, not static: it follows the figure's height, which calibration changes, and a
    # calibrated trial's fit must share the compiled scan of its calibration's poses
    hinge_k: Array | None = None
    # frames in sequence start from a Gauss-Newton step on the previous frame's normal equations
    # (``ikfit._fit.scan._predicted``; SolverOptions.predict)
    predict: bool = eqx.field(static=True, default=True)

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


class Linearisation(eqx.Module):
    """A frame's marker rows linearised at the pose its solve ended on, in the tree's form:
    enough to apply their ``J^T`` to the next frame's markers without forward kinematics
    (``marker_gradient``), for that frame's warm start (``ikfit._fit.scan``). Skeleton units,
    world axes."""

    points: Array  # (markers, 3) the model markers
    axes: Array  # (free, 3) each channel's world axis ...
    origins: Array  # (free, 3) ... and the point it turns about
    other: Array  # (free,) the gradient of the rows that are not markers' (limits, hinges)


def marker_gradient(problem: _Problem, lin: Linearisation, measured, w):
    """``J^T r`` of new marker rows ``r = sqrt(w) (points - measured)`` (``w`` (markers,) squared
    weights) at ``lin``'s pose, plus its other rows' gradient: the gradient a solve would start
    from there (``_tree_normal``'s closed form)."""
    lay = _tree_layout(problem)
    centre = jnp.mean(lin.points, axis=0)
    we = w[:, None] * (lin.points - measured)
    mom = jnp.asarray(lay.moved.T.astype(we.dtype)) @ jnp.concatenate(
        [we, _cross(lin.points - centre, we)], axis=1)  # fmt: skip
    return _tree_grad(lay, lin.axes, lin.origins - centre, mom[:, :3], mom[:, 3:]) + lin.other


def tree_form(problem: _Problem) -> bool:
    """Whether ``_residual_and_normal`` forms this problem's normal equations from the tree's
    structure (a large marker set on a tree) rather than from the dense Jacobian (its test)."""
    lay = _tree_layout(problem)
    return lay is not None and lay.cheaper


def _residual_and_normal(y, args):
    """``frame_rows``' residual rows with their normal equations ``J^T J``, ``J^T r`` formed
    from the tree's structure (``_tree_normal``), not from ``J``: what ikfit's solver takes; the
    aux is the rows' ``Linearisation`` (the dense form's: none)."""
    problem, base, measured, w_sqrt = args
    lay = _tree_layout(problem)
    if lay is None or not lay.cheaper:  # the dense product (of few markers, or no tree)
        return _residual_and_jacobian(y, args)
    pose = forward_kinematics(problem.model.skeleton, problem.full(y, base))
    p = marker_positions(problem.model, pose)
    r = ((p - measured) * w_sqrt[:, None]).reshape(-1)
    normal, grad = _tree_normal(problem, lay, pose, p, p - measured, w_sqrt**2)
    other = jnp.zeros_like(grad)
    if problem.has_limits:  # the limits' rows: a diagonal Jacobian
        r_limit, d = _limit_rows(problem, y)
        r = jnp.concatenate([r, r_limit])
        normal = normal + jnp.diag(d * d)
        other = other + d * r_limit
    if problem.hinges:  # the hinges' rows: 3 a joint, each on its own channels
        r_h, j_h = axis_rows(problem.hinges, problem.hinge_axes, problem.hinge_k, pose, y.size)
        r = jnp.concatenate([r, r_h])
        normal = normal + j_h.T @ j_h
        other = other + j_h.T @ r_h
    free = np.asarray(problem.free)
    lin = Linearisation(p, pose.channel_axes[free], pose.channel_origins[free], other)
    return r, (NormalEquations(normal, grad + other), lin)


def axis_rows(joints, axes, k, pose, n_free: int):
    """Rows holding joints to turn about one axis each (3 a joint; ``joints`` as
    ``_Problem.hinges``, ``axes`` (H, 3) unit axes in each parent's frame, ``k`` the rows'
    weight per radian) and their Jacobian in the free channels: with R_p, R_j the parent's and
    the joint's world rotations, ``k (R_p^T R_j a - a)``, zero exactly when the joint's own
    rotation turns about ``a``, whatever its channels' order. A channel of world axis w turns
    R_j a by ``w x R_j a`` per radian; the parent's channels turn both alike (the rows depend on
    the joint's own channels only). Calibration's hinge-like knees and the fit's hinges
    (``SolverOptions.hinge``)."""
    rows, jacs = [], []
    for h, (node, parent, places, chans) in enumerate(joints):
        a = axes[h]
        ra = pose.rotations[node] @ a
        rp = pose.rotations[parent]
        rows.append(k * (rp.T @ ra - a))
        j = jnp.zeros((3, n_free), ra.dtype)
        for place, chan in zip(places, chans, strict=True):
            j = j.at[:, place].set(k * DEG * (rp.T @ jnp.cross(pose.channel_axes[chan], ra)))
        jacs.append(j)
    return jnp.concatenate(rows), jnp.concatenate(jacs)


def _limit_rows(problem: _Problem, y):
    """Joint limits as penalty residuals, zero inside and ``k * (degrees beyond)`` outside, and
    their Jacobian's diagonal. A penalty keeps the problem smooth for the stock solvers too
    (optimistix takes no bounds; a change of variables would flatten the gradient at the
    limit, a projection would break the cost-decrease test); the result is clipped onto the
    limits after. At the limit counts as beyond it: a frame that starts there (clipped) sees
    the limit."""
    over = jnp.maximum(y - problem.upper, 0.0)
    under = jnp.maximum(problem.lower - y, 0.0)
    active = ((y >= problem.upper) | (y <= problem.lower)).astype(y.dtype)
    return problem.limit_k * (over - under), problem.limit_k * active


@dataclasses.dataclass(frozen=True)
class _TreeLayout:
    """Static layout of ``_tree_normal``: which markers each free channel moves, which of a
    pair's two marker sets is their common one, and the channels' kinds."""

    moved: np.ndarray  # (markers, free) float: the channel moves the marker (channel_mask)
    by_column: np.ndarray  # (free, free) bool: the column channel's set is the pair's common set
    by_row: np.ndarray  # (free, free) bool: the row channel's set is (and the column's is not)
    per_degree: np.ndarray  # (free,) DEG for rotations, 0 for positions
    along: np.ndarray  # (free,) 1 for positions, 0 for rotations
    # fewer operations than the dense J and J^T J: ~45 per pair of channels and 19 per marker
    # and channel, against 3 per marker and pair and 30 per marker and channel (the paper's 10
    # markers and 20 channels: dense, ~20 % faster that way; the CMU body's 62 and 96: this,
    # ~2x the fit's frames/s, benchmarks/README.md)
    cheaper: bool = True


def _tree_layout(problem: _Problem) -> _TreeLayout | None:
    """The layout, or None where some pair of channels moves a set of markers that is neither
    channel's whole set (no tree nests them: the dense product is used)."""
    moved = np.asarray(problem.mask.a)[:, list(problem.free)].astype(float)
    count = moved.sum(axis=0)
    common = moved.T @ moved
    by_column = (common == count[None, :]) & (count[None, :] > 0)
    by_row = (common == count[:, None]) & (count[:, None] > 0) & ~by_column
    if np.any((common > 0) & ~by_column & ~by_row):
        return None
    rot = np.array(problem.rotation, dtype=bool) if problem.rotation else np.zeros(count.size, bool)
    m, k = moved.shape
    cheaper = 45 * k * k + 19 * m * k < 3 * m * k * k + 30 * m * k
    return _TreeLayout(moved, by_column, by_row, np.where(rot, DEG, 0.0), (~rot).astype(float),
                       cheaper)  # fmt: skip


def _cross(a, b):
    return jnp.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                      a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                      a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)  # fmt: skip


def _tree_normal(problem: _Problem, lay: _TreeLayout, pose, p, e, w):
    """``J^T J`` and ``J^T r`` of the weighted marker rows without ``J``.

    A marker at ``p`` moves with a free channel c as ``d_c = s_c a_c x (p - o_c)`` (a rotation
    about the world axis ``a_c`` through ``o_c``, ``s_c`` = DEG) or ``d_c = a_c`` (a position),
    and only if c is above it (``channel_mask``). In a tree the markers two channels both move
    are all of the lower channel's, so every entry ``sum_m w_m d_c1 . d_c2`` is a closed form in
    the two channels' axes and origins and the moments of one channel's markers -- ``W = sum
    w``, ``S1 = sum w p``, ``S2 = sum w p p^T`` -- by ``(a1 x u).(a2 x v) = (a1.a2)(u.v) -
    (a1.v)(a2.u)``; and ``J^T r``'s ``sum_m w_m d_c . e_m`` is ``s a.(T - o x E)`` or ``a.E``
    with ``E = sum w e``, ``T = sum w p x e``. Each moment is one product of the (markers,
    free) membership with per-marker terms; the entries, expanded into sums of products of a
    feature of the row channel and one of the column channel, one (free, 18) x (18, free)
    product (written out elementwise, XLA evaluated them 3 times over, ~110 us each for the
    CMU body's 96 channels). Positions are taken about the markers' centroid (the formulas do
    not depend on the origin; the moments' cancellations in float32 do)."""
    dtype = p.dtype
    free = np.asarray(problem.free)
    centre = jnp.mean(p, axis=0)
    pc = p - centre
    a = pose.channel_axes[free]
    o = pose.channel_origins[free] - centre
    wp = w[:, None] * pc
    we = w[:, None] * e
    terms = jnp.concatenate([w[:, None], wp, (wp[:, :, None] * pc[:, None, :]).reshape(-1, 9),
                             we, _cross(pc, we)], axis=1)  # fmt: skip
    mom = jnp.asarray(lay.moved.T.astype(dtype)) @ terms  # (free, 19): each channel's markers
    n_w, s1, s2 = mom[:, 0], mom[:, 1:4], mom[:, 4:13].reshape(-1, 3, 3)
    big_e, big_t = mom[:, 13:16], mom[:, 16:19]
    s = jnp.asarray(lay.per_degree.astype(dtype))[:, None]
    t = jnp.asarray(lay.along.astype(dtype))[:, None]
    # full[x, y]: the entry of row channel x and column channel y over y's markers, a sum of
    # products of a row feature and a column feature: one (free, 18) x (18, free) product
    row = jnp.concatenate([s * a, s * (a[:, :, None] * o[:, None, :]).reshape(-1, 9),
                           s * _cross(a, o), t * a], axis=1)  # fmt: skip
    w_ = n_w[:, None]
    tr_s2 = (s2[:, 0, 0] + s2[:, 1, 1] + s2[:, 2, 2])[:, None]
    s2_a = jnp.sum(s2 * a[:, None, :], axis=2)
    s1_a = jnp.sum(s1 * a, axis=1, keepdims=True)
    o_s1 = jnp.sum(o * s1, axis=1, keepdims=True)
    column = jnp.concatenate([
        s * (a * (tr_s2 - o_s1) - s2_a + o * s1_a) + t * _cross(s1, a),  # with s_x a_x
        s * (a[:, :, None] * (w_ * o - s1)[:, None, :]
             + ((s1 - w_ * o)[:, :, None] * a[:, None, :])).reshape(-1, 9),  # with s_x a_x o_x^T
        -t * w_ * a,  # with s_x (a_x x o_x)
        s * _cross(a, s1 - w_ * o) + t * w_ * a,  # with t_x a_x
    ], axis=1)  # fmt: skip
    full = row @ column.T
    normal = jnp.where(lay.by_column, full, 0.0) + jnp.where(lay.by_row, full.T, 0.0)
    return normal, _tree_grad(lay, a, o, big_e, big_t)


def _tree_grad(lay: _TreeLayout, a, o, big_e, big_t):
    """``J^T r`` of the weighted marker rows from each channel's markers' moments ``E = sum w e``
    and ``T = sum w p x e`` (positions about the same centre as ``o``), see ``_tree_normal``."""
    s = jnp.asarray(lay.per_degree.astype(a.dtype))
    t = jnp.asarray(lay.along.astype(a.dtype))
    return s * jnp.sum(a * (big_t - _cross(o, big_e)), 1) + t * jnp.sum(a * big_e, 1)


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
        r_limit, d = _limit_rows(problem, y)
        r = jnp.concatenate([r, r_limit])
        jac = jnp.concatenate([jac, jnp.diag(d)])
    if problem.hinges:
        r_h, j_h = axis_rows(problem.hinges, problem.hinge_axes, problem.hinge_k, pose, y.size)
        r, jac = jnp.concatenate([r, r_h]), jnp.concatenate([jac, j_h])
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
        ), _residual_and_normal
    if options.solver == "optx-lm":
        return optx.LevenbergMarquardt(**tol, norm=optx.rms_norm), _stock_fn
    if options.solver == "gn":
        return optx.GaussNewton(**tol, norm=optx.rms_norm), _stock_fn
    return optx.Dogleg(**tol, norm=optx.rms_norm), _stock_fn


def _solve_frame(solver, fn, max_steps, y0, args, center=None, hold=None):
    """One frame's solve from ``y0``: ``(y, converged, steps, aux, factor)``, ``aux`` the
    solver's at the last accepted pose (ikfit's solver: the rows' ``J^T J`` or ``J`` and, in the
    tree's form, their ``Linearisation``), ``factor`` the Cholesky factor of its last optimality
    test there (ikfit's solver; else None)."""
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
    return y, ok & finite, sol.stats["num_steps"], sol.aux, getattr(sol.state, "factor", None)
