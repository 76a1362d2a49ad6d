"""ikfit's readers and writers, one private module a format, numpy only (no JAX): rate, unit,
axes and labels travel inside the returned ``MarkerData`` or ``Bvh``. The same readers are
``ikfit.read_c3d`` ... at the top level; names are imported on first use."""

from __future__ import annotations

from typing import TYPE_CHECKING

from .._lazy import attach, by_module

_EXPORTS = by_module({
    "._bvh": ("Bvh", "format_bvh", "parse_bvh", "read_bvh", "write_bvh"),
    "._c3d": ("read_c3d",),
    "._csv": ("read_csv", "write_csv"),
    "._trc": ("read_trc", "write_trc"),
    "._vicon_csv": ("read_vicon_csv",),
    "._qualisys": ("read_qtm_tsv",),
    "._optitrack": ("read_motive_csv",),
    "._detect": ("detect_format", "read_markers"),
    "._angles": ("read_angles", "write_angles_csv", "write_mot"),
})
__getattr__, __dir__, __all__ = attach(__name__, _EXPORTS)

if TYPE_CHECKING:  # what type checkers and IDEs see: the same names, imported eagerly
    from ._angles import read_angles as read_angles
    from ._angles import write_angles_csv as write_angles_csv
    from ._angles import write_mot as write_mot
    from ._bvh import Bvh as Bvh
    from ._bvh import format_bvh as format_bvh
    from ._bvh import parse_bvh as parse_bvh
    from ._bvh import read_bvh as read_bvh
    from ._bvh import write_bvh as write_bvh
    from ._c3d import read_c3d as read_c3d
    from ._csv import read_csv as read_csv
    from ._csv import write_csv as write_csv
    from ._detect import detect_format as detect_format
    from ._detect import read_markers as read_markers
    from ._optitrack import read_motive_csv as read_motive_csv
    from ._qualisys import read_qtm_tsv as read_qtm_tsv
    from ._trc import read_trc as read_trc
    from ._trc import write_trc as write_trc
    from ._vicon_csv import read_vicon_csv as read_vicon_csv
