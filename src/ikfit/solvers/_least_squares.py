"""The design card's fitter: per frame, weighted least squares of model vs measured markers over the
skeleton's free channels, with optimistix, each frame warm-started from the previous one, the whole
trial in one jitted ``lax.scan`` (run chunk by chunk, carrying the warm start, so long captures
stay in flat memory and a progress callback fires between chunks, never per frame).

Units and axes: marker positions in the skeleton's unit, BVH axes (Y up); channel values are BVH
values (degrees, skeleton units). Missing markers are weights of zero (their coordinates replaced
by zeros), never NaNs inside the solver.

Solvers (``SolverOptions.solver``):

- ``"lm"`` (default): :class:`~ikfit.solvers._normal_lm.NormalLevenbergMarquardt`, composed from
  optimistix's parts, with the exact geometric Jacobian of ``ikfit._kinematics``.
- ``"optx-lm"``, ``"gn"``, ``"dogleg"``: optimistix's stock ``LevenbergMarquardt``,
  ``GaussNewton`` and ``Dogleg``, fed the same residuals (the Jacobian reaches them through a
  ``jax.custom_jvp``). Kept as references: slower, same optimum.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array

from .._errors import IkfitError
from .._exported import filter_jit
from .._kinematics import (  # noqa: F401 - model_markers_batch: also imported from here
    MarkerModel,
    forward_kinematics,
    marker_jacobian,
    marker_positions,
    model_markers_batch,
)
from .._rotations import matrix_to_euler
from .._skeleton import channel_axis, is_rotation
from .._soft_tissue import slack_sqrt_weights
from .._units import unit_scale
from ._normal_lm import NormalLevenbergMarquardt
from ._options import SolverOptions, channel_ref


@dataclasses.dataclass(frozen=True, eq=False)
class FitResult:
    """Per-frame output of a fit (numpy). Lengths in the skeleton's unit unless named ``_mm``."""

    model: MarkerModel
    channels: np.ndarray  # (frames, channels) BVH channel values
    model_markers: np.ndarray  # (frames, markers, 3) skeleton units, BVH axes
    residual_mm: np.ndarray  # (frames, markers) distance model-measured in mm; NaN where missing
    converged: np.ndarray  # (frames,) bool: optimistix reported success within max_steps
    steps: np.ndarray  # (frames,) solver steps taken
    free: np.ndarray  # indices of the fitted channels
    method: str = "lm"  # how it was solved: "lm+cauchy"; run() prefixes the method, "robust/..."
    at_limit: np.ndarray | None = None  # (frames, channels) bool: held at a joint limit
    retried: np.ndarray | None = None  # frames solved again from a fresh start (not converged)
    seconds: float = 0.0  # wall time of the fit, compilation included
    compile_seconds: float = 0.0
    # frames/s of the chunks after the first (compiled; None for a trial of one chunk, whose
    # first call compiles and runs the whole scan, inseparably)
    steady_fps: float | None = None
    # (frames,) bool: fewer than MIN_MARKERS markers, the pose held (not fitted, not converged)
    sparse: np.ndarray | None = None

    @property
    def marker_names(self) -> tuple[str, ...]:
        return self.model.names

    @property
    def n_frames(self) -> int:
        return self.channels.shape[0]

    def rms_mm(self) -> float:
        """Root mean square of every present marker residual over the trial, in mm."""
        r = self.residual_mm[np.isfinite(self.residual_mm)]
        return float(np.sqrt(np.mean(r**2))) if r.size else float("nan")

    def max_mm(self) -> float:
        r = self.residual_mm[np.isfinite(self.residual_mm)]
        return float(r.max()) if r.size else float("nan")

    def frame_rms_mm(self) -> np.ndarray:
        """(frames,) RMS over the markers present in each frame (NaN where none)."""
        r = self.residual_mm
        n = np.isfinite(r).sum(axis=1)
        s = np.nansum(r**2, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(n > 0, np.sqrt(s / np.maximum(n, 1)), np.nan)

    def marker_rms_mm(self) -> dict[str, float]:
        out = {}
        for k, name in enumerate(self.marker_names):
            r = self.residual_mm[:, k]
            r = r[np.isfinite(r)]
            out[name] = float(np.sqrt(np.mean(r**2))) if r.size else float("nan")
        return out

    def limit_hits(self) -> list[tuple[str, str, np.ndarray]]:
        """(joint, channel, frames) for every channel held at a joint limit in some frame."""
        if self.at_limit is None:
            return []
        labels = self.model.skeleton.channel_labels()
        return [(*labels[c], np.flatnonzero(self.at_limit[:, c]))
                for c in np.flatnonzero(self.at_limit.any(axis=0))]  # fmt: skip

    def worst_markers(self, n: int = 3) -> list[tuple[str, float]]:
        items = [(k, v) for k, v in self.marker_rms_mm().items() if np.isfinite(v)]
        return sorted(items, key=lambda kv: -kv[1])[:n]


def body_root(model: MarkerModel) -> int:
    """The node whose channels carry the body's rigid motion (``rigid_root_guess`` aligns it).

    Usually the skeleton's root. Vendor exports often put a static dummy root at the origin
    (``joint_Root``, six channels, zero in every frame) above the pelvis, whose position
    channels then carry the motion: fitting the dummy's rotation and the pelvis's together is
    redundant (a turn about a pivot metres away is a turn of the pelvis plus a translation), and
    that ill-posed direction stalls a solver. So, from the root of the markers' tree, walk down
    while the node carries no marker itself and exactly one of its children has markers below
    it; the node reached (which carries a marker, or where the body branches) is the body root.
    """
    sk = model.skeleton
    if not model.joints:
        return 0
    carries = np.zeros(sk.n_nodes, dtype=bool)
    carries[list(model.joints)] = True
    below = sk.descendant_matrix().astype(int) @ carries.astype(int)  # markers in each subtree
    node = sk.ancestors(int(model.joints[0]))[-1]
    while not carries[node]:
        kids = [c for c in sk.children(node) if below[c]]
        if len(kids) != 1:
            break
        node = kids[0]
    return int(node)


def _rigid_roles(model: MarkerModel) -> tuple[int, set[int], set[int]]:
    """(body root, channels held at rest because the body root takes their motion over,
    non-root position channels fitted because they are the body root's).

    Above a body root with three rotation channels, the chain's rotations are held at rest;
    when the body root has three position channels they carry the translation and the chain's
    positions are held at rest too (its OFFSET or position channels at their rest values);
    else the root's position channels keep it."""
    sk = model.skeleton
    e = body_root(model)
    held: set[int] = set()
    freed: set[int] = set()
    chain = sk.ancestors(e)[1:]
    if not chain:
        return e, held, freed
    start = sk.channel_start
    own = list(sk.channels[e])
    has_rot = sum(is_rotation(c) for c in own) == 3
    has_pos = sum(not is_rotation(c) for c in own) == 3
    for node in chain:
        for k, c in enumerate(sk.channels[node]):
            if (is_rotation(c) and has_rot) or (not is_rotation(c) and has_pos):
                held.add(int(start[node]) + k)
    if has_pos:
        freed.update(int(start[e]) + k for k, c in enumerate(own) if not is_rotation(c))
    return e, held, freed


def _held_at_rest(model: MarkerModel, options: SolverOptions) -> np.ndarray:
    """(channels,) bool: held at rest by the fit, whatever the markers see: locked channels
    ("Joint" or "Joint:Channel"), position channels of non-root joints (kept at their OFFSET
    unless ``free_positions`` names the joint, or the joint is the body root), and what the body
    root takes over from a chain above it (see ``body_root``)."""
    sk = model.skeleton
    locks = {channel_ref(x) for x in options.lock}
    for joint, _ in locks:
        sk.index(joint)  # unknown joints are an error, named
    _, taken, freed = _rigid_roles(model)
    held = np.zeros(sk.n_channels, dtype=bool)
    for idx, (joint, chan) in enumerate(sk.channel_labels()):
        node = sk.index(joint)
        fixed_position = (
            not is_rotation(chan)
            and sk.parents[node] >= 0
            and joint not in options.free_positions
            and idx not in freed
        )
        held[idx] = (joint, None) in locks or (joint, chan) in locks or fixed_position
        held[idx] |= idx in taken
    return held


def free_channels(model: MarkerModel, options: SolverOptions = SolverOptions()) -> np.ndarray:
    """Indices of the channels the fit varies: those that move some marker, less those held at
    rest (``_held_at_rest``: locked ones, non-root positions, a dummy root's)."""
    moves = model.channel_mask().any(axis=0)
    return np.flatnonzero(moves & ~_held_at_rest(model, options)).astype(np.int64)


def held_channels(model: MarkerModel, options: SolverOptions = SolverOptions()) -> np.ndarray:
    """Indices of the channels the fit does not vary (all but ``free_channels``)."""
    return np.setdiff1d(np.arange(model.skeleton.n_channels), free_channels(model, options))


def locked_channels(model: MarkerModel, options: SolverOptions) -> np.ndarray:
    """Indices held at rest (``_held_at_rest``), whether or not a marker sees them."""
    return np.flatnonzero(_held_at_rest(model, options)).astype(np.int64)


def channel_limits(skeleton, limits: dict) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) per channel from ``{joint: {channel: (lo, hi)}}`` (BVH channel values,
    degrees for rotations); -inf / +inf where there is no limit."""
    lower = np.full(skeleton.n_channels, -np.inf)
    upper = np.full(skeleton.n_channels, np.inf)
    for joint, chans in limits.items():
        for chan, (lo, hi) in chans.items():
            c = skeleton.channel_index(joint, chan)
            lower[c], upper[c] = float(lo), float(hi)
    return lower, upper


def channel_leverage(model: MarkerModel, q: np.ndarray, free: np.ndarray) -> np.ndarray:
    """(markers, free) how much each marker sees each free channel at pose ``q``: the squared
    norm of d(marker)/d(channel) (skeleton units per degree or per unit), numpy."""
    q = jnp.asarray(np.asarray(q, dtype=float))
    return np.asarray(_leverage(model, q, tuple(int(c) for c in free)))


@filter_jit
def _leverage(model: MarkerModel, q, free: tuple[int, ...]):
    pose = forward_kinematics(model.skeleton, q)
    p = marker_positions(model, pose)
    jac = marker_jacobian(model, pose, p, mask=model.channel_mask(), channels=np.asarray(free))
    return jnp.sum(jac**2, axis=1)  # (M, free)


def channel_scale(model: MarkerModel, free: np.ndarray) -> np.ndarray:
    """Typical marker motion per unit of each free channel (a tenth of the figure's height per
    radian for rotations, 1 for positions): the damping and prior act evenly on all channels."""
    lever = max(model.skeleton.height(), 1e-9) / 10.0
    rot = np.array([is_rotation(c) for _, c in model.skeleton.channel_labels()])[free]
    return np.where(rot, lever * np.pi / 180.0, 1.0)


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
            scale=jnp.asarray(scale, dtype),
            prior=jnp.asarray(options.prior, dtype),  # an argument: a new prior compiles nothing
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


def _median_present(d, present):
    """Median of ``d`` over the entries where ``present`` (inf-padded sort; 0 if none)."""
    n = jnp.sum(present)
    srt = jnp.sort(jnp.where(present, d, jnp.inf))
    lo = srt[jnp.maximum((n - 1) // 2, 0)]
    hi = srt[jnp.maximum(n // 2, 0)]
    return jnp.where(n > 0, 0.5 * (lo + hi), 0.0)


def _robust_weights(robust: tuple, problem, y, base, measured, w_sqrt, typical):
    """IRLS weights (sqrt) per marker at pose ``y``: Huber ``min(1, c / d)``, Cauchy
    ``1 / (1 + (d / c)^2)`` (none for ``kind == "none"``), times each marker's soft-tissue slack
    weight (``ikfit._soft_tissue``) where the problem has slack, times the marker's own weight
    (zero for gaps). Returns ``(weights, d, c)``: the weights, each marker's distance at ``y``
    and its scale (skeleton units).

    ``robust = (kind, rounds, floor, adapt, memory, cap)``: the scale ``c`` is ``max(floor,
    adapt x the median distance of the frame's markers at y)``, so it follows the residuals
    this model actually has -- a nominal skeleton that misses every marker by 40 mm is not
    discounted whole, while a marker far beyond what the others leave still is -- and it is
    large where ``y`` predicts the frame badly (the first frame, one after a gap), where the
    loss then acts as plain least squares until the pose is found (graduated non-convexity,
    frame by frame). With a ``memory``, a marker's own scale is at least ``adapt x typical``
    (its running typical distance, ``_typical_update``), never above ``cap``: a marker this
    model always misses by some way (an acromion on a rigid trunk, 60-80 mm off in OpenSim's
    own IK of the gait2354 walk) is averaged like the rest instead of discounted as an outlier
    in every frame -- which turned that trunk 5-8 degrees away from OpenSim's -- while a marker
    that leaves its own usual distance is still discounted, and one that has fallen off (far
    beyond ``cap``) still is.
    """
    kind, _, floor, adapt, memory, cap = robust
    p = problem.markers(y, base)
    d = jnp.sqrt(jnp.sum((p - measured) ** 2, axis=1) + 1e-12)
    w_sqrt = w_sqrt * slack_sqrt_weights(d, problem.slack) if problem.has_slack else w_sqrt
    if kind == "none":
        return w_sqrt, d, jnp.full_like(d, jnp.inf)
    scale = jnp.full_like(d, floor)
    if adapt:
        scale = jnp.maximum(scale, adapt * _median_present(d, w_sqrt > 0))
        own = jnp.maximum(scale, jnp.minimum(adapt * typical, cap))
        scale = jnp.where(memory > 0, own, scale)
    if kind == "huber":
        w = jnp.minimum(1.0, scale / d)
    else:
        w = 1.0 / (1.0 + (d / scale) ** 2)
    return w_sqrt * jnp.sqrt(w), d, scale


# A marker's running typical distance counts each frame's distance clipped to this many times
# the marker's scale (an outlier moves it little), over at most ``memory`` rows.
TYPICAL_CLIP = 3.0


def _typical_update(typical, seen, d, scale, present, memory):
    """Each present marker's running mean distance (``typical``, over the last ~``memory`` rows
    it was present in; ``seen`` counts them, up to ``memory``), with this row's distance ``d``
    clipped to ``TYPICAL_CLIP x scale``: a plain mean while a marker has been seen less than
    ``memory`` times, an exponential one after."""
    n = jnp.where(present, jnp.minimum(seen + 1.0, jnp.maximum(memory, 1.0)), seen)
    step = jnp.where(present, 1.0 / jnp.maximum(n, 1.0), 0.0)
    return typical + step * (jnp.minimum(d, TYPICAL_CLIP * scale) - typical), n


def _kabsch(a, b, w):
    """Rotation R and centroids (ca, cb) that best map points ``a`` onto ``b`` (weights ``w``,
    (n,)): ``b ~ R (a - ca) + cb``. R is the identity with fewer than three points or points on a
    line (the turn about it is not seen)."""
    n = jnp.sum(w)
    ca = (w @ a) / jnp.maximum(n, 1e-12)
    cb = (w @ b) / jnp.maximum(n, 1e-12)
    h = ((a - ca) * w[:, None]).T @ (b - cb)
    u, sv, vt = jnp.linalg.svd(h)
    d = jnp.sign(jnp.linalg.det(vt.T @ u.T))
    rot = vt.T @ jnp.diag(jnp.stack([1.0, 1.0, d]).astype(a.dtype)) @ u.T
    seen = (jnp.sum(w > 0) >= 3) & (sv[1] > 1e-6 * jnp.maximum(sv[0], 1e-30))
    return jnp.where(seen, rot, jnp.eye(3, dtype=a.dtype)), ca, cb


def _realign(problem: _Problem, y, base, measured, w_sqrt):
    """``y`` with the body root turned and moved as one rigid body onto the frame's markers (a
    Kabsch alignment of the pose's own model markers, about the body root's origin): how a frame
    that starts afresh -- the first, or the first after markers were gone -- begins, keeping the
    limbs as they were. Channels outside the fit stay."""
    a = problem.align
    if a is None:
        return y
    pose = forward_kinematics(problem.model.skeleton, problem.full(y, base))
    p = marker_positions(problem.model, pose)
    present = (w_sqrt > 0).astype(y.dtype)
    rot, ca, cb = _kabsch(p, measured, present)
    eye = jnp.eye(3, dtype=y.dtype)
    r_parent = pose.rotations[a.parent] if a.parent >= 0 else eye
    if a.order and any(k >= 0 for k in a.rot):
        angles = matrix_to_euler(r_parent.T @ rot @ pose.rotations[a.node], a.order)
        for k, idx in enumerate(a.rot):
            if idx >= 0:
                y = y.at[idx].set(angles[k])
    origin = rot @ (pose.positions[a.node] - ca) + cb  # the body root's new origin, world
    new_pos = pose.positions[a.pos_node] + (origin - pose.positions[a.node])
    if a.pos_parent >= 0:  # position channels are in the parent's frame
        new_pos = pose.rotations[a.pos_parent].T @ (new_pos - pose.positions[a.pos_parent])
    for axis, idx in enumerate(a.pos):
        if idx >= 0:
            y = y.at[idx].set(new_pos[axis])
    return y  # with no marker present: unchanged (the centroids and the turn are trivial)


def _scan_chunk(solver, fn, max_steps, problem, base, y_start, rows, robust):
    """One scan over a chunk of scan rows, warm start carried from row to row (``_fit_chunk``
    compiles it; ``ikfit.solvers._fit_many`` vmaps it over trials).

    ``rows = (measured, w_sqrt, fresh, again, given, start)`` per row: the frame's markers and
    weights (zero for gaps and padding); ``fresh``: the frame starts afresh (the first frame,
    the first after a run of frames with fewer than three markers): the held pose is first
    realigned rigidly onto its markers (``_realign``); ``again``: another pass over the previous
    row's frame (a fresh frame gets several, see ``_Plan``), started from that row's answer;
    ``given``: the row starts from ``start`` (free channels) instead of the previous row's pose,
    its velocity prior centred there (frames that are no sequence: calibration's).

    ``robust = (kind, rounds, floor, adapt, memory, cap)``: with a robust loss or soft-tissue
    slack each frame is solved ``rounds`` times, reweighting the markers by their distance
    (iteratively reweighted least squares, ``_robust_weights``); the first weights come from the
    warm start, so a marker that jumps away from where the previous pose predicts it is
    discounted from the first step. A frame has converged when the last round's solve is optimal.

    The carry ``y_start = (pose, velocity, seen, typical, n_typical)``: the previous row's free
    channels and their change, whether it saw every marker, and each marker's running typical
    distance and how many rows it counts (``_typical_update``; zeros at the start).
    """
    kind, rounds, _, _, memory, _ = robust
    irls = kind != "none" or problem.has_slack

    def body(carry, row):
        y_prev, v_prev, seen_prev, typical, n_typical = carry
        meas, w, fresh, again, given, start = row
        y_prev = jnp.where(given, start, y_prev)
        y_prev = jax.lax.cond(fresh, lambda y: _realign(problem, y, base, meas, w),
                              lambda y: y, y_prev)  # fmt: skip
        # Warm start: constant-velocity extrapolation while this frame and the last two saw
        # every marker (fewer steps per frame); otherwise the previous pose itself, so a segment
        # whose markers are gone is held where it was, not carried on.
        seen = jnp.all(w > 0)
        # ... and only for channels moving less than 15 degrees (or units) a frame: a jump in the
        # data must not be carried on
        v = jnp.where(jnp.abs(v_prev) < 15.0, v_prev, 0.0)
        y = jnp.where(seen & seen_prev & ~fresh & ~again & ~given,
                      y_prev + problem.extrapolate * v, y_prev)  # fmt: skip
        hold = problem.hold_weights(w)

        def solve(y, w_eff):
            return _solve_frame(solver, fn, max_steps, y, (problem, base, meas, w_eff), y_prev,
                                hold)  # fmt: skip

        if irls:
            # one compiled solve inside a loop over the rounds (compile time grows with every
            # copy of the solver's loop in the graph)
            def round_(_, c):
                y, _ok, steps, _d, _c = c
                w_eff, d, scale = _robust_weights(robust, problem, y, base, meas, w, typical)
                y, ok, st = solve(y, w_eff)
                return y, ok, steps + st, d, scale

            zero = jnp.zeros_like(typical)
            y, ok, steps, d, scale = jax.lax.fori_loop(
                0, rounds, round_, (y, jnp.array(False), jnp.array(0), zero, zero))
            # the distances the last round weighed, after the first round's solve
            typical, n_typical = _typical_update(typical, n_typical, d, scale,
                                                 (w > 0) & ~fresh, memory)  # fmt: skip
        else:
            y, ok, steps = solve(y, w)
        # Continuity: a rotation is the same pose 360 degrees on, so take the turn nearest the
        # previous frame (no wraps in the output, and no spin carried into the next warm start).
        rot = np.asarray(problem.rotation, dtype=bool) if problem.rotation else False
        y = jnp.where(rot, y - 360.0 * jnp.round((y - y_prev) / 360.0), y)
        hard = True if problem.hard is None else problem.hard
        at_limit = hard & ((y >= problem.upper - 1e-3) | (y <= problem.lower + 1e-3))
        y = jnp.where(hard, jnp.clip(y, problem.lower, problem.upper), y)
        v_new = jnp.where(fresh | again | given, 0.0, y - y_prev)
        return (y, v_new, seen, typical, n_typical), (y, ok, steps, at_limit)

    last, (ys, ok, steps, at_limit) = jax.lax.scan(body, y_start, rows)
    q = jax.vmap(problem.full, in_axes=(0, None))(ys, base)
    p = jax.vmap(
        lambda qq: marker_positions(problem.model, forward_kinematics(problem.model.skeleton, qq))
    )(q)
    return last, q, p, ok, steps, at_limit


_fit_chunk = filter_jit(_scan_chunk)  # eqx.filter_jit, its program kept across processes


@filter_jit
def _realigned(problem, y, base, measured, w):
    return _realign(problem, y, base, measured, w)


def rigid_root_guess(model: MarkerModel, measured: np.ndarray, valid: np.ndarray,
                     options: SolverOptions | None = None) -> np.ndarray:  # fmt: skip
    """A frame vector with every channel at rest except the body root's (``body_root``: the
    skeleton's root, or the pelvis below a static dummy root): its rotation and position from a
    rigid (Kabsch) alignment of the rest-pose markers to one frame of measured markers
    ((markers, 3), skeleton units, BVH axes; ``valid`` (markers,) bool), turning about the body
    root's own origin (``_realign``, the same alignment a fresh frame of the fit starts from).
    With fewer than 3 markers only the position is aligned (centroids)."""
    options = options or SolverOptions()
    sk = model.skeleton
    q = sk.zero_frame()
    free = free_channels(model, options)
    if free.size == 0:
        return q
    problem = _Problem(model, _Static(model.channel_mask()), tuple(int(c) for c in free),
                       jnp.zeros(free.size), jnp.zeros(free.size), jnp.zeros(free.size), False,
                       align=_align_layout(model, free))  # fmt: skip
    valid = np.asarray(valid, dtype=bool)
    meas = np.where(valid[:, None], np.asarray(measured, dtype=float), 0.0)
    y = _realigned(problem, jnp.asarray(q[free]), jnp.asarray(q), jnp.asarray(meas),
                   jnp.asarray(valid.astype(float)))  # fmt: skip
    q[free] = np.asarray(y, dtype=float)
    return q


MIN_MARKERS = 3  # fewer markers than this in a frame: the pose is held, not fitted


@dataclasses.dataclass(frozen=True, eq=False)
class _Plan:
    """The scan rows of a trial: which frame each row solves and how it starts.

    A frame starts afresh (``fresh``) where it is the first with at least ``MIN_MARKERS``
    markers, or the first after frames with fewer (their pose was only held): the held pose is
    realigned rigidly onto it, and the frame is solved ``repeat`` times, each pass from the
    last (``again``), so that it gets many steps without a second compiled solver."""

    frame: np.ndarray  # (rows,) frame index of each row
    fresh: np.ndarray  # (rows,) bool
    again: np.ndarray  # (rows,) bool
    last: np.ndarray  # (rows,) bool: the row whose answer is the frame's
    given: np.ndarray | None = None  # (rows,) bool: the row starts from its frame's given pose

    @staticmethod
    def build(valid: np.ndarray, repeat: int, first_fresh: bool = True,
              independent: bool = False, started: bool = False) -> _Plan:  # fmt: skip
        """``independent``: the frames are no sequence (spread over a trial, for calibration):
        each starts afresh with its passes, or, ``started``, from its own given pose (and
        ``repeat`` passes)."""
        enough = valid.sum(axis=1) >= MIN_MARKERS
        starts = enough & ~np.concatenate([[False], enough[:-1]])
        if independent:
            starts = enough & ~started
        if not first_fresh:  # frame 0 starts from a given pose (the analytic solution)
            starts[0] = False
        counts = np.where(starts | (independent & started), repeat, 1)
        counts[0] = repeat  # frame 0 always gets its passes
        frame = np.repeat(np.arange(valid.shape[0]), counts)
        first_row = np.concatenate([[True], frame[1:] != frame[:-1]])
        last = np.concatenate([frame[1:] != frame[:-1], [True]])
        fresh = first_row & starts[frame]
        given = first_row if independent and started else None
        return _Plan(frame, fresh, ~first_row, last, given)

    @property
    def n_rows(self) -> int:
        return self.frame.size

    @staticmethod
    def single(frame: int, repeat: int) -> _Plan:
        """One frame solved afresh (a retry)."""
        idx = np.full(repeat, frame)
        rows = np.arange(repeat)
        return _Plan(idx, rows == 0, rows > 0, rows == repeat - 1)


@dataclasses.dataclass(frozen=True, eq=False)
class _Setup:
    """What a fit of one trial needs before its scan: the compiled pieces and its numpy inputs."""

    problem: _Problem
    solver: object
    fn: Callable
    dtype: object
    free: np.ndarray
    base: np.ndarray  # (channels,) the frame vector outside the fitted channels
    y0: np.ndarray  # (free,) the pose the first row starts from (before a fresh realignment)
    rest: np.ndarray  # (free,) the rest pose (within the limits): where a retry starts from
    positions: np.ndarray  # (frames, markers, 3) as given (NaN gaps), not copied
    valid: np.ndarray  # (frames, markers) bool
    w_sqrt: np.ndarray  # (markers,) square roots of the marker weights
    repeat: int  # passes over a fresh frame (see _Plan)
    plan: _Plan
    # (kind, rounds, floor, adapt, memory rows, cap; skeleton units): static but the memory, an
    # array (0: off), so fits with and without a rate (calibration's) share one compiled scan
    robust: tuple
    starts: np.ndarray | None = None  # (frames, free) each frame's given start (independent)

    def start(self, cast, y=None, typical=None):
        """The scan's initial carry (``_scan_chunk``): the first row's start (or ``y``), zero
        velocity, nothing seen yet, the markers' typical distances (``typical = (distances,
        counts)`` from an earlier scan of the trial, or none yet)."""
        n_markers = self.positions.shape[1]
        if typical is None:
            typical = (cast(np.zeros(n_markers)), cast(np.zeros(n_markers)))
        y = cast(self.y0) if y is None else y
        return (y, cast(np.zeros(self.free.size)), jnp.asarray(False), *typical)

    @property
    def n_rows(self) -> int:
        return self.plan.n_rows

    def chunk_inputs(self, start: int, length: int, n: int, plan: _Plan | None = None):
        """Scan rows ``start:start+n`` of ``plan`` (default: the trial's), padded with
        zero-weight rows to ``length``: ``(measured (zeros at gaps), weights, fresh, again)``,
        and the frame index of each of the ``n`` rows."""
        plan = plan or self.plan
        frames = plan.frame[start : start + n]
        n_markers = self.positions.shape[1]
        v = self.valid[frames]
        meas = np.zeros((length, n_markers, 3))
        meas[:n] = np.where(v[..., None], self.positions[frames], 0.0)
        ws = np.zeros((length, n_markers))
        ws[:n] = self.w_sqrt[None, :] * v
        fresh = np.zeros(length, dtype=bool)
        fresh[:n] = plan.fresh[start : start + n]
        again = np.zeros(length, dtype=bool)
        again[:n] = plan.again[start : start + n]
        given = np.zeros(length, dtype=bool)
        begin = np.zeros((length, self.free.size))
        if plan.given is not None and self.starts is not None:
            given[:n] = plan.given[start : start + n]
            begin[:n] = self.starts[frames]
        return (meas, ws, fresh, again, given, begin), frames


def _setup(model, positions, weights, q_init, options, limits=None, slack_mm=None, *,
           independent=False, starts=None, priors=None, rate=None) -> _Setup:  # fmt: skip
    positions = np.asarray(positions, dtype=float)
    n_frames, n_markers = positions.shape[:2]
    if n_markers != len(model.names):
        raise IkfitError(f"fit: {n_markers} marker columns for {len(model.names)} model markers")
    if n_frames == 0:
        raise IkfitError("fit: no frames to fit")
    dtype = jnp.float64 if options.dtype == "float64" else jnp.float32
    if dtype == jnp.float64 and not jax.config.jax_enable_x64:
        raise IkfitError("[solver] dtype float64 needs jax_enable_x64 (set JAX_ENABLE_X64=1)")
    sk = model.skeleton
    w = np.ones(n_markers) if weights is None else np.asarray(weights, dtype=float)
    valid = np.isfinite(positions).all(axis=2)
    slack = np.zeros(n_markers) if slack_mm is None else np.asarray(slack_mm, dtype=float)
    if slack.shape != (n_markers,) or not np.all(np.isfinite(slack) & (slack >= 0)):
        raise IkfitError(f"fit: slack_mm must be {n_markers} numbers >= 0 (mm), one per marker")

    free = free_channels(model, options)
    if free.size == 0:
        raise IkfitError("fit: no channel moves any marker; check the markers' joints")
    # Without a given start, the first row realigns the rest pose onto the first frame with
    # markers (a fresh frame); the rest pose is also where the leverage of each marker is read.
    q0 = sk.zero_frame() if q_init is None else np.asarray(q_init, float)
    q0 = np.where(np.isfinite(q0), q0, sk.zero_frame())
    # Channels outside the fit: locked ones and non-root positions at rest, the rest (channels no
    # marker moves) as the initial guess has them.
    base = q0.copy()
    held = locked_channels(model, options)
    base[held] = sk.zero_frame()[held]
    base[free] = 0.0

    cast = lambda a: jnp.asarray(a, dtype)  # noqa: E731
    model_d = eqx.tree_at(
        lambda m: (m.offsets, m.skeleton.offsets), model, (cast(model.offsets), cast(sk.offsets))
    )
    lower, upper = channel_limits(sk, limits or {})
    limit_k = np.full(sk.n_channels, options.limit_stiffness * max(sk.height(), 1e-9))
    hard = np.ones(sk.n_channels, dtype=bool)
    for c, k in (priors or {}).items():  # soft pulls toward 0 replace a channel's limits
        lower[c], upper[c], limit_k[c], hard[c] = 0.0, 0.0, float(k), False
    lower, upper, limit_k, hard = lower[free], upper[free], limit_k[free], hard[free]
    q0[free] = np.where(hard, np.clip(q0[free], lower, upper), q0[free])
    rest = np.where(hard, np.clip(sk.zero_frame()[free], lower, upper), sk.zero_frame()[free])
    leverage = channel_leverage(model, q0, free)
    problem = _Problem(
        model_d,
        _Static(model.channel_mask()),
        tuple(int(i) for i in free),
        cast(lower),
        cast(upper),
        cast(limit_k),
        bool(np.isfinite(lower).any() or np.isfinite(upper).any()),
        float(options.extrapolate),
        tuple(bool(is_rotation(sk.channel_labels()[int(c)][1])) for c in free),
        cast(slack * unit_scale("mm", sk.unit)),
        bool(np.any(slack > 0)),
        cast(leverage),
        cast(w @ leverage),
        float(options.hold),
        float(options.hold_below),
        _align_layout(model, free),
        jnp.asarray(hard),
    )
    solver, fn = _make_solver(options, channel_scale(model, free), dtype, unit_scale("mm", sk.unit))
    # each marker's typical distance remembered over robust_memory_s of the trial (its rows;
    # none without a frame rate, or without a robust loss)
    memory = 0
    if rate is not None and options.robust != "none" and options.robust_memory_s > 0:
        memory = max(1, round(options.robust_memory_s * rate))
    robust = (options.robust, options.robust_rounds,
              options.robust_scale_mm * unit_scale("mm", sk.unit), float(options.robust_adapt),
              jnp.asarray(memory, dtype), options.robust_cap_mm * unit_scale("mm", sk.unit))  # fmt: skip
    # A fresh frame needs many steps (from a rigid alignment or the analytic solution); rather
    # than compile a second solver for it, the scan sees it `repeat` times, each pass
    # warm-started from the last, so one compiled chunk serves the whole trial.
    repeat = max(1, int(np.ceil(options.first_max_steps / options.max_steps)))
    if starts is not None:
        starts = np.asarray(starts, dtype=float)
        if starts.shape != (n_frames, sk.n_channels):
            raise IkfitError(f"fit: starts must be ({n_frames}, {sk.n_channels}) channel values")
        starts = np.where(hard, np.clip(starts[:, free], lower, upper), starts[:, free])
    plan = _Plan.build(valid, repeat, first_fresh=q_init is None, independent=independent,
                       started=starts is not None)  # fmt: skip
    return _Setup(problem, solver, fn, dtype, free, base, q0[free], rest, positions, valid,
                  np.sqrt(w), repeat, plan, robust, starts)  # fmt: skip


def trial_chunk(n_frames: int, options: SolverOptions) -> int:
    """The chunk length a fit of ``n_frames`` frames compiles its scan for (frame 0's passes
    included): what another fit passes as ``chunk`` to share that compiled program."""
    repeat = max(1, int(np.ceil(options.first_max_steps / options.max_steps)))
    return chunk_length(n_frames + repeat - 1, options)


def chunk_length(rows: int, options: SolverOptions) -> int:
    """Frames per compiled scan: a power of two (at least 16, at most ``options.chunk``), so
    trials of similar length share one compiled scan."""
    return min(options.chunk, 1 << max(int(np.ceil(np.log2(rows))), 4))


class _Outputs:
    """A trial's per-frame outputs, allocated once and filled chunk by chunk (each chunk's device
    arrays become numpy once, straight into place)."""

    def __init__(self, s: _Setup, n_channels: int):
        n_frames, n_markers = s.positions.shape[:2]
        out_dtype = np.float64 if s.dtype == jnp.float64 else np.float32
        self.s = s
        self.channels = np.empty((n_frames, n_channels))
        self.model_markers = np.empty((n_frames, n_markers, 3), dtype=out_dtype)
        self.residual_mm = np.empty((n_frames, n_markers))
        self.converged = np.zeros(n_frames, dtype=bool)
        self.steps = np.zeros(n_frames, dtype=np.int64)
        self.at_limit = np.zeros((n_frames, n_channels), dtype=bool)
        self.retried: list[int] = []
        self.to_mm = unit_scale(s.problem.model.skeleton.unit, "mm")
        self.sparse = s.valid.sum(axis=1) < MIN_MARKERS  # held, not fitted

    def put(self, start: int, frames: np.ndarray, q, p, ok, steps, at_limit,
            plan: _Plan | None = None) -> None:  # fmt: skip
        """Scan rows ``start:start+len(frames)`` of ``plan`` (device arrays, at least that long)
        into place: every row adds its steps to its frame, a frame's last row gives its values."""
        plan = plan or self.s.plan
        n = frames.size
        keep = plan.last[start : start + n]
        at = frames[keep]
        p_np = np.asarray(p)[:n][keep]
        self.channels[at] = np.asarray(q)[:n][keep]
        self.model_markers[at] = p_np
        self.converged[at] = np.asarray(ok)[:n][keep] & ~self.sparse[at]
        np.add.at(self.steps, frames, np.asarray(steps)[:n].astype(np.int64))
        lim = np.zeros((at.size, self.channels.shape[1]), dtype=bool)
        lim[:, self.s.free] = np.asarray(at_limit)[:n][keep]
        self.at_limit[at] = lim
        dist = np.linalg.norm(p_np - self.s.positions[at], axis=-1) * self.to_mm
        self.residual_mm[at] = np.where(self.s.valid[at], dist, np.nan)

    def finish(self) -> None:
        """Frames before the first with enough markers hold that frame's pose (the rows before
        it had nothing to start from: a T-pose at the origin is no pose of this trial)."""
        fitted = np.flatnonzero(~self.sparse)
        if fitted.size and fitted[0] > 0:
            f = fitted[0]
            self.channels[:f] = self.channels[f]
            self.model_markers[:f] = self.model_markers[f]
            self.at_limit[:f] = False

    def result(self, model, options, seconds, compile_seconds, steady_fps=None) -> FitResult:
        return FitResult(
            model=model,
            channels=self.channels,
            model_markers=self.model_markers,
            residual_mm=self.residual_mm,
            converged=self.converged,
            steps=self.steps,
            free=self.s.free,
            method=options.solver + ("" if options.robust == "none" else f"+{options.robust}"),
            at_limit=self.at_limit,
            retried=np.array(self.retried, dtype=int),
            seconds=seconds,
            compile_seconds=compile_seconds,
            steady_fps=steady_fps,
            sparse=self.sparse,
        )


def fit(
    model: MarkerModel,
    positions: np.ndarray,
    *,
    weights: Sequence[float] | np.ndarray | None = None,
    q_init: np.ndarray | None = None,
    options: SolverOptions = SolverOptions(),
    limits: dict[str, dict[str, tuple[float, float]]] | None = None,
    progress: Callable[[int, int], None] | None = None,
    slack_mm: Sequence[float] | np.ndarray | None = None,
    independent: bool = False,
    starts: np.ndarray | None = None,
    priors: dict[int, float] | None = None,
    chunk: int | None = None,
    rate: float | None = None,
) -> FitResult:
    """Fit every frame of ``positions`` ((frames, markers, 3), skeleton units, BVH axes, NaN gaps,
    columns in ``model.names`` order). ``q_init`` is frame 0's starting point (the analytic
    solution where the marker set allows it); by default a rigid alignment of the body root.
    ``slack_mm`` (one per marker, mm, 0 = none) is each marker's soft-tissue slack
    (``ikfit._soft_tissue``): a marker beyond it pulls with a weight that falls as it slides.
    ``independent``: the frames are no sequence (frames spread over a trial, for calibration):
    each starts afresh, or from ``starts`` ((frames, channels) values), with no velocity prior
    tying it to the row before. ``priors`` (``{channel index: weight}``, skeleton units per
    degree): a soft pull of those channels toward 0 in place of their limits (calibration's
    hinge-like knees). ``chunk``: rows per compiled scan (default ``chunk_length``): another
    fit's, to share its compiled program. ``rate`` (frames per second): with it, the robust loss
    learns each marker's typical distance over ``options.robust_memory_s`` of the trial
    (``_robust_weights``); without it, every frame is weighed on its own.

    A frame has converged when its solve ends at an optimum (``NormalLevenbergMarquardt``'s
    test); frames with fewer than ``MIN_MARKERS`` markers (``FitResult.sparse``) are held, not
    fitted, and never count as converged. Frames that did not converge are solved again from a
    fresh start (``_retry``).

    Memory: the inputs are read chunk by chunk (no full copy), the outputs allocated once and
    filled as each chunk finishes; ``model_markers`` is kept in the solve's dtype."""
    t0 = time.perf_counter()
    s = _setup(model, positions, weights, q_init, options, limits, slack_mm,
               independent=independent, starts=starts, priors=priors, rate=rate)  # fmt: skip
    (out,), compile_s, steady = drive([s], options, progress=progress, chunk=chunk)
    return out.result(model, options, time.perf_counter() - t0, compile_s, steady)


def _device_rows(rows, cast):
    return tuple(jnp.asarray(r) if r.dtype == bool else cast(r) for r in rows)


@filter_jit
def _fit_chunks(solver, fn, max_steps, problem, base, y_start, rows, robust):
    """``_scan_chunk`` over a leading trials axis of ``base``, ``y_start`` and ``rows``; the
    solver and the problem are shared (``fit_many``)."""
    return jax.vmap(
        lambda b, y, r: _scan_chunk(solver, fn, max_steps, problem, b, y, r, robust)
    )(base, y_start, rows)


def drive(setups: Sequence[_Setup], options: SolverOptions, *, progress=None,
          chunk: int | None = None):  # fmt: skip
    """The chunk loop every fit runs: each trial's scan rows (``_Plan``) fed chunk by chunk to
    one compiled scan, the warm start carried from chunk to chunk, outputs filled in place;
    then each trial's retries and its leading held frames. One setup: ``_fit_chunk``; several
    (``fit_many``: one model, trials side by side): ``_fit_chunks``, vmapped over the trials,
    each padded with zero-weight rows to the longest. Returns (outputs per trial, compile
    seconds: the first chunk's call, frames/s of the chunks after the first or None)."""
    s0 = setups[0]
    cast = lambda a: jnp.asarray(a, s0.dtype)  # noqa: E731
    total = max(s.n_rows for s in setups)
    chunk = chunk or chunk_length(total, options)
    outs = [_Outputs(s, s.problem.model.skeleton.n_channels) for s in setups]
    bases = [cast(s.base) for s in setups]
    carry = [s.start(cast) for s in setups]
    compile_s, steady_s, steady_frames = 0.0, 0.0, 0
    done = 0
    while done < total:
        parts = [s.chunk_inputs(done, chunk, max(min(chunk, s.n_rows - done), 0)) for s in setups]
        rows = [_device_rows(r, cast) for r, _ in parts]
        t_c = time.perf_counter()
        if len(setups) == 1:
            answers = [_fit_chunk(s0.solver, s0.fn, options.max_steps, s0.problem, bases[0],
                                  carry[0], rows[0], s0.robust)]  # fmt: skip
        else:
            stack = lambda xs: jax.tree_util.tree_map(lambda *a: jnp.stack(a), *xs)  # noqa: E731
            both = _fit_chunks(s0.solver, s0.fn, options.max_steps, s0.problem, stack(bases),
                               stack(carry), stack(rows), s0.robust)  # fmt: skip
            both = jax.tree_util.tree_map(np.asarray, both)
            answers = [jax.tree_util.tree_map(lambda a, k=k: a[k], both)
                       for k in range(len(setups))]  # fmt: skip
        jax.block_until_ready(answers[0][1])
        seconds = time.perf_counter() - t_c
        n_rows = sum(frames.size for _, frames in parts)
        if done == 0:
            compile_s = seconds  # the first call compiles (unless cached)
        else:
            steady_s += seconds
            steady_frames += n_rows
        for k, (s, out, (_, frames), answer) in enumerate(
            zip(setups, outs, parts, answers, strict=True)
        ):
            y_next, q, p, ok, st, lim = answer
            n = frames.size
            if n == 0:
                continue  # this trial ended in an earlier chunk
            # the warm start for the next chunk is the last real row, not the padding (padding
            # rows have no markers: carry the last real row, at rest)
            carry[k] = y_next if n == chunk else s.start(
                cast, cast(np.asarray(q[n - 1])[s.free]), y_next[3:])
            out.put(done, frames, q, p, ok, st, lim)
        del answers
        done += chunk
        if progress:
            progress(sum(int(s.plan.last[:done].sum()) for s in setups),
                     sum(s.positions.shape[0] for s in setups))  # fmt: skip
    for s, out, base, last in zip(setups, outs, bases, carry, strict=True):
        _retry(s, out, options, base, chunk, cast, last[3:])
        out.finish()
    steady = steady_frames / steady_s if steady_frames and steady_s > 0 else None
    return outs, compile_s, steady


def _retry(s: _Setup, out: _Outputs, options: SolverOptions, base, chunk: int, cast,
           typical) -> None:  # fmt: skip
    """Frames (with markers) that did not converge are solved again from a fresh start (the rest
    pose realigned rigidly onto the frame, ``repeat`` passes), fed to the same compiled scan (no
    new compilation), and the new solution kept when it converged and fits the markers at least
    as well. At most ``options.retries``. ``typical``: the markers' typical distances at the end
    of the trial's scan (``_Setup.start``)."""
    bad = np.flatnonzero(~out.converged & ~out.sparse)[: options.retries]
    y_rest = cast(s.rest)
    for f in bad:
        plan = _Plan.single(int(f), min(s.repeat, chunk))
        n = plan.n_rows
        rows, frames = s.chunk_inputs(0, chunk, n, plan)
        start = s.start(cast, y_rest, typical)
        _, q, p, ok, st, lim = _fit_chunk(s.solver, s.fn, options.max_steps, s.problem, base,
                                          start, _device_rows(rows, cast), s.robust)  # fmt: skip
        k = n - 1
        p_k = np.asarray(p[k], dtype=float)
        v = s.valid[f]
        dist = np.linalg.norm(p_k - s.positions[f], axis=-1) * out.to_mm
        new_rms = np.sqrt(np.mean(dist[v] ** 2))
        old_rms = np.sqrt(np.nanmean(out.residual_mm[f] ** 2))
        out.steps[f] += int(np.asarray(st)[:n].sum())
        if bool(ok[k]) and new_rms <= old_rms + 1e-9:
            out.channels[f] = np.asarray(q[k])
            out.model_markers[f] = p_k
            out.residual_mm[f] = np.where(v, dist, np.nan)
            out.converged[f] = True
            lim_row = np.zeros(out.channels.shape[1], dtype=bool)
            lim_row[s.free] = np.asarray(lim[k])
            out.at_limit[f] = lim_row
        out.retried.append(int(f))


@eqx.filter_jit
def _optimality(solver, fn, problem, base, ys, measured, w_sqrt):
    def one(y, meas, w):
        return solver.gauss_newton_motion(fn, y, (problem, base, meas, w))

    return jax.vmap(one)(ys, measured, w_sqrt)


def optimality_mm(model: MarkerModel, positions: np.ndarray, channels: np.ndarray, *,
                  weights=None, options: SolverOptions = SolverOptions(),
                  limits=None) -> np.ndarray:  # fmt: skip
    """(frames,) how far each frame of ``channels`` is from an optimum of plain weighted least
    squares on ``positions`` (with the joint limits as the fit has them): the RMS marker motion,
    mm, of a Gauss-Newton step from it (``NormalLevenbergMarquardt``'s optimality test); NaN for
    frames with fewer than ``MIN_MARKERS`` markers. Judges the answers of other solvers
    (OpenSim's) by the test ikfit's own frames must pass."""
    opts = dataclasses.replace(options.plain(), solver="lm")
    s = _setup(model, positions, weights, None, opts, limits)
    cast = lambda a: jnp.asarray(a, s.dtype)  # noqa: E731
    meas = np.where(s.valid[..., None], s.positions, 0.0)
    ws = s.w_sqrt[None, :] * s.valid
    ys = np.asarray(channels, dtype=float)[:, s.free]
    motion = np.asarray(_optimality(s.solver, s.fn, s.problem, cast(s.base), cast(ys), cast(meas),
                                    cast(ws)), dtype=float)  # fmt: skip
    motion *= unit_scale(model.skeleton.unit, "mm")
    return np.where(s.valid.sum(axis=1) >= MIN_MARKERS, motion, np.nan)
