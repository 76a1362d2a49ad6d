"""Exported programs kept across processes (``ikfit._exported``): looked up only by what fully
determines them, computing what the traced function computes, and robust to a damaged file."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from ikfit import _exported
from ikfit._config import preset_config
from ikfit._demo import demo_channels
from ikfit._fit import driver as lsq
from ikfit._fit.driver import fit
from ikfit._fit.options import SolverOptions
from ikfit._kinematics import MarkerModel, model_markers_batch

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def kept(tmp_path):
    """Exported programs on, in a fresh folder, and off again after the test."""
    _exported.forget()
    _exported.keep_in(tmp_path)
    yield tmp_path / "exported"
    _exported.keep_in(None)
    _exported.forget()


def _trial(n=40, robust="none"):
    cfg = preset_config("paper")
    model = MarkerModel.build(cfg.skeleton, list(cfg.markers))
    q = demo_channels(cfg.skeleton, n_frames=n)
    p = model_markers_batch(model, q)
    p = p + np.random.default_rng(0).normal(scale=1.0 / 25.4, size=p.shape)
    options = dataclasses.replace(cfg.solver, robust=robust)
    return model, p, options, cfg.limits


def test_exported_fit_is_the_traced_fit_and_is_read_back(kept):
    model, p, options, limits = _trial()
    plain = fit(model, p, options=options, limits=limits)  # keep_in: exporting is on
    _exported.keep_in(None)
    traced = fit(model, p, options=options, limits=limits)
    _exported.keep_in(kept.parent)
    files = sorted(kept.iterdir())
    assert files, "the first fit wrote its programs"
    _exported.forget()  # a new process: the programs come from the files
    again = fit(model, p, options=options, limits=limits)
    assert sorted(kept.iterdir()) == files  # read, not written again
    for a in (plain, again):
        np.testing.assert_array_equal(a.channels, traced.channels)
        np.testing.assert_array_equal(a.converged, traced.converged)
    # independently of the fitter: the answer fits the markers (the noise is 1 mm)
    assert np.nanmedian(traced.residual_mm) < 3.0


def test_programs_compile_with_ikfits_xla_options_or_else_xlas_defaults(monkeypatch):
    """``compiler_options``: on this CPU the products alone go to YNNPACK (a speed choice,
    benchmarks/bench_fit.py); an option this XLA does not know leaves XLA's defaults instead of
    failing every compile; and either way, in memory as kept, a fit gives the same answer."""
    model, p, options, limits = _trial()
    _exported.forget()
    _exported.compiler_options.cache_clear()
    assert _exported.compiler_options() == _exported._CPU_OPTIONS  # this XLA knows it
    ours = fit(model, p, options=options, limits=limits)
    monkeypatch.setattr(_exported, "_CPU_OPTIONS", {"xla_cpu_no_such_option": "1"})
    _exported.forget()
    _exported.compiler_options.cache_clear()
    try:
        assert _exported.compiler_options() == {}
        defaults = fit(model, p, options=options, limits=limits)
    finally:
        monkeypatch.undo()
        _exported.forget()
        _exported.compiler_options.cache_clear()
    np.testing.assert_allclose(ours.channels, defaults.channels, atol=1e-3)
    np.testing.assert_array_equal(ours.converged, defaults.converged)
    assert np.nanmedian(ours.residual_mm) < 3.0  # and it fits the markers (1 mm noise)


def test_a_program_compiles_once_whatever_its_inputs_came_from(kept):
    """A chunk fed the last chunk's carry (a program's results) and one fed fresh host arrays
    reach the same compiled program: no second lowering and cache load per program."""
    model, p, options, limits = _trial(n=60)
    options = dataclasses.replace(options, chunk=16)  # several chunks, the carry passed on
    fit(model, p, options=options, limits=limits)
    loaded = [f for f in _exported._PROGRAMS.values() if f is not None]
    assert loaded
    assert [f._cache_size() for f in loaded] == [1] * len(loaded)


def test_a_damaged_program_file_is_exported_again(kept):
    model, p, options, limits = _trial()
    first = fit(model, p, options=options, limits=limits)
    files = sorted(kept.iterdir())
    for f in files:
        f.write_bytes(b"not a program")
    _exported.forget()
    model, p, options, limits = _trial()  # every program of the first run is used again
    again = fit(model, p, options=options, limits=limits)
    np.testing.assert_array_equal(again.channels, first.channels)
    assert all(f.read_bytes() != b"not a program" for f in files)
    assert not list(kept.glob(".*.tmp"))  # no half-written file left


def _chunk_key(options):
    """The key of the fit's scan over the demo trial's first chunk (64 rows), as ``drive`` calls it."""
    model, p, _, limits = _trial()
    s = lsq._setup(model, p, None, None, options, limits)
    cast = lambda a: jnp.asarray(a, s.dtype)  # noqa: E731
    rows, _ = s.chunk_inputs(0, 64, s.n_rows)
    return _exported.program_key(lsq._scan_chunk, (
        s.solver, s.fn, options.max_steps, s.problem, cast(s.base), s.start(cast),
        lsq._device_rows(rows, cast), s.robust))  # fmt: skip


def test_the_key_changes_with_what_the_program_depends_on():
    key_of = _chunk_key

    base = SolverOptions()
    k = key_of(base)
    assert k is not None and k == key_of(base)
    assert key_of(dataclasses.replace(base, robust="none")) != k  # a static setting
    assert key_of(dataclasses.replace(base, max_steps=base.max_steps + 1)) != k
    assert key_of(dataclasses.replace(base, prior=0.5)) == k  # an array argument: same program
    assert key_of(dataclasses.replace(base, chunk=32)) == k  # the chunk here is given (64)


def test_no_key_where_the_static_part_has_no_stable_pickle():
    assert _exported.program_key(test_no_key_where_the_static_part_has_no_stable_pickle,
                                 ({"a", "b"},)) is None  # fmt: skip
    assert _exported.program_key(test_no_key_where_the_static_part_has_no_stable_pickle,
                                 (lambda x: x,)) is None  # fmt: skip


_KEY = """
import sys
sys.path.insert(0, {tests!r})
from test_exported import _chunk_key
from ikfit._fit.options import SolverOptions
print(_chunk_key(SolverOptions()))
"""


def test_the_key_is_the_same_in_every_process():
    """Python randomises str hashes per process: nothing of that may reach the key, or a
    repeat run would never find its program."""
    keys = []
    for seed in ("1", "2"):
        env = {**os.environ, "PYTHONHASHSEED": seed, "JAX_PLATFORMS": "cpu",
               "PYTHONPATH": str(ROOT / "src")}  # fmt: skip
        r = subprocess.run([sys.executable, "-c", _KEY.format(tests=str(ROOT / "tests"))],
                           env=env, capture_output=True, text=True, check=True, timeout=300)  # fmt: skip
        keys.append(r.stdout.strip().splitlines()[-1])
    assert keys[0] == keys[1] and len(keys[0]) == 64, keys
