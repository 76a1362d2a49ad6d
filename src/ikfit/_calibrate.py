"""Subject calibration: the subject's model identified from the data -- segment scales and marker
offsets -- estimated jointly with the poses of a spread of frames (of a static trial or of the
trial itself), with what makes them identifiable instead of overfitting.

It alternates (a) pose fits of the frames (``ikfit.fit`` with ``independent`` frames: each from
its own last pose, no velocity prior between them) with the current model and (b) one linear
least-squares solve for scales and offsets with the poses held: with every rotation fixed, a
marker's world position

    p_m = t_root + sum_a s_g(a) * R_parent(a) @ OFFSET_a + R_joint(m) @ o_m

is linear in the scale factors ``s`` (one per segment, shared by Left/Right twins when
``symmetric``) and in the offsets ``o_m`` (in the marker's joint frame, skeleton units). What
pins them (learnt from AddBiomechanics and gait-lab practice):

- **Scales** lie within about 10 % of one scale shared by the whole figure (a hierarchical
  prior: each segment's toward the mean of all, the mean itself only loosely toward 1): a
  subject taller or shorter than the preset's figure is scaled as a whole, a segment only where
  the data insist. The nominal offsets of the markers scale with the figure too.
- **Bony landmarks** (every marker unless marked ``tracking``) are held near their nominal
  placement, 10 mm being one prior unit, times the marker's ``stiffness``; **tracking markers**
  (wands and clusters, ``tracking = true``) turn freely about their segment's long axis (where
  a thigh wand sits around the thigh is placement, not anatomy) and are held more loosely
  otherwise; markers **only named** (``estimated``) start at the middle of their segment's bone
  and are found from the data.
- **Hinge-like knees** during calibration: a knee's ab/adduction and twist are pulled toward 0
  (``hinge_channels``), so marker misplacement goes into offsets, not into joint angles, and the
  knee's flexion axis pins the spin of the thigh and shank frames; the flexion zero is the
  skeleton's own, the long axes through the joint centres (the OFFSETs' directions are never
  changed, only their lengths).
- Each segment whose marker frame the data cannot see otherwise (:func:`gauge_axes`: a spin
  about its bone axis, away from the hinges) is turned back toward nominal after every solve
  (:func:`remove_gauge`).

Each prior's weight grows with the number of frames, so its pull is the same for 10 frames or
100: one prior unit costs what ``PRIOR_MM`` of marker error in every frame costs.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from ._config import Config
from ._errors import IkfitError
from ._kinematics import MarkerModel, motion_poses
from ._markers import Marker
from ._metrics import _side_and_stem, find_legs
from ._skeleton import Skeleton, is_rotation
from ._units import unit_scale
from .solvers._least_squares import PLAIN_PRIOR, SolverOptions, fit

PRIOR_MM = 3.0  # one prior unit costs this marker error (mm) in every calibration frame
SCALE_SIGMA = 0.10  # a segment's scale within about this of the figure's
FIGURE_SIGMA = 0.5  # the figure's scale, loosely toward the preset's size
LANDMARK_MM = 10.0  # a landmark's offset: one prior unit this far from nominal
TRACKING_MM = 25.0  # a tracking marker's, radially and along the bone (its spin is free)
FREE_MM = 1000.0  # an estimated marker's, and a tracking marker's spin
HINGE_MM_PER_DEG = 3.0  # a knee's ab/adduction and twist in calibration: a degree costs this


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
    """The name without its side, so Left/Right twins share a scale group (the side rules of
    ``ikfit._metrics``, the ones that find the legs)."""
    side, stem = _side_and_stem(name)
    return stem if side is not None else name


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


def hinge_channels(skeleton: Skeleton) -> list[int]:
    """The channels of a hinge-like knee that are not its flexion: each knee's (found by name,
    ``find_legs``: the joint the shank hangs from) rotation channels but the one whose axis at
    rest lies closest to the line through the two hip joints (the lateral axis, about which a
    knee flexes). Empty where the legs are not found."""
    try:
        legs = find_legs(skeleton)
    except IkfitError:
        return []
    rest = skeleton.rest_positions()
    hips = [skeleton.index(legs[side][0][0]) for side in ("left", "right")]
    lateral = rest[hips[0]] - rest[hips[1]]
    if np.linalg.norm(lateral) < 1e-9:
        return []
    lateral = lateral / np.linalg.norm(lateral)
    out = []
    for side in ("left", "right"):
        knee = skeleton.index(legs[side][1][0])
        chans = [(k, c) for k, c in enumerate(skeleton.channels[knee]) if is_rotation(c)]
        if len(chans) < 2:
            continue
        # at rest every rotation is the identity: a channel's axis is its own X, Y or Z
        flex = max(chans, key=lambda kc: abs(lateral["XYZ".index(kc[1][0])]))
        out += [int(skeleton.channel_start[knee]) + k for k, c in chans if (k, c) != flex]
    return out


def _pick(valid: np.ndarray, n: int) -> np.ndarray:
    """Up to ``n`` frames spread over the trial among those that see the most markers (at
    least 90 % of the best frame's count, and at least 3)."""
    count = valid.sum(axis=1)
    good = np.flatnonzero(count >= max(3, 0.9 * count.max()))
    if good.size == 0:
        raise IkfitError("calibration: no frame has 3 or more markers")
    take = np.linspace(0, good.size - 1, min(n, good.size)).round().astype(int)
    return np.unique(good[take])


def _bone_axis(skeleton: Skeleton, node: int, carries: np.ndarray) -> np.ndarray | None:
    """Unit direction of the segment's bone in its own frame (its one child below which markers
    sit, or its only child), None where it has none or several."""
    below = skeleton.descendant_matrix().astype(int) @ carries.astype(int)
    kids = [c for c in skeleton.children(node) if np.any(skeleton.offsets[c])]
    with_markers = [c for c in kids if below[c]]
    kids = with_markers or kids
    if len(kids) != 1:
        return None
    d = np.asarray(skeleton.offsets[kids[0]], dtype=float)
    return d / np.linalg.norm(d)


def _offset_precisions(skeleton, model, markers, nominal) -> np.ndarray:
    """(markers, 3, 3) the prior's precision on each offset, in one-per-mm^2-of-prior-unit terms
    (``LANDMARK_MM``, ``TRACKING_MM`` / free spin, ``FREE_MM``), times the marker's stiffness."""
    mm = unit_scale("mm", skeleton.unit)
    carries = np.zeros(skeleton.n_nodes, dtype=bool)
    carries[list(model.joints)] = True
    out = np.zeros((len(markers), 3, 3))
    for k, (m, j) in enumerate(zip(markers, model.joints, strict=True)):
        if m.estimated:
            out[k] = np.eye(3) / (FREE_MM * mm) ** 2
            continue
        if not m.tracking:
            out[k] = np.eye(3) * m.stiffness / (LANDMARK_MM * mm) ** 2
            continue
        prec = np.eye(3) * m.stiffness / (TRACKING_MM * mm) ** 2
        axis = _bone_axis(skeleton, j, carries)
        if axis is not None:
            radial = nominal[k] - (nominal[k] @ axis) * axis
            if np.linalg.norm(radial) > 1e-6 * max(skeleton.height(), 1.0):
                t = np.cross(axis, radial / np.linalg.norm(radial))  # the spin's direction
                prec += np.outer(t, t) * (1.0 / (FREE_MM * mm) ** 2 - prec[0, 0])
        out[k] = prec
    return out


def _design(model: MarkerModel, channels: np.ndarray, groups, base: np.ndarray):
    """With the poses ``channels`` (frames, C) held: ``(A_s (F, M, 3, G), R (F, M, 3, 3),
    known (F, M, 3))`` such that marker m's world position is ``A_s @ s + R @ o_m + known``."""
    sk = model.skeleton
    rot, pos = motion_poses(sk, channels)
    n_f, n_m = len(channels), len(model.joints)
    group_of = {i: g for g, idx in enumerate(groups) for i in idx}
    a_s = np.zeros((n_f, n_m, 3, len(groups)))
    known = np.zeros((n_f, n_m, 3))
    for m, j in enumerate(model.joints):
        for node in sk.ancestors(j):  # j up to the root
            parent = sk.parents[node]
            if parent < 0:
                known[:, m] += pos[:, node]  # the root's translation
            elif node in group_of:
                a_s[:, m, :, group_of[node]] += rot[:, parent] @ base[node]
            else:
                known[:, m] += pos[:, node] - pos[:, parent]  # a link no scale changes
    return a_s, rot[:, list(model.joints)], known


def _linear_solve(model, channels, measured, weights, groups, base, nominal, precision,
                  n_samples, mm_unit, fit_scales=True, fit_offsets=True):  # fmt: skip
    """Scales and offsets that best explain ``measured`` (frames, M, 3; NaN gaps) with every
    rotation of ``channels`` held, under the priors (module docstring). ``weights`` (frames, M):
    each sample's weight (marker weight x robust weight, 0 for gaps)."""
    n_g, n_m = len(groups), len(model.joints)
    a_s, rot, known = _design(model, channels, groups, base)
    w = np.where(np.isfinite(measured).all(axis=2), weights, 0.0)
    b = np.where(np.isfinite(measured), measured, 0.0) - known
    n = n_g + 3 * n_m
    lhs = np.zeros((n, n))
    rhs = np.zeros(n)
    lhs[:n_g, :n_g] = np.einsum("fm,fmig,fmih->gh", w, a_s, a_s)
    rhs[:n_g] = np.einsum("fm,fmig,fmi->g", w, a_s, b)
    cross = np.einsum("fm,fmig,fmij->gmj", w, a_s, rot).reshape(n_g, 3 * n_m)  # s x o
    lhs[:n_g, n_g:] = cross
    lhs[n_g:, :n_g] = cross.T
    w_m = w.sum(axis=0)  # R^T R = I
    for m in range(n_m):
        sl = slice(n_g + 3 * m, n_g + 3 * m + 3)
        lhs[sl, sl] += np.eye(3) * w_m[m]
    rhs[n_g:] = np.einsum("fm,fmij,fmi->mj", w, rot, b).reshape(-1)
    # Priors, one unit costing PRIOR_MM of marker error in every frame.
    unit = (PRIOR_MM * mm_unit) ** 2
    mean = np.ones(n_g) / max(n_g, 1)
    if n_g:
        lam = unit * n_samples  # scales: about every sample
        dev = np.eye(n_g) - np.outer(np.ones(n_g), mean)  # s_g - mean(s)
        lhs[:n_g, :n_g] += lam * (dev.T @ dev / SCALE_SIGMA**2
                                  + np.outer(mean, mean) / FIGURE_SIGMA**2)  # fmt: skip
        rhs[:n_g] += lam * mean / FIGURE_SIGMA**2  # the figure toward the preset's size
        if not fit_scales:
            lhs[:n_g, :n_g] += 1e12 * np.eye(n_g)
            rhs[:n_g] += 1e12
    frames = max(len(channels), 1)
    for m in range(n_m):
        sl = slice(n_g + 3 * m, n_g + 3 * m + 3)
        prec = precision[m] * unit * frames * (1e12 if not fit_offsets else 1.0)
        # prior residual o_m - mean(s) * nominal_m: the nominal placement scales with the figure
        coupling = -np.outer(nominal[m], mean)  # d(residual)/d(s)
        lhs[sl, sl] += prec
        lhs[sl, :n_g] += prec @ coupling
        lhs[:n_g, sl] += coupling.T @ prec
        lhs[:n_g, :n_g] += coupling.T @ prec @ coupling
    x = np.linalg.solve(lhs, rhs)
    return x[:n_g], x[n_g:].reshape(n_m, 3)


def _initial_offsets(skeleton: Skeleton, model: MarkerModel, markers) -> np.ndarray:
    """Nominal offsets; a marker only named starts at the middle of its segment's bone."""
    carries = np.zeros(skeleton.n_nodes, dtype=bool)
    carries[list(model.joints)] = True
    out = np.array([m.offset for m in markers], dtype=float).reshape(-1, 3)
    for k, (m, j) in enumerate(zip(markers, model.joints, strict=True)):
        if m.estimated:
            kids = [c for c in skeleton.children(j) if np.any(skeleton.offsets[c])]
            out[k] = 0.5 * np.mean([skeleton.offsets[c] for c in kids], axis=0) if kids else 0.0
    return out


def _robust_weights(residual: np.ndarray) -> np.ndarray:
    """Cauchy weights of each sample's distance (frames, M), the scale twice the median."""
    d = np.where(np.isfinite(residual), residual, np.nan)
    c = max(2.0 * float(np.nanmedian(d)), 1e-9) if np.isfinite(d).any() else 1.0
    return np.where(np.isfinite(d), 1.0 / (1.0 + (np.nan_to_num(d) / c) ** 2), 0.0)


def calibrate(
    model: MarkerModel,
    positions: np.ndarray,
    *,
    options: SolverOptions = SolverOptions(),
    limits: dict | None = None,
    stiffness: dict[str, float] | None = None,
    n_frames: int = 40,
    iterations: int = 12,
    symmetric: bool = True,
    cap_mm: float = 60.0,
    scale_range: tuple[float, float] = (0.6, 1.6),
    q_init: np.ndarray | None = None,
    fit_scales: bool = True,
    fit_offsets: bool = True,
    markers: Sequence[Marker] | None = None,
    gauge: bool = True,
    hinge: bool = True,
    tolerance_mm: float = 0.2,
) -> Subject:
    """Calibrate scales and marker offsets on a spread of ``n_frames`` frames of ``positions``
    ((frames, markers, 3), skeleton units, Y up; a static trial or the trial itself), jointly
    with their poses (module docstring).

    ``markers``: the config's rows for the model's markers (matched by name), whose weight,
    ``stiffness``, ``slack_mm``, ``tracking`` and ``estimated`` are used and kept (default: the
    model's, landmarks of stiffness 1). ``stiffness`` (``{name: value}``) overrides the markers'
    own. ``hinge``: hold the knees hinge-like while calibrating (``hinge_channels``). ``gauge``
    removes the rotations of a segment's markers the data cannot see (``gauge_axes``). It stops
    when no offset moves more than ``tolerance_mm`` in an iteration, or after ``iterations``.
    Non-estimated offsets stay within ``cap_mm`` of nominal (scaled with the figure)."""
    sk0 = model.skeleton
    pick = _pick(np.isfinite(positions).all(axis=2), n_frames)
    meas = positions[pick]
    by_name = {m.name: m for m in (markers or ())}
    markers = [dataclasses.replace(by_name.get(m.name, m), joint=m.joint, offset=m.offset)
               for m in model.markers()]  # fmt: skip
    if stiffness:
        markers = [dataclasses.replace(m, stiffness=float(stiffness.get(m.name, m.stiffness)))
                   for m in markers]  # fmt: skip
    nominal = _initial_offsets(sk0, model, markers)
    precision = _offset_precisions(sk0, model, markers, nominal)
    mm_unit = unit_scale("mm", sk0.unit)
    groups = scale_groups(sk0, symmetric)
    base = np.asarray(sk0.offsets, dtype=float)
    w_marker = np.array([m.weight for m in markers], dtype=float)
    priors = {}
    hinged: set[int] = set()
    if hinge:
        for c in hinge_channels(sk0):
            priors[c] = HINGE_MM_PER_DEG * mm_unit
            node = next(i for i in range(sk0.n_nodes) if sk0.channel_start[i] <= c
                        < sk0.channel_start[i] + len(sk0.channels[i]))  # fmt: skip
            hinged.update({node, sk0.parents[node]})
    gauges = gauge_axes(sk0, model.joints, options.lock) if gauge else {}
    gauges = {k: v for k, v in gauges.items() if k not in hinged}
    estimated = np.array([m.estimated for m in markers])
    # Independent frames: each from its own last pose, the least prior, a few passes at first.
    opts = dataclasses.replace(options, prior=PLAIN_PRIOR, max_steps=max(options.max_steps, 60))
    first = dataclasses.replace(opts, first_max_steps=5 * opts.max_steps)
    later = dataclasses.replace(opts, first_max_steps=opts.max_steps)
    scales = np.ones(len(groups))
    offsets = nominal.copy()
    current = _subject_model(sk0, groups, scales, markers, offsets)
    starts = None
    res = None
    cap = cap_mm * mm_unit
    for it in range(iterations):
        # a marker only named weighs nothing in the first poses, where its offset is a guess,
        # unless too few others remain
        w_fit = w_marker * np.where(estimated & (it == 0) & ((~estimated).sum() >= 3), 0.0, 1.0)
        if starts is None and q_init is not None:
            starts = np.repeat(np.asarray(q_init, float)[None], len(pick), axis=0)
        res = fit(current, meas, weights=w_fit, options=first if starts is None else later,
                  limits=limits, independent=True, starts=starts, priors=priors)  # fmt: skip
        starts = res.channels
        robust = _robust_weights(res.residual_mm) * w_marker[None, :]
        new_scales, new_offsets = _linear_solve(
            current, res.channels, meas, robust, groups, base, nominal, precision,
            int(np.isfinite(meas).all(axis=2).sum()), mm_unit, fit_scales, fit_offsets,
        )  # fmt: skip
        new_scales = np.clip(new_scales, *scale_range) if fit_scales else np.ones(len(groups))
        if gauges and fit_offsets:
            new_offsets = remove_gauge(new_offsets, nominal * new_scales.mean(), model.joints,
                                       gauges, [m.stiffness for m in markers])  # fmt: skip
        target = nominal * new_scales.mean()
        delta = new_offsets - target
        norm = np.linalg.norm(delta, axis=1, keepdims=True)
        capped = target + delta * np.minimum(1.0, cap / np.maximum(norm, 1e-12))
        new_offsets = np.where(estimated[:, None], new_offsets, capped)
        moved = float(np.max(np.linalg.norm(new_offsets - offsets, axis=1))) / mm_unit
        moved_scale = float(np.max(np.abs(new_scales - scales))) if len(groups) else 0.0
        scales, offsets = new_scales, new_offsets
        current = _subject_model(sk0, groups, scales, markers, offsets)
        if it > 0 and moved < tolerance_mm and moved_scale < 1e-3:
            break
    final = fit(current, meas, weights=w_marker, options=later, limits=limits,
                independent=True, starts=starts)  # fmt: skip
    markers = [dataclasses.replace(m, offset=tuple(map(float, o)), estimated=False)
               for m, o in zip(markers, offsets, strict=True)]  # fmt: skip
    names = {sk0.names[idx[0]]: float(scales[g]) for g, idx in enumerate(groups)}
    return Subject(skeleton=current.skeleton, markers=tuple(markers), scales=names,
                   rms_mm=final.rms_mm(), frames=pick)  # fmt: skip


def _subject_model(sk0: Skeleton, groups, scales, markers, offsets) -> MarkerModel:
    new_off = np.array(sk0.offsets, dtype=float)
    for g, idx in enumerate(groups):
        new_off[idx] = sk0.offsets[idx] * scales[g]
    rows = [dataclasses.replace(m, offset=tuple(map(float, o)))
            for m, o in zip(markers, offsets, strict=True)]  # fmt: skip
    return MarkerModel.build(sk0.with_offsets(new_off), rows)


def subject_toml(subject: Subject, base: Config, bvh_name: str) -> str:
    """A complete config for the subject: its skeleton BVH (written beside), calibrated markers,
    and the base config's [input], [solver] and [limits]."""
    from ._config import config_toml

    header = ["ikfit subject calibration: use with  ikfit run TRIAL --subject THIS.toml",
              f"from config {base.name or base.path}; marker RMS on the calibration frames "
              f"{subject.rms_mm:.2f} mm", "segment scale factors: " + ", ".join(
                  f"{k} {v:.3f}" for k, v in subject.scales.items())]  # fmt: skip
    return config_toml(subject.config(base), bvh_name, header=header)
