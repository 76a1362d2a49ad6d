"""What moved the figures: the same micro-benchmarks on the code before and after each change,
taken from this checkout's git history and run side by side.

    python benchmarks/bench_history.py [--evals 2000] [--skip-solver]

For each commit (``git archive`` of its ``src/`` into a temporary folder, run in its own
subprocess with the installed JAX, so each version's code is what runs), on the paper skeleton
with its 10 markers on the joints (the demo) and the CMU skeleton (31 joints, 96 channels, 2
markers a joint, 62 markers):

- per evaluation: forward kinematics + marker positions + the markers' Jacobian, jitted, a
  ``fori_loop`` of ``--evals`` evaluations at different poses, microseconds each;
- compile: first call minus second call of a fresh ``jax.jit`` of forward kinematics alone,
  and of the residual + Jacobian (seconds);
- one solver step (commits that have the least-squares fitter, unless ``--skip-solver``):
  compile of ``fit`` on a 16-frame trial with ``max_steps=first_max_steps=1``.

The commits are the changes the README's list names (``git log`` says what each did):
89a2697 (the first FK: an einsum over gathered rotations), 2152efd (fusible FK: broadcast sums),
2df51ad (FK batched by tree level), 537f48c (the last before ``_fk``: rotations from cos/sin
tables, parents from the level above), and the working tree. Ratios are against the first row of
each problem. Stock optimistix LM against ikfit's composed LM is ``bench_fit.py``'s ikfit/optx
column.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("IKFIT_SHARED_DATA", ROOT.parent / "shared" / "data"))
COMMITS = [
    ("89a2697", "first FK (einsum over gathered rotations)"),
    ("2152efd", "fusible FK (broadcast sums), composed LM"),
    ("2df51ad", "FK batched by tree level"),
    ("537f48c", "before _fk (level arrays grown by concatenation, rotations by select)"),
    ("working tree", "now"),
]
PAPER_MARKERS = [("LSHO", "Left Shoulder"), ("RSHO", "Right Shoulder"), ("LTHI", "Left Thigh"),
                 ("RTHI", "Right Thigh"), ("LKNE", "Left Shin"), ("RKNE", "Right Shin"),
                 ("LANK", "Left Foot"), ("RANK", "Right Foot"), ("LTOE", "Left Toe"),
                 ("RTOE", "Right Toe")]  # fmt: skip


def child(spec: dict) -> None:
    """Runs inside one version's ``src``: prints one JSON line of figures per problem."""
    import dataclasses
    import inspect

    import jax
    import jax.numpy as jnp
    import numpy as np

    from ikfit._kinematics import MarkerModel, forward_kinematics, marker_jacobian
    from ikfit._kinematics import marker_positions as marker_pos
    from ikfit._markers import Marker
    from ikfit._presets import paper_skeleton
    from ikfit._skeleton import Skeleton

    try:
        from ikfit._fit.driver import fit
        from ikfit._fit.options import SolverOptions
    except ImportError:
        fit = None
    takes_mask = "mask" in inspect.signature(marker_jacobian).parameters

    def jac(model, pose, pm, mask):
        return marker_jacobian(model, pose, pm, mask=mask) if takes_mask else marker_jacobian(
            model, pose, pm)  # fmt: skip

    def problems():
        sk = paper_skeleton()
        yield "paper, 10 markers", sk, [Marker(n, j) for n, j in PAPER_MARKERS]
        c = spec["cmu"]
        sk = Skeleton(names=tuple(c["names"]), parents=tuple(c["parents"]),
                      channels=tuple(tuple(x) for x in c["channels"]),
                      end_site=tuple(c["end_site"]), offsets=np.asarray(c["offsets"]), unit="cm")  # fmt: skip
        rng = np.random.default_rng(1)
        markers = [Marker(f"{j}_{k}", j, tuple(rng.normal(scale=5.0, size=3)))
                   for j in c["joints"] for k in range(2)]  # fmt: skip
        yield "CMU, 62 markers", sk, markers

    def seconds(fn, *args):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        return first, time.perf_counter() - t0

    for name, sk, markers in problems():
        model = MarkerModel.build(sk, markers)
        mask = model.channel_mask()
        q0 = jnp.asarray(np.random.default_rng(0).uniform(-30, 30, sk.n_channels), jnp.float32)

        def evaluate(q, model=model, mask=mask, sk=sk):
            pose = forward_kinematics(sk, q)
            pm = marker_pos(model, pose)
            return pm, jac(model, pose, pm, mask)

        def many(q, evaluate=evaluate):
            def body(i, acc):
                pm, j = evaluate(q + 1e-3 * i)
                return acc + pm.sum() + j.sum()

            return jax.lax.fori_loop(0, spec["evals"], body, jnp.zeros((), q.dtype))

        loop = jax.jit(many)
        seconds(loop, q0)
        _, run = seconds(loop, q0)
        row = {"problem": name, "eval_us": run / spec["evals"] * 1e6}
        first, again = seconds(jax.jit(lambda q, sk=sk: forward_kinematics(sk, q).positions), q0)
        row["fk_compile_s"] = first - again
        first, again = seconds(jax.jit(evaluate), q0)
        row["jac_compile_s"] = first - again
        if fit is not None and not spec["skip_solver"]:
            q = jnp.tile(q0, (16, 1))
            p = np.asarray(
                jax.vmap(lambda qq, m=model, s=sk: marker_pos(m, forward_kinematics(s, qq)))(q)
            )
            known = {f.name for f in dataclasses.fields(SolverOptions)}
            kw = {"max_steps": 1, "first_max_steps": 1, "retries": 0}
            opts = SolverOptions(**{k: v for k, v in kw.items() if k in known})
            t0 = time.perf_counter()
            fit(model, p, options=opts)
            first = time.perf_counter() - t0
            t0 = time.perf_counter()
            fit(model, p, options=opts)
            row["step_compile_s"] = first - (time.perf_counter() - t0)
        print("ROW " + json.dumps(row), flush=True)


def cmu_spec() -> dict:
    sys.path.insert(0, str(ROOT / "src"))
    import ikfit

    bvh = ikfit.read_bvh(DATA / "bvh" / "cmu_131_01.bvh", unit="cm")
    sk = bvh.skeleton
    return {"names": list(sk.names), "parents": list(sk.parents),
            "channels": [list(c) for c in sk.channels], "end_site": list(sk.end_site),
            "offsets": (sk.offsets * 5.64).tolist(), "joints": list(sk.joint_names)}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--evals", type=int, default=2000)
    ap.add_argument("--skip-solver", action="store_true")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        return child(json.loads(Path(a.child).read_text()))
    import jax

    print(f"# {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"jax {jax.__version__} (CPU, float32), load {os.getloadavg()[0]:.1f}, "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")  # fmt: skip
    print(f"# command: python benchmarks/bench_history.py --evals {a.evals}"
          + (" --skip-solver" if a.skip_solver else ""))  # fmt: skip
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        spec = tmp / "spec.json"
        spec.write_text(json.dumps({"cmu": cmu_spec(), "evals": a.evals,
                                    "skip_solver": a.skip_solver}))  # fmt: skip
        for commit, what in COMMITS:
            if commit == "working tree":
                src = ROOT / "src"
            else:
                (tmp / commit).mkdir()
                archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit, "src"],
                                         capture_output=True, check=True).stdout  # fmt: skip
                subprocess.run(["tar", "-x", "-C", str(tmp / commit)], input=archive, check=True)
                src = tmp / commit / "src"
            env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(src)}
            r = subprocess.run([sys.executable, __file__, "--child", str(spec)], env=env,
                               capture_output=True, text=True, cwd=tmp)  # fmt: skip
            rows = [json.loads(ln[4:]) for ln in r.stdout.splitlines() if ln.startswith("ROW ")]
            if r.returncode or not rows:
                print(f"# {commit}: failed ({r.stderr.strip().splitlines()[-1:]})")
            results += [(commit, what, row) for row in rows]
    print("\n| problem | commit | what | FK + markers + Jacobian us/eval | FK compile s "
          "| residual + Jacobian compile s | one solver step compile s | speed vs the first row |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    first = {}
    for commit, what, r in results:
        base = first.setdefault(r["problem"], r["eval_us"])
        step = f"{r['step_compile_s']:.2f}" if "step_compile_s" in r else ""
        print(f"| {r['problem']} | {commit} | {what} | {r['eval_us']:.2f} | "
              f"{r['fk_compile_s']:.2f} | {r['jac_compile_s']:.2f} | {step} | "
              f"{base / r['eval_us']:.1f}x |")  # fmt: skip


if __name__ == "__main__":
    main()
