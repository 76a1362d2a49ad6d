"""Pictures of a motion: every function writes a file a person can open, and the file shows what
it says (frame counts, sizes, the figures of a strip, shaded limits, gaps)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("matplotlib", reason='plotting needs matplotlib: pip install "ikfit[plot]"')
Image = pytest.importorskip("PIL.Image", reason="Pillow (a matplotlib dependency) is missing")

from ikfit._demo import demo_markers  # noqa: E402
from ikfit._errors import IkfitError  # noqa: E402
from ikfit._fit.analytic import PAPER_MARKERS, solve_analytic  # noqa: E402
from ikfit._kinematics import MarkerModel, model_markers  # noqa: E402
from ikfit._presets import paper_skeleton  # noqa: E402
from ikfit._render import (  # noqa: E402
    MEASURED_COLOUR,
    SIDE_COLOURS,
    plot_angles,
    plot_gaps,
    plot_residuals,
    render_animation,
    render_strip,
)
from ikfit.io._bvh import Bvh, write_bvh  # noqa: E402


@pytest.fixture(scope="module")
def demo():
    """The demo walk fitted by the paper's analytic solver: (Bvh, markers, marker model)."""
    data, _ = demo_markers()
    y_up = data.to_unit("in").to_y_up()
    fit = solve_analytic(paper_skeleton(), y_up.names, y_up.positions)
    bvh = Bvh(fit.skeleton, fit.frames, 1.0 / data.rate)
    return bvh, data, MarkerModel.build(fit.skeleton, list(PAPER_MARKERS))


def rgb(path_or_image) -> np.ndarray:
    im = path_or_image if not isinstance(path_or_image, str) else Image.open(path_or_image)
    return np.asarray(im.convert("RGB")).astype(int)


def colour_pixels(img: np.ndarray, hex_colour: str, tol: int = 40) -> np.ndarray:
    target = np.array([int(hex_colour[i : i + 2], 16) for i in (1, 3, 5)])
    return np.abs(img - target).max(axis=2) <= tol


def assert_shows_figure(img: np.ndarray):
    """Not blank: left (blue) and right (red) limbs are drawn."""
    assert img.std() > 5
    assert colour_pixels(img, SIDE_COLOURS["left"]).sum() > 50
    assert colour_pixels(img, SIDE_COLOURS["right"]).sum() > 50


def test_gif_has_every_frame_at_the_capture_rate(demo, tmp_path):
    bvh, data, model = demo
    out = tmp_path / "walk.gif"
    assert render_animation(bvh, out, markers=data, model_markers=model, view="all") == out
    im = Image.open(out)
    assert im.n_frames == bvh.n_frames == 300
    assert im.size == (3 * 480, 480)
    # 60 frames/s is under a GIF's 0.02 s floor: the delay is 20 ms (see the module docstring).
    assert im.info["duration"] == 20
    frames = []
    for k in (0, 150):
        im.seek(k)
        frames.append(rgb(im.copy()))
        assert_shows_figure(frames[-1])
        assert colour_pixels(frames[-1], MEASURED_COLOUR).sum() > 20  # the measured markers
    assert np.abs(frames[0] - frames[1]).max(axis=2).astype(bool).sum() > 500  # it moves


def test_gif_step_and_fps(demo, tmp_path):
    bvh, _, _ = demo
    out = tmp_path / "walk.gif"
    render_animation(bvh, out, view="side", step=2)  # real time at 30 frames/s
    im = Image.open(out)
    assert im.n_frames == 150 and im.size == (480, 480)
    assert im.info["duration"] == 30  # 1/30 s in whole centiseconds
    render_animation(bvh, out, view="front", fps=10, step=30)
    im = Image.open(out)
    assert im.n_frames == 10 and im.info["duration"] == 100


def test_mp4_has_every_frame_at_the_exact_rate(demo, tmp_path):
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg", reason="MP4 needs imageio-ffmpeg")
    bvh, data, model = demo
    out = tmp_path / "walk.mp4"
    render_animation(bvh, out, markers=data, model_markers=model, view="3d")
    reader = imageio_ffmpeg.read_frames(str(out))
    meta = next(reader)
    assert tuple(meta["size"]) == (480, 480)
    assert meta["fps"] == pytest.approx(60.0)
    frames = [np.frombuffer(f, np.uint8).reshape(480, 480, 3).astype(int) for f in reader]
    assert len(frames) == bvh.n_frames
    assert_shows_figure(frames[100])


def test_animation_reads_a_bvh_path_and_refuses_bad_requests(tmp_path):
    sk = paper_skeleton()
    q = np.tile(sk.zero_frame(), (4, 1))
    q[:, sk.channel_index("Hip", "Yposition")] = 40.0
    path = tmp_path / "stand.bvh"
    write_bvh(path, sk, q, 1 / 24)
    out = tmp_path / "stand.gif"
    render_animation(path, out, view="front", file_unit="in")
    assert Image.open(out).n_frames == 4
    with pytest.raises(IkfitError, match=r"\.gif or \.mp4"):
        render_animation(path, tmp_path / "x.avi")
    with pytest.raises(IkfitError, match="view must be one of"):
        render_animation(path, out, view="top")
    data, _ = demo_markers(n_frames=5)
    with pytest.raises(IkfitError, match="markers have 5 frames, the motion 4"):
        render_animation(path, out, markers=data)


def runs(mask_1d: np.ndarray) -> list[tuple[int, int]]:
    edges = np.diff(np.concatenate([[0], mask_1d.astype(int), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def count_figures(img: np.ndarray) -> int:
    """Figures of a strip: each stands on its own grey floor segment with both legs' colours
    in the columns above it."""
    floor = colour_pixels(img, "#bbbbbb", tol=8)
    limbs_l = colour_pixels(img, SIDE_COLOURS["left"])
    limbs_r = colour_pixels(img, SIDE_COLOURS["right"])
    lines = [r for r in range(img.shape[0]) if floor[r].sum() > 0.3 * img.shape[1]]
    count, previous = 0, -10
    for r in lines:
        if r - previous <= 2:  # the same (anti-aliased) line
            previous = r
            continue
        previous = r
        merged: list[list[int]] = []  # a foot drawn over the floor splits it: rejoin
        for a, b in runs(floor[r]):
            if merged and a - merged[-1][1] < 18:
                merged[-1][1] = b
            else:
                merged.append([a, b])
        for a, b in merged:
            if b - a > 60:  # a floor, not anti-aliased text
                above = slice(max(0, r - 400), r + 2)
                assert limbs_l[above, a:b].sum() > 20 and limbs_r[above, a:b].sum() > 20
                count += 1
    return count


def test_strip_has_n_labelled_figures(demo, tmp_path):
    bvh, data, _ = demo
    out = tmp_path / "strip.png"
    render_strip(bvh, out, n=20, markers=data)
    img = rgb(str(out))
    assert_shows_figure(img)
    assert count_figures(img) == 20
    out5 = tmp_path / "strip5.png"
    render_strip(bvh, out5, n=5, start=100, step=3)
    assert count_figures(rgb(str(out5))) == 5
    with pytest.raises(IkfitError, match="the motion has 300"):
        render_strip(bvh, out, n=20, start=290)


def test_render_from_the_shell_imports_no_jax(demo, tmp_path):
    """``ikfit render`` fits nothing: a fresh interpreter draws the strip with numpy forward
    kinematics (``ikfit._fk``) and leaves JAX unloaded (issue 16: commands that fit nothing do
    not pay for JAX's import), and the strip it writes shows the figure six times."""
    import subprocess
    import sys

    from ikfit.io._csv import write_csv

    bvh, data, _ = demo
    write_bvh(tmp_path / "walk.bvh", bvh.skeleton, bvh.motion, bvh.frame_time)
    write_csv(tmp_path / "walk.csv", data)
    code = ("import sys; from ikfit._cli import main; code = main(sys.argv[1:]); "
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'jax', 'jaxlib', 'equinox'}))")
    out = subprocess.run([sys.executable, "-c", code, "render", str(tmp_path / "walk.bvh"),
                          "--markers", str(tmp_path / "walk.csv"), "--strip", "6",
                          "-o", str(tmp_path / "s.png")],
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout[-400:]
    img = rgb(str(tmp_path / "s.png"))
    assert_shows_figure(img)
    assert count_figures(img) == 6


def test_angles_shade_the_limits(demo, tmp_path):
    bvh, _, _ = demo
    labels = bvh.skeleton.channel_labels()
    pick = [i for i, (j, c) in enumerate(labels) if j in ("Left Thigh", "Left Shin")]
    plain, shaded = tmp_path / "plain.png", tmp_path / "shaded.png"
    values = bvh.motion[:, pick]
    names = [labels[i] for i in pick]
    plot_angles(values, names, plain, rate=bvh.rate)
    limits = {("Left Shin", "Xrotation"): (0.0, 60.0), "Left Thigh Xrotation": (-30, 15)}
    plot_angles(values, names, shaded, rate=bvh.rate, limits=limits)
    a, b = rgb(str(plain)), rgb(str(shaded))
    assert a.shape == b.shape and a.std() > 5
    # The X channel's red at alpha 0.13 over white: a pale pink band, only where limits are given.
    pink = "#f8e0e4"
    n_plain, n_shaded = colour_pixels(a, pink, tol=6).sum(), colour_pixels(b, pink, tol=6).sum()
    assert n_shaded > 20000 and n_shaded > 20 * n_plain  # plain: anti-aliased edges only
    with pytest.raises(IkfitError, match="matches no plotted channel"):
        plot_angles(values, names, plain, rate=60, limits={("Head", "Xrotation"): (0, 1)})


def test_residuals_and_gaps(demo, tmp_path):
    bvh, data, model = demo
    y_up = data.to_unit("in").to_y_up()
    fn = jax.jit(jax.vmap(lambda q: model_markers(model, q)))
    res_mm = np.linalg.norm(np.asarray(fn(jnp.asarray(bvh.motion))) - y_up.positions, axis=2) * 25.4
    valid = data.valid.copy()
    valid[40:75, 3] = False
    res_mm[~valid] = np.nan
    out = tmp_path / "res.png"
    plot_residuals(res_mm, data.names, out, rate=data.rate)
    img = rgb(str(out))
    assert img.std() > 5 and colour_pixels(img, "#cccccc", tol=2).sum() > 500  # the grey gap
    gaps = tmp_path / "gaps.png"
    plot_gaps(valid, data.names, gaps, rate=data.rate)
    g = rgb(str(gaps))
    red = colour_pixels(g, "#d62828", tol=10).sum()
    seen = colour_pixels(g, "#dde8f3", tol=6).sum()
    # 35 of 3000 marker-frames are missing: the red area is about that share of the map.
    assert 0.5 * 35 / 3000 < red / (red + seen) < 2 * 35 / 3000
    with pytest.raises(IkfitError, match="10 markers but 2 names"):
        plot_gaps(valid, ["a", "b"], gaps, rate=60)


def test_without_matplotlib_the_error_names_the_extra(monkeypatch, tmp_path):
    import sys

    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    with pytest.raises(IkfitError, match=r'pip install "ikfit\[plot\]"'):
        plot_gaps(np.ones((3, 1), bool), ["a"], tmp_path / "g.png", rate=60)
    assert not (tmp_path / "g.png").exists()
