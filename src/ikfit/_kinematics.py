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
from ._rotations import DEG, axis_rotation
from ._skeleton import Skeleton, channel_axis, is_rotation


class Pose(eqx.Module):
    """World transforms of every node for one frame, and the world axis of every channel."""

    rotations: Float[Array, "nodes 3 3"]  # R_world_node
    positions: Float[Array, "nodes 3"]  # p_world of each node's origin, skeleton units
    channel_axes: Float[Array, "channels 3"]  # world axis each channel turns about / moves along
    channel_origins: Float[Array, "channels 3"]  # world position of the channel's joint


def forward_kinematics(skeleton: Skeleton, q: Float[Array, " channels"]) -> Pose:
    """World transforms of every joint and End Site for the frame vector ``q`` (BVH units)."""
    offsets = jnp.asarray(skeleton.offsets, dtype=q.dtype)
    eye = jnp.eye(3, dtype=q.dtype)
    rots, poss, axes, origins = [], [], [], []
    starts = skeleton.channel_start
    for i, (parent, chans) in enumerate(zip(skeleton.parents, skeleton.channels, strict=True)):
        r_parent = rots[parent] if parent >= 0 else eye
        p_parent = poss[parent] if parent >= 0 else jnp.zeros(3, q.dtype)
        t = [offsets[i, 0], offsets[i, 1], offsets[i, 2]]
        r_local = eye
        rot_axes = []
        for k, c in enumerate(chans):
            value = q[starts[i] + k]
            if is_rotation(c):
                rot_axes.append(r_parent @ r_local[:, channel_axis(c)])
                r_local = r_local @ axis_rotation(channel_axis(c), value * DEG)
            else:
                t[channel_axis(c)] = value
        p = p_parent + r_parent @ jnp.stack(t)
        rots.append(r_parent @ r_local)
        poss.append(p)
        it = iter(rot_axes)
        for c in chans:
            axes.append(next(it) if is_rotation(c) else r_parent[:, channel_axis(c)])
            origins.append(p)
    empty = jnp.zeros((0, 3), q.dtype)
    return Pose(
        rotations=jnp.stack(rots),
        positions=jnp.stack(poss),
        channel_axes=jnp.stack(axes) if axes else empty,
        channel_origins=jnp.stack(origins) if origins else empty,
    )


class MarkerModel(eqx.Module):
    """Markers attached to a skeleton, as index arrays: marker m sits on node ``joints[m]`` at
    ``offsets[m]`` in that node's frame (skeleton units)."""

    skeleton: Skeleton
    joints: np.ndarray = eqx.field(static=False)  # (markers,) int node index
    offsets: np.ndarray  # (markers, 3) skeleton units, node frame
    names: tuple[str, ...] = eqx.field(static=True)

    @staticmethod
    def build(skeleton: Skeleton, markers: list[Marker]) -> MarkerModel:
        return MarkerModel(
            skeleton=skeleton,
            joints=np.array([skeleton.index(m.joint) for m in markers], dtype=np.int32),
            offsets=np.array([m.offset for m in markers], dtype=float).reshape(-1, 3),
            names=tuple(m.name for m in markers),
        )

    def channel_mask(self) -> np.ndarray:
        """(markers, channels) True where the channel moves the marker (static, numpy)."""
        sk = self.skeleton
        desc = sk.descendant_matrix()
        owner = np.repeat(np.arange(sk.n_nodes), [len(c) for c in sk.channels])
        return desc[owner][:, np.asarray(self.joints)].T


def marker_positions(model: MarkerModel, pose: Pose) -> Float[Array, "markers 3"]:
    """World positions of the model's markers for a Pose."""
    joints = jnp.asarray(model.joints)
    off = jnp.asarray(model.offsets, pose.positions.dtype)
    return pose.positions[joints] + jnp.einsum("mij,mj->mi", pose.rotations[joints], off)


def marker_jacobian(
    model: MarkerModel, pose: Pose, p_markers: Float[Array, "markers 3"]
) -> Float[Array, "markers 3 channels"]:
    """d(marker world position)/d(channel value): per degree for rotations, per unit for positions."""
    mask = jnp.asarray(model.channel_mask(), p_markers.dtype)  # (M, C)
    rot = np.array([is_rotation(c) for chans in model.skeleton.channels for c in chans])
    lever = p_markers[:, None, :] - pose.channel_origins[None, :, :]  # (M, C, 3)
    axes = jnp.broadcast_to(pose.channel_axes[None], lever.shape)
    d = jnp.where(rot[None, :, None], jnp.cross(axes, lever) * DEG, axes)
    return jnp.transpose(d * mask[..., None], (0, 2, 1))


def model_markers(model: MarkerModel, q: Float[Array, " channels"]) -> Float[Array, "markers 3"]:
    """Marker positions for a frame vector (FK then markers): the function the fit differentiates."""
    return marker_positions(model, forward_kinematics(model.skeleton, q))
