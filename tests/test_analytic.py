"""The paper's analytic solver: exact recovery on synthetic data, each typo correction, the general
two-angle solve, noise and gaps. Synthetic markers come from ikfit's JAX forward kinematics."""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ikfit._errors import IkfitError
from ikfit._fit.analytic import (
    PAPER_MARKERS,
    solve_analytic,
    solve_two_angles,
    two_angle_solutions,
)
from ikfit._kinematics import MarkerModel, model_markers
from ikfit._presets import paper_skeleton
from ikfit._rotations import euler_to_matrix_np
from ikfit._skeleton import Skeleton

SIDES = ("Left", "Right")
NOISE_2MM_IN = 0.2 / 2.54  # 2 mm in the paper figure's inches


def random_poses(sk: Skeleton, rng: np.random.Generator, n: int, *, heading=(-60, 60)):
    """Realistic poses: Hip anywhere, Hip X 0, legs X/Z in human ranges with zero twist,
    Abdomen and Collars zero, Chest within +-25 degrees, arms, neck, head and toes anything."""
    q = np.zeros((n, sk.n_channels))

    def put(joint, channel, lo, hi):
        q[:, sk.channel_index(joint, channel)] = rng.uniform(lo, hi, n)

    put("Hip", "Xposition", -200, 200)
    put("Hip", "Yposition", 20, 60)
    put("Hip", "Zposition", -200, 200)
    put("Hip", "Yrotation", *heading)
    put("Hip", "Zrotation", -60, 60)
    for s in SIDES:
        put(f"{s} Thigh", "Xrotation", -100, 30)
        put(f"{s} Thigh", "Zrotation", -30, 30)
        put(f"{s} Shin", "Xrotation", 0, 130)
        put(f"{s} Shin", "Zrotation", -10, 10)
        put(f"{s} Foot", "Xrotation", -40, 30)
        put(f"{s} Foot", "Zrotation", -15, 15)
        for j in ("Shoulder", "Forearm", "Hand", "Toe"):
            for c in ("Xrotation", "Yrotation", "Zrotation"):
                put(f"{s} {j}", c, -90, 90)
    for j in ("Neck", "Head"):
        for c in ("Xrotation", "Yrotation", "Zrotation"):
            put(j, c, -30, 30)
    for c in ("Xrotation", "Yrotation", "Zrotation"):
        put("Chest", c, -25, 25)
    return q


def markers_for(sk: Skeleton, q: np.ndarray) -> np.ndarray:
    model = MarkerModel.build(sk, list(PAPER_MARKERS))
    return np.asarray(jax.vmap(lambda x: model_markers(model, x))(jnp.asarray(q)))


NAMES = tuple(m.name for m in PAPER_MARKERS)


def check_recovery(sk, q_true, res, markers, *, k_true=1.0):
    h = sk.height()
    det = res.determined
    labels = sk.channel_labels()
    rot = np.array([c.endswith("rotation") for _, c in labels])
    assert res.k == pytest.approx(k_true, rel=1e-12)
    ang_err = np.abs(res.frames - q_true)[:, det & rot]
    assert ang_err.max() < 1e-4, ang_err.max()
    pos_err = np.abs(res.frames - q_true)[:, det & ~rot]
    assert pos_err.max() < 1e-6 * h
    # Every channel not determined is zero by convention.
    assert np.all(res.frames[:, ~det] == 0.0)
    # FK of the output on the k-scaled figure reproduces all 10 markers.
    again = markers_for(res.skeleton, res.frames)
    assert np.abs(again - markers).max() < 1e-6 * h


# -- exact recovery ---------------------------------------------------------------------------


def test_paper_markers_are_the_ten_at_joint_centres():
    assert NAMES == ("LSHO", "RSHO", "LTHI", "RTHI", "LKNE", "RKNE", "LANK", "RANK", "LTOE", "RTOE")
    assert all(m.offset == (0.0, 0.0, 0.0) for m in PAPER_MARKERS)
    sk = paper_skeleton()
    assert all(sk.index(m.joint) >= 0 for m in PAPER_MARKERS)


def test_determined_channels_are_the_documented_ones():
    sk = paper_skeleton()
    rng = np.random.default_rng(0)
    q = random_poses(sk, rng, 3)
    res = solve_analytic(sk, NAMES, markers_for(sk, q))
    got = {lab for lab, d in zip(sk.channel_labels(), res.determined, strict=True) if d}
    want = {("Hip", c) for c in ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation")}
    want |= {("Chest", c) for c in ("Xrotation", "Yrotation", "Zrotation")}
    for s in SIDES:
        for j in ("Thigh", "Shin", "Foot"):
            want |= {(f"{s} {j}", "Xrotation"), (f"{s} {j}", "Zrotation")}
    assert got == want


def test_noise_free_recovery():
    sk = paper_skeleton()
    q = random_poses(sk, np.random.default_rng(1), 50)
    m = markers_for(sk, q)
    res = solve_analytic(sk, NAMES, m)
    assert res.frames.shape == (50, sk.n_channels)
    check_recovery(sk, q, res, m)


def test_scaled_subject_recovers_k_and_angles():
    sk = paper_skeleton()
    q = random_poses(sk, np.random.default_rng(2), 50)
    subject = sk.with_offsets(sk.offsets * 1.1)
    m = markers_for(subject, q)
    res = solve_analytic(sk, NAMES, m)
    check_recovery(sk, q, res, m, k_true=1.1)
    # k given explicitly is used as is.
    assert solve_analytic(sk, NAMES, m, k=1.1).k == 1.1


def test_marker_columns_in_any_order_with_extras():
    sk = paper_skeleton()
    q = random_poses(sk, np.random.default_rng(3), 10)
    m = markers_for(sk, q)
    perm = np.random.default_rng(4).permutation(len(NAMES))
    extra = np.zeros((10, 1, 3))
    names = tuple(NAMES[i] for i in perm) + ("C7",)
    res = solve_analytic(sk, names, np.concatenate([m[:, perm], extra], axis=1))
    np.testing.assert_allclose(res.frames, solve_analytic(sk, NAMES, m).frames, atol=1e-12)


def test_heading_beyond_90_degrees_recovered():
    """eq. 16's asin confines the heading to +-90 degrees; the atan2 form does not."""
    sk = paper_skeleton()
    q = random_poses(sk, np.random.default_rng(5), 40, heading=(-180, 180))
    m = markers_for(sk, q)
    check_recovery(sk, q, solve_analytic(sk, NAMES, m), m)


def with_orders(sk: Skeleton, orders: dict[str, str]) -> Skeleton:
    chans = []
    for name, c in zip(sk.names, sk.channels, strict=True):
        if name in orders:
            pos = tuple(x for x in c if x.endswith("position"))
            c = pos + tuple(f"{ax}rotation" for ax in orders[name])
        chans.append(c)
    return Skeleton(sk.names, sk.parents, tuple(chans), sk.end_site, sk.offsets, sk.unit)


def test_other_channel_orders_are_read_from_the_skeleton():
    base = paper_skeleton()
    orders = {"Hip": "ZXY", "Chest": "YXZ"}
    for s in SIDES:
        orders |= {f"{s} Thigh": "ZXY", f"{s} Shin": "XZY", f"{s} Foot": "ZXY"}
    sk = with_orders(base, orders)
    q = random_poses(sk, np.random.default_rng(6), 30)
    m = markers_for(sk, q)
    check_recovery(sk, q, solve_analytic(sk, NAMES, m), m)


# -- the typo corrections ---------------------------------------------------------------------


def root_matrix(psi, phi, entry01):
    """eqs 14/15's matrix (theta = 0) with row 1, column 2 given (radians)."""
    c, s = np.cos, np.sin
    return np.stack(
        [
            np.stack([c(psi) * c(phi), entry01, c(psi) * s(phi)], -1),
            np.stack([s(psi) * c(phi), c(psi), s(psi) * s(phi)], -1),
            np.stack([-s(phi), 0 * phi, c(phi)], -1),
        ],
        -2,
    )


@pytest.fixture(scope="module")
def root_case():
    """Poses (Hip X zero) of a subject scaled by k = 1.1, its thigh markers and the truth."""
    sk = paper_skeleton()
    q = random_poses(sk, np.random.default_rng(7), 50)
    k = 1.1
    m = markers_for(sk.with_offsets(sk.offsets * k), q)
    p_hip = q[:, [sk.channel_index("Hip", f"{a}position") for a in "XYZ"]]
    phi = np.radians(q[:, sk.channel_index("Hip", "Yrotation")])
    psi = np.radians(q[:, sk.channel_index("Hip", "Zrotation")])
    l_left = sk.offsets[sk.index("Left Thigh")]  # p^s_lThigh - p^s_Hip
    l_right = sk.offsets[sk.index("Right Thigh")]
    return dict(
        sk=sk, q=q, k=k, p_hip=p_hip, phi=phi, psi=psi, l_left=l_left, l_right=l_right,
        left=m[:, NAMES.index("LTHI")], right=m[:, NAMES.index("RTHI")],
    )  # fmt: skip


def test_eq13_must_be_the_left_thigh(root_case):
    c = root_case
    r = euler_to_matrix_np(np.degrees(np.stack([0 * c["phi"], c["psi"], c["phi"]], -1)), "XZY")
    printed = c["p_hip"] + c["k"] * (r @ c["l_right"])  # eq. 13 as printed (= eq. 12)
    corrected = c["p_hip"] + c["k"] * (r @ c["l_left"])
    assert np.abs(printed - c["left"]).max() > 5.0  # off by the whole hip width
    assert np.abs(corrected - c["left"]).max() < 1e-12
    assert np.abs(printed - c["right"]).max() < 1e-12  # it is eq. 12, the right thigh


def test_eq14_entry_is_a_typo_eq15_is_right(root_case):
    c = root_case
    psi, phi, k = c["psi"], c["phi"], c["k"]
    m14 = root_matrix(psi, phi, -np.sin(phi))  # as printed in eq. 14
    m15 = root_matrix(psi, phi, -np.sin(psi))  # as printed in eq. 15
    # eq. 15's matrix is R_X(0) R_Z(psi) R_Y(phi), the Hip's "Xrotation Zrotation Yrotation".
    zyx = np.degrees(np.stack([0 * phi, psi, phi], -1))
    np.testing.assert_allclose(m15, euler_to_matrix_np(zyx, "XZY"), atol=1e-15)
    # Left thigh from eq. 15 with eq. 14's entry: wrong; with its own entry (and k): right.
    wrong = m14 @ (k * c["l_left"]) + c["p_hip"]
    right = m15 @ (k * c["l_left"]) + c["p_hip"]
    assert np.abs(wrong - c["left"]).max() > 1.0
    assert np.abs(right - c["left"]).max() < 1e-12
    # The same entry placed in eq. 14 (right thigh) is right too.
    assert np.abs(m15 @ (k * c["l_right"]) + c["p_hip"] - c["right"]).max() < 1e-12
    # Eqs 14/15 as printed drop eq. 12's k: wrong for a subject not of the figure's size.
    assert np.abs(m15 @ c["l_left"] + c["p_hip"] - c["left"]).max() > 0.5


def test_eq16_eq17_signs_and_k(root_case):
    c = root_case
    d = c["l_left"][0] - c["l_right"][0]  # l_xl - l_xr
    dx, dy, dz = (c["left"] - c["right"]).T
    k = c["k"]
    # As printed: no k, acos with a minus sign.
    phi_p = np.arcsin(np.clip(-dz / d, -1, 1))
    psi_p = np.arccos(np.clip(-dx / (d * np.cos(phi_p)), -1, 1))
    assert np.abs(phi_p - c["phi"]).max() > 0.01
    assert np.abs(psi_p - c["psi"]).min() > np.radians(50)  # acos(-cos psi) = 180 - |psi|
    # With k, the sign of eq. 16 is right; eq. 17 needs + and the sign of psi from y_l - y_r.
    phi_k = np.arcsin(-dz / (k * d))
    psi_k = np.sign(dy) * np.arccos(np.clip(dx / (k * d * np.cos(phi_k)), -1, 1))
    np.testing.assert_allclose(phi_k, c["phi"], atol=1e-9)
    np.testing.assert_allclose(psi_k, c["psi"], atol=1e-7)
    # The solver's atan2 form: the same angles, to full precision.
    res = solve_analytic(
        c["sk"], NAMES, markers_for(c["sk"].with_offsets(c["sk"].offsets * k), c["q"])
    )
    sk = c["sk"]
    np.testing.assert_allclose(
        np.radians(res.frames[:, sk.channel_index("Hip", "Yrotation")]), c["phi"], atol=1e-12
    )
    np.testing.assert_allclose(
        np.radians(res.frames[:, sk.channel_index("Hip", "Zrotation")]), c["psi"], atol=1e-12
    )
    # And eq. 16's asin cannot express a heading past 90 degrees.
    assert np.all(np.abs(phi_k) <= np.pi / 2)


def test_eqs_10_11_are_the_xzy_case_of_the_general_solve():
    rng = np.random.default_rng(8)
    theta, psi = np.radians(rng.uniform(-80, 80, (2, 200)))
    l_y = 3.0
    rot = euler_to_matrix_np(np.degrees(np.stack([theta, psi, 0 * psi], -1)), "XZY")
    big_l = rot @ np.array([0.0, l_y, 0.0])
    psi_paper = np.arcsin(-big_l[:, 0] / l_y)  # eq. 10
    theta_paper = np.arctan(big_l[:, 2] / big_l[:, 1])  # eq. 11
    got = np.radians(solve_two_angles("XZY", np.array([0.0, l_y, 0.0]), big_l))
    np.testing.assert_allclose(got[:, 0], theta_paper, atol=1e-10)
    np.testing.assert_allclose(got[:, 1], psi_paper, atol=1e-10)
    np.testing.assert_allclose(got[:, 2], 0.0)


def test_papers_forms_for_the_other_two_orders():
    """The paper's printed pairs for ZYX and YXZ (Y zeroed) are wrong; the derived ones hold."""
    rng = np.random.default_rng(13)
    a, b = np.radians(rng.uniform(-70, 70, (2, 300)))
    l_y = 2.0
    rest = np.array([0.0, l_y, 0.0])
    # R = R_Z(psi) R_Y(0) R_X(theta), order "ZYX".
    big_l = euler_to_matrix_np(np.degrees(np.stack([a, 0 * a, b], -1)), "ZYX") @ rest
    got = np.radians(solve_two_angles("ZYX", rest, big_l, zero="Y"))
    np.testing.assert_allclose(got[:, 2], np.arcsin(big_l[:, 2] / l_y), atol=1e-10)  # theta
    np.testing.assert_allclose(got[:, 0], np.arctan(-big_l[:, 0] / big_l[:, 1]), atol=1e-10)
    assert np.abs(np.arcsin(-big_l[:, 2] / l_y) - b).max() > 0.5  # printed sin(theta)
    assert np.abs(np.arctan(big_l[:, 0] / l_y) - a).max() > 0.5  # printed tan(psi)
    # R = R_Y(0) R_X(theta) R_Z(psi), order "YXZ": eqs 10-11 again.
    big_l = euler_to_matrix_np(np.degrees(np.stack([0 * a, b, a], -1)), "YXZ") @ rest
    got = np.radians(solve_two_angles("YXZ", rest, big_l, zero="Y"))
    np.testing.assert_allclose(got[:, 2], np.arcsin(-big_l[:, 0] / l_y), atol=1e-10)  # eq. 10
    np.testing.assert_allclose(got[:, 1], np.arctan(big_l[:, 2] / big_l[:, 1]), atol=1e-10)
    assert np.abs(np.arcsin(-big_l[:, 2] / l_y) - b).max() > 0.5  # printed sin(theta)


# -- the general two-angle solve --------------------------------------------------------------


@pytest.mark.parametrize("order", ["".join(p) for p in itertools.permutations("XYZ")])
@pytest.mark.parametrize("zero_pos", [0, 1, 2])
def test_two_angle_solve_all_orders(order, zero_pos):
    zero = order[zero_pos]
    rng = np.random.default_rng([ord(a) for a in order] + [zero_pos])
    n = 500
    rest = rng.normal(size=(n, 3)) * rng.uniform(0.1, 10, (n, 1))
    angles = rng.uniform(-179, 179, (n, 3))
    angles[:, zero_pos] = 0.0
    target = (euler_to_matrix_np(angles, order) @ rest[..., None])[..., 0] * rng.uniform(
        0.1, 10, (n, 1)
    )
    w = target / np.linalg.norm(target, axis=1, keepdims=True)
    v = rest / np.linalg.norm(rest, axis=1, keepdims=True)
    for triple in (
        solve_two_angles(order, rest, target, zero=zero),
        *np.moveaxis(two_angle_solutions(order, rest, target, zero=zero), -2, 0),
    ):
        assert np.all(triple[:, zero_pos] == 0.0)
        got = (euler_to_matrix_np(triple, order) @ v[..., None])[..., 0]
        assert np.abs(got - w).max() < 1e-10


def test_two_angle_default_zero_is_innermost_and_nearest_rest_is_kept():
    rest = np.array([0.0, -2.2, 5.4])  # the Foot's rest vector, not along y
    angles = np.array([[25.0, -12.0, 0.0], [-35.0, 8.0, 0.0]])
    target = (euler_to_matrix_np(angles, "XZY") @ rest[:, None])[..., 0]
    np.testing.assert_allclose(solve_two_angles("XZY", rest, target), angles, atol=1e-10)


def test_two_angle_out_of_reach_is_finite():
    """Foot -> Toe with Yrotation zero reaches x-components up to |l_y|/|l| only."""
    rest = np.array([0.0, -2.2, 5.4])
    target = np.array([[1.0, 0.0, 0.2], [-1.0, -0.1, 0.0]])
    got = solve_two_angles("XZY", rest, target)
    assert np.isfinite(got).all()
    with pytest.raises(IkfitError):
        solve_two_angles("XZZ", rest, target)
    with pytest.raises(IkfitError):
        solve_two_angles("XZY", rest, target, prefer="sideways")


# -- noise and gaps ---------------------------------------------------------------------------


def test_noise_gives_finite_angles_near_the_truth():
    sk = paper_skeleton()
    q = random_poses(sk, np.random.default_rng(9), 200)
    m = markers_for(sk, q)
    m = m + np.random.default_rng(10).normal(scale=NOISE_2MM_IN, size=m.shape)
    res = solve_analytic(sk, NAMES, m)
    assert np.isfinite(res.frames).all()
    assert res.k == pytest.approx(1.0, abs=0.01)
    err = np.abs(res.frames - q)[:, res.determined]
    # Median error of every channel: a few degrees at most (the Foot's Z, over its short
    # lever, is the worst), a fraction of an inch for the Hip position.
    assert np.median(err, axis=0).max() < 3.0
    assert np.median(err) < 1.0


@pytest.mark.parametrize(
    "gone, needs",
    [
        ("LKNE", [("Left Thigh", "XZ"), ("Left Shin", "XZ"), ("Left Foot", "XZ")]),
        ("RANK", [("Right Shin", "XZ"), ("Right Foot", "XZ")]),
        ("RTOE", [("Right Foot", "XZ")]),
        ("LSHO", [("Chest", "XYZ")]),
        ("RTHI", [("Hip", "ZY"), ("Chest", "XYZ")] + [
            (f"{s} {j}", "XZ") for s in SIDES for j in ("Thigh", "Shin", "Foot")]),
    ],
)  # fmt: skip
def test_gaps_reach_only_the_channels_that_need_the_marker(gone, needs):
    sk = paper_skeleton()
    q = random_poses(sk, np.random.default_rng(11), 12)
    m = markers_for(sk, q)
    full = solve_analytic(sk, NAMES, m)
    gap = m.copy()
    gap[[2, 7], NAMES.index(gone)] = np.nan
    res = solve_analytic(sk, NAMES, gap, k=full.k)
    expect = np.zeros(sk.n_channels, dtype=bool)
    for joint, axes in needs:
        for ax in axes:
            expect[sk.channel_index(joint, f"{ax}rotation")] = True
    if gone.endswith("THI"):
        for ax in "XYZ":
            expect[sk.channel_index("Hip", f"{ax}position")] = True
    for f in range(12):
        if f in (2, 7):
            np.testing.assert_array_equal(np.isnan(res.frames[f]), expect)
            np.testing.assert_array_equal(res.frames[f, ~expect], full.frames[f, ~expect])
        else:
            np.testing.assert_array_equal(res.frames[f], full.frames[f])
    # k estimated from the frames that see both thighs is still exact.
    assert solve_analytic(sk, NAMES, gap).k == pytest.approx(1.0, rel=1e-12)


def test_bad_input_raises_ikfit_error():
    sk = paper_skeleton()
    m = markers_for(sk, random_poses(sk, np.random.default_rng(12), 4))
    with pytest.raises(IkfitError, match="LTOE"):
        solve_analytic(sk, NAMES[:-2] + ("X", "Y"), m)
    with pytest.raises(IkfitError, match="positions"):
        solve_analytic(sk, NAMES, m[:, :5])
    blind = m.copy()
    blind[:, NAMES.index("LTHI")] = np.nan
    with pytest.raises(IkfitError, match="k"):
        solve_analytic(sk, NAMES, blind)
    with pytest.raises(IkfitError, match="positive"):
        solve_analytic(sk, NAMES, m, k=-1.0)
