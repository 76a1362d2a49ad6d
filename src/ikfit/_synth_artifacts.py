"""Synthetic marker artefacts for the robust-fit benchmarks, reproducible by seed (numpy only).

All start from clean model markers ``(frames, markers, 3)`` in skeleton units, BVH axes (what
``ikfit._kinematics.model_markers_batch`` returns). Sizes are given in mm and turned
into the skeleton's unit with ``mm_per_unit`` (25.4 for inches, 10 for cm): every function that
takes a size in mm takes it explicitly.

- :func:`soft_tissue_artifact`: a displacement of each marker in its segment's frame that follows
  the joint's motion, zero at the rest pose (so a calibration there is unbiased).
- :func:`white_noise`, :func:`drop_gaps`, :func:`swap_markers`, :func:`misplace_offsets`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ._errors import IkfitError
from ._markers import Marker
from ._metrics import joint_rotations
from ._skeleton import Skeleton, is_rotation

__all__ = [
    "drop_gaps",
    "misplace_offsets",
    "soft_tissue_artifact",
    "swap_markers",
    "white_noise",
]


def _unit_vectors(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _driver(skeleton: Skeleton, node: int) -> int:
    """The joint whose angles move a marker on ``node``: the node, or its nearest ancestor with
    rotation channels (an End Site has none)."""
    for i in skeleton.ancestors(node):
        if any(is_rotation(c) for c in skeleton.channels[i]):
            return i
    raise IkfitError(f"no rotating joint at or above {skeleton.names[node]!r}")


def soft_tissue_artifact(
    skeleton: Skeleton,
    channels: np.ndarray,
    markers: Sequence[Marker],
    *,
    amplitude_mm: float | Mapping[str, float] = 15.0,
    mm_per_unit: float,
    seed: int = 0,
) -> np.ndarray:
    """Displacements ``(frames, markers, 3)``, skeleton units, world (BVH) axes, to add to the
    model markers of ``channels``.

    Marker m rides on joint j (its own, or the nearest ancestor with rotation channels). For each
    rotation channel k of j, with angle ``theta_k`` (degrees, BVH value) and two random
    orthogonal unit vectors ``u_mk``, ``v_mk`` in j's frame (seeded), the displacement in j's
    frame is ``A_m * sum_k (u_mk sin(theta_k) + v_mk (1 - cos(theta_k)))``: smooth, zero at the
    rest pose, and of length exactly ``A_m * 2 |sin(theta/2)|`` when one channel moves (``A_m``
    at 60 degrees, e.g. a knee in swing). It is rotated into the world with joint j's rotation,
    so it moves with the segment like skin does. ``amplitude_mm`` is one value for every marker
    or ``{joint name: mm}`` (joints left out get none); 10-20 mm is what bone-pin studies measure
    on the thigh and shank (Leardini et al. 2005).
    """
    q = np.asarray(channels, dtype=float)
    if not mm_per_unit > 0:
        raise IkfitError(f"mm_per_unit must be positive, got {mm_per_unit}")
    rng = np.random.default_rng(seed)
    rot_world = joint_rotations(skeleton, q)  # (frames, nodes, 3, 3)
    out = np.zeros((q.shape[0], len(markers), 3))
    for m, marker in enumerate(markers):
        j = _driver(skeleton, skeleton.index(marker.joint))
        if isinstance(amplitude_mm, Mapping):
            amp = float(amplitude_mm.get(skeleton.names[j], 0.0))
        else:
            amp = float(amplitude_mm)
        rchans = [c for c in skeleton.channels[j] if is_rotation(c)]
        u = _unit_vectors(rng, len(rchans))
        w = _unit_vectors(rng, len(rchans))
        v = w - np.sum(w * u, axis=1, keepdims=True) * u  # orthogonal to u
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        local = np.zeros((q.shape[0], 3))
        for k, c in enumerate(rchans):
            theta = np.radians(q[:, skeleton.channel_index(skeleton.names[j], c)])
            local += np.sin(theta)[:, None] * u[k] + (1.0 - np.cos(theta))[:, None] * v[k]
        local *= amp / mm_per_unit
        out[:, m] = np.einsum("fij,fj->fi", rot_world[:, j], local)
    return out


def white_noise(
    positions: np.ndarray, sigma_mm: float = 1.5, *, mm_per_unit: float, seed: int = 0
) -> np.ndarray:
    """``positions`` plus independent Gaussian noise of ``sigma_mm`` per coordinate (NaN stays)."""
    if not mm_per_unit > 0 or sigma_mm < 0:
        raise IkfitError("white_noise: mm_per_unit must be positive and sigma_mm >= 0")
    p = np.asarray(positions, dtype=float)
    return p + np.random.default_rng(seed).normal(scale=sigma_mm / mm_per_unit, size=p.shape)


def drop_gaps(
    positions: np.ndarray,
    fraction: float = 0.05,
    *,
    run_frames: tuple[int, int] = (5, 30),
    seed: int = 0,
) -> np.ndarray:
    """A copy with ``round(fraction x frames x markers)`` samples set to NaN, exactly, in runs of
    ``run_frames`` (min, max inclusive) frames, spread over random markers; the runs of a marker
    never touch (at least one seen frame between them)."""
    p = np.asarray(positions, dtype=float).copy()
    n, m = p.shape[:2]
    lo, hi = (int(x) for x in run_frames)
    if not 1 <= lo <= hi:
        raise IkfitError(f"drop_gaps: run_frames must be 1 <= min <= max, got {run_frames}")
    if not 0 <= fraction < 1:
        raise IkfitError(f"drop_gaps: fraction must be in [0, 1), got {fraction}")
    target = int(round(fraction * n * m))
    if target == 0:
        return p
    rng = np.random.default_rng(seed)
    lengths = []
    while sum(lengths) < target:
        lengths.append(int(rng.integers(lo, hi + 1)))
    # Trim the excess from the runs, none below `lo`; drop a run if that cannot be done.
    excess = sum(lengths) - target
    for k in range(len(lengths) - 1, -1, -1):
        cut = min(excess, lengths[k] - lo)
        lengths[k] -= cut
        excess -= cut
    if excess:
        raise IkfitError(f"drop_gaps: cannot make {target} missing samples from runs >= {lo}")
    per_marker: list[list[int]] = [[] for _ in range(m)]
    used = np.zeros(m, dtype=int)  # frames a marker's runs take, with one seen frame between
    for r in lengths:
        fits = np.flatnonzero(used + r + (used > 0) <= n)
        if fits.size == 0:
            raise IkfitError(f"drop_gaps: {target} missing samples do not fit in {n} frames")
        k = int(rng.choice(fits))
        used[k] += r + (used[k] > 0)
        per_marker[k].append(r)
    for k, runs in enumerate(per_marker):
        if not runs:
            continue
        free = n - int(used[k])  # seen frames left to scatter around the runs
        cuts = np.sort(rng.integers(0, free + 1, size=len(runs)))
        pos, prev = 0, 0
        for r, c in zip(runs, cuts, strict=True):
            pos += int(c) - prev
            prev = int(c)
            p[pos : pos + r, k] = np.nan
            pos += r + 1
    return p


def swap_markers(positions: np.ndarray, i: int, j: int, start: int, stop: int) -> np.ndarray:
    """A copy with markers i and j exchanged in frames ``start`` to ``stop - 1``."""
    p = np.asarray(positions, dtype=float).copy()
    p[start:stop, [i, j]] = p[start:stop, [j, i]]
    return p


def misplace_offsets(
    markers: Sequence[Marker], distance_mm: float = 10.0, *, mm_per_unit: float, seed: int = 0
) -> list[Marker]:
    """The marker list with each offset moved by exactly ``distance_mm`` in a random direction
    (uniform on the sphere, seeded): what a calibration must find back."""
    if not mm_per_unit > 0:
        raise IkfitError(f"mm_per_unit must be positive, got {mm_per_unit}")
    step = _unit_vectors(np.random.default_rng(seed), len(markers)) * (distance_mm / mm_per_unit)
    return [
        Marker(mk.name, mk.joint, tuple(float(x) for x in np.add(mk.offset, d)), mk.weight)
        for mk, d in zip(markers, step, strict=True)
    ]
