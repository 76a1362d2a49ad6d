"""Forward kinematics of a Skeleton in JAX, and the exact geometric Jacobian of marker positions.

Pure functions of (skeleton, one frame's channel vector); jit-, vmap- and grad-safe. The loop over
nodes runs at trace time in topological order and builds results with ``jnp.stack`` (no scatter:
scatter-heavy graphs compile slowly inside ``lax.scan``). Conventions: ``ikfit._skeleton``.

Jacobian (the reason the fit is fast): for a marker at world position ``p`` below joint j, the
derivative with respect to a rotation channel of j whose axis in the world is ``a`` is
``a x (p - o_j) * pi/180`` per degree (``o_j`` = joint j's world position); a position channel
moves p along its world axis; markers not below j do not move.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._exported import filter_jit
from ._markers import Marker
from ._rotations import DEG
from ._skeleton import STATIC_FIELDS, Skeleton, channel_axis, is_rotation


def _flatten_skeleton(s: Skeleton):
    return (s.offsets,), tuple(getattr(s, f) for f in STATIC_FIELDS)


def _unflatten_skeleton(static, leaves) -> Skeleton:
    # Built without __init__: JAX and equinox unflatten with placeholders (None, tracers, an
    # object()) as offsets, which the constructor's checks would refuse.
    s = object.__new__(Skeleton)
    for f, v in zip(STATIC_FIELDS, static, strict=True):
        object.__setattr__(s, f, v)
    object.__setattr__(s, "offsets", leaves[0])
    return s


jax.tree_util.register_pytree_node(Skeleton, _flatten_skeleton, _unflatten_skeleton)


class Pose(eqx.Module):
    """World transforms of every node for one frame, and the world axis of every channel."""

    rotations: Float[Array, "nodes 3 3"]  # R_world_node
    positions: Float[Array, "nodes 3"]  # p_world of each node's origin, skeleton units
    channel_axes: Float[Array, "channels 3"]  # world axis each channel turns about / moves along
    channel_origins: Float[Array, "channels 3"]  # world position of the channel's joint


class _Layout:
    """Static index arrays that let forward kinematics work on all joints of a tree level at once
    (a few dozen ops whatever the joint count: compile time grows with the op count)."""

    def __init__(self, skeleton: Skeleton):
        n, c = skeleton.n_nodes, skeleton.n_channels
        starts = skeleton.channel_start
        self.rot_index = np.full((n, 3), c, dtype=np.int32)  # index into [q, 0]
        self.rot_axis = np.zeros((n, 3), dtype=np.int32)
        self.pos_index = np.full((n, 3), c, dtype=np.int32)
        self.has_pos = np.zeros((n, 3), dtype=bool)
        self.chan_node = np.zeros(c, dtype=np.int32)
        self.chan_slot = np.zeros(c, dtype=np.int32)  # rotation slot 0-2, or 3 for a position
        self.chan_axis = np.zeros(c, dtype=np.int32)
        for i, chans in enumerate(skeleton.channels):
            slot = 0
            for k, name in enumerate(chans):
                a = channel_axis(name)
                j = int(starts[i]) + k
                self.chan_node[j], self.chan_axis[j] = i, a
                if is_rotation(name):
                    self.rot_index[i, slot], self.rot_axis[i, slot] = j, a
                    self.chan_slot[j] = slot
                    slot += 1
                else:
                    self.pos_index[i, a], self.has_pos[i, a] = j, True
                    self.chan_slot[j] = 3
        depth = np.zeros(n, dtype=int)
        for i, p in enumerate(skeleton.parents):
            depth[i] = 0 if p < 0 else depth[p] + 1
        self.levels = [np.flatnonzero(depth == d) for d in range(depth.max() + 1)] if n else []
        order = np.concatenate(self.levels) if n else np.zeros(0, int)
        self.level_position = np.argsort(order)  # node -> row in the level-ordered arrays
        parents = np.asarray(skeleton.parents)
        # Parent rows in the level-ordered arrays (root levels get -1: identity parent).
        self.level_parents = [
            np.where(parents[lv] >= 0, self.level_position[np.maximum(parents[lv], 0)], -1)
            for lv in self.levels
        ]


def _axis_matrices(axis: np.ndarray, angle):
    """(n, 3, 3) rotations about per-row static axes (0, 1, 2) by ``angle`` (n,) radians."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    mats = (
        ((o, z, z), (z, c, -s), (z, s, c)),
        ((c, z, s), (z, o, z), (-s, z, c)),
        ((c, -s, z), (s, c, z), (z, z, o)),
    )
    out = 0.0
    for a in range(3):
        sel = axis == a
        if sel.any():
            m = jnp.stack([jnp.stack(r, axis=-1) for r in mats[a]], axis=-2)
            out = out + jnp.where(sel[:, None, None], m, 0.0)
    return out


def _mm(a, b):
    """Batched 3x3 @ 3x3 as a broadcast sum (fuses; XLA on CPU runs small dots slowly)."""
    return jnp.sum(a[..., :, :, None] * b[..., None, :, :], axis=-2)


def _mv(a, v):
    return jnp.sum(a * v[..., None, :], axis=-1)


def forward_kinematics(skeleton: Skeleton, q: Float[Array, " channels"]) -> Pose:
    """World transforms of every joint and End Site for the frame vector ``q`` (BVH units)."""
    lay = _layout(skeleton)
    dtype = q.dtype
    offsets = jnp.asarray(skeleton.offsets, dtype=dtype)
    qz = jnp.concatenate([q, jnp.zeros(1, dtype)])
    theta = qz[lay.rot_index] * DEG  # (n, 3), unused slots read 0
    r_slot = [_axis_matrices(lay.rot_axis[:, k], theta[:, k]) for k in range(3)]
    t_local = jnp.where(lay.has_pos, qz[lay.pos_index], offsets)  # position channels replace
    r01 = _mm(r_slot[0], r_slot[1])
    r_local = _mm(r01, r_slot[2])
    eye = jnp.eye(3, dtype=dtype)
    # Level by level (roots first): every node of a level from its parent's world transform,
    # gathered from the rows of the levels above (level-ordered arrays, one gather per level).
    rw_all = jnp.zeros((0, 3, 3), dtype)
    pw_all = jnp.zeros((0, 3), dtype)
    parent_r = []
    for lv, lp in zip(lay.levels, lay.level_parents, strict=True):
        root = (lp < 0)[:, None]
        if rw_all.shape[0]:
            pr = jnp.where(root[..., None], eye, rw_all[np.maximum(lp, 0)])
            pp = jnp.where(root, 0.0, pw_all[np.maximum(lp, 0)])
        else:
            pr = jnp.broadcast_to(eye, (lv.size, 3, 3))
            pp = jnp.zeros((lv.size, 3), dtype)
        parent_r.append(pr)
        rw_all = jnp.concatenate([rw_all, _mm(pr, r_local[lv])])
        pw_all = jnp.concatenate([pw_all, pp + _mv(pr, t_local[lv])])
    back = lay.level_position
    rotations = rw_all[back]
    positions = pw_all[back]
    r_parent = jnp.concatenate(parent_r)[back]  # (n, 3, 3) world rotation of each parent
    if skeleton.n_channels == 0:
        empty = jnp.zeros((0, 3), dtype)
        return Pose(rotations, positions, empty, empty)
    # World axis of rotation slot k: column `axis` of parent @ R_slot0 @ ... @ R_slot(k-1).
    partial = jnp.stack([r_parent, _mm(r_parent, r_slot[0]), _mm(r_parent, r01)])  # (3, n, 3, 3)
    node, slot, axis = lay.chan_node, lay.chan_slot, lay.chan_axis
    rot_frames = partial[np.minimum(slot, 2), node]  # (C, 3, 3)
    pos_frames = r_parent[node]
    frames = jnp.where((slot == 3)[:, None, None], pos_frames, rot_frames)
    onehot = jnp.asarray(np.eye(3)[axis], dtype)  # (C, 3)
    axes = jnp.sum(frames * onehot[:, None, :], axis=-1)
    return Pose(rotations, positions, axes, positions[node])


_LAYOUTS: dict[int, tuple[Skeleton, _Layout]] = {}


def _layout(skeleton: Skeleton) -> _Layout:
    key = hash((skeleton.names, skeleton.parents, skeleton.channels))
    hit = _LAYOUTS.get(key)
    if hit is None or hit[0].names != skeleton.names or hit[0].channels != skeleton.channels:
        hit = (skeleton, _Layout(skeleton))
        _LAYOUTS[key] = hit
    return hit[1]


class MarkerModel(eqx.Module):
    """Markers attached to a skeleton, as index arrays: marker m sits on node ``joints[m]`` at
    ``offsets[m]`` in that node's frame (skeleton units)."""

    skeleton: Skeleton
    joints: tuple[int, ...] = eqx.field(static=True)  # node index of each marker
    offsets: np.ndarray  # (markers, 3) skeleton units, node frame
    names: tuple[str, ...] = eqx.field(static=True)

    @staticmethod
    def build(skeleton: Skeleton, markers: list[Marker]) -> MarkerModel:
        return MarkerModel(
            skeleton=skeleton,
            joints=tuple(skeleton.index(m.joint) for m in markers),
            offsets=np.array([m.offset for m in markers], dtype=float).reshape(-1, 3),
            names=tuple(m.name for m in markers),
        )

    def markers(self) -> list[Marker]:
        """The markers back as ``Marker`` rows (weights are not kept here: 1.0)."""
        names = self.skeleton.names
        return [Marker(n, names[j], tuple(float(v) for v in o))
                for n, j, o in zip(self.names, self.joints, np.asarray(self.offsets), strict=True)]  # fmt: skip

    def channel_mask(self) -> np.ndarray:
        """(markers, channels) True where the channel can move the marker (static, numpy).

        A position channel of joint j moves every marker on or below j; a rotation channel of j
        moves markers strictly below j, and markers on j itself only when they sit off its
        origin (a joint's own rotation leaves its origin where it is).
        """
        sk = self.skeleton
        desc = sk.descendant_matrix()
        owner = np.repeat(np.arange(sk.n_nodes), [len(c) for c in sk.channels])
        rot = np.array([is_rotation(c) for chans in sk.channels for c in chans], dtype=bool)
        joints = np.asarray(self.joints)
        mask = desc[owner][:, joints].T  # (M, C)
        on_own = owner[None, :] == joints[:, None]
        if isinstance(self.offsets, jax.core.Tracer):  # traced (e.g. scaled): no refinement
            return mask
        # "on the joint": within a thousandth of the figure's height (~2 mm), a lever no fit
        # can read a rotation from (and a calibrated landmark a millimetre off its joint keeps
        # the same channels, and the same compiled fit)
        tol = 1e-3 * max(sk.height(), 1e-12)
        zero_offset = np.linalg.norm(np.asarray(self.offsets, dtype=float), axis=1) <= tol
        return mask & ~(on_own & rot[None, :] & zero_offset[:, None])


def marker_positions(model: MarkerModel, pose: Pose) -> Float[Array, "markers 3"]:
    """World positions of the model's markers for a Pose."""
    off = jnp.asarray(model.offsets, pose.positions.dtype)
    joints = np.asarray(model.joints, dtype=np.int32)
    if joints.size == 0:
        return jnp.zeros((0, 3), pose.positions.dtype)
    return pose.positions[joints] + _mv(pose.rotations[joints], off)


def marker_jacobian(
    model: MarkerModel,
    pose: Pose,
    p_markers: Float[Array, "markers 3"],
    mask: np.ndarray | None = None,
    channels: np.ndarray | None = None,
) -> Float[Array, "markers 3 channels"]:
    """d(marker world position)/d(channel value): per degree for rotations, per unit for positions.

    ``mask`` is ``model.channel_mask()``; pass it precomputed when the model's offsets are traced.
    ``channels`` (static indices) restricts the columns to those channels, in that order.
    """
    mask = np.asarray(model.channel_mask() if mask is None else mask)  # (M, C)
    rot = np.array([is_rotation(c) for chans in model.skeleton.channels for c in chans])
    idx = np.arange(rot.size) if channels is None else np.asarray(channels, dtype=int)
    if idx.size == 0:
        return jnp.zeros((p_markers.shape[0], 3, 0), p_markers.dtype)
    axes = pose.channel_axes[idx]
    origins = pose.channel_origins[idx]
    lever = p_markers[:, None, :] - origins[None, :, :]  # (M, K, 3)
    a = jnp.broadcast_to(axes[None], lever.shape)
    cross = jnp.stack(
        [
            a[..., 1] * lever[..., 2] - a[..., 2] * lever[..., 1],
            a[..., 2] * lever[..., 0] - a[..., 0] * lever[..., 2],
            a[..., 0] * lever[..., 1] - a[..., 1] * lever[..., 0],
        ],
        axis=-1,
    )
    d = jnp.where(rot[idx][None, :, None], cross * DEG, a)
    d = d * jnp.asarray(mask[:, idx], p_markers.dtype)[..., None]
    return jnp.transpose(d, (0, 2, 1))


def model_markers(model: MarkerModel, q: Float[Array, " channels"]) -> Float[Array, "markers 3"]:
    """Marker positions for a frame vector (FK then markers): the function the fit differentiates."""
    return marker_positions(model, forward_kinematics(model.skeleton, q))


@filter_jit
def _motion(skeleton: Skeleton, q):
    pose = jax.vmap(lambda qq: forward_kinematics(skeleton, qq))(q)
    return pose.rotations, pose.positions


# Frames per call of a whole-motion function: its device memory and temporaries stay bounded
# however long the trial, and trials of any length past it share one compiled program (shorter
# ones: the next power of two, at least 16).
MOTION_CHUNK = 4096


def _by_chunks(fn, channels: np.ndarray, dtype, outs: tuple[tuple[int, ...], ...]):
    """``fn(q)`` (a compiled function of (chunk, channels) frames returning arrays with a leading
    frames axis, shapes ``outs`` after it) over ``channels`` in chunks of fixed length (the last
    padded with zero frames, their results dropped), filled into float64 numpy arrays allocated once."""
    n = len(channels)
    size = min(MOTION_CHUNK, 1 << max(int(np.ceil(np.log2(max(n, 1)))), 4))
    result = tuple(np.empty((n, *shape)) for shape in outs)
    for start in range(0, n, size):
        part = channels[start : start + size]
        if len(part) < size:
            part = np.concatenate([part, np.zeros((size - len(part), channels.shape[1]))])
        got = fn(jnp.asarray(part, dtype))
        k = min(size, n - start)
        for out, arr in zip(result, got, strict=True):
            out[start : start + k] = np.asarray(arr)[:k]
    return result


def motion_poses(skeleton: Skeleton, channels, rotations: bool = True
                 ) -> tuple[np.ndarray | None, np.ndarray]:  # fmt: skip
    """Forward kinematics of a whole motion, numpy in and out: ``(R_world_node (frames, nodes,
    3, 3), p_world (frames, nodes, 3))`` for ``channels`` (frames, channels); ``rotations=False``:
    ``(None, p_world)``, without the rotations' 72 bytes a node a frame. One compiled function
    for every caller: it is cached by the skeleton's layout and the chunk length
    (``MOTION_CHUNK``), and the offsets are an argument (a scaled skeleton compiles nothing
    new)."""
    q = np.asarray(channels, dtype=float)
    dtype = jnp.asarray(q[:0]).dtype  # JAX's default float
    sk = eqx.tree_at(lambda s: s.offsets, skeleton, jnp.asarray(skeleton.offsets, dtype))
    n = skeleton.n_nodes
    if not rotations:
        (pos,) = _by_chunks(lambda c: _motion(sk, c)[1:], q, dtype, ((n, 3),))
        return None, pos
    return _by_chunks(lambda c: _motion(sk, c), q, dtype, ((n, 3, 3), (n, 3)))


@filter_jit
def _motion_markers(model: MarkerModel, q):
    return jax.vmap(lambda qq: model_markers(model, qq))(q)


def model_markers_batch(model: MarkerModel, channels, dtype=None) -> np.ndarray:
    """Model marker positions for every frame of ``channels`` (numpy in, numpy out), computed in
    ``dtype`` where given (a fit's own, so that a figure fed back into a fit does not depend on
    the caller's ``jax_enable_x64``), else JAX's default. Compiled once per model layout and
    motion shape, like :func:`motion_poses` (offsets are arguments)."""
    if dtype is not None:
        model = jax.tree_util.tree_map(
            lambda a: np.asarray(a, dtype) if isinstance(a, np.ndarray) and a.dtype.kind == "f"
            else a, model)  # fmt: skip
    q = np.asarray(channels, dtype=float)
    dtype = jnp.asarray(q[:0], dtype).dtype
    (out,) = _by_chunks(lambda c: (_motion_markers(model, c),), q, dtype,
                        ((len(model.joints), 3),))  # fmt: skip
    return out
