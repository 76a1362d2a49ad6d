"""The browser viewer: the page's own forward kinematics against ikfit's, in a real headless
Chromium from a file:// URL; the embedded data against its source; screenshots; a 10-minute
capture's size and the work the page does to load it and to show a frame, counted by V8's own
coverage counters (its timings are ``benchmarks/bench_viewer.py``'s).

Browser tests need the Python package ``playwright`` and Debian's Chromium at /usr/bin/chromium
(no browser download); they skip with the reason when either is missing, and fail under
``CI=true`` (tests/conftest.py).
"""

from __future__ import annotations

import base64
import json
import re
import shutil
import zlib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ikfit._demo import demo_markers
from ikfit._errors import IkfitError
from ikfit._fit.analytic import PAPER_MARKERS
from ikfit._kinematics import MarkerModel, forward_kinematics, marker_positions
from ikfit._presets import paper_skeleton
from ikfit._skeleton import make_skeleton
from ikfit._viewer import read_result_flags, viewer_html, write_viewer
from ikfit.io._bvh import Bvh, read_bvh

CHROMIUM = Path("/usr/bin/chromium")
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
VIEWPORT = {"width": 1100, "height": 800}

# The 10-minute capture (72,000 frames at 120 Hz, 31 joints, 96 channels) must stay below this.
TEN_MINUTES_MAX_MB = 30.0
# Optimising tiers inline small functions and their coverage counts get lost (when depends on
# background compilation); unoptimised, V8's counts are exact whatever the machine's load.
COUNTING_ARGS = [*ARGS, "--js-flags=--no-opt --no-maglev"]


# -- helpers ----------------------------------------------------------------------------------


def fk_all(skeleton, motion) -> np.ndarray:
    fn = jax.jit(jax.vmap(lambda q: forward_kinematics(skeleton, q).positions))
    return np.asarray(fn(jnp.asarray(motion, dtype=jnp.float64)))


def embedded(page_text: str) -> dict:
    m = re.search(
        r'<script type="application/json" id="ikfit-data">(.*?)</script>', page_text, re.S
    )
    assert m, "the data block is missing"
    return json.loads(m.group(1))


def unpack(p: dict) -> np.ndarray:
    """An independent decoder of the page's encoding (the module docstring of ikfit._viewer)."""
    raw = np.frombuffer(zlib.decompress(base64.b64decode(p["data"])), np.uint8)
    values = raw.reshape(4, -1).T.copy().reshape(-1)
    shape = p["shape"]
    frames = shape[0]
    if p["encoding"] == "f32":
        return values.view("<f4").astype(np.float64).reshape(shape)
    d = values.view("<i4").reshape(-1, frames).T.astype(np.float64)  # (frames, cols)
    out = np.asarray(p["first"]) + np.cumsum(d, axis=0) * p["quantum"]
    if "gaps" in p:
        bits = np.unpackbits(
            np.frombuffer(zlib.decompress(base64.b64decode(p["gaps"])), np.uint8), bitorder="little"
        )[: out.size]
        out[bits.reshape(-1, frames).T.astype(bool)] = np.nan
    return out.reshape(shape)


def six_channel_skeleton():
    """Two roots; a non-root joint with six channels in an odd order; channel subsets (a
    position-only root, a joint with one rotation, one with none); End Sites."""
    rows = [
        ("Base", None, (1.0, 2.0, 3.0), ("Zposition", "Yrotation", "Xposition")),
        ("Arm", "Base", (0.0, 10.0, 0.0), ("Xrotation", "Zrotation", "Yrotation")),
        (
            "Free Joint",
            "Arm",
            (0.0, 8.0, 1.0),
            ("Yrotation", "Xposition", "Zrotation", "Yposition", "Xrotation", "Zposition"),
        ),
        ("Tip", "Free Joint", (2.0, 3.0, -1.0), ("Zrotation",)),
        ("Fixed", "Arm", (-3.0, 4.0, 0.5), ()),
        ("Second Root", None, (5.0, 0.0, 0.0), ("Xposition", "Yposition", "Zposition")),
        ("Leaf", "Second Root", (0.0, 6.0, 0.0), ("Yrotation", "Xrotation")),
    ]
    ends = {"Tip": (0.0, 2.5, 0.0), "Fixed": (1.0, 0.0, 0.0), "Leaf": (0.0, 0.0, 4.0)}
    return make_skeleton(rows, unit="cm", end_sites=ends)


def demo_case():
    """The demo walk with its measured markers (turned back to face +Z like the skeleton, see
    ikfit._demo) and the model markers of the true pose."""
    data, q = demo_markers()
    sk = paper_skeleton()
    bvh = Bvh(sk, q, 1 / data.rate, source="demo")
    y_up = data.to_unit(sk.unit).to_y_up()
    half_turn = np.diag([-1.0, 1.0, -1.0])  # the demo turned the subject to face lab +Y
    measured = y_up.replace(positions=y_up.positions @ half_turn)
    model = MarkerModel.build(sk, list(PAPER_MARKERS))
    fn = jax.jit(jax.vmap(lambda qq: marker_positions(model, forward_kinematics(sk, qq))))
    return bvh, measured, np.asarray(fn(jnp.asarray(q)))


def ten_minute_bvh() -> Bvh:
    """72,000 frames at 120 Hz of a 31-joint skeleton (root 6 channels, 30 joints x 3): smooth
    angle curves with 0.01 degree of noise, the root walking 1 m/s."""
    r3 = ("Zrotation", "Xrotation", "Yrotation")
    rows = [("Hips", None, (0.0, 90.0, 0.0), ("Xposition", "Yposition", "Zposition") + r3)]
    for i in range(1, 31):
        rows.append((f"J{i}", "Hips" if i % 5 == 1 else f"J{i - 1}", (3.0, -8.0, 1.0), r3))
    sk = make_skeleton(rows, unit="cm", end_sites={"J30": (0.0, 5.0, 0.0)})
    rng = np.random.default_rng(0)
    frames, rate = 72_000, 120.0
    t = np.arange(frames)[:, None] / rate
    c = sk.n_channels
    q = rng.uniform(5, 40, c) * np.sin(
        2 * np.pi * rng.uniform(0.3, 2, c) * t + rng.uniform(0, 6.3, c)
    )
    q += rng.normal(scale=0.01, size=q.shape)
    q[:, 0] = 100.0 * t[:, 0]
    q[:, 1] = 90.0 + 2.0 * np.sin(2 * np.pi * t[:, 0])
    return Bvh(sk, q, 1 / rate, source="ten minutes")


# -- without a browser --------------------------------------------------------------------------


def test_embedded_motion_and_markers_match_their_sources(tmp_path):
    bvh, measured, model = demo_case()
    data, _ = demo_markers()
    gappy = data.positions.copy()
    gappy[10:20, 3] = np.nan  # a gap
    gappy[0, 0] = np.nan  # a gap in frame 0
    data = data.replace(positions=gappy)
    out = write_viewer(bvh, tmp_path / "v.html", markers=data, model_markers=model)
    doc = embedded(out.read_text("utf-8"))
    sk = bvh.skeleton
    assert doc["unit"] == "in" and doc["frameCount"] == bvh.n_frames
    assert doc["firstFrame"] == 1  # the markers file's number of frame index 0; without markers 0
    assert embedded(write_viewer(bvh, tmp_path / "b.html").read_text("utf-8"))["firstFrame"] == 0
    assert doc["skeleton"]["names"] == list(sk.names)
    assert doc["skeleton"]["parents"] == list(sk.parents)
    assert np.array_equal(doc["skeleton"]["offsets"], sk.offsets)
    assert doc["motion"]["encoding"] == "qdelta"
    assert np.abs(unpack(doc["motion"]) - bvh.motion).max() <= 1e-6
    # Measured markers: the page gets them in the skeleton's unit (in) and Y up.
    expected = data.to_unit("in").to_y_up().positions
    got = unpack(doc["markers"])
    assert np.array_equal(np.isnan(got), np.isnan(expected))
    assert np.nanmax(np.abs(got - expected)) <= 1e-3 / 25.4 + 1e-12  # one micrometre, in inches
    assert doc["markers"]["names"] == list(data.names)
    assert np.abs(unpack(doc["modelMarkers"]) - model).max() <= 1e-3 / 25.4
    assert doc["modelMarkers"]["names"] == list(data.names)


def test_f32_fallback_when_differences_overflow(tmp_path):
    sk = six_channel_skeleton()
    rng = np.random.default_rng(1)
    q = rng.uniform(-180, 180, (5, sk.n_channels))
    q[2, 0] = 1e7  # a jump of 1e7 cm: 1e13 quanta, more than int32 holds
    doc = embedded(viewer_html(Bvh(sk, q, 0.01)))
    assert doc["motion"]["encoding"] == "f32"
    assert np.allclose(unpack(doc["motion"]), q.astype(np.float32), rtol=0, atol=0)


def test_names_and_title_cannot_break_out_of_the_page():
    rows = [("a</script><b>&", None, (0.0, 0.0, 0.0), ("Xposition",))]
    sk = make_skeleton(rows, unit="cm", end_sites={"a</script><b>&": (0.0, 1.0, 0.0)})
    text = viewer_html(Bvh(sk, np.zeros((2, 1)), 0.1), title="<i>x</i> & y")
    assert text.count("</script>") == 2  # the data block's and the code's own
    assert "&lt;i&gt;x&lt;/i&gt; &amp; y" in text and "<i>x</i>" not in text
    assert embedded(text)["skeleton"]["names"][0] == "a</script><b>&"


def test_bad_flags_and_markers_raise_ikfit_errors(tmp_path):
    bvh, measured, model = demo_case()
    with pytest.raises(IkfitError, match=r"flags\['limit'\]: frame 300 is outside 0..299"):
        viewer_html(bvh, flags={"limit": [3, 300]})
    with pytest.raises(IkfitError, match="whole frame numbers"):
        viewer_html(bvh, flags={"swap": [1.5]})
    with pytest.raises(IkfitError, match=r"model markers must be \(frames, markers, 3\)"):
        viewer_html(bvh, model_markers=model[..., :2])
    with pytest.raises(IkfitError, match="9 markers, but 10 names"):
        viewer_html(bvh, markers=measured, model_markers=model[:, :9])
    untellable = measured.select(measured.names[:1]).replace(up=None)  # no axis, one marker
    with pytest.raises(IkfitError, match="cannot tell the up axis"):
        viewer_html(bvh, markers=untellable)
    doc = embedded(viewer_html(bvh, flags={"limit": [5, 3, 5], "swap": []}))
    assert doc["flags"] == {"limit": [3, 5], "swap": []}


def test_write_viewer_is_atomic_and_never_replaces_its_input(tmp_path):
    src = tmp_path / "walk.bvh"
    from ikfit.io._bvh import write_bvh

    bvh, _, _ = demo_case()
    write_bvh(src, bvh.skeleton, bvh.motion, bvh.frame_time)
    before = src.read_bytes()
    with pytest.raises(IkfitError, match="is the input file"):
        write_viewer(src, src, unit="in")
    assert src.read_bytes() == before
    out = write_viewer(src, tmp_path / "walk.html", unit="in")
    assert out.read_text("utf-8").startswith("<!DOCTYPE html>")
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []


def test_read_result_flags(tmp_path):
    p = tmp_path / "result.json"
    p.write_text(json.dumps({"rms_mm": 1.2, "flags": {"limit": [1, 2], "jump": [7]}}))
    assert read_result_flags(p) == {"limit": [1, 2], "jump": [7]}
    p.write_text(json.dumps({"rms_mm": 1.2}))
    assert read_result_flags(p) == {}
    p.write_text("{not json")
    with pytest.raises(IkfitError, match="result.json: cannot read the result JSON"):
        read_result_flags(p)


# -- in the browser -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def playwright():
    if not CHROMIUM.exists() or shutil.which(str(CHROMIUM)) is None:
        pytest.skip(f"no Chromium at {CHROMIUM} (apt-get install chromium)")
    sync_api = pytest.importorskip(
        "playwright.sync_api", reason="the playwright package is missing"
    )
    with sync_api.sync_playwright() as p:
        yield p


def _launch(playwright, tmp_path_factory, args):
    context = playwright.chromium.launch_persistent_context(
        str(tmp_path_factory.mktemp("chromium-profile")),
        executable_path=str(CHROMIUM),
        args=args,
        headless=True,
        viewport=VIEWPORT,
    )
    yield context
    context.close()


@pytest.fixture(scope="module")
def browser(playwright, tmp_path_factory):
    yield from _launch(playwright, tmp_path_factory, ARGS)


@pytest.fixture(scope="module")
def counting_browser(playwright, tmp_path_factory):
    """Chromium running the page's JavaScript unoptimised, for exact counts of its work."""
    yield from _launch(playwright, tmp_path_factory, COUNTING_ARGS)


class Page:
    """A viewer page opened from a file:// URL, with every console error and page error.

    ``count=True`` turns on V8's precise block coverage before the page loads; ``work()`` then
    returns what ran since the previous call (or since loading): the number of blocks executed
    (each loop iteration counts) and the calls of each named function."""

    def __init__(self, context, path: Path, timeout_s: float = 60.0, count: bool = False):
        self.errors: list[str] = []
        self.page = context.new_page()
        self.page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        self.page.on("pageerror", lambda e: self.errors.append(f"pageerror: {e}"))
        self.cdp = None
        if count:
            self.cdp = context.new_cdp_session(self.page)
            self.cdp.send("Profiler.enable")
            self.cdp.send("Profiler.startPreciseCoverage", {"callCount": True, "detailed": True})
        self.page.goto(path.resolve().as_uri())
        self.page.wait_for_function(
            "window.ikfitViewer && (window.ikfitViewer.isReady || window.ikfitViewer.error)",
            timeout=timeout_s * 1000,
        )
        err = self.page.evaluate("window.ikfitViewer.error || null")
        assert err is None, err

    def js(self, expr: str, arg=None):
        return self.page.evaluate(expr, arg)

    def work(self) -> tuple[int, dict[str, int]]:
        """(blocks executed, {function name: calls}) in the page's own script since the last
        call; taking the coverage resets V8's counters."""
        blocks, calls = 0, {}
        for script in self.cdp.send("Profiler.takePreciseCoverage")["result"]:
            if not script["url"].startswith("file:"):
                continue
            for fn in script["functions"]:
                blocks += sum(r["count"] for r in fn["ranges"])
                name = fn["functionName"] or "(anonymous)"
                calls[name] = calls.get(name, 0) + fn["ranges"][0]["count"]
        return blocks, {k: v for k, v in calls.items() if v}

    def close(self):
        self.page.close()


def check_fk(page: Page, bvh: Bvh, frames) -> float:
    """The page's joint positions after setFrame(n) against ikfit's FK; returns the worst error
    as a fraction of the figure's height."""
    expected = fk_all(bvh.skeleton, bvh.motion[list(frames)])
    height = bvh.skeleton.height()
    assert page.js("window.ikfitViewer.nodeNames") == list(bvh.skeleton.names)
    assert page.js("window.ikfitViewer.frameCount") == bvh.n_frames
    worst = 0.0
    for k, n in enumerate(frames):
        assert page.js("n => window.ikfitViewer.setFrame(n)", int(n)) == n
        assert page.js("window.ikfitViewer.frame()") == n
        got = np.array(page.js("n => window.ikfitViewer.jointPositions(n)", int(n)))
        assert got.shape == (bvh.skeleton.n_nodes, 3)
        err = np.abs(got - expected[k]).max() / height
        assert err <= 1e-5, f"frame {n}: {err:.2e} of the height"
        worst = max(worst, err)
    return worst


def test_demo_page_loads_offline_without_errors_and_matches_fk(browser, tmp_path):
    bvh, measured, model = demo_case()
    out = write_viewer(
        bvh,
        tmp_path / "demo.html",
        markers=measured,
        model_markers=model,
        flags={"limit": [40, 41], "swap": [120], "jump": [200], "intersection": [250]},
    )
    page = Page(browser, out)
    try:
        assert " " in bvh.skeleton.names[6]  # "Left Shoulder": names with spaces
        worst = check_fk(page, bvh, range(bvh.n_frames))  # every frame
        print(f"demo: worst FK difference {worst:.1e} of the height over {bvh.n_frames} frames")
        # The measured and model markers the page draws are the embedded ones.
        got = np.array(page.js("window.ikfitViewer.markerPositions(123)"))
        assert np.abs(got - measured.positions[123]).max() <= 1e-3 / 25.4 + 1e-6
        got = np.array(page.js("window.ikfitViewer.modelMarkerPositions(123)"))
        assert np.abs(got - model[123]).max() <= 1e-3 / 25.4 + 1e-6
        assert page.js("window.ikfitViewer.unit") == "in"
        # Drawn on the canvas under the view; the paper figure is 69 in tall: 20 in squares.
        assert (
            page.js("window.ikfitViewer.gridLabel")
            == "floor grid: 20 in squares \u00b7 Y up \u00b7 unit in"
        )
        legend = re.sub(r"\s+", "", page.page.inner_text("#flaglegend"))
        assert legend == "flaggedframes:limit(2)swap(1)jump(1)intersection(1)"
        page.js("window.ikfitViewer.setFrame(120)")
        assert "flagged: swap" in page.page.inner_text("#frameinfo")
        # index 120 is said by the markers file's number (the demo's rows start at frame 1)
        assert measured.first_frame == 1
        assert page.page.inner_text("#frameinfo").startswith(f"frame 121 / {bvh.n_frames} ")
        assert page.page.inner_text("#info").endswith("unit in, Y up")
        assert page.errors == []
    finally:
        page.close()


C3D = ("c3d", "vicon370_gait-raw.c3d")  # Z up, mm: the README's `ikfit view ... --markers`


@pytest.fixture(scope="module")
def c3d_fit(tmp_path_factory, data_dir):
    """``ikfit run`` on a Z-up millimetre C3D (it picks plug-in-gait-lower, a millimetre
    skeleton), on the preset's own figure (``--no-calibrate``, so that the preset's markers are
    the fit's): the BVH and the marker RMS the summary printed."""
    import contextlib
    import io

    from ikfit._cli import main

    out = tmp_path_factory.mktemp("c3d-fit") / "walk.bvh"
    text = io.StringIO()
    with contextlib.redirect_stdout(text):
        assert main(["run", str(data_dir.joinpath(*C3D)), "-o", str(out), "--no-calibrate"]) == 0
    assert "config     plug-in-gait-lower" in text.getvalue()
    return out, float(text.getvalue().split("\nmarker RMS")[1].split("mm")[0])


def bone_distance(points: np.ndarray, joints: np.ndarray, parents) -> np.ndarray:
    """(frames, markers): each point's distance to the nearest bone (parent-child segment)."""
    best = np.full(points.shape[:2], np.inf)
    for child, parent in enumerate(parents):
        if parent < 0:
            continue
        a, b = joints[:, None, parent], joints[:, None, child]
        ab = b - a
        t = np.clip(((points - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
        best = np.fmin(best, np.linalg.norm(points - (a + t[..., None] * ab), axis=-1))
    return best


def page_markers_and_joints(page: Page, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    frames = range(n_frames)
    measured = [page.js("n => window.ikfitViewer.markerPositions(n)", n) for n in frames]
    joints = [page.js("n => window.ikfitViewer.jointPositions(n)", n) for n in frames]
    return np.array(measured, dtype=float), np.array(joints, dtype=float)


def test_view_puts_a_z_up_mm_captures_markers_on_the_figure(browser, c3d_fit, tmp_path,
                                                           data_dir):  # fmt: skip
    """``ikfit view walk.bvh --markers walk.c3d`` as the README writes it (no --unit, no --up):
    the page draws the markers on the figure, where ``ikfit run`` fitted them."""
    from ikfit._cli import main
    from ikfit._config import preset_config
    from ikfit._kinematics import model_markers_batch

    bvh_path, run_rms = c3d_fit
    html = tmp_path / "walk.html"
    assert main(["view", str(bvh_path), "--markers", str(data_dir.joinpath(*C3D)),
                 "-o", str(html)]) == 0  # fmt: skip
    names = embedded(html.read_text())["markers"]["names"]
    bvh = read_bvh(bvh_path, unit="mm")
    page = Page(browser, html)
    try:
        assert page.js("window.ikfitViewer.unit") == "mm"  # the preset's, not the default cm
        measured, joints = page_markers_and_joints(page, bvh.n_frames)
        assert page.errors == []
    finally:
        page.close()
    seen = np.isfinite(measured).all(axis=2)
    assert seen.mean() > 0.5
    # On the figure: every marker drawn lies within 20 cm of one of the figure's bones, in the
    # page's own kinematics (skin markers sit 2-17 cm off the bone lines here; the millimetre
    # C3D read as the default cm put them 1-2 m away, at the origin).
    near = bone_distance(measured, joints, bvh.skeleton.parents)
    assert np.nanmax(np.where(seen, near, np.nan)) < 200.0
    # Where the fit saw them: the preset's model markers of the written motion against the
    # page's markers leave the marker RMS that `ikfit run` printed.
    cfg = preset_config("plug-in-gait-lower")
    used = [m for m in cfg.markers if m.name in names]
    model = model_markers_batch(MarkerModel.build(cfg.skeleton, used), bvh.motion)
    d = np.linalg.norm(model - measured[:, [names.index(m.name) for m in used]], axis=2)
    assert np.sqrt(np.nanmean(d**2)) == pytest.approx(run_rms, abs=0.02)


def test_view_takes_a_trcs_up_axis_as_run_does(c3d_fit, tmp_path, data_dir):
    """The same trial as a TRC in its lab axes (Z up; TRC does not say): the viewer tells the
    axis from the markers as ``ikfit run`` does and draws the markers where the C3D's are;
    ``--up y`` is taken as said, and then they are off the figure."""
    import warnings

    from ikfit._cli import main
    from ikfit._errors import IkfitWarning
    from ikfit.io._detect import read_markers
    from ikfit.io._trc import write_trc

    bvh_path, _ = c3d_fit
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IkfitWarning)  # the C3D's non-marker points
        c3d = read_markers(data_dir.joinpath(*C3D))
    trc = tmp_path / "lab.trc"
    write_trc(trc, c3d.replace(up="y"))  # the lab's coordinates as they are
    pages = {}
    for name, src, extra in (("c3d", data_dir.joinpath(*C3D), []), ("trc", trc, []),
                             ("trc-up-y", trc, ["--up", "y"])):  # fmt: skip
        html = tmp_path / f"{name}.html"
        assert main(["view", str(bvh_path), "--markers", str(src), "-o", str(html), *extra]) == 0
        pages[name] = unpack(embedded(html.read_text())["markers"])
    np.testing.assert_allclose(pages["trc"], pages["c3d"], atol=2e-3, equal_nan=True)  # mm
    bvh = read_bvh(bvh_path, unit="mm")
    joints = fk_all(bvh.skeleton, bvh.motion)
    off = bone_distance(pages["trc-up-y"], joints, bvh.skeleton.parents)
    assert np.nanmedian(off) > 500.0  # lying on the floor beside the figure


def test_viewer_and_renderer_turn_markers_alike(tmp_path):
    """The viewer and the renderer draw markers through one conversion: the skeleton's unit,
    Y up by the file's axis, else the markers' (a Z-up capture without a stated axis here),
    checked against the rotation written out by hand, (x, y, z) -> (x, z, -y)."""
    from ikfit._render import _measured_positions

    data, q = demo_markers()  # mm, Z up (walks along lab +Y)
    unstated = data.replace(up=None)
    sk = paper_skeleton()
    bvh = Bvh(sk, q, 1 / data.rate)
    p = data.positions / 25.4
    by_hand = np.stack([p[..., 0], p[..., 2], -p[..., 1]], axis=-1)
    page = unpack(embedded(viewer_html(bvh, markers=unstated, unit="in"))["markers"])
    np.testing.assert_allclose(page, by_hand, atol=1e-3 / 25.4)
    np.testing.assert_allclose(_measured_positions(unstated, "in", data.n_frames), by_hand,
                               atol=1e-12)  # fmt: skip
    stated_y = data.replace(up="y")  # a stated axis is taken as stated
    np.testing.assert_allclose(_measured_positions(stated_y, "in", data.n_frames), p, atol=1e-12)


def test_cmu_file_matches_fk(browser, tmp_path, data_dir):
    bvh = read_bvh(data_dir / "bvh" / "cmu_131_01.bvh")
    out = write_viewer(data_dir / "bvh" / "cmu_131_01.bvh", tmp_path / "cmu.html")
    page = Page(browser, out)
    try:
        frames = [0, 1, 137, 500, 871, bvh.n_frames - 1]
        worst = check_fk(page, bvh, frames)
        print(f"CMU 131_01: worst FK difference {worst:.1e} of the height")
        assert page.errors == []
    finally:
        page.close()


def test_six_channel_joint_and_two_roots_match_fk(browser, tmp_path):
    sk = six_channel_skeleton()
    rng = np.random.default_rng(7)
    q = rng.uniform(-170, 170, (12, sk.n_channels))
    labels = sk.channel_labels()
    for k, (_, c) in enumerate(labels):
        if c.endswith("position"):
            q[:, k] = rng.uniform(-20, 20, 12)
    bvh = Bvh(sk, q, 1 / 30)
    out = write_viewer(bvh, tmp_path / "six.html")
    page = Page(browser, out)
    try:
        check_fk(page, bvh, range(12))
        # The position channels of the six-channel joint replace its OFFSET: moving one moves the
        # joint by exactly that much along its parent's axis.
        i = sk.index("Free Joint")
        p = fk_all(sk, q[:1])[0]
        assert not np.allclose(p[i], p[sk.index("Arm")] + sk.offsets[i])
        assert page.errors == []
    finally:
        page.close()


def _pixels(png: bytes) -> np.ndarray:
    image = pytest.importorskip("PIL.Image", reason="Pillow is needed to read the screenshot")
    import io

    return np.asarray(image.open(io.BytesIO(png)).convert("RGB"))


def test_screenshot_is_not_blank_and_changes_between_frames(browser, tmp_path):
    bvh, measured, model = demo_case()
    out = write_viewer(
        bvh,
        tmp_path / "demo.html",
        markers=measured,
        model_markers=model,
        flags={"limit": [40, 41], "swap": [120]},
        title="demo walk",
    )
    page = Page(browser, out)
    try:
        shots = {}
        for n in (30, 75):
            page.js("n => window.ikfitViewer.setFrame(n)", n)
            path = tmp_path / f"viewer_frame_{n}.png"
            png = page.page.screenshot(path=str(path))
            shots[n] = _pixels(png)
            print(f"screenshot of frame {n}: {path}")
        a, b = shots[30], shots[75]
        assert a.shape == (VIEWPORT["height"], VIEWPORT["width"], 3)
        assert len(np.unique(a.reshape(-1, 3), axis=0)) > 200  # many distinct colours
        changed = np.any(a != b, axis=2)
        assert changed.sum() > 2000  # the figure moved (and the cursor, the labels)
        # The 3-D view itself changed, not just the labels: look above the controls.
        scene = page.js(
            "(() => { const r = document.getElementById('scene').getBoundingClientRect();"
            " return [r.top, r.bottom]; })()"
        )
        top, bottom = int(scene[0]) + 40, int(scene[1]) - 30
        assert changed[top:bottom].sum() > 500

        # Measured markers (orange discs) and model markers (cyan rings) are drawn; hidden with
        # the checkbox, the orange goes.
        def orange(img):
            return int(
                np.sum(np.all(np.abs(img[top:bottom].astype(int) - [255, 165, 60]) < 12, axis=2))
            )

        assert orange(b) > 20
        page.page.click("#showmarkers")
        assert orange(_pixels(page.page.screenshot())) == 0
        assert page.errors == []
    finally:
        page.close()


def test_ten_minute_capture_size_and_the_work_of_a_frame(counting_browser, tmp_path):
    """Counted, not timed: the page decodes the capture once, at load, and showing a frame of
    the 72,000 does exactly the work of showing it from a 20-frame capture (the same poses and
    as many flags): nothing in setFrame grows with the capture's length."""
    bvh = ten_minute_bvh()
    assert bvh.n_frames == 72_000 and len(bvh.skeleton.joint_names) == 31
    visit = list(range(1000, 61_000, 6000))
    out = write_viewer(bvh, tmp_path / "ten.html", flags={"jump": list(range(0, 72_000, 7200))})
    assert out.stat().st_size / 1e6 < TEN_MINUTES_MAX_MB
    # The same 10 poses (then 10 more, flagged, never shown) as a capture of 20 frames.
    short = Bvh(bvh.skeleton, bvh.motion[visit + list(range(10))], bvh.frame_time)
    small = write_viewer(short, tmp_path / "short.html", flags={"jump": list(range(10, 20))})
    work = {}
    for name, path, frames in (("long", out, visit), ("short", small, range(10))):
        page = Page(counting_browser, path, timeout_s=600.0, count=True)  # a wait, not a bound
        try:
            _, at_load = page.work()
            # one inflate and unshuffle for the motion (no markers here), one plot, one frame
            assert {k: at_load.get(k) for k in ("inflate", "unshuffle", "renderPlot", "draw")} == {
                "inflate": 1, "unshuffle": 1, "renderPlot": 1, "draw": 1}  # fmt: skip
            for n in frames:
                page.js("n => window.ikfitViewer.setFrame(n)", n)
            work[name] = page.work()
            if name == "long":
                check_fk(page, bvh, [0, 35_999, 71_999])
            assert page.errors == []
        finally:
            page.close()
    blocks, calls = work["long"]
    assert work["short"] == (blocks, calls)
    assert calls["setFrame"] == calls["draw"] == calls["fk"] == 10
    assert not {"unpack", "inflate", "unshuffle", "renderPlot"} & set(calls)  # no decoding again


def test_viewer_server_serves_the_file_and_nothing_else(tmp_path):
    import threading
    import urllib.error
    import urllib.request

    from ikfit._viewer import viewer_server

    bvh, _, _ = demo_case()
    out = write_viewer(bvh, tmp_path / "walk.html")
    (tmp_path / "secret.txt").write_text("not for the network")
    server = viewer_server(out, port=0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        assert server.url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(server.url, timeout=10) as r:
            assert r.read() == out.read_bytes()
            assert r.headers["Content-Type"] == "text/html; charset=utf-8"
        with urllib.request.urlopen(server.url + "walk.html", timeout=10) as r:
            assert r.status == 200
        with pytest.raises(urllib.error.HTTPError, match="404"):
            urllib.request.urlopen(server.url + "secret.txt", timeout=10)
    finally:
        server.shutdown()
        server.server_close()
    with pytest.raises(IkfitError, match="cannot read the viewer"):
        viewer_server(tmp_path / "missing.html", port=0)


def test_orbit_pan_zoom_with_mouse_and_touch(browser, tmp_path):
    bvh, _, _ = demo_case()
    page = Page(browser, write_viewer(bvh, tmp_path / "walk.html"))
    try:
        p = page.page
        box = p.locator("#scene").bounding_box()
        cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        cam0 = page.js("window.ikfitViewer.camera()")
        p.mouse.move(cx, cy)
        p.mouse.down()
        p.mouse.move(cx + 100, cy + 40, steps=5)
        p.mouse.up()
        cam1 = page.js("window.ikfitViewer.camera()")
        assert cam1["yaw"] == pytest.approx(cam0["yaw"] - 100 * 0.008)  # orbit
        assert cam1["pitch"] == pytest.approx(cam0["pitch"] + 40 * 0.008)
        assert cam1["dist"] == cam0["dist"] and cam1["pan"] == cam0["pan"]
        p.mouse.wheel(0, 200)
        p.wait_for_function(f"window.ikfitViewer.camera().dist > {cam1['dist']}")
        cam2 = page.js("window.ikfitViewer.camera()")
        assert cam2["dist"] == pytest.approx(cam1["dist"] * np.exp(200 * 0.0015))  # zoom out
        p.keyboard.down("Shift")
        p.mouse.move(cx, cy)
        p.mouse.down()
        p.mouse.move(cx + 50, cy, steps=3)
        p.mouse.up()
        p.keyboard.up("Shift")
        cam3 = page.js("window.ikfitViewer.camera()")
        assert cam3["yaw"] == cam2["yaw"] and np.linalg.norm(cam3["pan"]) > 0  # pan
        # Two fingers spreading apart: pinch zoom in (touch pointer events, as a phone sends).
        page.js(
            """([x, y]) => {
            const el = document.getElementById('scene');
            const ev = (type, id, px) => el.dispatchEvent(new PointerEvent(type, {pointerId: id,
              pointerType: 'touch', clientX: px, clientY: y, bubbles: true, isPrimary: id === 1}));
            ev('pointerdown', 1, x - 20); ev('pointerdown', 2, x + 20);
            ev('pointermove', 1, x - 40); ev('pointermove', 2, x + 40);
            ev('pointerup', 1, x - 40); ev('pointerup', 2, x + 40);
            }""",
            [cx, cy],
        )
        cam4 = page.js("window.ikfitViewer.camera()")
        assert cam4["dist"] < cam3["dist"] * 0.75  # 40 px apart -> 80 px apart: a third closer
        assert page.errors == []
    finally:
        page.close()


def test_playback_and_the_plot_cursor_follow_the_frame(browser, tmp_path):
    bvh, _, _ = demo_case()
    page = Page(browser, write_viewer(bvh, tmp_path / "walk.html"))
    white_columns = """() => {
        const c = document.getElementById('plot'), d = c.getContext('2d')
            .getImageData(0, 0, c.width, c.height).data, cols = [];
        for (let x = 0; x < c.width; x++) {
            let n = 0;
            for (let y = 0; y < c.height; y++) { const i = 4 * (y * c.width + x);
                if (d[i] === 255 && d[i + 1] === 255 && d[i + 2] === 255) n++; }
            if (n > c.height / 2) cols.push(x);
        }
        return [cols, c.width / (window.devicePixelRatio || 1)];
    }"""
    try:
        for n in (0, 150, 299):
            page.js("n => window.ikfitViewer.setFrame(n)", n)
            cols, width = page.js(white_columns)
            x = 44 + n / 299 * (width - 44 - 8)  # the plot's left and right margins
            assert cols and abs(np.mean(cols) - x) <= 1.5, (n, cols, x)
        # The selects list every channel; choosing one re-draws the plot.
        options = page.page.eval_on_selector_all("#chan0 option", "os => os.map(o => o.text)")
        assert options[1:] == [f"{j} {c}" for j, c in bvh.skeleton.channel_labels()]
        page.page.select_option("#chan0", label="Left Shin Xrotation")
        assert page.js("document.getElementById('chan0').value") == str(
            bvh.skeleton.channel_index("Left Shin", "Xrotation")
        )
        # Play at 4x for a moment: the frame advances; pause stops it.
        page.js("window.ikfitViewer.setFrame(0)")
        page.page.select_option("#speed", "4")
        page.page.click("#play")
        page.page.wait_for_function("window.ikfitViewer.frame() > 20", timeout=10_000)
        page.page.click("#play")
        stopped = page.js("window.ikfitViewer.frame()")
        page.page.wait_for_timeout(300)
        assert page.js("window.ikfitViewer.frame()") == stopped
        page.page.click("#next")
        assert page.js("window.ikfitViewer.frame()") == stopped + 1
        assert f"frame {stopped + 1} / 299" in page.page.inner_text("#frameinfo")
        assert page.errors == []
    finally:
        page.close()
