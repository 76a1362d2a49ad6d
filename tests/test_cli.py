"""`ikfit run` / `ikfit inspect` as a user meets them: outputs, summaries, one-line errors."""

from __future__ import annotations

import numpy as np
import pytest

from ikfit._cli import main
from ikfit._markers import MarkerData
from ikfit.io._bvh import read_bvh
from ikfit.io._csv import read_csv
from ikfit.io._detect import read_markers
from ikfit.io._trc import write_trc


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    folder = tmp_path_factory.mktemp("demo")
    out = folder / "walk.bvh"
    code = main(["run", "--demo", "-o", str(out)])
    return code, folder, out


def _listing(folder):
    return sorted(p.name for p in folder.iterdir())


def test_demo_writes_the_csv_input_and_the_bvh(demo, capsys):
    code, folder, out = demo
    assert code == 0
    assert _listing(folder) == ["walk.bvh", "walk.csv"]  # no temporary files left
    bvh = read_bvh(out, unit="in")
    assert bvh.n_frames == 300
    assert bvh.frame_time == pytest.approx(1 / 60)
    assert "Left Collar" in bvh.skeleton.names
    data = read_csv(folder / "walk.csv")
    assert data.n_markers == 10 and data.n_frames == 300 and data.rate == pytest.approx(60)
    assert np.isfinite(bvh.motion).all()


def test_demo_fit_is_within_the_noise(tmp_path, capsys):
    code = main(["run", "--demo", "-o", str(tmp_path / "d.bvh")])
    text = capsys.readouterr().out
    assert code == 0
    for word in ("frames     300 at 60 Hz", "marker RMS", "worst",
                 "not converged  0 of 300 fitted frames", "verdict    ok"):
        assert word in text
    rms = float(text.split("\nmarker RMS")[1].split("mm")[0])
    assert 0.3 < rms < 0.8  # the demo adds 0.5 mm of noise per coordinate


def test_analytic_method_on_the_demo_csv(demo, tmp_path, capsys):
    _, folder, _ = demo
    out = tmp_path / "analytic.bvh"
    assert main(["run", str(folder / "walk.csv"), "--method", "analytic", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "method     analytic" in text
    assert read_bvh(out, unit="in").n_frames == 300


def _fails(capsys, argv):
    code = main(argv)
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.startswith("ikfit: error: ") and "\n" not in err and "Traceback" not in err
    return err


def test_missing_input_is_one_line_and_exit_2(tmp_path, capsys):
    err = _fails(capsys, ["run", str(tmp_path / "nope.trc")])
    assert "nope.trc" in err and "not found" in err
    assert _listing(tmp_path) == []


def test_garbage_input_writes_nothing(tmp_path, capsys):
    bad = tmp_path / "junk.trc"
    bad.write_bytes(bytes(range(256)) * 8)
    before = bad.read_bytes()
    err = _fails(capsys, ["run", str(bad)])
    assert "junk.trc" in err
    assert _listing(tmp_path) == ["junk.trc"] and bad.read_bytes() == before


def test_output_equal_to_input_is_refused(demo, tmp_path, capsys):
    _, folder, _ = demo
    src = tmp_path / "walk.csv"
    src.write_bytes((folder / "walk.csv").read_bytes())
    before = src.read_bytes()
    err = _fails(capsys, ["run", str(src), "-o", str(src)])
    assert "is the input" in err
    assert src.read_bytes() == before and _listing(tmp_path) == ["walk.csv"]


def test_missing_output_folder_is_refused(demo, tmp_path, capsys):
    _, folder, _ = demo
    err = _fails(capsys, ["run", str(folder / "walk.csv"), "-o", str(tmp_path / "no" / "x.bvh")])
    assert "does not exist" in err


@pytest.mark.parametrize(
    ("toml", "expect"),
    [
        ('[skeleton]\npreset = "paper"\n[markers]\nLKNE = { joint = "Left Shin" }\n[solver]\nspeed = 3\n',
         "unknown key 'speed'"),
        ('[skeleton]\npreset = "paper"\n[markers]\nLKNE = { joint = "Left Knee" }\n',
         "no joint 'Left Knee'"),
        ('[skeleton]\npreset = "paper"\n[markrs]\n', "unknown section [markrs]"),
        ('[skeleton]\npreset = "paper"\n[markers]\nLKNE = { joint = "Left Shin", offset = [1, 2] }\n',
         "offset must be three numbers"),
        ("[skeleton\n", "not valid TOML"),
        ('[skeleton]\npreset = "paper"\n[markers]\nLKNE = { joint = "Left Shin" }\n[solver]\n'
         'hinge = { Knee = [0, 0, 1] }\n', "hinge: the skeleton has no joint 'Knee'"),
        ('[skeleton]\npreset = "paper"\n[markers]\nLKNE = { joint = "Left Shin" }\n[solver]\n'
         'hinge = { "Left Shin" = [0, 0, 0] }\n', "[solver] hinge: ('Left Shin', (0, 0, 0)) is not (joint, (x, y, z)) with a nonzero axis"),
        ('[skeleton]\npreset = "paper"\n[markers]\nLKNE = { joint = "Left Shin" }\n[solver]\n'
         'hinge = { Hip = [1, 0, 0] }\n', "'Hip' is the root"),
    ],
)  # fmt: skip
def test_config_mistakes_are_named(demo, tmp_path, capsys, toml, expect):
    _, folder, _ = demo
    cfg = tmp_path / "bad.toml"
    cfg.write_text(toml)
    err = _fails(
        capsys, ["run", str(folder / "walk.csv"), "-c", str(cfg), "-o", str(tmp_path / "o.bvh")]
    )
    assert expect in err and "bad.toml" in err
    assert not (tmp_path / "o.bvh").exists()


def test_markers_the_file_lacks_are_a_warning_and_left_out(demo, tmp_path, capsys):
    _, folder, _ = demo
    cfg = tmp_path / "more.toml"
    cfg.write_text(
        '[skeleton]\npreset = "paper"\n[markers]\n'
        + "".join(f'{n} = {{ joint = "{j}" }}\n' for n, j in [
            ("LTHI", "Left Thigh"), ("RTHI", "Right Thigh"), ("LKNE", "Left Shin"),
            ("RKNE", "Right Shin"), ("LANK", "Left Foot"), ("RANK", "Right Foot"),
            ("LTOE", "Left Toe"), ("RTOE", "Right Toe"), ("LSHO", "Left Shoulder"),
            ("RSHO", "Right Shoulder"), ("HEAD", "Head")])
    )  # fmt: skip
    code = main(["run", str(folder / "walk.csv"), "-c", str(cfg), "-o", str(tmp_path / "o.bvh")])
    cap = capsys.readouterr()
    assert code == 0
    assert "HEAD" in cap.err and "missing" in cap.err
    assert "missing    HEAD" in cap.out


def test_labels_with_a_subject_prefix_fit_as_the_plain_names(demo, tmp_path, capsys):
    """A TRC (its reader keeps labels as written) whose every label is ``Sub01:NAME``: the
    preset is chosen by the names without the prefix, and the markers are found the same way
    (before, the preset was chosen and then none of its markers was found: exit 2). Two
    subjects' labels are one line and exit 2, nothing written."""
    _, folder, out = demo
    data = read_csv(folder / "walk.csv")
    prefixed = tmp_path / "prefixed.trc"
    write_trc(prefixed, data.replace(names=tuple("Sub01:" + n for n in data.names)))
    plain = tmp_path / "plain.trc"
    write_trc(plain, data)
    assert main(["run", str(plain)]) == 0
    assert main(["run", str(prefixed)]) == 0
    capsys.readouterr()
    a = read_bvh(plain.with_suffix(".bvh"), unit="in")
    b = read_bvh(prefixed.with_suffix(".bvh"), unit="in")
    np.testing.assert_array_equal(a.motion, b.motion)
    two = tmp_path / "two.trc"
    names = tuple("A:" + n for n in data.names) + tuple("B:" + n for n in data.names)
    both = np.concatenate([data.positions, data.positions + 1000.0], axis=1)
    write_trc(two, MarkerData(names, both, data.rate, up=data.up))
    err = _fails(capsys, ["run", str(two)])
    assert "marker " in err and "is in the file 2 times" in err and "several subjects" in err
    assert not two.with_suffix(".bvh").exists()


def test_labels_traded_throughout_are_traded_back_unless_kept(data_dir, tmp_path, capsys):
    """vicon370's walk with LTHI and LKNE traded in every frame, as a TRC: ``ikfit run`` fits
    them traded back, says so in the summary, and writes the BVH of the file as labelled right;
    ``--keep-labels`` fits them as they are and its check says the trade."""
    data = read_markers(data_dir / "c3d" / "vicon370_gait-raw.c3d")
    plain, traded = tmp_path / "plain.trc", tmp_path / "traded.trc"
    write_trc(plain, data)
    names = list(data.names)
    i, k = names.index("LTHI"), names.index("LKNE")
    names[i], names[k] = names[k], names[i]
    write_trc(traded, data.replace(names=tuple(names)))
    assert main(["run", str(plain)]) == 0
    capsys.readouterr()
    assert main(["run", str(traded)]) == 0
    said = capsys.readouterr()
    assert "labels LTHI/LKNE looked traded for the whole trial; fitted with them traded back" \
        in said.out + said.err  # fmt: skip
    a, b = read_bvh(plain.with_suffix(".bvh")), read_bvh(traded.with_suffix(".bvh"))
    np.testing.assert_allclose(a.motion, b.motion, atol=1e-3)
    kept = tmp_path / "kept.bvh"
    assert main(["run", str(traded), "--keep-labels", "-o", str(kept)]) == 0
    said = capsys.readouterr()
    assert "labels traded for the whole trial? LTHI and LKNE" in said.out + said.err
    assert "traded back" not in said.out + said.err
    assert np.abs(read_bvh(kept).motion - a.motion).max() > 1.0


def test_inspect_prints_the_table(demo, capsys):
    _, folder, _ = demo
    assert main(["inspect", str(folder / "walk.csv")]) == 0
    out = capsys.readouterr().out
    assert "LTHI" in out and "300" in out and "60" in out


def test_robust_prior_lowpass_and_method_flags_reach_the_fit_with_any_config(tmp_path, capsys,
                                                                          monkeypatch):  # fmt: skip
    import ikfit._pipeline.runner as pipeline  # where run looks fit_prepared up

    assert main(["run", "--demo", "-o", str(tmp_path / "demo.bvh")]) == 0
    seen = []
    real = pipeline.fit_prepared

    def spy(prepared, config, **kwargs):
        seen.append(config)
        return real(prepared, config, **kwargs)

    monkeypatch.setattr(pipeline, "fit_prepared", spy)
    csv = str(tmp_path / "demo.csv")
    out = str(tmp_path / "a.bvh")
    assert main(["run", csv, "-c", "paper", "--robust", "huber", "-o", out]) == 0
    # no -c: the options apply to the preset chosen automatically
    assert main(["run", csv, "--prior", "0.5", "--lowpass", "6", "-o", out]) == 0
    assert main(["run", csv, "--method", "lsq", "-o", out]) == 0
    assert [(c.solver.robust, c.solver.prior) for c in seen] == [
        ("huber", 0.03), ("cauchy", 0.5), ("none", 1e-6)]  # fmt: skip
    assert seen[1].name == "paper" and seen[1].input_lowpass_hz == 6.0
    assert seen[0].limits and seen[0].input_clean  # the robust default: limits and cleaning
    assert seen[2].limits == {} and not seen[2].input_clean  # plain least squares: neither
    capsys.readouterr()
    assert main(["run", csv, "-c", "paper", "--prior", "-1", "-o", str(tmp_path / "c.bvh")]) == 2
    err = capsys.readouterr().err.strip()
    assert "prior -1.0: expected a weight >= 0" in err and "\n" not in err
    assert not (tmp_path / "c.bvh").exists()


def test_version_is_the_package_version(capsys):
    import importlib.metadata
    import os
    import subprocess
    import sys
    import tomllib
    from pathlib import Path

    pyproject = Path(__file__).resolve().parents[1] / "pyproject.toml"
    declared = tomllib.loads(pyproject.read_text())["project"]["version"]
    assert declared == importlib.metadata.version("ikfit")  # the installed package is this tree
    assert main(["--version"]) == 0
    assert capsys.readouterr().out == f"ikfit {declared}\n"
    done = subprocess.run([sys.executable, "-m", "ikfit._cli", "--version"], capture_output=True,
                          text=True, env={**os.environ, "JAX_PLATFORMS": "cpu"})  # fmt: skip
    assert (done.returncode, done.stdout, done.stderr) == (0, f"ikfit {declared}\n", "")


def test_demo_takes_the_options_of_a_run(tmp_path, capsys):
    """``--demo`` is a run like any other on the CSV it writes: --report, --angles ... work."""
    import json

    out = tmp_path / "d.bvh"
    code = main(["run", "--demo", "-o", str(out), "--report", "--angles", str(tmp_path / "d.mot")])
    text = capsys.readouterr().out
    assert code == 0
    assert _listing(tmp_path) == ["d.bvh", "d.csv", "d.html", "d.json", "d.mot"]
    assert (
        f"wrote      {tmp_path / 'd.html'}" in text and f"wrote      {tmp_path / 'd.mot'}" in text
    )
    report = json.loads((tmp_path / "d.json").read_text())
    rms = float(text.split("\nmarker RMS")[1].split("mm")[0])
    assert report["frames"] == 300 and abs(report["marker_rms_mm"] - rms) < 0.01
    assert "config     paper" in text  # the demo's preset, as before


_HEAVY = ("jax", "jaxlib", "equinox", "optimistix", "matplotlib")
_IMPORTS = """
import sys
from ikfit._cli import main
code = main(sys.argv[1:]) if sys.argv[1:] else (__import__("ikfit").preset_config("gait2354"), 0)
print(sorted({m.split(".")[0] for m in sys.modules} & set(%r)))
"""


@pytest.mark.parametrize("argv", [["--help"], ["--version"], ["inspect", "{trc}"], [],
                                  ["view", "{bvh}", "--markers", "{trc}", "-o", "{html}"]])  # fmt: skip
def test_commands_that_fit_nothing_import_no_jax(argv, tmp_path):
    # A fresh interpreter (this test process has JAX loaded): what `ikfit --help`, `ikfit
    # inspect FILE`, `ikfit view` and loading a config (no argv) leave in sys.modules. JAX's
    # import is most of a fitting command's start-up (issue 16: these commands in <= 0.5 s).
    # (`ikfit render` needs matplotlib: test_render checks it loads no JAX.)
    import subprocess
    import sys

    from ikfit._demo import demo_markers
    from ikfit._presets import paper_skeleton
    from ikfit.io._bvh import write_bvh
    from ikfit.io._trc import write_trc

    trc, bvh, html = tmp_path / "walk.trc", tmp_path / "walk.bvh", tmp_path / "walk.html"
    write_trc(trc, demo_markers(n_frames=30)[0])
    sk = paper_skeleton()
    write_bvh(bvh, sk, np.zeros((30, sk.n_channels)), 1 / 60)
    args = [a.format(trc=trc, bvh=bvh, html=html) for a in argv]
    out = subprocess.run([sys.executable, "-c", _IMPORTS % (_HEAVY,), *args],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout[-400:]


_LAPACK = """
import sys
from ikfit._cli import main
code = main(sys.argv[1:])
print(code, "scipy.linalg" in sys.modules, "scipy.linalg.cython_lapack" in sys.modules)
import numpy as np, scipy.linalg
a = np.array([[4.0, 2.0, 0.5], [2.0, 3.0, 0.2], [0.5, 0.2, 2.0]])
b = np.array([1.0, -2.0, 0.5])
lu, piv = scipy.linalg.lu_factor(a)  # scipy's own LAPACK wrappers, loaded after ikfit's
print(np.allclose(scipy.linalg.lu_solve((lu, piv), b), np.linalg.solve(a, b)),
      np.allclose(scipy.linalg.cho_solve(scipy.linalg.cho_factor(a), b), np.linalg.solve(a, b)))
"""


def test_a_fitting_command_gives_jax_scipys_lapack_without_scipy_linalg(tmp_path):
    # ikfit._blas.scipy_lapack_alone: JAX's LAPACK kernels come from scipy's two Cython modules,
    # loaded by `ikfit run` without the scipy.linalg package around them (0.1 s of every fitting
    # process). The fit still runs on them (exit 0: a plausible fit), and scipy.linalg imported
    # afterwards works as ever.
    import subprocess
    import sys

    out = tmp_path / "demo.bvh"
    done = subprocess.run([sys.executable, "-c", _LAPACK, "run", "--demo", "-o", str(out)],
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.split()[-5:] == ["0", "False", "True", "True", "True"], done.stdout[-400:]
    assert out.stat().st_size > 0
