"""Subject calibration: segment scale factors and per-marker offsets from data.

Markers sit on skin, not on joint centres, and people are not the size of the preset's figure.
Calibration alternates (a) pose fits of a spread of frames with the current skeleton and marker
offsets and (b) one linear least-squares solve for the scales and offsets with the poses held:
with every rotation fixed, a marker's world position

    p_m = t_root + sum_a s_g(a) * R_parent(a) @ OFFSET_a + R_joint(m) @ o_m

is linear in the scale factors ``s`` (one per segment, shared by Left/Right twins when
``symmetric``) and in the offsets ``o_m`` (in the marker's joint frame, skeleton units). Priors pull
each scale toward 1 and each offset toward its nominal placement in the config, the offset prior
weighted by the marker's ``stiffness`` (anatomical landmarks stiffer than tracking or cluster
markers); offsets are capped at ``cap_mm`` from nominal. This generalises the paper's single
coefficient k (eqs. 12-13) to one factor per segment.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Sequence

import numpy as np

from ._config import Config
from ._errors import IkfitError
from ._kinematics import MarkerModel, forward_kinematics
from ._markers import Marker
from ._skeleton import Skeleton, is_rotation
from ._units import unit_scale
from .solvers._least_squares import SolverOptions, fit

_SIDE = re.compile(r"^(Left|Right|L|R|l|r)(?=[A-Z _.]|$)|(_l|_r|\.L|\.R)$")


@dataclasses.dataclass(frozen=True, eq=False)
class Subject:
    """A calibrated subject: the scaled skeleton and the markers with calibrated offsets."""

    skeleton: Skeleton
    markers: tuple[Marker, ...]
    scales: dict[str, float]  # segment (joint whose OFFSET is scaled) -> factor
    rms_mm: float  # marker RMS of the final pose fits on the calibration frames
    frames: np.ndarray  # the frames used

    def config(self, base: Config) -> Config:
        """``base`` with this subject's skeleton and markers (solver, limits kept)."""
        return base.replace(skeleton=self.skeleton, markers=self.markers)


def _twin(name: str) -> str:
    """The name with its side marker removed, so Left/Right twins share a scale group."""
    return _SIDE.sub("", name)


def scale_groups(skeleton: Skeleton, symmetric: bool = True) -> list[list[int]]:
    """Node indices whose OFFSET one scale factor multiplies (non-root nodes with a non-zero
    OFFSET and no position channels), grouped by Left/Right twin when ``symmetric``."""
    groups: dict[str, list[int]] = {}
    for i, (name, parent, chans) in enumerate(
        zip(skeleton.names, skeleton.parents, skeleton.channels, strict=True)
    ):
        if parent < 0 or not np.any(skeleton.offsets[i]) or any(not is_rotation(c) for c in chans):
            continue
        groups.setdefault(_twin(name) if symmetric else name, []).append(i)
    return list(groups.values())


def gauge_axes(
    skeleton: Skeleton, joints, lock: tuple[str, ...] = ()
) -> dict[int, np.ndarray | None]:
    """The rotations of each marker-carrying node's frame that marker data cannot see: ``{node:
    unit axis}`` (rotations about that axis in the node's frame) or ``{node: None}`` (every
    rotation); nodes whose frame the data pins are left out.

    Rotating node j's frame by G (``R_j -> R_j G``) while every child turns back by G^T leaves
    every marker in the world where it was if the offsets of j's markers turn by G^T too, as long
    as G keeps the OFFSET of each child that carries markers below it (G c = c): a segment with
    one such child (a thigh: the knee) can spin about its bone axis, a segment with none (a
    hand) any way, a segment with two non-parallel ones (a thorax with neck and arms) not at
    all. Both j and the children G acts on need three free rotation channels to take it up.
    """
    locked = {x.split(":", 1)[0] for x in lock}
    carries = np.zeros(skeleton.n_nodes, dtype=bool)
    carries[list(joints)] = True
    below = skeleton.descendant_matrix() @ carries  # markers in each node's subtree

    def three_free(i):
        rot = [c for c in skeleton.channels[i] if is_rotation(c)]
        return len(rot) == 3 and skeleton.names[i] not in locked

    out: dict[int, np.ndarray | None] = {}
    for j in sorted(set(int(i) for i in joints)):
        kids = [c for c in skeleton.children(j) if below[c]]
        if not three_free(j) or not all(three_free(c) for c in kids):
            continue
        dirs = np.array([skeleton.offsets[c] for c in kids if np.any(skeleton.offsets[c])])
        dirs = dirs.reshape(-1, 3)
        norms = np.linalg.norm(dirs, axis=1)
        if dirs.size == 0:
            out[j] = None
            continue
        d = dirs / norms[:, None]
        if np.linalg.svd(d, compute_uv=False)[1:].max(initial=0.0) < 1e-6:  # all parallel
            out[j] = d[0]
    return out


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def remove_gauge(offsets, nominal, joints, gauges, weight) -> np.ndarray:
    """``offsets`` with the markers of each node in ``gauges`` (see :func:`gauge_axes`) turned
    together by the unseen rotation that best brings them back to ``nominal`` (least squares,
    weighted by ``weight``, each marker's stiffness). The poses refitted after take the rotation
    up, so the data is explained as before, but the segment frame cannot drift."""
    out = np.array(offsets, dtype=float)
    joints = np.asarray(joints)
    for node, axis in gauges.items():
        idx = np.flatnonzero(joints == node)
        o, n, w = out[idx], np.asarray(nominal)[idx], np.asarray(weight, dtype=float)[idx]
        if axis is not None:
            o_p = o - np.outer(o @ axis, axis)
            n_p = n - np.outer(n @ axis, axis)
            sin = np.sum(w * (np.cross(o_p, n_p) @ axis))
            cos = np.sum(w * np.sum(o_p * n_p, axis=1))
            rot = _rotation(axis, float(np.arctan2(sin, cos)))
        elif np.linalg.matrix_rank(o, tol=1e-9 * max(np.abs(o).max(), 1e-12)) >= 2:
            u, _, vt = np.linalg.svd((o * w[:, None]).T @ n)  # Kabsch about the joint
            rot = vt.T @ np.diag([1.0, 1.0, np.sign(np.linalg.det(vt.T @ u.T))]) @ u.T
        else:  # one direction: the smallest turn onto nominal's
            a, b = (w @ o), (w @ n)
            cross = np.cross(a, b)
            if np.linalg.norm(cross) < 1e-12:
                continue
            rot = _rotation(cross / np.linalg.norm(cross),
                            float(np.arctan2(np.linalg.norm(cross), a @ b)))  # fmt: skip
        out[idx] = o @ rot.T
    return out


def _linear_solve(model, markers, channels, measured, groups, stiffness, nominal, scale_w, base):
    """Scales (relative to the ``base`` OFFSETs) and offsets that best explain ``measured`` with
    every rotation of ``channels`` held."""
    sk = model.skeleton
    n_g, n_m = len(groups), len(markers)
    group_of = {i: g for g, idx in enumerate(groups) for i in idx}
    import jax

    fk = jax.jit(jax.vmap(lambda q: forward_kinematics(sk, q)))
    pose = fk(np.asarray(channels))
    rot = np.asarray(pose.rotations)  # (F, nodes, 3, 3)
    pos = np.asarray(pose.positions)
    rows_a, rows_b = [], []
    for f in range(len(channels)):
        for m, j in enumerate(model.joints):
            y = measured[f, m]
            if not np.isfinite(y).all():
                continue
            a = np.zeros((3, n_g + 3 * n_m))
            known = np.zeros(3)
            chain = sk.ancestors(j)  # j up to the root
            for node in chain:
                parent = sk.parents[node]
                if parent < 0:
                    known += pos[f, node]  # the root's translation
                elif node in group_of:
                    a[:, group_of[node]] += rot[f, parent] @ base[node]
                else:
                    known += pos[f, node] - pos[f, parent]  # unscaled link
            a[:, n_g + 3 * m : n_g + 3 * m + 3] = rot[f, j] * markers[m].weight ** 0.5
            a[:, :n_g] *= markers[m].weight ** 0.5
            rows_a.append(a)
            rows_b.append((y - known) * markers[m].weight ** 0.5)
    # priors: scales toward 1, offsets toward nominal (weighted by stiffness)
    prior_a = np.zeros((n_g + 3 * n_m, n_g + 3 * n_m))
    prior_b = np.zeros(n_g + 3 * n_m)
    prior_a[:n_g, :n_g] = np.eye(n_g) * scale_w
    prior_b[:n_g] = scale_w
    for m in range(n_m):
        sl = slice(n_g + 3 * m, n_g + 3 * m + 3)
        prior_a[sl, sl] = np.eye(3) * stiffness[m]
        prior_b[sl] = stiffness[m] * nominal[m]
    a = np.concatenate(rows_a + [prior_a])
    b = np.concatenate(rows_b + [prior_b])
    x, *_ = np.linalg.lstsq(a, b, rcond=None)
    return x[:n_g], x[n_g:].reshape(n_m, 3)


def calibrate(
    model: MarkerModel,
    positions: np.ndarray,
    *,
    options: SolverOptions = SolverOptions(),
    limits: dict | None = None,
    stiffness: dict[str, float] | None = None,
    n_frames: int = 20,
    iterations: int = 25,
    symmetric: bool = True,
    cap_mm: float = 40.0,
    scale_range: tuple[float, float] = (0.6, 1.6),
    q_init: np.ndarray | None = None,
    fit_scales: bool = True,
    fit_offsets: bool = True,
    relax: float = 1.0,
    markers: Sequence[Marker] | None = None,
    gauge: bool = True,
) -> Subject:
    """Calibrate scales and marker offsets on a spread of ``n_frames`` frames of ``positions``
    ((frames, markers, 3), skeleton units, Y up; a static trial or the trial itself).

    ``markers``: the config's rows for the model's markers (matched by name), whose weight,
    ``stiffness`` and ``slack_mm`` are used and kept (default: the model's, weight and stiffness
    1). ``stiffness`` (``{name: value}``) overrides the markers' own. ``gauge`` removes, after
    every offset update, the rotation of each segment's markers that the data cannot see
    (:func:`gauge_axes`, :func:`remove_gauge`); without it the alternation lets a thigh's frame
    spin about the femur, and the knee angles with it.
    """
    sk0 = model.skeleton
    valid_frames = np.flatnonzero(np.isfinite(positions).all(axis=2).sum(axis=1) >= 3)
    if valid_frames.size == 0:
        raise IkfitError("calibration: no frame has 3 or more markers")
    pick = valid_frames[
        np.linspace(0, valid_frames.size - 1, min(n_frames, valid_frames.size)).round().astype(int)
    ]
    pick = np.unique(pick)
    meas = positions[pick]
    by_name = {m.name: m for m in (markers or ())}
    markers = [dataclasses.replace(by_name.get(m.name, m), joint=m.joint, offset=m.offset)
               for m in model.markers()]  # fmt: skip
    nominal = np.array([m.offset for m in markers], dtype=float)
    raw_stiff = np.array([(stiffness or {}).get(m.name, m.stiffness) for m in markers], float)
    stiff = raw_stiff
    stiff = np.sqrt(stiff * len(pick) / 10.0)  # stiffness 1: like a tenth of the frames
    groups = scale_groups(sk0, symmetric)
    gauges = gauge_axes(sk0, model.joints, options.lock) if gauge else {}
    scale_w = np.sqrt(len(pick) * len(markers) / 50.0) * 0.05 * sk0.height()
    cap = cap_mm * unit_scale("mm", sk0.unit)
    # The calibration frames lie far apart, so each pose fit starts from another frame's pose:
    # a robust loss would weigh every marker by its distance from that start and discount them
    # all. The frames' outliers are for the cleaning before (jumps, swaps) to leave out.
    opts = dataclasses.replace(options, max_steps=max(options.max_steps, 60), robust="none")
    scales = np.ones(len(groups))
    offsets = nominal.copy()
    current = model
    q = q_init
    res = None
    for _ in range(iterations):
        prev_scales, prev_offsets = scales.copy(), offsets.copy()
        res = fit(current, meas, options=opts, limits=limits, q_init=q)
        q = res.channels[0]
        scales, offsets = _linear_solve(
            current, markers, res.channels, meas, groups,
            stiff if fit_offsets else stiff * 0 + 1e6, nominal, scale_w if fit_scales else 1e6,
            np.asarray(sk0.offsets, dtype=float),
        )  # fmt: skip
        # ``relax`` > 1 over-relaxes the alternation (the poses, fitted with the previous
        # skeleton, absorb part of any length change, so plain alternation converges linearly);
        # with offsets and scales both free it oscillates, so the default is plain (1.0).
        scales = prev_scales + relax * (scales - prev_scales)
        offsets = prev_offsets + relax * (offsets - prev_offsets)
        if not fit_scales:
            scales = np.ones(len(groups))
        if not fit_offsets:
            offsets = nominal.copy()
        elif gauges:
            offsets = remove_gauge(offsets, nominal, model.joints, gauges, raw_stiff)
        scales = np.clip(scales, *scale_range)
        delta = offsets - nominal
        norm = np.linalg.norm(delta, axis=1, keepdims=True)
        offsets = nominal + delta * np.minimum(1.0, cap / np.maximum(norm, 1e-12))
        new_off = np.array(sk0.offsets, dtype=float)
        for g, idx in enumerate(groups):
            new_off[idx] = sk0.offsets[idx] * scales[g]
        markers = [
            dataclasses.replace(m, offset=tuple(map(float, o)))
            for m, o in zip(markers, offsets, strict=True)
        ]
        current = MarkerModel.build(sk0.with_offsets(new_off), markers)
    final = fit(current, meas, options=opts, limits=limits, q_init=q)
    names = {sk0.names[idx[0]]: float(scales[g]) for g, idx in enumerate(groups)}
    return Subject(skeleton=current.skeleton, markers=tuple(markers), scales=names,
                   rms_mm=final.rms_mm(), frames=pick)  # fmt: skip


def subject_toml(subject: Subject, base: Config, bvh_name: str) -> str:
    """A complete config for the subject: its skeleton BVH (written beside), calibrated markers,
    and the base config's [input], [solver] and [limits]."""
    from ._config import config_toml

    header = ["ikfit subject calibration: use with  ikfit run TRIAL --subject THIS.toml",
              f"from config {base.name or base.path}; marker RMS on the calibration frames "
              f"{subject.rms_mm:.2f} mm", "segment scale factors: " + ", ".join(
                  f"{k} {v:.3f}" for k, v in subject.scales.items())]  # fmt: skip
    return config_toml(subject.config(base), bvh_name, header=header)
