"""The subject's model identified from the data before the fit (``ikfit._calibrate``): on the
trial itself, on a static trial, and ``ikfit calibrate``'s file-to-subject-config."""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np

from .._calibrate import calibrate, subject_toml
from .._config import Config
from .._errors import IkfitWarning
from .._fit.driver import trial_chunk
from .._kinematics import MarkerModel
from .._markers import MarkerData
from ..io._bvh import write_bvh
from .inputs import Prepared, choose_config, prepare, read_input, resolve_config
from .outputs import write_text


def calibrated(data: MarkerData, prepared: Prepared, config: Config, *,
               static: Prepared | None = None):  # fmt: skip
    """The subject's model identified from the data (``ikfit._calibrate.calibrate``) on the
    trial itself, or on ``static`` (a static trial, prepared with the same config): ``(config
    with the subject's skeleton and markers, the trial prepared for it, the Subject)``. Where the
    calibrated model fits its frames worse than the nominal one, the nominal one is kept
    (warned about, Subject None)."""
    source = static if static is not None else prepared
    subject = calibrate(source.model, source.positions, options=config.solver,
                        limits=config.limits, markers=config.markers,
                        chunk=trial_chunk(len(prepared.positions), config.solver))  # fmt: skip
    if not subject.rms_mm <= subject.nominal_rms_mm:
        warnings.warn(f"{data.source}: calibration did not fit its frames better "
                      f"({subject.nominal_rms_mm:.1f} -> {subject.rms_mm:.1f} mm); the nominal "
                      "model is used", IkfitWarning, stacklevel=3)  # fmt: skip
        return config, prepared, None
    config = subject.config(config)
    # The subject's config differs from the nominal one only in its skeleton's OFFSETs and the
    # markers' offsets (same markers, unit, input settings): the trial as prepared (selected,
    # cleaned, filtered, converted) stands, with the subject's model; the markers it lacks
    # stay reported.
    rows = {m.name: m for m in config.markers}
    rows = [rows[name] for name in prepared.model.names]
    again = dataclasses.replace(prepared, model=MarkerModel.build(config.skeleton, rows),
                                weights=np.array([m.weight for m in rows]),
                                slack_mm=np.array([m.slack_mm for m in rows]))  # fmt: skip
    return config, again, subject


def self_calibrated(data: MarkerData, prepared: Prepared, config: Config
                    ) -> tuple[Config, Prepared]:  # fmt: skip
    """Calibrate on the trial itself (``calibrated``): the config and the data prepared for it."""
    config, prepared, _ = calibrated(data, prepared, config)
    return config, prepared


def calibrates_by_default(config: Config) -> bool:
    """The default fit identifies the subject's model from the data: the robust and OpenSim
    methods on a config not calibrated already (``lsq`` and ``analytic`` are baselines on the
    nominal model)."""
    return config.method in ("robust", "opensim") and not config.calibrated


def calibrate_file(static_path, *, config=None, output=None, rate=None, up=None, progress=None):
    """``ikfit calibrate``: fit scales and marker offsets on a static (or any) trial and write
    ``output`` (a complete subject config, TOML) with its skeleton BVH beside it."""
    cfg = resolve_config(config) if config is not None else None
    data = read_input(static_path, cfg, rate=rate)
    if cfg is None:
        cfg, _ = choose_config(data)
    prepared = prepare(data, cfg, up=up)
    subject = calibrate(prepared.model, prepared.positions, options=cfg.solver, limits=cfg.limits,
                        markers=cfg.markers)  # fmt: skip
    if output is not None:
        out = Path(output)
        bvh = out.with_suffix(".bvh")
        write_bvh(bvh, subject.skeleton, subject.skeleton.zero_frame()[None], 1.0 / prepared.rate,
                  protect=(static_path,))  # fmt: skip
        write_text(out, subject_toml(subject, cfg, bvh.name), protect=(static_path,))
    return subject, cfg
