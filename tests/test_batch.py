"""``ikfit batch``: many trials in this process, a spawn process pool and a Dask cluster; bad files
reported and skipped; resumable; the summary table and CSV."""

from __future__ import annotations

import csv
import os

import numpy as np
import pytest

from ikfit._batch import SUMMARY_NAME, batch, expand_inputs, format_table, output_paths
from ikfit._cli import main
from ikfit._config import preset_config
from ikfit._demo import demo_markers
from ikfit._errors import IkfitError
from ikfit._kinematics import MarkerModel, model_markers_batch
from ikfit._markers import MarkerData
from ikfit._pipeline import RunOptions
from ikfit.io._angles import read_angles
from ikfit.io._bvh import read_bvh
from ikfit.io._csv import write_csv
from ikfit.io._trc import write_trc

# The markers of OpenSim's gait2354 walk: the preset's, less the knee and ankle markers that only
# its static trial carries (the batch warns that those are missing).
STATIC_ONLY = {f"{s}.{j}.{k}" for s in "RL" for j in ("Knee", "Ankle") for k in ("Lat", "Med")}


def gait_walk(frames: int = 151, rate: float = 60.0) -> MarkerData:
    """A walk of the gait2354 preset's model (OpenSim's axes: X forward, Y up, mm): the pelvis
    at 1.2 m/s, hips, knees and ankles swinging at 1 Hz within their limits, each ankle about
    its hinge's axis (``[solver.hinge]``, scipy's rotation written as the talus's Euler
    channels: BVH "Zrotation Xrotation Yrotation" is scipy's intrinsic "ZXY"), 0.5 mm noise."""
    from scipy.spatial.transform import Rotation

    cfg = preset_config("gait2354")
    hinge = dict(cfg.solver.hinge)
    sk = cfg.skeleton
    t = np.arange(frames) / rate
    q = np.tile(sk.zero_frame(), (frames, 1))
    q[:, sk.channel_index("pelvis", "Xposition")] += 1200.0 * t
    for side, phase in (("r", 0.0), ("l", np.pi)):
        swing = np.sin(2 * np.pi * t + phase)
        q[:, sk.channel_index(f"femur_{side}", "Zrotation")] = 25.0 * swing
        q[:, sk.channel_index(f"tibia_{side}", "Zrotation")] = -30.0 * (1.0 + swing)
        talus = [sk.channel_index(f"talus_{side}", c) for c in ("Zrotation", "Xrotation",
                                                               "Yrotation")]  # fmt: skip
        turn = np.radians(10.0 * swing)[:, None] * np.asarray(hinge[f"talus_{side}"])
        q[:, talus] = Rotation.from_rotvec(turn).as_euler("ZXY", degrees=True)
    markers = [m for m in cfg.markers if m.name not in STATIC_ONLY]
    p = model_markers_batch(MarkerModel.build(sk, markers), q)
    p = p + np.random.default_rng(0).normal(scale=0.5, size=p.shape)
    return MarkerData(tuple(m.name for m in markers), p, rate, unit="mm", up="y")


def assert_same_bvh(got, want):
    """The same skeleton text and frame time, and the same motion to 1e-3 (degrees, cm): the
    solver stops within 0.05 mm of an optimum, so a worker whose JAX runs in float32 where this
    test process enables float64 lands ~1e-4 deg away from the same answer."""
    a, b = got.read_text(), want.read_text()
    assert a.split("MOTION")[0] == b.split("MOTION")[0]
    ma, mb = read_bvh(got), read_bvh(want)
    assert ma.frame_time == mb.frame_time and ma.motion.shape == mb.motion.shape
    assert np.abs(ma.motion - mb.motion).max() < 1e-3


@pytest.fixture(scope="module")
def trials(tmp_path_factory):
    """Two demo walks of 300 and 250 frames (CSV, the paper preset), a gait2354 walk as a TRC
    (151 frames, its preset detected) and a file that is no marker file."""
    folder = tmp_path_factory.mktemp("trials")
    data, _ = demo_markers()
    write_csv(folder / "walk300.csv", data)
    write_csv(folder / "walk250.csv", data.replace(positions=data.positions[:250]))
    (folder / "broken.trc").write_text("this is not a marker file\n")
    gait = tmp_path_factory.mktemp("gait") / "gait_walk.trc"
    write_trc(gait, gait_walk())
    return folder, gait


@pytest.fixture(scope="module")
def in_process(trials, tmp_path_factory):
    folder, real = trials
    out = tmp_path_factory.mktemp("out1")
    seen = []
    rows = batch([folder, real], out, workers=1, progress=lambda d, t, r: seen.append((d, t)))
    return rows, out, seen


def test_expand_inputs_folders_globs_files(trials, tmp_path):
    folder, real = trials
    (folder / SUMMARY_NAME).write_text("input\n")  # a previous summary is never an input
    try:
        got = expand_inputs([folder, str(folder / "walk*.csv"), real])
    finally:
        (folder / SUMMARY_NAME).unlink()
    assert [p.name for p in got] == ["broken.trc", "walk250.csv", "walk300.csv", real.name]
    with pytest.raises(IkfitError, match="no files match"):
        expand_inputs([str(folder / "*.c3d")])
    with pytest.raises(IkfitError, match="input not found"):
        expand_inputs([tmp_path / "absent.trc"])


def test_output_names_never_collide(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    ins = [a / "walk.trc", b / "walk.trc", a / "walk.c3d", a / "run.trc"]
    outs = output_paths(ins, tmp_path / "o")
    assert [p.name for p in outs] == [
        "a-walk.trc.bvh",
        "b-walk.trc.bvh",
        "a-walk.c3d.bvh",
        "run.bvh",
    ]


def test_batch_converts_good_trials_and_reports_the_bad_one(in_process, trials):
    rows, out, seen = in_process
    by_name = {os.path.basename(r.input): r for r in rows}
    assert [os.path.basename(r.input) for r in rows] == [
        "broken.trc", "walk250.csv", "walk300.csv", "gait_walk.trc"
    ]  # fmt: skip
    bad = by_name["broken.trc"]
    assert bad.status == "failed" and "broken.trc" in bad.error and "\n" not in bad.error
    assert not (out / "broken.bvh").exists()
    for name, frames, preset in [
        ("walk250.csv", 250, "paper"), ("walk300.csv", 300, "paper"),
        ("gait_walk.trc", 151, "gait2354"),
    ]:  # fmt: skip
        r = by_name[name]
        assert (r.status, r.frames, r.preset) == ("ok", frames, preset)
        assert read_bvh(r.output, unit="in").n_frames == frames
        assert r.not_converged == 0 and r.rms_mm <= r.max_mm
    # 0.5 mm of noise per coordinate: the true pose leaves sqrt(3) * 0.5 = 0.87 mm RMS and the
    # least-squares pose less (its channels absorb some noise)
    assert by_name["walk300.csv"].rms_mm < 0.87 and by_name["gait_walk.trc"].rms_mm < 0.87
    assert seen == [(k, 4) for k in range(1, 5)]
    with open(out / SUMMARY_NAME, newline="") as f:
        table = list(csv.DictReader(f))
    assert [t["status"] for t in table] == [r.status for r in rows]
    assert table[3]["frames"] == "151" and "R.Knee.Lat" in table[3]["warnings"]
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["walk250.bvh", "walk300.bvh", "gait_walk.bvh", SUMMARY_NAME]
    )  # no temporary files left


def test_batch_resumes_skipping_up_to_date_outputs(in_process, trials):
    rows, out, _ = in_process
    folder, real = trials
    again = batch([folder, real], out, workers=1)
    assert [r.status for r in again] == ["failed", "skipped", "skipped", "skipped"]
    st = (folder / "walk250.csv").stat()
    bvh = out / "walk250.bvh"
    os.utime(folder / "walk250.csv", ns=(st.st_atime_ns, bvh.stat().st_mtime_ns + 10**9))
    redo = batch([folder / "walk250.csv", folder / "walk300.csv"], out, workers=1)
    assert [r.status for r in redo] == ["ok", "skipped"]  # the input changed after its output
    forced = batch([folder / "walk300.csv"], out, workers=1, force=True)
    assert forced[0].status == "ok" and forced[0].frames == 300
    text = format_table(again)
    assert "up to date" in text and "1 failed" in text and "broken.trc" in text


@pytest.fixture(scope="module")
def nominal(trials, tmp_path_factory):
    """The two demo walks in this process on the preset's nominal figure (``calibrate=False``,
    ``--no-calibrate``): the reference for the pool and the cluster, whose workers then compile
    no calibration each."""
    folder, _ = trials
    out = tmp_path_factory.mktemp("nominal")
    rows = batch([folder / "walk250.csv", folder / "walk300.csv"], out, workers=1,
                 options=RunOptions(calibrate=False))  # fmt: skip
    return rows, out


def test_batch_calibrates_each_trial_unless_told_not_to(in_process, nominal):
    (_, out, _), (rows, plain) = in_process, nominal
    assert [r.status for r in rows] == ["ok", "ok"]
    preset = read_bvh(plain / "walk300.bvh", unit="in").skeleton
    assert np.array_equal(preset.offsets, preset_config("paper").skeleton.offsets)
    calibrated = read_bvh(out / "walk300.bvh", unit="in").skeleton  # the subject's own figure
    assert calibrated.names == preset.names and not np.allclose(calibrated.offsets, preset.offsets)


def test_process_pool_gives_the_same_bvh(nominal, trials, tmp_path):
    _, out = nominal
    folder, _ = trials
    pooled = batch([folder / "walk250.csv", folder / "walk300.csv"], tmp_path, workers=2,
                   options=RunOptions(calibrate=False))  # fmt: skip
    assert [r.status for r in pooled] == ["ok", "ok"]
    for name in ("walk250.bvh", "walk300.bvh"):
        assert_same_bvh(tmp_path / name, out / name)


def test_dask_cluster_gives_the_same_bvh(nominal, trials, tmp_path):
    distributed = pytest.importorskip("dask.distributed", reason="dask[distributed] not installed")
    _, out = nominal
    folder, _ = trials
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        got = batch(
            [folder / "walk250.csv", folder / "broken.trc", folder / "walk300.csv"],
            tmp_path,
            scheduler=cluster.scheduler_address,
            options=RunOptions(calibrate=False),
        )
    assert [r.status for r in got] == ["ok", "failed", "ok"]
    assert "not a marker file" in got[1].error
    for name in ("walk250.bvh", "walk300.bvh"):
        assert_same_bvh(tmp_path / name, out / name)


def test_cli_batch_exit_codes(in_process, nominal, trials, tmp_path, capsys):
    rows, out, _ = in_process
    folder, _ = trials
    assert main(["batch", str(folder), "-o", str(out), "--workers", "1"]) == 1  # broken.trc
    captured = capsys.readouterr()
    assert "trials [" in captured.err and "3/3 (1 failed)" in captured.err
    assert "RMS mm" in captured.out and "up to date" in captured.out
    assert "broken.trc" in captured.out
    good = str(folder / "walk*.csv")
    assert main(["batch", good, "-o", str(out), "--workers", "1"]) == 0
    assert main(["batch", good, "-o", str(tmp_path / "nc"), "--workers", "1", "--no-calibrate"]) == 0
    assert_same_bvh(tmp_path / "nc" / "walk300.bvh", nominal[1] / "walk300.bvh")
    assert main(["batch", str(tmp_path / "nothing.trc"), "-o", str(out)]) == 2
    assert "input not found" in capsys.readouterr().err
    assert main(["batch", good, "-o", str(out), "-c", str(tmp_path / "no.toml")]) == 2


def test_batch_takes_every_run_option_and_writes_the_extras(nominal, trials, tmp_path):
    # The same trial through `ikfit run` and through `ikfit batch` with the same options must
    # give the same BVH and the same joint-angle table; the options change the fit (a plain
    # lsq fit without the low-pass differs from the nominal default's BVH).
    folder, _ = trials
    trial = folder / "walk300.csv"
    opts = ["--no-calibrate", "--robust", "none", "--lowpass", "6", "--prior", "0.1"]
    ran = tmp_path / "ran.bvh"
    assert main(["run", str(trial), "-o", str(ran), "--angles", str(tmp_path / "ran.mot"),
                 *opts]) == 0  # fmt: skip
    out = tmp_path / "batch"
    assert main(["batch", str(trial), "-o", str(out), "--workers", "1", *opts,
                 "--angles", "mot", "--markers-out", "trc", "--report"]) == 0  # fmt: skip
    assert_same_bvh(out / "walk300.bvh", ran)
    a, b = (read_angles(p)[2] for p in (out / "walk300.mot", tmp_path / "ran.mot"))
    np.testing.assert_allclose(a, b, atol=1e-3)
    assert (out / "walk300.markers.trc").is_file() and (out / "walk300.html").is_file()
    assert (out / "walk300.json").is_file()
    channels = read_bvh(ran, unit="in").motion
    nominal_channels = read_bvh(nominal[1] / "walk300.bvh", unit="in").motion
    assert np.abs(channels - nominal_channels).max() > 0.1  # the options did something
    # Resuming: an extra asked for now that the folder lacks redoes the trial, once.
    again = [batch([trial], out, workers=1, extras={"angles": "csv"},
                   options=RunOptions(calibrate=False, robust="none", lowpass_hz=6, prior=0.1))
             for _ in range(2)]  # fmt: skip
    assert [rows[0].status for rows in again] == ["ok", "skipped"]
    assert (out / "walk300.csv").is_file()
    assert main(["batch", str(trial), "-o", str(out), "--static", str(tmp_path / "no.c3d")]) == 2
    with pytest.raises(IkfitError, match="angles 'xls'"):
        batch([trial], out, extras={"angles": "xls"})


def test_workers_and_the_cli_start_with_one_blas_thread_unless_told(monkeypatch):
    """OpenBLAS's spinning threads slowed two batch workers on two cores 4-20x (ikfit._blas):
    spawned workers, and a fresh `ikfit` process, get one thread; a user's setting is kept, and
    the caller's own environment is left as it was."""
    import multiprocessing
    import subprocess
    import sys
    from concurrent.futures import ProcessPoolExecutor

    from ikfit import _batch

    def in_worker():
        ctx = multiprocessing.get_context("spawn")
        with _batch._worker_environment(), ProcessPoolExecutor(1, mp_context=ctx) as pool:
            return pool.submit(os.getenv, "OPENBLAS_NUM_THREADS").result()

    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    assert in_worker() == "1"
    assert "OPENBLAS_NUM_THREADS" not in os.environ
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "3")
    assert in_worker() == "3"
    code = "import os, sys, ikfit._cli; print(os.environ['OPENBLAS_NUM_THREADS'], 'numpy' in sys.modules)"
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.stdout.split() == ["1", "False"]  # set before numpy loads: it reads it then
    out = subprocess.run([sys.executable, "-c", code], env=dict(env, OPENBLAS_NUM_THREADS="2"),
                         capture_output=True, text=True)  # fmt: skip
    assert out.stdout.split() == ["2", "False"]
