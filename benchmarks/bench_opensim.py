"""ikfit and OpenSim's inverse kinematics side by side, on identical work.

    python benchmarks/bench_opensim.py [--cmu-frames 600]

For each trial, ikfit fits its prepared marker positions (the config's markers, skeleton units,
Y up) and ``ikfit._opensim.fit_opensim`` hands OpenSim 4.6's ``InverseKinematicsTool`` the same
problem: those positions as a TRC file, the ikfit skeleton and marker set as an OpenSim model
(one body per joint, CustomJoints with the BVH rotation order, markers at the same offsets, the
channels ikfit holds locked, ikfit's joint limits as clamped ranges), the same marker weights,
OpenSim's default accuracy (1e-5, as in the gait2354 setup). Both on one loss: OpenSim's IK is
weighted least squares, so ikfit fits with the config's options as plain least squares
(``SolverOptions.plain()``: no robust loss); the config's own options (the default's robust
loss, which discounts markers the model always misses and so has a higher plain RMS) are
printed in the last two columns. OpenSim's time is its tool's
``run()`` (reading the TRC and writing the .mot included, a small part). Printed: frames/s of both (ikfit after compilation, and its first call with the
compilation), their ratio, and the marker RMS of both, computed the same way for both (ikfit's
forward kinematics of each tool's angles against the TRC, mean over frames of the per-frame RMS
over present markers, mm; the two models agree to 1e-9 m, tests/test_opensim.py). OpenSim's
own reported RMS (its ``_ik_marker_errors.sto``) is printed as a check of that.

Trials: the demo (paper skeleton, 10 markers, 300 frames); the real gait2354 walk over OpenSim's
setup time range 0.4-1.6 s with ikfit's gait2354 preset (which carries the weights of
``subject01_Setup_IK.xml``); a full-body synthetic trial from the CMU motion (31 joints, 62
markers).
Without the ``opensim`` package the script says so and prints ikfit's figures alone.
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import ikfit
from ikfit._fit.channels import fixed_channels, free_channels
from ikfit._fit.driver import fit
from ikfit._kinematics import MarkerModel, model_markers_batch
from ikfit._opensim import fit_opensim
from ikfit._pipeline import prepare, read_input
from ikfit._units import unit_scale
from ikfit.io._angles import read_angles

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("IKFIT_SHARED_DATA", ROOT.parent / "shared" / "data"))


def frame_rms_mm(model: MarkerModel, channels: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Per-frame RMS (mm) over present markers of ``channels``' model markers."""
    p = model_markers_batch(model, channels)
    d = np.linalg.norm(p - positions, axis=2) * unit_scale(model.skeleton.unit, "mm")
    return np.sqrt(np.nanmean(d**2, axis=1))


def opensim_reported_rms_mm(out_dir: Path) -> float | None:
    sto = next(out_dir.glob("*_ik_marker_errors.sto"), None)
    if sto is None:
        return None
    labels, _, values = read_angles(sto)
    return float(np.mean(values[:, labels.index("marker_error_RMS")]) * 1000.0)


def one_trial(name, cfg, data, tmp: Path, time_range=None, have_opensim=True) -> dict:
    prep = prepare(data, cfg, clean=False)
    t = np.arange(prep.positions.shape[0]) / prep.rate
    sel = np.ones(t.shape, bool)
    if time_range is not None:
        sel = (t >= time_range[0] - 1e-9) & (t <= time_range[1] + 1e-9)
    positions = prep.positions[sel]
    model = prep.model

    def timed(options):
        kw = dict(weights=prep.weights, options=options, limits=cfg.limits)
        t0 = time.perf_counter()
        fit(model, positions, **kw)
        first_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        res = fit(model, positions, **kw)
        return res, first_s, time.perf_counter() - t0

    # OpenSim's IK is weighted least squares: ikfit on the same loss (its options as plain
    # least squares) is the like-for-like row; the config's own options (the default: a robust
    # loss that discounts markers the model always misses) are printed beside it
    res, first_s, fit_s = timed(cfg.solver.plain())
    own, _, own_s = timed(cfg.solver)
    n = res.n_frames
    free = free_channels(model, cfg.solver)
    row = {"trial": name, "frames": n, "markers": len(model.names), "free": len(free),
           "ikfit_fps": n / fit_s, "ikfit_first_fps": n / first_s,
           "ikfit_rms": float(np.nanmean(frame_rms_mm(model, res.channels, positions))),
           "own_fps": n / own_s,
           "own_rms": float(np.nanmean(frame_rms_mm(model, own.channels, positions))),
           "ikfit_at_limit": int(res.at_limit.any(axis=1).sum())}  # fmt: skip
    if not have_opensim:
        return row
    folder = tmp / re.sub(r"[^A-Za-z0-9]+", "_", name).strip("_")
    q_os, seconds = fit_opensim(model, positions, prep.rate, weights=prep.weights,
                                locked=fixed_channels(model, cfg.solver), limits=cfg.limits,
                                folder=folder, hinges=cfg.solver.hinge)  # fmt: skip
    row.update(opensim_fps=n / seconds,
               opensim_rms=float(np.nanmean(frame_rms_mm(model, q_os, positions))),
               opensim_reported_rms=opensim_reported_rms_mm(folder))  # fmt: skip
    return row


def cmu_trial(frames: int):
    from bench_accuracy import cmu_truth

    sk, _, _, nominal, p = cmu_truth(frames)
    names = tuple(m.name for m in nominal)
    data = ikfit.MarkerData(names, p * 10.0, 120.0, unit="mm", up="y", source="cmu-synthetic")
    cfg = ikfit.Config(skeleton=sk, markers=tuple(nominal))
    return cfg, data


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cmu-frames", type=int, default=600)
    args = ap.parse_args()
    try:
        import opensim

        have, version = True, opensim.__version__
    except ImportError:
        have, version = False, None
        print("opensim is NOT installed (pip install opensim==4.6): ikfit's figures only\n")
    import jax

    print(f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {platform.machine()}, "
          f"{os.cpu_count()} cores, Python {platform.python_version()}, jax {jax.__version__}, "
          f"opensim {version}")  # fmt: skip
    trials = []
    demo_cfg = ikfit.preset_config("paper")
    demo = ikfit.demo_markers()[0]
    trials.append(("demo (paper, 10 markers)", demo_cfg, demo, None))
    folder = DATA / "opensim-gait2354"
    if folder.is_dir():
        g = ikfit.preset_config("gait2354")
        walk = read_input(folder / "subject01_walk1.trc", g)
        trials.append(("gait2354 walk 0.4-1.6 s", g, walk, (0.4, 1.6)))
    if (DATA / "bvh" / "cmu_131_01.bvh").is_file():
        sys.path.insert(0, str(Path(__file__).parent))
        c, d = cmu_trial(args.cmu_frames)
        trials.append(("CMU full body synthetic", c, d, None))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, cfg, data, tr in trials:
            rows.append(one_trial(name, cfg, data, Path(tmp), tr, have))
    head = ("| trial | frames | markers | free channels | ikfit frames/s | ikfit 1st call frames/s"
            " | OpenSim frames/s | ratio | ratio (1st call) | ikfit RMS mm | OpenSim RMS mm"
            " | OpenSim's own RMS mm | >= 20x at <= RMS | ikfit, config's options: frames/s"
            " | RMS mm |")  # fmt: skip
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for r in rows:
        os_fps = r.get("opensim_fps")
        cells = [r["trial"], r["frames"], r["markers"], r["free"], f"{r['ikfit_fps']:,.0f}",
                 f"{r['ikfit_first_fps']:,.0f}",
                 f"{os_fps:,.1f}" if os_fps else "n/a",
                 f"{r['ikfit_fps'] / os_fps:,.0f}x" if os_fps else "n/a",
                 f"{r['ikfit_first_fps'] / os_fps:,.1f}x" if os_fps else "n/a",
                 f"{r['ikfit_rms']:.2f}",
                 f"{r['opensim_rms']:.2f}" if os_fps else "n/a",
                 f"{r['opensim_reported_rms']:.2f}" if r.get("opensim_reported_rms") else "n/a",
                 ("yes" if r["ikfit_fps"] >= 20 * os_fps and r["ikfit_rms"] <= r["opensim_rms"]
                  + 0.005 else "no") if os_fps else "n/a",
                 f"{r['own_fps']:,.0f}", f"{r['own_rms']:.2f}"]  # fmt: skip
        print("| " + " | ".join(str(c) for c in cells) + " |")


if __name__ == "__main__":
    main()
