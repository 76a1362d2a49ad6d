"""A fast motion is not a jump: the jump cleaning of the default pipeline on motions faster than
the walks it was tuned on (``ikfit._gaps_swaps.detect_jumps``).

    python benchmarks/bench_fast.py [--seeds 0 1] [--frames 300]

The shared CMU walk (``cmu_131_01.bvh``), as captured and low-passed at 6 Hz (its channels
unwrapped first: no glitch of its own left), played 1, 2 and 3 times as fast at 120 and
60 frames/s; 44 markers (bench_layouts' set: 2 on each of 22 joints, ~5 cm off them), 15 mm soft
tissue, 1 mm noise, 3 % gaps, offsets 10 mm wrong (``ikfit.synth``); the first ``--frames``
frames. Three fits of each, ``ikfit.run`` with no options:

- *now*: the default;
- *own track*: the default with the jump test of before (each marker judged on its own track
  alone, its noise gate from that track: ``detect_jumps`` up to 90d7df7's parent), patched in;
- *no cleaning*: ``input_clean=False``, the reference the ratios are taken against (what the
  samples give when none is removed).

Printed: the foot's largest acceleration, the samples each test takes for jumps, the mean
joint-centre error against the truth (mm, the joints the markers observe), its ratio to no
cleaning, the worst frame's error, the verdict. Then 20 jumps of 40 mm planted in each trial
(random markers and frames, random directions): how many each test finds exactly there.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
import warnings
from pathlib import Path
from unittest import mock

import numpy as np

import ikfit
from ikfit._compare import observed_joints
from ikfit._filter import lowpass
from ikfit._gaps_swaps import ACCEL_GATE, MAD_K, _jumps_of, _robust_sigma, detect_jumps
from ikfit._metrics import joint_positions
from ikfit._rotations import unwrap_degrees
from ikfit._synth_layouts import resample
from ikfit._units import unit_scale

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _bench import cmu_walk, start  # noqa: E402
from bench_layouts import JOINTS  # noqa: E402


def own_track_alone(positions, rate, *, unit="mm", **_):
    """The jump test before partners: each marker on its own track, its own noise gate."""
    p = np.asarray(positions, dtype=float)
    to_ms2 = unit_scale(unit, "m") * rate**2
    flags = np.zeros(p.shape[:2], dtype=bool)
    if p.shape[0] >= 5:
        sigma = np.nan_to_num(_robust_sigma((p[2:] - 2 * p[1:-1] + p[:-2]) * to_ms2), nan=0.0)
        flags = _jumps_of(p, to_ms2, np.maximum(ACCEL_GATE, MAD_K * sigma), 10)
    return flags


def played(q120: np.ndarray, speed: int, rate: float) -> np.ndarray:
    """The motion ``speed`` times as fast, sampled at ``rate``."""
    return resample(q120, 120.0 * speed, rate)


def run(trial, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ikfit.run(data=trial.data, config=trial.config, **kw)


def planted(trial, rng, n: int = 20, mm: float = 40.0):
    p = trial.data.positions.copy()
    where = []
    while len(where) < n:
        f, m = int(rng.integers(5, p.shape[0] - 5)), int(rng.integers(p.shape[1]))
        if np.isfinite(p[f - 2 : f + 3, m]).all() and all(abs(f - g) > 4 for g, _ in where):
            d = rng.normal(size=3)
            p[f, m] += mm * d / np.linalg.norm(d)
            where.append((f, m))
    return p, where


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--frames", type=int, default=300)
    args = ap.parse_args()
    start(f"bench_fast.py --seeds {' '.join(map(str, args.seeds))} --frames {args.frames}")
    sk, q, _ = cmu_walk()
    motions = {"as captured": q, "low-passed 6 Hz": lowpass(unwrap_degrees(q), 120.0, 6.0)}
    rng = np.random.default_rng(3)
    markers = [ikfit.Marker(f"{j}_{k}", j, tuple(rng.normal(scale=5.0, size=3)))
               for j in JOINTS for k in range(2)]  # fmt: skip
    feet = [k for k, m in enumerate(markers) if m.joint.endswith(("Ankle", "Toe"))]
    print("| motion | speed | rate Hz | seed | foot accel max m/s^2 | jumps now / own track "
          "| joint centres mm: now / own track / no cleaning | now / no cleaning | own track "
          "/ no cleaning | worst frame mm now / own track | verdict now | planted found now / "
          "own track | s |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for label, qq in motions.items():
        for speed in (1, 2, 3):
            for rate in (120.0, 60.0):
                qs = played(qq, speed, rate)[: args.frames]
                for seed in args.seeds:
                    t0 = time.perf_counter()
                    trial = ikfit.synth(sk, qs, markers, rate=rate, soft_tissue_mm=15,
                                        noise_mm=1, gaps=0.03, misplace_mm=10, seed=seed)  # fmt: skip
                    p = trial.data.positions
                    acc = np.linalg.norm(np.diff(p[:, feet], 2, axis=0), axis=-1) * 1e-3 * rate**2
                    now = run(trial)
                    with mock.patch("ikfit._pipeline.inputs.detect_jumps", own_track_alone):
                        before = run(trial)
                    off = run(dataclasses.replace(trial, config=trial.config.replace(input_clean=False)))
                    seen = observed_joints(sk, trial.config.markers)
                    ref = joint_positions(sk, qs)[:, seen]

                    def err(r, seen=seen, ref=ref):
                        e = np.linalg.norm(joint_positions(r.skeleton, r.fit.channels)[:, seen]
                                           - ref, axis=2) * 10.0  # fmt: skip
                        return e.mean(), e.mean(axis=1).max()

                    (e_now, w_now), (e_bef, w_bef), (e_off, _) = err(now), err(before), err(off)
                    pp, where = planted(trial, np.random.default_rng(seed + 100))
                    f_now, f_bef = detect_jumps(pp, rate), own_track_alone(pp, rate)
                    found_now = sum(bool(f_now[f, m]) for f, m in where)
                    found_bef = sum(bool(f_bef[f, m]) for f, m in where)
                    print(f"| {label} | {speed}x | {rate:.0f} | {seed} | {np.nanmax(acc):.0f} "
                          f"| {int(now.prepared.jumps.sum())} / {int(before.prepared.jumps.sum())} "
                          f"| {e_now:.1f} / {e_bef:.1f} / {e_off:.1f} | {e_now / e_off:.3f} "
                          f"| {e_bef / e_off:.3f} | {w_now:.0f} / {w_bef:.0f} "
                          f"| {'ok' if now.ok else 'IMPLAUSIBLE'} | {found_now} / {found_bef} "
                          f"| {time.perf_counter() - t0:.0f} |")  # fmt: skip


if __name__ == "__main__":
    main()
