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
import functools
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

    def describe(self, first: int = 0) -> str:
        """One line; its frame numbered from ``first`` (the file's number of frame 0)."""
        mm = unit_scale(self.unit, "mm")
        if self.n_frames == 0:
            return "legs: no frames"
        k = int(np.argmin(self.min_distance))
        (la, lb), (ra, rb) = self.pairs[int(self.closest_pair[k])]
        return (
            f"legs: {self.n_frames_flagged}/{self.n_frames} frames closer than "
            f"{self.threshold * mm:.0f} mm; closest {self.min_distance[k] * mm:.0f} mm at frame "
            f"{first + k} ({la}-{lb} vs {ra}-{rb})"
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
    channels = np.asarray(channels)  # any float dtype: each block in float64, no whole copy
    n = channels.shape[0]
    closest, dmin = np.zeros(n, dtype=int), np.zeros(n)
    for start in range(0, n, LEG_BLOCK):  # bounded temporaries on long trials
        pos = joint_positions(skeleton, np.asarray(channels[start : start + LEG_BLOCK], float))
        d = np.stack([segment_distance(pos[:, la], pos[:, lb], pos[:, ra], pos[:, rb])
                      for la, lb in idx["left"] for ra, rb in idx["right"]], axis=1)  # fmt: skip
        closest[start : start + LEG_BLOCK] = np.argmin(d, axis=1)
        dmin[start : start + LEG_BLOCK] = d.min(axis=1)
    return LegReport(dmin, closest, tuple(pairs), float(threshold), skeleton.unit, dmin < threshold)


# -- abnormal rotations -------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class RotationReport:
    """Per rotation channel (columns, labelled by ``labels`` = (joint, channel)) and frame.

    Held: the counts and the flagged frames, which the summary reads; the (frames, K) arrays
    below are computed from the motion when first asked (a long trial's would be ~0.7 KB a
    frame that no summary reads), in the blocks of frames the counts were taken in.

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
    joints: tuple[str, ...]
    jump_deg: float
    flagged: np.ndarray  # (frames,) a jump that is not a 360-degree wrap: an abnormal rotation
    counts: dict[str, np.ndarray]  # ARRAYS name -> (K,) samples per channel
    _rotations: _Rotations  # what the arrays are computed from

    @functools.cached_property
    def _arrays(self) -> dict[str, np.ndarray]:
        return self._rotations.arrays()

    step_deg = property(lambda self: self._arrays["step_deg"])
    jumps = property(lambda self: self._arrays["jumps"])
    wraps = property(lambda self: self._arrays["wraps"])
    representation = property(lambda self: self._arrays["representation"])
    out_of_limits = property(lambda self: self._arrays["out_of_limits"])
    orientation_step_deg = property(lambda self: self._arrays["orientation_step_deg"])

    @property
    def real_jumps(self) -> np.ndarray:
        """(frames, K) jumps that are not a 360-degree wrap."""
        return self.jumps & ~self.wraps

    @property
    def n_frames(self) -> int:
        return int(self.flagged.shape[0])

    @property
    def n_frames_flagged(self) -> int:
        return int(self.flagged.sum())

    @property
    def n_jumps(self) -> int:
        return int(self.counts["jumps"].sum())

    @property
    def n_real_jumps(self) -> int:
        return int(self.counts["real_jumps"].sum())

    @property
    def n_wraps(self) -> int:
        return int(self.counts["wraps"].sum())

    @property
    def n_out_of_limits(self) -> int:
        return int(self.counts["out_of_limits"].sum())

    def frames(self) -> np.ndarray:
        return np.flatnonzero(self.flagged)

    def per_channel(self) -> dict[tuple[str, str], dict[str, int]]:
        """Counts per (joint, channel), only channels with something to report."""
        out = {}
        for k, lab in enumerate(self.labels):
            c = {name: int(self.counts[name][k])
                 for name in ("jumps", "wraps", "representation", "out_of_limits")}  # fmt: skip
            if any(c.values()):
                out[lab] = c
        return out

    def describe(self) -> str:
        worst = sorted(self.per_channel().items(), key=lambda kv: -kv[1]["jumps"])
        top = f"; most: {worst[0][0][0]} {worst[0][0][1]}" if worst and worst[0][1]["jumps"] else ""
        return (
            f"rotations: {self.n_frames_flagged}/{self.n_frames} frames with a jump; "
            f"{self.n_jumps} jumps > {self.jump_deg:g} deg ({self.n_wraps} 360-degree wraps, "
            f"{int(self.counts['representation'].sum())} with no real turn); "
            f"{self.n_out_of_limits} samples outside limits{top}"
        )


FRAME_BLOCK = 4096  # frames a block when a whole-trial figure needs (frames, 3, 3) temporaries
LEG_BLOCK = 1024  # frames a block of the legs' forward kinematics (~20 KB of temporaries a frame)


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
    The report holds ``channels`` (not a copy) to compute its per-frame arrays when asked.
    """
    q = np.asarray(channels)
    if q.ndim != 2 or q.shape[1] != skeleton.n_channels:
        raise IkfitError(
            f"motion must be (frames, {skeleton.n_channels} channels), got {np.shape(channels)}"
        )
    if not jump_deg > 0:
        raise IkfitError(f"jump_deg must be positive, got {jump_deg}")
    rot = _Rotations.build(skeleton, q, float(jump_deg), limits)
    counts = {name: np.zeros(len(rot.cols), dtype=np.int64) for name in COUNTED}
    flagged = np.zeros(q.shape[0], dtype=bool)
    for start, stop, block in rot.blocks():
        for name in COUNTED:
            counts[name] += block[name].sum(axis=0)
        flagged[start:stop] = block["real_jumps"].any(axis=1)
    return RotationReport(rot.labels, rot.joints, float(jump_deg), flagged, counts, rot)


ARRAYS = ("step_deg", "jumps", "wraps", "representation", "out_of_limits",
          "orientation_step_deg")  # fmt: skip
COUNTED = ("jumps", "wraps", "representation", "out_of_limits", "real_jumps")


@dataclasses.dataclass(frozen=True, eq=False)
class _Rotations:
    """A motion's rotation channels, judged a block of frames at a time (``blocks``): the one
    pass that both the report's counts and its arrays (``arrays``) come from."""

    q: np.ndarray  # (frames, channels) the motion, any float dtype (judged in float64)
    cols: list[int]  # the rotation channels' columns
    labels: tuple[tuple[str, str], ...]
    joints: tuple[str, ...]
    joint_cols: list[tuple[list[int], str]]  # each joint's rotation columns and Euler order
    col_joint: np.ndarray  # (K,) each rotation channel's joint (index into joints)
    bounds: list[tuple[int, float, float]]  # (k, lo, hi) limits of rotation channel k
    jump_deg: float

    @staticmethod
    def build(skeleton: Skeleton, q: np.ndarray, jump_deg: float, limits) -> _Rotations:
        all_labels = skeleton.channel_labels()
        cols = [k for k, (_, c) in enumerate(all_labels) if is_rotation(c)]
        labels = tuple(all_labels[k] for k in cols)
        joints, joint_cols = [], []
        col_joint = np.zeros(len(cols), dtype=int)
        for i, name in enumerate(skeleton.names):
            rchans = [c for c in skeleton.channels[i] if is_rotation(c)]
            if rchans:
                ks = [labels.index((name, c)) for c in rchans]
                col_joint[ks] = len(joints)
                joints.append(name)
                joint_cols.append(([cols[k] for k in ks], "".join(c[0] for c in rchans)))
        bounds = []
        for joint, chans in (limits or {}).items():
            skeleton.index(joint)  # unknown joint: an error that names it
            for chan, bound in chans.items():
                if (joint, chan) not in labels:
                    raise IkfitError(f"limits: joint {joint!r} has no rotation channel {chan!r}")
                lo, hi = (float(x) for x in bound)
                if not lo <= hi:
                    raise IkfitError(f"limits: {joint} {chan}: lower bound {lo} above upper {hi}")
                bounds.append((labels.index((joint, chan)), lo, hi))
        return _Rotations(q, cols, labels, tuple(joints), joint_cols, col_joint, bounds,
                          jump_deg)  # fmt: skip

    def blocks(self):
        """(start, stop, {name: (stop - start, K or joints) array}) for frames start:stop, in
        blocks of FRAME_BLOCK (bounded temporaries on long trials); frame 0 steps by 0."""
        n, jump = self.q.shape[0], self.jump_deg
        for start in range(0, n, FRAME_BLOCK):
            stop = min(n, start + FRAME_BLOCK)
            lo = max(start - 1, 0)  # the frame before the block, for its first step
            skip = 1 - (start - lo)  # frame 0 has no step: its row stays 0
            q = np.asarray(self.q[lo:stop], dtype=float)
            d = np.zeros((stop - start, len(self.cols)))
            d[skip:] = np.diff(q[:, self.cols], axis=0)
            jumps = np.abs(d) > jump
            wrapped = d - 360.0 * np.round(d / 360.0)
            wraps = jumps & (np.abs(d) > 180.0) & (np.abs(wrapped) <= jump)
            ostep = np.zeros((stop - start, len(self.joints)))
            for j, (qcols, order) in enumerate(self.joint_cols):
                mats = euler_to_matrix_np(q[:, qcols], order)
                rel = np.swapaxes(mats[:-1], -1, -2) @ mats[1:]
                ostep[skip:, j] = _rotation_angle_deg(rel)
            out = np.zeros_like(jumps)
            for k, a, b in self.bounds:
                v = q[start - lo :, self.cols[k]]
                out[:, k] = (v < a) | (v > b)
            yield start, stop, {
                "step_deg": d.astype(np.float32), "jumps": jumps, "wraps": wraps,
                "representation": jumps & (ostep[:, self.col_joint] <= jump),
                "out_of_limits": out, "orientation_step_deg": ostep,
                "real_jumps": jumps & ~wraps,
            }  # fmt: skip

    def arrays(self) -> dict[str, np.ndarray]:
        """The report's (frames, ...) arrays, ARRAYS, filled block by block."""
        n, k, j = self.q.shape[0], len(self.cols), len(self.joints)
        full = {name: np.zeros((n, k), dtype=bool) for name in ARRAYS}
        full["step_deg"] = np.zeros((n, k), dtype=np.float32)
        full["orientation_step_deg"] = np.zeros((n, j))
        for start, stop, block in self.blocks():
            for name in ARRAYS:
                full[name][start:stop] = block[name]
        return full
