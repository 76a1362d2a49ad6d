"""The persistent compilation cache across processes, and ``ikfit run --demo`` as a whole process.

    python benchmarks/bench_cache.py [--repeat 1]

(1) ``ikfit run demo.csv`` twice in fresh processes with one empty cache folder (``IKFIT_CACHE_DIR``):
    the summary line's compiling (the run's programs made ready, calibration's included) and
    fit seconds and the process's wall time; the second run's
    figures as a ratio of the first's (the baseline, run in the same invocation).
    ``tests/test_scale.py`` checks the fact behind it by counting, not timing: the second
    process loads every program the first compiled and compiles none again.
(2) ``ikfit run --demo`` (write the demo CSV, fit it, write the BVH) as a whole process, with an
    empty cache and with the cache warm: the issue's target is <= 5 s.

``--repeat N`` runs each pair N times (each with its own empty cache) and prints every run.
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def ikfit_run(args: list[str], cache: Path, cwd: Path) -> tuple[float, float, float]:
    """(compiling s, fit s) from the summary line, and the process's wall time."""
    env = {**os.environ, "IKFIT_CACHE_DIR": str(cache), "JAX_PLATFORMS": "cpu",
           "PYTHONPATH": str(ROOT / "src")}  # fmt: skip
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "ikfit._cli", "run", *args], env=env, cwd=cwd,
                       capture_output=True, text=True, check=True)  # fmt: skip
    wall = time.perf_counter() - t0
    m = re.search(r"compiling ([\d.]+) s \(fit ([\d.]+) s", r.stdout)
    return float(m.group(1)), float(m.group(2)), wall


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=1)
    a = ap.parse_args()
    import jax

    print(f"# {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"jax {jax.__version__} (CPU), load {os.getloadavg()[0]:.1f}, "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")  # fmt: skip
    print(
        "# command: python benchmarks/bench_cache.py" + (f" --repeat {a.repeat}" * (a.repeat > 1))
    )
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rows = []
        for k in range(a.repeat):
            cache = tmp / f"cache{k}"
            demo = ikfit_run(["--demo", "-o", str(tmp / f"d{k}.bvh")], cache, tmp)  # empty cache
            warm = ikfit_run(["--demo", "-o", str(tmp / f"w{k}.bvh")], cache, tmp)
            csv = tmp / f"d{k}.csv"  # --demo wrote it beside the BVH
            cache2 = tmp / f"csv-cache{k}"
            first = ikfit_run([str(csv), "-c", "paper", "-o", str(tmp / f"a{k}.bvh")], cache2, tmp)
            second = ikfit_run([str(csv), "-c", "paper", "-o", str(tmp / f"b{k}.bvh")], cache2, tmp)
            rows.append((first, second, demo, warm))
    print("\n(1) ikfit run demo.csv -c paper, twice, one cache folder (empty before the first)\n")
    print("| run | compiling s (summary line) | fit s | process wall s |")
    print("|---|---|---|---|")
    for first, second, _, _ in rows:
        for name, (c, f, w) in (("first (cache empty)", first), ("second (cache hit)", second)):
            print(f"| {name} | {c:.2f} | {f:.2f} | {w:.2f} |")
        print(f"| second / first | {second[0] / first[0]:.2f}x | {second[1] / first[1]:.2f}x | "
              f"{second[2] / first[2]:.2f}x |")  # fmt: skip
    print("\n(2) ikfit run --demo, whole process (target <= 5 s)\n")
    print("| cache | process wall s | fit s | compiling s |")
    print("|---|---|---|---|")
    for _, _, demo, warm in rows:
        for name, (c, f, w) in (("empty", demo), ("warm", warm)):
            print(f"| {name} | {w:.2f} | {f:.2f} | {c:.2f} |")


if __name__ == "__main__":
    main()
