"""Long captures in flat memory: peak resident memory and speed of ``ikfit.run`` (fit + streaming
BVH write) on a synthetic capture of the paper skeleton with 40 markers at 120 Hz.

    python benchmarks/bench_long.py [--frames 43200 86400] [--full] [--cache DIR]

Each size runs in its own subprocess (``resource.getrusage`` maxrss of that process); ``--full``
adds the 1-hour capture (432,000 frames). The markers are made in memory (``run(data=...)``), so
file reading is not part of the figure. The table ends with a straight-line fit of peak memory
against frames, extrapolated to one hour. Frames/s: the frames of the chunks after the first
over their time (``FitResult.steady_fps``); the first chunk's call (compile s) compiles and runs
its 2,048 rows, so its frames are not counted.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def child(frames: int, out: str) -> None:
    import resource

    import numpy as np

    import ikfit
    from bench_batch import problem  # the same 40 markers
    from ikfit._cache import return_freed_memory

    return_freed_memory()  # as ikfit run / batch / calibrate set the process up
    if os.environ.get("BENCH_LONG_CACHE"):  # --cache: the compiled programs of an earlier run
        ikfit.enable_compilation_cache(os.environ["BENCH_LONG_CACHE"])
    from ikfit._demo import demo_channels
    from ikfit._kinematics import model_markers_batch

    cfg, model = problem(40)
    markers = cfg.markers
    base = demo_channels(cfg.skeleton, n_frames=1200)  # 10 s of walking, repeated
    p = np.empty((frames, 40, 3))
    for s in range(0, frames, 1200):
        n = min(1200, frames - s)
        p[s : s + n] = model_markers_batch(model, base[:n])
    p += np.random.default_rng(0).normal(scale=0.5 / 25.4, size=p.shape)
    data = ikfit.MarkerData(tuple(m.name for m in markers), p, 120.0, unit="in", up="y")
    del p
    t0 = time.perf_counter()
    r = ikfit.run(data=data, config=cfg, output=out)
    wall = time.perf_counter() - t0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB -> MiB (Linux)
    print(json.dumps({
        "frames": frames, "wall_s": wall, "fit_s": r.fit.seconds,
        "compile_s": r.fit.compile_seconds, "steady_fps": r.fit.steady_fps, "rms_mm": r.fit.rms_mm(),
        "not_converged": int((~r.fit.converged).sum()), "maxrss_mib": rss,
        "bvh_mib": os.path.getsize(out) / 2**20,
    }))  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, nargs="+", default=[43200, 86400])
    ap.add_argument("--full", action="store_true", help="also the 1-hour capture, 432,000 frames")
    ap.add_argument("--cache", help="keep compiled programs in this folder (as ikfit run does); "
                    "a second invocation then measures warm processes")  # fmt: skip
    ap.add_argument("--child", type=int)
    ap.add_argument("--out", default="/tmp/ikfit_bench_long.bvh")
    a = ap.parse_args()
    if a.child:
        return child(a.child, a.out)
    sizes = [*a.frames, *([432000] if a.full else [])]
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(ROOT / "src"),
           **({"BENCH_LONG_CACHE": a.cache} if a.cache else {})}  # fmt: skip
    print(f"# {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"load {os.getloadavg()[0]:.1f}, {time.strftime('%Y-%m-%d')}")  # fmt: skip
    print(f"# command: python benchmarks/bench_long.py --frames {' '.join(map(str, a.frames))}"
          + (" --full" if a.full else "") + (f" --cache {a.cache}" if a.cache else ""))  # fmt: skip
    # frames/s after the first chunk: FitResult.steady_fps, the frames of the chunks after the
    # first over their time (the first chunk's call, compile s, compiles and runs its 2,048 rows)
    print(
        "| frames | capture | wall s | frames/s after the first chunk | compile s (first chunk) "
        "| RMS mm | peak RSS MiB | BVH MiB |"
    )
    print("|---|---|---|---|---|---|---|---|")
    rows = []
    for n in sizes:
        r = subprocess.run([sys.executable, __file__, "--child", str(n), "--out", a.out],
                           env=env, capture_output=True, text=True, check=True)  # fmt: skip
        d = json.loads(r.stdout.strip().splitlines()[-1])
        rows.append(d)
        fps = "-" if d["steady_fps"] is None else f"{d['steady_fps']:,.0f}"  # one chunk: none
        print(f"| {n:,} | {n / 120 / 60:.1f} min | {d['wall_s']:.1f} | {fps} | "
              f"{d['compile_s']:.1f} | {d['rms_mm']:.3f} | {d['maxrss_mib']:,.0f} | "
              f"{d['bvh_mib']:.0f} |", flush=True)  # fmt: skip
    if len(rows) >= 2:
        (x0, y0), (x1, y1) = [(r["frames"], r["maxrss_mib"]) for r in (rows[0], rows[-1])]
        slope = (y1 - y0) / (x1 - x0)
        print(f"\npeak RSS ~ {y0 - slope * x0:,.0f} MiB + {slope * 1e3:.3f} MiB per 1,000 frames"
              f" -> 432,000 frames: {y0 + slope * (432000 - x0):,.0f} MiB (extrapolated)")  # fmt: skip


if __name__ == "__main__":
    main()
