"""Repeat runs in a process crowded with memory maps that are not JAX's programs.

    python benchmarks/bench_crowded.py [--maps 42000] [--runs 3]

A long-lived process (a batch worker, a test session, a notebook) can hold many memory maps of
its own. Past ``ikfit._cache.MAPS_SHARE`` of the kernel's limit, ``run`` and ``fit`` drop JAX's
compiled programs before they start (``release_compiled_if_crowded``); where that leaves the
process past the share still, every run used to drop and compile its programs again. This
script maps ``--maps`` small anonymous regions (alternating protections, so the kernel cannot
merge them), then runs the built-in demo walk (120 frames, the paper's preset) ``--runs``
times in the same process and prints each run's wall and compile seconds and the map count.
Baseline: the first run, which compiles. Runs against any ikfit commit.
"""

from __future__ import annotations

import argparse
import mmap
import time
import warnings

from _bench import start


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--maps", type=int, default=42_000)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    start(f"bench_crowded.py --maps {args.maps} --runs {args.runs}")
    import ikfit
    import ikfit._cache as cache
    from ikfit._demo import demo_markers

    held = [mmap.mmap(-1, 4096, prot=mmap.PROT_READ | (mmap.PROT_WRITE if i % 2 else 0))
            for i in range(args.maps)]  # fmt: skip
    counts = cache._map_counts()
    if counts is None:
        raise SystemExit("no /proc/self/maps here")
    print(f"maps held {counts[0]:,} of {counts[1]:,} ({counts[0] / counts[1]:.0%}; the release "
          f"share {cache.MAPS_SHARE:.0%})")  # fmt: skip
    data, _ = demo_markers(n_frames=120)
    first = None
    for k in range(args.runs):
        t = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = ikfit.run(data=data, config="paper")
        wall = time.perf_counter() - t
        first = first or wall
        print(f"run {k + 1}: {wall:6.2f} s wall ({wall / first:.2f}x the first), compiling "
              f"{r.compile_seconds:5.2f} s, maps {cache._map_counts()[0]:,}")  # fmt: skip
    del held


if __name__ == "__main__":
    main()
