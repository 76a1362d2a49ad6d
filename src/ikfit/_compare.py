"""Research API: synthetic trials with known truth, and fitting methods compared side by side.

``synth(...)`` makes a trial from any BVH motion and marker set (soft-tissue artefact following
the joint motion, noise, gaps in runs, a swapped pair, misplaced nominal offsets; reproducible by
seed). ``compare(trials, methods)`` fits every trial with every named method and returns tidy
rows (one per method x trial) with marker RMS/max, joint-centre error (mean over frames and over
the joints the markers observe) and per-channel angle RMSE against the truth where a trial has it, the paper's two problems, limit hits and frames/s;
the rows also keep each fit's joint-angle curves, which ``Comparison.plot`` draws per method.
Methods: ``analytic`` (the paper's eqs. 10-17), ``lsq`` (ikfit's fitter, with or without the
robust terms) and ``opensim`` (OpenSim's IK on the same model, when the package is installed).
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections.abc import Mapping, Sequence

import numpy as np

from ._atomic import atomic_write
from ._config import Config, method_config
from ._errors import IkfitError
from ._kinematics import MarkerModel
from ._markers import Marker, MarkerData
from ._rotations import wrap180
from ._skeleton import Skeleton
from ._units import unit_scale


@dataclasses.dataclass(frozen=True, eq=False)
class Trial:
    """A capture to fit, with its config and, for synthetic trials, the true channel values."""

    name: str
    data: MarkerData
    config: Config
    truth: np.ndarray | None = None  # (frames, channels) BVH values on config.skeleton


@dataclasses.dataclass(frozen=True)
class Method:
    """A named way of fitting: ``method`` (one of ``ikfit._config.METHODS``: robust, lsq,
    analytic, opensim) and overrides of the config the method makes (``method_config``)."""

    method: str = "robust"
    solver: Mapping = dataclasses.field(default_factory=dict)  # SolverOptions fields
    limits: bool | None = None  # the config's joint limits on/off (None: as the method has it)
    clean: bool | None = None  # leave out jumps and swaps (None: as the method has it)
    lowpass_hz: float | None = None
    # identify the subject's scales and offsets on the trial first (None: as ikfit.run does,
    # ikfit._pipeline.calibrates_by_default)
    calibrate: bool | None = None


METHODS = {
    "analytic": Method("analytic"),
    # plain least squares: no robust loss, the least prior, no cleaning, no limits
    "lsq": Method("lsq"),
    # the default: Cauchy loss with an adaptive scale, jump/swap cleaning, joint limits, the
    # velocity prior and hold (SolverOptions' defaults)
    "robust": Method("robust"),
}


def default_markers(skeleton: Skeleton, per_joint: int = 2, spread: float = 0.03,
                    seed: int = 0) -> list[Marker]:  # fmt: skip
    """``per_joint`` markers on every joint, at random offsets of ``spread`` x the figure's
    height (a cluster-like marker set for skeletons without a preset)."""
    rng = np.random.default_rng(seed)
    h = skeleton.height() * spread
    return [Marker(f"{j}_{k}", j, tuple(rng.normal(scale=h, size=3)))
            for j in skeleton.joint_names for k in range(per_joint)]  # fmt: skip


def synth(skeleton: Skeleton, channels: np.ndarray, markers: Sequence[Marker], *, rate: float,
          soft_tissue_mm: float | Mapping[str, float] = 10.0, noise_mm: float = 1.0,
          gaps: float = 0.03, swap: tuple[str, str, int, int] | None = None,
          misplace_mm: float = 10.0, seed: int = 0, name: str = "synthetic",
          config: Config | None = None) -> Trial:  # fmt: skip
    """A synthetic trial from a motion: markers in mm, BVH axes (Y up); the trial's config holds
    the *misplaced* nominal offsets (what a user would have), its truth the motion. ``config``:
    the config whose solver options (locked channels), limits and input settings the trial
    carries, e.g. the preset the markers come from (default: none of them)."""
    from ._kinematics import model_markers_batch
    from ._synth_artifacts import (
        drop_gaps,
        misplace_offsets,
        soft_tissue_artifact,
        swap_markers,
        white_noise,
    )

    mm = unit_scale(skeleton.unit, "mm")
    q = np.asarray(channels, dtype=float)
    markers = list(markers)
    p = model_markers_batch(MarkerModel.build(skeleton, markers), q)
    if soft_tissue_mm:
        p = p + soft_tissue_artifact(skeleton, q, markers, amplitude_mm=soft_tissue_mm,
                                     mm_per_unit=mm, seed=seed)  # fmt: skip
    p = white_noise(p, noise_mm, mm_per_unit=mm, seed=seed)
    if gaps:
        p = drop_gaps(p, gaps, seed=seed)
    names = [m.name for m in markers]
    if swap is not None:
        a, b, start, stop = swap
        p = swap_markers(p, names.index(a), names.index(b), start, stop)
    nominal = (
        misplace_offsets(markers, misplace_mm, mm_per_unit=mm, seed=seed)
        if misplace_mm
        else markers
    )
    data = MarkerData(tuple(names), p * mm, rate, unit="mm", up="y", source=name,
                      meta={"synthetic": True, "seed": seed})  # fmt: skip
    base = config if config is not None else Config(skeleton=skeleton, markers=())
    return Trial(name, data, base.replace(skeleton=skeleton, markers=tuple(nominal)), truth=q)


def observed_joints(skeleton: Skeleton, markers: Sequence[Marker]) -> np.ndarray:
    """Node indices the marker set observes: those with a marker on them or below them (an arm
    without markers has no measurable elbow, so it is left out of the joint-centre error)."""
    nodes = [skeleton.index(m.joint) for m in markers]
    return np.flatnonzero(skeleton.descendant_matrix()[:, nodes].any(axis=1))


def _configured(trial: Trial, m: Method) -> Config:
    cfg = method_config(trial.config, m.method)
    cfg = cfg.replace(solver=dataclasses.replace(cfg.solver, **dict(m.solver)),
                      input_lowpass_hz=m.lowpass_hz)  # fmt: skip
    if m.limits is not None:
        cfg = cfg.replace(limits=trial.config.limits if m.limits else {})
    if m.clean is not None:
        cfg = cfg.replace(input_clean=m.clean)
    return cfg


class Comparison(list):
    """The rows of ``compare`` (a list of dicts, one per method x trial), with each fit's
    channel values kept in ``curves[(trial name, method name)]`` for plotting."""

    def __init__(self, rows=(), curves=None, trials=()):
        super().__init__(rows)
        self.curves: dict[tuple[str, str], np.ndarray] = dict(curves or {})
        self.trials: dict[str, Trial] = {t.name: t for t in trials}

    def plot(self, out_png, trial: str | None = None, channels: Sequence | None = None,
             n: int = 6):  # fmt: skip
        """Joint-angle curves of every method on one trial (default: the first), truth dashed.
        ``channels``: ``(joint, channel)`` pairs; default the ``n`` fitted rotation channels
        (those the markers move, less locked ones) that move most in the truth (or in the first
        method's curves)."""
        from ._render import plot_methods

        if not self.trials:
            raise IkfitError("nothing compared: no curves to plot")
        name = trial if trial is not None else next(iter(self.trials))
        if name not in self.trials:
            raise IkfitError(f"no trial named {name!r}; compared: {', '.join(self.trials)}")
        t = self.trials[name]
        curves = {m: q for (tn, m), q in self.curves.items() if tn == name}
        sk = t.config.skeleton
        labels = sk.channel_labels()
        if channels is None:
            from ._fit.channels import free_channels

            ref = t.truth if t.truth is not None else next(iter(curves.values()))
            fitted = set(free_channels(MarkerModel.build(sk, list(t.config.markers)),
                                       t.config.solver).tolist())  # fmt: skip
            rot = [k for k, (_, c) in enumerate(labels) if c.endswith("rotation") and k in fitted]
            spread = np.nanstd(ref[:, rot], axis=0)
            cols = [rot[k] for k in np.argsort(-spread)[:n]]
        else:
            cols = [sk.channel_index(j, c) for j, c in channels]
        truth = t.truth[:, cols] if t.truth is not None else None
        return plot_methods({m: q[:, cols] for m, q in curves.items()},
                            [labels[c] for c in cols], out_png, rate=t.data.rate,
                            truth=truth)  # fmt: skip


def compare(trials: Sequence[Trial], methods: Mapping[str, Method] | None = None) -> Comparison:
    """Every trial fitted with every method: one row per (method, trial); see ``Comparison``."""
    from ._metrics import abnormal_rotations, joint_positions
    from ._pipeline import (
        calibrates_by_default,
        fit_prepared,
        measure_problems,
        prepare,
        self_calibrated,
    )

    methods = dict(METHODS if methods is None else methods)
    rows = Comparison(trials=trials)
    for trial in trials:
        for name, m in methods.items():
            cfg = _configured(trial, m)
            prep = prepare(trial.data, cfg)
            if m.calibrate or (m.calibrate is None and calibrates_by_default(cfg)):
                cfg, prep = self_calibrated(trial.data, prep, cfg)
            if m.method in ("robust", "lsq"):
                # a first fit compiles (the scan, the helpers of this shape): time a second one
                with contextlib.suppress(IkfitError):
                    fit_prepared(prep, cfg)
            t0 = time.perf_counter()
            try:
                res, sk = fit_prepared(prep, cfg)
            except IkfitError as e:
                rows.append({"trial": trial.name, "method": name, "error": str(e)})
                continue
            seconds = time.perf_counter() - t0
            rows.curves[(trial.name, name)] = res.channels
            row = {"trial": trial.name, "method": name, "frames": res.n_frames,
                   "marker_rms_mm": res.rms_mm(), "marker_max_mm": res.max_mm(),
                   # the whole fit of an already compiled method (a first chunk's time cannot
                   # be split into compiling and running: the chunk may be the whole trial)
                   "frames_per_s": res.n_frames / max(seconds, 1e-9),
                   "limit_hit_frames": int(res.at_limit.any(axis=1).sum())
                   if res.at_limit is not None else 0,
                   "not_converged": int((~res.converged).sum())}  # fmt: skip
            legs, rot = measure_problems(sk, res.channels, trial.config.limits)  # as run's
            row["leg_intersection_frames"] = None if legs is None else legs.n_frames_flagged
            row["abnormal_rotation_frames"] = rot.n_frames_flagged
            row["rotation_jumps"] = rot.n_real_jumps  # > 30 deg between frames, wraps aside
            row["outside_limit_samples"] = rot.n_out_of_limits
            if trial.truth is not None:
                true_sk = trial.config.skeleton
                # what the motion itself does: its own jumps are no fault of a fit
                row["truth_rotation_jumps"] = abnormal_rotations(true_sk, trial.truth).n_real_jumps
                seen = observed_joints(true_sk, trial.config.markers)
                est = joint_positions(sk, res.channels)[:, seen]
                ref = joint_positions(true_sk, trial.truth)[:, seen]
                row["joint_centre_error_mm"] = float(
                    np.linalg.norm(est - ref, axis=2).mean() * unit_scale(true_sk.unit, "mm")
                )
                err = wrap180(res.channels - trial.truth)  # an angle 360 degrees on is the same
                for (j, c), e in zip(true_sk.channel_labels(), err.T, strict=True):
                    if c.endswith("rotation") and np.any(
                        trial.truth[:, true_sk.channel_index(j, c)]
                    ):
                        row[f"rmse_deg:{j}:{c}"] = float(np.sqrt(np.mean(e**2)))
            rows.append(row)
    return rows


def rows_to_markdown(rows: Sequence[dict], columns: Sequence[str] | None = None) -> str:
    cols = list(columns or [c for c in rows[0] if not c.startswith("rmse_deg:")])
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        out.append("| " + " | ".join(_cell(r.get(c)) for c in cols) + " |")
    return "\n".join(out)


def rows_to_csv(rows: Sequence[dict], path) -> None:

    cols = list(dict.fromkeys(c for r in rows for c in r))
    with atomic_write(path) as f:
        f.write(",".join(cols) + "\n")
        for r in rows:
            f.write(",".join(_cell(r.get(c)).replace(",", ";") for c in cols) + "\n")


def _cell(v) -> str:
    if isinstance(v, float):
        return f"{v:.3f}"
    return "" if v is None else str(v)
