"""ikfit and OpenSim's inverse kinematics side by side, on identical work.

    python benchmarks/bench_opensim.py [--cmu-frames 600]

For each trial, the markers ikfit fits (its prepared positions: the config's markers, mm, Y up)
are written to one TRC file; the ikfit skeleton and marker set are written as an OpenSim model
(``ikfit._opensim``: one body per joint, CustomJoints with the BVH rotation order, markers at the
same offsets, the channels ikfit holds locked, ikfit's joint limits as clamped ranges); then
OpenSim 4.6's ``InverseKinematicsTool`` and ikfit's fitter solve that TRC with the same marker
weights. Printed: frames/s of both (ikfit after compilation, and its first call with the
compilation), their ratio, and the marker RMS of both, computed the same way for both (ikfit's
forward kinematics of each tool's angles against the TRC, mean over frames of the per-frame RMS
over present markers, mm; the two models agree to 1e-7 m, tests/test_opensim.py). OpenSim's
own reported RMS (its ``_ik_marker_errors.sto``) is printed as a check of that.

Trials: the demo (paper skeleton, 10 markers, 300 frames); the real gait2354 walk over OpenSim's
setup time range 0.4-1.6 s with the weights of its ``subject01_Setup_IK.xml``, ikfit's gait2354
preset; a full-body synthetic trial from the CMU motion (31 joints, 62 markers).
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
from ikfit._kinematics import MarkerModel
from ikfit._opensim import channels_from_mot, run_opensim_ik, write_osim
from ikfit._pipeline import prepare, read_input
from ikfit._units import unit_scale
from ikfit.io._angles import read_angles
from ikfit.io._trc import write_trc
from ikfit.solvers._least_squares import fit, free_channels, model_markers_batch

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("IKFIT_SHARED_DATA", ROOT.parent / "shared" / "data"))


def setup_weights(path: Path) -> dict[str, float]:
    """Marker weights of an OpenSim IK setup file (applied IKMarkerTasks)."""
    text = path.read_text()
    tasks = re.findall(r'<IKMarkerTask name="([^"]+)">(.*?)</IKMarkerTask>', text, re.S)
    out = {}
    for name, body in tasks:
        if re.search(r"<apply>\s*true", body):
            out[name] = float(re.search(r"<weight>\s*([^<\s]+)", body).group(1))
    return out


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


def one_trial(name, cfg, data, weights, tmp: Path, time_range=None, have_opensim=True) -> dict:
    cfg = cfg.replace(markers=tuple(
        ikfit.Marker(m.name, m.joint, m.offset, weights.get(m.name, 0.0)) for m in cfg.markers
        if weights.get(m.name, 0.0) > 0))  # fmt: skip
    prep = prepare(data, cfg, clean=False)
    mm = unit_scale(cfg.skeleton.unit, "mm")
    t = np.arange(prep.positions.shape[0]) / prep.rate
    if time_range is not None:
        sel = (t >= time_range[0] - 1e-9) & (t <= time_range[1] + 1e-9)
    else:
        sel = np.ones(t.shape, bool)
    positions = prep.positions[sel]
    slug = re.sub(r"[^A-Za-z0-9]+", "_", name).strip("_")
    trc = tmp / f"{slug}.trc"
    write_trc(trc, ikfit.MarkerData(prep.model.names, positions * mm, prep.rate, unit="mm",
                                    up="y", first_frame=1))  # fmt: skip
    # ikfit on the TRC both tools read
    again = prepare(read_input(trc, cfg), cfg, clean=False)
    kw = dict(weights=again.weights, options=cfg.solver, limits=cfg.limits)
    t0 = time.perf_counter()
    first = fit(again.model, again.positions, **kw)
    first_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = fit(again.model, again.positions, **kw)
    fit_s = time.perf_counter() - t0
    n = res.n_frames
    row = {"trial": name, "frames": n, "markers": len(cfg.markers),
           "free": len(free_channels(again.model, cfg.solver)),
           "ikfit_fps": n / fit_s, "ikfit_first_fps": n / first_s,
           "ikfit_rms": float(np.mean(frame_rms_mm(again.model, res.channels, again.positions))),
           "ikfit_at_limit": int(res.at_limit.any(axis=1).sum()) if res.at_limit is not None else 0}  # fmt: skip
    del first
    if not have_opensim:
        return row
    held = np.setdiff1d(np.arange(cfg.skeleton.n_channels), free_channels(again.model, cfg.solver))
    osim_path = tmp / f"{slug}.osim"
    write_osim(osim_path, cfg.skeleton, cfg.markers, held=held, limits=cfg.limits, name=name)
    out = tmp / f"{slug}_opensim"
    t_trc = np.arange(n) / prep.rate
    mot, seconds = run_opensim_ik(osim_path, trc, out, weights=weights,
                                  time_range=(t_trc[0], t_trc[-1]))  # fmt: skip
    labels, _, values = read_angles(mot)
    q_os = channels_from_mot(cfg.skeleton, labels, values)
    row.update(opensim_fps=n / seconds, opensim_frames=len(q_os),
               opensim_rms=float(np.mean(frame_rms_mm(again.model, q_os, again.positions))),
               opensim_reported_rms=opensim_reported_rms_mm(out))  # fmt: skip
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
    trials.append(("demo (paper, 10 markers)", demo_cfg, demo,
                   {m.name: m.weight for m in demo_cfg.markers}, None))  # fmt: skip
    folder = DATA / "opensim-gait2354"
    if folder.is_dir():
        g = ikfit.preset_config("gait2354")
        trials.append(("gait2354 walk 0.4-1.6 s", g,
                       read_input(folder / "subject01_walk1.trc", g),
                       setup_weights(folder / "subject01_Setup_IK.xml"), (0.4, 1.6)))  # fmt: skip
    if (DATA / "bvh" / "cmu_131_01.bvh").is_file():
        sys.path.insert(0, str(Path(__file__).parent))
        c, d = cmu_trial(args.cmu_frames)
        trials.append(("CMU full body synthetic", c, d, {m.name: 1.0 for m in c.markers}, None))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, cfg, data, weights, tr in trials:
            rows.append(one_trial(name, cfg, data, weights, Path(tmp), tr, have))
    head = ("| trial | frames | markers | free channels | ikfit frames/s | ikfit 1st call frames/s"
            " | OpenSim frames/s | ratio | ratio (1st call) | ikfit RMS mm | OpenSim RMS mm"
            " | OpenSim's own RMS mm | >= 20x at <= RMS |")  # fmt: skip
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
                  + 0.005 else "no") if os_fps else "n/a"]  # fmt: skip
        print("| " + " | ".join(str(c) for c in cells) + " |")


if __name__ == "__main__":
    main()
