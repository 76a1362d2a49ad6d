"""The design card's fitter: per frame, weighted least squares of model vs measured markers over the
skeleton's free channels, with optimistix, each frame warm-started from the previous one, the whole
trial in one jitted ``lax.scan`` (run chunk by chunk, carrying the warm start, so long captures
stay in flat memory and a progress callback fires between chunks, never per frame).

Units and axes: marker positions in the skeleton's unit, BVH axes (Y up); channel values are BVH
values (degrees, skeleton units). Missing markers are weights of zero (their coordinates replaced
by zeros), never NaNs inside the solver.

Solvers (``SolverOptions.solver``):

- ``"lm"`` (default): :class:`~ikfit._fit.normal_lm.NormalLevenbergMarquardt`, composed from
  optimistix's parts, with the exact geometric Jacobian of ``ikfit._kinematics``.
- ``"optx-lm"``, ``"gn"``, ``"dogleg"``: optimistix's stock ``LevenbergMarquardt``,
  ``GaussNewton`` and ``Dogleg``, fed the same residuals (the Jacobian reaches them through a
  ``jax.custom_jvp``). Kept as references: slower, same optimum.

This module is the driver: ``fit`` (one trial) and ``fit_many`` (many trials of one skeleton and
marker set) run the same chunk loop (``drive``) over the scan of ``ikfit._fit.scan``, with the
same retries. ``fit_many`` vmaps the scan over trials padded (zero weights) to the same length,
each carrying its own warm start: every frame's solve is a small problem (tens of channels), so
one trial leaves a CPU's vector units and a GPU mostly idle, and vmapping puts the trials side by
side in every operation. The batched solver loop runs until the slowest trial of the batch has
converged at that frame (the others take masked steps that change nothing), so results equal
trial-by-trial fits to the solver's tolerance, not bit for bit. On a GPU this is where the batch
dimension belongs (nothing here is CPU-specific).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import _exported
from .._cache import release_compiled_if_crowded
from .._errors import IkfitError
from .._exported import filter_jit
from .._kinematics import MarkerModel
from .._markers import float_array
from .._rotations import DEG, nearest_form
from .._skeleton import hinge_problem, is_rotation
from .._units import unit_scale
from .channels import (
    channel_leverage,
    channel_limits,
    channel_scale,
    free_channels,
    interpolate_rows,
    locked_channels,
    on_limit,
    unseen_frames,
)
from .options import SolverOptions
from .problem import _align_layout, _make_solver, _Problem, _Static, to_device
from .result import MIN_MARKERS, FitResult, frame_blocks, residual_mm
from .scan import _fit_chunk, _scan_chunk, no_warm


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
    independent: bool = False  # the frames are no sequence (calibration's, spread over a trial)

    def start(self, cast, y=None, typical=None):
        """The scan's initial carry (``_scan_chunk``): the first row's start (or ``y``), zero
        velocity, nothing seen yet, the markers' typical distances (``typical = (distances,
        counts)`` from an earlier scan of the trial, or none yet), no previous solve to start
        from (``scan.no_warm``)."""
        n_markers = self.positions.shape[1]
        if typical is None:
            typical = (cast(np.zeros(n_markers)), cast(np.zeros(n_markers)))
        y = cast(self.y0) if y is None else y
        warm = no_warm(self.problem, self.solver, self.fn, self.robust, n_markers, cast)
        return (y, cast(np.zeros(self.free.size)), jax.device_put(np.asarray(False)), *typical,
                warm)  # fmt: skip

    @property
    def n_rows(self) -> int:
        return self.plan.n_rows

    def chunk_inputs(self, start: int, length: int, n: int, plan: _Plan | None = None):
        """Scan rows ``start:start+n`` of ``plan`` (default: the trial's), padded with
        zero-weight rows to ``length``: ``(measured (zeros at gaps), weights, fresh, again,
        given, start, real)`` (``real``: False on the padding, which the scan skips), and the
        frame index of each of the ``n`` rows."""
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
        real = np.arange(length) < n
        return (meas, ws, fresh, again, given, begin, real), frames


def _setup(model, positions, weights, q_init, options, limits=None, slack_mm=None, *,
           independent=False, starts=None, priors=None, rate=None) -> _Setup:  # fmt: skip
    positions = float_array(positions)  # float32 (prepared) or float64, not copied
    n_frames, n_markers = positions.shape[:2]
    if n_markers != len(model.names):
        raise IkfitError(f"fit: {n_markers} marker columns for {len(model.names)} model markers")
    if n_frames == 0:
        raise IkfitError("fit: no frames to fit")
    dtype = jnp.float64 if options.dtype == "float64" else jnp.float32
    if dtype == jnp.float64 and not jax.config.jax_enable_x64:
        raise IkfitError("SolverOptions: dtype float64 needs jax_enable_x64 (set JAX_ENABLE_X64=1)")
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
    locked = locked_channels(model, options)
    base[locked] = sk.zero_frame()[locked]
    base[free] = 0.0

    cast = to_device(dtype)
    model_d = eqx.tree_at(
        lambda m: (m.offsets, m.skeleton.offsets), model, (cast(model.offsets), cast(sk.offsets))
    )
    lower, upper = channel_limits(sk, limits or {})
    limit_k0 = options.limit_stiffness * max(sk.height(), 1e-9)  # per degree
    limit_k = np.full(sk.n_channels, limit_k0)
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
        jax.device_put(hard),
        *_hinges(sk, options, free, cast, limit_k0),
        predict=bool(options.predict),
    )
    solver, fn = _make_solver(options, channel_scale(model, free), dtype, unit_scale("mm", sk.unit))
    # each marker's typical distance remembered over robust_memory_s of the trial (its rows;
    # none without a frame rate, or without a robust loss)
    memory = 0
    if rate is not None and options.robust != "none" and options.robust_memory_s > 0:
        memory = max(1, round(options.robust_memory_s * rate))
    robust = (options.robust, options.robust_rounds,
              options.robust_scale_mm * unit_scale("mm", sk.unit), float(options.robust_adapt),
              cast(memory), options.robust_cap_mm * unit_scale("mm", sk.unit))  # fmt: skip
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
                  np.sqrt(w), repeat, plan, robust, starts, independent)  # fmt: skip


def _hinges(sk, options: SolverOptions, free: np.ndarray, cast, k_per_degree: float):
    """``_Problem``'s (hinges, hinge_axes, hinge_k) for ``options.hinge``: each joint's node,
    parent, the free places and indices of its rotation channels, its unit axis; rows weighted
    as a limit is, ``k_per_degree`` per degree of tilt off the axis. A hinge whose channels are
    all outside the fit (locked, or no marker moves them) holds nothing."""
    if not options.hinge:
        return (), None, None
    place = {int(c): k for k, c in enumerate(free)}
    joints, axes = [], []
    for name, axis in options.hinge:
        problem = hinge_problem(sk, name)
        if problem:
            raise IkfitError(f"hinge: {problem}")
        node = sk.index(name)
        rot = [int(sk.channel_start[node]) + k for k, c in enumerate(sk.channels[node])
               if is_rotation(c)]  # fmt: skip
        held = [c for c in rot if c in place]
        if held:
            joints.append((node, int(sk.parents[node]), tuple(place[c] for c in held),
                           tuple(held)))  # fmt: skip
            axes.append(np.asarray(axis, dtype=float) / np.linalg.norm(axis))
    if not joints:
        return (), None, None
    return tuple(joints), cast(np.array(axes)), cast(np.asarray(k_per_degree / DEG))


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
        self.s = s
        # held in the scan's precision (float32 by default): its answers hold no more digits,
        # and a long trial's channels and residuals are its largest outputs
        real = np.dtype(s.dtype)
        self.channels = np.empty((n_frames, n_channels), dtype=real)
        self.residual_mm = np.empty((n_frames, n_markers), dtype=real)
        self.converged = np.zeros(n_frames, dtype=bool)
        self.steps = np.zeros(n_frames, dtype=np.int32)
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
        self.converged[at] = np.asarray(ok)[:n][keep] & ~self.sparse[at]
        np.add.at(self.steps, frames, np.asarray(steps)[:n].astype(np.int32))
        lim = np.zeros((at.size, self.channels.shape[1]), dtype=bool)
        lim[:, self.s.free] = np.asarray(at_limit)[:n][keep]
        self.at_limit[at] = lim
        self.residual_mm[at] = residual_mm(p_np, self.s.positions[at], self.to_mm)

    def finish(self) -> None:
        """Values no marker measured come from the frames that measure them: in a frame held for
        want of markers (``sparse``) every free channel, and in a fitted frame the channels that
        move no marker seen there (a foot whose markers are all in a gap: ``unseen_frames``),
        interpolated linearly between the nearest frames that measure them, and before the
        first or after the last of those, that frame's value. The scan had held them from
        whatever came before (a T-pose at the origin before the first fitted frame; read
        backwards, the same trial gave a foot 18 deg from the forward reading). No marker seen
        there moves with those channels, so the residuals stay as they are."""
        fitted = ~self.sparse
        if not fitted.any():
            return
        s = self.s
        unseen = unseen_frames(s.problem.mask.a, frame_blocks(s.valid), s.free)
        for cols, seen in [(s.free, fitted)] + unseen:
            seen = seen & fitted
            if seen.all() or not seen.any():
                continue
            interpolate_rows(self.channels, seen, cols)
            self.at_limit[np.ix_(~seen, cols)] = False

    def result(self, model, options, seconds, compile_seconds, steady_fps=None) -> FitResult:
        return FitResult(
            model=model,
            channels=self.channels,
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
    test); frames with fewer than ``MIN_MARKERS`` markers (``FitResult.sparse``) are not
    fitted (their pose interpolated between the fitted frames around them: ``_Outputs.finish``)
    and never count as converged. Frames that did not converge are solved again from a
    fresh start (``_retry``).

    Memory: the inputs are read chunk by chunk (no full copy), the outputs allocated once and
    filled as each chunk finishes; the model's markers are not kept (``FitResult.model_markers``
    computes them from the channels when asked), only their residuals."""
    t0 = time.perf_counter()
    s = _setup(model, positions, weights, q_init, options, limits, slack_mm,
               independent=independent, starts=starts, priors=priors, rate=rate)  # fmt: skip
    (out,), compile_s, steady = drive([s], options, progress=progress, chunk=chunk)
    return out.result(model, options, time.perf_counter() - t0, compile_s, steady)


def _device_rows(rows, cast):
    return tuple(jax.device_put(r) if r.dtype == bool else cast(r) for r in rows)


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
    seconds: what the first chunk's call spent tracing, lowering, compiling or loading its
    program, not running it (``_exported.compile_seconds``); 0 when this process had it
    already, frames/s of the chunks after the first or None)."""
    release_compiled_if_crowded()  # a script fitting many models in one process (``run``'s note)
    s0 = setups[0]
    cast = to_device(s0.dtype)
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
        t_c, wall = time.perf_counter(), time.time()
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
        if done == 0:  # the first call compiles (or loads) its program, then runs it
            compile_s = _exported.compile_seconds(wall, time.time())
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
                cast, cast(np.asarray(q)[n - 1, s.free]), y_next[3:5])  # host-side: no slice compiled
            out.put(done, frames, q, p, ok, st, lim)
        del answers
        done += chunk
        if progress:
            progress(sum(int(s.plan.last[:done].sum()) for s in setups),
                     sum(s.positions.shape[0] for s in setups))  # fmt: skip
    for s, out, base, last in zip(setups, outs, bases, carry, strict=True):
        _retry(s, out, options, base, chunk, cast, last[3:5])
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
        answer = _fit_chunk(s.solver, s.fn, options.max_steps, s.problem, base, start,
                            _device_rows(rows, cast), s.robust)  # fmt: skip
        q, p, ok, st, _ = (np.asarray(a) for a in answer[1:])  # host-side: no slice compiled
        k = n - 1
        p_k = p[k].astype(float)
        dist = residual_mm(p_k, s.positions[f], out.to_mm)
        new_rms = np.sqrt(np.nanmean(dist**2))
        old_rms = np.sqrt(np.nanmean(out.residual_mm[f] ** 2))
        out.steps[f] += int(st[:n].sum())
        if bool(ok[k]) and new_rms <= old_rms + 1e-9:
            # the same rotations, written as the sequence around it has them
            out.channels[f] = _nearest_forms(s, q[k].astype(float), _reference(s, out, f))
            out.residual_mm[f] = dist
            out.converged[f] = True
            out.at_limit[f] = _at_limit(s, out.channels[f])
        out.retried.append(int(f))


def _reference(s: _Setup, out: _Outputs, f: int) -> np.ndarray:
    """The pose a retried frame ``f``'s answer is written near: the frame before it in a
    sequence; for frames that are no sequence, its own given start, else its first answer."""
    if s.starts is not None:
        ref = out.channels[f].copy()
        ref[s.free] = s.starts[f]
        return ref
    return out.channels[f - 1] if f > 0 and not s.independent else out.channels[f]


def _limits(s: _Setup) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lower, upper, hard) of the free channels, numpy."""
    p = s.problem
    hard = np.ones(s.free.size, bool) if p.hard is None else np.asarray(p.hard, bool)
    return np.asarray(p.lower, float), np.asarray(p.upper, float), hard


def _at_limit(s: _Setup, q: np.ndarray) -> np.ndarray:
    """(channels,) on a hard limit, as the scan flags its answers (``on_limit``)."""
    lower, upper, hard = _limits(s)
    y = q[s.free]
    row = np.zeros(q.size, dtype=bool)
    row[s.free] = hard & on_limit(y, lower, upper)
    return row


def _nearest_forms(s: _Setup, q: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``q`` (channels) with each joint's rotation written nearest ``ref`` (``nearest_form``:
    modulo 360, and a joint of three free rotation channels also in its second Euler triple),
    within the hard limits. A retry starts from the rest pose, far from the frames around it,
    and can land on the other triple of a joint's rotation (a knee at (190, 146, 221) between
    frames at (13, 42, 43)): the same pose, markers and RMS, but its curves jump 180 degrees."""
    lower, upper, hard = _limits(s)
    at = {int(c): k for k, c in enumerate(s.free)}
    sk = s.problem.model.skeleton
    out = q.copy()
    for j, chans in enumerate(sk.channels):
        rot = [(int(sk.channel_start[j]) + k, c[0]) for k, c in enumerate(chans) if is_rotation(c)]
        rot = [(c, axis) for c, axis in rot if c in at]
        groups = [rot] if len(rot) == 3 else [[r] for r in rot]  # else: each modulo 360 alone
        for g in groups:
            cols = [c for c, _ in g]
            k = [at[c] for c in cols]
            lo = np.where(hard[k], lower[k], -np.inf)
            hi = np.where(hard[k], upper[k], np.inf)
            out[cols] = nearest_form(q[cols], "".join(a for _, a in g), ref[cols], lo, hi)
    return out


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
    cast = to_device(s.dtype)
    meas = np.where(s.valid[..., None], s.positions, 0.0)
    ws = s.w_sqrt[None, :] * s.valid
    ys = np.asarray(channels, dtype=float)[:, s.free]
    motion = np.asarray(_optimality(s.solver, s.fn, s.problem, cast(s.base), cast(ys), cast(meas),
                                    cast(ws)), dtype=float)  # fmt: skip
    motion *= unit_scale(model.skeleton.unit, "mm")
    return np.where(s.valid.sum(axis=1) >= MIN_MARKERS, motion, np.nan)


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
    (``drive``) -- all in one vmapped scan. ``weights``, ``limits``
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
