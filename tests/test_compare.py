"""The research API: synthetic trials with known truth, and methods compared side by side."""

from __future__ import annotations

import numpy as np
import pytest

import ikfit
from ikfit._cli import main
from ikfit._compare import METHODS, Method, compare, rows_to_csv, rows_to_markdown, synth
from ikfit._demo import demo_channels
from ikfit._kinematics import MarkerModel, model_markers_batch
from ikfit._units import unit_scale


@pytest.fixture(scope="module")
def trials():
    cfg = ikfit.preset_config("paper")
    q = demo_channels(cfg.skeleton, n_frames=240)
    out = []
    for seed in (0, 1):
        t = synth(cfg.skeleton, q, list(cfg.markers), rate=60.0, soft_tissue_mm=12.0, noise_mm=1.0,
                  gaps=0.03, swap=("LKNE", "RKNE", 100, 130), misplace_mm=0.0, seed=seed,
                  name=f"walk{seed}", config=cfg)  # fmt: skip
        assert t.config.limits == cfg.limits and t.config.solver.lock == cfg.solver.lock
        out.append(t)
    return out


def knee_error_bound_deg(trial, swapped=range(100, 130)) -> tuple[np.ndarray, float]:
    """(frames, bound): the frames where LTHI, LKNE and LANK, the markers on the left hip, knee
    and ankle, are all seen and not swapped, and a bound on the knee-angle error over them.

    Three points off by e_h, e_k, e_a turn the thigh (hip to knee, length L_t) by at most
    (|e_h| + |e_k|) / L_t and the shank by (|e_k| + |e_a|) / L_s radians (small angles), so the
    angle between them is off by at most the sum; over the frames its RMS is at most the same sum
    of the displacements' RMS (Minkowski). The displacements are measured minus true markers:
    the trial's offsets are the true ones (misplace_mm=0)."""
    sk = trial.config.skeleton
    mm = 25.4  # the paper skeleton is in inches; the trial's markers are in mm
    true = model_markers_batch(MarkerModel.build(sk, list(trial.config.markers)), trial.truth)
    legs = [trial.data.names.index(n) for n in ("LTHI", "LKNE", "LANK")]
    e = trial.data.positions[:, legs] - true[:, legs] * mm  # (frames, 3 markers, 3) mm
    ok = np.isfinite(e).all(axis=(1, 2))
    ok[list(swapped)] = False
    frames = np.flatnonzero(ok)
    d_hip, d_knee, d_ankle = np.sqrt(np.mean(np.sum(e[frames] ** 2, axis=2), axis=0))
    rest = sk.rest_positions() * mm
    hip, knee, ankle = (rest[sk.index(j)] for j in ("Left Thigh", "Left Shin", "Left Foot"))
    thigh, shank = np.linalg.norm(knee - hip), np.linalg.norm(ankle - knee)
    return frames, float(np.degrees((d_hip + d_knee) / thigh + (d_knee + d_ankle) / shank))


def test_synth_is_reproducible_by_seed_and_has_what_was_asked(trials):
    cfg = ikfit.preset_config("paper")
    q = demo_channels(cfg.skeleton, n_frames=240)
    again = synth(cfg.skeleton, q, list(cfg.markers), rate=60.0, soft_tissue_mm=12.0, noise_mm=1.0,
                  gaps=0.03, swap=("LKNE", "RKNE", 100, 130), misplace_mm=0.0, seed=0)  # fmt: skip
    np.testing.assert_array_equal(
        np.isnan(again.data.positions), np.isnan(trials[0].data.positions)
    )
    np.testing.assert_allclose(again.data.positions, trials[0].data.positions, equal_nan=True)
    assert not np.allclose(trials[0].data.positions, trials[1].data.positions, equal_nan=True)
    missing = np.isnan(trials[0].data.positions).any(axis=2).mean()
    assert missing == pytest.approx(0.03, abs=0.005)


def test_compare_rows_rank_the_methods(trials, tmp_path):
    methods = {**METHODS, "robust+limits+lowpass": Method("lsq", solver={"robust": "cauchy"},
                                                          lowpass_hz=8.0)}  # fmt: skip
    rows = compare(trials, methods)
    assert len(rows) == len(trials) * len(methods)
    by = {(r["trial"], r["method"]): r for r in rows}
    knee = "rmse_deg:Left Shin:Xrotation"
    for trial in trials:
        t = trial.name
        assert by[(t, "robust")]["leg_intersection_frames"] == 0
        assert by[(t, "robust")]["abnormal_rotation_frames"] == 0
        assert by[(t, "robust")]["joint_centre_error_mm"] < by[(t, "lsq")]["joint_centre_error_mm"]
        assert by[(t, "lsq")]["marker_rms_mm"] <= by[(t, "analytic")]["marker_rms_mm"]
        assert by[(t, "robust")][knee] < by[(t, "lsq")][knee]
        # Where the knee's markers are seen, the robust fit's knee is no further off than what
        # the markers' own displacement (soft tissue, noise) can explain.
        frames, bound = knee_error_bound_deg(trial)
        q = rows.curves[(t, "robust")][frames]
        kx = trial.config.skeleton.channel_index("Left Shin", "Xrotation")
        assert np.sqrt(np.mean((q[:, kx] - trial.truth[frames, kx]) ** 2)) < bound
    md = rows_to_markdown(rows)
    assert md.count("\n") == len(rows) + 1 and "joint_centre_error_mm" in md
    rows_to_csv(rows, tmp_path / "rows.csv")
    assert (tmp_path / "rows.csv").read_text().count("\n") == len(rows) + 1


def test_compare_keeps_each_fits_curves_and_plots_them_per_method(trials, tmp_path):
    from PIL import Image

    rows = compare(trials[:1], {"lsq": METHODS["lsq"], "robust": METHODS["robust"]})
    assert set(rows.curves) == {("walk0", "lsq"), ("walk0", "robust")}
    truth = trials[0].truth
    sk = trials[0].config.skeleton
    knee = sk.channel_index("Left Shin", "Xrotation")
    for r in rows:
        q = rows.curves[("walk0", r["method"])]
        assert q.shape == truth.shape
        rmse = np.sqrt(np.mean((q[:, knee] - truth[:, knee]) ** 2))
        assert rmse == pytest.approx(r["rmse_deg:Left Shin:Xrotation"])
    six = Image.open(rows.plot(tmp_path / "six.png"))  # 6 most moving channels, 3 x 2 panels
    one = Image.open(rows.plot(tmp_path / "one.png", channels=[("Left Shin", "Xrotation")]))
    assert six.width > 2 * one.width and six.height > 1.5 * one.height
    with pytest.raises(ikfit.IkfitError, match="no trial named 'nope'"):
        rows.plot(tmp_path / "x.png", trial="nope")
    assert not (tmp_path / "x.png").exists()


def test_synth_cli_writes_a_trial_that_runs(tmp_path, data_dir, capsys):
    trc = tmp_path / "cmu.trc"
    assert (
        main(["synth", str(data_dir / "bvh" / "cmu_131_01.bvh"), "-o", str(trc), "--seed", "4"])
        == 0
    )
    assert trc.exists() and trc.with_suffix(".toml").exists()
    data = ikfit.read_markers(trc)
    assert (
        data.n_markers == 62
        and data.rate == pytest.approx(120.0, abs=0.01)
        and data.n_frames == 994
    )
    toml = trc.with_suffix(".toml")
    out = tmp_path / "o.bvh"
    # the default fit on the config's nominal model (the written skeleton is then the config's)
    args = ["run", str(trc), "-c", str(toml), "-o", str(out), "--no-calibrate"]
    assert main(args) == 0
    rms = float(capsys.readouterr().out.split("\nmarker RMS")[1].split("mm")[0])
    # The truth's own pose leaves the soft tissue (10 mm), the noise (1 mm) and the misplaced
    # offsets (10 mm) in the residuals; the fit, free to absorb part of them, leaves less.
    cfg = ikfit.load_config(toml)
    prep = ikfit.prepare(data, cfg)
    mm = unit_scale(cfg.skeleton.unit, "mm")

    def marker_rms_mm(q):
        d = model_markers_batch(prep.model, q) - prep.positions
        return float(np.sqrt(np.nanmean(np.sum(d**2, axis=2)))) * mm

    fitted = marker_rms_mm(ikfit.read_bvh(out, unit=cfg.skeleton.unit).motion)
    truth = marker_rms_mm(ikfit.read_bvh(data_dir / "bvh" / "cmu_131_01.bvh", unit="cm").motion)
    assert rms == pytest.approx(fitted, abs=0.01)  # the summary's RMS is the written motion's
    assert fitted < truth, (fitted, truth)
