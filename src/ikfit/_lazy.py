"""Names imported on first use (PEP 562), for ``ikfit`` and its public sub-namespaces
(``ikfit.io``, ``ikfit.research``, ``ikfit.viz``): a namespace lists each name's private
module, and importing the namespace imports none of them, so ``import ikfit`` and the commands
that fit nothing import no JAX."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping


def attach(package: str, exports: Mapping[str, str], submodules: tuple[str, ...] = ()
           ) -> tuple[Callable[[str], object], Callable[[], list[str]], list[str]]:  # fmt: skip
    """``(__getattr__, __dir__, __all__)`` for the module ``package``: ``exports`` maps a name to
    the module that defines it (relative to the package ``package`` is, or is in); ``submodules``
    are imported as attributes on first use too. A name resolved once becomes a plain
    attribute."""

    def __getattr__(name: str):
        if name in submodules:
            return importlib.import_module(f".{name}", package)
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        anchor = sys.modules[package].__package__  # ikfit for ikfit.research, a package for itself
        value = getattr(importlib.import_module(module, anchor), name)
        setattr(sys.modules[package], name, value)  # the next lookup is a plain attribute
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(exports) | set(submodules))

    return __getattr__, __dir__, sorted(exports)


def by_module(groups: Mapping[str, tuple[str, ...]]) -> dict[str, str]:
    """``{module: (name, ...)}`` as ``attach``'s ``{name: module}``."""
    return {name: module for module, names in groups.items() for name in names}
