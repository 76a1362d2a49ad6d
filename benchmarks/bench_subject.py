"""The subject model identified from the data, as the default command does it (issue "Real
captures come out right by default").

    python benchmarks/bench_subject.py [--frames 600] [--seeds 3 4 5] [--repeat 3] [--skip-cost]
                                       [--knee-parts]

(1) Synthetic truth from the shared CMU walk (``bench_accuracy.cmu_truth``: 62 markers, 2 on
    every joint ~5 cm off it, thigh soft tissue 15 mm and 10 mm elsewhere, 1 mm noise, 3 % gaps,
    nominal offsets 10 mm wrong), seeds given, at 120 Hz and resampled to 30 Hz: ``ikfit.run``
    as it is (calibrated on the trial), with ``self_calibrate=False`` (the nominal model) and
    with ``method="lsq"`` (plain least squares). Mean joint-centre error over the joints the
    markers observe (mm) and knee-flexion RMSE (deg) against the truth; calibrated <=
    uncalibrated is checked seed by seed.
(1b) With ``--knee-parts``: the knee error at 120 Hz split into its mean and spread, on the trial
    of (1), with the nominal offsets right, and without soft tissue (``knee_parts``).
(2) Every lab capture of ``../shared/data`` (C3D, CSV, TRC), no config and no flags: marker
    RMS, frames held at a joint limit, the verdict, and what calibration said.
(2b) The pyCGM2 walk scaled about its centre, 0.45 to 1.3 times (a child to a tall adult): the
    figure scale calibration finds and the angles against pyCGM2's (``figures``).
(2c) The mirror test on every lab capture, as labelled, sides swapped, an axis negated
    (``mirrored``).
(3) The pyCGM2 C3D's own CGM / Plug-in Gait angles (``LKneeAngles``, ``LHipAngles``,
    ``LAnkleAngles`` and their ``_CGM_2.4`` twins, stored by pyCGM2 in the file): ikfit's
    flexion channels on ``plug-in-gait-lower`` (knee +X flexion; hip and ankle +X extension and
    plantarflexion, so their negatives) against them: correlation, RMS difference, mean offset;
    under the file's names and under a Qualisys lab's (``qualisys_names``).
(4) The gait2354 walk against OpenSim's reference IK (``subject01_walk1_ik.mot``, 0.4-1.6 s):
    hip, knee and ankle flexion, default run and with ``--static subject01_static.trc``; and the
    mean frame marker RMS over those frames against OpenSim's own 21.94 mm (bench_accuracy).
    Also with ``--no-calibrate``, the preset as it is -- OpenSim's own scaled model and marker
    placement, the model the reference was computed on -- with its ankles hinged
    (``[solver.hinge]``, as the reference's IK setup holds the subtalar) and not. And OpenSim's
    own IK on the subject the default calibrated (``--method opensim``, needs ``opensim``): where
    it agrees with the default and not with the reference, the model differs, not the solver.
(4b) A capture whose truth is OpenSim's reference: the markers of OpenSim's own scaled model
    moved through the reference .mot (``_opensim.markers_from_mot``), noise and gaps, the preset
    as it is and with its offsets 10 mm wrong; the default and ``--no-calibrate`` against the
    .mot (needs ``opensim``).
(5) Whole-process cost, persistent compilation cache warm (one run first to fill it): ``ikfit
    run FILE`` against ``ikfit run FILE --no-calibrate``, and ``ikfit calibrate STATIC`` against
    ``ikfit run STATIC --no-calibrate``, median of ``--repeat`` runs each.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

import ikfit
from ikfit._compare import observed_joints
from ikfit._metrics import joint_positions
from ikfit._synth_layouts import qualisys_names, resample, swapped_sides
from ikfit.io._angles import PIG_FLEXION, plug_in_gait_flexion, read_c3d_angles

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _bench import start  # noqa: E402
from bench_accuracy import DATA, cmu_truth, knee_flexion  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FILES = ["c3d/vicon370_gait-raw.c3d", "c3d/vicon-nexus_pycgm2-cgm24_walking01.c3d",
         "c3d/motion-analysis_helen-hayes_walk1.c3d", "csv/vicon_trajectories_static.csv",
         "opensim-gait2354/subject01_walk1.trc", "opensim-gait2354/subject01_static.trc"]  # fmt: skip


def _verdict(r) -> str:
    """'ok', 'ok, 1 check' (markers the fit does not follow in a stretch of frames) or
    'IMPLAUSIBLE'."""
    checks = len(getattr(r, "checks", ()))  # (commits before the checks have none)
    return "IMPLAUSIBLE" if not r.ok else f"ok, {checks} check{'s' * (checks > 1)}" if checks else "ok"


def _quiet_run(*args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ikfit.run(*args, **kwargs)


def synthetic(frames: int, seeds):
    print(f"(1) CMU synthetic truth, {frames} frames at 120 Hz (and resampled to 30 Hz), 62 "
          "markers; targets: joint centres <= 8 mm, knee flexion RMSE <= 1.5 deg, calibrated "
          "<= uncalibrated")  # fmt: skip
    print("| rate Hz | seed | fit | marker RMS mm | joint-centre error mm | knee flexion RMSE deg "
          "| verdict |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    worse = []
    for rate in (120, 30):
        for seed in seeds:
            sk, q, _, nominal, p = cmu_truth(frames, seed)
            if rate != 120:
                t = np.arange(len(q)) / 120.0
                q = resample(q, 120.0, rate)
                t2 = np.arange(len(q)) / rate
                # the markers resampled too (a gap stays a gap: NaN spreads to its neighbours)
                p = np.stack([np.stack([np.interp(t2, t, p[:, m, k]) for k in range(3)], -1)
                              for m in range(p.shape[1])], axis=1)  # fmt: skip
            names = tuple(m.name for m in nominal)
            data = ikfit.MarkerData(names, p * 10.0, float(rate), unit="mm", up="y",
                                    source=f"cmu-{seed}")  # fmt: skip
            cfg = ikfit.Config(skeleton=sk, markers=tuple(nominal))
            seen = observed_joints(sk, nominal)
            truth = joint_positions(sk, q)[:, seen]
            row = {}
            for name, kw in (("default (calibrated)", {}), ("nominal", {"self_calibrate": False}),
                             ("plain least squares", {"method": "lsq"})):  # fmt: skip
                r = _quiet_run(data=data, config=cfg, **kw)
                est = joint_positions(r.skeleton, r.fit.channels)[:, seen]
                jc = float(np.linalg.norm(est - truth, axis=2).mean() * 10.0)
                kf = float(np.sqrt(np.nanmean((knee_flexion(sk, r.fit.channels)
                                               - knee_flexion(sk, q)) ** 2)))  # fmt: skip
                row[name] = (jc, kf)
                print(f"| {rate} | {seed} | {name} | {r.fit.rms_mm():.1f} | {jc:.2f} | {kf:.2f} "
                      f"| {_verdict(r)} |")  # fmt: skip
            (jc_c, kf_c), (jc_n, kf_n) = row["default (calibrated)"], row["nominal"]
            if jc_c > jc_n or kf_c > kf_n:
                worse.append(f"{rate} Hz seed {seed}")
    print("calibrated <= uncalibrated on every seed: "
          + ("yes" if not worse else "no (" + ", ".join(worse) + ")"))  # fmt: skip


def knee_parts(frames: int, seeds):
    """(1b) What the knee-flexion error of (1) at 120 Hz is made of: its mean (the flexion zero,
    the gauge calibration pins) and its spread per knee, on the trial as (1), with the nominal
    offsets right (no misplacement) and without soft tissue (``cmu_truth``'s switches; the
    other artefacts' samples are the same)."""
    print(f"\n(1b) knee flexion error (deg) of the default at 120 Hz, {frames} frames: RMSE, "
          "then mean / standard deviation of the left and right knee")  # fmt: skip
    print("| seed | trial | RMSE | left mean / sd | right mean / sd |")
    print("|---|---|---|---|---|")
    for seed in seeds:
        for name, kw in (("as (1)", {}), ("nominal offsets right", {"misplace": False}),
                         ("no soft tissue", {"soft_tissue": False})):  # fmt: skip
            sk, q, _, nominal, p = cmu_truth(frames, seed, **kw)
            data = ikfit.MarkerData(tuple(m.name for m in nominal), p * 10.0, 120.0, unit="mm",
                                    up="y", source=f"cmu-{seed}")  # fmt: skip
            r = _quiet_run(data=data, config=ikfit.Config(skeleton=sk, markers=tuple(nominal)))
            e = knee_flexion(sk, r.fit.channels) - knee_flexion(sk, q)
            mean, sd = np.nanmean(e, axis=0), np.nanstd(e, axis=0)
            print(f"| {seed} | {name} | {np.sqrt(np.nanmean(e**2)):.2f} | {mean[0]:+.2f} / "
                  f"{sd[0]:.2f} | {mean[1]:+.2f} / {sd[1]:.2f} |")  # fmt: skip


def lab_files():
    print("\n(2) real captures, `ikfit run FILE` with no config and no flags; targets for every "
          "lab C3D and CSV: marker RMS <= 15 mm, <= 10 % of frames at a limit")  # fmt: skip
    print("| file | preset | marker RMS mm | frames at a limit | not converged | verdict | "
          "subject |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for rel in FILES:
            path = DATA / rel
            r = _quiet_run(path, output=Path(tmp) / (path.stem + ".bvh"))
            f = r.fit
            preset = r.chosen.preset if r.chosen is not None else r.config.name
            at = 100.0 * f.at_limit.any(axis=1).mean()
            print(f"| {path.name} | {preset} | {f.rms_mm():.1f} | {at:.1f} % | "
                  f"{int((~f.converged & ~f.sparse).sum())} | {_verdict(r)} "
                  f"| {r.calibration} |")  # fmt: skip
    mirrored()


def mirrored():
    """(2c) The mirror test (``diagnostics.mirror_fits``) on every lab capture as labelled, with
    its sides swapped and with one axis negated: the pelvis and legs' residual (mm) aligned to the
    nominal model as they are / mirrored; a capture is said mirrored where the second is below
    half the first (and the first beyond 50 mm)."""
    from ikfit._pipeline.diagnostics import mirror_fits
    from ikfit._pipeline.inputs import choose_config, prepare

    print("\n(2c) the mirror test: residual as labelled / mirrored, mm (median of the frames)")
    print("| file | as labelled | sides swapped | an axis negated |")
    print("|---|---|---|---|")
    for rel in FILES:
        data = ikfit.read_markers(DATA / rel)
        cells = []
        for d in (data, data.replace(names=swapped_sides(data.names)),
                  data.replace(positions=data.positions * np.float32([-1, 1, 1]))):  # fmt: skip
            cfg, _ = choose_config(d)
            fits = mirror_fits(prepare(d, cfg), cfg.markers)
            cells.append("-" if fits is None else f"{fits[0]:.0f} / {fits[1]:.0f}")
        print(f"| {Path(rel).name} | " + " | ".join(cells) + " |")


def figures():
    """(2b) The pyCGM2 walk scaled about its centre (a child of 0.45 x its size, ~0.8 m, to an
    adult of 1.3 x): the default's figure scale, marker RMS, verdict, and hip, knee and ankle
    flexion against the angles pyCGM2 stored for the file as it is (correlation / RMS deg)."""
    path = DATA / "c3d" / "vicon-nexus_pycgm2-cgm24_walking01.c3d"
    stored = read_c3d_angles(path)
    data = ikfit.read_markers(path)
    centre = np.nanmean(data.positions, axis=(0, 1))
    print(f"\n(2b) {path.name} scaled about its centre: the default against pyCGM2's angles "
          "(r / RMS deg)")  # fmt: skip
    print("| size | figure scale | marker RMS mm | verdict | hip L | knee L | ankle L | hip R | "
          "knee R | ankle R |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|")
    for k in (0.45, 0.55, 0.75, 1.0, 1.3):
        r = _quiet_run(data=data.replace(positions=(data.positions - centre) * k + centre))
        scale = np.mean(list(r.subject.scales.values())) if r.subject else float("nan")
        cells = [f"{cor:.3f} / {rms:.1f}" for cor, rms, _ in
                 (_stats(*pair) for pair in plug_in_gait_flexion(r.skeleton, r.fit.channels, stored).values())]  # fmt: skip
        print(f"| {k:g} | {scale:.3f} | {r.fit.rms_mm():.2f} | {_verdict(r)} | "
              + " | ".join(cells) + " |")  # fmt: skip


def _stats(a, b) -> tuple[float, float, float]:
    ok = np.isfinite(a) & np.isfinite(b)
    d = a[ok] - b[ok]
    return float(np.corrcoef(a[ok], b[ok])[0, 1]), float(np.sqrt(np.mean(d**2))), float(d.mean())


def plug_in_gait():
    path = DATA / "c3d" / "vicon-nexus_pycgm2-cgm24_walking01.c3d"
    stored = read_c3d_angles(path)
    data = ikfit.read_markers(path)
    print(f"\n(3) {path.name}: ikfit (default run) against the angles pyCGM2 stored in the file, "
          "under the file's names and under a Qualisys lab's (``_synth_layouts.qualisys_names``: "
          "no preset matches, the markers placed by name); targets: knee and hip flexion r >= "
          "0.99, RMS <= 5 deg")  # fmt: skip
    print("| names | angle | reference | correlation | RMS difference deg | mean offset (ikfit - "
          "ref) deg |")  # fmt: skip
    print("|---|---|---|---|---|---|")
    for names, d in (("the file's", data), ("Qualisys", data.replace(names=qualisys_names(data.names)))):
        r = _quiet_run(data=d)
        for suffix in ("", "_CGM_2.4"):
            for joint, (ours, ref) in plug_in_gait_flexion(r.skeleton, r.fit.channels, stored,
                                                           suffix).items():  # fmt: skip
                cor, rms, off = _stats(ours, ref)
                label = next(lab for j, lab, _ in PIG_FLEXION if joint.endswith(j))
                print(f"| {names} | {joint} flexion | {joint[0]}{label}{suffix} | {cor:.3f} | "
                      f"{rms:.1f} | {off:+.1f} |")  # fmt: skip


def gait2354_reference():
    from ikfit.io._angles import read_angles

    folder = DATA / "opensim-gait2354"
    labels, t_ref, ref = read_angles(folder / "subject01_walk1_ik.mot")
    print("\n(4) gait2354 walk against OpenSim's reference IK (subject01_walk1_ik.mot), 0.4-1.6 s;"
          " targets: hip, knee and ankle flexion r >= 0.99, RMS <= 3 deg; with the static "
          "trial, marker RMS below OpenSim's 21.94 mm")  # fmt: skip
    print("| run | coordinate | correlation | RMS difference deg | mean offset deg |")
    print("|---|---|---|---|---|")
    rms_rows = []
    free_ankle = ikfit.preset_config("gait2354")
    free_ankle = free_ankle.replace(solver=dataclasses.replace(free_ankle.solver, hinge=()))
    runs = [("default", {}), ("--static", {"static": folder / "subject01_static.trc"}),
            ("--no-calibrate (OpenSim's scaled model)", {"self_calibrate": False}),
            ("--no-calibrate, ankle not hinged", {"self_calibrate": False, "config": free_ankle})]
    if importlib.util.find_spec("opensim") is not None:
        runs.append(("OpenSim's IK on the default's calibrated model", {"method": "opensim"}))
    subject, fits = None, {}
    for name, kw in runs:
        if kw.get("method") == "opensim":  # the same subject: what differs is the solver only
            kw = {**kw, "config": subject.config(ikfit.preset_config("gait2354"))}
        r = _quiet_run(data=ikfit.read_markers(folder / "subject01_walk1.trc"), **kw)
        subject = r.subject if name == "default" else subject
        fits[name] = r
        t = np.arange(r.fit.n_frames) / r.rate
        sel = (t >= 0.4 - 1e-9) & (t <= 1.6 + 1e-9)
        rms_rows.append((name, float(np.nanmean(r.fit.frame_rms_mm()[sel]))))
        sk = r.skeleton
        for coord, joint in (("hip_flexion_r", "femur_r"), ("knee_angle_r", "tibia_r"),
                             ("ankle_angle_r", "talus_r"), ("hip_flexion_l", "femur_l"),
                             ("knee_angle_l", "tibia_l"), ("ankle_angle_l", "talus_l"),
                             ("pelvis_tilt", "pelvis")):  # fmt: skip
            ours = np.interp(t_ref, t, r.fit.channels[:, sk.channel_index(joint, "Zrotation")])
            cor, rms, off = _stats(ours, ref[:, labels.index(coord)])
            print(f"| {name} | {coord} | {cor:.3f} | {rms:.1f} | {off:+.1f} |")
    for name, rms in rms_rows:
        print(f"mean frame marker RMS, 0.4-1.6 s, {name}: {rms:.2f} mm (OpenSim 4.6: 21.94 mm)")
    peer = fits.get(runs[-1][0]) if runs[-1][1].get("method") == "opensim" else None
    if peer is not None:
        a = fits["default"]
        cells = []
        for joint in ("femur_r", "tibia_r", "talus_r", "femur_l", "tibia_l", "talus_l"):
            cor, rms, _ = _stats(a.fit.channels[:, a.skeleton.channel_index(joint, "Zrotation")],
                                 peer.fit.channels[:, peer.skeleton.channel_index(joint, "Zrotation")])  # fmt: skip
            cells.append(f"{joint} r {cor:.3f} / {rms:.2f} deg")
        print("the default against OpenSim's IK on its calibrated model: " + ", ".join(cells))


def gait2354_model_markers(seeds):
    """(4b) A capture whose true angles are OpenSim's reference: the markers of OpenSim's own
    scaled model moved through ``subject01_walk1_ik.mot`` (``_opensim.model_capture``), 1 mm
    noise, 3 % gaps, the static-only knee and ankle markers left out; the gait2354 preset as it
    is and with its marker offsets 10 mm wrong; the default run and ``--no-calibrate``."""
    try:
        import opensim  # noqa: F401
    except ImportError:
        print("\n(4b) skipped: opensim is not installed")
        return
    from ikfit._opensim import model_capture
    from ikfit._synth_artifacts import misplace_offsets
    from ikfit.io._angles import read_angles

    folder = DATA / "opensim-gait2354"
    labels, _, ref = read_angles(folder / "subject01_walk1_ik.mot")
    static_only = {f"{s}.{a}.{b}" for s in "RL" for a in ("Knee", "Ankle") for b in ("Lat", "Med")}
    coords = (("hip_flexion_r", "femur_r"), ("knee_angle_r", "tibia_r"), ("ankle_angle_r", "talus_r"),
              ("hip_flexion_l", "femur_l"), ("knee_angle_l", "tibia_l"), ("ankle_angle_l", "talus_l"))  # fmt: skip
    print("\n(4b) OpenSim's own model's markers moved through its reference .mot (the truth), "
          "1 mm noise, 3 % gaps, 31 markers; targets as (4): r >= 0.99, RMS <= 3 deg")  # fmt: skip
    print("| seed | config | run | " + " | ".join(c for c, _ in coords) + " | marker RMS mm |")
    print("|---|---|---|" + "---|" * len(coords) + "---|")
    preset = ikfit.preset_config("gait2354")
    for seed in seeds:
        data = model_capture(folder / "subject01_simbody.osim", folder / "subject01_walk1_ik.mot",
                             leave_out=static_only, seed=seed)  # fmt: skip
        wrong = preset.replace(markers=tuple(misplace_offsets(preset.markers, 10.0, mm_per_unit=1.0,
                                                              seed=seed + 2)))  # fmt: skip
        for cname, cfg in (("preset", preset), ("offsets 10 mm wrong", wrong)):
            for run, kw in (("default", {}), ("--no-calibrate", {"self_calibrate": False})):
                r = _quiet_run(data=data, config=cfg, **kw)
                sk = r.skeleton
                cells = []
                for coord, joint in coords:
                    cor, rms, _ = _stats(r.fit.channels[:, sk.channel_index(joint, "Zrotation")],
                                         ref[:, labels.index(coord)])  # fmt: skip
                    cells.append(f"{cor:.3f} / {rms:.1f}")
                print(f"| {seed} | {cname} | {run} | " + " | ".join(cells)
                      + f" | {r.fit.rms_mm():.1f} |")  # fmt: skip


def _seconds(args, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(args, check=False, capture_output=True)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def cost(repeat: int):
    exe = str(Path(sys.executable).with_name("ikfit"))
    print(f"\n(5) whole processes, compilation cache warm, median of {repeat}; target: <= 1.5x")
    print("| command | seconds | without calibration | ratio |")
    print("|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        env_out = Path(tmp)
        for rel in FILES[:3] + ["opensim-gait2354/subject01_walk1.trc"]:
            path = str(DATA / rel)
            out = str(env_out / "o.bvh")
            base = [exe, "run", path, "-o", out, "--no-calibrate"]
            cal = [exe, "run", path, "-o", out]
            subprocess.run(cal, check=False, capture_output=True)  # fill the cache
            subprocess.run(base, check=False, capture_output=True)
            a, b = _seconds(cal, repeat), _seconds(base, repeat)
            print(f"| ikfit run {Path(rel).name} | {a:.2f} | {b:.2f} | {a / b:.2f} |")
        static = str(DATA / "opensim-gait2354" / "subject01_static.trc")
        cal = [exe, "calibrate", static, "-o", str(env_out / "s.toml")]
        base = [exe, "run", static, "-o", str(env_out / "s.bvh"), "--no-calibrate"]
        subprocess.run(cal, check=False, capture_output=True)
        subprocess.run(base, check=False, capture_output=True)
        a, b = _seconds(cal, repeat), _seconds(base, repeat)
        print(f"| ikfit calibrate subject01_static.trc | {a:.2f} | {b:.2f} | {a / b:.2f} |")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--seeds", type=int, nargs="+", default=[3, 4, 5])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--skip-cost", action="store_true")
    ap.add_argument("--knee-parts", action="store_true", help="also (1b): the knee error's parts")
    args = ap.parse_args()
    start(f"bench_subject.py --frames {args.frames} --seeds {' '.join(map(str, args.seeds))}")
    synthetic(args.frames, args.seeds)
    if args.knee_parts:
        knee_parts(args.frames, args.seeds)
    lab_files()
    figures()
    plug_in_gait()
    gait2354_reference()
    gait2354_model_markers(args.seeds)
    if not args.skip_cost:
        cost(args.repeat)


if __name__ == "__main__":
    main()
