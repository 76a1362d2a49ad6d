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
from hypothesis import settings

# The CLI turns on JAX's persistent compilation cache; keep the tests' out of the user's folder.
os.environ.setdefault("IKFIT_CACHE_DIR", tempfile.mkdtemp(prefix="ikfit-test-cache-"))

# The exact-recovery and gradient tests need float64; ikfit's fitter picks its own dtype.
jax.config.update("jax_enable_x64", True)

ROOT = Path(__file__).resolve().parents[1]
CI = os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")

# Under CI the property tests draw the same examples every run (a red CI names a change, not a
# lucky draw); on a developer's machine they search afresh, and keep what they found in
# .hypothesis/.
settings.register_profile("ci", derandomize=True, database=None)
if CI:
    settings.load_profile("ci")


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


def _folder_only(path=None):
    """In this test process the CLI's ``enable_compilation_cache`` makes the folder but leaves
    JAX's persistent cache off: this process compiles thousands of programs, and writing each one
    to disk is time the tests do not need. (With it on, jaxlib crashed this process twice after
    ~500 tests, as it did later with it off: the memory-map limit, see the fixture below.) The
    cache itself is tested where users meet it, in CLI subprocesses (test_scale)."""
    folder = Path(path).expanduser() if path is not None else ikfit._cache.cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    return folder


import ikfit._cache  # noqa: E402

ikfit._cache.enable_compilation_cache = _folder_only


@pytest.fixture(autouse=True)
def _compiled_programs_within_the_map_limit():
    """This one process compiles thousands of programs; XLA keeps each one's code in ~18 memory
    maps, and at the kernel's limit (65,530) the next compile segfaulted (CI, ~530 tests in).
    After each test the caches are dropped once the process is past 60 % of the limit."""
    yield
    ikfit._cache.release_compiled_if_crowded()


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
