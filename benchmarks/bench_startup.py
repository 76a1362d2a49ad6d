"""Start-up of the commands that fit nothing (issue 16: <= 0.5 s, JAX imported only where a fit
runs): whole processes, best of N, against the same interpreter doing nothing (`python -c pass`)
and importing JAX (`python -c "import jax"`), the cost these commands should not pay.

    python benchmarks/bench_startup.py [--repeat 5]

Prints seconds per command and its ratio to the `import jax` baseline measured in the same run.
`view` and `render` read the demo's BVH and markers (written first, by `ikfit run --demo`, not
timed); `render` also draws, so matplotlib's import and the drawing are in its figure, and
`import matplotlib.pyplot` is printed beside it.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _bench import DATA, start


def best(cmd: list[str], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    start("bench_startup.py" + (f" --repeat {args.repeat}" if args.repeat != 5 else ""))
    ikfit = shutil.which("ikfit") or str(Path(sys.executable).with_name("ikfit"))
    trc = DATA / "opensim-gait2354" / "subject01_walk1.trc"
    c3d = DATA / "c3d" / "vicon370_gait-raw.c3d"
    py = sys.executable
    tmp = Path(tempfile.mkdtemp(prefix="bench-startup-"))
    demo = tmp / "demo.bvh"  # a BVH and its markers to draw (made once, by a fit; not timed)
    subprocess.run([ikfit, "run", "--demo", "-o", str(demo)], check=True, stdout=subprocess.DEVNULL)
    drawn = ["--markers", str(demo.with_suffix(".csv"))]
    rows = [
        ("python -c pass", [py, "-c", "pass"]),
        ("python -c 'import jax'", [py, "-c", "import jax"]),
        ("ikfit --help", [ikfit, "--help"]),
        ("ikfit --version", [ikfit, "--version"]),
        (f"ikfit inspect {trc.name}", [ikfit, "inspect", str(trc)]),
        (f"ikfit inspect {c3d.name}", [ikfit, "inspect", str(c3d)]),
        ("ikfit view demo.bvh --markers demo.csv", [ikfit, "view", str(demo), *drawn,
                                                    "-o", str(tmp / "v.html")]),
        ("ikfit render demo.bvh --strip 6 (draws)", [ikfit, "render", str(demo), *drawn,
                                                     "--strip", "6", "-o", str(tmp / "s.png")]),
        ("python -c 'import matplotlib.pyplot'", [py, "-c", "import matplotlib.pyplot"]),
        ("python -c 'ikfit.preset_config(\"gait2354\")'",
         [py, "-c", "import ikfit; ikfit.preset_config('gait2354')"]),
    ]  # fmt: skip
    seconds = {name: best(cmd, args.repeat) for name, cmd in rows}
    jax_s = seconds["python -c 'import jax'"]
    print(f"{'command':<48} {'seconds':>8} {'/ import jax':>13}")
    for name, s in seconds.items():
        print(f"{name:<48} {s:8.3f} {s / jax_s:13.2f}")


if __name__ == "__main__":
    main()
