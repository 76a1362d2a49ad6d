"""The seed paper's two failures as numbers: legs that pass through each other, abnormal rotations.

Fukudome et al. (~2003) report that in their program's output "the legs intersected" and "some
rotations were abnormal". ikfit measures both on any BVH motion (frames x channels, BVH units):

- :func:`leg_intersections`: per frame, the shortest distance between the left and the right leg's
  bone axes (thigh and shank as straight segments between joint centres, from forward kinematics),
  and the frames where it falls below a threshold scaled to the figure.
- :func:`abnormal_rotations`: per rotation channel, the frames where the value jumps more than
  ``jump_deg`` from the previous frame (what a viewer that interpolates channel values shows as a
  spin), which of those jumps are only a 360-degree wrap or an equivalent-Euler-triple switch (the
  orientation itself hardly moved), and the frames outside joint limits. A frame is *abnormal*
  when it has a jump that is not a 360-degree wrap: a property of the motion alone, so that
  every method is scored alike and a synthetic truth's own jumps say what the motion does.
  Limits are reported beside it, not counted in it: a fit that enforces them (and clips onto
  them) would be free of that part by construction.

Lengths are in the skeleton's unit unless a name ends in ``_mm``; angles in degrees.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np

from ._errors import IkfitError
from ._fk import motion_poses
from ._rotations import euler_to_matrix_np
from ._skeleton import Skeleton, is_rotation
from ._units import unit_scale
from .io._labels import side_and_stem

__all__ = [
    "LEG_THRESHOLD_FRACTION",
    "LegReport",
    "RotationReport",
    "abnormal_rotations",
    "find_legs",
    "joint_positions",
    "joint_rotations",
    "leg_intersections",
    "segment_distance",
]

LEG_THRESHOLD_FRACTION = 0.03
"""Default leg-contact threshold as a fraction of the figure's height (0.03 x 175 cm = 5.25 cm).

Bone axes, not skin: an adult's knee is about 10 cm wide and the calf and thigh are wider, so two
legs touch when their axes are roughly 10 cm apart (knock-kneed standing and narrow-base walking
come close to that without anything being wrong). Axes closer than about half a knee width mean
one leg's bone runs through the other leg's flesh: an intersection no real body can perform.
The threshold sits there, so a flag is unambiguous; ``min_distance`` gives the margin either way.
"""


# -- forward kinematics for a whole motion -------------------------------------------------------


def _fk_batch(skeleton: Skeleton, channels: np.ndarray, what: str) -> np.ndarray:
    q = np.asarray(channels, dtype=float)
    if q.ndim != 2 or q.shape[1] != skeleton.n_channels:
        raise IkfitError(
            f"motion must be (frames, {skeleton.n_channels} channels), got {np.shape(channels)}"
        )
    rotations, positions = motion_poses(skeleton, q, rotations=what != "positions")
    return positions if what == "positions" else rotations


def joint_positions(skeleton: Skeleton, channels: np.ndarray) -> np.ndarray:
    """World position of every node (joints and End Sites) for every frame: (frames, nodes, 3),
    skeleton units, BVH axes (``ikfit._fk.motion_poses``)."""
    return _fk_batch(skeleton, channels, "positions")


def joint_rotations(skeleton: Skeleton, channels: np.ndarray) -> np.ndarray:
    """``R_world_node`` of every node for every frame: (frames, nodes, 3, 3)."""
    return _fk_batch(skeleton, channels, "rotations")


# -- exact segment-segment distance -------------------------------------------------------------


def segment_distance(p0, p1, q0, q1) -> np.ndarray:
    """Shortest distance between the segments ``p0-p1`` and ``q0-q1`` (arrays (..., 3)), exact.

    The closed form of Ericson, *Real-Time Collision Detection* (2005), sec. 5.1.9: the closest
    points of the two infinite lines, clamped to the segments, each clamp followed by the other
    segment's closest point to the clamped end, and the four endpoint-to-segment distances.
    Degenerate segments (points) and parallel segments are handled.
    """
    p0, p1, q0, q1 = (np.asarray(x, dtype=float) for x in (p0, p1, q0, q1))
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = np.sum(d1 * d1, -1)
    e = np.sum(d2 * d2, -1)
    f = np.sum(d2 * r, -1)
    c = np.sum(d1 * r, -1)
    b = np.sum(d1 * d2, -1)
    tiny = 1e-300
    a_ok, e_ok = a > tiny, e > tiny
    denom = a * e - b * b
    with np.errstate(invalid="ignore", divide="ignore"):
        # General case: closest point on line 1 to line 2, clamped (0 for parallel lines).
        s = np.where(denom > 1e-12 * a * e, np.clip((b * f - c * e) / denom, 0.0, 1.0), 0.0)
        t = np.where(e_ok, (b * s + f) / np.where(e_ok, e, 1.0), 0.0)
        # t outside [0, 1]: clamp it and recompute s for the clamped t.
        s_lo = np.clip(-c / np.where(a_ok, a, 1.0), 0.0, 1.0)
        s_hi = np.clip((b - c) / np.where(a_ok, a, 1.0), 0.0, 1.0)
        s = np.where(t < 0.0, s_lo, np.where(t > 1.0, s_hi, s))
        t = np.clip(t, 0.0, 1.0)
        # Degenerate segments: a point against a segment, or two points.
        s = np.where(a_ok, s, 0.0)
        t = np.where(a_ok, t, np.clip(f / np.where(e_ok, e, 1.0), 0.0, 1.0))
        t = np.where(e_ok, t, 0.0)
        s = np.where(a_ok & ~e_ok, np.clip(-c / np.where(a_ok, a, 1.0), 0.0, 1.0), s)
    c1 = p0 + d1 * s[..., None]
    c2 = q0 + d2 * t[..., None]
    # Where the minimum is not between two interior points it is at an endpoint of one segment;
    # nearly parallel segments (taken as parallel above) can meet at an end while the parallel
    # branch's pair lies a rounding error apart (hypothesis found 6e-8 for 0).
    ends = (_point_segment(p0, q0, d2, e), _point_segment(p1, q0, d2, e),
            _point_segment(q0, p0, d1, a), _point_segment(q1, p0, d1, a))  # fmt: skip
    return np.minimum(np.linalg.norm(c1 - c2, axis=-1), np.minimum.reduce(ends))


def _point_segment(x, start, d, dd):
    """Distance from points ``x`` to the segments ``start + u d`` (u in [0, 1]; ``dd`` = d.d)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.where(dd > 1e-300, np.clip(np.sum((x - start) * d, -1) / dd, 0.0, 1.0), 0.0)
    return np.linalg.norm(start + d * u[..., None] - x, axis=-1)


# -- finding the legs by name -------------------------------------------------------------------

_THIGH = ("thigh", "upleg", "upperleg", "femur", "hip")
_SHANK = ("shin", "shank", "tibia", "calf", "knee", "lowleg", "lowerleg", "crus", "leg")


def _leading_child(skeleton: Skeleton, i: int, keywords: Sequence[str]) -> int | None:
    """The child of node i that continues the limb: one whose name has a keyword, else the first
    child that is a joint, else the End Site; None for a leaf."""
    kids = skeleton.children(i)
    if not kids:
        return None
    for k in kids:
        if any(w in side_and_stem(skeleton.names[k])[1] for w in keywords):
            return k
    joints = [k for k in kids if not skeleton.end_site[k]]
    return joints[0] if joints else kids[0]


def find_legs(skeleton: Skeleton) -> dict[str, list[tuple[str, str]]]:
    """``{"left": [(thigh, knee), (knee, ankle)], "right": [...]}``: each leg's thigh and shank as
    (joint, child joint) name pairs, found by name.

    A side is a ``Left``/``Right`` prefix or suffix, or an ``L``/``R`` one set off by a separator
    or a capital (``Left Thigh``, ``LeftUpLeg``, ``L_Femur``, ``LThigh``, ``thigh.L``, ``ThighL``;
    not ``lfemur``, which could as well be a word). The thigh is the joint
    named Thigh/UpLeg/UpperLeg/Femur/Hip whose child is named like a shank (Shin, Shank, Tibia,
    Calf, Knee, LowLeg, Leg), so ``LHipJoint -> LeftHip -> LeftKnee`` picks ``LeftHip``; failing
    that, the first joint named like a thigh. The shank runs from the thigh's child to its child.
    """
    out: dict[str, list[tuple[str, str]]] = {}
    for side in ("left", "right"):
        cands = []
        for i, name in enumerate(skeleton.names):
            s, stem = side_and_stem(name)
            if s != side or skeleton.end_site[i]:
                continue
            rank = next((k for k, w in enumerate(_THIGH) if w in stem), None)
            if rank is None:
                continue
            kids = skeleton.children(i)
            shank_child = any(
                any(w in side_and_stem(skeleton.names[k])[1] for w in _SHANK)
                and not any(w in side_and_stem(skeleton.names[k])[1] for w in _THIGH)
                for k in kids
            )
            cands.append((not shank_child, rank, i))
        if not cands:
            raise IkfitError(
                f"no {side} thigh found by name in the skeleton; pass legs="
                '{"left": [(thigh, knee), (knee, ankle)], "right": [...]}'
            )
        thigh = min(cands)[2]
        knee = _leading_child(skeleton, thigh, _SHANK)
        ankle = None if knee is None else _leading_child(skeleton, knee, ("foot", "ankle"))
        if knee is None or ankle is None:
            raise IkfitError(f"{side} leg: {skeleton.names[thigh]!r} has no shank below it")
        names = skeleton.names
        out[side] = [(names[thigh], names[knee]), (names[knee], names[ankle])]
    return out


# -- leg intersections --------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class LegReport:
    """Per frame: the shortest distance between the left and the right leg's segments.

    ``min_distance`` (frames,) in ``unit``; ``closest_pair`` (frames,) index into ``pairs``
    (``((left joint, left child), (right joint, right child))``) of the closest pair;
    ``flagged`` (frames,) ``min_distance < threshold``.
    """

    min_distance: np.ndarray
    closest_pair: np.ndarray
    pairs: tuple[tuple[tuple[str, str], tuple[str, str]], ...]
    threshold: float
    unit: str
    flagged: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(self.flagged.size)

    @property
    def n_frames_flagged(self) -> int:
        return int(self.flagged.sum())

    @property
    def frames(self) -> np.ndarray:
        """Indices of the flagged frames (0-based)."""
        return np.flatnonzero(self.flagged)

    def min_distance_mm(self) -> np.ndarray:
        return self.min_distance * unit_scale(self.unit, "mm")

    def describe(self) -> str:
        mm = unit_scale(self.unit, "mm")
        if self.n_frames == 0:
            return "legs: no frames"
        k = int(np.argmin(self.min_distance))
        (la, lb), (ra, rb) = self.pairs[int(self.closest_pair[k])]
        return (
            f"legs: {self.n_frames_flagged}/{self.n_frames} frames closer than "
            f"{self.threshold * mm:.0f} mm; closest {self.min_distance[k] * mm:.0f} mm at frame "
            f"{k} ({la}-{lb} vs {ra}-{rb})"
        )


def leg_intersections(
    skeleton: Skeleton,
    channels: np.ndarray,
    *,
    threshold: float | None = None,
    legs: Mapping[str, Sequence[tuple[str, str]]] | None = None,
) -> LegReport:
    """Frames where the left and right leg's bone axes come closer than ``threshold``.

    Every left segment is measured against every right segment (thigh-thigh, shank-shank and the
    crossed pairs). ``threshold`` is in the skeleton's unit, default ``LEG_THRESHOLD_FRACTION x
    skeleton.height()`` (see there why). ``legs`` overrides :func:`find_legs`.
    """
    legs = dict(find_legs(skeleton) if legs is None else legs)
    if set(legs) != {"left", "right"} or not legs["left"] or not legs["right"]:
        raise IkfitError('legs must map "left" and "right" to lists of (joint, child) pairs')
    idx = {side: [(skeleton.index(a), skeleton.index(b)) for a, b in legs[side]] for side in legs}
    if threshold is None:
        threshold = LEG_THRESHOLD_FRACTION * skeleton.height()
    if not np.isfinite(threshold) or threshold <= 0:
        raise IkfitError(f"leg threshold must be positive, got {threshold}")
    pairs = [(tuple(legs["left"][li]), tuple(legs["right"][ri]))
             for li in range(len(idx["left"])) for ri in range(len(idx["right"]))]  # fmt: skip
    channels = np.asarray(channels, dtype=float)
    n = channels.shape[0]
    closest, dmin = np.zeros(n, dtype=int), np.zeros(n)
    for start in range(0, n, FRAME_BLOCK):  # bounded temporaries on long trials
        pos = joint_positions(skeleton, channels[start : start + FRAME_BLOCK])
        d = np.stack([segment_distance(pos[:, la], pos[:, lb], pos[:, ra], pos[:, rb])
                      for la, lb in idx["left"] for ra, rb in idx["right"]], axis=1)  # fmt: skip
        closest[start : start + FRAME_BLOCK] = np.argmin(d, axis=1)
        dmin[start : start + FRAME_BLOCK] = d.min(axis=1)
    return LegReport(dmin, closest, tuple(pairs), float(threshold), skeleton.unit, dmin < threshold)


# -- abnormal rotations -------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class RotationReport:
    """Per rotation channel (columns, labelled by ``labels`` = (joint, channel)) and frame.

    ``step_deg`` (frames, K): value minus the previous frame's (0 in frame 0; float32, the flags
    below are judged from the float64 steps). ``jumps``:
    ``|step| > jump_deg``, raw, as a viewer interpolating the values would spin. ``wraps``: the
    jumps that are a multiple of 360 degrees away from a small step. ``representation``: jumps
    where the joint's orientation moved no more than ``jump_deg`` (wraps and equivalent-triple
    switches ``(a+180, 180-b, c+180)``: the pose is fine, the numbers are not). ``out_of_limits``:
    outside ``limits``. ``orientation_step_deg`` (frames, joints of ``joints``): the angle of the
    joint's local rotation change from the previous frame.
    """

    labels: tuple[tuple[str, str], ...]
    step_deg: np.ndarray
    jumps: np.ndarray
    wraps: np.ndarray
    representation: np.ndarray
    out_of_limits: np.ndarray
    joints: tuple[str, ...]
    orientation_step_deg: np.ndarray
    jump_deg: float

    @property
    def real_jumps(self) -> np.ndarray:
        """(frames, K) jumps that are not a 360-degree wrap."""
        return self.jumps & ~self.wraps

    @property
    def flagged(self) -> np.ndarray:
        """(frames,) some channel jumps by more than ``jump_deg`` (not a 360-degree wrap) in
        that frame: an abnormal rotation. Limits are not part of it (see ``out_of_limits``)."""
        return self.real_jumps.any(axis=1)

    @property
    def n_frames(self) -> int:
        return int(self.jumps.shape[0])

    @property
    def n_frames_flagged(self) -> int:
        return int(self.flagged.sum())

    @property
    def n_jumps(self) -> int:
        return int(self.jumps.sum())

    @property
    def n_real_jumps(self) -> int:
        return int(self.real_jumps.sum())

    @property
    def n_wraps(self) -> int:
        return int(self.wraps.sum())

    @property
    def n_out_of_limits(self) -> int:
        return int(self.out_of_limits.sum())

    def frames(self) -> np.ndarray:
        return np.flatnonzero(self.flagged)

    def per_channel(self) -> dict[tuple[str, str], dict[str, int]]:
        """Counts per (joint, channel), only channels with something to report."""
        out = {}
        for k, lab in enumerate(self.labels):
            c = {
                "jumps": int(self.jumps[:, k].sum()),
                "wraps": int(self.wraps[:, k].sum()),
                "representation": int(self.representation[:, k].sum()),
                "out_of_limits": int(self.out_of_limits[:, k].sum()),
            }
            if any(c.values()):
                out[lab] = c
        return out

    def describe(self) -> str:
        worst = sorted(self.per_channel().items(), key=lambda kv: -kv[1]["jumps"])
        top = f"; most: {worst[0][0][0]} {worst[0][0][1]}" if worst and worst[0][1]["jumps"] else ""
        return (
            f"rotations: {self.n_frames_flagged}/{self.n_frames} frames with a jump; "
            f"{self.n_jumps} jumps > {self.jump_deg:g} deg ({self.n_wraps} 360-degree wraps, "
            f"{int(self.representation.sum())} with no real turn); "
            f"{self.n_out_of_limits} samples outside limits{top}"
        )


FRAME_BLOCK = 8192  # frames a block when a whole-trial figure needs (frames, 3, 3) temporaries


def _rotation_angle_deg(r: np.ndarray) -> np.ndarray:
    """Angle of rotation matrices (..., 3, 3) in degrees, stable near 0 and 180."""
    cos = (np.trace(r, axis1=-2, axis2=-1) - 1.0) / 2.0
    skew = np.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0],
                     r[..., 1, 0] - r[..., 0, 1]], axis=-1)  # fmt: skip
    sin = np.linalg.norm(skew, axis=-1) / 2.0
    return np.degrees(np.arctan2(sin, cos))


def abnormal_rotations(
    skeleton: Skeleton,
    channels: np.ndarray,
    *,
    jump_deg: float = 30.0,
    limits: Mapping[str, Mapping[str, tuple[float, float]]] | None = None,
) -> RotationReport:
    """Jumps of more than ``jump_deg`` between consecutive frames, per rotation channel, and
    values outside ``limits = {joint: {channel: (lo, hi)}}`` (degrees, BVH channel values).

    30 degrees in one frame is 1800 deg/s at 60 frames/s, beyond any human joint (fast kicks and
    throws peak near 1000-1500 deg/s at the knee and elbow); a real movement does not do that.
    """
    q = np.asarray(channels, dtype=float)
    if q.ndim != 2 or q.shape[1] != skeleton.n_channels:
        raise IkfitError(
            f"motion must be (frames, {skeleton.n_channels} channels), got {np.shape(channels)}"
        )
    if not jump_deg > 0:
        raise IkfitError(f"jump_deg must be positive, got {jump_deg}")
    all_labels = skeleton.channel_labels()
    cols = [k for k, (_, c) in enumerate(all_labels) if is_rotation(c)]
    labels = tuple(all_labels[k] for k in cols)
    n = q.shape[0]
    step = np.zeros((n, len(cols)), dtype=np.float32)
    jumps = np.zeros((n, len(cols)), dtype=bool)
    wraps = np.zeros_like(jumps)
    for start in range(1, n, FRAME_BLOCK):  # bounded temporaries on long trials
        stop = min(n, start + FRAME_BLOCK)
        d = np.diff(q[start - 1 : stop][:, cols], axis=0)  # the steps into frames start ... stop-1
        step[start:stop] = d
        jumps[start:stop] = big = np.abs(d) > jump_deg
        wrapped = d - 360.0 * np.round(d / 360.0)
        wraps[start:stop] = big & (np.abs(d) > 180.0) & (np.abs(wrapped) <= jump_deg)

    # Orientation change of each joint's local rotation, frame to frame.
    joints, joint_cols = [], []
    col_joint = np.zeros(len(cols), dtype=int)
    for i, name in enumerate(skeleton.names):
        rchans = [c for c in skeleton.channels[i] if is_rotation(c)]
        if rchans:
            ks = [labels.index((name, c)) for c in rchans]
            col_joint[ks] = len(joints)
            joints.append(name)
            joint_cols.append(([cols[k] for k in ks], "".join(c[0] for c in rchans)))
    ostep_arr = np.zeros((n, len(joints)))
    representation = np.zeros_like(jumps)
    for start in range(0, n - 1, FRAME_BLOCK):  # bounded temporaries on long trials
        stop = min(n, start + FRAME_BLOCK + 1)
        for j, (qcols, order) in enumerate(joint_cols):
            mats = euler_to_matrix_np(q[start:stop, qcols], order)
            rel = np.swapaxes(mats[:-1], -1, -2) @ mats[1:]
            ostep_arr[start + 1 : stop, j] = _rotation_angle_deg(rel)
        representation[start + 1 : stop] = (jumps[start + 1 : stop]
                                             & (ostep_arr[start + 1 : stop, col_joint] <= jump_deg))  # fmt: skip

    out = np.zeros_like(jumps)
    for joint, chans in (limits or {}).items():
        skeleton.index(joint)  # unknown joint: an error that names it
        for chan, bounds in chans.items():
            if (joint, chan) not in labels:
                raise IkfitError(f"limits: joint {joint!r} has no rotation channel {chan!r}")
            lo, hi = (float(x) for x in bounds)
            if not lo <= hi:
                raise IkfitError(f"limits: {joint} {chan}: lower bound {lo} above upper {hi}")
            k = labels.index((joint, chan))
            out[:, k] = (q[:, cols[k]] < lo) | (q[:, cols[k]] > hi)
    return RotationReport(
        labels, step, jumps, wraps, representation, out, tuple(joints), ostep_arr, float(jump_deg)
    )
