"""Scale: the compiled scan reused across trials, the persistent compilation cache across
processes, chunking that does not change the result, the streaming BVH writer, fit_many."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from jax import monitoring

import ikfit.io._bvh as bvh_io
from ikfit._config import preset_config
from ikfit._demo import demo_channels, demo_markers
from ikfit._fit.driver import fit, fit_many
from ikfit._kinematics import MarkerModel, model_markers_batch
from ikfit.io._bvh import format_bvh, read_bvh, write_bvh
from ikfit.io._csv import write_csv

ROOT = Path(__file__).resolve().parents[1]
_COMPILES: list[str] = []


def _on_event(event, duration, **kw):
    if event == "/jax/core/compile/backend_compile_duration":
        _COMPILES.append(str(kw.get("fun_name", "")))


monitoring.register_event_duration_secs_listener(_on_event)


@pytest.fixture(scope="module")
def paper():
    cfg = preset_config("paper")
    model = MarkerModel.build(cfg.skeleton, list(cfg.markers))
    rng = np.random.default_rng(3)

    def trial(n, phase=0):
        q = demo_channels(cfg.skeleton, n_frames=n + phase)[phase:]
        p = model_markers_batch(model, q)
        return p + rng.normal(scale=0.5 / 25.4, size=p.shape)  # 0.5 mm noise, inches

    return cfg, model, trial


def test_second_trial_of_another_length_in_the_bucket_does_not_compile(paper):
    cfg, model, trial = paper
    opts = dataclasses.replace(cfg.solver, max_steps=29)  # a scan no other test compiled
    _COMPILES.clear()
    first = fit(model, trial(300), options=opts)
    assert any("_scan_chunk" in f for f in _COMPILES)  # the listener sees compilations
    _COMPILES.clear()
    second = fit(model, trial(400, phase=7), options=opts)  # 300 and 400 pad to 512 rows
    assert [f for f in _COMPILES if "_scan_chunk" in f] == []
    assert second.n_frames == 400 and first.n_frames == 300 and second.converged.all()


def test_chunk_length_does_not_change_the_channels(paper):
    cfg, model, trial = paper
    p = trial(300)
    small = fit(model, p, options=dataclasses.replace(cfg.solver, chunk=64))
    big = fit(model, p, options=dataclasses.replace(cfg.solver, chunk=4096))
    np.testing.assert_allclose(small.channels, big.channels, rtol=1e-5, atol=1e-4)  # float32
    np.testing.assert_array_equal(small.steps.sum(), big.steps.sum())


def test_fit_many_matches_trial_by_trial(paper):
    cfg, model, trial = paper
    ps = [trial(300), trial(250, phase=11), trial(400, phase=5)]
    many = fit_many(model, ps, cfg.solver)
    for p, m in zip(ps, many, strict=True):
        one = fit(model, p, options=cfg.solver)
        assert m.n_frames == len(p) and m.converged.all()
        assert np.abs(m.channels - one.channels).max() < 0.05  # degrees; tolerance 1e-3 a step
        assert m.rms_mm() == pytest.approx(one.rms_mm(), abs=1e-3)


def test_streaming_writer_writes_format_bvh_text(data_dir, tmp_path, monkeypatch):
    cmu = read_bvh(data_dir / "bvh" / "cmu_131_01.bvh")
    motion = cmu.motion.copy()
    motion[::5, ::4] = -0.0  # minus zero is written as 0, in every block
    motion[1::5, ::4] = -4e-7
    monkeypatch.setattr(bvh_io, "WRITE_BLOCK_FRAMES", 7)  # many blocks, a short last one
    write_bvh(tmp_path / "s.bvh", cmu.skeleton, motion, cmu.frame_time)
    text = (tmp_path / "s.bvh").read_text()
    assert text == format_bvh(cmu.skeleton, motion, cmu.frame_time)
    assert " -0.000000" not in text and read_bvh(tmp_path / "s.bvh").n_frames == 994
    assert os.listdir(tmp_path) == ["s.bvh"]  # temporary file renamed


# Runs the CLI and prints, for every program XLA was asked to compile, whether the persistent
# cache had it ("hit"), it was compiled and written to the cache ("written"), or compiled without
# the cache ("compiled"). Every program goes to the cache (no minimum compile time), so what is
# cached does not depend on how long compiling took on a loaded machine.
_CACHE_REPORT = """
import json, sys
from jax import monitoring
import ikfit._cache
ikfit._cache.MIN_COMPILE_SECONDS = 0.0
seen, programs, traced = [], [], []
monitoring.register_event_listener(lambda event, **kw: seen.append(event))
def on_duration(event, duration, **kw):
    if event == "/jax/core/compile/jaxpr_trace_duration":
        traced.append(str(kw.get("fun_name", "")))
    if event == "/jax/core/compile/backend_compile_duration":
        status = ("hit" if "/jax/compilation_cache/cache_hits" in seen else
                  "written" if "/jax/compilation_cache/cache_misses" in seen else "compiled")
        programs.append([str(kw.get("fun_name", "")), status])
        seen.clear()
monitoring.register_event_duration_secs_listener(on_duration)
from ikfit._cli import main
code = main(sys.argv[1:])
print("PROGRAMS " + json.dumps(programs))
print("TRACED " + json.dumps(traced))
sys.exit(code)
"""


def _compiled_programs(cache, csv, out, **env_extra) -> tuple[list[tuple[str, str]], list[str]]:
    """(every program compiled, with its cache status; every function traced) by ``ikfit run``."""
    env = {**os.environ, "IKFIT_CACHE_DIR": str(cache), "JAX_PLATFORMS": "cpu",
           "PYTHONPATH": str(ROOT / "src"), **env_extra}  # fmt: skip
    r = subprocess.run(
        [sys.executable, "-c", _CACHE_REPORT, "run", str(csv), "-o", str(out)],
        env=env, capture_output=True, text=True, timeout=600, check=True,
    )  # fmt: skip
    lines = {ln.split(" ", 1)[0]: json.loads(ln.split(" ", 1)[1])
             for ln in r.stdout.splitlines() if ln.startswith(("PROGRAMS ", "TRACED "))}  # fmt: skip
    return [tuple(p) for p in lines["PROGRAMS"]], lines["TRACED"]


def test_persistent_cache_second_run_does_not_compile(tmp_path):
    """Counted, not timed: the first run compiles the scan and writes it to the cache; the second
    process loads every program the first one wrote and compiles none of them again, and traces
    none of the fit's or the calibration's functions (their exported programs are read instead:
    ``ikfit._exported``), with the same BVH as a run with neither cache."""
    data, _ = demo_markers()
    write_csv(tmp_path / "walk.csv", data)
    cache = tmp_path / "cache"
    first, traced_first = _compiled_programs(cache, tmp_path / "walk.csv", tmp_path / "a.bvh")
    written = [name for name, status in first if status == "written"]
    assert any("_scan_chunk" in name for name in written), first
    exported = list((cache / "exported").iterdir())
    # two programs: the fit's scan (calibration's pose fits share it) and calibration's joint
    # solve; the leverage and the subject's unpacking are numpy (nothing made ready for them)
    assert len(exported) == 2, exported
    second, traced = _compiled_programs(cache, tmp_path / "walk.csv", tmp_path / "b.bvh")
    assert [name for name, status in second if status != "hit"] == [], second
    # and every program it loads is one of the fit's or the calibration's exported programs: no
    # one-op program (a cast, a copy, a slice of a device array) compiled per shape and dtype,
    # each ~20 ms with its lowering whatever the cache holds (``_fit.problem.to_device``)
    # (and the one-op probe of the XLA options they compile with, _exported.compiler_options)
    assert [name for name, _ in second if not name.rstrip(")").endswith("_exported")
            and name != "jit(_option_probe)"] == [], second  # fmt: skip
    assert not Counter(name for name, _ in second) - Counter(name for name, _ in first)
    hot = ("_scan_chunk", "_joint_solve")
    assert [f for f in traced_first if f.startswith(hot)], traced_first
    assert [f for f in traced if f.startswith(hot) and not f.endswith("_exported")] == [], traced
    assert sorted((cache / "exported").iterdir()) == sorted(exported)  # nothing new written
    assert (tmp_path / "a.bvh").read_text() == (tmp_path / "b.bvh").read_text()
    # the same answer without either cache: the exported programs compute what the traced do
    plain = tmp_path / "plain"
    _, traced_plain = _compiled_programs(plain, tmp_path / "walk.csv", tmp_path / "c.bvh",
                                         IKFIT_CACHE="off")  # fmt: skip
    assert not plain.exists()
    assert "_scan_chunk" in traced_plain and "_scan_chunk_exported" not in traced_plain
    assert (tmp_path / "c.bvh").read_text() == (tmp_path / "a.bvh").read_text()


def test_compiled_programs_are_released_before_the_map_limit():
    # Independent count: the kernel's own list of this process's memory maps. Each compiled
    # XLA CPU program holds some; dropping JAX's caches must give them back, and the helper
    # must leave the caches alone below its threshold.
    import jax
    import jax.numpy as jnp

    from ikfit._cache import _map_counts, release_compiled_if_crowded

    if _map_counts() is None:
        pytest.skip("no /proc/self/maps here")
    assert not release_compiled_if_crowded(share=1.0)
    before = _map_counts()[0]
    for n in range(1, 41):  # 40 programs, one per input length
        jax.jit(lambda x: jnp.cumsum(jnp.sin(x)))(jnp.ones(n)).block_until_ready()
    grown = _map_counts()[0]
    assert grown > before + 40  # more than one map a program
    assert release_compiled_if_crowded(share=0.0)
    assert _map_counts()[0] < grown - 40


def test_a_run_and_a_fit_drop_the_compiled_programs_near_the_map_limit(monkeypatch):
    """A script that runs captures in a loop compiles ~1,200 memory maps' worth of programs for
    each new marker set (measured on vicon370's walk less one or two markers), and at 65,530 XLA
    died ("LLVM ERROR: Unable to allocate section memory", the 75th run of
    bench_invariance.py). Near the limit (here: the kernel's count said to be at it) ``run``
    drops the compiled programs first, and the run still gives the same answer. Where dropping
    them leaves the count where it was, the fit inside that run and the runs after do not drop
    them again (each would compile all its programs anew) until the count has grown again."""
    import jax

    import ikfit
    import ikfit._cache as cache

    data, _ = demo_markers(n_frames=40)
    first = ikfit.run(data=data, config="paper", self_calibrate=False)
    cleared = []
    counts = [(64_000, 65_530)]
    monkeypatch.setattr(cache, "_released_at", None)
    monkeypatch.setattr(cache, "_map_counts", lambda: counts[0])
    monkeypatch.setattr(jax, "clear_caches", lambda: cleared.append("cleared"))
    again = ikfit.run(data=data, config="paper", self_calibrate=False)
    assert cleared == ["cleared"]  # run's own; the fit's found nothing mapped since
    np.testing.assert_array_equal(again.fit.channels, first.fit.channels)
    ikfit.run(data=data, config="paper", self_calibrate=False)
    assert cleared == ["cleared"]
    counts[0] = (64_800, 65_530)  # past half the way left to the limit
    ikfit.run(data=data, config="paper", self_calibrate=False)
    assert cleared == ["cleared"] * 2
    counts[0] = (1_000, 65_530)
    cleared.clear()
    ikfit.run(data=data, config="paper", self_calibrate=False)
    assert cleared == [] and cache._released_at is None
    counts[0] = (40_000, 65_530)  # crowded again, after a spell below the share: released at once
    ikfit.run(data=data, config="paper", self_calibrate=False)
    assert cleared == ["cleared"]


def test_a_run_from_a_file_holds_one_float32_copy_of_its_markers(tmp_path):
    # A long trial's markers are held once, as the prepared float32 copy the fit reads (the
    # capture as read is not kept: an hour of it is 0.5 GB): the result keeps the capture's
    # header, reads the file again when asked for it, and its per-frame outputs are the fit's
    # float32; the prepared markers are the capture's to float32 rounding
    import ikfit
    from ikfit._pipeline.summary import format_summary
    from ikfit._units import unit_scale, up_rotation
    from ikfit.io._trc import read_trc, write_trc

    data, _ = demo_markers(n_frames=120)
    path = tmp_path / "walk.trc"
    write_trc(path, data)
    r = ikfit.run(path, config="paper", output=tmp_path / "walk.bvh", self_calibrate=False)
    assert r.capture.n_frames == 0 and r.capture.names == data.names and r.capture.source
    as_read = read_trc(path)
    assert r.data.n_frames == 120
    np.testing.assert_array_equal(r.data.positions, as_read.positions)
    assert r.prepared.positions.dtype == np.float32
    assert r.fit.channels.dtype == np.float32 and r.fit.residual_mm.dtype == np.float32
    sk = r.config.skeleton
    order = [as_read.index(n) for n in r.prepared.model.names]
    turn = up_rotation(r.prepared.up).T  # the up axis is decided (and tested) elsewhere
    want = as_read.positions[:, order] * unit_scale(as_read.unit, sk.unit) @ turn
    np.testing.assert_allclose(r.prepared.positions, want, rtol=1e-6, atol=1e-6)
    assert "walk.trc" in format_summary(r) and "(trc, 10 markers" in format_summary(r)
