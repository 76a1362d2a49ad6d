"""What a run writes besides its BVH: joint-angle tables, model markers, an OpenSim model, the
report -- each written atomically, never over an input."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .._atomic import atomic_write
from .._fit.channels import fixed_channels
from .._fit.result import FitResult
from .._kinematics import MarkerModel
from .._markers import MarkerData
from .._opensim import write_osim
from .._skeleton import Skeleton
from .._units import unit_scale, up_rotation
from ..io._angles import write_angles_csv, write_mot
from ..io._bvh import write_bvh
from ..io._csv import write_csv
from ..io._trc import write_trc

if TYPE_CHECKING:  # runner writes through this module: RunResult for the annotations only
    from .runner import RunResult


def write_result_bvh(
    path, skeleton: Skeleton, result: FitResult, rate: float, *, protect=()
) -> None:
    write_bvh(path, skeleton, result.channels, 1.0 / rate, protect=protect)  # refuses NaN/Inf


def write_extras(r: RunResult, *, angles=None, markers_out=None, osim=None,
                 report=None) -> list[Path]:  # fmt: skip
    """The other outputs labs open: the channel values as a joint-angle table (``.csv`` or
    OpenSim ``.mot``), the fitted model markers (``.trc`` or ``.csv``, mm, given the capture's
    axes as read, so they overlay the input; a ``.trc`` is written turned Y up, its convention),
    the skeleton with its markers as an OpenSim model (``.osim``: the ``.mot``'s coordinates,
    the channels the fit does not vary locked, its limits) and the HTML quality report (its JSON beside).
    Each is a path or None (not written)."""
    written = []
    protect = (r.input,)
    if angles is not None:
        a = Path(angles)
        writer = write_mot if a.suffix.lower() == ".mot" else write_angles_csv
        writer(a, r.skeleton, r.fit.channels, r.rate, protect=protect,
               start=r.capture.start_time)  # the capture's clock, as its events and OpenSim's
        written.append(a)
    if markers_out is not None:
        m = Path(markers_out)
        p = np.asarray(r.fit.model_markers, dtype=float) * unit_scale(r.skeleton.unit, "mm")
        p = p @ up_rotation(r.prepared.up)  # Y up -> the capture's axes (inverse rotation)
        data = MarkerData(r.prepared.model.names, p, r.rate, unit="mm", up=r.prepared.up,
                          source=str(m), first_frame=r.capture.first_frame)  # its numbers
        (write_trc if m.suffix.lower() == ".trc" else write_csv)(m, data, protect=protect)
        written.append(m)
    if osim is not None:
        o = Path(osim)
        model = MarkerModel.build(r.skeleton, r.prepared.model.markers())
        markers = [dataclasses.replace(mk, weight=float(w))
                   for mk, w in zip(model.markers(), r.prepared.weights, strict=True)]  # fmt: skip
        locked = fixed_channels(model, r.config.solver)
        write_osim(o, r.skeleton, markers, locked=locked, limits=r.config.limits,
                   name=Path(r.output or o).stem, protect=protect,
                   hinges=r.config.solver.hinge)  # fmt: skip
        written.append(o)
    if report is not None:
        from .._report import write_report  # it reads RunResult: loaded once a run exists

        written.extend(write_report(r, report))
    return written


def write_text(path, text: str, *, protect=()) -> None:
    with atomic_write(path, protect=protect) as fh:
        fh.write(text)
