"""The paper's two failures as numbers: leg intersections and abnormal rotations."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ikfit._demo import demo_channels
from ikfit._errors import IkfitError
from ikfit._metrics import (
    LEG_THRESHOLD_FRACTION,
    abnormal_rotations,
    find_legs,
    joint_positions,
    leg_intersections,
    segment_distance,
)
from ikfit._presets import paper_skeleton
from ikfit._rotations import euler_to_matrix_np, matrix_to_euler_np, nearest_form, unwrap_degrees
from ikfit._skeleton import make_skeleton


@pytest.fixture(scope="module")
def paper():
    sk = paper_skeleton()
    return sk, demo_channels(sk)


# -- segment distance -------------------------------------------------------------------------


def _point_segment(p, a, b):
    d = b - a
    dd = float(d @ d)
    t = 0.0 if dd == 0 else np.clip(((p - a) @ d) / dd, 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * d if np.ndim(t) else a + t * d), axis=-1)


def _brute(p0, p1, q0, q1, n=4001):
    s = np.linspace(0.0, 1.0, n)[:, None]
    pts_p = p0 + s * (p1 - p0)
    pts_q = q0 + s * (q1 - q0)
    return min(_point_segment(pts_p, q0, q1).min(), _point_segment(pts_q, p0, p1).min())


coord = st.floats(-10, 10, allow_nan=False, width=32)
vec = st.tuples(coord, coord, coord).map(np.array)


@settings(max_examples=200, deadline=None)
@given(vec, vec, vec, vec)
def test_segment_distance_matches_brute_force(p0, p1, q0, q1):
    exact = float(segment_distance(p0, p1, q0, q1))
    brute = _brute(p0, p1, q0, q1)
    # Sampling only overestimates; a sample spacing h misses the minimum by at most h/2.
    h = max(np.linalg.norm(p1 - p0), np.linalg.norm(q1 - q0)) / 4000
    assert exact <= brute + 1e-9
    assert brute - exact <= h / 2 + 1e-9


@settings(max_examples=100, deadline=None)
@given(vec, vec, vec, st.floats(-3, 3, width=32), st.floats(-3, 3, width=32))
def test_segment_distance_parallel_and_degenerate(p0, p1, offset, a, b):
    d = p1 - p0
    q0, q1 = p0 + offset + a * d, p0 + offset + b * d  # parallel (or a point when a == b)
    assert abs(float(segment_distance(p0, p1, q0, q1)) - _brute(p0, p1, q0, q1)) <= (
        np.linalg.norm(d) * 3 / 4000 + 1e-9
    )
    # A point against a segment, and two points.
    assert np.isclose(segment_distance(q0, q0, p0, p1), _point_segment(q0, p0, p1))
    assert np.isclose(segment_distance(p0, p0, q0, q0), np.linalg.norm(p0 - q0))


def test_segment_distance_known_cases():
    o = np.zeros(3)
    x, y, z = np.eye(3)
    assert segment_distance(-x, x, -y, y) == 0.0  # crossing at the origin
    assert np.isclose(segment_distance(-x, x, z - y, z + y), 1.0)  # skew, one apart
    assert np.isclose(segment_distance(o, x, 3 * x, 4 * x), 2.0)  # collinear, a gap of 2
    assert np.isclose(segment_distance(o, x, 2 * x + y, 2 * x - y), 1.0)  # end to the side
    # Batched over leading axes.
    batch = segment_distance(np.stack([o, o]), np.stack([x, x]), np.stack([y, 2 * y]),
                             np.stack([x + y, x + 2 * y]))  # fmt: skip
    assert np.allclose(batch, [1.0, 2.0])


# -- legs ----------------------------------------------------------------------------------------


def test_find_legs_by_name():
    legs = find_legs(paper_skeleton())
    assert legs == {
        "left": [("Left Thigh", "Left Shin"), ("Left Shin", "Left Foot")],
        "right": [("Right Thigh", "Right Shin"), ("Right Shin", "Right Foot")],
    }
    # CMU's naming: LHipJoint (pelvis to hip) -> LeftHip -> LeftKnee -> LeftAnkle.
    rows = [("Hips", None, (0, 0, 0), ("Xposition", "Yposition", "Zposition"))]
    for s, x in (("L", 1), ("R", -1)):
        side = {"L": "Left", "R": "Right"}[s]
        rows += [
            (f"{s}HipJoint", "Hips", (x, 0, 0), ("Zrotation",)),
            (f"{side}Hip", f"{s}HipJoint", (x, -1, 0), ("Zrotation",)),
            (f"{side}Knee", f"{side}Hip", (0, -4, 0), ("Zrotation",)),
            (f"{side}Ankle", f"{side}Knee", (0, -4, 0), ("Zrotation",)),
        ]
    cmu = make_skeleton(rows, end_sites={"LeftAnkle": (0, 0, 1), "RightAnkle": (0, 0, 1)})
    assert find_legs(cmu)["left"] == [("LeftHip", "LeftKnee"), ("LeftKnee", "LeftAnkle")]
    assert find_legs(cmu)["right"] == [("RightHip", "RightKnee"), ("RightKnee", "RightAnkle")]
    # Blender/Mixamo-style suffixes and a bare shank ending in an End Site.
    rows = [("pelvis", None, (0, 0, 0), ("Xposition", "Yposition", "Zposition"))]
    for s, x in (("L", 1), ("R", -1)):
        rows += [
            (f"thigh.{s}", "pelvis", (x, 0, 0), ("Xrotation",)),
            (f"shin.{s}", f"thigh.{s}", (0, -4, 0), ("Xrotation",)),
        ]
    rig = make_skeleton(rows, end_sites={"shin.L": (0, -4, 0), "shin.R": (0, -4, 0)})
    assert find_legs(rig)["left"] == [("thigh.L", "shin.L"), ("shin.L", "shin.L End")]


def test_find_legs_without_legs_names_the_fix():
    arm = make_skeleton([("Root", None, (0, 0, 0), ()), ("Arm", "Root", (1, 0, 0), ())])
    with pytest.raises(IkfitError, match="legs="):
        find_legs(arm)


def test_rest_pose_legs_are_a_hip_width_apart(paper):
    sk, _ = paper
    rep = leg_intersections(sk, sk.zero_frame()[None])
    # Straight legs hanging from hip joints 2 x 4.500466 in apart, parallel: exactly that far.
    assert np.isclose(rep.min_distance[0], 2 * 4.500466)
    assert rep.n_frames_flagged == 0
    assert np.isclose(rep.threshold, LEG_THRESHOLD_FRACTION * sk.height())
    assert 50 < rep.threshold * 25.4 < 56  # ~5 cm for this 1.75 m figure


def _crossed(sk, q, frames, angle_deg):
    """Adduct both thighs by ``angle_deg`` (left towards -X, right towards +X) in ``frames``,
    legs straight and side by side (no hip or knee flexion), so they cross like scissors."""
    q = q.copy()
    for side in ("Left", "Right"):
        for joint in ("Thigh", "Shin"):
            q[frames, sk.channel_index(f"{side} {joint}", "Xrotation")] = 0.0
    q[frames, sk.channel_index("Left Thigh", "Zrotation")] = -angle_deg
    q[frames, sk.channel_index("Right Thigh", "Zrotation")] = angle_deg
    return q


def test_knees_meeting_is_distance_zero(paper):
    sk, _ = paper
    theta = np.degrees(np.arcsin(4.500466 / 16.6))  # each knee swung onto the midline
    q = _crossed(sk, np.repeat(sk.zero_frame()[None], 1, 0), [0], theta)
    pos = joint_positions(sk, q)
    assert np.allclose(pos[0, sk.index("Left Shin")], pos[0, sk.index("Right Shin")], atol=1e-9)
    rep = leg_intersections(sk, q)
    assert rep.min_distance[0] < 1e-9
    assert rep.flagged[0]


def test_crossing_in_a_walk_is_flagged_exactly_there(paper):
    sk, q = paper
    clean = leg_intersections(sk, q)
    assert clean.n_frames_flagged == 0
    assert clean.min_distance.min() > 3 * clean.threshold  # the demo walk keeps its legs apart
    bad = _crossed(sk, q, np.arange(100, 110), 25.0)
    rep = leg_intersections(sk, bad)
    assert rep.frames.tolist() == list(range(100, 110))
    assert np.array_equal(rep.min_distance[:100], clean.min_distance[:100])
    # Brute force over the four left/right segment pairs agrees with the report.
    pos = joint_positions(sk, bad)
    legs = find_legs(sk)
    for f in (0, 105, 200):
        d = min(
            _brute(*(pos[f, sk.index(n)] for n in (*la, *ra)))
            for la in legs["left"]
            for ra in legs["right"]
        )
        assert abs(d - rep.min_distance[f]) < 1e-3
    assert "10/300 frames" in rep.describe()


def test_leg_override_and_threshold(paper):
    sk, q = paper
    shins = {"left": [("Left Shin", "Left Foot")], "right": [("Right Shin", "Right Foot")]}
    rep = leg_intersections(sk, q, legs=shins, threshold=1000.0)
    assert rep.n_frames_flagged == 300
    assert len(rep.pairs) == 1
    pos = joint_positions(sk, q)
    a, b, c, d = (
        pos[:, sk.index(n)] for n in ("Left Shin", "Left Foot", "Right Shin", "Right Foot")
    )
    assert np.allclose(rep.min_distance, segment_distance(a, b, c, d))
    with pytest.raises(IkfitError, match="no joint"):
        leg_intersections(
            sk, q, legs={"left": [("Left Knee", "Left Foot")], "right": shins["right"]}
        )
    with pytest.raises(IkfitError, match="positive"):
        leg_intersections(sk, q, threshold=0.0)


def test_leg_distances_in_blocks_are_those_of_the_whole_motion(paper, monkeypatch):
    # the legs' forward kinematics runs a block of frames at a time (and a float32 motion in
    # float64 block by block): the same distances as one pass over the float64 motion
    import ikfit._metrics as metrics

    sk, q = paper
    whole = leg_intersections(sk, q)
    monkeypatch.setattr(metrics, "LEG_BLOCK", 7)
    rep = leg_intersections(sk, q.astype(np.float32))
    np.testing.assert_allclose(rep.min_distance, whole.min_distance, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(rep.flagged, whole.flagged)
    assert rep.n_frames == len(q)


# -- rotations ---------------------------------------------------------------------------------


def test_clean_demo_has_no_abnormal_rotation(paper):
    sk, q = paper
    rep = abnormal_rotations(sk, q)
    assert rep.n_frames_flagged == 0 and rep.n_jumps == 0
    assert rep.orientation_step_deg.max() < 10.0
    assert "0/300 frames with a jump" in rep.describe()


def test_orientation_steps_in_blocks_match_scipy(paper, monkeypatch):
    """The frame-to-frame orientation step is computed in blocks of frames on long trials: every
    step, across block edges too, is the angle scipy gives between the two frames' rotations."""
    from scipy.spatial.transform import Rotation

    import ikfit._metrics as metrics

    sk, q = paper
    q = q + np.random.default_rng(5).normal(scale=4.0, size=q.shape)  # steps of a few degrees
    whole = abnormal_rotations(sk, q).orientation_step_deg
    monkeypatch.setattr(metrics, "FRAME_BLOCK", 7)
    rep = abnormal_rotations(sk, q)
    np.testing.assert_array_equal(rep.orientation_step_deg, whole)
    j = rep.joints.index(sk.names[1])
    chans = [c for c in sk.channels[1] if c.endswith("rotation")]
    cols = [sk.channel_index(sk.names[1], c) for c in chans]
    r = Rotation.from_euler("".join(c[0] for c in chans), q[:, cols], degrees=True)  # intrinsic
    expected = np.degrees((r[:-1].inv() * r[1:]).magnitude())
    np.testing.assert_allclose(rep.orientation_step_deg[1:, j], expected, atol=1e-6)


def test_the_counts_taken_in_blocks_are_those_of_the_whole_motion(paper, monkeypatch):
    """The report holds counts taken a block of frames at a time (its per-frame arrays only
    when asked): on a float32 motion with jumps and wraps on block edges, they are what numpy
    gives on the whole float64 motion, and the arrays asked for afterwards agree with them."""
    import ikfit._metrics as metrics

    sk, q = paper
    q = q.copy()
    rng = np.random.default_rng(3)
    cols = [k for k, (_, c) in enumerate(sk.channel_labels()) if c.endswith("rotation")]
    for f, k, by in zip(rng.integers(1, len(q), 40), rng.choice(cols, 40),
                        rng.choice([45.0, -60.0, 360.0, -360.0], 40), strict=True):  # fmt: skip
        q[f:, k] += by
    q[[7, 14, 21], cols[0]] += 90.0  # on the edges of blocks of 7
    q32 = q.astype(np.float32)
    monkeypatch.setattr(metrics, "FRAME_BLOCK", 7)
    rep = abnormal_rotations(sk, q32)
    d = np.diff(q32.astype(float)[:, cols], axis=0)
    jumps = np.abs(d) > 30.0
    wraps = jumps & (np.abs(d) > 180.0) & (np.abs(d - 360.0 * np.round(d / 360.0)) <= 30.0)
    assert rep.n_jumps == jumps.sum() > 40 and rep.n_wraps == wraps.sum() > 0
    np.testing.assert_array_equal(rep.flagged[1:], (jumps & ~wraps).any(axis=1))
    assert not rep.flagged[0]
    assert {lab: c["jumps"] for lab, c in rep.per_channel().items() if c["jumps"]} == {
        rep.labels[k]: int(n) for k, n in enumerate(jumps.sum(axis=0)) if n}  # fmt: skip
    np.testing.assert_array_equal(rep.jumps[1:], jumps)
    np.testing.assert_array_equal(rep.real_jumps.any(axis=1), rep.flagged)


def test_a_360_wrap_is_a_jump_and_a_wrap(paper):
    sk, q = paper
    q = q.copy()
    k = sk.channel_index("Left Shin", "Xrotation")
    q[50:, k] += 360.0
    rep = abnormal_rotations(sk, q)
    col = rep.labels.index(("Left Shin", "Xrotation"))
    assert np.flatnonzero(rep.jumps[:, col]).tolist() == [50]
    assert rep.n_jumps == 1 and rep.n_wraps == 1
    assert rep.wraps[50, col] and rep.representation[50, col]
    assert np.isclose(rep.step_deg[50, col], 360.0 + q[50, k] - 360.0 - q[49, k])
    assert rep.frames().tolist() == []  # a pure 360-degree wrap is not an abnormal rotation
    assert rep.n_real_jumps == 0


def test_an_equivalent_euler_triple_is_a_jump_with_no_turn(paper):
    sk, q = paper
    q = q.copy()
    cols = [sk.channel_index("Left Thigh", c) for c in ("Xrotation", "Zrotation", "Yrotation")]
    r = euler_to_matrix_np(q[:, cols], "XZY")
    first, second = matrix_to_euler_np(r, "XZY")
    assert np.allclose(euler_to_matrix_np(second, "XZY"), r)
    q[80:120, cols] = unwrap_degrees(second[80:120])  # continuous within the run
    rep = abnormal_rotations(sk, q)
    joint = rep.joints.index("Left Thigh")
    assert rep.orientation_step_deg[:, joint].max() < 10.0  # the leg itself never jumped
    flagged = {(f, rep.labels[c]) for f, c in zip(*np.nonzero(rep.jumps), strict=True)}
    # X and Y switch by ~180 (Z by 180 - 2b, b small), at the start and at the end of the run.
    assert {f for f, _ in flagged} == {80, 120}
    assert all(lab[0] == "Left Thigh" for _, lab in flagged)
    assert rep.representation[rep.jumps].all()
    assert rep.n_wraps == 0


@pytest.mark.parametrize("order", ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"])
def test_nearest_form_is_the_same_rotation_written_nearest_the_reference(order):
    """Checked against scipy's intrinsic Euler rotations (BVH's R_A R_B R_C): the angles come
    back as whichever of the rotation's two triples, modulo 360, lies nearer the reference, and
    never as a form outside the bounds."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(7)
    for a in rng.uniform([-170, -80, -170], [170, 80, 170], size=(20, 3)):
        other = np.array([a[0] + 180.0, 180.0 - a[1], a[2] + 180.0])
        near_other = nearest_form(a, order, other + rng.normal(scale=5.0, size=3) - 360.0)
        np.testing.assert_allclose(near_other, other - 360.0, atol=1e-9)
        same = Rotation.from_euler(order, near_other, degrees=True).as_matrix()
        np.testing.assert_allclose(same, Rotation.from_euler(order, a, degrees=True).as_matrix(),
                                   atol=1e-12)  # fmt: skip
        np.testing.assert_allclose(nearest_form(a, order, a + 360.0 + rng.normal(size=3)),
                                   a + 360.0, atol=1e-9)  # fmt: skip
        # the other triple lies outside these bounds: the nearest form within them is a itself
        bounded = nearest_form(a, order, other, lower=a - 10.0, upper=a + 10.0)
        np.testing.assert_allclose(bounded, a, atol=1e-9)
    # one axis (or a repeated one): modulo 360 only
    np.testing.assert_allclose(nearest_form([10.0], "X", [350.0]), [370.0])


def test_a_real_jump_is_not_a_representation_switch(paper):
    sk, q = paper
    q = q.copy()
    q[120, sk.channel_index("Left Shin", "Xrotation")] += 45.0
    rep = abnormal_rotations(sk, q)
    col = rep.labels.index(("Left Shin", "Xrotation"))
    assert np.flatnonzero(rep.jumps[:, col]).tolist() == [120, 121]
    assert not rep.representation[[120, 121], col].any()
    joint = rep.joints.index("Left Shin")
    assert np.allclose(rep.orientation_step_deg[[120, 121], joint], 45.0, atol=5.0)
    # Exactly jump_deg is not a jump (strictly more is).
    q2 = paper[1].copy()
    q2[150:, sk.channel_index("Left Shin", "Yrotation")] += 30.0
    assert abnormal_rotations(sk, q2).n_jumps == 0
    assert abnormal_rotations(sk, q2, jump_deg=29.9).n_jumps == 1


def test_limits(paper):
    sk, q = paper
    knee = q[:, sk.channel_index("Left Shin", "Xrotation")]
    rep = abnormal_rotations(sk, q, limits={"Left Shin": {"Xrotation": (0.0, 50.0)}})
    col = rep.labels.index(("Left Shin", "Xrotation"))
    assert np.array_equal(rep.out_of_limits[:, col], (knee < 0) | (knee > 50))
    assert rep.n_out_of_limits == int(((knee < 0) | (knee > 50)).sum()) > 0
    assert rep.n_frames_flagged == 0  # leaving a limit is reported, not an abnormal rotation
    assert rep.per_channel() == {
        ("Left Shin", "Xrotation"): {
            "jumps": 0, "wraps": 0, "representation": 0, "out_of_limits": rep.n_out_of_limits
        }
    }  # fmt: skip
    with pytest.raises(IkfitError, match="no joint"):
        abnormal_rotations(sk, q, limits={"Knee": {"Xrotation": (0, 1)}})
    with pytest.raises(IkfitError, match="no rotation channel"):
        abnormal_rotations(sk, q, limits={"Hip": {"Xposition": (0, 1)}})
    with pytest.raises(IkfitError, match="above"):
        abnormal_rotations(sk, q, limits={"Left Shin": {"Xrotation": (10, 0)}})
