"""Many trials from the shell: ``ikfit batch`` (the default pipeline) against the same batch run
with OpenSim's IK in place of ikfit's fit (``--method opensim``: the same reading, cleaning,
calibration and writing, OpenSim 4.6's ``InverseKinematicsTool`` fitting each trial), whole
processes, the persistent compilation cache warm (and, for ikfit, also cold).

    python benchmarks/bench_batch_opensim.py [--trials 20] [--workers 2]

The trials: the gait2354 walk of ``../shared/data`` (151 frames, 41 markers, 60 Hz) with 1 mm
of fresh noise each (seed k) and the first k % 8 frames dropped (so they are not one file
twenty times, yet share one marker set and one compiled length bucket), written as TRC files to
a temporary folder (never into the project). Prints frames/s of each batch, their ratio, and
per trial the seconds its fit spent making its program ready (``compile_seconds`` in the
batch's CSV: tracing, lowering, a compile or a cache load; 0 where the worker had it already),
to show that each worker compiles once.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from _bench import DATA, start


def make_trials(folder: Path, n: int) -> int:
    import ikfit
    from ikfit.io._trc import write_trc

    walk = ikfit.read_markers(DATA / "opensim-gait2354" / "subject01_walk1.trc")
    frames = 0
    for k in range(n):
        rng = np.random.default_rng(k)
        p = walk.positions[k % 8 :]
        p = p + rng.normal(scale=1.0, size=p.shape)  # the walk is in mm
        data = dataclasses.replace(walk, positions=p)
        write_trc(folder / f"walk_{k:02d}.trc", data)
        frames += p.shape[0]
    return frames


def batch(exe: str, trials: Path, out: Path, workers: int, *extra: str, env=None) -> float:
    shutil.rmtree(out, ignore_errors=True)
    cmd = [exe, "batch", str(trials), "-o", str(out), "--workers", str(workers), *extra]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, env=env)
    seconds = time.perf_counter() - t0
    if done.returncode not in (0, 1):
        sys.exit(f"{' '.join(cmd)} failed ({done.returncode}): {done.stderr.strip()[-400:]}")
    return seconds


def rows(out: Path) -> list[dict]:
    with open(out / "ikfit_batch.csv", newline="") as f:
        return list(csv.DictReader(f))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    start(f"bench_batch_opensim.py --trials {args.trials} --workers {args.workers}")
    exe = str(Path(sys.executable).with_name("ikfit"))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        trials = tmp / "trials"
        trials.mkdir()
        frames = make_trials(trials, args.trials)
        print(f"{args.trials} trials, {frames} frames; workers {args.workers}\n")
        cold_env = dict(os.environ, IKFIT_CACHE_DIR=str(tmp / "cold-cache"))
        runs = [("ikfit batch, cache cold", batch(exe, trials, tmp / "cold", args.workers,
                                                  env=cold_env))]  # fmt: skip
        batch(exe, trials, tmp / "warmup", args.workers)  # fill the default cache
        runs.append(("ikfit batch, cache warm", batch(exe, trials, tmp / "warm", args.workers)))
        runs.append(("ikfit batch --method opensim", batch(exe, trials, tmp / "osim",
                                                           args.workers, "--method", "opensim")))  # fmt: skip
        print("| batch | seconds | frames/s | trials ok |")
        print("|---|---|---|---|")
        for (name, seconds), folder in zip(runs, ("cold", "warm", "osim"), strict=True):
            ok = sum(r["status"] == "ok" for r in rows(tmp / folder))
            print(f"| {name} | {seconds:.1f} | {frames / seconds:,.0f} | {ok}/{args.trials} |")
        osim = runs[2][1]
        print(f"\nikfit (warm) / OpenSim: {osim / runs[1][1]:.1f}x the frames/s; "
              f"cold: {osim / runs[0][1]:.1f}x")
        for name, folder in (("cold", "cold"), ("warm", "warm")):
            first = [float(r["compile_seconds"]) for r in rows(tmp / folder)]
            print(f"compile seconds per trial, {name}: "
                  + " ".join(f"{s:.2f}" for s in first))  # fmt: skip
        osim_rms = [float(r["rms_mm"]) for r in rows(tmp / "osim")]
        ikfit_rms = [float(r["rms_mm"]) for r in rows(tmp / "warm")]
        print(f"marker RMS mm, mean over trials: ikfit {np.nanmean(ikfit_rms):.2f}, "
              f"OpenSim {np.nanmean(osim_rms):.2f}")


if __name__ == "__main__":
    main()
