"""Fitting methods side by side on the demo, synthetic truth and a real walk: one table.

    python benchmarks/bench_methods.py [--cmu-frames 600] [--plot methods.png]

Trials (``ikfit.compare``, one row per method x trial):
- ``demo``: the built-in treadmill walk (paper skeleton, 10 markers on the joints, 0.5 mm noise).
- ``paper noisy``: the demo's motion through ``ikfit.synth``: soft-tissue artefact 15 mm following
  the joint motion, 1 mm noise, 3 % gaps in runs, LKNE/RKNE swapped for half a second, nominal
  offsets 10 mm wrong (the seed paper's situation, made worse).
- ``CMU synthetic``: ``bench_accuracy.py``'s trial from the real CMU motion
  ``../shared/data/bvh/cmu_131_01.bvh`` (31 joints): 2 markers per joint (62), thigh soft tissue
  15 mm (10 mm elsewhere), 1 mm noise, 3 % gaps, offsets 10 mm wrong.
- ``gait2354 walk``: the real OpenSim example walk with ikfit's gait2354 preset (no truth).
Methods: the paper's analytic solver (where its 10 markers exist), plain least squares,
the robust fitter (Cauchy loss, jump/swap cleaning, limits), and OpenSim's IK on the same model
(``ikfit.Method("opensim")``) where the ``opensim`` package is installed.
Columns: marker RMS (mm), mean joint-centre error over the observed joints (mm), knee-flexion
RMSE (degrees, mean of left and right), the seed paper's two problems (leg-intersection frames,
abnormal-rotation frames), frames at a limit, frames/s after compilation.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

import ikfit
from ikfit._pipeline import read_input

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("IKFIT_SHARED_DATA", ROOT.parent / "shared" / "data"))

KNEES = {"Left Shin": "Xrotation", "Right Shin": "Xrotation", "LeftKnee": "Xrotation",
         "RightKnee": "Xrotation"}  # fmt: skip


def trials(cmu_frames: int) -> list[ikfit.Trial]:
    from ikfit._demo import demo_channels, demo_trial

    paper = ikfit.preset_config("paper")
    out = [demo_trial()]
    out.append(ikfit.synth(paper.skeleton, demo_channels(paper.skeleton, 300, 60.0), list(paper.markers), rate=60.0,
                           soft_tissue_mm=15.0, noise_mm=1.0, gaps=0.03,
                           swap=("LKNE", "RKNE", 100, 130), misplace_mm=10.0, seed=1,
                           name="paper noisy", config=paper))  # fmt: skip
    if (DATA / "bvh" / "cmu_131_01.bvh").is_file():
        sys.path.insert(0, str(Path(__file__).parent))
        from bench_accuracy import cmu_truth  # the accuracy benchmark's trial, the same seeds

        sk, q, _, nominal, p = cmu_truth(cmu_frames)
        data = ikfit.MarkerData(tuple(m.name for m in nominal), p * 10.0, 120.0, unit="mm",
                                up="y", source="cmu-synthetic")  # fmt: skip
        cfg = ikfit.Config(skeleton=sk, markers=tuple(nominal),
                           solver=ikfit.SolverOptions(max_steps=60))  # fmt: skip
        out.append(ikfit.Trial("CMU synthetic", data, cfg, truth=q))
    walk = DATA / "opensim-gait2354" / "subject01_walk1.trc"
    if walk.is_file():
        g = ikfit.preset_config("gait2354")
        out.append(ikfit.Trial("gait2354 walk", read_input(walk, g), g))
    return out


def knee_rmse(row: dict) -> float | None:
    vals = [v for k, v in row.items() if k.startswith("rmse_deg:")
            and tuple(k.split(":")[1:]) in KNEES.items()]  # fmt: skip
    return float(np.mean(vals)) if vals else None


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cmu-frames", type=int, default=600)
    ap.add_argument("--plot", help="also draw the noisy paper trial's curves per method (.png)")
    args = ap.parse_args()
    methods = dict(ikfit.METHODS)
    try:
        import opensim

        methods["opensim"] = ikfit.Method("opensim")
        version = opensim.__version__
    except ImportError:
        version = None
        print("opensim is NOT installed (pip install opensim==4.6): no OpenSim rows\n")
    import jax

    print(f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {platform.machine()}, "
          f"{os.cpu_count()} cores, Python {platform.python_version()}, jax {jax.__version__}, "
          f"opensim {version}; {' '.join(sys.argv)}\n")  # fmt: skip
    rows = ikfit.compare(trials(args.cmu_frames), methods)
    for r in rows:
        r["knee_rmse_deg"] = knee_rmse(r)
    cols = ["trial", "method", "frames", "marker_rms_mm", "joint_centre_error_mm",
            "knee_rmse_deg", "leg_intersection_frames", "abnormal_rotation_frames",
            "limit_hit_frames", "frames_per_s"]  # fmt: skip
    ok = [r for r in rows if "error" not in r]
    print(ikfit.rows_to_markdown(ok, cols))
    for r in rows:
        if "error" in r:
            print(f"\n{r['trial']} / {r['method']}: not applicable ({r['error']})")
    if args.plot:
        rows.plot(args.plot, trial="paper noisy")
        print(f"\nwrote {args.plot}")


if __name__ == "__main__":
    main()
