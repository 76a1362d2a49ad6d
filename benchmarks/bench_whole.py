"""Issue 16's whole-process target: ``ikfit run`` of a ~4,000-frame full-body trial from the shell,
against OpenSim's IK on the same problem (``ikfit run --method opensim``: the same reading,
cleaning, calibration and writing, OpenSim 4.6's ``InverseKinematicsTool`` fitting the
calibrated model in place of ikfit's fit), whole processes, start-up included.

    python benchmarks/bench_whole.py [--copies 4] [--repeat 3] [--skip-opensim]

The trial: the shared CMU walk (994 frames, 120 Hz) scaled to centimetres (x 5.64, as
``_bench.cmu_walk``), tiled ``--copies`` times, and ``ikfit synth``'s default artefacts
on 2 markers a joint (62 markers: 10 mm soft tissue, 1 mm noise (``--noise 1``), 3 % gaps,
offsets 10 mm off; seed 0), written to a temporary folder with its config. ikfit runs with an
empty persistent cache first (cold), then ``--repeat`` times with it warm (median); OpenSim's
process runs once (it has nothing to cache; ~4 min for 3,976 frames here). Prints each
process's seconds, frames/s, peak RSS, the marker RMS and joint-centre error against the truth
from the run's BVH, and the ratios of ikfit's frames/s to OpenSim's measured in this run.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from _bench import ROOT, cmu_walk, start


def make_trial(folder: Path, copies: int) -> int:
    import ikfit

    sk, q, frame_time = cmu_walk()
    q = np.concatenate([q] * copies)
    ikfit.write_bvh(folder / "truth.bvh", sk, q, frame_time)
    ikfit_cli(["synth", str(folder / "truth.bvh"), "-o", str(folder / "trial.trc"), "--noise", "1",
               "--seed", "0"], folder / "unused-cache")  # fmt: skip
    return len(q)


def ikfit_cli(args: list[str], cache: Path) -> tuple[float, float, str]:
    """(wall seconds, peak RSS MiB (``os.wait4``'s of that process), stdout) of one whole
    ``ikfit`` process."""
    env = {**os.environ, "IKFIT_CACHE_DIR": str(cache), "PYTHONPATH": str(ROOT / "src")}
    with tempfile.TemporaryFile(mode="w+") as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-m", "ikfit._cli", *args], env=env,
                                stdout=subprocess.PIPE, stderr=err, text=True)  # fmt: skip
        out = proc.stdout.read()
        _, status, usage = os.wait4(proc.pid, 0)
        seconds = time.perf_counter() - t0
        code = os.waitstatus_to_exitcode(status)
        if code not in (0, 1):
            err.seek(0)
            sys.exit(f"ikfit {' '.join(args)} failed ({code}): {err.read().strip()[-400:]}")
    return seconds, usage.ru_maxrss / 1024, out


def accuracy(folder: Path, bvh: Path) -> float:
    """Mean joint-centre error (mm) of the run's BVH over the joints the markers observe,
    against the truth."""
    import ikfit
    from ikfit._compare import observed_joints
    from ikfit._metrics import joint_positions

    truth = ikfit.read_bvh(folder / "truth.bvh", unit="cm")
    ours = ikfit.read_bvh(bvh, unit="cm")
    cfg = ikfit.load_config(folder / "trial.toml")
    joints = observed_joints(cfg.skeleton, cfg.markers)
    a = joint_positions(truth.skeleton, truth.motion)[:, joints]
    b = joint_positions(ours.skeleton, ours.motion)[:, joints]
    return float(np.mean(np.linalg.norm(a - b, axis=2)) * 10.0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--copies", type=int, default=4)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--skip-opensim", action="store_true")
    a = ap.parse_args()
    start("bench_whole.py" + (f" --copies {a.copies}" if a.copies != 4 else "")
          + (f" --repeat {a.repeat}" if a.repeat != 3 else "")
          + (" --skip-opensim" if a.skip_opensim else ""))  # fmt: skip
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        frames = make_trial(tmp, a.copies)
        cache = tmp / "cache"
        run = ["run", str(tmp / "trial.trc"), "-c", str(tmp / "trial.toml")]
        cold = ikfit_cli([*run, "-o", str(tmp / "cold.bvh")], cache)
        rows.append(("ikfit run, cache empty", cold[0], cold[1], cold[2], tmp / "cold.bvh"))
        warm = [ikfit_cli([*run, "-o", str(tmp / f"warm{k}.bvh")], cache) for k in range(a.repeat)]
        mid = sorted(range(a.repeat), key=lambda k: warm[k][0])[a.repeat // 2]
        rows.append((f"ikfit run, cache warm (median of {a.repeat}: "
                     f"{', '.join(f'{w[0]:.2f}' for w in warm)} s)", warm[mid][0], warm[mid][1],
                     warm[mid][2], tmp / f"warm{mid}.bvh"))  # fmt: skip
        if not a.skip_opensim:
            try:
                import opensim  # noqa: F401
            except ImportError:
                print("opensim is not installed (pip install opensim==4.6): ikfit's rows only")
            else:
                osim = ikfit_cli([*run, "--method", "opensim", "-o", str(tmp / "osim.bvh")], cache)
                rows.append(("ikfit run --method opensim", osim[0], osim[1], osim[2],
                             tmp / "osim.bvh"))  # fmt: skip
        print(f"\n{frames} frames, 62 markers, 120 Hz; whole processes, start-up included\n")
        print("| process | seconds | frames/s | peak RSS MiB | marker RMS mm | joint centres mm "
              "| frames/s / OpenSim's |")  # fmt: skip
        print("|---|---|---|---|---|---|---|")
        base = frames / rows[-1][1] if rows[-1][0].endswith("opensim") else None
        for name, seconds, rss, out, bvh in rows:
            rms = next((ln.split()[2] for ln in out.splitlines() if ln.startswith("marker RMS")),
                       "?")  # fmt: skip
            fps = frames / seconds
            ratio = f"{fps / base:.1f}x" if base else "n/a"
            print(f"| {name} | {seconds:.2f} | {fps:,.0f} | {rss:,.0f} | {rms} "
                  f"| {accuracy(tmp, bvh):.2f} | {ratio} |")  # fmt: skip
    print("\nissue 16's target: the warm row >= 20x OpenSim's frames/s")


if __name__ == "__main__":
    main()
