"""Throughput of many trials: ``fit_many`` (one vmapped scan) against ``fit`` trial by trial, and
frames/s against trial length and number of markers. One process, after compilation.

    python benchmarks/bench_batch.py [--trials 1 2 4 8] [--frames 300]

The paper skeleton (in), the demo walk with 0.5 mm noise; 10 markers (the preset's) or 40 (4 per
joint of the preset's markers, random offsets). Each figure is the second of two identical calls
(the first compiles). A GPU would take the same code: the trials axis is the batch to put on it.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import time

import numpy as np

import ikfit
from ikfit._demo import demo_channels
from ikfit._fit.driver import fit, fit_many
from ikfit._kinematics import model_markers_batch


def problem(n_markers: int):
    """The paper preset with its 10 markers, or ``n_markers`` spread over its joints at random
    offsets (bench_long.py's 40 too)."""
    cfg = ikfit.preset_config("paper")
    if n_markers != len(cfg.markers):
        rng = np.random.default_rng(0)
        joints = [m.joint for m in cfg.markers]
        markers = tuple(
            ikfit.Marker(f"M{k:02d}", joints[k % len(joints)], tuple(rng.normal(scale=2.0, size=3)))
            for k in range(n_markers)
        )  # fmt: skip
        # The preset holds the shoulders at rest because its markers sit on the joints; these
        # sit off them and see the arms the demo walk swings.
        lock = tuple(c for c in cfg.solver.lock if not c.endswith("Shoulder"))
        cfg = cfg.replace(markers=markers, solver=dataclasses.replace(cfg.solver, lock=lock))
    return cfg, ikfit.MarkerModel.build(cfg.skeleton, list(cfg.markers))


def trials(cfg, model, n_trials, frames):
    rng = np.random.default_rng(1)
    q = demo_channels(cfg.skeleton, n_frames=frames + 10 * n_trials)
    out = []
    for k in range(n_trials):
        p = model_markers_batch(model, q[10 * k : 10 * k + frames])
        out.append(p + rng.normal(scale=0.5 / 25.4, size=p.shape))
    return out


def timed(f):
    f()
    t0 = time.perf_counter()
    f()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, nargs="+", default=[1, 2, 4, 8])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--lengths", type=int, nargs="+", default=[300, 1200, 4800])
    a = ap.parse_args()
    print(f"# {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"load {os.getloadavg()[0]:.1f}, {time.strftime('%Y-%m-%d')}")  # fmt: skip
    print(f"# command: python benchmarks/bench_batch.py --trials {' '.join(map(str, a.trials))} "
          f"--frames {a.frames} --lengths {' '.join(map(str, a.lengths))}")  # fmt: skip
    print("\n| trials x frames | markers | fit one by one frames/s | fit_many frames/s | ratio |")
    print("|---|---|---|---|---|")
    for m in (10, 40):
        cfg, model = problem(m)
        for b in a.trials:
            ps = trials(cfg, model, b, a.frames)
            t1 = timed(
                lambda ps=ps, model=model, cfg=cfg: [fit(model, p, options=cfg.solver) for p in ps]
            )
            t2 = timed(lambda ps=ps, model=model, cfg=cfg: fit_many(model, ps, cfg.solver))
            n = b * a.frames
            print(f"| {b} x {a.frames} | {m} | {n / t1:,.0f} | {n / t2:,.0f} | {t1 / t2:.2f}x |",
                  flush=True)  # fmt: skip
    print("\n| frames | markers | fit frames/s |")
    print("|---|---|---|")
    for m in (10, 40):
        cfg, model = problem(m)
        for n in a.lengths:
            (p,) = trials(cfg, model, 1, n)
            t = timed(lambda p=p, model=model, cfg=cfg: fit(model, p, options=cfg.solver))
            print(f"| {n:,} | {m} | {n / t:,.0f} |", flush=True)


if __name__ == "__main__":
    main()
