"""The public face: ``ikfit`` flat, with ``ikfit.io``, ``ikfit.research`` and ``ikfit.viz`` as
sub-namespaces over the same private modules (issue 15), every name imported on first use."""

from __future__ import annotations

import subprocess
import sys

import pytest

import ikfit


@pytest.mark.parametrize("name", ["io", "research", "viz"])
def test_each_namespace_resolves_every_name_it_lists_to_the_top_levels_object(name):
    ns = getattr(ikfit, name)  # imported on first use, like a name
    assert ns is sys.modules[f"ikfit.{name}"] and name in dir(ikfit)
    assert ns.__all__ and set(ns.__all__) <= set(dir(ns))
    for attr in ns.__all__:
        value = getattr(ns, attr)
        where = getattr(value, "__module__", None) or "ikfit._compare"  # METHODS: a dict
        assert where.startswith("ikfit.") and "._" in where, (attr, where)  # a private module's
        if attr in ikfit.__all__:  # one object, whichever way it is reached
            assert value is getattr(ikfit, attr), attr
    with pytest.raises(AttributeError, match=f"module 'ikfit.{name}' has no attribute 'nope'"):
        ns.nope  # noqa: B018 - the lookup is the test


def test_the_readers_are_reached_through_ikfit_io_without_jax(tmp_path):
    # a fresh interpreter: this test process has JAX loaded
    code = (
        "import sys, ikfit.io, ikfit.research, ikfit.viz\n"
        "from ikfit.io import read_trc, read_c3d, read_markers, write_trc, read_angles\n"
        "print(sorted(m for m in ('jax', 'jaxlib', 'matplotlib') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", out.stdout
