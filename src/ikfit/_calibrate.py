"""Subject calibration: the subject's model identified from the data -- segment scales and marker
offsets -- estimated jointly with the poses of a spread of frames (of a static trial or of the
trial itself), with what makes them identifiable instead of overfitting.

It first fits the frames' poses with the nominal model (``ikfit.fit`` with ``independent``
frames, in the trial's compiled program), then solves for everything at once: the poses of
``n_frames`` frames spread over the trial and the subject's parameters -- a scale factor per
segment (shared by Left/Right twins when ``symmetric``), a spin of each thigh, shank and foot
marker frame about its bone, and every marker's offset -- in one block Levenberg-Marquardt solve
(``_fit/schur_lm.SchurLevenbergMarquardt``: the poses are independent blocks coupled only
through the shared parameters, solved by their Schur complement), a few times, each with the
markers reweighted (Cauchy) by what of their residuals their offsets cannot take up. What pins
them (learnt from AddBiomechanics and gait-lab practice):

- **Scales** lie within about 10 % of one scale shared by the whole figure (a hierarchical
  prior: each segment's toward the mean of all, the mean itself only loosely toward 1): a
  subject taller or shorter than the preset's figure is scaled as a whole, a segment only where
  the data insist. The nominal offsets of the markers scale with the figure too.
- **Bony landmarks** (every marker unless marked ``tracking``) are held near their nominal
  placement, 10 mm being one prior unit, times the marker's ``stiffness`` (quadratic within 1.5
  units, linear beyond: a few markers far off is likelier than all a little); **tracking markers**
  (wands and clusters, ``tracking = true``) turn freely about their segment's long axis (where
  a thigh wand sits around the thigh is placement, not anatomy) and are held more loosely
  otherwise; markers **only named** (``estimated``) start at the middle of their segment's bone
  and are found from the data.
- **Hinge-like knees** during calibration: each knee's rotation is held to its flexion axis --
  the lateral axis made perpendicular to the leg's bones (``hinge_channels``), so a leg whose
  bones slant at rest flexes about the tilted axis its skeleton implies, whatever the knee's
  channel order -- so marker misplacement goes into offsets, not into joint angles, and the
  knee's axis pins the spin of the thigh and shank frames; the flexion zero is the skeleton's
  own, the long axes through the joint centres (a long bone's OFFSET direction is never changed,
  only its length). This is right for gait-lab knees and wrong for a subject whose knees truly
  move off that axis by tens of degrees (benchmarks/README.md, issue 14).
- **Segments without a long bone** (a pelvis: hips and trunk hang from it) are turned at the
  end to their bony landmarks (``landmark_turns``): their frame is what their landmarks define,
  as in every gait model, not what the optimiser drifted to.
- The spins are held loosely (``SPIN_SIGMA_DEG`` one prior unit), so a segment whose marker
  frame the data cannot orient stays near nominal (:func:`gauge_axes` names those segments).

Each prior's weight grows with the number of frames, so its pull is the same for 10 frames or
100: one prior unit costs what ``PRIOR_MM`` of marker error in every frame costs.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array

from ._config import Config, config_toml
from ._errors import IkfitError
from ._exported import filter_jit
from ._fit.channels import free_channels
from ._fit.driver import _setup, chunk_length, fit, trial_chunk
from ._fit.options import PLAIN_PRIOR, SolverOptions, channel_ref
from ._fit.problem import axis_rows, frame_rows, to_device
from ._fit.schur_lm import SchurLevenbergMarquardt, SharedJacobian
from ._kinematics import MarkerModel, model_markers_batch, motion_poses
from ._markers import Marker
from ._metrics import find_legs, joint_rotations
from ._rotations import DEG, kabsch
from ._skeleton import Skeleton, is_rotation
from ._units import unit_scale
from .io._labels import side_and_stem

PRIOR_MM = 3.0  # one prior unit costs this marker error (mm) in every calibration frame
SCALE_SIGMA = 0.10  # a segment's scale within about this of the figure's
FIGURE_SIGMA = 0.5  # the figure's scale, loosely toward the preset's size
LANDMARK_MM = 10.0  # a landmark's offset: one prior unit this far from nominal
TRACKING_MM = 25.0  # a tracking marker's, radially and along the bone (its spin is free)
FREE_MM = 1000.0  # an estimated marker's, and a tracking marker's spin
SPIN_SIGMA_DEG = 15.0  # a segment's marker frame turned about its bone (hinge_channels)
HINGE_MM_PER_DEG = 3.0  # a knee's ab/adduction and twist in calibration: a degree costs this
# calibration's reweighting trusts a marker this far from the model to be misplaced, not wrong
# (_robust_weights; on the shared captures calibration moves no landmark more than 50 mm)
PLACEMENT_MM = 80.0
HUBER_UNITS = 1.5  # a landmark's prior is quadratic within this many units, linear beyond
LANDMARK_TURN_ROUNDS = 10  # reweighting rounds of a landmark-defined segment's turn
MOVED_SAID_MM = 2 * LANDMARK_MM  # a landmark calibration moved this far is said (describe)
# A subject's figure against the preset's (segment scales are clipped to it): 0.4 is a toddler of
# 0.7 m on the presets' 1.74-1.78 m figures -- clinical gait labs see children of 3-5 years, 0.95-
# 1.1 m, 0.55-0.63 -- and 2.0 is beyond any adult. The same window tells a unit error from a body
# (``_pipeline.diagnostics.PLAUSIBLE_SCALE``): the nearest units, cm and inches, are 2.54 apart.
FIGURE_RANGE = (0.4, 2.0)


@dataclasses.dataclass(frozen=True, eq=False)
class Subject:
    """A calibrated subject: the scaled skeleton and the markers with calibrated offsets."""

    skeleton: Skeleton
    markers: tuple[Marker, ...]
    scales: dict[str, float]  # segment (joint whose OFFSET is scaled) -> factor
    rms_mm: float  # marker RMS of the final pose fits on the calibration frames
    frames: np.ndarray  # the frames used
    steps: int = 0  # the joint solve's steps, all reweighting rounds
    nominal_rms_mm: float = float("nan")  # the nominal model's, on the same frames
    # each landmark's distance (mm) from its nominal place (scaled with the figure); markers only
    # named and tracking markers (placed by the data) are not in it
    moved_mm: dict[str, float] = dataclasses.field(default_factory=dict)

    def config(self, base: Config) -> Config:
        """``base`` with this subject's skeleton and markers (solver, limits kept), marked
        calibrated (a run with it calibrates nothing more)."""
        return base.replace(skeleton=self.skeleton, markers=self.markers, calibrated=True)

    def describe(self) -> str:
        scales = list(self.scales.values())
        spread = f" (segments {min(scales):.3f}-{max(scales):.3f})" if scales else ""
        figure = f"figure scale {np.mean(scales):.3f}{spread}; " if scales else ""
        far = sorted(((mm, name) for name, mm in self.moved_mm.items() if mm >= MOVED_SAID_MM),
                     reverse=True)[:3]  # fmt: skip
        moved = ("; landmarks placed furthest from the config's places: "
                 + ", ".join(f"{name} {mm:.0f}" for mm, name in far) + " mm") if far else ""  # fmt: skip
        return (f"{len(self.frames)} frames: {figure}marker RMS {self.nominal_rms_mm:.1f} -> "
                f"{self.rms_mm:.1f} mm on them{moved}")


def _twin(name: str) -> str:
    """The name without its side, so Left/Right twins share a scale group (the side rules of
    ``ikfit._metrics``, the ones that find the legs)."""
    side, stem = side_and_stem(name)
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
    locked = {channel_ref(x)[0] for x in lock}  # a joint with any channel locked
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


def landmark_turns(skeleton: Skeleton, joints, markers, offsets, nominal) -> dict[int, np.ndarray]:
    """The turn that brings each landmark-defined segment's frame back to its bony landmarks:
    ``{node: R}``, R the rotation (weighted Kabsch, about the landmarks' centroid) that best
    takes the calibrated ``offsets`` of the node's landmarks onto their ``nominal`` placement.

    A segment with no long bone (:func:`_bone_axis`: several children carrying markers, as a
    pelvis has with its hips and trunk, or none) has no joint-centre line to define its
    orientation: gait models define it by its landmarks (the pelvis by the ASIS and PSIS or
    sacrum). Calibration may find its joint centres elsewhere relative to those landmarks,
    which is what it is for, but the frame turned with them as a whole (a walk barely tilts the
    pelvis, so the pelvis tilt and the hips' flexion zero trade off freely) is the gauge the
    landmarks pin: on the gait2354 walk the self-calibrated pelvis markers turned 8.7 deg about
    the hip axis and every hip flexion moved -8 deg against OpenSim's. Turning the frame (its
    markers' offsets and its children's OFFSETs by R; the poses take R^T up, so every marker and
    joint centre stays where it is in the room) restores the landmarks' definition. Segments with
    fewer than 3 non-collinear landmarks (``tracking`` and ``estimated`` markers are none) are
    left as they are. The turn is robust (iteratively reweighted, a Cauchy loss, its scale
    ``HUBER_UNITS`` prior units): a landmark calibration found far from its nominal place is a
    misplaced one, and the frame is mostly defined by the others (with the full body's CLAV
    50 mm off, a plain least-squares turn took the thorax 2-3 deg with it). With four landmarks
    and one of them off, the others do not always outvote it: a misplacement that a turn of the
    other three explains nearly as well is split between them."""
    carries = np.zeros(skeleton.n_nodes, dtype=bool)
    carries[list(joints)] = True
    joints = np.asarray(joints)
    mm, scale_mm = unit_scale("mm", skeleton.unit), HUBER_UNITS * LANDMARK_MM
    out: dict[int, np.ndarray] = {}
    for node in sorted(set(joints.tolist())):
        if _bone_axis(skeleton, node, carries) is not None:
            continue
        idx = [k for k in np.flatnonzero(joints == node)
               if not markers[k].tracking and not markers[k].estimated and markers[k].stiffness > 0]  # fmt: skip
        if len(idx) < 3:
            continue
        w = np.array([markers[k].stiffness * markers[k].weight for k in idx], dtype=float)
        b = np.asarray(nominal, float)[idx]
        sv = np.linalg.svd(b - np.average(b, axis=0, weights=w), compute_uv=False)
        if sv[1] < 1e-3 * max(sv[0], 1e-12):  # collinear: no orientation
            continue
        a = np.asarray(offsets, float)[idx]

        def miss(weights, a=a, b=b):  # R a ~ b about the centroids: each landmark's miss, mm
            rot, ca, cb = kabsch(np, a, b, weights)
            return np.asarray(rot), np.linalg.norm((a - ca) @ np.asarray(rot).T + cb - b, axis=1) / mm

        weights = w
        for _ in range(LANDMARK_TURN_ROUNDS):  # robust: Cauchy, its scale scale_mm
            rot, d = miss(weights)
            weights = w / (1.0 + (d / scale_mm) ** 2)
        out[node] = np.asarray(rot, dtype=float)
    return out


def _turn_markers(offsets, joints, turns) -> np.ndarray:
    """``offsets`` with the markers of each node in ``turns`` turned by its R."""
    out = np.array(offsets, dtype=float)
    joints = np.asarray(joints)
    for node, rot in turns.items():
        idx = np.flatnonzero(joints == node)
        out[idx] = out[idx] @ rot.T
    return out


def _rest_axis_channel(skeleton: Skeleton, node: int, direction: np.ndarray):
    """(index, channel) of the node's rotation channel whose axis at rest (its own X, Y or Z:
    every rest rotation is the identity) lies closest to ``direction``; None without any."""
    chans = [(k, c) for k, c in enumerate(skeleton.channels[node]) if is_rotation(c)]
    if not chans:
        return None
    return max(chans, key=lambda kc: abs(direction["XYZ".index(kc[1][0])]))


def hinge_channels(
    skeleton: Skeleton,
) -> tuple[list[int], dict[int, np.ndarray], dict[int, np.ndarray]]:
    """What calibration holds near zero, and the segments whose marker frames may turn for it.

    Channels: each knee's (``find_legs``: the joint the shank hangs from) rotation channels but
    its flexion (the one whose axis at rest lies closest to the line through the two hip
    joints, the lateral axis) -- a hinge-like knee -- and each ankle's twist about the shank
    (the channel closest to the shank's bone) -- the foot's progression, which tibial torsion
    turns by 20-40 degrees, measured from the foot's own markers. Segments: ``{node: unit axis
    in its frame}`` -- the thigh and shank about their bones, the foot about the shank's --
    whose markers turn together as the priors pull (the frames' spin is what the knee's axis
    and the foot's progression pin). Knees: ``{knee node: unit axis in the thigh's frame}``,
    each knee's flexion axis -- the lateral axis made perpendicular to the leg's bones (their
    mean rest direction) -- which the joint solve holds the knee's rotation to (``_Joint``: a
    knee that keeps this axis is a hinge about it, whatever its channels' order). A leg whose
    bones slant at rest (CMU's, 20 degrees in the frontal plane) flexes about that tilted axis,
    which its Euler channels show as ab/adduction and twist that follow the flexion; the channel
    priors, meant for the first poses only, hold those at 0. Empty where the legs are not
    found."""
    try:
        legs = find_legs(skeleton)
    except IkfitError:
        return [], {}, {}
    rest = skeleton.rest_positions()
    hips = [skeleton.index(legs[side][0][0]) for side in ("left", "right")]
    lateral = rest[hips[0]] - rest[hips[1]]
    if np.linalg.norm(lateral) < 1e-9:
        return [], {}, {}
    lateral = lateral / np.linalg.norm(lateral)
    channels: list[int] = []
    spins: dict[int, np.ndarray] = {}
    knees: dict[int, np.ndarray] = {}
    for side in ("left", "right"):
        (thigh, knee_name), (_, ankle_name) = legs[side]
        knee, ankle = skeleton.index(knee_name), skeleton.index(ankle_name)
        start = skeleton.channel_start
        flex = _rest_axis_channel(skeleton, knee, lateral)
        if flex is not None:
            channels += [int(start[knee]) + k for k, c in enumerate(skeleton.channels[knee])
                         if is_rotation(c) and k != flex[0]]  # fmt: skip
        shank_axis = np.asarray(skeleton.offsets[ankle], dtype=float)
        thigh_axis = np.asarray(skeleton.offsets[knee], dtype=float)
        if np.linalg.norm(shank_axis) > 0 and np.linalg.norm(thigh_axis) > 0:
            shank_axis = shank_axis / np.linalg.norm(shank_axis)
            twist = _rest_axis_channel(skeleton, ankle, shank_axis)
            if twist is not None:
                channels.append(int(start[ankle]) + twist[0])
            thigh_axis = thigh_axis / np.linalg.norm(thigh_axis)
            spins[skeleton.index(thigh)] = thigh_axis
            spins[knee] = shank_axis
            spins[ankle] = shank_axis
            bone = thigh_axis + shank_axis
            axis = lateral - (lateral @ bone) * bone / max(bone @ bone, 1e-12)
            if flex is not None and sum(is_rotation(c) for c in skeleton.channels[knee]) == 3:
                knees[knee] = axis / np.linalg.norm(axis)
    return channels, spins, knees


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
                  spins, n_samples, mm_unit, fit_scales=True, fit_offsets=True):  # fmt: skip
    """With every rotation of ``channels`` held, the scales ``s``, segment spins ``theta`` and
    offset deviations ``delta`` that best explain ``measured`` (frames, M, 3; NaN gaps) under
    the priors (module docstring), where marker m on node j sits at

        o_m = mean(s) * n_m + theta_j * (a_j x mean(s) n_m) + delta_m

    (``n_m`` its nominal placement, ``a_j`` the spin axis of ``spins``, the spin linearised).
    ``weights`` (frames, M): each sample's weight (marker weight x robust weight, 0 for gaps)."""
    joints = list(model.joints)
    n_g, n_m = len(groups), len(joints)
    spin_nodes = sorted(spins)
    n_j = len(spin_nodes)
    a_s, rot, known = _design(model, channels, groups, base)
    s_bar = 1.0  # the spin's linearisation: at the preset's size (a scale of ~1)
    w = np.where(np.isfinite(measured).all(axis=2), weights, 0.0)
    b = np.where(np.isfinite(measured), measured, 0.0) - known
    n = n_g + n_j + 3 * n_m
    design = np.zeros(w.shape + (3, n))
    rn = np.einsum("fmij,mj->fmi", rot, nominal)  # R n_m
    design[..., :n_g] = a_s + rn[..., None] / max(n_g, 1)
    for k, node in enumerate(spin_nodes):
        for m in (m for m, j in enumerate(joints) if j == node):
            t = np.cross(spins[node], s_bar * nominal[m])  # the spin moves the marker along t
            design[:, m, :, n_g + k] = rot[:, m] @ t
    for m in range(n_m):
        design[:, m, :, n_g + n_j + 3 * m : n_g + n_j + 3 * m + 3] = rot[:, m]
    sw = np.sqrt(w)[..., None]  # (F, M, 1)
    a_w = (design * sw[..., None]).reshape(-1, n)
    lhs = a_w.T @ a_w
    rhs = a_w.T @ (b * sw).reshape(-1)
    # Priors, one unit costing PRIOR_MM of marker error in every frame.
    unit = (PRIOR_MM * mm_unit) ** 2
    frames = max(len(channels), 1)
    if n_g:
        lam = unit * n_samples  # scales: about every sample
        mean = np.ones(n_g) / n_g
        dev = np.eye(n_g) - np.outer(np.ones(n_g), mean)  # s_g - mean(s)
        lhs[:n_g, :n_g] += lam * (dev.T @ dev / SCALE_SIGMA**2
                                  + np.outer(mean, mean) / FIGURE_SIGMA**2)  # fmt: skip
        rhs[:n_g] += lam * mean / FIGURE_SIGMA**2  # the figure toward the preset's size
        if not fit_scales:
            lhs[:n_g, :n_g] += 1e12 * np.eye(n_g)
            rhs[:n_g] += 1e12
    # a spin is free (a tiny prior keeps a segment whose markers are all gone solvable)
    lhs[n_g : n_g + n_j, n_g : n_g + n_j] += np.eye(n_j) * unit * 1e-6
    for m in range(n_m):
        sl = slice(n_g + n_j + 3 * m, n_g + n_j + 3 * m + 3)
        lhs[sl, sl] += precision[m] * unit * frames * (1e12 if not fit_offsets else 1.0)
    x = np.linalg.solve(lhs, rhs)
    return x[:n_g], x[n_g : n_g + n_j], x[n_g + n_j :].reshape(n_m, 3)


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


def _robust_weights(model: MarkerModel, q: np.ndarray, meas: np.ndarray, valid: np.ndarray,
                    mm_unit: float, estimated: np.ndarray, dtype) -> np.ndarray:  # fmt: skip
    """Cauchy weights (frames, M) by what of each residual the marker's offset can take up, its
    scale twice the median distance. A sample is judged by its departure from the marker's
    median residual in its segment's frame (the part no offset explains), or by as much of its
    distance as lies beyond ``PLACEMENT_MM``, whichever is the more.

    A marker placed 60 mm from where the model has it is off by the same vector in every frame:
    calibration is there to find that placement. Weighed by its whole distance it counted as an
    outlier, and the landmark prior held it at the nominal place (the gait2354 walk's acromia
    stayed 43-65 mm off, the Vicon static trial's RBAK 28 mm). A glitch, a swap, soft tissue
    depart from the marker's own placement: those samples are down-weighted. A marker further
    than ``PLACEMENT_MM`` from the model is not trusted to be only misplaced (the shank's
    marker under a thigh marker's label, ~250 mm off): it is down-weighted as before, and the
    fit's verdict names it. No weight is below what the whole distance gives. A marker only
    named (``estimated``) is judged by its whole distance: its offset starts at a guess, and
    the first poses carry the guesses' errors, so its departures say little of its placement
    (judged by them, ``test_clusters``' set of markers only named came out 0.4-3 mm worse at
    its joint centres, by the rounding of the first poses: the ankle's centre along its own
    axis is free there). ``dtype``: the fitter's, the distances as it computes them."""
    d = model_markers_batch(model, q, dtype) - meas  # (frames, M, 3), skeleton units
    rot = joint_rotations(model.skeleton, q)[:, list(model.joints)]  # (frames, M, 3, 3)
    local = np.where(valid[..., None], np.einsum("kmji,kmj->kmi", rot, d), np.nan)
    if not valid.any():
        return np.zeros(valid.shape)
    dist = np.linalg.norm(d, axis=2) / mm_unit
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a marker seen in no frame: all-NaN
        dev = np.linalg.norm(local - np.nanmedian(local, axis=0)[None], axis=2) / mm_unit
    judged = np.minimum(dist, np.maximum(np.nan_to_num(dev), dist - PLACEMENT_MM))
    judged = np.where(estimated[None, :], dist, judged)
    c = max(2.0 * float(np.median(dist[valid])), 1e-9)
    return np.where(valid, 1.0 / (1.0 + (np.nan_to_num(judged) / c) ** 2), 0.0)


def _huber_weights(deviation: np.ndarray, landmark: np.ndarray, mm_unit: float) -> np.ndarray:
    """(M,) the weight of each marker's offset prior for its current deviation from nominal
    ((M, 3), skeleton units): 1 within ``HUBER_UNITS`` prior units (``LANDMARK_MM``), falling
    as 1/distance beyond (a Huber loss: linear, not quadratic, in the distance), landmarks
    only. Misplacement is sparse -- one marker 50 mm off, not all of them 10 mm -- and the
    quadratic prior spread one far marker's misplacement over its segment's others and its
    pose (``bench_motions.py --far-mm 50``: joint centres 0.9 mm better on the mean of ten
    trials, and the same to 0.01 mm with every marker 12 mm off)."""
    d = np.linalg.norm(deviation, axis=1) / mm_unit
    k = HUBER_UNITS * LANDMARK_MM
    return np.where(landmark & (d > k), k / np.maximum(d, 1e-12), 1.0)


class _Joint(eqx.Module):
    """The joint problem of ``calibrate``: the poses of K frames and the subject's parameters
    ``p = (scales (G), spins (J), offset deviations (M, 3))``. Marker m on node j sits at

        o_m = mean(s) * R(theta_j a_j) n_m + delta_m

    (``n_m`` its nominal placement, turned by its segment's spin), the skeleton's OFFSETs at
    ``s_g * base``; the frames' rows are the fitter's own (``frame_rows``: weighted markers, the
    limits and the ankles' hinge priors as soft limits), then each held knee's axis rows,
    ``knee_k * (L a - a)`` with L the knee's rotation in its thigh's frame and ``a`` its flexion
    axis (zero exactly when the knee turns about ``a``); the priors' rows are linear in ``p``."""

    problem: Any  # the fitter's _Problem, its model's offsets replaced in every evaluation
    base_channels: Array  # (channels,) the frame vector outside the fitted channels
    base_offsets: Array  # (nodes, 3) the nominal skeleton's OFFSETs
    nominal: Array  # (M, 3)
    spin_axes: Array  # (J, 3)
    prior_c: Array  # (Q, P): the priors' rows, C p - c0
    prior_c0: Array  # (Q,)
    moving: Array  # (P,) 1 where a parameter is fitted, 0 where it is held (fit_scales ...)
    knee_axes: Array  # (H, 3) each held knee's flexion axis in its thigh's frame
    knee_k: float = eqx.field(static=True)  # a knee row's weight: per radian of axis tilt
    knees: tuple[tuple[int, int, tuple[int, ...], tuple[int, ...]], ...] = eqx.field(static=True)
    # per held knee: (node, thigh node, its rotation channels' places in y, their channels)
    node_group: tuple[int, ...] = eqx.field(static=True)  # per node: its scale group, -1
    marker_spin: tuple[int, ...] = eqx.field(static=True)  # per marker: its spin, -1
    pairs: tuple[tuple[int, int, int, int], ...] = eqx.field(static=True)  # (m, node, parent, g)
    n_groups: int = eqx.field(static=True)

    def unpack(self, p):
        g, j = self.n_groups, self.spin_axes.shape[0]
        return p[:g], p[g : g + j], p[g + j :].reshape(-1, 3)

    def subject(self, p, xp=jnp):
        """(skeleton OFFSETs, marker offsets, the markers' turned nominals, mean scale, spin axes)
        for ``p``, in ``xp``: jax.numpy inside the joint solve, numpy for its answer (nothing
        compiled or loaded for it)."""
        scales, theta, delta = self.unpack(p)
        group = np.asarray(self.node_group)
        node_scale = xp.asarray((group < 0).astype(float), p.dtype)
        if self.n_groups:
            node_scale = xp.where(group >= 0, scales[np.maximum(group, 0)], 1.0)
        s_bar = xp.mean(scales) if self.n_groups else xp.asarray(1.0, p.dtype)
        spin = np.asarray(self.marker_spin)
        has = spin >= 0
        spin_axes = xp.asarray(self.spin_axes, p.dtype)
        if theta.size:
            angle = xp.where(has, theta[np.maximum(spin, 0)], 0.0)
            axis = xp.where(has[:, None], spin_axes[np.maximum(spin, 0)], 0.0)
        else:
            angle = xp.zeros(len(spin), p.dtype)
            axis = xp.zeros((len(spin), 3), p.dtype)
        turned = _rodrigues(axis, angle, xp.asarray(self.nominal, p.dtype), xp)
        base = xp.asarray(self.base_offsets, p.dtype)
        return base * node_scale[:, None], s_bar * turned + delta, turned, s_bar, axis


def _rodrigues(axis, angle, v, xp=jnp):
    """``v`` (M, 3) turned by ``angle`` (M,) radians about unit ``axis`` (M, 3) (zero axis: as
    is)."""
    c, s = xp.cos(angle)[:, None], xp.sin(angle)[:, None]
    cross = xp.cross(axis, v)
    dot = xp.sum(axis * v, axis=1, keepdims=True)
    return v * c + cross * s + axis * dot * (1.0 - c)


def _joint_fn(y, args):
    joint, measured, w_sqrt = args  # (K, M, 3), (K, M)
    blocks, p = y
    offsets, marker_off, turned, s_bar, axis = joint.subject(p)
    problem = eqx.tree_at(lambda pr: (pr.model.offsets, pr.model.skeleton.offsets),
                          joint.problem, (marker_off, offsets))  # fmt: skip
    model = problem.model
    n_m = len(model.joints)
    n_g = joint.n_groups
    n_j = joint.spin_axes.shape[0]
    jm = np.asarray(model.joints)
    pm, pnode, pparent, pg = (np.asarray([x[k] for x in joint.pairs], dtype=np.int32)
                              for k in range(4))  # fmt: skip
    spin = np.asarray(joint.marker_spin)

    def frame(q, meas, w):
        r, jac, pose = frame_rows(q, (problem, joint.base_channels, meas, w))
        if joint.knees:
            r_k, j_k = axis_rows(joint.knees, joint.knee_axes, joint.knee_k, pose, jac.shape[1])
            r, jac = jnp.concatenate([r, r_k]), jnp.concatenate([jac, j_k])
        rot_j = pose.rotations[jm]  # (M, 3, 3)
        # d marker / d (scales, spins), (M, 3, G + J), weighted like the rows
        d = jnp.zeros((n_m, 3, n_g + n_j), q.dtype)
        if n_g:
            contrib = jnp.einsum("pij,pj->pi", pose.rotations[pparent], joint.base_offsets[pnode])
            ds = jnp.zeros((n_m, n_g, 3), q.dtype).at[pm, pg].add(contrib) if pm.size else \
                jnp.zeros((n_m, n_g, 3), q.dtype)  # fmt: skip
            ds = ds + (jnp.einsum("mij,mj->mi", rot_j, turned) / n_g)[:, None, :]
            d = d.at[:, :, :n_g].set(jnp.transpose(ds, (0, 2, 1)))
        if n_j:
            dtheta = jnp.einsum("mij,mj->mi", rot_j, s_bar * jnp.cross(axis, turned))
            cols = np.where(spin >= 0, n_g + np.maximum(spin, 0), n_g + n_j)  # last: dropped
            d = jnp.concatenate([d, jnp.zeros((n_m, 3, 1), q.dtype)], axis=2)
            d = d.at[np.arange(n_m), :, cols].add(dtheta)[:, :, : n_g + n_j]
        # the offsets' own columns: marker m's rows move with delta_m by R_j (SharedJacobian)
        n_d = n_g + n_j
        dense = (d * w[:, None, None] * joint.moving[:n_d]).reshape(3 * n_m, n_d)
        own = rot_j * w[:, None, None] * joint.moving[n_d:].reshape(n_m, 1, 3)
        return r, jac, dense, own

    r_b, j_b, dense, own = jax.vmap(frame)(blocks, measured, w_sqrt)
    r_s = joint.prior_c @ p - joint.prior_c0
    return (r_b, r_s), ((j_b, SharedJacobian(dense, own), joint.prior_c), None)


@filter_jit
def _joint_solve(solver, y, args, max_steps: int):
    """One joint solve (``_joint_fn``): the poses and parameters it ends at, and its steps."""
    sol = optx.least_squares(_joint_fn, solver, y, args, has_aux=True, max_steps=max_steps,
                             throw=False)  # fmt: skip
    return sol.value, sol.stats["num_steps"]


def _prior_rows(n_g, n_j, precision, n_samples, frames, mm_unit, fit_scales, fit_offsets):
    """(C, c0): the priors as rows ``C p - c0`` (module docstring; one unit costs PRIOR_MM of
    marker error in every frame)."""
    n_m = len(precision)
    n_p = n_g + n_j + 3 * n_m
    unit = PRIOR_MM * mm_unit
    rows, rhs = [], []
    if n_g:
        lam = unit * np.sqrt(n_samples)
        mean = np.ones(n_g) / n_g
        dev = (np.eye(n_g) - np.outer(np.ones(n_g), mean)) / SCALE_SIGMA
        block = np.zeros((n_g + 1, n_p))
        block[:n_g, :n_g] = lam * dev if fit_scales else np.eye(n_g)  # held: a unit row
        block[n_g, :n_g] = lam * mean / FIGURE_SIGMA if fit_scales else 0.0
        rows.append(block)
        target = np.zeros(n_g + 1)
        target[n_g] = lam / FIGURE_SIGMA if fit_scales else 0.0
        if not fit_scales:
            target[:n_g] = 1.0
        rhs.append(target)
    if n_j:
        # a spin is held loosely (SPIN_SIGMA_DEG one unit): what the knee's flexion and the
        # ankle's prior do not see (a static trial: no flexion) stays near nominal
        block = np.zeros((n_j, n_p))
        block[:, n_g : n_g + n_j] = np.eye(n_j) * unit * np.sqrt(frames) / np.radians(SPIN_SIGMA_DEG)
        rows.append(block)
        rhs.append(np.zeros(n_j))
    for m in range(n_m):
        prec = precision[m] * unit**2 * frames if fit_offsets else np.eye(3)  # held: unit rows
        block = np.zeros((3, n_p))
        block[:, n_g + n_j + 3 * m : n_g + n_j + 3 * m + 3] = np.linalg.cholesky(prec).T
        rows.append(block)
        rhs.append(np.zeros(3))
    return np.concatenate(rows), np.concatenate(rhs)


# The pose fits below solve ~40 independent frames, a few passes each (256 rows). They share the
# trial's compiled scan where its chunk is at most this many times theirs: one program less to
# compile (~4 s cold on the full body, ~0.2 s to load warm). The scan skips the padding rows
# (its `real` flag), so with the default chunk (2,048 rows, 8x theirs) sharing costs a warm run
# nothing: a 3,976-frame full-body trial, alternated, warm 7.56-8.27 s shared against 7.71-7.73 s
# with a scan of their own, cold 23.9 against 27.8 s, peak RSS 473-485 against 511-519 MB; the
# paper skeleton with 44 markers, 4,000 frames: warm 3.16-3.30 against 3.40-3.58 s, cold 13.7
# against 19.1 s; the same BVHs byte for byte (benchmarks/README.md, 2026-12-22). Past it (a
# larger `chunk`) they run a scan of their own length.
SHARED_SCAN_MAX = 8


def calibrate(
    model: MarkerModel,
    positions: np.ndarray,
    *,
    options: SolverOptions = SolverOptions(),
    limits: dict | None = None,
    stiffness: dict[str, float] | None = None,
    n_frames: int = 40,
    iterations: int = 3,
    symmetric: bool = True,
    cap_mm: float = 150.0,
    scale_range: tuple[float, float] = FIGURE_RANGE,
    q_init: np.ndarray | None = None,
    fit_scales: bool = True,
    fit_offsets: bool = True,
    markers: Sequence[Marker] | None = None,
    gauge: bool = True,
    hinge: bool = True,
    max_steps: int = 60,
    chunk: int | None = None,
) -> Subject:
    """Calibrate scales and marker offsets on a spread of ``n_frames`` frames of ``positions``
    ((frames, markers, 3), skeleton units, Y up; a static trial or the trial itself), jointly
    with their poses: one compiled block Levenberg-Marquardt solve
    (:class:`~ikfit._fit.schur_lm.SchurLevenbergMarquardt`) over the frames' poses and the
    subject's parameters, ``iterations`` times, each with the markers reweighted by their
    residuals' departures from their own median in their segments' frames, up to
    ``PLACEMENT_MM`` (``_robust_weights``: a Cauchy loss, its scale twice the median distance).

    ``markers``: the config's rows for the model's markers (matched by name), whose weight,
    ``stiffness``, ``slack_mm``, ``tracking`` and ``estimated`` are used and kept (default: the
    model's, landmarks of stiffness 1). ``stiffness`` (``{name: value}``) overrides the markers'
    own. ``hinge``: hold the knees hinge-like and the feet's progression near zero while
    calibrating, their segments free to spin (``hinge_channels``). ``gauge``: turn each segment
    without a long bone (a pelvis) to its bony landmarks at the end (``landmark_turns``).
    Non-estimated offsets stay within ``cap_mm`` of nominal (scaled with the figure).
    ``chunk``: the compiled scan length of the pose fits (default: that of a fit of all of
    ``positions``; give the trial's when calibrating on a static one), so that they share the
    trial's compiled program -- unless it is more than ``SHARED_SCAN_MAX`` times the length
    these frames need (a long trial's): then they run a scan of their own length."""
    sk0 = model.skeleton
    pick = _pick(np.isfinite(positions).all(axis=2), n_frames)
    meas = np.asarray(positions[pick], dtype=float)  # the prepared float32 markers' frames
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
    w_marker = np.array([m.weight for m in markers], dtype=float)
    held, spins, knees = hinge_channels(sk0) if hinge else ([], {}, {})
    # a joint the options hold to its own axis (SolverOptions.hinge) is held by it, not by these
    hinged = {sk0.index(name) for name, _ in options.hinge if name in sk0.names}
    owner = np.repeat(np.arange(sk0.n_nodes), [len(c) for c in sk0.channels])
    held = [c for c in held if owner[c] not in hinged]
    knees = {node: axis for node, axis in knees.items() if node not in hinged}
    free = set(free_channels(model, options).tolist())
    priors = {c: HINGE_MM_PER_DEG * mm_unit for c in held if c in free}  # the first poses'
    knee_channels = {node: [int(sk0.channel_start[node]) + k
                            for k, c in enumerate(sk0.channels[node]) if is_rotation(c)]
                     for node in knees}  # fmt: skip
    # the joint solve holds these knees by their axis rows, not by priors on their channels
    in_rows = {c for chans in knee_channels.values() for c in chans}
    joint_priors = {c: k for c, k in priors.items() if c not in in_rows}
    spins = {k: v for k, v in spins.items() if k in set(model.joints)} if fit_offsets else {}
    estimated = np.array([m.estimated for m in markers])
    # The frames' first poses: the nominal model, each frame afresh (a marker only named weighs
    # nothing there, where its offset is a guess, unless too few others remain).
    opts = dataclasses.replace(options, prior=PLAIN_PRIOR,
                               first_max_steps=5 * options.max_steps)  # fmt: skip
    own = chunk_length(len(pick) * int(np.ceil(opts.first_max_steps / opts.max_steps)), opts)
    chunk = chunk or trial_chunk(len(positions), options)
    chunk = own if chunk > SHARED_SCAN_MAX * own else chunk
    w_first = w_marker * np.where(estimated & ((~estimated).sum() >= 3), 0.0, 1.0)
    start = None if q_init is None else np.repeat(np.asarray(q_init, float)[None], len(pick), 0)
    nominal_model = _subject_model(sk0, groups, np.ones(len(groups)), markers, nominal)
    first = fit(nominal_model, meas, weights=w_first, options=opts, limits=limits,
                independent=True, starts=start, priors=priors, chunk=chunk)  # fmt: skip
    s = _setup(nominal_model, meas, w_marker, None, opts, limits, None, priors=joint_priors)
    y_place = {int(c): k for k, c in enumerate(s.free)}  # a channel's place in a frame's y
    held_knees = []
    for node, axis in knees.items():
        rot = [c for c in knee_channels[node] if c in y_place]
        if rot:
            held_knees.append((node, int(sk0.parents[node]), tuple(y_place[c] for c in rot),
                              tuple(rot), axis))  # fmt: skip
    spin_nodes = sorted(spins)
    node_group = [-1] * sk0.n_nodes
    for g, idx in enumerate(groups):
        for i in idx:
            node_group[i] = g
    pairs = []
    for m, j in enumerate(model.joints):
        for node in sk0.ancestors(j):
            if sk0.parents[node] >= 0 and node_group[node] >= 0:
                pairs.append((m, node, sk0.parents[node], node_group[node]))
    n_samples = int(np.isfinite(meas).all(axis=2).sum())
    c, c0 = _prior_rows(len(groups), len(spin_nodes), precision, n_samples, len(pick), mm_unit,
                        fit_scales, fit_offsets)  # fmt: skip
    cast = to_device(s.dtype)
    moving = np.concatenate([np.full(len(groups), float(fit_scales)),
                             np.ones(len(spin_nodes)), np.full(3 * len(markers), float(fit_offsets))])  # fmt: skip
    joint = _Joint(s.problem, cast(s.base), cast(sk0.offsets), cast(nominal),
                   cast(np.array([spins[k] for k in spin_nodes]).reshape(-1, 3)), cast(c),
                   cast(c0), cast(moving),
                   cast(np.array([row[4] for row in held_knees]).reshape(-1, 3)),
                   HINGE_MM_PER_DEG * mm_unit / DEG, tuple(row[:4] for row in held_knees),
                   tuple(node_group),
                   tuple(spin_nodes.index(j) if j in spins else -1 for j in model.joints),
                   tuple(pairs), len(groups))  # fmt: skip
    scale_q = s.solver.scale
    lever = max(sk0.height(), 1e-9) / 10.0
    n_p = len(groups) + len(spin_nodes) + 3 * len(markers)
    scale_p = np.concatenate([np.full(len(groups), lever), np.full(len(spin_nodes), lever / 2),
                              np.ones(3 * len(markers))])[:n_p]  # fmt: skip
    solver = SchurLevenbergMarquardt(atol=options.tol_mm * mm_unit, scale_blocks=scale_q,
                                     scale_shared=cast(scale_p))  # fmt: skip
    valid = np.isfinite(meas).all(axis=2)
    meas0 = np.where(valid[..., None], meas, 0.0)
    p0 = np.zeros(n_p)
    p0[: len(groups)] = 1.0  # scales 1, spins 0, offsets nominal
    y = (cast(first.channels[:, s.free]), cast(p0))
    q = np.asarray(s.base, float)[None].repeat(len(pick), 0)
    q[:, s.free] = np.asarray(y[0], float)
    current, steps = nominal_model, 0
    # each landmark's three prior rows (offsets are the last 3 M of p, as of _prior_rows)
    landmark = np.array([not (m.tracking or m.estimated) for m in markers])
    first_offset_row = len(c) - 3 * len(markers)
    for it in range(iterations):
        if it and fit_offsets:  # the landmarks' prior, Huber: each round from the last offsets
            row = np.ones(len(c))
            row[first_offset_row:] = np.repeat(np.sqrt(_huber_weights(
                joint.unpack(np.asarray(y[1], float))[2], landmark, mm_unit)), 3)  # fmt: skip
            joint = eqx.tree_at(lambda jt: jt.prior_c, joint, cast(c * row[:, None]))
        w = np.sqrt(_robust_weights(current, q, meas, valid, mm_unit, estimated,
                                   s.dtype) * w_marker[None, :])
        y, n_steps = _joint_solve(solver, y, (joint, cast(meas0), cast(w)), max_steps)
        steps += int(n_steps)
        offsets_sk, marker_off, turned = joint.subject(np.asarray(y[1], float), np)[:3]
        current = MarkerModel(sk0.with_offsets(np.asarray(offsets_sk, float)), model.joints,
                              np.asarray(marker_off, float), model.names)  # fmt: skip
        q[:, s.free] = np.asarray(y[0], float)
    scales = np.clip(np.asarray(y[1], float)[: len(groups)], *scale_range)
    offsets = np.asarray(marker_off, float)
    scale = scales.mean() if len(groups) else 1.0
    target = np.asarray(turned, float) * scale
    delta = offsets - target
    norm = np.linalg.norm(delta, axis=1, keepdims=True)
    offsets = np.where(estimated[:, None], offsets,
                       target + delta * np.minimum(1.0, cap_mm * mm_unit / np.maximum(norm, 1e-12)))  # fmt: skip
    turns = landmark_turns(sk0, model.joints, markers, offsets, target) if gauge else {}
    offsets = _turn_markers(offsets, model.joints, turns)
    moved = {m.name: float(np.linalg.norm(o - n * scale) / mm_unit)
             for m, o, n, is_landmark in zip(markers, offsets, nominal, landmark, strict=True)
             if is_landmark}  # fmt: skip
    rows = [dataclasses.replace(m, offset=tuple(map(float, o)), estimated=False)
            for m, o in zip(markers, offsets, strict=True)]  # fmt: skip
    result = _subject_model(sk0, groups, scales, rows, offsets, turns)
    # Both models judged alike: their frames' poses fitted again without the calibration's priors
    later = dataclasses.replace(opts, first_max_steps=opts.max_steps)
    q_fit = np.asarray(s.base, float)[None].repeat(len(pick), 0)
    q_fit[:, s.free] = np.asarray(y[0], float)
    calibrated = fit(result, meas, weights=w_marker, options=later, limits=limits,
                     independent=True, starts=q_fit, chunk=chunk)  # fmt: skip
    nominal_fit = fit(nominal_model, meas, weights=w_marker, options=later, limits=limits,
                      independent=True, starts=first.channels, chunk=chunk)  # fmt: skip
    names = {sk0.names[idx[0]]: float(scales[g]) for g, idx in enumerate(groups)}
    return Subject(skeleton=result.skeleton, markers=tuple(rows), scales=names,
                   rms_mm=calibrated.rms_mm(), frames=pick, steps=steps,
                   nominal_rms_mm=nominal_fit.rms_mm(), moved_mm=moved)  # fmt: skip


def _subject_model(sk0: Skeleton, groups, scales, markers, offsets, turns=None) -> MarkerModel:
    """The subject's model: ``sk0``'s OFFSETs scaled by their groups', the children's of each
    node in ``turns`` ({node: R}) turned by R (that node's frame turned to its landmarks)."""
    new_off = np.array(sk0.offsets, dtype=float)
    for g, idx in enumerate(groups):
        new_off[idx] = sk0.offsets[idx] * scales[g]
    for node, rot in (turns or {}).items():
        kids = list(sk0.children(node))
        new_off[kids] = new_off[kids] @ rot.T
    rows = [dataclasses.replace(m, offset=tuple(map(float, o)))
            for m, o in zip(markers, offsets, strict=True)]  # fmt: skip
    return MarkerModel.build(sk0.with_offsets(new_off), rows)


def subject_toml(subject: Subject, base: Config, bvh_name: str) -> str:
    """A complete config for the subject: its skeleton BVH (written beside), calibrated markers,
    and the base config's [input], [solver] and [limits]."""
    header = ["ikfit subject calibration: use with  ikfit run TRIAL --subject THIS.toml",
              f"from config {base.name or base.path}; marker RMS on the calibration frames "
              f"{subject.rms_mm:.2f} mm", "segment scale factors: " + ", ".join(
                  f"{k} {v:.3f}" for k, v in subject.scales.items())]  # fmt: skip
    return config_toml(subject.config(base), bvh_name, header=header)
