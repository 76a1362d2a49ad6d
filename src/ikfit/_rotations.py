"""Euler channel orders <-> rotation matrices, for BVH's convention.

A BVH joint with rotation channels listed as ``A B C`` (e.g. ``Zrotation Xrotation Yrotation``,
order ``"ZXY"``) has the local rotation ``R = R_A(a) @ R_B(b) @ R_C(c)``: intrinsic rotations,
angles in degrees, right-handed, acting on column vectors. ``R_X``, ``R_Y``, ``R_Z`` are the
matrices of the paper's equations 6-8.

The numpy functions are for readers, the analytic solver and post-processing; ``matrix_to_euler``
is their trace-safe JAX twin (used inside the fit). The module loads no JAX.
"""

from __future__ import annotations

import numpy as np

DEG = np.pi / 180.0


def axis_rotation_np(axis: int, angle_rad) -> np.ndarray:
    """numpy: 3x3 rotation about X (0), Y (1) or Z (2) by ``angle_rad`` (right-hand rule),
    broadcast over leading dimensions."""
    a = np.asarray(angle_rad, dtype=float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(c), np.zeros_like(c)
    if axis == 0:
        rows = ((o, z, z), (z, c, -s), (z, s, c))
    elif axis == 1:
        rows = ((c, z, s), (z, o, z), (-s, z, c))
    else:
        rows = ((c, -s, z), (s, c, z), (z, z, o))
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def euler_to_matrix_np(angles_deg, order: str) -> np.ndarray:
    """numpy: ``R_A @ R_B @ R_C`` for ``order = "ABC"``; angles (..., 3) in degrees, in that order."""
    angles = np.asarray(angles_deg, dtype=float) * DEG
    mats = [axis_rotation_np("XYZ".index(ax), angles[..., k]) for k, ax in enumerate(order)]
    out = mats[0]
    for m in mats[1:]:
        out = out @ m
    return out


def matrix_to_euler_np(rot, order: str) -> tuple[np.ndarray, np.ndarray]:
    """Both Euler triples (degrees, in ``order``) with ``euler_to_matrix_np(t, order) == rot``.

    For a Tait-Bryan order ``i j k``: the middle angle is ``asin(s * R[i, k])`` with ``s = +1``
    for a cyclic order (XYZ, YZX, ZXY) and ``-1`` otherwise; the second triple is
    ``(a + 180, 180 - b, c + 180)``. At gimbal lock (|middle| = 90) the first angle takes all of
    the combined rotation and the third is zero. Returns ``(first, second)``, each (..., 3).
    """
    first, second = _matrix_to_euler(np, np.asarray(rot, dtype=float), order)
    return wrap180(first), wrap180(second)


def matrix_to_euler(rot, order: str):
    """JAX twin of :func:`matrix_to_euler_np`: the first triple only, degrees in (-180, 180],
    trace-safe (used inside the fit to realign a pose)."""
    import jax.numpy as jnp  # traced inside the fit only; this module loads no JAX

    first, _ = _matrix_to_euler(jnp, rot, order)
    return 180.0 - jnp.mod(180.0 - first, 360.0)


def _matrix_to_euler(xp, r, order: str):
    i, j, k = ("XYZ".index(a) for a in order)
    s = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    sb = xp.clip(s * r[..., i, k], -1.0, 1.0)
    b = xp.arcsin(sb)
    a = xp.arctan2(-s * r[..., j, k], r[..., k, k])
    c = xp.arctan2(-s * r[..., i, j], r[..., i, i])
    lock = xp.abs(sb) > 1.0 - 1e-12
    # Gimbal lock: only a +/- c is determined; put it all in a (read from the j-th column).
    a_lock = xp.arctan2(s * r[..., k, j], r[..., j, j])
    a = xp.where(lock, a_lock, a)
    c = xp.where(lock, 0.0, c)
    first = xp.stack([a, b, c], axis=-1) / DEG
    second = xp.stack([a + np.pi, np.pi - b, c + np.pi], axis=-1) / DEG
    return first, second


def kabsch(xp, a, b, w):
    """Rotation R and centroids (ca, cb) that best map points ``a`` onto ``b`` (n, 3), weights
    ``w`` (n,): ``b ~ R (a - ca) + cb`` (weighted least squares; a proper rotation, det +1). R is
    the identity with fewer than three weighted points or points on a line (the turn about it is
    not seen). ``xp``: numpy, or jax.numpy where traced (the fit's rigid realignment)."""
    n = xp.sum(w)
    ca = (w @ a) / xp.maximum(n, 1e-12)
    cb = (w @ b) / xp.maximum(n, 1e-12)
    h = ((a - ca) * w[:, None]).T @ (b - cb)
    u, sv, vt = xp.linalg.svd(h)
    d = xp.sign(xp.linalg.det(vt.T @ u.T))
    one = xp.ones_like(d)
    rot = vt.T @ xp.diag(xp.stack([one, one, d]).astype(a.dtype)) @ u.T
    seen = (xp.sum(w > 0) >= 3) & (sv[1] > 1e-6 * xp.maximum(sv[0], 1e-30))
    return xp.where(seen, rot, xp.eye(3, dtype=a.dtype)), ca, cb


def wrap180(angles_deg):
    """Angles to (-180, 180]."""
    a = np.asarray(angles_deg, dtype=float)
    return 180.0 - np.mod(180.0 - a, 360.0)


def nearest_equivalent(angles_deg, reference_deg):
    """The angle equal to ``angles_deg`` modulo 360 that lies nearest ``reference_deg``."""
    a = np.asarray(angles_deg, dtype=float)
    return a + 360.0 * np.round((np.asarray(reference_deg, dtype=float) - a) / 360.0)


def nearest_form(angles_deg, order: str, reference_deg, lower=None, upper=None) -> np.ndarray:
    """The Euler angles of the rotation ``angles_deg`` (in ``order``, degrees) written nearest
    ``reference_deg``: each angle modulo 360 and, for a Tait-Bryan order (three distinct axes),
    also the second triple ``(a + 180, 180 - b, c + 180)`` of the same rotation
    (:func:`matrix_to_euler_np`), whichever is nearer (sum of squared differences). A form
    outside ``[lower, upper]`` (per angle; None: no bound) is not taken; when neither form fits
    them, ``angles_deg`` is returned as it is."""
    a = np.asarray(angles_deg, dtype=float)
    ref = np.asarray(reference_deg, dtype=float)
    lo = np.full(a.shape, -np.inf) if lower is None else np.asarray(lower, dtype=float)
    hi = np.full(a.shape, np.inf) if upper is None else np.asarray(upper, dtype=float)
    forms = [a]
    if len(order) == 3 and len(set(order)) == 3:
        forms.append(np.array([a[0] + 180.0, 180.0 - a[1], a[2] + 180.0]))
    best, best_d = a, np.inf
    for f in forms:
        f = nearest_equivalent(f, ref)
        d = float(np.sum((f - ref) ** 2))
        if np.all((f >= lo) & (f <= hi)) and d < best_d:
            best, best_d = f, d
    return best


def unwrap_degrees(angles_deg, axis: int = 0) -> np.ndarray:
    """Remove 360-degree jumps along ``axis`` (frames), keeping the first frame's values."""
    return np.rad2deg(np.unwrap(np.deg2rad(np.asarray(angles_deg, dtype=float)), axis=axis))
