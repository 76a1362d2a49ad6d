"""Fitting speed: ikfit's scan vs optimistix's stock LM vs scipy.optimize.least_squares frame by frame.

    python benchmarks/bench_fit.py [--frames 2000] [--baseline-frames 200] [--parts]
    python benchmarks/bench_fit.py --warm-start [--frames 8192] [--rounds 3]

(a) the demo: the paper skeleton, its 10 markers, 300 frames; (b) full body: the real CMU skeleton
(31 joints, scaled from CMU's 5.64 cm unit to cm) with 2 markers per joint (62 markers, offsets
~5 cm), driven by the real CMU motion (tiled past its 994 frames), 1 mm noise. Frames/s after
compilation; compile = the first call's extra time. All in one process, float32 for ikfit (its
default), float64 for scipy. ikfit's solver is plain least squares (no robust loss, prior 1e-6),
as the two baselines are.

The baselines fit only the first ``--baseline-frames`` frames, so every RMS column is over those
frames, pooled the same way: the root mean square of every marker's distance over them.

``--warm-start``: the predicted warm start (the default) against the extrapolated one, steady
frames/s alternated in one process, plain and robust.

``--parts``: where the full body's time goes instead -- microseconds per frame of the fit with at
most 1 step a frame and with its default steps (the difference over the extra steps is one
step's cost, the rest is each frame's fixed cost: its first evaluation and optimality test, the
warm start, the scan), and microseconds per call of the pieces of a step, each run 2,000 times
in one compiled loop: forward kinematics to the markers, the same with the normal equations
formed from the tree's structure (what the fit evaluates on a large marker set), with the dense
Jacobian instead, the dense normal equations (J^T J, J^T r) of a Jacobian of that shape, and
lineax's Cholesky solve.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import ikfit
from ikfit._demo import demo_channels
from ikfit._fit.channels import free_channels, locked_channels
from ikfit._fit.driver import _setup, fit
from ikfit._fit.options import SolverOptions
from ikfit._fit.problem import _residual_and_normal
from ikfit._fit.scan import rigid_root_guess
from ikfit._kinematics import (
    MarkerModel,
    forward_kinematics,
    marker_jacobian,
    marker_positions,
    model_markers_batch,
)

ROOT = Path(__file__).resolve().parents[1]


def demo_problem(frames):
    cfg = ikfit.preset_config("paper")
    model = MarkerModel.build(cfg.skeleton, list(cfg.markers))
    q = demo_channels(cfg.skeleton, n_frames=frames)
    p = model_markers_batch(model, q)
    rng = np.random.default_rng(0)
    return model, p + rng.normal(scale=0.5 / 25.4, size=p.shape), q, cfg.solver.lock


def cmu_problem(frames):
    path = Path(os.environ.get("IKFIT_SHARED_DATA", ROOT.parent / "shared" / "data"))
    bvh = ikfit.read_bvh(path / "bvh" / "cmu_131_01.bvh", unit="cm")
    # CMU's length unit is about 5.64 cm: scale offsets and root positions into real centimetres
    unit_cm = 5.64
    sk = bvh.skeleton.with_offsets(bvh.skeleton.offsets * unit_cm)
    pos_cols = [i for i, (_, c) in enumerate(sk.channel_labels()) if c.endswith("position")]
    rng = np.random.default_rng(1)
    markers = []
    for j in sk.joint_names:
        for k in range(2):
            markers.append(ikfit.Marker(f"{j}_{k}", j, tuple(rng.normal(scale=5.0, size=3))))
    model = MarkerModel.build(sk, markers)
    idx = np.arange(frames) % bvh.n_frames
    q = bvh.motion[idx].copy()
    q[:, pos_cols] *= unit_cm
    p = model_markers_batch(model, q)
    return model, p + rng.normal(scale=0.1, size=p.shape), q, ()  # 1 mm noise


def pooled_rms(distances) -> float:
    """Root mean square of marker distances (any shape), NaN (missing) left out."""
    d = np.asarray(distances, dtype=float)
    return float(np.sqrt(np.nanmean(d**2)))


def time_ikfit(model, p, lock, solver="lm", max_steps=30):
    opts = SolverOptions(lock=lock, solver=solver, max_steps=max_steps, robust="none", prior=1e-6)
    t0 = time.perf_counter()
    fit(model, p, options=opts)
    t_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = fit(model, p, options=opts)
    t_run = time.perf_counter() - t0
    return res, t_run, max(t_first - t_run, 0.0)


def time_scipy(model, p, lock, frames):
    from scipy.optimize import least_squares

    free = free_channels(model, SolverOptions(lock=lock))
    base = np.asarray(rigid_root_guess(model, p[0], np.isfinite(p[0]).all(1)))
    held = locked_channels(model, SolverOptions(lock=lock))
    base[held] = model.skeleton.zero_frame()[held]  # as ikfit holds them
    mask = model.channel_mask()

    @jax.jit
    def res_jac(y, base, meas):
        q = base.at[free].set(y)
        pose = forward_kinematics(model.skeleton, q)
        pm = marker_positions(model, pose)
        j = marker_jacobian(model, pose, pm, mask=mask, channels=free)
        return (pm - meas).reshape(-1), j.reshape(-1, free.size)

    y = base[free]
    res_jac(jnp.asarray(y), jnp.asarray(base), jnp.asarray(p[0]))  # compile outside the timing
    t0 = time.perf_counter()
    dist = []
    for f in range(frames):
        meas = jnp.asarray(p[f])

        def fun(yy, meas=meas):
            return np.asarray(res_jac(jnp.asarray(yy), jnp.asarray(base), meas)[0])

        def jac(yy, meas=meas):
            return np.asarray(res_jac(jnp.asarray(yy), jnp.asarray(base), meas)[1])

        sol = least_squares(fun, y, jac=jac, method="lm" if f else "trf", xtol=1e-8)
        y = sol.x
        dist.append(np.linalg.norm(sol.fun.reshape(-1, 3), axis=1))
    return (time.perf_counter() - t0), pooled_rms(dist)


def _loop_us(body, y, n=2000) -> float:
    """Microseconds per call of ``body`` (y -> y), ``n`` calls in one compiled fori_loop."""
    f = jax.jit(lambda y: jax.lax.fori_loop(0, n, lambda i, y: body(y), y))
    f(y).block_until_ready()
    t0 = time.perf_counter()
    f(y).block_until_ready()
    return (time.perf_counter() - t0) / n * 1e6


def parts(frames: int) -> None:
    import lineax as lx

    model, p, q, lock = cmu_problem(frames)
    free = free_channels(model, SolverOptions(lock=lock))
    print(f"command: python benchmarks/bench_fit.py --parts --frames {frames}")
    print(f"full body: {len(model.names)} markers, {free.size} free channels, float32\n")
    print("| fit | us/frame | steps/frame | RMS mm |")
    print("|---|---|---|---|")
    for steps in (1, 30):
        opts = SolverOptions(lock=lock, max_steps=steps, robust="none", prior=1e-6, retries=0)
        fit(model, p, options=opts)
        t0 = time.perf_counter()
        res = fit(model, p, options=opts)
        us = (time.perf_counter() - t0) / frames * 1e6
        print(f"| max_steps {steps} | {us:.0f} | {res.steps.mean():.2f} | {res.rms_mm():.3f} |")
    f32 = jnp.float32
    m32 = jax.tree_util.tree_map(
        lambda a: jnp.asarray(a, f32) if isinstance(a, np.ndarray) and a.dtype == float else a,
        model,
    )
    base, meas = jnp.asarray(q[0], f32), jnp.asarray(p[0], f32)
    mask = model.channel_mask()

    def markers(y):
        return marker_positions(m32, forward_kinematics(m32.skeleton, base.at[free].set(y)))

    def with_jacobian(y):
        pose = forward_kinematics(m32.skeleton, base.at[free].set(y))
        pm = marker_positions(m32, pose)
        jac = marker_jacobian(m32, pose, pm, mask=mask, channels=free)
        return (pm - meas).reshape(-1), jac.reshape(-1, free.size)

    y0 = base[free]
    r0, j0 = with_jacobian(y0)
    normal = j0.T @ j0 + jnp.eye(free.size, dtype=f32)

    def solve(y):
        op = lx.MatrixLinearOperator(normal + jnp.diag(1e-6 * y), lx.positive_semidefinite_tag)
        return y + 1e-6 * lx.linear_solve(op, y, lx.Cholesky(), throw=False).value

    s = _setup(model, p, None, None, SolverOptions(lock=lock), None)
    tree_args = (s.problem, jnp.asarray(s.base, f32), meas, jnp.asarray(s.w_sqrt, f32))

    def tree(y):
        _, (ne, _) = _residual_and_normal(y, tree_args)
        return y + 1e-6 * (ne.matrix @ y + ne.grad)

    rows = [
        ("forward kinematics, markers", lambda y: y + 1e-6 * markers(y).reshape(-1)[: y.size]),
        ("... and the normal equations from the tree (the fit's)", tree),
        ("... and the dense Jacobian", lambda y: y + 1e-6 * (with_jacobian(y)[1].sum(0))),
        (f"dense J^T J and J^T r, J {j0.shape[0]} x {j0.shape[1]}",
         lambda y: y + 1e-6 * ((j0 + y).T @ (j0 + y) @ y + (j0 + y).T @ r0)),
        (f"Cholesky solve, {free.size} x {free.size} (lineax)", solve),
    ]  # fmt: skip
    print("\n| piece of a step | us per call |")
    print("|---|---|")
    for name, body in rows:
        print(f"| {name} | {_loop_us(body, y0):.1f} |")


def warm_starts(frames: int, rounds: int) -> None:
    """Each frame's warm start, the Gauss-Newton step on the last frame's normal equations (the
    default) against the constant-velocity extrapolation it replaced (``predict=False``), in
    one process, alternated ``rounds`` times: steady frames/s (the chunks after the first),
    steps a frame, marker RMS; plain least squares and the default robust fit."""
    print(f"command: python benchmarks/bench_fit.py --warm-start --frames {frames} "
          f"--rounds {rounds}")  # fmt: skip
    print("| problem | fit | warm start | steady frames/s (each round) | steps/frame | RMS mm |")
    print("|---|---|---|---|---|---|")
    chunk = max(frames // 4, 1)  # three steady chunks
    for name, make in (("paper walk, 10 markers", demo_problem),
                       ("full body, 62 markers", cmu_problem)):  # fmt: skip
        model, p, _, lock = make(frames)
        for kind, extra in (("plain least squares", dict(robust="none", prior=1e-6)),
                            ("default (robust)", {})):  # fmt: skip
            fps, res = {}, {}
            for r in range(rounds + 1):
                for predict in (True, False):
                    opts = SolverOptions(lock=lock, predict=predict, chunk=chunk, **extra)
                    out = fit(model, p, options=opts, rate=120.0)
                    if r:  # round 0 compiles
                        fps.setdefault(predict, []).append(out.steady_fps)
                    res[predict] = out
            for predict in (True, False):
                out = res[predict]
                print(f"| {name} | {kind} | {'predicted' if predict else 'extrapolated'} | "
                      f"{' '.join(f'{x:,.0f}' for x in fps[predict])} | "
                      f"{out.steps[1:].mean():.2f} | {out.rms_mm():.3f} |")  # fmt: skip
            ratio = np.median(fps[True]) / np.median(fps[False])
            print(f"| {name} | {kind} | predicted / extrapolated (medians) | {ratio:.2f}x | | |")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--baseline-frames", type=int, default=200)
    ap.add_argument("--parts", action="store_true", help="where the full body's time goes")
    ap.add_argument("--warm-start", action="store_true",
                    help="the predicted warm start against the extrapolated one")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    print(
        f"machine: {platform.machine()} {os.cpu_count()} cores, python {sys.version.split()[0]}, "
        f"jax {jax.__version__}, {jax.devices()[0].platform}"
    )
    if args.parts:
        parts(args.frames)
        return
    if args.warm_start:
        warm_starts(args.frames, args.rounds)
        return
    rows = []
    for name, make, unit_mm, n in (
        ("demo (paper, 10 markers), 300 frames", demo_problem, 25.4, 300),
        ("paper walk, 10 markers, long", demo_problem, 25.4, args.frames),
        ("full body (CMU 31 joints, 62 markers)", cmu_problem, 10.0, args.frames),
    ):
        model, p, q, lock = make(n)
        free = free_channels(model, SolverOptions(lock=lock)).size
        res, t_run, t_comp = time_ikfit(model, p, lock)
        stock, s_run, s_comp = time_ikfit(
            model, p[: args.baseline_frames], lock, solver="optx-lm", max_steps=256
        )
        nb = min(args.baseline_frames, n)
        sp_t, sp_rms = time_scipy(model, p, lock, nb)
        fps = n / t_run
        fps_stock = nb / s_run
        fps_sp = nb / sp_t
        rows.append(
            (
                name,
                n,
                free,
                fps,
                t_comp,
                res.steps[1:].mean(),
                pooled_rms(res.residual_mm[:nb]),  # the frames the baselines fit
                fps_stock,
                stock.steps[1:].mean(),
                pooled_rms(stock.residual_mm[:nb]),
                fps_sp,
                sp_rms * unit_mm,
            )
        )
    print(f"command: python benchmarks/bench_fit.py --frames {args.frames} "
          f"--baseline-frames {args.baseline_frames}")  # fmt: skip
    print(
        f"RMS columns: pooled over the first {args.baseline_frames} frames (the baselines' frames)"
    )
    print()
    print(
        "| problem | frames | free channels | ikfit frames/s | compile s | steps/frame | RMS mm |"
        " optx.LM frames/s | optx steps | optx RMS mm | scipy frames/s | scipy RMS mm | ikfit/scipy | ikfit/optx |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r[0]} | {r[1]} | {r[2]} | {r[3]:,.0f} | {r[4]:.1f} | {r[5]:.2f} | {r[6]:.3f} | "
            f"{r[7]:,.0f} | {r[8]:.1f} | {r[9]:.3f} | {r[10]:,.0f} | {r[11]:.3f} | "
            f"{r[3] / r[10]:.0f}x | {r[3] / r[7]:.0f}x |"
        )


if __name__ == "__main__":
    main()
