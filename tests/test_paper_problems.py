"""The seed paper's two problems, measured on noisy synthetic treadmill walks: legs that intersect
and abnormal rotations. The analytic solver (as published), plain least squares and the robust
fitter side by side; the robust fitter (limits, robust loss, jump/swap cleaning) reaches zero on
both."""

from __future__ import annotations

import dataclasses

import pytest

from ikfit._config import preset_config
from ikfit._demo import demo_channels
from ikfit._kinematics import MarkerModel, model_markers_batch
from ikfit._markers import MarkerData
from ikfit._metrics import abnormal_rotations, leg_intersections
from ikfit._pipeline import fit_prepared, prepare
from ikfit._synth_artifacts import drop_gaps, soft_tissue_artifact, swap_markers, white_noise

MM_PER_IN = 25.4


def noisy_walk(seed: int, soft_mm: float, noise_mm: float):
    cfg = preset_config("paper")
    sk = cfg.skeleton
    q = demo_channels(sk, n_frames=300)
    markers = list(cfg.markers)
    p = model_markers_batch(MarkerModel.build(sk, markers), q)
    p = p + soft_tissue_artifact(sk, q, markers, amplitude_mm=soft_mm, mm_per_unit=MM_PER_IN,
                                 seed=seed)  # fmt: skip
    p = white_noise(p, noise_mm, mm_per_unit=MM_PER_IN, seed=seed)
    p = drop_gaps(p, 0.03, seed=seed)
    names = [m.name for m in markers]
    p = swap_markers(p, names.index("LKNE"), names.index("RKNE"), 150, 180)
    # as a lab would record it: mm, Y up already (the BVH's axes)
    data = MarkerData(tuple(names), p * MM_PER_IN, 60.0, unit="mm", up="y", source="synthetic")
    return cfg, data


def problems(cfg, prepared, result, skeleton):
    legs = leg_intersections(skeleton, result.channels)
    rot = abnormal_rotations(skeleton, result.channels, limits=cfg.limits)
    return legs.n_frames_flagged, rot.n_frames_flagged


@pytest.mark.parametrize(("seed", "soft_mm", "noise_mm"), [(1, 10.0, 1.0), (2, 20.0, 2.0)])
def test_robust_fitter_has_neither_problem_where_the_others_do(seed, soft_mm, noise_mm):
    cfg, data = noisy_walk(seed, soft_mm, noise_mm)
    rows = {}
    plain_cfg = cfg.replace(limits={})
    prep_raw = prepare(data, plain_cfg, clean=False)
    res, sk = fit_prepared(prep_raw, plain_cfg, method="analytic")
    rows["analytic"] = problems(plain_cfg, prep_raw, res, sk) + (res.rms_mm(),)
    res, sk = fit_prepared(prep_raw, plain_cfg, method="lsq")
    rows["lsq"] = problems(cfg, prep_raw, res, sk) + (res.rms_mm(),)
    robust_cfg = cfg.replace(solver=dataclasses.replace(cfg.solver, robust="cauchy"))
    prep = prepare(data, robust_cfg)
    assert prep.swaps and {prep.swaps[0].a, prep.swaps[0].b} == {"LKNE", "RKNE"}
    res, sk = fit_prepared(prep, robust_cfg, method="lsq")
    rows["robust"] = problems(robust_cfg, prep, res, sk) + (res.rms_mm(),)
    print({k: f"legs {v[0]}, rotations {v[1]}, RMS {v[2]:.1f} mm" for k, v in rows.items()})
    assert rows["robust"][:2] == (0, 0)
    assert rows["analytic"][1] > 0 or rows["lsq"][1] > 0 or rows["analytic"][0] + rows["lsq"][0] > 0
    assert res.converged.all()
