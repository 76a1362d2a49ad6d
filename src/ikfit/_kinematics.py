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
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._markers import Marker
from ._rotations import DEG
from ._skeleton import Skeleton, channel_axis, is_rotation


class Pose(eqx.Module):
    """World transforms of every node for one frame, and the world axis of every channel."""

    rotations: Float[Array, "nodes 3 3"]  # R_world_node
    positions: Float[Array, "nodes 3"]  # p_world of each node's origin, skeleton units
    channel_axes: Float[Array, "channels 3"]  # world axis each channel turns about / moves along
    channel_origins: Float[Array, "channels 3"]  # world position of the channel's joint


def _turn_columns(cols, axis: int, angle_rad):
    """Columns of ``R @ R_axis(angle)`` from the columns of ``R``: only two columns mix, so this is
    elementwise work (no ``dot`` ops, which XLA on CPU does not fuse; see benchmarks/README.md)."""
    c, s = jnp.cos(angle_rad), jnp.sin(angle_rad)
    x, y, z = cols
    if axis == 0:
        return (x, c * y + s * z, c * z - s * y)
    if axis == 1:
        return (c * x - s * z, y, s * x + c * z)
    return (c * x + s * y, c * y - s * x, z)


def forward_kinematics(skeleton: Skeleton, q: Float[Array, " channels"]) -> Pose:
    """World transforms of every joint and End Site for the frame vector ``q`` (BVH units)."""
    offsets = jnp.asarray(skeleton.offsets, dtype=q.dtype)
    eye = jnp.eye(3, dtype=q.dtype)
    identity = (eye[:, 0], eye[:, 1], eye[:, 2])
    cols_world, poss, axes, origins = [], [], [], []
    starts = skeleton.channel_start
    for i, (parent, chans) in enumerate(zip(skeleton.parents, skeleton.channels, strict=True)):
        cols_parent = cols_world[parent] if parent >= 0 else identity
        p_parent = poss[parent] if parent >= 0 else jnp.zeros(3, q.dtype)
        t = [offsets[i, 0], offsets[i, 1], offsets[i, 2]]
        cols = cols_parent
        rot_axes = []
        for k, c in enumerate(chans):
            value = q[starts[i] + k]
            if is_rotation(c):
                rot_axes.append(cols[channel_axis(c)])  # world axis before this turn
                cols = _turn_columns(cols, channel_axis(c), value * DEG)
            else:
                t[channel_axis(c)] = value
        p = p_parent + cols_parent[0] * t[0] + cols_parent[1] * t[1] + cols_parent[2] * t[2]
        cols_world.append(cols)
        poss.append(p)
        it = iter(rot_axes)
        for c in chans:
            axes.append(next(it) if is_rotation(c) else cols_parent[channel_axis(c)])
            origins.append(p)
    empty = jnp.zeros((0, 3), q.dtype)
    return Pose(
        rotations=jnp.stack([jnp.stack(c, axis=-1) for c in cols_world]),
        positions=jnp.stack(poss),
        channel_axes=jnp.stack(axes) if axes else empty,
        channel_origins=jnp.stack(origins) if origins else empty,
    )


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

    def channel_mask(self) -> np.ndarray:
        """(markers, channels) True where the channel can move the marker (static, numpy).

        A position channel of joint j moves every marker on or below j; a rotation channel of j
        moves markers strictly below j, and markers on j itself only when their offset is not
        zero (a joint's own rotation leaves its origin where it is).
        """
        sk = self.skeleton
        desc = sk.descendant_matrix()
        owner = np.repeat(np.arange(sk.n_nodes), [len(c) for c in sk.channels])
        rot = np.array([is_rotation(c) for chans in sk.channels for c in chans], dtype=bool)
        joints = np.asarray(self.joints)
        mask = desc[owner][:, joints].T  # (M, C)
        on_own = owner[None, :] == joints[:, None]
        zero_offset = ~np.any(np.asarray(self.offsets) != 0.0, axis=1)
        return mask & ~(on_own & rot[None, :] & zero_offset[:, None])


def marker_positions(model: MarkerModel, pose: Pose) -> Float[Array, "markers 3"]:
    """World positions of the model's markers for a Pose."""
    off = jnp.asarray(model.offsets, pose.positions.dtype)
    # Static indices and broadcast sums: XLA on CPU runs gathers and small dots as separate,
    # slow kernels; slices and elementwise work fuse (see benchmarks/README.md).
    out = [
        pose.positions[j] + jnp.sum(pose.rotations[j] * off[m][None, :], axis=-1)
        for m, j in enumerate(model.joints)
    ]
    return jnp.stack(out) if out else jnp.zeros((0, 3), pose.positions.dtype)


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
    axes = jnp.stack([pose.channel_axes[int(c)] for c in idx])  # static slices, no gather
    origins = jnp.stack([pose.channel_origins[int(c)] for c in idx])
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
