"""Calibration without drift: the rotations of a segment's markers that data cannot see (its
gauge) stay near nominal, and each marker's stiffness comes from its config row."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ikfit._calibrate import calibrate, gauge_axes
from ikfit._config import preset_config
from ikfit._demo import demo_channels
from ikfit._fit.driver import fit
from ikfit._fit.options import SolverOptions
from ikfit._kinematics import MarkerModel, model_markers_batch
from ikfit._markers import Marker
from ikfit._metrics import joint_rotations

MM = 1 / 25.4  # the paper skeleton is in inches
LOCK = ("Abdomen", "Left Collar", "Right Collar")
LEGS = ["Hip", "Left Thigh", "Left Shin", "Left Foot", "Right Thigh", "Right Shin", "Right Foot"]


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: the turn by ``angle`` radians about unit ``axis``."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


@pytest.fixture(scope="module")
def legs():
    """The paper walk with three markers on the pelvis and each leg segment (offsets ~6 cm), and
    nominal offsets each 10 mm off in a random direction."""
    sk = preset_config("paper").skeleton
    rng = np.random.default_rng(2)
    true = [Marker(f"{j}_{k}", j, tuple(rng.normal(scale=60 * MM, size=3)))
            for j in LEGS for k in range(3)]  # fmt: skip
    step = rng.normal(size=(len(true), 3))
    step *= 10 * MM / np.linalg.norm(step, axis=1, keepdims=True)
    nominal = [dataclasses.replace(m, offset=tuple(np.add(m.offset, d)))
               for m, d in zip(true, step, strict=True)]  # fmt: skip
    q = demo_channels(sk, n_frames=120)
    p = model_markers_batch(MarkerModel.build(sk, true), q)
    return sk, true, nominal, q, p


def test_gauge_axes_are_the_bone_axes_and_free_leaves():
    sk = preset_config("paper").skeleton
    names = ("Left Thigh", "Left Shin", "Left Toe", "Right Thigh", "Chest", "Hip")
    joints = [sk.index(j) for j in names]
    axes = gauge_axes(sk, joints)
    thigh = axes[sk.index("Left Thigh")]
    shin = sk.offsets[sk.index("Left Shin")]
    np.testing.assert_allclose(np.cross(thigh, shin), 0.0, atol=1e-12)  # spins about the femur
    assert axes[sk.index("Left Toe")] is None  # nothing below the toe carries a marker: free
    # the hip carries the spine and both legs (non-parallel OFFSETs): the data pins it
    assert sk.index("Hip") not in axes
    # a locked joint cannot take the rotation up
    assert sk.index("Left Shin") not in gauge_axes(sk, joints, lock=("Left Shin:Yrotation",))


def _thigh_error_deg(sk, q_true, q_fit):
    i = sk.index("Left Thigh")
    a, b = joint_rotations(sk, q_true)[:, i], joint_rotations(sk, q_fit)[:, i]
    cos = (np.trace(np.einsum("fji,fjk->fik", a, b), axis1=1, axis2=2) - 1) / 2
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


@pytest.fixture(scope="module")
def on_the_trial(legs):
    """The nominal fit, the subject calibrated on the trial, and the fit with it (once)."""
    sk, _, nominal, _, p = legs
    opts = SolverOptions(lock=LOCK)
    before = fit(MarkerModel.build(sk, nominal), p, options=opts)
    sub = calibrate(MarkerModel.build(sk, nominal), p, options=opts, n_frames=30,
                    fit_scales=False)  # fmt: skip
    after = fit(MarkerModel.build(sk, list(sub.markers)), p, options=opts)
    return before, sub, after


def test_calibration_on_the_trial_explains_the_markers_without_drifting(legs, on_the_trial):
    sk, true, nominal, _, _ = legs
    before, sub, after = on_the_trial
    assert after.rms_mm() < 0.5 * before.rms_mm()
    off = np.array([m.offset for m in sub.markers])
    nom = np.array([m.offset for m in nominal])
    tru = np.array([m.offset for m in true])
    # the unseen spins (the gauge) are pinned by the offsets' priors toward nominal, not left
    # to drift: no segment's markers turn about its bone by more than a few degrees
    model = MarkerModel.build(sk, list(sub.markers))
    for node, axis in gauge_axes(sk, model.joints, LOCK).items():
        on = [m for m, j in enumerate(model.joints) if j == node]
        if axis is None or not on:
            continue
        a, b = nom[on] - np.outer(nom[on] @ axis, axis), off[on] - np.outer(off[on] @ axis, axis)
        turn = np.degrees(np.arctan2(np.cross(a, b) @ axis, np.einsum("ij,ij->i", a, b)))
        assert np.abs(np.average(turn, weights=np.linalg.norm(a, axis=1))) < 10.0, sk.names[node]
    # closer to the truth than nominal was
    assert np.linalg.norm(off - tru, axis=1).mean() < 0.7 * np.linalg.norm(nom - tru, axis=1).mean()


def test_calibration_on_the_trial_turns_the_thigh_as_it_truly_does(legs, on_the_trial):
    sk, _, _, q, _ = legs
    before, _, after = on_the_trial
    assert np.sqrt(np.mean(_thigh_error_deg(sk, q, after.channels) ** 2)) < np.sqrt(
        np.mean(_thigh_error_deg(sk, q, before.channels) ** 2)
    )


def test_stiffness_comes_from_the_markers_and_the_argument_overrides_it(legs):
    sk, _, nominal, _, p = legs
    stiff = [dataclasses.replace(m, stiffness=1e6 if m.name == "Left Shin_0" else 0.1)
             for m in nominal]  # fmt: skip
    opts = SolverOptions(lock=LOCK)
    model = MarkerModel.build(sk, nominal)
    kw = dict(options=opts, n_frames=12, iterations=6, fit_scales=False, gauge=False)
    sub = calibrate(model, p, markers=stiff, **kw)
    k = [m.name for m in nominal].index("Left Shin_0")
    moved = np.linalg.norm(np.subtract([m.offset for m in sub.markers],
                                       [m.offset for m in nominal]), axis=1) / MM  # fmt: skip
    # held at its nominal placement in its segment's marker frame: only the segment's spin about
    # its bone (shared by all its markers, hinge_channels) may turn it, here by ~0.5 mm
    assert moved[k] < 1.0 < 2.0 < np.median(moved)
    assert np.median(moved) > 2.0  # the soft ones move toward the data
    assert sub.markers[k].stiffness == 1e6  # kept for the subject's config
    sub = calibrate(model, p, markers=stiff, stiffness={"Left Shin_0": 0.1}, **kw)
    moved_k = np.linalg.norm(np.subtract(sub.markers[k].offset, nominal[k].offset)) / MM
    assert moved_k > 1.0


def test_subject_config_round_trips_stiffness_and_slack(tmp_path):
    from ikfit._calibrate import Subject, subject_toml
    from ikfit._config import load_config
    from ikfit.io._bvh import write_bvh

    base = preset_config("paper")
    sk = base.skeleton
    markers = (Marker("LKNE", "Left Shin", (0.5, 0.0, 1.0), 1.0, 8.0, 12.5),
               Marker("LANK", "Left Foot", (0.0, 0.0, 0.0)))  # fmt: skip
    sub = Subject(sk, markers, {}, 0.0, np.arange(1))
    write_bvh(tmp_path / "s.bvh", sk, sk.zero_frame()[None], 1 / 60)
    (tmp_path / "s.toml").write_text(subject_toml(sub, base, "s.bvh"))
    back = {m.name: m for m in load_config(tmp_path / "s.toml").markers}
    assert (back["LKNE"].stiffness, back["LKNE"].slack_mm) == (8.0, 12.5)
    assert (back["LANK"].stiffness, back["LANK"].slack_mm) == (1.0, 0.0)
    assert back["LKNE"].offset == (0.5, 0.0, 1.0)


def test_calibration_on_the_trial_through_run_and_compare(legs):
    """``run(self_calibrate=True)`` (``ikfit run --calibrate``) and ``Method(calibrate=True)``
    share one path: both fit the calibrated subject, with the config's weights kept."""
    import ikfit

    sk, true, nominal, q, p = legs
    weighted = [dataclasses.replace(m, weight=2.0 if k % 3 == 0 else 1.0)
                for k, m in enumerate(nominal)]  # fmt: skip
    cfg = ikfit.Config(skeleton=sk, markers=tuple(weighted), solver=SolverOptions(lock=LOCK))
    data = ikfit.MarkerData(tuple(m.name for m in true), p * 25.4, 60.0, unit="mm", up="y")
    plain = ikfit.run(data=data, config=cfg, self_calibrate=False)
    calibrated = ikfit.run(data=data, config=cfg)  # calibrates by default
    assert calibrated.fit.rms_mm() < 0.5 * plain.fit.rms_mm()
    assert [m.weight for m in calibrated.config.markers] == [m.weight for m in weighted]
    trial = ikfit.Trial("legs", data, cfg, truth=q)
    rows = ikfit.compare([trial], {"lsq": ikfit.Method("lsq", limits=False, clean=False),
                                   "calibrated": ikfit.Method("lsq", limits=False, clean=False,
                                                              calibrate=True)})  # fmt: skip
    by = {r["method"]: r for r in rows}
    assert by["calibrated"]["marker_rms_mm"] == pytest.approx(calibrated.fit.rms_mm(), rel=0.05)
    assert by["calibrated"]["marker_rms_mm"] < 0.5 * by["lsq"]["marker_rms_mm"]


def test_knee_axis_rows_are_zero_for_a_hinge_and_their_jacobian_is_the_derivative():
    """The joint solve holds a knee to its flexion axis (``axis_rows``): zero for any turn about
    the axis, whatever the channel order, non-zero off it; the Jacobian against jax.jacfwd of
    the rows through forward kinematics (an independent derivative)."""
    import jax
    import jax.numpy as jnp

    from ikfit._calibrate import hinge_channels
    from ikfit._fit.problem import axis_rows
    from ikfit._kinematics import forward_kinematics
    from ikfit._rotations import euler_to_matrix_np, matrix_to_euler_np

    sk = preset_config("plug-in-gait-lower").skeleton
    _, _, knees = hinge_channels(sk)
    assert len(knees) == 2
    node, axis = next(iter(knees.items()))
    rot = [int(sk.channel_start[node]) + k for k, c in enumerate(sk.channels[node])]
    free = list(range(sk.n_channels))
    spec = ((node, int(sk.parents[node]), tuple(rot), tuple(rot)),)
    axes = jnp.asarray(axis[None])

    def rows(q):
        return axis_rows(spec, axes, 1.0, forward_kinematics(sk, q), len(free))

    rng = np.random.default_rng(0)
    q = rng.normal(scale=20.0, size=sk.n_channels)
    # a pure turn about the axis, written in the knee's own Euler channels
    order = "".join(c[0] for c in sk.channels[node])
    angle = np.radians(55.0)
    hinge = _rotation(axis, angle)
    q[rot] = matrix_to_euler_np(hinge, order)[0]
    np.testing.assert_allclose(euler_to_matrix_np(q[rot], order), hinge, atol=1e-9)
    r, _ = rows(jnp.asarray(q))
    assert np.abs(np.asarray(r)).max() < 1e-9
    off = min(range(3), key=lambda k: abs(axis["XYZ".index(order[k].upper())]))
    q[rot[off]] += 5.0  # a turn about another axis: off the hinge
    r, jac = rows(jnp.asarray(q))
    assert np.abs(np.asarray(r)).max() > 1e-3
    ref = jax.jacfwd(lambda x: rows(x)[0])(jnp.asarray(q))
    np.testing.assert_allclose(np.asarray(jac), np.asarray(ref), atol=1e-9)


def test_landmark_turns_undo_a_turn_of_a_pelvis_and_leave_long_bones_alone():
    """``landmark_turns``: a segment without a long bone (the paper's Hip: thighs and abdomen
    hang from it) whose calibrated landmarks are its nominal ones turned and shifted gets the
    turn back; a thigh (one long bone), a segment with tracking markers only, or with fewer
    than 3 landmarks is not turned."""
    from ikfit._calibrate import _turn_markers, landmark_turns

    sk = preset_config("paper").skeleton
    rng = np.random.default_rng(5)
    nodes = ["Hip"] * 3 + ["Left Thigh"] * 3 + ["Right Thigh"] + ["Chest"] * 2
    nominal = rng.normal(scale=60 * MM, size=(len(nodes), 3))
    markers = [Marker(f"m{k}", j, tuple(o))
               for k, (j, o) in enumerate(zip(nodes, nominal, strict=True))]  # fmt: skip
    joints = [sk.index(j) for j in nodes]
    turn = _rotation(np.array([0.0, 0.0, 1.0]), np.radians(8.7))
    offsets = nominal @ turn.T + np.array([3.0, -2.0, 1.0]) * MM
    turns = landmark_turns(sk, joints, markers, offsets, nominal)
    assert set(turns) == {sk.index("Hip")}
    np.testing.assert_allclose(turns[sk.index("Hip")], turn.T, atol=1e-9)
    back = _turn_markers(offsets, joints, turns)
    centred = lambda a: a - a.mean(axis=0)  # noqa: E731
    np.testing.assert_allclose(centred(back[:3]), centred(nominal[:3]), atol=1e-9)
    np.testing.assert_array_equal(back[3:], offsets[3:])
    tracking = [dataclasses.replace(m, tracking=True) if m.joint == "Hip" else m for m in markers]
    assert landmark_turns(sk, joints, tracking, offsets, nominal) == {}


def test_a_landmark_placed_far_off_does_not_turn_its_segment():
    """A pelvis with four landmarks, turned 8.7 deg by calibration, one of them also 50 mm from
    its nominal place (found so by calibration: a misplaced marker). The robust turn back is
    within 2 deg of the 8.7 (1.1 here); a plain least-squares turn is 8.4 deg off, as a
    misplaced CLAV turned the full body's thorax."""
    from ikfit._calibrate import landmark_turns
    from ikfit._rotations import kabsch

    sk = preset_config("paper").skeleton
    rng = np.random.default_rng(0)
    nominal = rng.normal(scale=80 * MM, size=(4, 3))
    markers = [Marker(f"m{k}", "Hip", tuple(o)) for k, o in enumerate(nominal)]
    joints = [sk.index("Hip")] * 4
    turn = _rotation(np.array([0.0, 0.0, 1.0]), np.radians(8.7))
    offsets = nominal @ turn.T
    d = rng.normal(size=3)
    offsets[1] += d / np.linalg.norm(d) * 50 * MM

    def off_deg(rot):  # from the turn back, turn.T
        return np.degrees(np.arccos(np.clip((np.trace(rot @ turn) - 1) / 2, -1, 1)))

    found = landmark_turns(sk, joints, markers, offsets, nominal)[sk.index("Hip")]
    assert off_deg(found) < 2.0, off_deg(found)
    plain = np.asarray(kabsch(np, offsets, nominal, np.ones(4))[0])
    assert off_deg(plain) > 6.0, off_deg(plain)


def test_pose_fits_share_the_trials_scan_unless_it_is_mostly_padding(legs, monkeypatch):
    """The pose fits of ~n_frames independent frames (5 passes each) run the trial's compiled
    scan when its chunk is at most SHARED_SCAN_MAX times what they need (one program fewer to
    compile), and a scan of their own length when a long trial's chunk would be mostly padding;
    either way the subject is the same (the padding rows come after the real ones)."""
    import ikfit._calibrate as cal

    sk, _, nominal, _, p = legs
    opts = SolverOptions(lock=LOCK)
    model = MarkerModel.build(sk, nominal)
    seen = []

    def spy(*args, chunk=None, **kw):
        seen.append(chunk)
        return fit(*args, chunk=chunk, **kw)

    monkeypatch.setattr(cal, "fit", spy)
    kw = dict(options=opts, n_frames=12, iterations=1, fit_scales=False)
    own = 64  # 12 frames x 5 passes = 60 rows
    shared = calibrate(model, p, chunk=cal.SHARED_SCAN_MAX * own, **kw)
    assert seen == [cal.SHARED_SCAN_MAX * own] * 3
    seen.clear()
    alone = calibrate(model, p, chunk=2 * cal.SHARED_SCAN_MAX * own, **kw)
    assert seen == [own] * 3
    np.testing.assert_allclose([m.offset for m in alone.markers],
                               [m.offset for m in shared.markers], rtol=0, atol=1e-4 * MM)  # fmt: skip
    # the default calibration (40 frames x 5 passes: a 256-row scan) shares the default chunk
    # of any trial however long (the padding rows are skipped: it costs a warm run nothing)
    assert SolverOptions().chunk <= cal.SHARED_SCAN_MAX * 256


def test_the_shared_jacobians_pieces_give_the_dense_products():
    # calibration's W = J^T B, V = B^T B and B^T r formed from B's structure (a general part and
    # each marker's own 3 x 3 block) are the dense products of the B it stands for
    import jax.numpy as jnp

    from ikfit._fit.schur_lm import SharedJacobian, shared_products

    rng = np.random.default_rng(0)
    k, m, n, d, extra = 3, 4, 5, 2, 4  # blocks, markers, block unknowns, general shared, rows
    rows = 3 * m + extra
    b = SharedJacobian(jnp.asarray(rng.normal(size=(k, 3 * m, d))),
                       jnp.asarray(rng.normal(size=(k, m, 3, 3))))  # fmt: skip
    j_b, r_b = jnp.asarray(rng.normal(size=(k, rows, n))), jnp.asarray(rng.normal(size=(k, rows)))
    # the (K, R, P) matrix it stands for, built entry by entry
    full = np.zeros((k, rows, d + 3 * m))
    full[:, : 3 * m, :d] = b.dense
    for i in range(m):
        full[:, 3 * i : 3 * i + 3, d + 3 * i : d + 3 * i + 3] = b.own[:, i]
    assert full.shape == (k, rows, d + 3 * m) and not full[:, 3 * m :].any()
    # marker 1's rows move with its own offset only (and the general columns)
    assert not full[:, 3:6, d : d + 3].any() and full[:, 3:6, d + 3 : d + 6].all()
    w, v, g = shared_products(j_b, b, r_b)
    np.testing.assert_allclose(w, np.einsum("kri,krp->kip", j_b, full), atol=1e-12)
    np.testing.assert_allclose(v, np.einsum("krp,krq->pq", full, full), atol=1e-12)
    np.testing.assert_allclose(g, np.einsum("krp,kr->p", full, r_b), atol=1e-12)
    step = rng.normal(size=d + 3 * m)
    np.testing.assert_allclose(b.times(jnp.asarray(step), rows), full @ step, atol=1e-12)


def test_the_schur_solver_finds_what_optimistixs_stock_solver_finds():
    # A small calibration-shaped problem: K frames, each turned about z and moved (4 unknowns),
    # M markers with one shared scale and an offset each, soft priors on the shared unknowns and
    # a row per frame that no shared unknown moves. The block-arrow solver's answer is the stock
    # Levenberg-Marquardt's on the flattened unknowns.
    import jax
    import jax.numpy as jnp
    import optimistix as optx

    from ikfit._fit.schur_lm import SchurLevenbergMarquardt, SharedJacobian

    rng = np.random.default_rng(1)
    k, m = 6, 4
    nominal = jnp.asarray(rng.normal(scale=0.2, size=(m, 3)))
    true_x = rng.normal(scale=[0.6, 0.3, 0.3, 0.3], size=(k, 4))
    true_delta = rng.normal(scale=0.02, size=(m, 3))

    def rz(t):
        c, s = jnp.cos(t), jnp.sin(t)
        return jnp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def markers(x, s, delta):
        return (rz(x[0]) @ (s * nominal + delta).T).T + x[1:]

    meas = jax.vmap(lambda x: markers(x, 1.05, true_delta))(jnp.asarray(true_x))
    meas = meas + rng.normal(scale=1e-3, size=meas.shape)

    def rows(x, p, target):  # a frame's rows: its markers', then one on its turn alone
        return jnp.concatenate([(markers(x, p[0], p[1:].reshape(m, 3)) - target).reshape(-1),
                                0.1 * x[:1]])  # fmt: skip

    def priors(p):
        return 0.1 * jnp.concatenate([p[:1] - 1.0, p[1:]])

    def fn(y, args):
        x, p = y
        r_b = jax.vmap(rows, (0, None, 0))(x, p, meas)
        j_b = jax.vmap(jax.jacfwd(rows), (0, None, 0))(x, p, meas)
        b = jax.vmap(jax.jacfwd(rows, argnums=1), (0, None, 0))(x, p, meas)  # (K, R, P)
        own = jnp.stack([b[:, 3 * i : 3 * i + 3, 1 + 3 * i : 4 + 3 * i] for i in range(m)], 1)
        shared = SharedJacobian(b[:, : 3 * m, :1], own)
        return (r_b, priors(p)), ((j_b, shared, jax.jacfwd(priors)(p)), None)

    y0 = (jnp.zeros((k, 4)), jnp.concatenate([jnp.ones(1), jnp.zeros(3 * m)]))
    ours = optx.least_squares(fn, SchurLevenbergMarquardt(atol=1e-9), y0, has_aux=True,
                              max_steps=200).value  # fmt: skip

    def flat(z, args):
        x, p = z[: 4 * k].reshape(k, 4), z[4 * k :]
        return jnp.concatenate([jax.vmap(rows, (0, None, 0))(x, p, meas).reshape(-1), priors(p)])

    stock = optx.least_squares(flat, optx.LevenbergMarquardt(rtol=1e-12, atol=1e-12),
                               jnp.concatenate([y0[0].reshape(-1), y0[1]]), max_steps=500).value  # fmt: skip
    np.testing.assert_allclose(ours[0].reshape(-1), stock[: 4 * k], atol=1e-6)
    np.testing.assert_allclose(ours[1], stock[4 * k :], atol=1e-6)
    # and a real problem: from markers ~0.3 off at the start to ~0.005 (the turns' zero and
    # the offsets trade off, as a joint angle's zero does: the priors pick the one answer)
    def marker_rms(y):
        r = jax.vmap(rows, (0, None, 0))(y[0], y[1], meas)[:, : 3 * m]
        return float(jnp.sqrt(jnp.mean(r**2)))

    assert marker_rms(y0) > 0.2 and marker_rms(ours) < 0.01  # the turns' own rows cost a little


def test_a_marker_placed_far_from_nominal_is_found_and_a_glitch_is_not_followed(legs):
    """Calibration's reweighting judges a sample by what of its residual the marker's offset
    cannot take up. A marker placed 60 mm from its nominal place is off by the same vector in
    every frame: that is placement, for calibration to find. Weighed by its whole distance (as
    before) it counted as an outlier and stayed where the nominal placed it (59.5 mm from the
    truth; as the gait2354 walk's acromia stayed 43-65 mm off), and a prior quadratic in its
    distance from nominal spread it over the pelvis' other markers. A marker with 80 mm
    glitches in 12 frames is not followed by its offset. The summary names the marker moved furthest."""
    sk, true, nominal, q, p = legs
    far = next(k for k, m in enumerate(true) if m.joint == "Hip")
    glitchy = [k for k, m in enumerate(true) if m.joint == "Left Shin"][1]
    d = np.array([1.0, -1.0, 0.5]) / 1.5
    nominal = list(nominal)
    nominal[far] = dataclasses.replace(true[far], offset=tuple(np.add(true[far].offset, 60 * MM * d)))
    p = p.copy()
    rng = np.random.default_rng(0)
    bad = rng.choice(len(p), 12, replace=False)
    p[bad, glitchy] += 80 * MM * rng.normal(size=(12, 3)) / np.sqrt(3)
    sub = calibrate(MarkerModel.build(sk, nominal), p, options=SolverOptions(lock=LOCK),
                    n_frames=30, fit_scales=False)  # fmt: skip
    assert set(bad) & set(sub.frames.tolist())  # glitched frames among those calibrated on
    off, tru = np.array([m.offset for m in sub.markers]), np.array([m.offset for m in true])
    err = np.linalg.norm(off - tru, axis=1) / MM
    # 16.9 mm now; 22.4 with the landmarks' prior quadratic at any distance (_huber_weights)
    assert err[far] < 20.0, err[far]
    assert err[glitchy] < 10.0, err[glitchy]  # 5.6 mm now, 6.5 before
    assert sub.rms_mm < 0.5 * sub.nominal_rms_mm
    # ... and the summary's subject line says how far calibration moved it
    assert sub.moved_mm[true[far].name] > 30.0
    said = sub.describe().split("landmarks placed furthest from the config's places: ")[1]
    assert said.startswith(f"{true[far].name} {sub.moved_mm[true[far].name]:.0f}"), said
