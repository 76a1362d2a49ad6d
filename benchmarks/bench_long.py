"""Long captures in flat memory: peak resident memory and speed of ``ikfit.run`` (fit + streaming
BVH write) on a synthetic capture of the paper skeleton with 40 markers at 120 Hz.

    python benchmarks/bench_long.py [--frames 43200 86400] [--full] [--cache DIR]
        [--from-file] [--markers 40]

Each size runs in its own subprocess (``resource.getrusage`` maxrss of that process); ``--full``
adds the 1-hour capture (432,000 frames). The markers are made in memory (``run(data=...)``), so
file reading is not part of the figure -- unless ``--from-file``: then each trial is written as
a TRC (with its config and skeleton) and converted by ``ikfit run FILE -c CONFIG`` as a user
would, the whole CLI process measured (``os.wait4``'s maxrss of it; the summary's figures:
compile s is then its "compiling", the whole run's, calibration's included).
``--markers N``: markers on the skeleton (default 40; the issue's figure is 44). The table ends with a straight-line fit of peak memory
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


def trial(frames: int, n_markers: int):
    """(config, MarkerData): ``frames`` of the demo walk (10 s, repeated) seen by ``n_markers``
    markers off the paper skeleton's joints (bench_batch's), 0.5 mm noise, inches, Y up."""
    import numpy as np

    import ikfit
    from bench_batch import problem
    from ikfit._demo import demo_channels
    from ikfit._kinematics import model_markers_batch

    cfg, model = problem(n_markers)
    base = demo_channels(cfg.skeleton, n_frames=1200)  # 10 s of walking, repeated
    p = np.empty((frames, n_markers, 3))
    for s in range(0, frames, 1200):
        n = min(1200, frames - s)
        p[s : s + n] = model_markers_batch(model, base[:n])
    p += np.random.default_rng(0).normal(scale=0.5 / 25.4, size=p.shape)
    return cfg, ikfit.MarkerData(tuple(m.name for m in cfg.markers), p, 120.0, unit="in", up="y")


def child(frames: int, out: str, n_markers: int) -> None:
    import resource

    import ikfit
    from ikfit._cache import return_freed_memory

    return_freed_memory()  # as ikfit run / batch / calibrate set the process up
    if os.environ.get("BENCH_LONG_CACHE"):  # --cache: the compiled programs of an earlier run
        ikfit.enable_compilation_cache(os.environ["BENCH_LONG_CACHE"])
    cfg, data = trial(frames, n_markers)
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


def write_trial(frames: int, folder: str, n_markers: int) -> None:
    """``trial(frames, n_markers)`` written to ``folder`` as trial.trc, trial.toml and the
    skeleton.bvh it names (in a process of its own: see ``from_file``)."""
    import numpy as np

    from ikfit._config import config_toml
    from ikfit.io._bvh import write_bvh
    from ikfit.io._trc import write_trc

    tmp = Path(folder)
    cfg, data = trial(frames, n_markers)
    write_trc(tmp / "trial.trc", data)
    write_bvh(tmp / "skeleton.bvh", cfg.skeleton, np.zeros((1, cfg.skeleton.n_channels)), 1 / 120)
    (tmp / "trial.toml").write_text(config_toml(cfg, "skeleton.bvh"))


def from_file(frames: int, out: str, n_markers: int, env: dict) -> dict:
    """``ikfit run trial.trc -c trial.toml`` of ``trial(frames, n_markers)`` as a user runs it:
    the CLI process's peak RSS and its summary's figures. The trial is written by a process of
    its own: a child's peak RSS counts the pages it shares with its parent between fork and
    exec, and this process, had it made the hour's trial, would be 2.5 GB at that moment (the
    figure measured for the hour before 2026-12-20 evening was that: this process's size)."""
    import re
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        subprocess.run([sys.executable, __file__, "--write", str(frames), str(tmp), "--markers",
                        str(n_markers)], env=env, check=True)  # fmt: skip
        cmd = [sys.executable, "-m", "ikfit._cli", "run", str(tmp / "trial.trc"), "-c",
               str(tmp / "trial.toml"), "-o", out]  # fmt: skip
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                text=True)  # fmt: skip
        text = proc.stdout.read()
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        if status != 0:
            raise SystemExit(f"ikfit run exited {status}:\n{text}")
    fps = re.search(r"([\d,]+) frames/s after compilation", text)
    return {
        "frames": frames, "wall_s": wall,
        "compile_s": float(re.search(r"compiling ([\d.]+) s", text).group(1)),
        "steady_fps": float(fps.group(1).replace(",", "")) if fps else None,
        "rms_mm": float(re.search(r"marker RMS ([\d.]+) mm", text).group(1)),
        "maxrss_mib": usage.ru_maxrss / 1024, "bvh_mib": os.path.getsize(out) / 2**20,
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, nargs="+", default=[43200, 86400])
    ap.add_argument("--full", action="store_true", help="also the 1-hour capture, 432,000 frames")
    ap.add_argument("--cache", help="keep compiled programs in this folder (as ikfit run does); "
                    "a second invocation then measures warm processes")  # fmt: skip
    ap.add_argument("--from-file", action="store_true",
                    help="write each trial as a TRC and convert it with the ikfit run CLI")
    ap.add_argument("--markers", type=int, default=40)
    ap.add_argument("--child", type=int)
    ap.add_argument("--write", nargs=2, metavar=("FRAMES", "FOLDER"))
    ap.add_argument("--out", default="/tmp/ikfit_bench_long.bvh")
    a = ap.parse_args()
    if a.child:
        return child(a.child, a.out, a.markers)
    if a.write:
        return write_trial(int(a.write[0]), a.write[1], a.markers)
    sizes = [*a.frames, *([432000] if a.full else [])]
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(ROOT / "src"),
           **({"BENCH_LONG_CACHE": a.cache, "IKFIT_CACHE_DIR": a.cache} if a.cache else {})}  # fmt: skip
    print(f"# {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"load {os.getloadavg()[0]:.1f}, {time.strftime('%Y-%m-%d')}")  # fmt: skip
    print(f"# command: python benchmarks/bench_long.py --frames {' '.join(map(str, a.frames))}"
          + (" --full" if a.full else "") + (f" --cache {a.cache}" if a.cache else "")
          + (" --from-file" if a.from_file else "") + f" --markers {a.markers}")  # fmt: skip
    print("# " + ("ikfit run FILE.trc -c FILE.toml, the whole CLI process (wall s, peak RSS) "
                  if a.from_file else "ikfit.run(data=...) in a subprocess ")
          + f"({a.markers} markers, 120 Hz, the default pipeline)")  # fmt: skip
    # frames/s after the first chunk: FitResult.steady_fps, the frames of the chunks after the
    # first over their time (the first chunk's call, compile s, compiles and runs its 2,048 rows)
    print(
        "| frames | capture | wall s | frames/s after the first chunk | compile s "
        "| RMS mm | peak RSS MiB | BVH MiB |"
    )
    print("|---|---|---|---|---|---|---|---|")
    rows = []
    for n in sizes:
        if a.from_file:
            d = from_file(n, a.out, a.markers, env)
        else:
            r = subprocess.run([sys.executable, __file__, "--child", str(n), "--out", a.out,
                                "--markers", str(a.markers)],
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
