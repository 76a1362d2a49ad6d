"""The same motion in the skeleton layouts real BVH files have fits as well in every one of them:
a static dummy root at the origin with the pelvis metres away (vendor exports), six channels on
every joint, other length units and frame rates. Truth: synthetic markers from the motion."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import pytest

import ikfit
from ikfit._compare import observed_joints
from ikfit._config import preset_config
from ikfit._demo import demo_channels
from ikfit._filter import lowpass
from ikfit._fit.channels import body_root, free_channels
from ikfit._kinematics import MarkerModel
from ikfit._metrics import joint_positions
from ikfit._rotations import unwrap_degrees
from ikfit._synth_layouts import in_unit, resample, with_dummy_root, with_position_channels
from ikfit._units import unit_scale

DATA = Path(os.environ.get("IKFIT_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
CMU = DATA / "bvh" / "cmu_131_01.bvh"


def _joint_error_mm(trial, r, skip: int) -> float:
    """Mean distance of the joints the markers observe (the dummy root, node 0 where ``skip``
    is 1, left out: it is no joint of the body) to the truth's, mm."""
    sk = trial.config.skeleton
    seen = observed_joints(sk, trial.config.markers)
    seen = seen[seen >= skip]
    est = joint_positions(r.skeleton, r.fit.channels)[:, seen]
    ref = joint_positions(sk, trial.truth)[:, seen]
    return float(np.linalg.norm(est - ref, axis=2).mean() * unit_scale(sk.unit, "mm"))


def _fit(trial):
    r = ikfit.run(data=trial.data, config=trial.config)  # the default: what a user types
    return r


def test_layouts_describe_the_same_poses():
    cfg = preset_config("paper")
    q = demo_channels(cfg.skeleton, n_frames=20)
    ref = joint_positions(cfg.skeleton, q)
    sk, q2 = with_dummy_root(cfg.skeleton, q, (0.0, 0.0, 177.0))  # 4.5 m, inches
    np.testing.assert_allclose(joint_positions(sk, q2)[:, 1:], ref, atol=1e-9)
    sk, q3 = with_position_channels(sk, q2)
    assert all(len(c) == 6 for c, e in zip(sk.channels, sk.end_site, strict=True) if not e)
    np.testing.assert_allclose(joint_positions(sk, q3)[:, 1:], ref, atol=1e-9)
    sk_m, q4 = in_unit(sk, q3, "m")
    np.testing.assert_allclose(joint_positions(sk_m, q4)[:, 1:], ref * 0.0254, atol=1e-9)
    assert resample(q, 60.0, 30.0).shape == (10, q.shape[1])


def test_a_dummy_root_hands_the_rigid_motion_to_the_pelvis():
    """Below a static root the pelvis (its position channels) carries the translation and its
    rotation the turn; the dummy's own channels are held at rest (fitting both is redundant: a
    turn about a pivot 4.5 m away is a turn of the pelvis plus a translation)."""
    cfg = preset_config("paper")
    sk, _ = with_dummy_root(cfg.skeleton, np.zeros((1, cfg.skeleton.n_channels)), (0, 0, 177.0))
    model = MarkerModel.build(sk, list(cfg.markers))
    assert sk.names[body_root(model)] == "Hip"
    free = {sk.channel_labels()[c] for c in free_channels(model, cfg.solver)}
    assert not any(j == "joint_Root" for j, _ in free)
    assert {("Hip", c) for c in ("Xposition", "Yposition", "Zposition", "Yrotation")} <= free


@pytest.mark.parametrize("unit", ["in", "mm"])
def test_paper_walk_fits_as_well_under_a_far_dummy_root(unit):
    cfg = preset_config("paper")
    q = demo_channels(cfg.skeleton, n_frames=120)
    trials = {}
    for layout in ("plain", "far"):
        sk, qq = in_unit(cfg.skeleton, q, unit)
        if layout == "far":
            sk, qq = with_dummy_root(sk, qq, (0.0, 0.0, 4500.0 * unit_scale("mm", unit)))
        base = cfg.replace(skeleton=sk, markers=tuple(
            dataclasses.replace(m, offset=tuple(np.multiply(m.offset, unit_scale("in", unit))))
            for m in cfg.markers))  # fmt: skip
        trials[layout] = ikfit.synth(sk, qq, list(base.markers), rate=60.0, soft_tissue_mm=10,
                                     noise_mm=1, gaps=0.02, misplace_mm=5, seed=2, config=base)  # fmt: skip
    plain, far = (_fit(trials[k]) for k in ("plain", "far"))
    e_plain, e_far = _joint_error_mm(trials["plain"], plain, 0), _joint_error_mm(trials["far"], far, 1)
    assert far.ok and far.fit.converged.all()
    assert e_far <= 1.1 * e_plain + 0.5, (e_far, e_plain)
    assert abs(far.fit.rms_mm() - plain.fit.rms_mm()) < 0.1 * plain.fit.rms_mm()
    root = far.skeleton.channel_start[0]
    assert np.all(far.fit.channels[:, root : root + 6] == 0.0)  # the dummy stays at the origin


@pytest.fixture(scope="module")
def cmu():
    return _cmu_motion(360)


def _cmu_motion(frames: int):
    if not CMU.is_file():
        pytest.skip(f"shared CMU motion not found at {CMU}")
    bvh = ikfit.read_bvh(CMU, unit="cm")
    # CMU's length unit is about 5.64 cm: offsets and root positions into real centimetres
    sk = bvh.skeleton.with_offsets(bvh.skeleton.offsets * 5.64)
    q = bvh.motion[:frames].copy()
    pos = [k for k, (_, c) in enumerate(sk.channel_labels()) if c.endswith("position")]
    q[:, pos] *= 5.64
    return sk, q


JOINTS = ["Hips", "LeftHip", "LeftKnee", "LeftAnkle", "LeftToe", "RightHip", "RightKnee",
          "RightAnkle", "RightToe", "lowerback", "Chest", "Chest2", "Neck", "Head",
          "LeftCollar", "LeftShoulder", "LeftElbow", "LeftWrist", "RightCollar",
          "RightShoulder", "RightElbow", "RightWrist"]  # fmt: skip


def _cmu_trial(sk, q, rate, seed=0):
    rng = np.random.default_rng(3)
    h = 5.0 * unit_scale("cm", sk.unit)
    markers = [ikfit.Marker(f"{j}_{k}", j, tuple(rng.normal(scale=h, size=3)))
               for j in JOINTS for k in range(2)]  # 44 markers, ~5 cm off their joints
    return ikfit.synth(sk, q, markers, rate=rate, soft_tissue_mm=15, noise_mm=1, gaps=0.03,
                       misplace_mm=10, seed=seed)  # fmt: skip


def test_full_body_fits_alike_in_the_layouts_vendors_export(cmu):
    """The CMU walk (44 markers, 15 mm soft tissue, 1 mm noise, 3 % gaps, offsets 10 mm wrong):
    under a static dummy root with the pelvis 4.5 m away (the layout that froze the fit: 161 mm
    RMS before), with six channels on every joint in metres, and at 30 Hz."""
    sk, q = cmu
    plain_trial = _cmu_trial(sk, q, 120.0)
    plain = _fit(plain_trial)
    e_plain = _joint_error_mm(plain_trial, plain, 0)
    assert plain.ok and e_plain < 12.0
    far_sk, far_q = with_dummy_root(sk, q, (0.0, 0.0, 450.0))
    six_sk, six_q = in_unit(*with_position_channels(far_sk, far_q), "m")
    slow = resample(six_q, 120.0, 30.0)
    for name, trial, rate_err in [("far pivot", _cmu_trial(far_sk, far_q, 120.0), e_plain),
                                  ("six channels, m, 30 Hz", _cmu_trial(six_sk, slow, 30.0), None)]:  # fmt: skip
        r = _fit(trial)
        err = _joint_error_mm(trial, r, 1)
        assert r.ok, (name, r.problems)
        assert (~r.fit.converged).sum() <= 2, name
        # the same motion, markers and artefacts: within 10 % of the plain layout's error (the
        # 30 Hz trial has other samples of the artefacts: the plain layout's bound, loosely)
        bound = 1.1 * rate_err if rate_err is not None else 12.0
        assert err <= bound, (name, err, e_plain)
        rot = r.rotations
        truth_jumps = ikfit._metrics.abnormal_rotations(trial.config.skeleton, trial.truth)
        assert rot.n_real_jumps <= truth_jumps.n_real_jumps, name
        assert r.legs is None or r.legs.n_frames_flagged == 0


def test_a_fast_motion_keeps_its_samples_and_its_accuracy():
    """A fast real motion is not a jump: the CMU walk low-passed at 6 Hz (no glitch of its own
    left) and played twice as fast at 60 frames/s, foot accelerations to ~600 m/s^2 (249 frames,
    44 markers, the artefacts of the test above). Judged on its own track alone, the 100 m/s^2
    jump gate took 237 of its 10,627 samples (2.2 %) for jumps, and the default's joint centres
    were 10.9 mm off the truth against 7.9 with cleaning off. Judged against its partner too
    (``rigid_partners``), a marker keeps them: 80 samples (0.8 %), 8.1 mm."""
    sk, q = _cmu_motion(994)
    fast = resample(lowpass(unwrap_degrees(q), 120.0, 6.0), 120.0, 60.0)[::2]  # 249 frames
    trial = _cmu_trial(sk, fast, 60.0)
    r = _fit(trial)
    off = ikfit.run(data=trial.data, config=trial.config.replace(input_clean=False))
    n_samples = np.isfinite(trial.data.positions).all(axis=2).sum()
    assert r.prepared.jumps.sum() <= 0.01 * n_samples
    e, e_off = _joint_error_mm(trial, r, 0), _joint_error_mm(trial, off, 0)
    assert r.ok and e <= 1.1 * e_off, (e, e_off)
