"""Each marker judged on its own: the verdict's per-marker tests (README "Exit status";
``ikfit._pipeline.diagnostics.markers_off``), on every lab capture of ``../shared/data``.

    python benchmarks/bench_verdict.py [--frames 200] [--pairs 6] [--seed 0]

(1) False alarms: each capture's first ``--frames`` frames, the default run, ``self_calibrate=
    False`` (the nominal figure) and ``method="lsq"``: the largest median marker residual (mm,
    against the 120 mm of a wrong label), the markers a check names, the verdict.
(2) A wrong label: ``--pairs`` random pairs (a, b) of markers on different segments, a's
    trajectory replaced by b's, the default run: the trial's RMS, whether the trial-level tests
    alone would pass it (no other problem), and whether the per-marker test fails it naming a.
(3) A marker drifting off: one random marker a capture pulled 90 mm along X over the middle
    third of the frames (ramped in and out over 8 frames), the default run: named by a check
    (with its frames inside the stretch) and the verdict.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

import ikfit
from ikfit._pipeline.diagnostics import WRONG_PLACE_MM, markers_off
from ikfit._units import unit_scale

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _bench import DATA, start  # noqa: E402
from bench_subject import FILES  # noqa: E402


def _run(data, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ikfit.run(data=data, **kwargs)


def _median_max(r) -> tuple[str, float]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a marker never seen: NaN
        med = np.nanmedian(r.fit.residual_mm, axis=0)
    k = int(np.nanargmax(med))
    return r.fit.marker_names[k], float(med[k])


def _named(r, name: str, lines) -> bool:
    return any(f"{name} (" in line for line in lines)


def false_alarms(captures, defaults):
    print("\n(1) the captures as they are: largest median marker residual (a wrong label: over "
          f"{WRONG_PLACE_MM:.0f} mm), markers checked, verdict")  # fmt: skip
    print("| file | fit | marker RMS mm | largest median mm | markers checked | verdict |")
    print("|---|---|---|---|---|---|")
    for name, data in captures:
        for fit, kw in (("default", None), ("nominal", {"self_calibrate": False}),
                        ("lsq", {"method": "lsq"})):  # fmt: skip
            r = defaults[name] if kw is None else _run(data, **kw)
            worst, med = _median_max(r)
            checked = ", ".join(m.name for m in markers_off(r.fit) if not m.misplaced) or "none"
            print(f"| {name} | {fit} | {r.fit.rms_mm():.1f} | {worst} {med:.0f} | {checked} | "
                  f"{'ok' if r.ok else 'IMPLAUSIBLE'} |")  # fmt: skip


def wrong_labels(captures, defaults, pairs: int, rng):
    print(f"\n(2) a wrong label: {pairs} random pairs a capture, a's trajectory replaced by b's "
          "(b on another segment), the default run")  # fmt: skip
    print("| file | a <- b | marker RMS mm | trial-level tests alone | per-marker test |")
    print("|---|---|---|---|---|")
    found = total = passed = 0
    for name, data in captures:
        r0 = defaults[name]
        joint = {m.name: m.joint for m in r0.config.markers}
        names = [n for n in r0.fit.marker_names if n in joint]
        for _ in range(pairs):
            a = str(rng.choice(names))
            b = str(rng.choice([n for n in names if joint[n] != joint[a]]))
            pos = np.array(data.positions)
            pos[:, data.names.index(a)] = pos[:, data.names.index(b)]
            r = _run(data.replace(positions=pos))
            label = [p for p in r.problems if "wrong label" in p]
            others = [p for p in r.problems if "wrong label" not in p]
            hit = bool(label) and _named(r, a, label)
            found, total, passed = found + hit, total + 1, passed + (not others)
            print(f"| {name} | {a} <- {b} | {r.fit.rms_mm():.1f} | "
                  f"{'pass' if not others else 'fail'} | {'fails it' if hit else 'passes it'} |")
    print(f"wrong labels failed by the per-marker test: {found} of {total}; passed by the "
          f"trial-level tests alone: {passed} of {total}")  # fmt: skip


def drifts(captures, defaults, rng):
    print("\n(3) one marker a capture drifting 90 mm off over the middle third of the frames, "
          "the default run")  # fmt: skip
    print("| file | marker | frames off | named, frames inside the stretch | verdict |")
    print("|---|---|---|---|---|")
    for name, data in captures:
        r0 = defaults[name]
        seen = np.isfinite(r0.fit.residual_mm).mean(axis=0) > 0.9
        a = str(rng.choice([n for n, s in zip(r0.fit.marker_names, seen, strict=True) if s]))
        n = data.n_frames
        lo, hi = n // 3, 2 * n // 3
        t = np.arange(n)
        pos = np.array(data.positions)
        ramp = np.clip(np.minimum(t - lo, hi - t) / 8.0, 0.0, 1.0)
        pos[:, data.names.index(a), 0] += 90.0 * unit_scale("mm", data.unit) * ramp
        r = _run(data.replace(positions=pos))
        off = [m for m in markers_off(r.fit) if m.name == a]
        inside = bool(off) and bool(np.all((off[0].off > lo) & (off[0].off < hi)))
        print(f"| {name} | {a} | {off[0].off.size if off else 0} of {hi - lo - 1} | "
              f"{'yes' if off and _named(r, a, r.checks) else 'no'}, {'yes' if inside else 'no'} | "
              f"{'ok' if r.ok else 'IMPLAUSIBLE'} |")  # fmt: skip


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--pairs", type=int, default=6)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    start(f"bench_verdict.py --frames {args.frames} --pairs {args.pairs} --seed {args.seed}")
    captures = []
    for rel in FILES:
        data = ikfit.read_markers(DATA / rel)
        captures.append((Path(rel).name, data.replace(positions=data.positions[: args.frames])))
    rng = np.random.default_rng(args.seed)
    defaults = {name: _run(data) for name, data in captures}  # each capture as it is, once
    false_alarms(captures, defaults)
    wrong_labels(captures, defaults, args.pairs, rng)
    drifts(captures, defaults, rng)


if __name__ == "__main__":
    main()
