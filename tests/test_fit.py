"""The least-squares fitter against known truth, the paper's analytic solver and optimistix's
stock solvers."""

from __future__ import annotations

import dataclasses
import time
import types

import jax
import numpy as np
import pytest

import ikfit
import ikfit._fit.driver as lsq
from ikfit._config import preset_config
from ikfit._demo import demo_channels
from ikfit._fit.analytic import PAPER_MARKERS, solve_analytic
from ikfit._fit.channels import free_channels
from ikfit._fit.driver import fit
from ikfit._fit.options import SolverOptions
from ikfit._kinematics import MarkerModel, model_markers_batch
from ikfit._pipeline import Prepared, analytic_applies

# Plain least squares (no robust loss, the least velocity prior): the problem the analytic
# solver and optimistix's stock solvers solve, so their optima can be compared.
PLAIN = dict(robust="none", prior=1e-6)
# ... converged tightly in float64 (exact-recovery checks)
TIGHT = dict(dtype="float64", rtol=1e-12, atol=1e-9, tol_mm=1e-9, max_steps=40, **PLAIN)


@pytest.fixture(scope="module")
def paper():
    cfg = preset_config("paper")
    sk = cfg.skeleton
    model = MarkerModel.build(sk, list(cfg.markers))
    q = demo_channels(sk, n_frames=60)
    p = model_markers_batch(model, q)
    return cfg, sk, model, q, p


def test_paper_config_matches_the_analytic_solver_marker_set():
    assert tuple(preset_config("paper").markers) == PAPER_MARKERS


def test_noise_free_both_solvers_recover_the_generating_angles(paper):
    cfg, sk, model, q, p = paper
    h = sk.height()
    ana = solve_analytic(sk, model.names, p)
    det = np.flatnonzero(ana.determined)
    np.testing.assert_allclose(ana.frames[:, det], q[:, det], atol=1e-4)
    np.testing.assert_allclose(model_markers_batch(model, ana.frames), p, atol=1e-6 * h)

    opts = SolverOptions(lock=cfg.solver.lock, **TIGHT)
    res = fit(model, p, q_init=ana.frames[0], options=opts)
    free = free_channels(model, opts)
    assert res.converged.all()
    np.testing.assert_allclose(res.channels[:, free], q[:, free], atol=1e-4)
    np.testing.assert_allclose(res.model_markers, p, atol=1e-6 * h)
    # the fitter determines at least everything the analytic solver does
    assert set(det) <= set(free)


def test_from_a_rigid_alignment_without_the_analytic_start(paper):
    cfg, sk, model, q, p = paper
    opts = SolverOptions(lock=cfg.solver.lock, **TIGHT)
    res = fit(model, p, options=opts)  # frame 0 from a Kabsch alignment of the root
    assert res.converged.all()
    assert res.max_mm() < 1e-3


def test_with_2mm_noise_lsq_rms_is_at_most_the_analytic_rms_on_every_frame(paper):
    cfg, sk, model, q, p = paper
    rng = np.random.default_rng(7)
    mm = 1.0 / 25.4  # the paper skeleton is in inches
    noisy = p + rng.normal(scale=2.0 * mm, size=p.shape)
    ana = solve_analytic(sk, model.names, noisy)
    ana_p = model_markers_batch(MarkerModel.build(ana.skeleton, list(PAPER_MARKERS)), ana.frames)
    ana_rms = np.sqrt(np.mean(np.sum((ana_p - noisy) ** 2, axis=2), axis=1)) * 25.4
    res = fit(
        model,
        noisy,
        q_init=ana.frames[0],
        options=SolverOptions(lock=cfg.solver.lock, dtype="float64", **PLAIN),
    )
    lsq_rms = res.frame_rms_mm()
    assert res.converged.all()
    assert np.all(lsq_rms <= ana_rms + 1e-9), (lsq_rms - ana_rms).max()
    assert lsq_rms.mean() < 0.8 * ana_rms.mean()  # and markedly better on average


@pytest.mark.parametrize("solver", ["optx-lm", "gn", "dogleg"])
def test_stock_optimistix_solvers_reach_the_same_optimum(paper, solver):
    cfg, sk, model, q, p = paper
    rng = np.random.default_rng(3)
    noisy = p[:20] + rng.normal(scale=0.05, size=p[:20].shape)
    ours = fit(model, noisy, options=SolverOptions(lock=cfg.solver.lock, dtype="float64", **PLAIN))
    ref = fit(
        model,
        noisy,
        options=SolverOptions(lock=cfg.solver.lock, dtype="float64", solver=solver, max_steps=200,
                              **PLAIN),
    )
    assert ref.converged.all()
    np.testing.assert_allclose(ours.model_markers, ref.model_markers, atol=1e-3)
    np.testing.assert_allclose(ours.rms_mm(), ref.rms_mm(), rtol=1e-3)
    assert ours.steps[1:].mean() <= ref.steps[1:].mean()


def test_missing_markers_are_zero_weights_and_the_rest_still_fit(paper):
    cfg, sk, model, q, p = paper
    gappy = p.copy()
    gappy[10:20, 2] = np.nan  # LTHI gone for 10 frames
    gappy[30, :] = np.nan  # a frame with nothing at all
    # Plain least squares, float64, tolerances at 1e-9: the markers left are noise-free and
    # reachable, so the fit meets them but for the 1e-6 velocity prior's pull (~2e-5 mm here).
    opts = SolverOptions(lock=cfg.solver.lock, **TIGHT)
    res = fit(model, gappy, options=opts)
    assert np.isfinite(res.channels).all()
    assert np.isnan(res.residual_mm[10:20, 2]).all() and np.isnan(res.residual_mm[30]).all()
    ok = np.isfinite(res.residual_mm)
    assert res.residual_mm[ok].max() < 1e-4  # mm
    # the empty frame's pose is the midpoint of its neighbours' (not fitted: nothing to fit),
    # nearer the truth than the previous frame's pose held
    np.testing.assert_allclose(res.channels[30], (res.channels[29] + res.channels[31]) / 2,
                               atol=1e-9)  # fmt: skip
    f = res.free
    near, held = np.abs(res.channels[30, f] - q[30, f]), np.abs(res.channels[29, f] - q[30, f])
    assert near.max() < 0.5 * held.max()


def test_float32_default_is_accurate_to_well_under_a_millimetre(paper):
    cfg, sk, model, q, p = paper
    res = fit(model, p, options=SolverOptions(lock=cfg.solver.lock, **PLAIN))
    assert res.channels.dtype == np.float32  # held in the scan's precision, not widened
    assert res.max_mm() < 0.01
    # The default (robust loss, velocity prior 0.03 toward the previous frame) lags fast
    # channels a little on clean data (the pull grows with the motion between frames): its cost
    # in marker RMS stays a small fraction of the millimetre or more of noise real markers have.
    default = fit(model, p, options=SolverOptions(lock=cfg.solver.lock))
    assert default.converged.all()
    assert default.rms_mm() < 0.25 and default.max_mm() < 1.0  # 0.16 and 0.58 mm when written


def test_analytic_applies_only_to_the_paper_marker_set(paper):
    cfg, sk, model, q, p = paper
    prep = Prepared(model, p, np.ones(10), (), (), 60.0, "y")
    assert analytic_applies(prep)
    fewer = MarkerModel.build(sk, list(cfg.markers)[:9])
    assert not analytic_applies(Prepared(fewer, p[:, :9], np.ones(9), (), (), 60.0, "y"))


def test_locked_channels_stay_at_rest_and_unobserved_ones_at_the_start(paper):
    cfg, sk, model, q, p = paper
    q0 = sk.zero_frame()
    q0[sk.channel_index("Left Forearm", "Zrotation")] = 33.0  # no marker below the forearm
    res = fit(model, p[:5], q_init=q0, options=SolverOptions(lock=cfg.solver.lock))
    assert np.all(res.channels[:, sk.channel_index("Hip", "Xrotation")] == 0.0)
    assert np.all(res.channels[:, sk.channel_index("Left Forearm", "Zrotation")] == 33.0)


def test_frames_that_do_not_converge_are_retried_from_a_fresh_start(paper):
    cfg, sk, model, q, p = paper
    rng = np.random.default_rng(11)
    noisy = p + rng.normal(scale=0.05, size=p.shape)
    starved = SolverOptions(lock=cfg.solver.lock, max_steps=1, first_max_steps=60, retries=0,
                            **PLAIN)
    first = fit(model, noisy, options=starved)
    assert (~first.converged).sum() > 10  # one step a frame is not enough to meet the tolerance
    again = fit(model, noisy, options=dataclasses.replace(starved, retries=5))
    retried = again.retried
    assert len(retried) == 5 and list(retried) == list(np.flatnonzero(~first.converged)[:5])
    assert again.converged[retried].all()
    assert np.all(again.frame_rms_mm()[retried] <= first.frame_rms_mm()[retried] + 1e-9)


def test_a_retried_frame_is_written_as_the_frames_around_it(paper, monkeypatch):
    """A retry starts from the rest pose and may land on a joint's other Euler triple (the same
    rotation: (a + 180, 180 - b, c + 180)); the fit writes it as the frames around it have it.
    Here every retry's answer is handed back in that other triple: the fit's retried frames
    must come out as the frame before them, the same rotations (the same markers)."""
    cfg, sk, model, q, p = paper
    rng = np.random.default_rng(11)
    noisy = p + rng.normal(scale=0.05, size=p.shape)
    opts = SolverOptions(lock=cfg.solver.lock, max_steps=1, first_max_steps=60, retries=5,
                         **PLAIN)  # fmt: skip
    free = set(free_channels(model, opts).tolist())
    joints = [[int(sk.channel_start[j]) + k for k in range(3)] for j, ch in enumerate(sk.channels)
              if len(ch) == 3 and all(c.endswith("rotation") for c in ch)
              and all(int(sk.channel_start[j]) + k in free for k in range(3))]  # fmt: skip
    assert joints  # the paper's hips and shoulders
    calls = []
    chunk_call = lsq._fit_chunk

    def other_triple(*args):
        last, qs, *rest = chunk_call(*args)
        calls.append(qs.shape[0])
        if len(calls) == 1:  # the trial's scan; the calls after it are the retries
            return (last, qs, *rest)
        qs = np.array(qs)
        for a, b, c in joints:
            qs[:, a], qs[:, b], qs[:, c] = qs[:, a] + 180.0, 180.0 - qs[:, b], qs[:, c] + 180.0
        return (last, qs, *rest)

    monkeypatch.setattr(lsq, "_fit_chunk", other_triple)
    res = fit(model, noisy, options=opts)
    retried = np.asarray(res.retried)
    assert len(calls) == 1 + len(retried) and len(retried) == 5 and res.converged[retried].all()
    jump = np.abs(res.channels[retried] - res.channels[retried - 1])
    assert jump.max() < 30.0  # without the rewrite: ~180 degrees
    np.testing.assert_allclose(model_markers_batch(model, res.channels[retried]),
                               res.model_markers[retried], atol=1e-4 * sk.height())  # fmt: skip


def _cmu_layout(data_dir, layout, frames, rng, offset_scale):
    """The CMU body as ``layout`` lays it out (plain, six channels a joint, its root 30 m away)
    with 2 markers a joint ``offset_scale`` (cm, normal) off it: (model, the first ``frames``
    of its motion)."""
    from ikfit._synth_layouts import with_dummy_root, with_position_channels

    bvh = ikfit.read_bvh(data_dir / "bvh" / "cmu_131_01.bvh", unit="cm")
    sk, q = bvh.skeleton, bvh.motion[:frames].copy()
    if layout == "six channels a joint":
        sk, q = with_position_channels(sk, q)
    if layout == "root far away":
        sk, q = with_dummy_root(sk, q, (3000.0, 0.0, -2000.0))
    markers = [ikfit.Marker(f"{j}_{k}", j, tuple(rng.normal(scale=offset_scale, size=3)))
               for j in sk.joint_names for k in range(2)]  # fmt: skip
    return MarkerModel.build(sk, markers), q


@pytest.mark.parametrize("layout", ["plain", "six channels a joint", "root far away"])
def test_tree_normal_equations_are_the_dense_products(data_dir, layout):
    """J^T J and J^T r formed from the tree's structure (what ikfit's solver takes on a large
    marker set) against the dense product of ``marker_jacobian`` (itself checked against
    ``jax.jacfwd``): the CMU body, 2 markers a joint, some markers missing, joint limits
    crossed, two joints held to hinges (their rows' Jacobian: ``axis_rows``, checked against
    ``jax.jacfwd`` in test_calibrate), position channels on every joint, the figure 30 m from
    the origin."""
    from ikfit._fit.driver import _setup
    from ikfit._fit.problem import _residual_and_jacobian, _residual_and_normal, _tree_layout

    rng = np.random.default_rng(3)
    model, q = _cmu_layout(data_dir, layout, 5, rng, offset_scale=1.0)
    markers = model.markers()
    p = model_markers_batch(model, q) + rng.normal(scale=0.05, size=(5, len(markers), 3))
    limits = {"LeftKnee": {"Xrotation": (0.0, 5.0)}, "RightHip": {"Zrotation": (-5.0, 5.0)}}
    hinge = (("RightKnee", (0.3, 0.1, 1.0)), ("LeftAnkle", (1.0, 0.0, 0.2)))  # two axes' rows
    s = _setup(model, p, None, None, SolverOptions(hinge=hinge), limits)
    lay = _tree_layout(s.problem)
    assert lay is not None and lay.cheaper  # a large marker set: the tree's form is used
    cast = lsq.to_device(s.dtype)
    y = q[2][s.free] + rng.normal(scale=10.0, size=s.free.size)
    w = s.w_sqrt * (rng.uniform(size=len(markers)) > 0.15)  # some markers missing
    args = (s.problem, cast(s.base), cast(p[2]), cast(w))
    r_dense, (jac, _) = jax.jit(_residual_and_jacobian)(cast(y), args)
    r_tree, (ne, _) = jax.jit(_residual_and_normal)(cast(y), args)
    jac, r_dense = np.asarray(jac, float), np.asarray(r_dense, float)
    assert np.abs(jac[-6 - s.free.size:-6]).max() > 0  # a limit is crossed: its rows count
    assert np.abs(r_dense[-6:]).max() > 0  # both joints are off their hinges' axes
    np.testing.assert_array_equal(np.asarray(r_tree), np.asarray(r_dense, np.float32))
    normal, grad = jac.T @ jac, jac.T @ r_dense
    np.testing.assert_allclose(ne.matrix, normal, atol=3e-5 * np.abs(normal).max())
    np.testing.assert_allclose(ne.grad, grad, atol=3e-5 * np.abs(grad).max())


@pytest.mark.parametrize("layout", ["plain", "six channels a joint", "root far away"])
def test_a_linearisations_gradient_for_new_markers_is_a_fresh_evaluations(data_dir, layout):
    """The next frame's warm start applies the last solve's J^T to the new frame's markers
    without forward kinematics (``marker_gradient`` on the solve's ``Linearisation``): against
    the gradient a fresh evaluation at the same pose gives with the new markers and weights
    (fewer markers than before, limits crossed, a hinge), the CMU body in three layouts."""
    from ikfit._fit.driver import _setup
    from ikfit._fit.problem import _residual_and_normal, marker_gradient

    rng = np.random.default_rng(4)
    model, q = _cmu_layout(data_dir, layout, 5, rng, offset_scale=1.0)
    limits = {"LeftKnee": {"Xrotation": (0.0, 5.0)}, "RightHip": {"Zrotation": (-5.0, 5.0)}}
    n = len(model.markers())
    p = model_markers_batch(model, q) + rng.normal(scale=0.05, size=(5, n, 3))
    s = _setup(model, p, None, None, SolverOptions(hinge=(("RightKnee", (0.3, 0.1, 1.0)),)),
               limits)  # fmt: skip
    cast = lsq.to_device("float64")
    y = cast(q[2][s.free] + rng.normal(scale=10.0, size=s.free.size))
    w_then = s.w_sqrt * (rng.uniform(size=n) > 0.1)
    w_now = w_then * (rng.uniform(size=n) > 0.2) * rng.uniform(0.5, 1.0, size=n)
    base = cast(s.base)
    _, (_, lin) = _residual_and_normal(y, (s.problem, base, cast(p[2]), cast(w_then)))
    _, (fresh, _) = _residual_and_normal(y, (s.problem, base, cast(p[3]), cast(w_now)))
    predicted = marker_gradient(s.problem, lin, cast(p[3]), cast(w_now**2))
    assert np.abs(np.asarray(lin.other)).max() > 0  # the limits' and the hinge's rows count
    np.testing.assert_allclose(predicted, fresh.grad, rtol=1e-9,
                               atol=1e-9 * np.abs(fresh.grad).max())  # fmt: skip


def test_the_warm_start_step_is_not_taken_where_it_cannot_be_trusted(data_dir):
    """A frame starts from the Gauss-Newton step on the previous frame's normal equations only
    where those hold it: not after a solve that did not converge, not where a marker weighs
    more than it did then (it reappeared), not where the held channels differ from then (their
    prior is in the factor), not on a frame that is no sequel (fresh, another pass, a given
    start), and not where the step would move a channel by JUMP or more (a jump in the data).
    Elsewhere it is that step, from the factor the previous solve left (numpy's solve of the
    same damped normal equations), and the new frame's answer to first order."""
    from ikfit._fit.driver import _setup
    from ikfit._fit.problem import _residual_and_normal, marker_gradient
    from ikfit._fit.scan import JUMP, _predicted

    rng = np.random.default_rng(2)
    model, q = _cmu_layout(data_dir, "plain", 12, rng, offset_scale=5.0)
    p = model_markers_batch(model, q)
    s = _setup(model, p, None, None, SolverOptions(**PLAIN), None)
    cast = lsq.to_device(s.dtype)
    y_prev, w = cast(q[10][s.free]), cast(s.w_sqrt)
    _, (ne, lin) = _residual_and_normal(y_prev, (s.problem, cast(s.base), cast(p[10]), w))
    solver, held = s.solver, cast(np.zeros(s.free.size))
    prior = solver.prior + held
    factor = solver._factor(y_prev, prior, ne.matrix, solver.damping0)
    warm = (factor, lin, w**2, held, np.array(True))
    start = y_prev + 0.5  # what the frame starts from without the step

    def predicted(warm, meas, sequel=True, now=held):
        return np.asarray(_predicted(solver, s.problem, warm, y_prev, start, cast(meas), w,
                                     now, np.array(sequel)))  # fmt: skip

    y1, truth = predicted(warm, p[11]), q[11][s.free]
    lhs = np.asarray(ne.matrix, float) + np.diag((solver.damping0 + np.asarray(prior, float))
                                                 * np.asarray(solver._d(y_prev), float))  # fmt: skip
    grad = np.asarray(marker_gradient(s.problem, lin, cast(p[11]), w**2), float)
    np.testing.assert_allclose(y1, np.asarray(y_prev, float) - np.linalg.solve(lhs, grad),
                               atol=1e-3)  # fmt: skip
    assert np.abs(y1 - truth).max() < 0.2 * np.abs(np.asarray(y_prev) - truth).max()
    assert np.array_equal(predicted((*warm[:4], np.array(False)), p[11]), start)
    gone = np.asarray(w).copy()
    gone[3] = 0.0
    assert np.array_equal(predicted((*warm[:2], cast(gone) ** 2, *warm[3:]), p[11]), start)
    assert np.array_equal(predicted(warm, p[11], now=held.at[0].set(100.0)), start)
    assert np.array_equal(predicted(warm, p[11], sequel=False), start)
    assert model.skeleton.unit == "cm" and 100.0 > JUMP
    assert np.array_equal(predicted(warm, p[11] + [100.0, 0.0, 0.0]), start)  # 1 m on: a jump


def test_frames_in_sequence_start_from_the_last_frames_normal_equations_in_fewer_steps(
        data_dir):  # fmt: skip
    """The predicted warm start (``SolverOptions.predict``, the default) against the
    extrapolated one it replaces, on the CMU body (62 markers, 1 mm noise, 120 Hz): the same
    answers -- every frame converged, joint centres within 0.5 mm of each other and the
    frames' marker RMS within 0.02 mm -- in at most two thirds of the steps."""
    from ikfit._metrics import joint_positions

    rng = np.random.default_rng(1)
    model, q = _cmu_layout(data_dir, "plain", 150, rng, offset_scale=5.0)
    p = model_markers_batch(model, q)
    p = p + rng.normal(scale=0.1, size=p.shape)
    fits = {pred: fit(model, p, options=SolverOptions(predict=pred, **PLAIN))
            for pred in (False, True)}  # fmt: skip
    for r in fits.values():
        assert r.converged.all()
    joints = [joint_positions(model.skeleton, r.channels) for r in fits.values()]
    assert np.linalg.norm(joints[1] - joints[0], axis=2).max() < 0.05  # cm
    assert np.abs(fits[True].frame_rms_mm() - fits[False].frame_rms_mm()).max() < 0.02
    assert fits[True].steps[1:].mean() <= 2 / 3 * fits[False].steps[1:].mean()


@pytest.mark.parametrize("layout", ["plain", "six channels a joint", "root far away"])
def test_channel_leverage_is_the_squared_motion_of_each_marker_per_channel(data_dir, layout):
    """The leverage the fit holds poorly seen channels by (numpy, the Jacobian's closed form)
    against central differences of the whole-motion FK: each channel stepped by 1e-4 degree
    (or unit), the squared motion of every marker per degree; markers a channel cannot move
    read 0."""
    from ikfit._fit.channels import channel_leverage

    rng = np.random.default_rng(5)
    model, q = _cmu_layout(data_dir, layout, 3, rng, offset_scale=5.0)
    sk, markers = model.skeleton, model.markers()
    free = np.arange(sk.n_channels)[1::3]
    pose = q[1] + rng.normal(scale=15.0, size=sk.n_channels)
    h = 1e-4
    step = np.zeros((free.size, sk.n_channels))
    step[np.arange(free.size), free] = h
    plus = model_markers_batch(model, pose + step)  # (K, M, 3)
    minus = model_markers_batch(model, pose - step)
    truth = (np.sum((plus - minus) ** 2, axis=2) / (2 * h) ** 2).T  # (M, K)
    lever = channel_leverage(model, pose, free)
    assert lever.shape == (len(markers), free.size)
    np.testing.assert_allclose(lever, truth, rtol=1e-5, atol=1e-9 * truth.max())
    assert (lever[~model.channel_mask()[:, free]] == 0).all()


def test_compile_seconds_are_the_programs_making_not_the_first_chunks_run(paper, monkeypatch):
    """A fit whose program this process has not made yet reports the tracing, lowering and
    compiling it did, less than the first chunk's whole call; a repeat fit reports none,
    though its first chunk still runs. (The release of compiled programs in a crowded process
    is held off: a long test worker past its share of memory maps dropped them at every fit's
    start, and the repeat compiled again, 4.4-12.8 s, in `.ci/run` on 2026-12-24; a release now
    waits for the count to grow again, but one could still fall between the two fits.)"""
    monkeypatch.setattr(lsq, "release_compiled_if_crowded", lambda: False)
    cfg, sk, model, q, p = paper
    opts = SolverOptions(lock=cfg.solver.lock, robust="none", max_steps=7, chunk=32)  # a new program
    t0 = time.perf_counter()
    first = fit(model, p, q_init=q[0], options=opts)
    elapsed = time.perf_counter() - t0
    again = fit(model, p, q_init=q[0], options=opts)
    assert 0.05 < first.compile_seconds < elapsed
    assert again.compile_seconds == 0.0 and again.seconds > 0.0
    np.testing.assert_array_equal(again.channels, first.channels)


def test_frames_per_second_after_compilation_only_where_later_chunks_ran(paper, monkeypatch):
    """Counted, not timed: on a clock that advances one second per call of the compiled chunk
    (and stands still otherwise), steady_fps is the frames of the later chunks over their
    calls."""
    cfg, sk, model, q, p = paper
    clock = [0.0]
    chunk_call = lsq._fit_chunk

    def one_second_a_chunk(*args):
        out = jax.block_until_ready(chunk_call(*args))
        clock[0] += 1.0
        return out

    monkeypatch.setattr(lsq, "_fit_chunk", one_second_a_chunk)
    monkeypatch.setattr(lsq, "time", types.SimpleNamespace(perf_counter=lambda: clock[0],
                                                           time=time.time))  # fmt: skip
    # Frame 0 starts at the truth, so no frame needs a retry (a retry is another chunk call).
    opts = SolverOptions(lock=cfg.solver.lock, robust="none", prior=1e-6, max_steps=30,
                         first_max_steps=300)  # fmt: skip
    one = fit(model, p, q_init=q[0], options=opts)  # 60 frames: one chunk
    assert one.steady_fps is None and one.seconds == 1.0
    many = fit(model, p, q_init=q[0], options=dataclasses.replace(opts, chunk=16))
    # Frame 0 goes through the scan first_max_steps / max_steps = 10 times: 69 scan rows, chunks
    # of 16, 16, 16, 16 and 5; the four after the first carry 53 of the 60 frames.
    assert many.seconds == 5.0
    assert many.steady_fps == 53 / 4
    np.testing.assert_allclose(many.channels, one.channels, atol=1e-3)  # chunking changes nothing


def test_a_hinge_holds_its_joint_to_the_axis_and_finds_the_truths_angle():
    """gait2354's ankles turn about OpenSim's oblique ankle axis (``[solver.hinge]``). A walk-like
    motion whose talus turns about that axis only (the truth, its Euler channels from scipy's
    rotations), markers with 2 mm noise: fitted with the hinge, every frame's talus rotation
    stays on the axis and its angle about it is the truth's; without the hinge the noise turns
    it off the axis. Rotations compared by scipy, not through ikfit's Euler code."""
    rotation = pytest.importorskip("scipy.spatial.transform").Rotation
    cfg = preset_config("gait2354")
    sk = cfg.skeleton
    axis = np.array(dict(cfg.solver.hinge)["talus_r"])
    assert axis[2] > 0.97  # the preset's own axis, OpenSim's, near Z
    n = 60
    t = np.linspace(0, 2 * np.pi, n)
    q = np.tile(sk.zero_frame(), (n, 1))
    q[:, sk.channel_index("pelvis", "Xposition")] = np.linspace(0, 800, n)
    for side, phase in (("r", 0.0), ("l", np.pi)):
        q[:, sk.channel_index(f"femur_{side}", "Zrotation")] = 20 * np.sin(t + phase)
        q[:, sk.channel_index(f"tibia_{side}", "Zrotation")] = -30 - 25 * np.sin(t + phase)
    theta = 15 * np.sin(2 * t) - 5  # the right ankle's angle about its axis, degrees
    rot = [sk.channel_index("talus_r", c) for c in ("Zrotation", "Xrotation", "Yrotation")]
    # BVH "Zrotation Xrotation Yrotation": R = Rz Rx Ry, scipy's intrinsic "ZXY"
    q[:, rot] = rotation.from_rotvec(np.radians(theta)[:, None] * axis).as_euler("ZXY", True)
    model = MarkerModel.build(sk, list(cfg.markers))
    p = model_markers_batch(model, q)
    p = p + np.random.default_rng(0).normal(scale=2.0, size=p.shape)
    weights = [m.weight for m in cfg.markers]

    def talus(options):
        """Each frame's talus turn: (angle about the axis, degrees off it), where it turns > 2."""
        res = fit(model, p, weights=weights, options=options, limits=cfg.limits)
        assert res.converged.all()
        v = rotation.from_euler("ZXY", res.channels[:, rot].astype(float), True).as_rotvec(True)
        along = v @ axis
        off = np.degrees(np.arcsin(np.clip(
            np.linalg.norm(np.cross(v, axis), axis=1) / np.linalg.norm(v, axis=1), 0, 1)))
        return along, off[np.linalg.norm(v, axis=1) > 2.0]

    plain = cfg.solver.plain()
    found, off = talus(plain)
    assert np.sqrt(np.mean((found - theta) ** 2)) < 1.0  # measured 0.55
    assert off.max() < 0.5  # measured 0.02
    _, off_free = talus(dataclasses.replace(plain, hinge=()))
    assert off_free.max() > 5 * off.max()  # the rows are what holds it (measured 42 deg)


def test_a_hinged_problem_is_one_program_for_every_figure_size():
    """The hinges' weight follows the figure's height, which calibration changes: it is an
    array of the problem, not part of its static structure, so a calibrated trial's fit runs
    the compiled scan of its calibration's poses (when it was static, every calibrated gait2354
    run made a second scan program: +0.4 s of a warm run)."""
    cfg = preset_config("gait2354")
    sk = cfg.skeleton
    taller = sk.with_offsets(sk.offsets * 1.1)
    p = np.zeros((4, len(cfg.markers), 3))
    problems = [lsq._setup(MarkerModel.build(s, list(cfg.markers)), p, None, None, cfg.solver,
                           cfg.limits).problem for s in (sk, taller)]  # fmt: skip
    assert problems[0].hinges and float(problems[1].hinge_k) > float(problems[0].hinge_k)
    assert jax.tree_util.tree_structure(problems[0]) == jax.tree_util.tree_structure(problems[1])
