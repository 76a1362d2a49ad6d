"""Accuracy against known truth and against OpenSim's own numbers.

    python benchmarks/bench_accuracy.py [--frames 600]

(1) Synthetic truth from the real CMU motion (``../shared/data/bvh/cmu_131_01.bvh``, CMU's unit
    scaled to cm): 2 markers on every joint (62, offsets ~5 cm), thigh soft-tissue artefact 15 mm
    (10 mm elsewhere) following the joint motion, 1 mm noise, 3 % of samples missing in runs, and
    the nominal offsets the fitter is given 10 mm wrong. Plain least squares, the robust fitter
    (Cauchy loss, jump/swap cleaning) and the robust fitter after a calibration pass on the trial
    itself: mean joint-centre error (mm, every joint) and knee-flexion RMSE (degrees).
(2) The real OpenSim gait2354 walk calibrated on its static trial: marker RMS over 0.4-1.6 s
    (OpenSim 4.6's own IK reaches 21.9 mm mean RMS there with its scaled model, per the data's
    README) and limit hits.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path

import numpy as np

import ikfit
from ikfit._calibrate import calibrate
from ikfit._kinematics import MarkerModel
from ikfit._metrics import joint_positions
from ikfit._pipeline import fit_prepared, prepare, read_input
from ikfit._synth_artifacts import drop_gaps, misplace_offsets, soft_tissue_artifact, white_noise
from ikfit.solvers._least_squares import SolverOptions, fit, model_markers_batch

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("IKFIT_SHARED_DATA", ROOT.parent / "shared" / "data"))


def cmu_truth(frames: int, seed: int = 3):
    bvh = ikfit.read_bvh(DATA / "bvh" / "cmu_131_01.bvh", unit="cm")
    sk = bvh.skeleton.with_offsets(bvh.skeleton.offsets * 5.64)
    pos_cols = [i for i, (_, c) in enumerate(sk.channel_labels()) if c.endswith("position")]
    q = bvh.motion[:frames].copy()
    q[:, pos_cols] *= 5.64
    rng = np.random.default_rng(seed)
    markers = [ikfit.Marker(f"{j}_{k}", j, tuple(rng.normal(scale=5.0, size=3)))
               for j in sk.joint_names for k in range(2)]  # fmt: skip
    p = model_markers_batch(MarkerModel.build(sk, markers), q)
    amp = {j: (15.0 if j in ("LeftHip", "RightHip") else 10.0) for j in sk.joint_names}
    p = p + soft_tissue_artifact(sk, q, markers, amplitude_mm=amp, mm_per_unit=10.0, seed=seed)
    p = white_noise(p, 1.0, mm_per_unit=10.0, seed=seed)
    p = drop_gaps(p, 0.03, seed=seed)
    nominal = misplace_offsets(markers, 10.0, mm_per_unit=10.0, seed=seed)
    return sk, q, markers, nominal, p


def knee_flexion(sk, q):
    cols = [sk.channel_index(f"{s}Knee", "Xrotation") for s in ("Left", "Right")]
    return q[:, cols]


def synthetic(frames: int):
    sk, q, _, nominal, p = cmu_truth(frames)
    names = tuple(m.name for m in nominal)
    data = ikfit.MarkerData(names, p * 10.0, 120.0, unit="mm", up="y", source="cmu-synthetic")
    cfg = ikfit.Config(skeleton=sk, markers=tuple(nominal), solver=SolverOptions(max_steps=60))
    truth = joint_positions(sk, q)
    rows = []
    variants = [
        ("plain least squares", cfg, False, False),
        ("robust (Cauchy 20 mm + cleaning)",
         cfg.replace(solver=dataclasses.replace(cfg.solver, robust="cauchy")), True, False),
        ("robust + calibration on the trial",
         cfg.replace(solver=dataclasses.replace(cfg.solver, robust="cauchy")), True, True),
    ]  # fmt: skip
    for name, c, clean, calib in variants:
        prep = prepare(data, c, clean=clean)
        if calib:
            sub = calibrate(prep.model, prep.positions, options=c.solver, n_frames=30)
            c = sub.config(c)
            prep = prepare(data, c, clean=clean)
        res, skel = fit_prepared(prep, c)
        est = joint_positions(skel, res.channels)
        jc = np.linalg.norm(est - truth, axis=2).mean() * 10.0
        kf = np.sqrt(np.mean((knee_flexion(sk, res.channels) - knee_flexion(sk, q)) ** 2))
        rows.append((name, res.rms_mm(), jc, kf, int((~res.converged).sum())))
    print(f"(1) CMU synthetic truth, {frames} frames, {len(nominal)} markers")
    print(
        "| fitter | marker RMS mm | mean joint-centre error mm | knee flexion RMSE deg | not converged |"
    )
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]:.2f} | {r[2]:.2f} | {r[3]:.2f} | {r[4]} |")


def gait2354():
    folder = DATA / "opensim-gait2354"
    cfg = ikfit.preset_config("gait2354")
    static = prepare(read_input(folder / "subject01_static.trc", cfg), cfg)
    sub = calibrate(static.model, static.positions, options=cfg.solver, limits=cfg.limits)
    print("\n(2) OpenSim gait2354 walk, 0.4-1.6 s (OpenSim 4.6 IK: 21.9 mm mean RMS)")
    print("| config | mean frame RMS mm (0.4-1.6 s) | max mm | frames at a limit |")
    print("|---|---|---|---|")
    walk = read_input(folder / "subject01_walk1.trc", cfg)
    for name, c in (("gait2354 preset", cfg), ("calibrated on the static trial", sub.config(cfg))):
        prep = prepare(walk, c)
        res = fit(
            prep.model, prep.positions, weights=prep.weights, options=c.solver, limits=c.limits
        )
        t = np.arange(res.n_frames) / prep.rate
        sel = (t >= 0.4 - 1e-9) & (t <= 1.6 + 1e-9)
        hits = int(res.at_limit[sel].any(axis=1).sum())
        print(f"| {name} | {np.nanmean(res.frame_rms_mm()[sel]):.2f} | "
              f"{np.nanmax(res.residual_mm[sel]):.1f} | {hits} |")  # fmt: skip


def opensim_reference():
    """ikfit's hip, knee and ankle flexion on the gait2354 walk (preset calibrated on the static
    trial) against OpenSim's own IK result ``subject01_walk1_ik.mot`` over its 0.4-1.6 s."""
    from ikfit.io._angles import read_angles

    folder = DATA / "opensim-gait2354"
    cfg = ikfit.preset_config("gait2354")
    static = prepare(read_input(folder / "subject01_static.trc", cfg), cfg)
    sub = calibrate(static.model, static.positions, options=cfg.solver, limits=cfg.limits)
    c = sub.config(cfg)
    prep = prepare(read_input(folder / "subject01_walk1.trc", c), c)
    res = fit(prep.model, prep.positions, weights=prep.weights, options=c.solver, limits=c.limits)
    labels, t_ref, ref = read_angles(folder / "subject01_walk1_ik.mot")
    t = np.arange(res.n_frames) / prep.rate
    sk = c.skeleton
    pairs = [("hip_flexion_r", "femur_r", 1.0), ("knee_angle_r", "tibia_r", 1.0),
             ("ankle_angle_r", "talus_r", 1.0), ("hip_flexion_l", "femur_l", 1.0),
             ("knee_angle_l", "tibia_l", 1.0), ("ankle_angle_l", "talus_l", 1.0)]  # fmt: skip
    print("\n(3) gait2354 walk vs OpenSim's reference IK (subject01_walk1_ik.mot), 0.4-1.6 s")
    print(
        "| OpenSim coordinate | ikfit channel | correlation | RMS difference deg | mean offset deg |"
    )
    print("|---|---|---|---|---|")
    for name, joint, sign in pairs:
        ours = np.interp(t_ref, t, sign * res.channels[:, sk.channel_index(joint, "Zrotation")])
        theirs = ref[:, labels.index(name)]
        r = np.corrcoef(ours, theirs)[0, 1]
        d = ours - theirs
        print(f"| {name} | {joint} Zrotation | {r:.3f} | {np.sqrt(np.mean(d**2)):.1f} | "
              f"{d.mean():+.1f} |")  # fmt: skip


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=600)
    args = ap.parse_args()
    if not DATA.is_dir():
        sys.exit(f"real data not found at {DATA}")
    synthetic(args.frames)
    gait2354()
    opensim_reference()


if __name__ == "__main__":
    main()
