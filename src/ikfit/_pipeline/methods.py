"""``fit_prepared``: the prepared capture fitted by a method -- ikfit's least squares (``robust``,
``lsq``), the paper's analytic solver, OpenSim's IK -- each answer a ``FitResult`` measured the
way ikfit measures its own."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np

from .._config import Config
from .._errors import IkfitError
from .._fit.analytic import PAPER_MARKERS, solve_analytic
from .._fit.channels import (
    channel_limits,
    fixed_channels,
    free_channels,
    interpolate_rows,
    on_limit,
)
from .._fit.driver import fit, optimality_mm
from .._fit.result import FitResult, residual_mm
from .._kinematics import MarkerModel, model_markers_batch
from .._opensim import fit_opensim
from .._presets import paper_skeleton
from .._skeleton import Skeleton
from .._units import unit_scale
from .inputs import Prepared


def analytic_applies(prepared: Prepared) -> bool:
    """The paper's analytic solver needs its skeleton and all 10 of its markers on their joints."""
    sk = prepared.model.skeleton
    if sk.names != paper_skeleton().names:
        return False
    have = {
        (n, sk.names[j]) for n, j in zip(prepared.model.names, prepared.model.joints, strict=True)
    }
    return all((m.name, m.joint) in have for m in PAPER_MARKERS)


def fit_prepared(
    prepared: Prepared,
    config: Config,
    *,
    method: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[FitResult, Skeleton]:
    """Fit with the config's method (or ``method``: the solver family; the config is used as
    given, as ``method_config`` made it); returns the fit and the skeleton it is for."""
    method = method or config.method
    model = prepared.model
    if method == "analytic":
        if not analytic_applies(prepared):
            raise IkfitError(
                "method analytic needs the paper preset's skeleton and its 10 markers "
                f"({', '.join(m.name for m in PAPER_MARKERS)})"
            )
        t0 = time.perf_counter()
        res = solve_analytic(model.skeleton, model.names, prepared.positions)
        result = _result_from_channels(
            MarkerModel.build(res.skeleton, model.markers()), _fill_gaps(res.frames), prepared,
            method, time.perf_counter() - t0, converged=np.isfinite(res.frames).all(axis=1),
            free=np.flatnonzero(res.determined))  # fmt: skip
        if progress:
            progress(result.n_frames, result.n_frames)
        return result, res.skeleton
    if method == "opensim":
        channels, seconds = fit_opensim(model, prepared.positions, prepared.rate,
                                        weights=prepared.weights,
                                        locked=fixed_channels(model, config.solver),
                                        limits=config.limits,
                                        hinges=config.solver.hinge)  # fmt: skip
        lo, hi = channel_limits(model.skeleton, config.limits)
        at_limit = on_limit(channels, lo, hi)
        # converged: OpenSim's answer passes the optimality test ikfit's own frames must pass
        gn_mm = optimality_mm(model, prepared.positions, channels, weights=prepared.weights,
                              options=config.solver, limits=config.limits)  # fmt: skip
        sparse = np.isnan(gn_mm)
        result = _result_from_channels(model, channels, prepared, method, seconds,
                                       converged=~sparse & (np.nan_to_num(gn_mm) < OPENSIM_TOL_MM),
                                       free=free_channels(model, config.solver),
                                       at_limit=at_limit, sparse=sparse)  # fmt: skip
        if progress:
            progress(result.n_frames, result.n_frames)
        return result, model.skeleton
    if method not in ("robust", "lsq"):
        raise IkfitError(f"unknown method {method!r}; expected robust, lsq, analytic or opensim")
    q_init = None
    if analytic_applies(prepared) and np.isfinite(prepared.positions[0]).all():
        # frame 0 from the paper's solution where it sees every marker; else a fresh start
        first = solve_analytic(model.skeleton, model.names, prepared.positions[:1]).frames[0]
        if np.isfinite(first).all():
            q_init = first
    result = fit(
        model,
        prepared.positions,
        weights=prepared.weights,
        q_init=q_init,
        options=config.solver,
        limits=config.limits,
        progress=progress,
        slack_mm=prepared.slack_mm,
        rate=prepared.rate,
    )
    return dataclasses.replace(result, method=f"{method}/{result.method}"), model.skeleton


# OpenSim's IK answers, judged by ikfit's optimality test (mm of marker motion a Gauss-Newton step
# from the answer would still make). At its default accuracy (1e-5) OpenSim stops short of the
# optimum by up to ~1 mm of it (gait2354 walk: median 0.42, 99th percentile 1.07 mm; the demo:
# 0.18 / 0.38 mm): a frame further than this did not converge.
OPENSIM_TOL_MM = 2.0


def _result_from_channels(model: MarkerModel, channels, prepared: Prepared, method: str,
                          seconds: float, *, converged, free, at_limit=None,
                          sparse=None) -> FitResult:  # fmt: skip
    """A FitResult for channel values found by another solver (the paper's, OpenSim's): model
    markers and residuals measured the way ikfit's fitter measures its own."""
    p = model_markers_batch(model, channels)
    dist = residual_mm(p, prepared.positions, unit_scale(model.skeleton.unit, "mm"))
    return FitResult(model=model, channels=channels, residual_mm=dist,
                     converged=np.asarray(converged), steps=np.zeros(len(channels), dtype=int),
                     free=np.asarray(free), method=method, seconds=seconds,
                     at_limit=at_limit, sparse=sparse)  # fmt: skip


def _fill_gaps(frames: np.ndarray) -> np.ndarray:
    """Channels the analytic solver could not compute (gaps) are interpolated between the frames
    that have them, as the fitted methods' unseen channels are (``interpolate_rows``; a channel
    never computed is 0): no NaN ever reaches a BVH."""
    out = np.array(frames, dtype=float)
    for c in range(out.shape[1]):
        known = np.isfinite(out[:, c])
        if not known.any():
            out[:, c] = 0.0
        elif not known.all():
            interpolate_rows(out, known, [c])
    return out
