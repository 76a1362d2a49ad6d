"""Joint limits, the robust loss and subject calibration: synthetic problems with known truth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ikfit._calibrate import calibrate, scale_groups
from ikfit._config import config_from_dict, preset_config
from ikfit._demo import demo_channels
from ikfit._errors import IkfitError
from ikfit._fit.driver import fit
from ikfit._fit.options import SolverOptions
from ikfit._kinematics import MarkerModel, model_markers_batch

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


@pytest.mark.parametrize("rate", [None, 60.0])  # with a rate, each marker's scale learns its own
def test_one_wild_marker_does_not_wreck_the_pose_with_a_robust_loss(paper, rate):
    cfg, model, q = paper
    p = model_markers_batch(model, q)
    rng = np.random.default_rng(0)
    p = p + rng.normal(scale=1.0 * MM, size=p.shape)
    bad = p.copy()
    k = list(model.names).index("LKNE")
    bad[30:35, k] += np.array([0.0, 0.0, 120.0 * MM])  # 12 cm off for 5 frames
    plain = fit(model, bad, options=SolverOptions(lock=cfg.solver.lock), limits=cfg.limits)
    opts = SolverOptions(lock=cfg.solver.lock, robust="cauchy", robust_scale_mm=5.0)  # 5x noise
    robust = fit(model, bad, options=opts, limits=cfg.limits, rate=rate)
    clean = fit(model, p, options=SolverOptions(lock=cfg.solver.lock), limits=cfg.limits)
    others = [i for i in range(len(model.names)) if i != k]

    def err(res):  # worst distance of the other markers from their true spots, mm
        return (
            np.linalg.norm(res.model_markers[30:35, others] - p[30:35, others], axis=2).max() / MM
        )

    assert err(plain) > 15.0  # the wild knee drags the leg
    assert err(robust) < err(clean) + 2.0  # the others stay where they are with clean data
    thigh = cfg.skeleton.channel_index("Left Thigh", "Xrotation")
    # with its knee marker discounted the leg is seen through the ankle alone: a few degrees
    thigh_err = [np.abs(r.channels[30:35, thigh] - q[30:35, thigh]).max() for r in (plain, robust)]
    assert thigh_err[1] < 4.0 and thigh_err[1] < thigh_err[0]


@pytest.fixture(scope="module")
def subject_case():
    """A subject whose thighs and shanks are 8 % longer than the paper figure's (the OFFSETs of
    the Shin and Foot joints), and the same walk's markers with each marker 10 mm off its spot."""
    cfg = preset_config("paper")
    sk = cfg.skeleton
    groups = scale_groups(sk)
    true_off = np.array(sk.offsets, dtype=float)
    for idx in [g for g in groups if sk.names[g[0]] in ("Left Shin", "Left Foot")]:
        true_off[idx] *= 1.08
    nominal = list(cfg.markers)
    rng = np.random.default_rng(5)
    moved = [dataclasses.replace(m, offset=tuple(v * 10 * MM / np.linalg.norm(v)))
             for m, v in zip(nominal, rng.normal(size=(len(nominal), 3)), strict=True)]  # fmt: skip
    q = demo_channels(sk, n_frames=120)
    longer = model_markers_batch(MarkerModel.build(sk.with_offsets(true_off), nominal), q)
    misplaced = model_markers_batch(MarkerModel.build(sk, moved), q)
    return cfg, nominal, moved, longer, misplaced


def test_calibration_recovers_segment_scales(subject_case):
    cfg, nominal, _, p, _ = subject_case
    sk, opts = cfg.skeleton, SolverOptions(lock=cfg.solver.lock)
    before = fit(MarkerModel.build(sk, nominal), p, options=opts)
    sub = calibrate(MarkerModel.build(sk, nominal), p, options=opts, n_frames=30,
                    fit_offsets=False)  # the paper's markers sit on the joints  # fmt: skip
    assert sub.scales["Left Shin"] == pytest.approx(1.08, abs=0.01)
    assert sub.scales["Left Foot"] == pytest.approx(1.08, abs=0.01)
    assert sub.scales["Left Thigh"] == pytest.approx(1.0, abs=0.03)  # hip width: weakly seen
    after = fit(MarkerModel.build(sub.skeleton, list(sub.markers)), p, options=opts)
    assert before.rms_mm() > 10.0
    assert after.rms_mm() < 0.2 * before.rms_mm()


def test_calibrated_offsets_absorb_misplaced_markers(subject_case):
    # With one marker per segment the true offsets are not identifiable (an offset change and a
    # pose change explain the same data), but calibration must still explain the markers.
    cfg, nominal, moved, _, p = subject_case
    sk, opts = cfg.skeleton, SolverOptions(lock=cfg.solver.lock)
    before = fit(MarkerModel.build(sk, nominal), p, options=opts)
    sub = calibrate(MarkerModel.build(sk, nominal), p, options=opts, n_frames=30,
                    fit_scales=False, stiffness={m.name: 0.05 for m in nominal})  # fmt: skip
    after = fit(MarkerModel.build(sub.skeleton, list(sub.markers)), p, options=opts)
    moved_by = [np.linalg.norm(np.subtract(a.offset, b.offset)) / MM
                for a, b in zip(sub.markers, nominal, strict=True)]  # fmt: skip
    assert max(moved_by) <= 40.0 + 1e-6  # the cap
    assert after.rms_mm() < 0.5 * before.rms_mm()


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


def test_a_channel_whose_markers_are_gone_is_held_not_drifted():
    """The toe marker missing for 100 frames leaves the foot's flexion seen only by the ankle
    marker, 10 mm off the joint (a misplaced offset): without the hold the fit follows that
    lever's soft-tissue error to the limit and jumps back when the toe returns."""
    import ikfit
    from ikfit._pipeline import fit_prepared, prepare

    cfg = preset_config("paper")
    q = demo_channels(cfg.skeleton, 300, 60.0)
    t = ikfit.synth(cfg.skeleton, q, list(cfg.markers), rate=60.0, soft_tissue_mm=15,
                    noise_mm=1, gaps=0, misplace_mm=10, seed=1, config=cfg)  # fmt: skip
    pos = t.data.positions.copy()
    pos[100:200, t.data.names.index("RTOE")] = np.nan
    data = t.data.replace(positions=pos)
    ch = cfg.skeleton.channel_index("Right Foot", "Xrotation")
    out = {}
    for hold in (100.0, 0.0):
        c = t.config.replace(solver=dataclasses.replace(t.config.solver, robust="cauchy",
                                                        hold=hold))  # fmt: skip
        res, _ = fit_prepared(prepare(data, c), c)
        err = np.abs(res.channels[100:200, ch] - q[100:200, ch]).max()
        jump = np.abs(np.diff(res.channels[95:205, ch])).max()
        out[hold] = (err, jump)
    # degrees per frame: no jump when it returns (without the hold, the velocity prior alone
    # still lets it jump ~26 degrees)
    assert out[100.0][1] < 5.0 < 15.0 < out[0.0][1]
    # the worst error over the gap: 18.4 against 36.7 degrees (18.3 / 38.0 before each marker's
    # robust scale learnt its typical distance)
    assert out[100.0][0] < 0.6 * out[0.0][0]


def test_a_marker_the_model_always_misses_is_averaged_and_a_wild_one_still_discounted():
    """Each marker's robust scale learns its own typical distance (``_typical_update``): after
    300 rows at 80 mm (the others at 10 mm) that marker weighs in like the rest instead of being
    discounted in every row; a jump of that marker to 400 mm is still discounted, and so is a
    marker lying 500 mm off for as long (beyond the 100 mm cap: fallen off)."""
    import types

    import jax.numpy as jnp

    from ikfit._fit.robust import _robust_weights, _typical_update

    memory = 120
    robust = ("cauchy", 2, 20.0, 2.0, memory, 100.0)  # kind, rounds, floor, adapt, memory, cap
    present = jnp.ones(10, dtype=bool)
    # the model's markers at the origin, the measured ones d away: only the distances matter
    problem = types.SimpleNamespace(markers=lambda y, base: jnp.zeros((10, 3)), has_slack=False)

    def cauchy(d, typical):
        measured = jnp.zeros((10, 3)).at[:, 0].set(d)
        w_sqrt, dist, scale = _robust_weights(robust, problem, None, None, measured,
                                              jnp.ones(10), typical)  # fmt: skip
        assert np.allclose(dist, d, atol=1e-4)
        return w_sqrt**2, scale

    d = jnp.array([10.0] * 8 + [80.0, 500.0])
    typical, seen = jnp.zeros(10), jnp.zeros(10)
    w_first, _ = cauchy(d, typical)
    for _ in range(300):
        _, scale = cauchy(d, typical)
        typical, seen = _typical_update(typical, seen, d, scale, present, memory)
    w, _ = cauchy(d, typical)
    # 80 mm: discounted (0.06), then weighed in (its scale 2 x 80 mm, capped at 100: 0.61)
    assert float(w_first[8]) < 0.06 and float(w[8]) > 0.6
    assert float(abs(typical[8] - 80.0)) < 1.0 and int(seen[0]) == memory
    jump = d.at[8].set(400.0)
    assert float(cauchy(jump, typical)[0][8]) < 0.1
    assert float(w[9]) < 0.05  # 500 mm for 300 rows: still an outlier
    # a plain mean while fewer than `memory` rows were seen; absent markers keep theirs
    t1, n1 = _typical_update(jnp.zeros(2), jnp.zeros(2), jnp.array([6.0, 6.0]),
                             jnp.array([20.0, 20.0]), jnp.array([True, False]), memory)  # fmt: skip
    t2, n2 = _typical_update(t1, n1, jnp.array([12.0, 6.0]), jnp.array([20.0, 20.0]),
                             jnp.array([True, False]), memory)  # fmt: skip
    assert np.allclose(t2, [9.0, 0.0]) and np.allclose(n2, [2.0, 0.0])
