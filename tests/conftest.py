"""Shared fixtures. Real captures live in ../shared/data beside the project root (never copied in)."""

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
