"""The default on motions it was not tuned on: the preset chosen by the marker names, calibrated
on the trial, as ``ikfit run FILE`` does it (issue 14: captures, skeletons and motions not seen).

    python benchmarks/bench_motions.py [--seeds 0 1] [--seconds 5] [--rate 100] [--far-mm 0]

Every synthetic trial and lab capture before was a walk. Here motions are written as channel
curves on the presets' own skeletons (``configs/lower-body.bvh`` with the Plug-in Gait and Helen Hayes
marker sets, ``full-body.bvh``) -- a walk,
a run (3.5 m/s), a squat to 115 deg of knee flexion, side steps with hip rotation, a kick;
and for the full body arm raises through the shoulder's Euler singularity (abduction to
160 deg; a T pose held at it), forward flexion to 170 deg, a forward bend, a trunk twist with
pronation, humeral rotation with the elbow flexed and with it straight. The subject is not the
preset's: 0.92x (lower body; pelvis 1.1x as wide) or 0.95x (full body) its figure, every marker
12 mm off the preset's placement (``misplace_offsets``; with ``--far-mm``, three landmarks
that much further: ``placed``), 15 mm soft tissue, 1 mm noise, 3 %
gaps (``ikfit.synth``). ``ikfit.run(data=...)``, no config and no options.

Printed: mean joint-centre error (mm, hips, knees, ankles; for the full body every joint but
the toes), flexion RMSE of hip / knee / ankle (deg, left; right), the knee's ab/adduction (true
0), marker RMS and verdict, and what the verdict's checks name: segments barely determined
(``undetermined_segments``: their median spread, deg for 10 mm of marker error) and channels
held at a joint limit (``held_at_limits``: the share of the frames). For the full body the median and worst angle between each upper
arm's (and the trunk's) orientation and the truth, with the preset as it is and with the limits
of its legs only (the preset before the arm ranges, 237dbfe) in the same process.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import ikfit
from ikfit._metrics import joint_positions, joint_rotations
from ikfit._pipeline.diagnostics import held_at_limits, undetermined_segments
from ikfit._synth_artifacts import misplace_offsets

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _bench import start  # noqa: E402

LOWER = ("walk", "run", "squat", "lateral", "kick")
FULL = ("walk", "abduct", "tpose", "flex", "bend", "twist", "rotate", "rotstraight")
LEG_JOINTS = ("LeftHip", "LeftKnee", "LeftAnkle", "RightHip", "RightKnee", "RightAnkle")


def _curves(name: str, t: np.ndarray, full: bool) -> dict[str, np.ndarray]:
    """``{"Joint:Channel": values}`` of the motion (degrees, mm); the rest stay at 0."""
    w, c = 2 * np.pi, {}
    sides = (("Left", 0.0, 1.0), ("Right", np.pi, -1.0))
    if name == "walk":
        for side, ph, s in sides:
            c[f"{side}Hip:Xrotation"] = -10 - 20 * np.sin(w * t / 1.1 + ph)
            c[f"{side}Knee:Xrotation"] = 30 + 30 * np.sin(w * t / 1.1 + ph + 1.2)
            c[f"{side}Ankle:Xrotation"] = 5 * np.sin(w * t / 1.1 + ph - 0.5)
            if full:
                c[f"{side}Shoulder:Xrotation"] = 25 * np.sin(w * t / 1.1 + ph)
                c[f"{side}Shoulder:Zrotation"] = 8 * s + 0 * t
                c[f"{side}Elbow:Xrotation"] = -20 + 10 * np.sin(w * t / 1.1 + ph)
        c["Pelvis:Zposition"] = 1300 * t
    elif name == "run":
        for side, ph, _ in sides:
            c[f"{side}Hip:Xrotation"] = -15 - 35 * np.sin(w * t / 0.7 + ph)
            c[f"{side}Knee:Xrotation"] = 60 + 55 * np.sin(w * t / 0.7 + ph + 1.2)
            c[f"{side}Ankle:Xrotation"] = 5 + 20 * np.sin(w * t / 0.7 + ph - 0.5)
        c["Pelvis:Zposition"] = 3500 * t
        c["Pelvis:Yposition"] = 900 + 40 * np.sin(2 * w * t / 0.7)
        c["Pelvis:Xrotation"] = 10 + 0 * t
    elif name == "squat":
        a = 0.5 - 0.5 * np.cos(w * t / 2.0)
        for side, _, _ in sides:
            c[f"{side}Hip:Xrotation"], c[f"{side}Knee:Xrotation"] = -95 * a, 115 * a
            c[f"{side}Ankle:Xrotation"] = -25 * a
        c["Pelvis:Yposition"], c["Pelvis:Zposition"] = 935 - 430 * a, -150 * a
    elif name == "lateral":
        c["LeftHip:Zrotation"] = 30 * np.clip(np.sin(w * 0.5 * t), 0, None)
        c["RightHip:Zrotation"] = -30 * np.clip(-np.sin(w * 0.5 * t), 0, None)
        c["LeftHip:Yrotation"], c["RightHip:Yrotation"] = 25 * np.sin(w * 0.7 * t), -25 * np.sin(w * 0.6 * t)
        c["LeftKnee:Xrotation"], c["RightKnee:Xrotation"] = 20 + 15 * np.sin(w * 0.5 * t), 20 - 15 * np.sin(w * 0.5 * t)
        c["Pelvis:Yrotation"], c["Pelvis:Zrotation"] = 30 * np.sin(w * 0.25 * t), 8 * np.sin(w * 0.5 * t)
    elif name == "kick":
        a = np.clip(np.sin(w * t / 2.0), 0, None) ** 2
        c["RightHip:Xrotation"], c["RightKnee:Xrotation"] = -100 * a, 360 * a * (1 - a)
        c["RightAnkle:Xrotation"], c["LeftKnee:Xrotation"] = 30 * a, 10 * a
    else:  # the full body's upper-body motions: two raises in the trial
        a = 0.5 - 0.5 * np.cos(w * t / t[-1] * 2)
        if name == "abduct":
            c["LeftShoulder:Zrotation"], c["RightShoulder:Zrotation"] = 160 * a, -160 * a
            c["LeftElbow:Xrotation"] = c["RightElbow:Xrotation"] = -20 * a
        elif name == "tpose":
            c["LeftShoulder:Zrotation"] = 90 + 3 * np.sin(w * t)
            c["RightShoulder:Zrotation"] = -90 - 3 * np.sin(w * 1.3 * t)
            c["LeftShoulder:Xrotation"] = 5 * np.sin(w * 0.7 * t)
            c["RightShoulder:Yrotation"] = 10 * np.sin(w * 0.5 * t)
        elif name == "flex":
            c["LeftShoulder:Xrotation"], c["RightShoulder:Xrotation"] = -170 * a, -120 * a
            c["LeftElbow:Xrotation"] = -60 * a
        elif name == "bend":
            c["Spine:Xrotation"] = 70 * a
            c["LeftHip:Xrotation"] = c["RightHip:Xrotation"] = -30 * a
            c["LeftShoulder:Xrotation"] = c["RightShoulder:Xrotation"] = -60 * a
        elif name == "twist":
            c["Spine:Yrotation"], c["Pelvis:Yrotation"] = 45 * np.sin(w * 0.5 * t), 30 * np.sin(w * 0.25 * t)
            c["LeftShoulder:Zrotation"] = 40 + 20 * np.sin(w * t)
            c["RightShoulder:Zrotation"] = -40 - 20 * np.sin(w * t)
            c["LeftElbow:Xrotation"] = -90 + 30 * np.sin(w * 0.8 * t)
            c["RightElbow:Yrotation"] = 60 * np.sin(w * 0.6 * t)
        elif name in ("rotate", "rotstraight"):
            bent = name == "rotate"
            c["LeftElbow:Xrotation"] = (-90 if bent else -10) + 0 * t
            c["RightElbow:Xrotation"] = (-70 if bent else -5) + 0 * t
            c["LeftShoulder:Yrotation"] = (60 if bent else 45) * np.sin(w * 0.5 * t)
            c["RightShoulder:Yrotation"] = -(50 if bent else 45) * np.sin(w * 0.4 * t) + (20 if bent else 0)
            c["LeftShoulder:Zrotation"] = (30 if bent else 20) + 0 * t
            c["RightShoulder:Xrotation"] = (-40 if bent else -30) + 0 * t
    return c


def _angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    cos = (np.einsum("fij,fij->f", Ra, Rb) - 1) / 2
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


def placed(markers, seed: int, far_mm: float = 0.0):
    """The subject's markers: every one 12 mm off the preset's placement, and with ``far_mm``
    three landmarks (not wands) that much further, as an acromion or a back marker sits."""
    out = misplace_offsets(markers, 12.0, mm_per_unit=1.0, seed=seed + 50)
    if far_mm:
        rng = np.random.default_rng(seed + 1000)
        for k in rng.choice([k for k, m in enumerate(markers) if not m.tracking], 3, replace=False):
            d = rng.normal(size=3)
            out[k] = dataclasses.replace(out[k], offset=tuple(out[k].offset + far_mm * d
                                                              / np.linalg.norm(d)))  # fmt: skip
    return out


def trial(preset: str, name: str, seed: int, seconds: float, rate: float, far_mm: float = 0.0):
    cfg = ikfit.preset_config(preset)
    sk = cfg.skeleton
    full = preset == "plug-in-gait"
    s = 0.95 if full else 0.92
    off = sk.offsets * s
    if not full:  # a wider pelvis than the preset's
        for hip in ("LeftHip", "RightHip"):
            off[sk.names.index(hip), 0] *= 1.1 / s
    truth = sk.with_offsets(off)
    t = np.arange(int(seconds * rate)) / rate
    q = np.zeros((t.size, sk.n_channels))
    q[:, sk.channel_index("Pelvis", "Yposition")] = 935.0
    for key, v in _curves(name, t, full).items():
        q[:, sk.channel_index(*key.split(":"))] = v
    q[:, sk.channel_index("Pelvis", "Yposition")] *= s
    markers = [dataclasses.replace(m, offset=tuple(np.asarray(m.offset) * s))
               for m in placed(cfg.markers, seed, far_mm)]  # fmt: skip
    tr = ikfit.synth(truth, q, markers, rate=rate, soft_tissue_mm=15, noise_mm=1, gaps=0.03,
                     misplace_mm=0, seed=seed, config=cfg)  # fmt: skip
    return tr, truth, q, cfg


def named(r) -> str:
    """What the verdict's checks name: segments barely determined (``LeftShoulder 28``: its
    spread, deg) and channels held at a joint limit (``held LeftElbow:X 43 %``)."""
    u = undetermined_segments(r.fit, r.prepared.positions, r.prepared.weights, r.config.limits)
    held = [f"held {j}:{c[0]} {100 * s:.0f} %" for j, c, s, _ in held_at_limits(r.fit)]
    return ", ".join([f"{x.joint} {x.spread_deg:.0f}" for x in u] + held) or "-"


def run(data, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ikfit.run(data=data, **kw)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--far-mm", type=float, default=0.0,
                    help="three landmarks of each trial this much further off (placed)")
    args = ap.parse_args()
    start(f"bench_motions.py --seeds {' '.join(map(str, args.seeds))} --seconds {args.seconds:g} "
          f"--rate {args.rate:g} --far-mm {args.far_mm:g}")  # fmt: skip
    print("\n(1) the lower body (plug-in-gait-lower, helen-hayes), the default\n")
    print("| preset | motion | seed | joint centres mm | hip flex RMSE L; R | knee | ankle "
          "| knee ab/ad RMS (true 0) | marker RMS mm | verdict | checks name | s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for preset, name, seed in itertools.product(("plug-in-gait-lower", "helen-hayes"), LOWER,
                                                args.seeds):  # fmt: skip
        t0 = time.perf_counter()
        tr, truth, q, _ = trial(preset, name, seed, args.seconds, args.rate, args.far_mm)
        r = run(tr.data)
        seen = [truth.names.index(j) for j in LEG_JOINTS]
        jc = np.linalg.norm(joint_positions(r.skeleton, r.fit.channels)[:, seen]
                            - joint_positions(truth, q)[:, seen], axis=2).mean()  # fmt: skip

        def rmse(joint, chan="Xrotation", r=r, q=q, truth=truth):
            k = truth.channel_index(joint, chan)
            return np.sqrt(np.mean((r.fit.channels[:, k] - q[:, k]) ** 2))

        flex = [f"{rmse('Left' + j):.1f}; {rmse('Right' + j):.1f}" for j in ("Hip", "Knee", "Ankle")]
        abd = max(rmse(f"{s}Knee", "Zrotation") for s in ("Left", "Right"))
        print(f"| {preset} | {name} | {seed} | {jc:.1f} | {' | '.join(flex)} | {abd:.1f} "
              f"| {r.fit.rms_mm():.1f} | {'ok' if r.ok else 'IMPLAUSIBLE'} | {named(r)} "
              f"| {time.perf_counter() - t0:.0f} |")  # fmt: skip
    print("\n(2) plug-in-gait (full body), the default / with the limits of its legs only\n")
    segs = ("LeftShoulder", "RightShoulder", "Spine")
    print("| motion | seed | joint centres mm | " + " | ".join(f"{s} median / worst deg" for s in segs)
          + " | marker RMS mm | verdict | checks name, now | s |")  # fmt: skip
    print("|---|---|---|" + "---|" * len(segs) + "---|---|---|---|")
    for name in FULL:
        for seed in args.seeds:
            t0 = time.perf_counter()
            tr, truth, q, cfg = trial("plug-in-gait", name, seed, args.seconds, args.rate,
                                      args.far_mm)  # fmt: skip
            legs = {j: v for j, v in cfg.limits.items() if j.endswith(("Hip", "Knee", "Ankle"))}
            now, before = run(tr.data), run(tr.data, config=cfg.replace(limits=legs))
            seen = [k for k, n in enumerate(truth.names) if "Toe" not in n]
            P, R = joint_positions(truth, q)[:, seen], joint_rotations(truth, q)
            cells, jcs = {s: [] for s in segs}, []
            for r in (now, before):
                jcs.append(np.linalg.norm(joint_positions(r.skeleton, r.fit.channels)[:, seen] - P,
                                          axis=2).mean())  # fmt: skip
                Rf = joint_rotations(r.skeleton, r.fit.channels)
                for s in segs:
                    k = truth.names.index(s)
                    a = _angle(R[:, k], Rf[:, k])
                    cells[s].append(f"{np.median(a):.0f} / {a.max():.0f}")
            print(f"| {name} | {seed} | {jcs[0]:.1f} / {jcs[1]:.1f} | "
                  + " | ".join(f"{c[0]} ; {c[1]}" for c in cells.values())
                  + f" | {now.fit.rms_mm():.1f} / {before.fit.rms_mm():.1f} "
                  f"| {'ok' if now.ok else 'IMPLAUSIBLE'} / {'ok' if before.ok else 'IMPLAUSIBLE'} "
                  f"| {named(now)} | {time.perf_counter() - t0:.0f} |")  # fmt: skip


if __name__ == "__main__":
    main()
