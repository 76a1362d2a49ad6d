"""Accuracy against known truth and against OpenSim's own numbers.

    python benchmarks/bench_accuracy.py [--frames 600]

(1) Synthetic truth from the real CMU motion (``../shared/data/bvh/cmu_131_01.bvh``, CMU's unit
    scaled to cm): 2 markers on every joint (62, offsets ~5 cm), thigh soft-tissue artefact 15 mm
    (10 mm elsewhere) following the joint motion, 1 mm noise, 3 % of samples missing in runs, and
    the nominal offsets the fitter is given 10 mm wrong (random directions). Plain least squares,
    the robust fitter (Cauchy loss, jump/swap cleaning, temporal prior), with and without
    soft-tissue slack, and after a calibration pass on the trial itself (with and without the
    gauge removal): mean joint-centre error (mm, every joint and End Site), knee-flexion RMSE
    (degrees) and the knee error's mean (bias) and standard deviation over the frames.
(2) The real OpenSim gait2354 walk calibrated on its static trial: marker RMS over 0.4-1.6 s
    and limit hits, beside OpenSim 4.6's own IK run with the example's setup file and scaled
    model (its own reported marker errors; needs the ``opensim`` package).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

import ikfit
from ikfit._calibrate import calibrate
from ikfit._fit.channels import channel_limits
from ikfit._fit.driver import fit
from ikfit._fit.options import SolverOptions
from ikfit._kinematics import MarkerModel, model_markers_batch
from ikfit._metrics import joint_positions
from ikfit._pipeline import fit_prepared, prepare, read_input
from ikfit._synth_artifacts import drop_gaps, misplace_offsets, soft_tissue_artifact, white_noise

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _bench import DATA, cmu_walk  # noqa: E402


def cmu_truth(frames: int, seed: int = 3, *, soft_tissue=True, noise=True, gaps=True,
              misplace=True):  # fmt: skip
    """The synthetic CMU trial with its artefacts; each can be left out (same seeds, so the rest
    are the same samples)."""
    sk, q, _ = cmu_walk(frames)
    rng = np.random.default_rng(seed)
    markers = [ikfit.Marker(f"{j}_{k}", j, tuple(rng.normal(scale=5.0, size=3)))
               for j in sk.joint_names for k in range(2)]  # fmt: skip
    p = model_markers_batch(MarkerModel.build(sk, markers), q)
    amp = {j: (15.0 if j in ("LeftHip", "RightHip") else 10.0) for j in sk.joint_names}
    # One seed each: with the markers' own seed, the misplacement directions would be the
    # offsets' own (every nominal offset the true one stretched radially by 10 mm).
    if soft_tissue:
        p = p + soft_tissue_artifact(sk, q, markers, amplitude_mm=amp, mm_per_unit=10.0,
                                     seed=seed + 1)  # fmt: skip
    if noise:
        p = white_noise(p, 1.0, mm_per_unit=10.0, seed=seed + 2)
    if gaps:
        p = drop_gaps(p, 0.03, seed=seed + 3)
    nominal = (
        misplace_offsets(markers, 10.0, mm_per_unit=10.0, seed=seed + 4) if misplace else markers
    )
    return sk, q, markers, nominal, p


def knee_flexion(sk, q):
    cols = [sk.channel_index(f"{s}Knee", "Xrotation") for s in ("Left", "Right")]
    return q[:, cols]


TARGET_JC_MM, TARGET_KNEE_DEG = 10.0, 2.0  # issue 3's targets for the robust fitter


def synthetic(frames: int):
    sk, q, _, nominal, p = cmu_truth(frames)
    names = tuple(m.name for m in nominal)
    data = ikfit.MarkerData(names, p * 10.0, 120.0, unit="mm", up="y", source="cmu-synthetic")
    # plain least squares pinned (no robust loss, the least prior), whatever the defaults
    cfg = ikfit.Config(skeleton=sk, markers=tuple(nominal),
                       solver=SolverOptions(max_steps=60, robust="none", prior=1e-6))  # fmt: skip
    # The robust fitter: Cauchy loss, jump/swap cleaning, and a temporal prior strong enough to
    # hold a segment whose markers are gone near its last pose (the default 1e-6 only keeps the
    # normal equations definite: with both shank markers in a gap the shank spins freely).
    robust = cfg.replace(solver=dataclasses.replace(cfg.solver, robust="cauchy", prior=0.03))
    # Soft-tissue slack as large as the skin moves: 15 mm on the thigh, 10 mm elsewhere.
    slack = robust.replace(markers=tuple(
        dataclasses.replace(m, slack_mm=15.0 if m.joint in ("LeftHip", "RightHip") else 10.0)
        for m in nominal))  # fmt: skip
    truth = joint_positions(sk, q)
    # (name, config, clean, calibration keywords or None). The skeleton is the subject's own
    # (CMU's lengths), so calibration fits the marker offsets only.
    variants = [
        ("plain least squares", cfg, False, None),
        ("robust (Cauchy 20 mm, cleaning, prior 1e-6 + hold)",
         cfg.replace(solver=dataclasses.replace(cfg.solver, robust="cauchy")), True, None),
        ("robust (Cauchy 20 mm, cleaning, prior 0.03)", robust, True, None),
        ("robust + slack (15 mm thigh, 10 mm elsewhere)", slack, True, None),
        ("robust + calibration on the trial, no gauge removal", robust, True,
         {"fit_scales": False, "gauge": False}),
        ("robust + calibration on the trial", robust, True, {"fit_scales": False}),
        ("robust + calibration + slack", slack, True, {"fit_scales": False}),
    ]  # fmt: skip
    rows = []
    for name, c, clean, calib in variants:
        prep = prepare(data, c, clean=clean)
        if calib is not None:
            sub = calibrate(prep.model, prep.positions, options=c.solver, n_frames=30,
                            markers=c.markers, **calib)  # fmt: skip
            c = sub.config(c)
            prep = prepare(data, c, clean=clean)
        res, skel = fit_prepared(prep, c)
        est = joint_positions(skel, res.channels)
        jc = np.linalg.norm(est - truth, axis=2).mean() * 10.0
        err = knee_flexion(sk, res.channels) - knee_flexion(sk, q)  # (frames, L/R) degrees
        kf = float(np.sqrt(np.mean(err**2)))
        rows.append((name, res.rms_mm(), jc, kf, err.mean(axis=0), err.std(axis=0),
                     int((~res.converged).sum())))  # fmt: skip
    print(f"(1) CMU synthetic truth, {frames} frames, {len(nominal)} markers; targets: joint "
          f"centres <= {TARGET_JC_MM:g} mm and knee flexion RMSE <= {TARGET_KNEE_DEG:g} deg")  # fmt: skip
    print("| fitter | marker RMS mm | mean joint-centre error mm | knee flexion RMSE deg "
          "| knee error mean L/R deg | knee error std L/R deg | not converged | targets |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for name, rms, jc, kf, mean, std, bad in rows:
        met = "met" if jc <= TARGET_JC_MM and kf <= TARGET_KNEE_DEG else "not met"
        print(f"| {name} | {rms:.2f} | {jc:.2f} | {kf:.2f} | {mean[0]:+.2f} / {mean[1]:+.2f} | "
              f"{std[0]:.2f} / {std[1]:.2f} | {bad} | {met} |")  # fmt: skip


def breakdown(frames: int):
    """Where the knee error comes from: the synthetic CMU trial with one artefact at a time,
    fitted by the robust fitter of table (1), and where gaps are among them by least squares with
    the least prior too (where both shank markers are gone, the velocity prior holds the shank)."""
    cases = [
        ("1 mm noise alone", dict(soft_tissue=False, gaps=False, misplace=False)),
        ("soft tissue alone (true offsets)", dict(noise=False, gaps=False, misplace=False)),
        ("soft tissue + noise (true offsets)", dict(gaps=False, misplace=False)),
        ("10 mm offset error alone", dict(soft_tissue=False, noise=False, gaps=False)),
        ("3 % gaps alone", dict(soft_tissue=False, noise=False, misplace=False)),
        ("all four (table 1)", {}),
    ]
    plain = SolverOptions(max_steps=60, robust="none", prior=1e-6)
    robust = dataclasses.replace(plain, robust="cauchy", prior=0.03)
    print(f"\n(1b) Where the knee error comes from: CMU synthetic truth, {frames} frames, one "
          "artefact at a time")  # fmt: skip
    print("| artefacts | fitter | knee flexion RMSE deg | knee error mean L/R deg "
          "| knee error std L/R deg | worst knee error deg | frames off by > 10 deg |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for name, kw in cases:
        sk, q, _, nominal, p = cmu_truth(frames, **kw)
        data = ikfit.MarkerData(tuple(m.name for m in nominal), p * 10.0, 120.0, unit="mm",
                                up="y", source="cmu-synthetic")  # fmt: skip
        fitters = [("robust, prior 0.03", robust, True)]
        if "gaps" in name or not kw:
            fitters.append(("least squares, prior 1e-6", plain, False))
        for label, opts, clean in fitters:
            cfg = ikfit.Config(skeleton=sk, markers=tuple(nominal), solver=opts)
            res, _ = fit_prepared(prepare(data, cfg, clean=clean), cfg)
            err = knee_flexion(sk, res.channels) - knee_flexion(sk, q)
            print(f"| {name} | {label} | {np.sqrt(np.mean(err**2)):.2f} | "
                  f"{err.mean(axis=0)[0]:+.2f} / {err.mean(axis=0)[1]:+.2f} | "
                  f"{err.std(axis=0)[0]:.2f} / {err.std(axis=0)[1]:.2f} | "
                  f"{np.abs(err).max():.1f} | {int((np.abs(err) > 10).any(axis=1).sum())} |")  # fmt: skip


def opensim_setup_rms_mm() -> float | None:
    """OpenSim's IK as the example runs it (its setup file: weights, accuracy, 0.4-1.6 s; its
    scaled model), and the mean over frames of the RMS marker error it reports."""
    import tempfile

    from bench_opensim import opensim_reported_rms_mm
    from ikfit._opensim import import_opensim

    try:
        osim = import_opensim()
    except ikfit.IkfitError:
        return None
    folder = DATA / "opensim-gait2354"
    with tempfile.TemporaryDirectory() as out:
        tool = osim.InverseKinematicsTool(str(folder / "subject01_Setup_IK.xml"))
        tool.setModel(osim.Model(str(folder / "subject01_simbody.osim")))
        tool.setMarkerDataFileName(str(folder / "subject01_walk1.trc"))
        tool.setResultsDir(out)
        tool.setOutputMotionFileName(str(Path(out) / "walk_ik.mot"))
        tool.set_report_errors(True)
        if not tool.run():
            return None
        return opensim_reported_rms_mm(Path(out))


def gait2354():
    folder = DATA / "opensim-gait2354"
    cfg = ikfit.preset_config("gait2354")
    static = prepare(read_input(folder / "subject01_static.trc", cfg), cfg)
    sub = calibrate(
        static.model, static.positions, options=cfg.solver, limits=cfg.limits, markers=cfg.markers
    )
    theirs = opensim_setup_rms_mm()
    print("\n(2) OpenSim gait2354 walk, 0.4-1.6 s; OpenSim's own IK (subject01_Setup_IK.xml, "
          "its scaled model): " + ("opensim not installed" if theirs is None else
                                   f"{theirs:.2f} mm mean frame RMS"))  # fmt: skip
    print("| config | mean frame RMS mm (0.4-1.6 s) | max mm | frames held at a limit "
          "| samples outside a limit |")  # fmt: skip
    print("|---|---|---|---|---|")
    walk = read_input(folder / "subject01_walk1.trc", cfg)
    for name, c in (("gait2354 preset", cfg), ("calibrated on the static trial", sub.config(cfg))):
        prep = prepare(walk, c)
        res = fit(
            prep.model, prep.positions, weights=prep.weights, options=c.solver, limits=c.limits
        )
        t = np.arange(res.n_frames) / prep.rate
        sel = (t >= 0.4 - 1e-9) & (t <= 1.6 + 1e-9)
        hits = int(res.at_limit[sel].any(axis=1).sum())
        lo, hi = channel_limits(c.skeleton, c.limits)
        q = res.channels[sel]
        outside = int(((q < lo - 1e-6) | (q > hi + 1e-6)).sum())
        print(f"| {name} | {np.nanmean(res.frame_rms_mm()[sel]):.2f} | "
              f"{np.nanmax(res.residual_mm[sel]):.1f} | {hits} | {outside} |")  # fmt: skip


def opensim_reference():
    """ikfit's hip, knee and ankle flexion on the gait2354 walk (preset calibrated on the static
    trial) against OpenSim's own IK result ``subject01_walk1_ik.mot`` over its 0.4-1.6 s."""
    from ikfit.io._angles import read_angles

    folder = DATA / "opensim-gait2354"
    cfg = ikfit.preset_config("gait2354")
    static = prepare(read_input(folder / "subject01_static.trc", cfg), cfg)
    sub = calibrate(
        static.model, static.positions, options=cfg.solver, limits=cfg.limits, markers=cfg.markers
    )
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

    def ours(joint):
        return np.interp(t_ref, t, res.channels[:, sk.channel_index(joint, "Zrotation")])

    def row(name, label, a, b):
        d = a - b
        print(f"| {name} | {label} | {np.corrcoef(a, b)[0, 1]:.3f} | "
              f"{np.sqrt(np.mean(d**2)):.1f} | {d.mean():+.1f} |")  # fmt: skip

    for name, joint, sign in pairs + [("pelvis_tilt", "pelvis", 1.0)]:
        row(name, f"{joint} Zrotation", sign * ours(joint), ref[:, labels.index(name)])
    # The hip flexion offset is the pelvis tilt's, opposite: the thigh's own sagittal angle in
    # the room (pelvis tilt + hip flexion) agrees between the two models.
    for side in ("r", "l"):
        row(f"pelvis_tilt + hip_flexion_{side} (thigh in the room)",
            f"pelvis + femur_{side} Zrotation", ours("pelvis") + ours(f"femur_{side}"),
            ref[:, labels.index("pelvis_tilt")] + ref[:, labels.index(f"hip_flexion_{side}")])  # fmt: skip


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--breakdown-frames", type=int, default=300,
                    help="frames of the one-artefact-at-a-time table (1b); 0 leaves it out")  # fmt: skip
    ap.add_argument("--only-breakdown", action="store_true")
    args = ap.parse_args()
    if not DATA.is_dir():
        sys.exit(f"real data not found at {DATA}")
    print(f"command: python benchmarks/bench_accuracy.py --frames {args.frames} "
          f"--breakdown-frames {args.breakdown_frames}" + " --only-breakdown" * args.only_breakdown)  # fmt: skip
    if not args.only_breakdown:
        synthetic(args.frames)
    if args.breakdown_frames:
        breakdown(args.breakdown_frames)
    if not args.only_breakdown:
        gait2354()
        opensim_reference()


if __name__ == "__main__":
    main()
