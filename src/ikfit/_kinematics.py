"""Forward kinematics of a Skeleton in JAX, and the exact geometric Jacobian of marker positions.

Pure functions of (skeleton, one frame's channel vector); jit-, vmap- and grad-safe. The
arithmetic is ``ikfit._fk``'s, written once over an array namespace and run here in jax.numpy;
whole motions (``motion_poses``, ``model_markers_batch``, re-exported here) run it in numpy.
Conventions: ``ikfit._skeleton``.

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

from ._fk import MOTION_CHUNK, marker_world, model_markers_batch, motion_poses, world_transforms
from ._markers import Marker
from ._rotations import DEG
from ._skeleton import STATIC_FIELDS, Skeleton, is_rotation

__all__ = ["MOTION_CHUNK", "MarkerModel", "Pose", "forward_kinematics", "marker_jacobian",
           "marker_positions", "model_markers", "model_markers_batch", "motion_poses"]  # fmt: skip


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


def forward_kinematics(skeleton: Skeleton, q: Float[Array, " channels"]) -> Pose:
    """World transforms of every joint and End Site for the frame vector ``q`` (BVH units)."""
    return Pose(*world_transforms(skeleton, q, jnp))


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
    return marker_world(pose.rotations, pose.positions, model.joints, model.offsets, jnp)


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
