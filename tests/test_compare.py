"""The research API: synthetic trials with known truth, and methods compared side by side."""

from __future__ import annotations

import numpy as np
import pytest

import ikfit
from ikfit._cli import main
from ikfit._compare import METHODS, Method, compare, rows_to_csv, rows_to_markdown, synth
from ikfit._demo import demo_channels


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
    for t in ("walk0", "walk1"):
        assert by[(t, "robust")]["leg_intersection_frames"] == 0
        assert by[(t, "robust")]["abnormal_rotation_frames"] == 0
        assert by[(t, "robust")]["joint_centre_error_mm"] < by[(t, "lsq")]["joint_centre_error_mm"]
        assert by[(t, "lsq")]["marker_rms_mm"] <= by[(t, "analytic")]["marker_rms_mm"]
        knee = by[(t, "robust")]["rmse_deg:Left Shin:Xrotation"]
        assert 0 < knee < 10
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
    assert (
        main(["run", str(trc), "-c", str(trc.with_suffix(".toml")), "-o", str(tmp_path / "o.bvh")])
        == 0
    )
    rms = float(capsys.readouterr().out.split("marker RMS")[1].split("mm")[0])
    assert rms < 15.0  # 10 mm soft tissue, 1 mm noise, 10 mm misplaced offsets
