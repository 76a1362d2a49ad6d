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
from .._kinematics import MarkerModel, forward_kinematics, marker_jacobian, marker_positions
from .._rotations import matrix_to_euler_np
from .._skeleton import channel_axis, is_rotation
from .._soft_tissue import slack_sqrt_weights
from .._units import unit_scale
from ._normal_lm import NormalLevenbergMarquardt

SOLVERS = ("lm", "optx-lm", "gn", "dogleg")


@dataclasses.dataclass(frozen=True)
class SolverOptions:
    """How each frame is solved. Tolerances are in channel units (degrees, skeleton units)."""

    solver: str = "lm"
    max_steps: int = 30  # per frame after the first
    first_max_steps: int = 300  # frame 0, from the analytic solution or a rigid alignment
    rtol: float = 1e-3  # optimistix's stock solvers: relative step tolerance
    atol: float = 1e-3  # ... and absolute (degrees, skeleton units)
    # ikfit's solver stops when a step moves the markers less than this (mm). Gauss-Newton
    # converges quadratically near the optimum, so the error left is far smaller (~0.001 mm).
    tol_mm: float = 0.05
    # Velocity prior: pull toward the previous frame's pose, relative to the damping scale (a
    # tenth of the figure per radian). 1e-6 only keeps the normal equations definite (holds
    # channels no marker determines); 0.03 (the robust fitter's) also steadies channels a
    # frame's markers barely determine, at ~0.04 mm of marker RMS on the demo.
    prior: float = 1e-6
    # A channel whose markers are mostly gone in a frame (gaps, jumps, swaps left out: less than
    # `hold_below` of its marker leverage left) is held near its last pose by a prior `hold`
    # times stronger than the damping scale, instead of following what little is left (a
    # marker 10 mm off the joint turning a foot to its limit while the toe marker is missing).
    hold: float = 100.0
    hold_below: float = 0.05
    dtype: str = "float32"  # "float64" for exact-recovery checks
    lock: tuple[str, ...] = ()  # "Joint" (all its channels) or "Joint:Channel": held at rest
    free_positions: tuple[str, ...] = ()  # non-root joints whose position channels are fitted
    chunk: int = 2048  # frames per compiled scan (padded; the last chunk too)
    robust: str = "none"  # "none", "huber" or "cauchy": loss on each marker's distance
    robust_scale_mm: float = 20.0  # distance at which the robust loss starts to discount
    robust_rounds: int = 2  # reweighting rounds per frame (the first from the warm start)
    limit_stiffness: float = 0.1  # penalty per degree beyond a limit, in figure heights
    extrapolate: float = 1.0  # warm start: previous pose + this x the last frame's change
    retries: int = 50  # frames that did not converge, solved again from a fresh start

    def __post_init__(self):
        if self.solver not in SOLVERS:
            raise IkfitError(f"[solver] solver: {self.solver!r} is not one of {', '.join(SOLVERS)}")
        if self.dtype not in ("float32", "float64"):
            raise IkfitError(f"[solver] dtype: {self.dtype!r} is not float32 or float64")
        if self.robust not in ("none", "huber", "cauchy"):
            raise IkfitError(f"[solver] robust: {self.robust!r} is not none, huber or cauchy")
        if self.robust_scale_mm <= 0 or self.robust_rounds < 1 or self.limit_stiffness <= 0:
            raise IkfitError("[solver] robust_scale_mm, robust_rounds, limit_stiffness must be > 0")
        if self.max_steps < 1 or self.first_max_steps < 1 or self.chunk < 1:
            raise IkfitError("[solver] max_steps, first_max_steps and chunk must be positive")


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
    method: str = "lsq"
    at_limit: np.ndarray | None = None  # (frames, channels) bool: held at a joint limit
    retried: np.ndarray | None = None  # frames solved again from a fresh start (not converged)
    seconds: float = 0.0  # wall time of the fit, compilation included
    compile_seconds: float = 0.0
    # frames/s of the chunks after the first (compiled; None for a trial of one chunk, whose
    # first call compiles and runs the whole scan, inseparably)
    steady_fps: float | None = None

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


def free_channels(model: MarkerModel, options: SolverOptions = SolverOptions()) -> np.ndarray:
    """Indices of the channels the fit varies: those that move some marker, less locked ones and
    the position channels of non-root joints (kept at their OFFSET unless ``free_positions``)."""
    sk = model.skeleton
    moves = model.channel_mask().any(axis=0)
    keep = []
    locks = {tuple(x.split(":", 1)) if ":" in x else (x, None) for x in options.lock}
    for joint, _ in locks:
        sk.index(joint)  # unknown joints are an error, named
    for idx, (joint, chan) in enumerate(sk.channel_labels()):
        if not moves[idx] or (joint, None) in locks or (joint, chan) in locks:
            continue
        node = sk.index(joint)
        if not is_rotation(chan) and sk.parents[node] >= 0 and joint not in options.free_positions:
            continue
        keep.append(idx)
    return np.array(keep, dtype=np.int64)


def held_channels(model: MarkerModel, options: SolverOptions = SolverOptions()) -> np.ndarray:
    """Indices of the channels the fit does not vary (all but ``free_channels``)."""
    return np.setdiff1d(np.arange(model.skeleton.n_channels), free_channels(model, options))


def locked_channels(model: MarkerModel, options: SolverOptions) -> np.ndarray:
    """Indices held at rest: locked channels and position channels of non-root joints."""
    sk = model.skeleton
    locks = {tuple(x.split(":", 1)) if ":" in x else (x, None) for x in options.lock}
    out = []
    for idx, (joint, chan) in enumerate(sk.channel_labels()):
        node = sk.index(joint)
        fixed_position = (
            not is_rotation(chan) and sk.parents[node] >= 0 and joint not in options.free_positions
        )
        if (joint, None) in locks or (joint, chan) in locks or fixed_position:
            out.append(idx)
    return np.array(out, dtype=np.int64)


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


@eqx.filter_jit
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


class _Problem(eqx.Module):
    """Everything one frame's solve needs that is not per frame (static structure + arrays)."""

    model: MarkerModel
    mask: _Static = eqx.field(static=True)  # (markers, channels) bool, see channel_mask
    free: tuple[int, ...] = eqx.field(static=True)
    lower: Array  # (free,) joint limits of the free channels (-inf / +inf where none)
    upper: Array
    limit_k: Array  # scalar: penalty residual per degree beyond a limit (skeleton units)
    has_limits: bool = eqx.field(static=True)
    extrapolate: float = eqx.field(static=True, default=1.0)  # warm start: y + extrapolate * v
    rotation: tuple[bool, ...] = eqx.field(static=True, default=())  # free channel is a rotation
    slack: Array | None = None  # (markers,) soft-tissue slack, skeleton units (ikfit._soft_tissue)
    has_slack: bool = eqx.field(static=True, default=False)
    leverage: Array | None = None  # (markers, free) |d marker / d channel|^2 at the start pose
    leverage_all: Array | None = None  # (free,) leverage with every marker present
    hold: float = eqx.field(static=True, default=0.0)
    hold_below: float = eqx.field(static=True, default=0.0)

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


def _residual_and_jacobian(y, args):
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
        active = ((y > problem.upper) | (y < problem.lower)).astype(y.dtype)
        jac = jnp.concatenate([jac, jnp.diag(problem.limit_k * active)])
    return r, (jac, None)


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
            prior=options.prior,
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
    ok = sol.result == optx.RESULTS.successful
    y = jnp.where(jnp.all(jnp.isfinite(sol.value)), sol.value, y0)
    return y, ok & jnp.all(jnp.isfinite(sol.value)), sol.stats["num_steps"]


def _robust_weights(kind: str, scale, problem, y, base, measured, w_sqrt):
    """IRLS weights (sqrt) per marker at pose ``y``: Huber ``min(1, c / d)``, Cauchy
    ``1 / (1 + (d / c)^2)`` (none for ``kind == "none"``), times each marker's soft-tissue slack
    weight (``ikfit._soft_tissue``) where the problem has slack, times the marker's own weight
    (zero for gaps)."""
    q = problem.full(y, base)
    p = marker_positions(problem.model, forward_kinematics(problem.model.skeleton, q))
    d = jnp.sqrt(jnp.sum((p - measured) ** 2, axis=1) + 1e-12)
    w_sqrt = w_sqrt * slack_sqrt_weights(d, problem.slack) if problem.has_slack else w_sqrt
    if kind == "none":
        return w_sqrt
    if kind == "huber":
        w = jnp.minimum(1.0, scale / d)
    else:
        w = 1.0 / (1.0 + (d / scale) ** 2)
    return w_sqrt * jnp.sqrt(w)


def _scan_chunk(solver, fn, max_steps, problem, base, y_start, measured, w_sqrt, robust):
    """One scan over a chunk of frames, warm start carried from frame to frame (``_fit_chunk``
    compiles it; ``ikfit.solvers._fit_many`` vmaps it over trials).

    ``robust = (kind, rounds, scale)``: with a robust loss or soft-tissue slack each frame is
    solved ``rounds`` times, reweighting the markers by their distance (iteratively reweighted
    least squares); the first weights come from the warm start, so a marker that jumps away
    from where the previous pose predicts it is discounted from the first step.
    """
    kind, rounds, scale = robust
    irls = kind != "none" or problem.has_slack

    def body(carry, frame):
        y_prev, v_prev, seen_prev = carry
        meas, w = frame
        # Warm start: constant-velocity extrapolation while this frame and the last two saw
        # every marker (fewer steps per frame); otherwise the previous pose itself, so a segment
        # whose markers are gone is held where it was, not carried on.
        seen = jnp.all(w > 0)
        # ... and only for channels moving less than 15 degrees (or units) a frame: a jump in the
        # data must not be carried on
        v = jnp.where(jnp.abs(v_prev) < 15.0, v_prev, 0.0)
        y = jnp.where(seen & seen_prev, y_prev + problem.extrapolate * v, y_prev)
        steps, ok = 0, True
        hold = problem.hold_weights(w)
        for _ in range(rounds if irls else 1):
            w_eff = _robust_weights(kind, scale, problem, y, base, meas, w) if irls else w
            y, ok_r, st = _solve_frame(solver, fn, max_steps, y, (problem, base, meas, w_eff),
                                       y_prev, hold)  # fmt: skip
            steps, ok = steps + st, ok_r
        # Continuity: a rotation is the same pose 360 degrees on, so take the turn nearest the
        # previous frame (no wraps in the output, and no spin carried into the next warm start).
        rot = np.asarray(problem.rotation, dtype=bool) if problem.rotation else False
        y = jnp.where(rot, y - 360.0 * jnp.round((y - y_prev) / 360.0), y)
        at_limit = (y >= problem.upper - 1e-3) | (y <= problem.lower + 1e-3)
        y = jnp.clip(y, problem.lower, problem.upper)
        return (y, y - y_prev, seen), (y, ok, steps, at_limit)

    y0, v0, seen0 = y_start
    (y_last, v_last, seen_last), (ys, ok, steps, at_limit) = jax.lax.scan(
        body, (y0, v0, seen0), (measured, w_sqrt)
    )
    q = jax.vmap(problem.full, in_axes=(0, None))(ys, base)
    p = jax.vmap(
        lambda qq: marker_positions(problem.model, forward_kinematics(problem.model.skeleton, qq))
    )(q)
    return (y_last, v_last, seen_last), q, p, ok, steps, at_limit


_fit_chunk = eqx.filter_jit(_scan_chunk)


@eqx.filter_jit
def _markers_batch(model: MarkerModel, q):
    return jax.vmap(lambda qq: marker_positions(model, forward_kinematics(model.skeleton, qq)))(q)


def model_markers_batch(model: MarkerModel, channels: np.ndarray) -> np.ndarray:
    """Model marker positions for every frame of ``channels`` (numpy in, numpy out)."""
    return np.asarray(_markers_batch(model, jnp.asarray(channels)), dtype=float)


def rigid_root_guess(model: MarkerModel, measured: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """A frame vector with every channel at rest except the root's: its rotation and position
    from a rigid (Kabsch) alignment of the rest-pose markers to one frame of measured markers.
    With fewer than 3 markers only the position is aligned (centroids)."""
    sk = model.skeleton
    q = sk.zero_frame()
    root = 0
    chans = sk.channels[root]
    start = int(sk.channel_start[root])
    # Rest pose with the root at the origin: rotations are identities, so positions are sums of
    # OFFSETs (numpy, no compilation).
    nodes = sk.rest_positions() - sk.offsets[root]
    rest = nodes[list(model.joints)] + np.asarray(model.offsets)
    below_root = np.array([0 in sk.ancestors(j) for j in model.joints])
    use = valid & below_root
    if not use.any():
        return sk.zero_frame()
    a, b = rest[use], measured[use]
    rot = np.eye(3)
    if use.sum() >= 3:
        ca, cb = a.mean(0), b.mean(0)
        h = (a - ca).T @ (b - cb)
        u, _, vt = np.linalg.svd(h)
        d = np.sign(np.linalg.det(vt.T @ u.T))
        rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
        if np.linalg.matrix_rank(a - ca, tol=1e-9 * max(sk.height(), 1.0)) < 2:
            rot = np.eye(3)
    t = b.mean(0) - rot @ a.mean(0)
    rot_chans = [c for c in chans if is_rotation(c)]
    if len(rot_chans) == 3:
        order = "".join(c[0] for c in rot_chans)
        first, _ = matrix_to_euler_np(rot, order)
        it = iter(first)
        for k, c in enumerate(chans):
            if is_rotation(c):
                q[start + k] = next(it)
    else:
        t = b.mean(0) - a.mean(0)
    for k, c in enumerate(chans):
        if not is_rotation(c):
            q[start + k] = t[channel_axis(c)]
    return q


@dataclasses.dataclass(frozen=True, eq=False)
class _Setup:
    """What a fit of one trial needs before its scan: the compiled pieces and its numpy inputs."""

    problem: _Problem
    solver: object
    fn: Callable
    dtype: object
    free: np.ndarray
    base: np.ndarray  # (channels,) the frame vector outside the fitted channels
    y0: np.ndarray  # (free,) frame 0's starting point
    positions: np.ndarray  # (frames, markers, 3) as given (NaN gaps), not copied
    valid: np.ndarray  # (frames, markers) bool
    w_sqrt: np.ndarray  # (markers,) square roots of the marker weights
    repeat: int  # frame 0 is fed to the scan this many times (see fit)
    robust: tuple  # (kind, rounds, scale in skeleton units): static for the scan

    def start(self, cast):
        """The scan's initial carry: frame 0's start, zero velocity, nothing seen yet."""
        return (cast(self.y0), cast(np.zeros(self.free.size)), jnp.asarray(False))

    @property
    def n_rows(self) -> int:
        """Scan rows: the frames plus frame 0's extra copies."""
        return self.positions.shape[0] + self.repeat - 1

    def chunk_inputs(self, start: int, length: int, n: int):
        """Measured markers (zeros at gaps) and weights for scan rows ``start:start+n``, padded
        with zero weights to ``length`` rows; and the frame index of each of the ``n`` rows."""
        frames = np.maximum(np.arange(start, start + n) - (self.repeat - 1), 0)
        n_markers = self.positions.shape[1]
        v = self.valid[frames]
        meas = np.zeros((length, n_markers, 3))
        meas[:n] = np.where(v[..., None], self.positions[frames], 0.0)
        ws = np.zeros((length, n_markers))
        ws[:n] = self.w_sqrt[None, :] * v
        return meas, ws, frames


def _setup(model, positions, weights, q_init, options, limits=None, slack_mm=None) -> _Setup:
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
    if q_init is None:
        q0 = rigid_root_guess(model, np.where(valid[0][:, None], positions[0], 0.0), valid[0])
    else:
        q0 = np.asarray(q_init, float)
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
    lower, upper = lower[free], upper[free]
    q0[free] = np.clip(q0[free], lower, upper)
    leverage = channel_leverage(model, q0, free)
    problem = _Problem(
        model_d,
        _Static(model.channel_mask()),
        tuple(int(i) for i in free),
        cast(lower),
        cast(upper),
        cast(options.limit_stiffness * max(sk.height(), 1e-9)),
        bool(np.isfinite(lower).any() or np.isfinite(upper).any()),
        float(options.extrapolate),
        tuple(bool(is_rotation(sk.channel_labels()[int(c)][1])) for c in free),
        cast(slack * unit_scale("mm", sk.unit)),
        bool(np.any(slack > 0)),
        cast(leverage),
        cast(w @ leverage),
        float(options.hold),
        float(options.hold_below),
    )
    solver, fn = _make_solver(options, channel_scale(model, free), dtype, unit_scale("mm", sk.unit))
    robust = (options.robust, options.robust_rounds,
              options.robust_scale_mm * unit_scale("mm", sk.unit))  # fmt: skip
    # Frame 0 needs many steps (from the analytic solution or a rigid alignment); rather than
    # compile a second solver for it, the scan sees it `repeat` times, each copy warm-started
    # from the last, so one compiled chunk serves the whole trial.
    repeat = max(1, int(np.ceil(options.first_max_steps / options.max_steps)))
    return _Setup(problem, solver, fn, dtype, free, base, q0[free], positions, valid,
                  np.sqrt(w), repeat, robust)  # fmt: skip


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
        self.converged = np.empty(n_frames, dtype=bool)
        self.steps = np.zeros(n_frames, dtype=np.int64)
        self.at_limit = np.zeros((n_frames, n_channels), dtype=bool)
        self.retried: list[int] = []
        self.to_mm = unit_scale(s.problem.model.skeleton.unit, "mm")

    def put(self, start: int, frames: np.ndarray, q, p, ok, steps, at_limit) -> None:
        """Scan rows ``start:start+len(frames)`` (device arrays, at least that long) into place;
        frame 0's copies add their steps to frame 0, its last copy gives its values."""
        n = frames.size
        keep = np.arange(start, start + n) >= self.s.repeat - 1
        at = frames[keep]
        p_np = np.asarray(p)[:n][keep]
        self.channels[at] = np.asarray(q)[:n][keep]
        self.model_markers[at] = p_np
        self.converged[at] = np.asarray(ok)[:n][keep]
        np.add.at(self.steps, frames, np.asarray(steps)[:n].astype(np.int64))
        lim = np.zeros((at.size, self.channels.shape[1]), dtype=bool)
        lim[:, self.s.free] = np.asarray(at_limit)[:n][keep]
        self.at_limit[at] = lim
        dist = np.linalg.norm(p_np - self.s.positions[at], axis=2) * self.to_mm
        self.residual_mm[at] = np.where(self.s.valid[at], dist, np.nan)

    def result(self, model, options, seconds, compile_seconds, steady_fps=None) -> FitResult:
        return FitResult(
            model=model,
            channels=self.channels,
            model_markers=self.model_markers,
            residual_mm=self.residual_mm,
            converged=self.converged,
            steps=self.steps,
            free=self.s.free,
            method=f"lsq/{options.solver}"
            + ("" if options.robust == "none" else f"+{options.robust}"),
            at_limit=self.at_limit,
            retried=np.array(self.retried, dtype=int),
            seconds=seconds,
            compile_seconds=compile_seconds,
            steady_fps=steady_fps,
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
) -> FitResult:
    """Fit every frame of ``positions`` ((frames, markers, 3), skeleton units, BVH axes, NaN gaps,
    columns in ``model.names`` order). ``q_init`` is frame 0's starting point (the analytic
    solution where the marker set allows it); by default a rigid alignment of the root.
    ``slack_mm`` (one per marker, mm, 0 = none) is each marker's soft-tissue slack
    (``ikfit._soft_tissue``): a marker beyond it pulls with a weight that falls as it slides.

    Memory: the inputs are read chunk by chunk (no full copy), the outputs allocated once and
    filled as each chunk finishes; ``model_markers`` is kept in the solve's dtype."""
    t0 = time.perf_counter()
    s = _setup(model, positions, weights, q_init, options, limits, slack_mm)
    n_frames = s.positions.shape[0]
    cast = lambda a: jnp.asarray(a, s.dtype)  # noqa: E731
    total = s.n_rows
    chunk = chunk_length(total, options)
    out = _Outputs(s, model.skeleton.n_channels)
    base = cast(s.base)
    y_last = s.start(cast)
    compile_s = 0.0
    steady_s, steady_frames = 0.0, 0
    done = 0
    while done < total:
        n = min(chunk, total - done)
        meas, ws, frames = s.chunk_inputs(done, chunk, n)
        t_c = time.perf_counter()
        y_next, q, p, ok, st, lim = _fit_chunk(
            s.solver, s.fn, options.max_steps, s.problem, base, y_last, cast(meas), cast(ws),
            s.robust,
        )  # fmt: skip
        jax.block_until_ready(q)
        if done == 0:
            compile_s = time.perf_counter() - t_c  # the first call compiles (unless cached)
        else:
            steady_s += time.perf_counter() - t_c
            steady_frames += n
        # the warm start for the next chunk is the last real frame, not the padding
        if n == chunk:
            y_last = y_next
        else:  # padding frames have no markers: carry the last real frame, at rest
            y_last = (
                jnp.asarray(q[n - 1])[s.free],
                cast(np.zeros(s.free.size)),
                jnp.asarray(False),
            )
        out.put(done, frames, q, p, ok, st, lim)
        del q, p, ok, st, lim
        done += n
        if progress:
            progress(max(done - (s.repeat - 1), 0), n_frames)
    _retry(s, out, options, base, chunk, cast, model)
    steady = steady_frames / steady_s if steady_frames and steady_s > 0 else None
    return out.result(model, options, time.perf_counter() - t0, compile_s, steady)


def _retry(s: _Setup, out: _Outputs, options: SolverOptions, base, chunk: int, cast, model) -> None:
    """Frames that did not converge are solved again from a fresh start (a rigid alignment of
    the root), fed to the same compiled scan (no new compilation), and the new solution kept
    when it converged and fits the markers at least as well. At most ``options.retries``."""
    bad = np.flatnonzero(~out.converged)[: options.retries]
    n_markers = s.positions.shape[1]
    for f in bad:
        v = s.valid[f]
        if not v.any():
            continue
        meas_f = np.where(v[:, None], s.positions[f], 0.0)
        q0 = rigid_root_guess(model, meas_f, v)
        q0[~np.isin(np.arange(q0.size), s.free)] = s.base[~np.isin(np.arange(q0.size), s.free)]
        n = min(s.repeat, chunk)
        meas = np.zeros((chunk, n_markers, 3))
        ws = np.zeros((chunk, n_markers))
        meas[:n], ws[:n] = meas_f, s.w_sqrt * v
        start = (cast(q0[s.free]), cast(np.zeros(s.free.size)), jnp.asarray(False))
        _, q, p, ok, st, lim = _fit_chunk(
            s.solver, s.fn, options.max_steps, s.problem, base, start, cast(meas), cast(ws),
            s.robust,
        )  # fmt: skip
        k = n - 1
        p_k = np.asarray(p[k], dtype=float)
        dist = np.linalg.norm(p_k - s.positions[f], axis=2 if p_k.ndim == 3 else 1) * out.to_mm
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
