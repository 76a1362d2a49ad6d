"""Joint limits, the robust loss and subject calibration: synthetic problems with known truth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ikfit._calibrate import calibrate, scale_groups
from ikfit._config import config_from_dict, preset_config
from ikfit._demo import demo_channels
from ikfit._errors import IkfitError
from ikfit._kinematics import MarkerModel
from ikfit._markers import Marker
from ikfit.solvers._least_squares import SolverOptions, fit, model_markers_batch

MM = 1 / 25.4  # the paper skeleton is in inches


@pytest.fixture(scope="module")
def paper():
    cfg = preset_config("paper")
    model = MarkerModel.build(cfg.skeleton, list(cfg.markers))
    q = demo_channels(cfg.skeleton, n_frames=80)
    return cfg, model, q


def test_a_hyperextended_knee_is_held_at_its_limit_and_flagged(paper):
    cfg, model, q = paper
    sk = cfg.skeleton
    knee = sk.channel_index("Left Shin", "Xrotation")
    q = q.copy()
    q[20:40, knee] = -20.0  # 20 degrees of hyperextension: beyond the -5 degree limit
    p = model_markers_batch(model, q)
    opts = SolverOptions(lock=cfg.solver.lock)
    free_fit = fit(model, p, options=opts)
    assert free_fit.channels[20:40, knee].min() < -19.0  # without limits it follows the data
    held = fit(model, p, options=opts, limits=cfg.limits)
    lo = cfg.limits["Left Shin"]["Xrotation"][0]
    assert held.channels[:, knee].min() >= lo - 1e-6
    np.testing.assert_allclose(held.channels[20:40, knee], lo, atol=0.05)
    hits = {(j, c): set(fr.tolist()) for j, c, fr in held.limit_hits()}
    assert set(range(20, 40)) <= hits[("Left Shin", "Xrotation")]
    assert not hits[("Left Shin", "Xrotation")] & set(range(0, 15))  # only where it was needed


def test_one_wild_marker_does_not_wreck_the_pose_with_a_robust_loss(paper):
    cfg, model, q = paper
    p = model_markers_batch(model, q)
    rng = np.random.default_rng(0)
    p = p + rng.normal(scale=1.0 * MM, size=p.shape)
    bad = p.copy()
    k = list(model.names).index("LKNE")
    bad[30:35, k] += np.array([0.0, 0.0, 120.0 * MM])  # 12 cm off for 5 frames
    plain = fit(model, bad, options=SolverOptions(lock=cfg.solver.lock), limits=cfg.limits)
    robust = fit(model, bad, options=SolverOptions(lock=cfg.solver.lock, robust="cauchy",
                                                   robust_scale_mm=10.0), limits=cfg.limits)  # fmt: skip
    others = [i for i in range(len(model.names)) if i != k]
    err_plain = np.abs(plain.model_markers[30:35, others] - p[30:35, others]).max() / MM
    err_robust = np.abs(robust.model_markers[30:35, others] - p[30:35, others]).max() / MM
    assert err_plain > 15.0  # the wild knee drags the leg
    assert err_robust < 6.0  # the other markers stay where they are measured
    thigh = cfg.skeleton.channel_index("Left Thigh", "Xrotation")
    assert np.abs(robust.channels[30:35, thigh] - q[30:35, thigh]).max() < 2.0


def test_calibration_recovers_segment_scales_and_marker_offsets():
    cfg = preset_config("paper")
    sk = cfg.skeleton
    rng = np.random.default_rng(5)
    # the subject: legs 8 % longer than the figure, markers 10 mm off their nominal spots
    groups = scale_groups(sk)
    true_off = np.array(sk.offsets, dtype=float)
    truth = {}
    for idx in groups:
        s = 1.08 if any("Thigh" in sk.names[i] or "Shin" in sk.names[i] for i in idx) else 1.0
        true_off[idx] *= s
        truth[sk.names[idx[0]]] = s
    subject_sk = sk.with_offsets(true_off)
    nominal = list(cfg.markers)
    moved = [dataclasses.replace(m, offset=tuple(rng.normal(size=3) * 10 * MM / np.sqrt(3)))
             for m in nominal]  # fmt: skip
    q = demo_channels(sk, n_frames=120)
    p = model_markers_batch(MarkerModel.build(subject_sk, moved), q)
    before = fit(MarkerModel.build(sk, nominal), p, options=SolverOptions(lock=cfg.solver.lock))
    sub = calibrate(MarkerModel.build(sk, nominal), p, options=SolverOptions(lock=cfg.solver.lock),
                    stiffness={m.name: 0.01 for m in nominal}, n_frames=30)  # fmt: skip
    for name, s in truth.items():
        if "Thigh" in name or "Shin" in name:
            assert sub.scales[name] == pytest.approx(s, abs=0.01), name
    after = fit(MarkerModel.build(sub.skeleton, list(sub.markers)), p,
                options=SolverOptions(lock=cfg.solver.lock))  # fmt: skip
    assert before.rms_mm() > 10.0
    assert after.rms_mm() < 0.2 * before.rms_mm()


def test_symmetric_scale_groups_pair_left_and_right():
    sk = preset_config("paper").skeleton
    names = [[sk.names[i] for i in g] for g in scale_groups(sk)]
    assert ["Left Shin", "Right Shin"] in names
    assert all(len(g) == 1 for g in scale_groups(sk, symmetric=False))


@pytest.mark.parametrize(
    ("limits", "expect"),
    [
        ({"Left Knee": {"Xrotation": [0, 150]}}, "no joint 'Left Knee'"),
        ({"Left Shin": {"Xposition": [0, 1]}}, "no rotation channel 'Xposition'"),
        ({"Left Shin": {"Xrotation": [10, 0]}}, "lo <= hi"),
        ({"Left Shin": {"Xrotation": [0]}}, "expected [lo, hi]"),
    ],
)
def test_limit_mistakes_are_named(limits, expect):
    doc = {"skeleton": {"preset": "paper"}, "markers": {"LKNE": {"joint": "Left Shin"}},
           "limits": limits}  # fmt: skip
    with pytest.raises(IkfitError, match=expect.replace("[", r"\[")):
        config_from_dict(doc)


def test_every_preset_has_anatomical_limits():
    from ikfit._config import preset_names

    for name in preset_names():
        cfg = preset_config(name)
        assert cfg.limits, f"preset {name} has no [limits]"
        knees = [
            j for j in cfg.limits if any(k in j.lower() for k in ("shin", "knee", "tibia", "leg"))
        ]
        assert knees, f"preset {name}: no knee limit"
