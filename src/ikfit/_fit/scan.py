"""The scan over a trial's rows: one compiled ``lax.scan`` of per-frame solves, each
warm-started from the row before (velocity extrapolation, IRLS rounds, wraps, limits), and the
rigid realignment a fresh frame starts from."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .._exported import filter_jit
from .._kinematics import MarkerModel, forward_kinematics, marker_positions
from .._rotations import kabsch, matrix_to_euler
from .channels import free_channels, on_limit
from .normal_lm import NormalLevenbergMarquardt
from .options import SolverOptions
from .problem import (
    Linearisation,
    _align_layout,
    _Problem,
    _residual_and_normal,
    _solve_frame,
    _Static,
    marker_gradient,
    tree_form,
)
from .robust import _robust_weights, _typical_update

# Degrees (or skeleton units) a channel moves in a frame beyond which the warm start takes the
# motion for a jump in the data: neither extrapolated nor predicted.
JUMP = 15.0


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
    rot, ca, cb = kabsch(jnp, p, measured, present)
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
    compiles it; ``ikfit._fit.driver`` vmaps it over trials).

    ``rows = (measured, w_sqrt, fresh, again, given, start, real)`` per row: the frame's
    markers and weights (zero for gaps and padding); ``real``: False on the padding that fills a
    chunk (the last chunk of a trial, a retry's single frame, calibration's frames), which is
    skipped (``lax.cond``: on the CPU only the taken branch runs, so a mostly padded chunk costs
    its real rows; vmapped over trials both run) and leaves the carry as it was; ``fresh``: the
    frame starts afresh (the first frame,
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

    The carry ``y_start = (pose, velocity, seen, typical, n_typical, warm)``: the previous row's
    free channels and their change, whether it saw every marker, each marker's running typical
    distance and how many rows it counts (``_typical_update``; zeros at the start), and ``warm``
    (``no_warm``; only where ``predicts``): its solve's last Cholesky factor and linearisation,
    the squared weights and held channels' prior they were formed with and whether it
    converged, from which a frame in sequence starts (``_predicted``).
    """
    _, rounds, _, _, memory, _ = robust
    irls = _irls(problem, robust)
    predicting = predicts(problem, solver, fn, robust)

    def body(carry, row):
        *data, real = row
        y = carry[0]  # a padding row answers the pose it was given: not converged, no steps
        skipped = (y, jnp.zeros((), bool), jnp.zeros((), jnp.int32), jnp.zeros(y.shape, bool))
        return jax.lax.cond(real, step, lambda c, _: (c, skipped), carry, tuple(data))

    def step(carry, row):
        y_prev, v_prev, seen_prev, typical, n_typical, warm = carry
        meas, w, fresh, again, given, start = row
        y_prev = jnp.where(given, start, y_prev)
        y_prev = jax.lax.cond(fresh, lambda y: _realign(problem, y, base, meas, w),
                              lambda y: y, y_prev)  # fmt: skip
        # Warm start: constant-velocity extrapolation while this frame and the last two saw
        # every marker (fewer steps per frame); otherwise the previous pose itself, so a segment
        # whose markers are gone is held where it was, not carried on.
        seen = jnp.all(w > 0)
        sequel = ~fresh & ~again & ~given  # the row follows the one before
        # ... and only for channels moving less than JUMP degrees (or units) a frame: a jump in
        # the data must not be carried on
        v = jnp.where(jnp.abs(v_prev) < JUMP, v_prev, 0.0)
        y = jnp.where(seen & seen_prev & sequel, y_prev + problem.extrapolate * v, y_prev)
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
                y, ok, st, *_ = solve(y, w_eff)
                return y, ok, steps + st, d, scale

            zero = jnp.zeros_like(typical)
            y, ok, steps, d, scale = jax.lax.fori_loop(
                0, rounds, round_, (y, jnp.array(False), jnp.array(0), zero, zero))
            # the distances the last round weighed, after the first round's solve
            typical, n_typical = _typical_update(typical, n_typical, d, scale,
                                                 (w > 0) & ~fresh, memory)  # fmt: skip
        else:
            if predicting:  # from the Gauss-Newton step on the last frame's normal equations
                held = jnp.zeros_like(y) if hold is None else jnp.asarray(hold, y.dtype)
                y = _predicted(solver, problem, warm, y_prev, y, meas, w, held, sequel)
            y, ok, steps, aux, factor = solve(y, w)
            if predicting:
                warm = (factor, aux[1], w**2, held, ok)
        # Continuity: a rotation is the same pose 360 degrees on, so take the turn nearest the
        # previous frame (no wraps in the output, and no spin carried into the next warm start).
        rot = np.asarray(problem.rotation, dtype=bool) if problem.rotation else False
        y = jnp.where(rot, y - 360.0 * jnp.round((y - y_prev) / 360.0), y)
        hard = True if problem.hard is None else problem.hard
        at_limit = hard & on_limit(y, problem.lower, problem.upper)
        y = jnp.where(hard, jnp.clip(y, problem.lower, problem.upper), y)
        v_new = jnp.where(sequel, y - y_prev, 0.0)
        return ((y, v_new, seen, typical, n_typical, warm),
                (y, ok, steps.astype(jnp.int32), at_limit))  # fmt: skip

    last, (ys, ok, steps, at_limit) = jax.lax.scan(body, y_start, rows)
    q = jax.vmap(problem.full, in_axes=(0, None))(ys, base)
    p = jax.vmap(
        lambda qq: marker_positions(problem.model, forward_kinematics(problem.model.skeleton, qq))
    )(q)
    return last, q, p, ok, steps, at_limit


def predicts(problem: _Problem, solver, fn, robust) -> bool:
    """Whether frames start from a Gauss-Newton step on the previous frame's normal equations
    (``_predicted``; ``SolverOptions.predict``): ikfit's own solver on the tree's form of the
    rows, one solve a frame (no robust loss, no slack: a robust fit's prior already steadies
    what the warm start extrapolates, and its first round's weights come from that start;
    measured no faster with the step, benchmarks/README.md)."""
    return (problem.predict and not _irls(problem, robust)
            and isinstance(solver, NormalLevenbergMarquardt) and fn is _residual_and_normal
            and tree_form(problem))  # fmt: skip


def _irls(problem: _Problem, robust) -> bool:
    """Whether each frame is solved in reweighting rounds (a robust loss or soft-tissue slack)."""
    return robust[0] != "none" or problem.has_slack


def no_warm(problem: _Problem, solver, fn, robust, n_markers: int, cast) -> tuple:
    """The scan carry's ``warm`` before any frame: zeros of the shapes a solve leaves, marked
    unusable (``()`` where frames are not predicted)."""
    if not predicts(problem, solver, fn, robust):
        return ()
    k, zeros = len(problem.free), lambda *shape: cast(np.zeros(shape))
    lin = Linearisation(zeros(n_markers, 3), zeros(k, 3), zeros(k, 3), zeros(k))
    return (zeros(k, k), lin, zeros(n_markers), zeros(k), jnp.zeros((), bool))


def _predicted(solver, problem: _Problem, warm, y_prev, y, measured, w_sqrt, held, sequel):
    """The frame's warm start: one Gauss-Newton step from the previous frame's answer
    ``y_prev`` on that frame's ``J^T J`` and this frame's markers (``J^T r`` by the previous
    solve's ``Linearisation``: no forward kinematics; the factor of that solve's last
    optimality test: no new Cholesky), or ``y`` where that cannot be trusted: the row is no
    sequel (fresh, another pass, a given start), the previous solve did not converge, a marker
    weighs more than twice what it did there (it reappeared: that matrix does not hold it),
    the held channels (``held``, their prior) are not the same as there, or the step moves a
    channel by ``JUMP`` or more.
    Where channels are noise-dominated (a toe, a thumb: plain least squares holds them by
    little), extrapolating their last change doubles their jitter; this step answers the new
    markers instead (the CMU body at 120 Hz: 2.65 -> 1.40 steps a frame, benchmarks/README.md)."""
    factor, lin, w_prev, held_prev, ok_prev = warm
    w = w_sqrt**2
    usable = sequel & ok_prev & jnp.all(w <= 2.0 * w_prev) & jnp.all(held == held_prev)

    def step():
        grad = marker_gradient(problem, lin, measured, w)
        y1 = solver.predict(y_prev, factor, grad)
        # a step beyond JUMP is a jump in the data, where one linear step lands anywhere (a
        # thumb turned over, kept for the frames after): the solve starts as it would without
        small = jnp.all(jnp.abs(y1 - y_prev) < JUMP)
        return jnp.where(small, y1, y)  # (NaN is not small)

    return jax.lax.cond(usable, step, lambda: y)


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
