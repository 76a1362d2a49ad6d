"""Cleaning marker trajectories before a fit: jumps, swapped labels, gaps (numpy only).

Positions are ``(frames, markers, 3)`` in ``unit`` (default mm), NaN where a marker is missing,
as :class:`ikfit._markers.MarkerData` holds them. Flags are ``(frames, markers)`` bool;
:func:`mask_flagged` turns flagged samples into gaps, which the fitter gives zero weight.

- :func:`detect_jumps`: bursts of one to three frames where a marker leaves its smooth path
  (an acceleration gate, judged from both sides so the good neighbours of a bad sample pass),
  and leaves it relative to its partner too, the marker whose offset from it accelerates least
  (:func:`rigid_partners`), so that a fast real motion, which moves the partner with it, is not
  taken for a jump.
- :func:`detect_swaps`: two markers that trade labels for a stretch of frames (left/right pairs
  by name, each marker's nearest neighbour, and any two seen to trade places in a frame), found
  by tracking the pair with a constant-velocity prediction and asking, frame by frame, which
  labelling the motion supports.
- :func:`gap_report`: per marker, the share of frames seen and every gap (start, length).
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Sequence

import numpy as np

from ._errors import IkfitError
from ._markers import float_array
from ._units import unit_scale
from .io._labels import side_and_stem

__all__ = [
    "ACCEL_GATE",
    "MAD_K",
    "GapReport",
    "Swap",
    "apply_swaps",
    "candidate_pairs",
    "detect_jumps",
    "detect_swaps",
    "gap_report",
    "mask_flagged",
    "gap_labels",
    "returning_pairs",
    "rigid_partners",
    "trading_pairs",
]

ACCEL_GATE = 100.0
"""Default absolute acceleration gate, m/s^2 (about 10 g).

Marker accelerations in walking stay well below it: in the shared captures (50-100 frames/s,
raw) the largest one-sided second difference of any marker is 40-50 m/s^2 apart from two
samples that are plain tracking glitches, and the synthetic demo's fastest marker (a toe)
reaches 73 m/s^2. A one-frame jump of ``h`` reads as ``h * rate**2``: 40 mm is 144 m/s^2 at
60 frames/s and 400 m/s^2 at 100, so the gate catches jumps of 28 mm at 60 frames/s, 10 mm at
100 and smaller at higher rates, where the noise term below takes over.
"""

RELATIVE_GATE = 0.5
"""The relative test's gate, as a share of ``accel_gate``: a marker's offset from its partner
carries none of the segment's own acceleration, only its turning, so a glitch stands out there
against less; the partner's own noise takes some of it (the Vicon Nexus walk's RTOE kink of
9 mm at 100 frames/s, 120 m/s^2 on its own track, reads 81 m/s^2 from RVMH)."""

MAD_K = 6.0
"""The gate is also at least ``MAD_K`` robust standard deviations (1.4826 x the median absolute
deviation) of the marker's own second differences: at high frame rates measurement noise
dominates them (noise sigma gives ``sqrt(6) sigma rate**2``: 1 mm at 200 frames/s is already
~100 m/s^2), and a fixed gate would flag noise."""


def _check_positions(positions) -> np.ndarray:
    """The positions as an array, float32 kept (not copied: a long trial's prepared markers
    are float32); what judges them converts each block it takes to float64."""
    p = float_array(positions)
    if p.ndim != 3 or p.shape[2] != 3:
        raise IkfitError(f"positions must be (frames, markers, 3), got {p.shape}")
    return p


def _check_rate(rate: float) -> float:
    if not (np.isfinite(rate) and rate > 0):
        raise IkfitError(f"frame rate must be positive, got {rate}")
    return float(rate)


def mask_flagged(positions: np.ndarray, flags: np.ndarray) -> np.ndarray:
    """A copy of ``positions`` with the flagged samples ``(frames, markers)`` set to NaN."""
    p = _check_positions(positions).copy()
    f = np.asarray(flags, dtype=bool)
    if f.shape != p.shape[:2]:
        raise IkfitError(f"flags must be (frames, markers) = {p.shape[:2]}, got {f.shape}")
    p[f] = np.nan
    return p


# -- jumps --------------------------------------------------------------------------------------


SIGMA_FRAMES = 20_000  # second differences, evenly spread, that a track's scales are taken on


def _robust_sigma(d2: np.ndarray) -> np.ndarray:
    """Per marker: RMS over x, y, z of 1.4826 x MAD of the second differences (NaN ignored)."""
    with np.errstate(invalid="ignore"), _quiet():
        med = _nanmedian0(d2)
        mad = _nanmedian0(np.abs(d2 - med)) * 1.4826
        return np.sqrt(np.nanmean(mad**2, axis=-1))


def _nanquantile0(x: np.ndarray, q: float) -> np.ndarray:
    """The ``q`` quantile along axis 0, NaN ignored (the sample at rank ``round(q (n - 1))``)."""
    s = np.sort(x, axis=0)  # NaN last
    n = np.isfinite(x).sum(axis=0)
    at = np.round(q * np.maximum(n - 1, 0)).astype(int)
    return np.where(n > 0, np.take_along_axis(s, at[None], axis=0)[0], np.nan)


def _nanmedian0(x: np.ndarray) -> np.ndarray:
    """``np.nanmedian(x, axis=0)`` in one sort (numpy's goes column by column in Python for a
    long axis: 0.3 s of a 40,000-frame trial's cleaning)."""
    s = np.sort(x, axis=0)  # NaN last
    n = np.isfinite(x).sum(axis=0)
    lo = np.take_along_axis(s, np.maximum((n - 1) // 2, 0)[None], axis=0)[0]
    hi = np.take_along_axis(s, np.maximum(n // 2, 0)[None], axis=0)[0]
    return np.where(n > 0, 0.5 * (lo + hi), np.nan)


class _quiet:
    """Silence numpy's all-NaN-slice warnings (a marker never seen has no statistics)."""

    def __enter__(self):
        import warnings

        self._w = warnings.catch_warnings()
        self._w.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc):
        self._w.__exit__(*exc)


def detect_jumps(
    positions: np.ndarray,
    rate: float,
    *,
    unit: str = "mm",
    accel_gate: float = ACCEL_GATE,
    mad_k: float = MAD_K,
    max_iter: int = 10,
) -> np.ndarray:
    """(frames, markers) True where a sample jumps off the marker's smooth path.

    A sample ``p[t]`` is judged by its linear extrapolation from the two samples before it,
    ``p[t] - 2 p[t-1] + p[t-2]``, and from the two after it, ``p[t] - 2 p[t+1] + p[t+2]``, both
    times ``rate**2`` (an acceleration). It is flagged when both exceed the gate
    ``max(accel_gate, mad_k x sigma)`` (m/s^2; sigma: see ``MAD_K``): the bad sample spoils one
    side only of each good neighbour, so they pass. Then, with the flagged samples left out, a
    sample whose one side ran through a flagged one is judged by its other side alone, until
    nothing changes: bursts of up to three bad frames are flagged whole. Longer displaced
    stretches (a marker offset for many frames, swapped labels) are not jumps; see
    :func:`detect_swaps`. Samples with no two valid neighbours on either side (the first and last
    two of each run) are not judged.

    A marker with a partner (:func:`rigid_partners`: the marker whose offset from it accelerates
    least, on the same segment where there is one) is judged twice, and a sample is flagged
    only where both tests flag it: on its own track, and on its offset from the partner,
    ``p[t] - p_partner[t]``, whose gate is ``RELATIVE_GATE`` of ``accel_gate``. A glitch moves
    one marker, so it shows in full on both; a fast real motion -- a sprinter's foot, a kick --
    moves the segment, and its markers with it, so their offset barely accelerates. The noise
    part of both gates (``MAD_K``) is taken from the offset's track: the pair's noise without
    the segment's motion, which on a fast marker's own track raised the gate until a 40 mm jump
    hid in it. Judged on its own track alone, the 100 m/s^2 gate removed 2-3 % of a fast
    motion's samples (the CMU walk low-passed at 6 Hz and played twice as fast at 60 frames/s,
    foot accelerations to ~600 m/s^2), and the fit lost the feet between them
    (benchmarks/README.md, "A fast motion is not a jump"). Where the partner is not seen, where
    its offset is no steadier than the marker's own track (a wrist whose least accelerating
    offset is to the pelvis), or where a marker has none, its own track decides, with its own
    noise gate, as before.
    """
    p = _check_positions(positions)
    rate = _check_rate(rate)
    to_ms2 = unit_scale(unit, "m") * rate**2
    flags = np.zeros(p.shape[:2], dtype=bool)
    if p.shape[0] < 5:
        return flags
    # Each marker is judged on its own tracks: a few at a time, so that a long trial's
    # temporaries (a dozen arrays the size of the positions) stay the size of a short one's.
    step = max(1, JUMP_BLOCK // p.shape[0])
    partner = rigid_partners(p)
    for k in range(0, p.shape[1], step):
        own = np.asarray(p[:, k : k + step], dtype=float)
        mate = partner[k : k + step]
        rel = own - np.asarray(p[:, np.maximum(mate, 0)], dtype=float)
        (noise, fast), (own_noise, own_fast) = _scales(rel, to_ms2), _scales(own, to_ms2)
        # a partner whose offset moves as fast as the marker itself tells nothing about it
        rel[:, (mate < 0) | ~(fast < own_fast)] = np.nan
        judged = _judged(rel)
        # the noise gates: the pair's noise where lower, not the segment's motion
        gate = np.maximum(accel_gate, mad_k * np.minimum(noise, own_noise))
        gate_rel = np.maximum(RELATIVE_GATE * accel_gate, mad_k * noise)
        out = _jumps_of(own, to_ms2, gate, max_iter) & judged
        cols = np.flatnonzero(out.any(axis=0))  # the offset judged only where the track jumps
        if cols.size:
            out[:, cols] &= _jumps_of(rel[:, cols], to_ms2, gate_rel[cols], max_iter)
        # where the partner is not seen, or tells nothing, the marker's own test decides
        alone = np.flatnonzero((_judged(own) & ~judged).any(axis=0))
        if alone.size:
            gate = np.maximum(accel_gate, mad_k * own_noise[alone])
            out[:, alone] |= ~judged[:, alone] & _jumps_of(own[:, alone], to_ms2, gate, max_iter)
        flags[:, k : k + step] = out
    return flags


JUMP_BLOCK = 1 << 18  # samples (frames x markers) detect_jumps judges at once
PARTNER_FRAMES = 2000  # frames, spread over the trial, that choose each marker's partner


def _window_second_differences(p: np.ndarray) -> np.ndarray:
    """``(samples, markers, 3)`` the second differences of the markers in windows of 50
    consecutive frames spread over the trial, up to ``PARTNER_FRAMES`` frames in all (NaN
    where a marker is unseen): a trial's motion sampled without a trial-sized copy."""
    n = p.shape[0]
    win = min(n, 50)
    count = max(1, min(PARTNER_FRAMES, n) // max(win, 1))
    starts = np.unique(np.linspace(0, n - win, count).astype(int))
    return np.concatenate([np.diff(np.asarray(p[a : a + win], float), 2, axis=0) for a in starts])


def rigid_partners(positions: np.ndarray) -> np.ndarray:
    """``(markers,)`` each marker's partner for :func:`detect_jumps`: the other marker whose
    offset from it accelerates least -- the 90th percentile of the second differences of
    ``p_m - p_k`` over up to ``PARTNER_FRAMES`` frames (windows of 50 consecutive frames spread
    over the trial) where both are seen: a marker on the same segment where there is one (one
    of its cluster's; a metatarsal marker for the Vicon Nexus walk's RTOE), else one across a
    joint. -1 where no other marker is seen with it in at least half of its frames there."""
    p = _check_positions(positions)
    d2 = _window_second_differences(p)
    seen = np.isfinite(d2).all(axis=-1)
    out = np.full(p.shape[1], -1)
    for m in range(p.shape[1]):
        both = seen & seen[:, m : m + 1]
        a = np.where(both, np.linalg.norm(d2 - d2[:, m : m + 1], axis=-1), np.nan)
        with np.errstate(invalid="ignore"):
            score = _nanquantile0(a, 0.9)
        score[m] = np.nan
        score[both.sum(axis=0) < max(1, 0.5 * seen[:, m].sum())] = np.nan
        if np.isfinite(score).any():
            out[m] = int(np.nanargmin(score))
    return out


def _judged(p: np.ndarray) -> np.ndarray:
    """(frames, markers) where :func:`_jumps_of` can judge a sample: seen, with two seen
    samples before it or after it."""
    ok = np.isfinite(p).all(axis=-1)
    before = np.zeros_like(ok)
    after = np.zeros_like(ok)
    before[2:] = ok[1:-1] & ok[:-2]
    after[:-2] = ok[1:-1] & ok[2:]
    return ok & (before | after)


def _scales(p: np.ndarray, to_ms2: float) -> tuple[np.ndarray, np.ndarray]:
    """(markers,) twice: the robust noise scale of each track's second differences
    (``_robust_sigma``) and the 90th percentile of their length (how fast the track moves),
    m/s^2, on at most ``SIGMA_FRAMES`` of them; 0 where the track is never seen."""
    at = np.arange(0, max(p.shape[0] - 2, 0), max(1, -(-(p.shape[0] - 2) // SIGMA_FRAMES)))
    d2 = (p[at + 2] - 2 * p[at + 1] + p[at]) * to_ms2
    with np.errstate(invalid="ignore"):
        fast = _nanquantile0(np.linalg.norm(d2, axis=-1), 0.9)
    return np.nan_to_num(_robust_sigma(d2), nan=0.0), np.nan_to_num(fast, nan=0.0)


def _jumps_of(p: np.ndarray, to_ms2: float, gate: np.ndarray, max_iter: int) -> np.ndarray:
    """``detect_jumps``'s test for the ``(frames, markers, 3)`` float64 tracks of a few markers,
    each against its own ``gate`` (m/s^2)."""
    flags = np.zeros(p.shape[:2], dtype=bool)
    seen = np.isfinite(p).all(axis=2)
    for _ in range(max_iter):
        q = np.where(flags[..., None], np.nan, p)
        ok = seen & ~flags
        past = np.full(flags.shape, np.nan)
        fut = np.full(flags.shape, np.nan)
        past[2:] = np.linalg.norm(q[2:] - 2 * q[1:-1] + q[:-2], axis=-1) * to_ms2
        fut[:-2] = np.linalg.norm(q[:-2] - 2 * q[1:-1] + q[2:], axis=-1) * to_ms2
        blocked_past = np.zeros_like(flags)
        blocked_fut = np.zeros_like(flags)
        blocked_past[2:] = flags[1:-1] | flags[:-2]
        blocked_fut[:-2] = flags[1:-1] | flags[2:]
        has_p, has_f = np.isfinite(past), np.isfinite(fut)
        score = np.where(
            has_p & has_f,
            np.fmin(past, fut),
            np.where(has_p & blocked_fut, past, np.where(has_f & blocked_past, fut, np.nan)),
        )
        with np.errstate(invalid="ignore"):
            new = ok & (score > gate[None, :])
        if not new.any():
            break
        flags |= new
    return flags


# -- swaps --------------------------------------------------------------------------------------


SWAP_WINDOW = 256  # frames judged at once by detect_swaps (any length gives the same swaps)


@dataclasses.dataclass(frozen=True)
class Swap:
    """Markers ``a`` and ``b`` carry each other's labels in frames ``start`` to ``stop - 1``."""

    a: str
    b: str
    start: int
    stop: int

    @property
    def frames(self) -> range:
        return range(self.start, self.stop)


def candidate_pairs(
    names: Sequence[str], positions: np.ndarray | None = None, *, first_frames: int = 10
) -> list[tuple[int, int]]:
    """Index pairs ``(i, j)``, ``i < j``, that could swap: left/right twins by name (``LKNE`` /
    ``RKNE``, ``L.Knee`` / ``R.Knee``, ``Left Knee`` / ``Right Knee``) and, when ``positions`` are
    given, each marker with its nearest neighbour (median distance over the first
    ``first_frames`` frames where both are seen)."""
    names = list(names)
    pairs: set[tuple[int, int]] = set()
    sides = [side_and_stem(n) for n in names]
    by_stem: dict[str, dict[str, int]] = {}
    for k, (side, stem) in enumerate(sides):
        if side is not None and stem:
            by_stem.setdefault(stem, {})[side] = k
    for twins in by_stem.values():
        if len(twins) == 2:
            pairs.add(tuple(sorted(twins.values())))
    if positions is not None:
        p = _check_positions(positions)
        m = p.shape[1]
        seen = np.isfinite(p).all(axis=2).T  # (markers, frames), once for every pair
        dist = np.full((m, m), np.inf)
        for i in range(m):
            for j in range(i + 1, m):
                idx = np.flatnonzero(seen[i] & seen[j])[:first_frames]
                if idx.size:
                    pi, pj = np.asarray(p[idx, i], float), np.asarray(p[idx, j], float)
                    d = np.median(np.linalg.norm(pi - pj, axis=-1))
                    dist[i, j] = dist[j, i] = d
        for i in range(m):
            j = int(np.argmin(dist[i]))
            if np.isfinite(dist[i, j]):
                pairs.add((min(i, j), max(i, j)))
    return sorted(pairs)


TRADERS_MAX = 12  # markers leaving their paths in one frame beyond which no pair is tried
TRADE_NOISE_K = 8.0  # a trade's miss, at least this many times the marker's median miss
TRADE_CONFIRM = 3  # frames after a trade that must hold it too (a glitch of 1-3 frames returns)


def trading_pairs(positions: np.ndarray, margin: float, ratio: float = 0.5) -> set[tuple[int, int]]:
    """Index pairs ``(i, j)``, ``i < j``, that trade places in some frame ``t``, as
    :func:`detect_swaps`' test has it on the labels as read (both markers miss their
    constant-velocity predictions, each lands nearer the other's, and exchanging the two cuts
    the summed miss to less than ``ratio`` of it and by more than ``margin``), and stay traded in
    the ``TRADE_CONFIRM`` frames after it: each marker there nearer the other's path, carried on
    from before ``t``, than its own. Two markers on different segments far apart (``LKNE`` and
    ``LANK`` in a labelling error) are neither twins by name nor nearest neighbours, and are
    found here; two markers that glitch in the same frame return to their paths, and are not.
    Frames where more than ``TRADERS_MAX`` markers leave their paths (the whole capture moved)
    are not tried. A window of frames at a time: no trial-sized copy."""
    p = _check_positions(positions)
    n = p.shape[0]
    out: set[tuple[int, int]] = set()
    for t0 in range(2, n - TRADE_CONFIRM, SWAP_WINDOW):
        t1 = min(n - TRADE_CONFIRM, t0 + SWAP_WINDOW)
        h = np.asarray(p[t0 - 2 : t1 + TRADE_CONFIRM], float)
        v = h[1:] - h[:-1]
        pred, now = h[1 : t1 - t0 + 1] + v[: t1 - t0], h[2 : t1 - t0 + 2]
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a marker unseen in the window
            miss = np.linalg.norm(now - pred, axis=-1)
            # off its path beyond the motion's margin and far beyond its own noise (a marker's
            # median miss in the window: 1 mm of noise misses by ~2.4 mm, every frame, at 240 Hz)
            # (unseen samples as inf: a marker seen in less than half the window is not tried)
            usual = np.median(np.where(np.isfinite(miss), miss, np.inf), axis=0)
            off = (miss > 0.5 * margin) & (miss > TRADE_NOISE_K * usual)
        count = off.sum(axis=1)
        for r in np.flatnonzero((count >= 2) & (count <= TRADERS_MAX)):
            k = np.flatnonzero(off[r])
            # cross[x, y]: marker y's position against marker x's prediction (y under x's label)
            cross = np.linalg.norm(now[r, k][None, :] - pred[r, k][:, None], axis=-1)
            e = miss[r, k]
            # the paths carried on from before the trade, and the markers, in the frames after
            steps = np.arange(2, TRADE_CONFIRM + 2)[:, None, None]
            path = h[r + 1, k][None] + steps * v[r, k][None]
            later = h[r + 3 : r + 3 + TRADE_CONFIRM, k]
            for x in range(k.size):
                for y in range(x + 1, k.size):
                    fx, fy, keep = cross[x, y], cross[y, x], e[x] + e[y]
                    if not (fx < e[x] and fy < e[y] and fx + fy < ratio * keep
                            and keep - (fx + fy) > margin):  # fmt: skip
                        continue
                    own = np.linalg.norm(later[:, [x, y]] - path[:, [x, y]], axis=-1)
                    other = np.linalg.norm(later[:, [y, x]] - path[:, [x, y]], axis=-1)
                    if (other < own).all():  # NaN (a marker unseen there): not confirmed
                        out.add((int(k[x]), int(k[y])))
    return out


MATE_FRAMES = 500  # frames, spread over the trial, that choose each marker's mates
MATES = 3  # markers a marker's distances to judge a trade across a gap
MATE_SPREAD_MM = 15.0  # a mate's distance to the marker varies less than this (sd) over the trial
GAP_TRADE_MM = 20.0  # a trade across a gap cuts the mates' distance change by more than this


def returning_pairs(positions: np.ndarray) -> set[tuple[int, int]]:
    """Index pairs ``(i, j)``, ``i < j``, that come back from a gap in the same frame (both
    unseen in the two frames before, both seen in it; not in frames where more than
    ``TRADERS_MAX`` markers come back): where a tracker that lost two markers may name them
    crossed, whichever segments they are on. A window of frames at a time."""
    p = _check_positions(positions)
    n = p.shape[0]
    out: set[tuple[int, int]] = set()
    for t0 in range(2, n, SWAP_WINDOW):
        seen = np.isfinite(np.asarray(p[t0 - 2 : min(n, t0 + SWAP_WINDOW)])).all(axis=-1)
        back = seen[2:] & ~seen[1:-1] & ~seen[:-2]
        count = back.sum(axis=1)
        for r in np.flatnonzero((count >= 2) & (count <= TRADERS_MAX)):
            k = np.flatnonzero(back[r]).tolist()
            out.update((a, b) for x, a in enumerate(k) for b in k[x + 1 :])
    return out


def _distance_spread(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(markers, markers)`` twice: the spread of each two markers' distance over up to
    ``MATE_FRAMES`` frames spread over the trial, robustly (the interquartile range / 1.35, a
    standard deviation where the distances are normal: a stretch of swapped labels in a quarter
    of the frames does not move it; inf where seen together in fewer than 10 of them), small for
    two markers on one segment whatever it does; and its median."""
    n = p.shape[0]
    idx = np.unique(np.linspace(0, n - 1, min(n, MATE_FRAMES)).astype(int))
    q = np.asarray(p[idx], float)
    d = np.linalg.norm(q[:, :, None] - q[:, None, :], axis=-1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # two markers never seen together
        lo, hi = np.nanpercentile(d, [25, 75], axis=0)
        usual = np.nanmedian(d, axis=0)
    sd = (hi - lo) / 1.35
    sd[(np.isfinite(d).sum(axis=0) < 10) | ~np.isfinite(sd)] = np.inf
    np.fill_diagonal(sd, np.inf)
    return sd, usual


class _Mates:
    """Each marker's ``MATES`` mates: the other markers whose distance to it varies least over
    the trial (robustly, under ``MATE_SPREAD_MM``: markers on its segment, whatever it does),
    and the labelling of a pair judged by them at given frames (``judge``)."""

    def __init__(self, p: np.ndarray, unit: str, ratio: float):
        self.p, self.to_mm, self.ratio = p, unit_scale(unit, "mm"), ratio
        spread, self.usual = _distance_spread(p)
        self.spread = spread * self.to_mm

    def of(self, i: int, j: int) -> tuple[np.ndarray, np.ndarray] | None:
        """(i's mates, j's mates), neither of them i or j; None where one has none."""
        mates = []
        for a, b in ((i, j), (j, i)):
            order = [k for k in np.argsort(self.spread[a])
                     if k not in (a, b) and self.spread[a, k] < MATE_SPREAD_MM]  # fmt: skip
            mates.append(np.array(order[:MATES], int))
        return (mates[0], mates[1]) if mates[0].size and mates[1].size else None

    def judge(self, i: int, j: int, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(swapped, as read), each ``(frames,)`` bool, neither where not judged: how far each
        marker's distances to its mates are from their usual (median) values, as read and with
        the two exchanged; a labelling holds where the other misses by less than ``ratio`` of it
        and by more than ``GAP_TRADE_MM``."""
        read, other = self.misses(i, j, frames)
        with np.errstate(invalid="ignore"):
            swapped = (other < self.ratio * read) & (read - other > GAP_TRADE_MM)
            as_read = (read < self.ratio * other) & (other - read > GAP_TRADE_MM)
        return swapped, as_read

    def misses(self, i: int, j: int, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(as read, exchanged), each ``(frames,)`` mm: how far the two markers' distances to
        their mates are from the usual ones (a mean over its mates, the steadiest weighted most),
        summed over the two (NaN where not judged)."""
        mates = self.of(i, j)
        if mates is None or not len(frames):
            return np.full(len(frames), np.nan), np.full(len(frames), np.nan)
        mi_, mj_ = mates
        q = np.asarray(self.p[frames[:, None], np.r_[i, j, mi_, mj_][None, :]], float)
        qi, qj, mi, mj = q[:, :1], q[:, 1:2], q[:, 2 : 2 + mi_.size], q[:, 2 + mi_.size :]

        def miss(x, m, k, ks):  # (frames,) how far x's distances to m are from k's usual ones,
            # weighted by the mates' steadiness (1 / spread**2, the spread at least 1 mm)
            off = abs(np.linalg.norm(x - m, axis=-1) - self.usual[k, ks]) * self.to_mm
            w = np.where(np.isfinite(off), 1.0 / np.maximum(self.spread[k, ks], 1.0) ** 2, 0.0)
            return np.nansum(off * w, axis=1) / w.sum(axis=1)

        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # mates unseen: no judgement
            read = miss(qi, mi, i, mi_) + miss(qj, mj, j, mj_)
            other = miss(qj, mi, i, mi_) + miss(qi, mj, j, mj_)
        return read, other


def _seen(p: np.ndarray) -> np.ndarray:
    """``(frames, markers)`` bool, a block of frames at a time."""
    seen = np.zeros(p.shape[:2], bool)
    step = SWAP_WINDOW * 16
    for a in range(0, p.shape[0], step):
        seen[a : a + step] = np.isfinite(np.asarray(p[a : a + step])).all(axis=-1)
    return seen


def gap_labels(positions: np.ndarray, idx_pairs: Sequence[tuple[int, int]], *, unit: str = "mm",
               ratio: float = 0.5, margin: float | None = None, mates: _Mates | None = None,
               seen: np.ndarray | None = None) -> dict[tuple[int, int], tuple[np.ndarray, np.ndarray]]:  # fmt: skip
    """For each pair, ``(frames, codes)`` at each frame where both are seen, not both in the two
    frames before, and each in some frame before (they come back from a gap: a tracker that
    loses two markers and names them crossed when they return makes the commonest labelling
    error), where :func:`detect_swaps`' constant-velocity test cannot judge. Judged first, where
    each marker's last two frames seen are adjacent, by its path carried across the gap at that
    velocity, with room for what the path may miss by over a gap of ``g`` frames: the lesser of
    ``g**2 / 2`` times ``margin`` (:func:`detect_swaps`' for one frame, at the jump gate) and
    ``PATH_SAFETY`` times what the two markers' wobble (``_path_wobble``) says, so it judges
    short gaps only: ``TRADED`` or ``KEPT``, against the labelling in force before the gap; else by their mates (``_Mates.judge``: a distance does not change as the
    segment turns, so a gap of any length is judged): ``SWAPPED`` or ``AS_READ``, whatever came
    before; ``NOT_JUDGED`` where neither judges."""
    p = _check_positions(positions)
    n = p.shape[0]
    mates = _Mates(p, unit, ratio) if mates is None else mates
    seen = _seen(p) if seen is None else seen
    frames = np.arange(n)

    def last_seen(k):  # the last frame before each frame where marker k is seen (-1: none)
        last = np.maximum.accumulate(np.where(seen[:, k], frames, -1))
        return np.concatenate([[-1], last[:-1]])

    wobble = _path_wobble(p) if margin is not None else None
    out: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
    for i, j in idx_pairs:
        both = seen[:, i] & seen[:, j]
        history = np.ones(n, bool)  # the first two frames: the tracker's start, not judged here
        history[2:] = both[1:-1] & both[:-2]
        t = np.flatnonzero(both & ~history)
        t = t[t > max(np.argmax(seen[:, i]), np.argmax(seen[:, j]))]  # back: each seen before
        if not t.size:
            continue
        swapped, as_read = mates.judge(i, j, t)
        code = np.where(swapped, SWAPPED, np.where(as_read, AS_READ, NOT_JUDGED))
        if margin is not None:
            (pi, gi), (pj, gj) = (_carried(p, k, t, last_seen(k)) for k in (i, j))
            now = np.asarray(p[t[:, None], np.array([[i, j]])], float)
            ei, ej = _dist(now[:, 0], pi), _dist(now[:, 1], pj)  # each on its own path
            fi, fj = _dist(now[:, 1], pi), _dist(now[:, 0], pj)  # each on the other's
            g = np.maximum(gi, gj)
            room = np.minimum(0.5 * g**2 * margin,
                              PATH_SAFETY * (g + 0.5 * g**2) * (wobble[i] + wobble[j]))  # fmt: skip
            with np.errstate(invalid="ignore"):  # NaN: a marker without a path, not judged
                traded = (fi < ei) & (fj < ej) & (fi + fj < ratio * (ei + ej)) \
                    & (ei + ej - fi - fj > room)  # fmt: skip
                kept = (ei < fi) & (ej < fj) & (ei + ej < ratio * (fi + fj)) \
                    & (fi + fj - ei - ej > room)  # fmt: skip
            code = np.where(traded, TRADED, np.where(kept, KEPT, code))
        out[(i, j)] = (t, code)
    return out


NOT_JUDGED, AS_READ, SWAPPED, KEPT, TRADED = -1, 0, 1, 2, 3  # gap_labels' codes
def _dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.linalg.norm(a - b, axis=-1)


PATH_SAFETY = 3.0  # a path carried over a gap misses by up to this times what its wobble says


def _path_wobble(p: np.ndarray) -> np.ndarray:
    """``(markers,)`` the 95th percentile of each marker's one-frame constant-velocity miss, in
    ``p``'s unit, over up to ``PARTNER_FRAMES`` frames in windows spread over the trial (inf
    where never judged): what its noise and acceleration make a path carried ``g`` frames miss
    by, times about ``g + g**2 / 2`` (the velocity's error grows with ``g``, the acceleration's
    with its square)."""
    miss = np.linalg.norm(_window_second_differences(p), axis=-1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a marker never seen three in a row
        out = np.nanpercentile(miss, 95, axis=0) if miss.size else np.full(p.shape[1], np.inf)
    return np.where(np.isfinite(out), out, np.inf)


def _carried(p: np.ndarray, k: int, t: np.ndarray, last: np.ndarray):
    """(positions, frames carried): marker ``k``'s path at frames ``t`` carried on from its last
    two frames seen before them, where they are adjacent, at their velocity (NaN and inf where
    they are not), and how many frames it was carried."""
    s = last[t]
    s2 = np.where(s >= 0, last[np.maximum(s, 0)], -1)
    ok = (s >= 0) & (s2 == s - 1)  # the velocity of two adjacent frames
    s, s2 = np.where(ok, s, 0), np.where(ok, s2, 0)
    a, b = np.asarray(p[s, k], float), np.asarray(p[s2, k], float)
    step = np.where(ok, s - s2, 1)[:, None]
    carried = (t - s).astype(float)
    pos = a + (a - b) / step * carried[:, None]
    pos[~ok] = np.nan
    return pos, np.where(ok, carried, np.inf)


JUDGED_FRAMES = 20  # frames of each stretch between trades whose labelling the mates judge
RETURN_WEIGHT = 5  # the mates' judgement of a frame after a gap, as many frames judged
SWAPPED_COST = 2.0  # a reading's score lost for the whole trial swapped (less for a share)
TRADE_COST = 1.0  # a reading's score lost for each trade where no test saw one
MATES_DECIDE = 5  # more frames judged swapped than as read that make a first stretch a suspect


def _sampled(both: np.ndarray, a: int, b: int) -> np.ndarray:
    """Up to ``JUDGED_FRAMES`` frames of ``a`` to ``b - 1``, spread, where both are seen."""
    frames = np.flatnonzero(both[a:b]) + a
    if frames.size > JUDGED_FRAMES:
        frames = frames[np.linspace(0, frames.size - 1, JUDGED_FRAMES).astype(int)]
    return frames


def _starts_swapped(mates: _Mates, seen: np.ndarray, i: int, j: int, stop: int) -> bool:
    """Whether the mates judge a pair's labels swapped in its first frames (to ``stop``, where it
    first comes back from a gap), in ``MATES_DECIDE`` more of them than as read."""
    swapped, as_read = mates.judge(i, j, _sampled(seen[:, i] & seen[:, j], 0, stop))
    return int(swapped.sum()) - int(as_read.sum()) >= MATES_DECIDE


def _best_reading(n: int, flips: set[int], frames: np.ndarray, codes: np.ndarray,
                  mates: _Mates, seen: np.ndarray, i: int, j: int) -> list[int]:  # fmt: skip
    """The frames where a pair's labels trade (sorted; 0 where they start swapped) in the reading
    of the whole trial its markers' mates agree with most. The trial is cut at ``flips`` (the
    tracker's trades, the paths traded across a gap: the labelling changes there) and where the
    two come back from a gap (of ``frames``, ``codes``, ``gap_labels``', those not seen both in
    the frame before; it may change there, as the mates judge it: ``SWAPPED``, ``AS_READ``, or
    not judged). Each stretch between cuts scores,
    swapped or as read, the frames (up to ``JUDGED_FRAMES``) the mates judge so less those they
    judge otherwise, and ``RETURN_WEIGHT`` for the frame after a gap they judged; a reading's
    score is its stretches' sum (a two-state Viterbi over the stretches), less, to break ties
    toward labels that are right most of the time, ``SWAPPED_COST`` times the share of the trial
    it has swapped and ``TRADE_COST`` for each trade it has where no test saw one."""
    free = set(frames[codes != KEPT].tolist()) - flips
    edges = [0, *sorted(flips | free), n]
    both = seen[:, i] & seen[:, j]
    stretches = [_sampled(both, a, b) for a, b in zip(edges[:-1], edges[1:], strict=True)]
    swapped, as_read = mates.judge(i, j, np.concatenate(stretches))
    label = dict(zip(frames.tolist(), codes.tolist(), strict=True))
    score = np.zeros((len(stretches), 2))
    at = 0
    for k, sample in enumerate(stretches):
        sw, rd = int(swapped[at : at + sample.size].sum()), int(as_read[at : at + sample.size].sum())
        at += sample.size
        score[k] = [rd - sw, sw - rd - SWAPPED_COST * (edges[k + 1] - edges[k]) / n]
        code = label.get(edges[k])
        if code in (AS_READ, SWAPPED):
            score[k, int(code == SWAPPED)] += RETURN_WEIGHT
            score[k, int(code != SWAPPED)] -= RETURN_WEIGHT
    best, back = score[0].copy(), np.zeros((len(stretches), 2), int)
    for k in range(1, len(stretches)):
        if edges[k] in flips:  # the labelling changes here
            back[k] = [1, 0]
            best = best[::-1] + score[k]
        else:  # it may, at a cost: a trade no test saw
            back[k] = [int(best[1] - TRADE_COST > best[0]), int(best[1] >= best[0] - TRADE_COST)]
            best = best[back[k]] + score[k] - TRADE_COST * (back[k] != [0, 1])
    state = [int(np.argmax(best))]
    for k in range(len(stretches) - 1, 0, -1):
        state.append(back[k][state[-1]])
    state.reverse()
    return ([0] if state[0] else []) + [edges[k] for k in range(1, len(state))
                                        if state[k] != state[k - 1]]  # fmt: skip


def _one_swap_a_marker(found: list[Swap], mates: _Mates, seen: np.ndarray,
                       index: dict[str, int]) -> list[Swap]:  # fmt: skip
    """``found`` less the swaps that share a marker and frames with a stronger one (a marker
    carries one other label at a time): strength, how much exchanging the two cuts their mates'
    distance misses, mm, the median over up to ``JUDGED_FRAMES`` frames of the stretch (0
    where not judged: the tracker's)."""

    def strength(s: Swap) -> float:
        i, j = index[s.a], index[s.b]
        read, other = mates.misses(i, j, _sampled(seen[:, i] & seen[:, j], s.start, s.stop))
        gain = read - other
        return float(np.median(gain[np.isfinite(gain)])) if np.isfinite(gain).any() else 0.0

    kept: list[Swap] = []
    for s in sorted(found, key=strength, reverse=True):
        if not any({s.a, s.b} & {k.a, k.b} and s.start < k.stop and k.start < s.stop for k in kept):
            kept.append(s)
    return kept


def detect_swaps(
    names: Sequence[str],
    positions: np.ndarray,
    rate: float,
    *,
    pairs: Sequence[tuple[str, str]] | None = None,
    unit: str = "mm",
    accel_gate: float = ACCEL_GATE,
    ratio: float = 0.5,
) -> list[Swap]:
    """Frame ranges where two markers' labels are exchanged.

    Each candidate pair (``pairs`` by name; default :func:`candidate_pairs`,
    :func:`trading_pairs` and :func:`returning_pairs`) is tracked through the trial: from the
    two previous frames, already relabelled where a swap was found, each marker's position is
    predicted at constant velocity; the labels trade when the other labelling brings *both*
    markers closer to their predictions, and cuts the summed miss to less than ``ratio`` of it
    and by more than ``2 * accel_gate / rate**2`` (the most that real motion can miss by, two
    markers at the jump gate). Where a pair comes back from a gap, which that cannot judge,
    :func:`gap_labels` judges (the path carried across the gap, the markers' mates). Which
    stretches are swapped is the reading of the whole trial the mates agree with most
    (``_best_reading``: a swap from the first frame has only its end to be found by, one that
    began in a gap no trade), else the one with fewer frames swapped. A marker carries one
    other label at a time (``_one_swap_a_marker``). Leave out jumps first (``prepare`` does):
    two markers glitching in the same frame can look like a trade. Swaps are returned by start
    frame.
    """
    names = list(names)
    p = _check_positions(positions)
    rate = _check_rate(rate)
    if len(names) != p.shape[1]:
        raise IkfitError(f"{len(names)} names for {p.shape[1]} markers")
    margin = 2.0 * accel_gate / rate**2 / unit_scale(unit, "m")  # in `unit`
    if pairs is None:
        idx_pairs = sorted(set(candidate_pairs(names, p)) | trading_pairs(p, margin, ratio)
                           | returning_pairs(p))  # fmt: skip
    else:
        lookup = {n: k for k, n in enumerate(names)}
        try:
            idx_pairs = sorted({tuple(sorted((lookup[a], lookup[b]))) for a, b in pairs})
        except KeyError as e:
            raise IkfitError(f"swap pair names an unknown marker {e.args[0]!r}") from None
    if not idx_pairs or p.shape[0] < 3:
        return []
    ii = np.array([a for a, _ in idx_pairs])
    jj = np.array([b for _, b in idx_pairs])
    n = p.shape[0]
    swapped = np.zeros(len(idx_pairs), dtype=bool)
    starts = np.full(len(idx_pairs), -1)
    # the relabelled tracks at the two frames before the window (the labelling in force there):
    # a window's worth is all the history the predictions need, not the trial's
    prev_i, prev_j = np.asarray(p[0:2, ii], float), np.asarray(p[0:2, jj], float)
    found: list[Swap] = []
    # Frame by frame in effect, a window at a time in fact: the window's frames are judged at
    # once under the labelling in force, and the first frame where a pair flips ends the window
    # (the frames after it were judged from the labelling it changes). The same arithmetic as a
    # loop over frames, without one numpy call per frame and pair set.
    t0 = 2
    while t0 < n:
        t1 = min(n, t0 + SWAP_WINDOW)
        oi, oj = np.asarray(p[t0:t1, ii], float), np.asarray(p[t0:t1, jj], float)
        ai = np.where(swapped[:, None], oj, oi)  # the labelling in force
        aj = np.where(swapped[:, None], oi, oj)
        hi, hj = np.concatenate([prev_i, ai]), np.concatenate([prev_j, aj])  # t0 - 2 ... t1 - 1
        pi = 2 * hi[1:-1] - hi[:-2]  # constant-velocity predictions
        pj = 2 * hj[1:-1] - hj[:-2]
        ei, ej = np.linalg.norm(ai - pi, axis=-1), np.linalg.norm(aj - pj, axis=-1)
        fi, fj = np.linalg.norm(aj - pi, axis=-1), np.linalg.norm(ai - pj, axis=-1)
        keep, other = ei + ej, fi + fj
        with np.errstate(invalid="ignore"):
            flip = (fi < ei) & (fj < ej) & (other < ratio * keep) & (keep - other > margin)
        hits = np.flatnonzero(flip.any(axis=1))
        if not hits.size:
            prev_i, prev_j = hi[-2:], hj[-2:]
            t0 = t1
            continue
        t = t0 + int(hits[0])
        for k in np.flatnonzero(flip[hits[0]]):
            if swapped[k]:
                found.append(Swap(names[ii[k]], names[jj[k]], int(starts[k]), t))
            else:
                starts[k] = t
        swapped ^= flip[hits[0]]
        pt = np.asarray(p[t], float)
        now_i = np.where(swapped[:, None], pt[jj], pt[ii])  # frame t, relabelled
        now_j = np.where(swapped[:, None], pt[ii], pt[jj])
        prev_i, prev_j = np.stack([hi[t - t0 + 1], now_i]), np.stack([hj[t - t0 + 1], now_j])
        t0 = t + 1
    for k in np.flatnonzero(swapped):
        found.append(Swap(names[ii[k]], names[jj[k]], int(starts[k]), n))
    # Where the tracker cannot judge (the frames after a gap), gap_labels judges; then the
    # reading of each pair's labels over the whole trial that its markers' mates agree with
    # most (``_best_reading``): the tracker's trades and the traded paths are trades, the
    # frames after a gap may be, and a swap from the first frame has only its end to be found
    # by. The swaps are the stretches the reading has swapped.
    tracked: dict[tuple[int, int], set[int]] = {}
    index = {name: k for k, name in enumerate(names)}
    for s in found:
        key = (index[s.a], index[s.b])
        tracked.setdefault(key, set()).symmetric_difference_update({s.start, s.stop} - {n})
    mates, seen = _Mates(p, unit, ratio), _seen(p)
    judged = gap_labels(p, idx_pairs, unit=unit, ratio=ratio, margin=margin, mates=mates,
                        seen=seen)  # fmt: skip
    found = []
    none = (np.zeros(0, int), np.zeros(0, int))
    for i, j in sorted(set(tracked) | set(judged)):
        frames, codes = judged.get((i, j), none)
        flips = set(tracked.get((i, j), ())) | set(frames[codes == TRADED].tolist())
        if not flips and not (codes == SWAPPED).any() \
                and not _starts_swapped(mates, seen, i, j, int(frames[0]) if frames.size else n):
            continue  # fmt: skip
        cuts = _best_reading(n, flips, frames, codes, mates, seen, i, j)
        cuts = cuts + ([n] if len(cuts) % 2 else [])
        found += [Swap(names[i], names[j], cuts[k], cuts[k + 1])
                  for k in range(0, len(cuts), 2) if cuts[k] < cuts[k + 1]]  # fmt: skip
    found = _one_swap_a_marker(found, mates, seen, index)
    return sorted(found, key=lambda s: (s.start, s.a, s.b))


def apply_swaps(positions: np.ndarray, names: Sequence[str], swaps: Sequence[Swap]) -> np.ndarray:
    """A copy of ``positions`` with each swap undone (the two columns exchanged in its frames)."""
    p = _check_positions(positions).copy()
    names = list(names)
    for s in swaps:
        a, b = names.index(s.a), names.index(s.b)
        p[s.start : s.stop, [a, b]] = p[s.start : s.stop, [b, a]]
    return p


# -- gaps ---------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class GapReport:
    """Per marker: ``valid_percent`` and its gaps as ``(start frame, length)``."""

    names: tuple[str, ...]
    n_frames: int
    rate: float
    valid_percent: tuple[float, ...]
    gaps: tuple[tuple[tuple[int, int], ...], ...]

    def longest_gap_s(self) -> dict[str, float]:
        return {
            n: max((g[1] for g in gs), default=0) / self.rate
            for n, gs in zip(self.names, self.gaps, strict=True)
        }

    def describe(self) -> str:
        total = sum(sum(g[1] for g in gs) for gs in self.gaps)
        cells = self.n_frames * len(self.names)
        worst = min(range(len(self.names)), key=lambda k: self.valid_percent[k], default=None)
        tail = (
            f"; least seen {self.names[worst]} {self.valid_percent[worst]:.1f}%"
            if worst is not None and total
            else ""
        )
        return (
            f"gaps: {100.0 * (cells - total) / max(cells, 1):.1f}% of samples seen, "
            f"{sum(len(g) for g in self.gaps)} gaps in {sum(bool(g) for g in self.gaps)}/"
            f"{len(self.names)} markers{tail}"
        )


def gap_report(positions: np.ndarray, names: Sequence[str], rate: float) -> GapReport:
    """Share of frames each marker is seen in, and its runs of missing frames."""
    p = _check_positions(positions)
    rate = _check_rate(rate)
    if len(names) != p.shape[1]:
        raise IkfitError(f"{len(names)} names for {p.shape[1]} markers")
    seen = np.isfinite(p).all(axis=2)
    n = p.shape[0]
    pct, gaps = [], []
    for k in range(p.shape[1]):
        miss = np.concatenate([[0], (~seen[:, k]).astype(np.int8), [0]])
        d = np.diff(miss)
        starts, stops = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
        gaps.append(tuple((int(s), int(e - s)) for s, e in zip(starts, stops, strict=True)))
        pct.append(100.0 * float(seen[:, k].sum()) / n if n else 0.0)
    return GapReport(tuple(names), n, rate, tuple(pct), tuple(gaps))
