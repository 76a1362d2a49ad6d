"""Which channels a fit varies and how far: free, fixed and locked channels, the body root (where
the rigid motion lives), joint limits as per-channel bounds, and each channel's scale."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from .._fk import marker_world, world_transforms
from .._kinematics import MarkerModel
from .._rotations import DEG
from .._skeleton import is_rotation
from .options import SolverOptions, channel_ref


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
    """(body root, channels fixed at rest because the body root takes their motion over,
    non-root position channels fitted because they are the body root's).

    Above a body root with three rotation channels, the chain's rotations are fixed at rest;
    when the body root has three position channels they carry the translation and the chain's
    positions are fixed at rest too (its OFFSET or position channels at their rest values);
    else the root's position channels keep it."""
    sk = model.skeleton
    e = body_root(model)
    taken: set[int] = set()
    freed: set[int] = set()
    chain = sk.ancestors(e)[1:]
    if not chain:
        return e, taken, freed
    start = sk.channel_start
    own = list(sk.channels[e])
    has_rot = sum(is_rotation(c) for c in own) == 3
    has_pos = sum(not is_rotation(c) for c in own) == 3
    for node in chain:
        for k, c in enumerate(sk.channels[node]):
            if (is_rotation(c) and has_rot) or (not is_rotation(c) and has_pos):
                taken.add(int(start[node]) + k)
    if has_pos:
        freed.update(int(start[e]) + k for k, c in enumerate(own) if not is_rotation(c))
    return e, taken, freed


def _at_rest(model: MarkerModel, options: SolverOptions) -> np.ndarray:
    """(channels,) bool: fixed at rest by the fit, whatever the markers see: locked channels
    ("Joint" or "Joint:Channel"), position channels of non-root joints (kept at their OFFSET
    unless ``free_positions`` names the joint, or the joint is the body root), and what the body
    root takes over from a chain above it (see ``body_root``)."""
    sk = model.skeleton
    locks = {channel_ref(x) for x in options.lock}
    for joint, _ in locks:
        sk.index(joint)  # unknown joints are an error, named
    _, taken, freed = _rigid_roles(model)
    rest = np.zeros(sk.n_channels, dtype=bool)
    for idx, (joint, chan) in enumerate(sk.channel_labels()):
        node = sk.index(joint)
        fixed_position = (
            not is_rotation(chan)
            and sk.parents[node] >= 0
            and joint not in options.free_positions
            and idx not in freed
        )
        rest[idx] = (joint, None) in locks or (joint, chan) in locks or fixed_position
        rest[idx] |= idx in taken
    return rest


def free_channels(model: MarkerModel, options: SolverOptions = SolverOptions()) -> np.ndarray:
    """Indices of the channels the fit varies: those that move some marker, less those fixed at
    rest (``_at_rest``: locked ones, non-root positions, a dummy root's)."""
    moves = model.channel_mask().any(axis=0)
    return np.flatnonzero(moves & ~_at_rest(model, options)).astype(np.int64)


def fixed_channels(model: MarkerModel, options: SolverOptions = SolverOptions()) -> np.ndarray:
    """Indices of the channels the fit does not vary, "fixed" (all but ``free_channels``: the
    locked ones and those no marker moves)."""
    return np.setdiff1d(np.arange(model.skeleton.n_channels), free_channels(model, options))


def locked_channels(model: MarkerModel, options: SolverOptions) -> np.ndarray:
    """Indices fixed at rest (``_at_rest``: "locked"), whether or not a marker sees them."""
    return np.flatnonzero(_at_rest(model, options)).astype(np.int64)


def unseen_frames(moves: np.ndarray, valid: Iterable[np.ndarray],
                  free: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:  # fmt: skip
    """``(channels, seen)`` for each set of ``free`` channels that move the same markers (a
    joint's, and a chain's above one segment) when some frames see none of those markers:
    ``seen`` (frames,) bool, from ``valid`` (blocks of consecutive frames, each (frames,
    markers) bool: the marker seen; no trial-sized copy) and ``moves``
    (``MarkerModel.channel_mask``). There those channels' values are no measurement (the fit
    holds what came before). Channels in index order: a set's first is its topmost joint's."""
    mask = np.asarray(moves)[:, free]  # (markers, free): the markers each channel moves
    groups, inverse = np.unique(mask.T, axis=0, return_inverse=True)
    inverse = np.ravel(inverse)
    g = groups.T.astype(np.float32)
    seen = np.concatenate([v.astype(np.float32) @ g > 0 for v in valid])  # (frames, groups)
    return [(free[inverse == k], seen[:, k]) for k in range(len(groups))
            if groups[k].any() and not seen[:, k].all()]  # fmt: skip


def interpolate_rows(values: np.ndarray, known: np.ndarray, cols) -> None:
    """In place: the rows of ``values`` (frames, channels) not ``known`` ((frames,) bool, some
    True), in each column of ``cols``, interpolated linearly in frame between the nearest known
    rows; before the first or after the last known row, that row's value."""
    at, gap = np.flatnonzero(known), np.flatnonzero(~known)
    for c in cols:
        values[gap, c] = np.interp(gap, at, values[at, c])


AT_LIMIT = 1e-3  # a channel within this of a limit (degrees or units) counts as on it


def on_limit(y, lower, upper):
    """Where ``y`` is on its limits (or beyond), numpy or JAX arrays alike."""
    return (y >= upper - AT_LIMIT) | (y <= lower + AT_LIMIT)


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


def marker_moves(model: MarkerModel, q: np.ndarray, free: np.ndarray) -> np.ndarray:
    """(frames, markers, free, 3) d(marker)/d(channel) at each pose of ``q`` (frames, channels):
    skeleton units per degree or per unit, numpy, float64.

    The Jacobian's closed form (``_kinematics.marker_jacobian``'s): a rotation channel moves a
    marker below it by ``axis x (marker - origin)`` per radian (times DEG: per degree, the
    channel's unit), a position channel by its axis,
    from ``_fk.world_transforms``' channel axes and origins. numpy, so that nothing is compiled
    or loaded for it (a program of its own cost a warm run ~0.1 s to make ready)."""
    sk = model.skeleton
    q = np.asarray(q, dtype=float)
    free = np.asarray(free, dtype=int)
    if free.size == 0 or not model.joints:
        return np.zeros((len(q), len(model.joints), free.size, 3))
    r, p, axes, origins = world_transforms(sk, q)
    markers = marker_world(r, p, model.joints, np.asarray(model.offsets, dtype=float))
    a, o = axes[:, None, free], origins[:, None, free]  # (F, 1, K, 3)
    rot = np.array([is_rotation(c) for _, c in sk.channel_labels()])[free]
    move = np.where(rot[:, None], np.cross(a, markers[:, :, None] - o) * DEG, a)
    return move * model.channel_mask()[:, free, None]


def channel_leverage(model: MarkerModel, q: np.ndarray, free: np.ndarray) -> np.ndarray:
    """(markers, free) how much each marker sees each free channel at pose ``q``: the squared
    norm of d(marker)/d(channel) (``marker_moves``)."""
    return np.sum(marker_moves(model, np.asarray(q, dtype=float)[None], free)[0] ** 2, axis=2)


def channel_scale(model: MarkerModel, free: np.ndarray) -> np.ndarray:
    """Typical marker motion per unit of each free channel (a tenth of the figure's height per
    radian for rotations, 1 for positions): the damping and prior act evenly on all channels."""
    lever = max(model.skeleton.height(), 1e-9) / 10.0
    rot = np.array([is_rotation(c) for _, c in model.skeleton.channel_labels()])[free]
    return np.where(rot, lever * np.pi / 180.0, 1.0)
