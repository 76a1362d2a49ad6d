"""Forward kinematics of a Skeleton, written once over an array namespace.

The same level-batched arithmetic serves two callers:

- ``jax.numpy``, one frame at a time, traced inside the fit (``ikfit._kinematics`` wraps it as
  a ``Pose`` and differentiates it);
- ``numpy``, a whole motion at once (``motion_poses``, ``model_markers_batch``): what render,
  the metrics, calibration's linear design and the synthetic trials read. It loads no JAX and
  compiles nothing, so commands that fit nothing (``ikfit render``) start without JAX, and a
  figure computed from a fit's channels is float64 whatever ``jax_enable_x64`` says (or the
  fit's own dtype, where a caller feeds it back into a fit).

Conventions are ``ikfit._skeleton``'s: a node's local rotation is ``R_A @ R_B @ R_C`` for its
rotation channels ``A B C`` in the order listed (intrinsic, degrees); its position channels
replace the matching coordinates of its OFFSET; positions are in the skeleton's unit.

Every function broadcasts over leading dimensions: ``q`` is ``(..., channels)``. The loop over
tree levels runs in Python (at trace time under JAX), a few dozen array operations whatever the
joint count; results are built by concatenation, not scatter (scatter-heavy graphs compile
slowly inside ``lax.scan``).
"""

from __future__ import annotations

import numpy as np

from ._rotations import DEG
from ._skeleton import Skeleton, channel_axis, is_rotation


class Layout:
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
        # Rotation slot k of node i is K0 + Kc cos(theta) + Ks sin(theta), the K static (n, 3,
        # 3) tables of 0 and +-1 for the slot's axis: four fused elementwise ops, no stack or
        # select (an unused slot reads theta = 0: the identity).
        self.rot_tables = [_rotation_tables(self.rot_axis[:, k]) for k in range(3)]
        depth = np.zeros(n, dtype=int)
        for i, p in enumerate(skeleton.parents):
            depth[i] = 0 if p < 0 else depth[p] + 1
        self.levels = [np.flatnonzero(depth == d) for d in range(depth.max() + 1)] if n else []
        order = np.concatenate(self.levels) if n else np.zeros(0, int)
        self.level_position = np.argsort(order)  # node -> row in the level-ordered arrays
        # A node of level d > 0 has its parent on level d - 1: its row in that level's block.
        parents = np.asarray(skeleton.parents)
        self.level_parents = [
            np.searchsorted(self.levels[d - 1], parents[lv]) if d else np.full(lv.size, -1)
            for d, lv in enumerate(self.levels)
        ]


_LAYOUTS: dict[int, tuple[Skeleton, Layout]] = {}


def layout(skeleton: Skeleton) -> Layout:
    """The skeleton's Layout, built once per tree (names, parents, channels)."""
    key = hash((skeleton.names, skeleton.parents, skeleton.channels))
    hit = _LAYOUTS.get(key)
    if hit is None or hit[0].names != skeleton.names or hit[0].channels != skeleton.channels:
        hit = (skeleton, Layout(skeleton))
        _LAYOUTS[key] = hit
    return hit[1]


def _rotation_tables(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(K0, Kc, Ks), each (n, 3, 3): ``R_axis(t) = K0 + Kc cos t + Ks sin t`` for row i's axis
    ``axis[i]`` (0, 1, 2 = X, Y, Z; right-hand rule, the paper's equations 6-8)."""
    k0, kc, ks = (np.zeros((axis.size, 3, 3)) for _ in range(3))
    for i, a in enumerate(axis):
        u, v = (a + 1) % 3, (a + 2) % 3  # the plane the axis turns: u towards v
        k0[i, a, a] = 1.0
        kc[i, u, u] = kc[i, v, v] = 1.0
        ks[i, v, u], ks[i, u, v] = 1.0, -1.0
    return k0, kc, ks


def _axis_matrices(xp, tables, angle):
    """(..., n, 3, 3) rotations for ``angle`` (..., n) radians about the axes of ``tables``."""
    k0, kc, ks = (xp.asarray(t, angle.dtype) for t in tables)
    return k0 + kc * xp.cos(angle)[..., None, None] + ks * xp.sin(angle)[..., None, None]


def _mm(xp, a, b):
    """Batched 3x3 @ 3x3. Under JAX a broadcast sum (it fuses; XLA on CPU runs small dots
    slowly); numpy's matmul is the faster there."""
    if xp is np:
        return a @ b
    return xp.sum(a[..., :, :, None] * b[..., None, :, :], axis=-2)


def _mv(xp, a, v):
    """Batched 3x3 @ 3-vector."""
    if xp is np:
        return (a @ v[..., None])[..., 0]
    return xp.sum(a * v[..., None, :], axis=-1)


def world_transforms(skeleton: Skeleton, q, xp=np, axes: bool = True):
    """World transforms of every node and the world axes of every channel for ``q`` (...,
    channels), in ``xp`` (numpy or jax.numpy), in ``q``'s dtype: ``(R_world_node (..., nodes, 3,
    3), p_world (..., nodes, 3), channel axes (..., channels, 3), channel origins (..., channels,
    3))``. A channel's axis is the world direction it turns about or moves along; its origin is
    its joint's world position. ``axes=False``: the last two are None (a whole motion's FK
    needs only the transforms)."""
    lay = layout(skeleton)
    dtype = q.dtype
    batch = tuple(q.shape[:-1])
    offsets = xp.asarray(skeleton.offsets, dtype=dtype)
    qz = xp.concatenate([q, xp.zeros((*batch, 1), dtype)], axis=-1)
    theta = qz[..., lay.rot_index] * DEG  # (..., n, 3), unused slots read 0
    r_slot = [_axis_matrices(xp, lay.rot_tables[k], theta[..., k]) for k in range(3)]
    t_local = xp.where(lay.has_pos, qz[..., lay.pos_index], offsets)  # position channels replace
    r01 = _mm(xp, r_slot[0], r_slot[1])
    r_local = _mm(xp, r01, r_slot[2])
    eye = xp.eye(3, dtype=dtype)
    # Level by level (roots first): every node of a level from its parent's world transform,
    # gathered from the level above's block (one gather per level, nothing grows and is copied).
    rw, pw, parent_r = [], [], []
    for d, (lv, lp) in enumerate(zip(lay.levels, lay.level_parents, strict=True)):
        if d:
            pr, pp = rw[-1][..., lp, :, :], pw[-1][..., lp, :]
        else:  # the roots' parent: the identity at the origin
            pr = xp.broadcast_to(eye, (*batch, lv.size, 3, 3))
            pp = xp.zeros((*batch, lv.size, 3), dtype)
        parent_r.append(pr)
        rw.append(_mm(xp, pr, r_local[..., lv, :, :]))
        pw.append(pp + _mv(xp, pr, t_local[..., lv, :]))
    back = lay.level_position
    if not rw:  # no nodes
        rw, pw = [xp.zeros((*batch, 0, 3, 3), dtype)], [xp.zeros((*batch, 0, 3), dtype)]
    rotations = xp.concatenate(rw, axis=-3)[..., back, :, :]
    positions = xp.concatenate(pw, axis=-2)[..., back, :]
    if not axes:
        return rotations, positions, None, None
    if skeleton.n_channels == 0:
        empty = xp.zeros((*batch, 0, 3), dtype)
        return rotations, positions, empty, empty
    r_parent = xp.concatenate(parent_r, axis=-3)[..., back, :, :]  # world rotation of each parent
    # World axis of rotation slot k: column `axis` of parent @ R_slot0 @ ... @ R_slot(k-1).
    partial = xp.stack([r_parent, _mm(xp, r_parent, r_slot[0]), _mm(xp, r_parent, r01)], axis=-4)
    node, slot, axis = lay.chan_node, lay.chan_slot, lay.chan_axis
    rot_frames = partial[..., np.minimum(slot, 2), node, :, :]  # (..., C, 3, 3)
    pos_frames = r_parent[..., node, :, :]
    frames = xp.where((slot == 3)[:, None, None], pos_frames, rot_frames)
    onehot = xp.asarray(np.eye(3)[axis], dtype)  # (C, 3)
    world_axes = xp.sum(frames * onehot[:, None, :], axis=-1)
    return rotations, positions, world_axes, positions[..., node, :]


def marker_world(rotations, positions, joints, offsets, xp=np):
    """World positions (..., markers, 3) of markers at ``offsets`` (markers, 3) in the frames of
    the nodes ``joints`` (markers,), for ``world_transforms``' rotations and positions."""
    joints = np.asarray(joints, dtype=np.int32)
    off = xp.asarray(offsets, positions.dtype)
    if joints.size == 0:
        return xp.zeros((*positions.shape[:-2], 0, 3), positions.dtype)
    return positions[..., joints, :] + _mv(xp, rotations[..., joints, :, :], off)


# Frames per numpy call of a whole-motion function: its temporaries (a few 3x3 matrices a node a
# frame) stay bounded however long the trial.
MOTION_CHUNK = 4096


def _motion_q(skeleton: Skeleton, channels, dtype) -> np.ndarray:
    q = np.asarray(channels, dtype=dtype)
    if q.ndim != 2 or q.shape[1] != skeleton.n_channels:
        raise ValueError(f"motion must be (frames, {skeleton.n_channels} channels), got {q.shape}")
    return q


def motion_poses(skeleton: Skeleton, channels, rotations: bool = True
                 ) -> tuple[np.ndarray | None, np.ndarray]:  # fmt: skip
    """Forward kinematics of a whole motion, numpy in and out, float64: ``(R_world_node (frames,
    nodes, 3, 3), p_world (frames, nodes, 3))`` for ``channels`` (frames, channels);
    ``rotations=False``: ``(None, p_world)``, without the rotations' 72 bytes a node a frame.
    The one whole-motion FK of every caller; it runs in chunks of ``MOTION_CHUNK`` frames."""
    q = _motion_q(skeleton, channels, float)
    n = skeleton.n_nodes
    pos = np.empty((len(q), n, 3))
    rot = np.empty((len(q), n, 3, 3)) if rotations else None
    for start in range(0, len(q), MOTION_CHUNK):
        r, p, _, _ = world_transforms(skeleton, q[start : start + MOTION_CHUNK], axes=False)
        pos[start : start + len(p)] = p
        if rot is not None:
            rot[start : start + len(r)] = r
    return rot, pos


def model_markers_batch(model, channels, dtype=None) -> np.ndarray:
    """Model marker positions (frames, markers, 3) for every frame of ``channels`` (frames,
    channels), numpy in and out. ``model`` is a ``MarkerModel`` (its skeleton, joints and
    offsets are read). Computed in ``dtype`` where given (a fit's own, so that a figure fed back
    into a fit matches what the fit computes), else float64."""
    dtype = np.dtype(float if dtype is None else dtype)
    sk = model.skeleton
    q = _motion_q(sk, channels, dtype)
    offsets = np.asarray(model.offsets, dtype)
    out = np.empty((len(q), len(model.joints), 3), dtype)
    for start in range(0, len(q), MOTION_CHUNK):
        r, p, _, _ = world_transforms(sk, q[start : start + MOTION_CHUNK], axes=False)
        out[start : start + len(p)] = marker_world(r, p, model.joints, offsets)
    return out.astype(float, copy=False)
