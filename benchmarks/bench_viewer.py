"""The browser viewer's page size, load time and time to show a frame, in headless Chromium.

    python benchmarks/bench_viewer.py [--frames 10]

Needs the test extra (playwright, pytest) and Debian's Chromium at /usr/bin/chromium; the
captures and the page driver are ``tests/test_viewer.py``'s. Pages: the demo walk with its
markers (300 frames, the baseline), the 10-minute capture (72,000 frames at 120 Hz, 31 joints,
96 channels), and the same with 41 measured and 41 model markers (a random walk, harder to
compress than real trajectories). Ready: from ``goto`` to the page's ``isReady``; decode: the
page's own ``loadMs``; a frame: ``setFrame`` + redraw, averaged over ``--frames`` frames spread
over the capture, each shown once untimed first (the page's JIT warms up). Ratios are against
the demo page, run in the same browser.
``tests/test_viewer.py`` checks the facts behind them by counting: the capture is decoded once
and showing a frame does the same work whatever the capture's length.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from ikfit._markers import MarkerData  # noqa: E402
from ikfit._viewer import write_viewer  # noqa: E402
from test_viewer import ARGS, CHROMIUM, VIEWPORT, demo_case, ten_minute_bvh  # noqa: E402


def random_walk_markers(bvh, n_markers: int = 41, seed: int = 0):
    rng = np.random.default_rng(seed)
    steps = rng.normal(scale=0.2, size=(bvh.n_frames, n_markers, 3))  # cm a frame
    p = np.cumsum(steps, axis=0) + rng.uniform(-50, 50, (1, n_markers, 3)) + [0, 90, 0]
    names = tuple(f"M{k:02d}" for k in range(n_markers))
    measured = MarkerData(names, p * 10.0, 1 / bvh.frame_time, unit="mm", up="y")
    model = p + rng.normal(scale=0.5, size=p.shape)
    return measured, model


def measure(context, path: Path, frames: list[int]) -> dict:
    page = context.new_page()
    t0 = time.perf_counter()
    page.goto(path.resolve().as_uri())
    page.wait_for_function(
        "window.ikfitViewer && (window.ikfitViewer.isReady || window.ikfitViewer.error)",
        timeout=600_000,
    )
    ready = time.perf_counter() - t0
    assert page.evaluate("window.ikfitViewer.error || null") is None
    decode_ms = page.evaluate("window.ikfitViewer.loadMs")
    for n in frames:  # once to warm up the page's JIT, then timed
        page.evaluate("n => window.ikfitViewer.setFrame(n)", n)
    t0 = time.perf_counter()
    for n in frames:
        page.evaluate("n => window.ikfitViewer.setFrame(n)", n)
    frame_ms = (time.perf_counter() - t0) / len(frames) * 1000
    page.close()
    return {"mb": path.stat().st_size / 1e6, "ready_s": ready, "decode_ms": decode_ms,
            "frame_ms": frame_ms}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=10, help="frames shown to time setFrame")
    a = ap.parse_args()
    from playwright.sync_api import sync_playwright

    print(f"# {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"load {os.getloadavg()[0]:.1f}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")  # fmt: skip
    print(f"# command: python benchmarks/bench_viewer.py --frames {a.frames}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        bvh, measured, model = demo_case()
        pages = [("demo walk + 10/10 markers", write_viewer(
            bvh, tmp / "demo.html", markers=measured, model_markers=model), bvh.n_frames)]  # fmt: skip
        ten = ten_minute_bvh()
        flags = {"jump": list(range(0, ten.n_frames, 997))}
        pages.append(("10 minutes", write_viewer(ten, tmp / "ten.html", flags=flags), ten.n_frames))
        m, mm = random_walk_markers(ten)
        pages.append(("10 minutes + 41/41 markers", write_viewer(
            ten, tmp / "ten-markers.html", markers=m, model_markers=mm, flags=flags),
            ten.n_frames))  # fmt: skip
        rows = []
        with sync_playwright() as p:
            context = p.chromium.launch_persistent_context(
                str(tmp / "profile"), executable_path=str(CHROMIUM), args=ARGS, headless=True,
                viewport=VIEWPORT)  # fmt: skip
            for name, path, n in pages:
                frames = [int(f) for f in np.linspace(0, n - 1, a.frames)]
                rows.append((name, n, measure(context, path, frames)))
            context.close()
    base = rows[0][2]
    print("\n| page | frames | MB | ready s | decode ms | setFrame ms | ready / demo "
          "| setFrame / demo |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for name, n, r in rows:
        print(f"| {name} | {n:,} | {r['mb']:.1f} | {r['ready_s']:.2f} | {r['decode_ms']:.0f} | "
              f"{r['frame_ms']:.1f} | {r['ready_s'] / base['ready_s']:.1f}x | "
              f"{r['frame_ms'] / base['frame_ms']:.1f}x |")  # fmt: skip


if __name__ == "__main__":
    main()
