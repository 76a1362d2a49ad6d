"""Shared fixtures. Real captures live in ../shared/data beside the project root (never copied in).

Under ``CI=true`` a skipped test fails the run: a skip there means a peer CI installs (Blender's
bpy, OpenSim, Chromium and playwright, the test extra's packages) or the real captures are
missing, and a green run must not hide that. On a developer's machine skips stay skips, each with
its reason.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import jax
import pytest

# The CLI turns on JAX's persistent compilation cache; keep the tests' out of the user's folder.
os.environ.setdefault("IKFIT_CACHE_DIR", tempfile.mkdtemp(prefix="ikfit-test-cache-"))

# The exact-recovery and gradient tests need float64; ikfit's fitter picks its own dtype.
jax.config.update("jax_enable_x64", True)

ROOT = Path(__file__).resolve().parents[1]
CI = os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")


def _skip_fails(report, where: str) -> None:
    reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
    report.outcome = "failed"
    report.longrepr = f"CI=true, so a skip fails the run ({where}): {reason}"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    report = (yield).get_result()
    if CI and report.skipped and not hasattr(report, "wasxfail"):
        _skip_fails(report, item.nodeid)


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    report = (yield).get_result()  # a module-level importorskip skips the whole module here
    if CI and report.skipped:
        _skip_fails(report, collector.nodeid)


@pytest.fixture(autouse=True)
def _jax_cache_setting_stays_in_its_test():
    """A test that calls the CLI in this process turns JAX's persistent compilation cache on
    (``main`` does, as for a user); it is turned off again after that test, so later tests
    compile as the library does by default. (Left on, jaxlib 0.10 aborted the whole process
    when writing one x64 program of test_paper_problems to the cache after ~500 tests; the same
    test alone, cache on, passes.)"""
    before = jax.config.jax_compilation_cache_dir
    yield
    if jax.config.jax_compilation_cache_dir != before:
        from jax._src import compilation_cache  # JAX latches "cache used" until reset

        jax.config.update("jax_compilation_cache_dir", before)
        compilation_cache.reset_cache()


def _shared_data() -> Path:
    env = os.environ.get("IKFIT_SHARED_DATA")
    return Path(env) if env else ROOT.parent / "shared" / "data"


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """``../shared/data``; tests that need it skip with the reason when it is absent."""
    d = _shared_data()
    if not d.is_dir():
        pytest.skip(f"real captures not found at {d} (set IKFIT_SHARED_DATA)")
    return d
