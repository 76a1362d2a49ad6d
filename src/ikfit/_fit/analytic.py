"""The seed paper's analytic solver (Fukudome et al., ~2003, equations 10-17): the baseline.

Ten markers at joint centres (``PAPER_MARKERS``) give each leg segment's direction and the two
hip joint centres; every rotation is read off those directions in closed form, root first, as
the paper's equation 3 prescribes (undo the parents' rotations, then find the segment's own):

1. **Root (eqs 12-17).** The Hip carries no marker. Its rotation comes from the thigh line
   ``D = p_LThigh - p_RThigh`` and its position from either thigh (eqs 14/15).
2. **Legs (eqs 3, 9-11).** Thigh (hip -> knee), Shin (knee -> ankle), Foot (ankle -> toe):
   the measured segment vector, expressed in the parent's frame, fixes two angles; the third
   (the twist, ``Yrotation`` on the figure's limbs) is unobservable and set to zero.
3. **Trunk (an addition: the paper places shoulder markers but does not say how it used
   them).** Abdomen and Collars zero; the Chest's three angles from the two shoulder markers.

Everything else (Neck, Head, arms below the shoulder, Toe, the limbs' twists, the Hip's
``Xrotation``) is zero by convention; ``AnalyticResult.determined`` says which channels were
computed from markers.

Conventions (``ikfit._skeleton``, ``ikfit._rotations``): a joint's local rotation for channels
``A B C`` is ``R = R_A @ R_B @ R_C`` (intrinsic, the first listed outermost), ``R_X, R_Y, R_Z``
the paper's equations 6-8, angles in degrees, Y up. The paper's angle names: ``theta`` about X,
``phi`` about Y, ``psi`` about Z. Hip: ``Xrotation Zrotation Yrotation``, so
``R_Hip = R_X(theta) R_Z(psi) R_Y(phi)`` (eq. 5).

Derivation and the corrections to the printed equations
-------------------------------------------------------

**Two-angle solve (eqs 9-11, generalised).** With channel ``C`` zeroed, ``R = R_A(a) R_B(b)``
must carry the unit rest vector ``v`` onto the unit measured direction ``w``. Let
``z = R_B(b) v = R_A(-a) w``. A rotation about an axis keeps the component along it, so
``z_B = v_B`` and ``z_A = w_A``; the third component follows from ``|z| = 1``:
``z_C = +-sqrt(1 - v_B^2 - w_A^2)``. Then ``b`` is the angle about ``B`` from ``v`` to ``z``
and ``a`` the angle about ``A`` from ``z`` to ``w``, both by ``atan2`` in the plane normal to
the axis. This is exact for any of the six orders, any choice of zeroed channel and any rest
vector (not only one along y). For order XZY, ``v = (0, 1, 0)``: ``z = (-sin psi, cos psi, 0)``,
``w = (-sin psi, cos theta cos psi, sin theta cos psi)``, i.e. eq. 10
``sin psi = -L_x / l_y`` and eq. 11 ``tan theta = L_z / L_y``; the code uses the ``atan2``
forms, which keep full precision near +-90 degrees and the sign of every quadrant.
Of the two solutions (the sign of ``z_C``) the one nearest the rest pose (the smaller rotation
angle, i.e. the larger trace of ``R``) is kept for limbs, the upright one (larger ``R[1, 1]``)
for the Hip. When noise makes ``1 - v_B^2 - w_A^2 < 0`` the direction is out of reach of the
two channels; ``z_C`` is clamped to 0 and the angles are finite, close but not exact.

*Which channel is unobservable.* One marker per joint fixes a direction, so one of the three
degrees of freedom (the twist, a rotation about the segment) is free. For a segment lying along
the axis of the channel applied first to it (the innermost, ``C``), that channel is exactly the
twist and the other two reach every direction (``v_B = 0`` above). The figure's limbs all use
``Xrotation Zrotation Yrotation`` and lie along y, so the paper (eq. 9) sets ``R_Y = I``; the
solver does the same for Thigh, Shin and Foot. The Foot's rest vector (Foot -> Toe,
``(0, -2.2, 5.4)`` in) is not along y: with ``Yrotation`` zero the two channels reach every
direction whose x-component (in the Shin frame, per unit length) is at most
``|l_y| / |l|`` = sin 22 degrees, which covers a foot's toe-in/out at zero twist; beyond it the
clamp applies.

*The paper's forms for the other two orders* zero the Y channel too (the rotation about the
segment's long axis), which there is not the innermost one; the general solve covers them, and
the printed forms are not used because they are wrong. For ``R = R_Z R_Y R_X`` (Y zeroed):
``R_Z(psi) R_X(theta) (0, l, 0) = (-sin psi cos theta, cos psi cos theta, sin theta) l``, so
``sin theta = +L_z / l`` and ``tan psi = -L_x / L_y``, not the printed
``sin theta = -(L_z / l_y)``, ``tan psi = L_x / l_y``. For ``R = R_Y R_X R_Z`` (Y zeroed, here the
outermost): ``R = R_X R_Z``, exactly eq. 9, so eqs 10-11 hold unchanged; the printed pair (a copy
of the previous one) is wrong.

**Root, eq. 13.** Printed identically to eq. 12; it must be the left thigh:
``p_LThigh = p_Hip + k R_Hip (p^s_LThigh - p^s_Hip)``.

**Root, eqs 14/15.** With ``theta = 0``, ``R_Hip = R_Z(psi) R_Y(phi)``
``= [[cos psi cos phi, -sin psi, cos psi sin phi], [sin psi cos phi, cos psi, sin psi sin phi],
[-sin phi, 0, cos phi]]``. Row 1, column 2 is ``-sin psi``: eq. 15 is right and eq. 14's
``-sin phi`` is a typo. Both equations also drop the factor ``k`` of eqs 12/13: the rest
vectors ``l^0`` must be multiplied by ``k``.

**Root, eqs 16/17.** Subtracting eq. 14 from 15, ``D = k R_Hip d`` with
``d = l^0_l - l^0_r``. For the figure's mirror-symmetric thighs ``d = (l_xl - l_xr, 0, 0)``:
the offsets' y and z components (-6.4, -1.83 in) cancel, so
``D / (k (l_xl - l_xr)) = (cos psi cos phi, sin psi cos phi, -sin phi)``, the first column of
``R_Hip``. Hence eq. 16, ``sin phi = -(z_l - z_r) / (k (l_xl - l_xr))`` (its sign agrees with
eq. 7; the ``k`` is missing in print), and ``cos psi = +(x_l - x_r) / (k (l_xl - l_xr) cos phi)``:
eq. 17's minus sign is wrong (it turns ``psi = 0`` into 180 degrees, the left hip being at
``+x``), and ``acos`` loses the sign of ``psi``, which only ``y_l - y_r`` carries. The robust
form used: ``k = |D| / |d|``, then the two-angle solve with ``Xrotation`` zeroed, which for
``d`` along x is ``psi = atan2(u_y, u_x)``, ``phi = atan2(-u_z, hypot(u_x, u_y))`` up to the
branch (``u = D / |D|``), and for thigh offsets that are not mirror images (``d`` with y and z
components) is still exact. Unlike ``asin`` in eq. 16, it recovers a heading ``phi`` beyond
+-90 degrees (a subject facing backwards). With ``psi`` and ``phi`` known, eq. 14 or 15 gives
``p_Hip = p_Thigh - k R_Hip l^0``; the solver returns their mean (the same for exact data, the
least-squares hip position given ``R_Hip`` and ``k`` with noise). A rotation of the pelvis
about the thigh line moves neither thigh marker, so it is unobservable here; the paper fixes it
by ``theta = 0`` (the Hip's ``Xrotation``; at rest the Hip's x axis is the thigh line), and so
does the solver.

**Chest (an addition).** The Chest turns about its own joint, whose position follows from the
Hip (Abdomen zero). In the Chest's parent frame, the two shoulder vectors from the Chest joint
are ``a_L = R_Chest s_L`` and ``a_R = R_Chest s_R`` (``s`` the rest vectors, Collars zero). The
shoulder line ``a_L - a_R`` and the direction to the shoulder midpoint ``(a_L + a_R) / 2`` (not
parallel) fix a full rotation: an orthonormal triad (x along the shoulder line, y the midpoint
direction made orthogonal to it) in the rest pose and in the data gives
``R_Chest = T_data T_rest^T``, read as Euler angles in the Chest's channel order (middle angle
within +-90 degrees). The midpoint is taken from the Chest joint, not the Hip: from the Hip the
direction would mix in the fixed Abdomen -> Chest offset and not be ``R_Chest`` of anything.

**Noise.** Segment vectors are the measured marker differences (the paper's ``L``), and only
their directions are used: segment lengths stay the figure's times ``k``, so with noisy data the
rebuilt chain does not pass exactly through the measured markers, and each segment's error
carries into its children's frames.

**Gaps.** NaN marker coordinates flow through the closed forms: a frame missing a marker gets
NaN in exactly the channels that need it (the Hip and everything computed below it need both
thigh markers; a leg's Thigh also the knee, its Shin also the ankle, its Foot also the toe
marker; the Chest the two shoulders). Channels zero by convention stay zero. ``k`` is estimated
from the frames that see both thigh markers.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Literal

import numpy as np
from jaxtyping import Bool, Float

from .._errors import IkfitError
from .._markers import Marker
from .._rotations import euler_to_matrix_np, matrix_to_euler_np
from .._skeleton import Skeleton, channel_axis, is_rotation

__all__ = [
    "PAPER_MARKERS",
    "AnalyticResult",
    "solve_analytic",
    "solve_two_angles",
    "two_angle_solutions",
]

PAPER_MARKERS: tuple[Marker, ...] = (
    Marker("LSHO", "Left Shoulder"),
    Marker("RSHO", "Right Shoulder"),
    Marker("LTHI", "Left Thigh"),
    Marker("RTHI", "Right Thigh"),
    Marker("LKNE", "Left Shin"),
    Marker("RKNE", "Right Shin"),
    Marker("LANK", "Left Foot"),
    Marker("RANK", "Right Foot"),
    Marker("LTOE", "Left Toe"),
    Marker("RTOE", "Right Toe"),
)
"""The paper's 10 markers, each at a joint centre (zero offset): shoulders, hip joint centres
(the Thigh joints' origins), knees, ankles, toes."""

_SIDES = (("Left", "L"), ("Right", "R"))
# (segment joint, its start marker, its end marker, the joint the end marker sits on)
_LEG = (
    ("Thigh", "THI", "KNE", "Shin"),
    ("Shin", "KNE", "ANK", "Foot"),
    ("Foot", "ANK", "TOE", "Toe"),
)


@dataclasses.dataclass(frozen=True, eq=False)
class AnalyticResult:
    """What :func:`solve_analytic` returns.

    ``frames``: (frames, channels) BVH frame vectors of the skeleton passed in (rotations in
    degrees in each joint's channel order, the Hip position in skeleton units); NaN where a
    needed marker was missing. ``k``: the subject's scale against the figure. ``determined``:
    (channels,) True for the channels computed from markers (the rest are zero by convention).
    ``skeleton``: the figure with every OFFSET times ``k``; forward kinematics of ``frames`` on
    it reproduces the markers (exactly, for exact data).
    """

    frames: Float[np.ndarray, "frames channels"]  # noqa: F722
    k: float
    determined: Bool[np.ndarray, " channels"]  # noqa: F722
    skeleton: Skeleton


# -- the two-angle solve --------------------------------------------------------------------


def _plane_angle(axis: int, p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Angle (rad) of the rotation about ``axis`` taking p's projection to q's, right-handed."""
    i, j = (axis + 1) % 3, (axis + 2) % 3
    cross = p[..., i] * q[..., j] - p[..., j] * q[..., i]
    dot = p[..., i] * q[..., i] + p[..., j] * q[..., j]
    return np.arctan2(cross, dot)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _check_order(order: str, zero: str) -> tuple[str, str]:
    if len(order) != 3 or sorted(order) != ["X", "Y", "Z"]:
        raise IkfitError(f"rotation order must be a permutation of XYZ, got {order!r}")
    if zero not in ("X", "Y", "Z"):
        raise IkfitError(f"zeroed channel must be X, Y or Z, got {zero!r}")
    outer, inner = (ax for ax in order if ax != zero)
    return outer, inner


def two_angle_solutions(
    order: str, rest: np.ndarray, target: np.ndarray, *, zero: str | None = None
) -> Float[np.ndarray, "... 2 3"]:  # noqa: F722
    """Both Euler triples (degrees, in ``order``, the ``zero`` channel 0) whose rotation carries
    the direction of ``rest`` onto the direction of ``target``.

    ``order``: the joint's channel order as axis letters (``"XZY"`` for ``Xrotation Zrotation
    Yrotation``, ``R = R_X R_Z R_Y``). ``zero``: the channel set to zero (the unobservable twist;
    default the innermost, the one applied first to ``rest``). ``rest``, ``target``: (..., 3),
    broadcast together; lengths do not matter. See the module docstring for the derivation.
    """
    zero = order[2] if zero is None else zero
    outer, inner = _check_order(order, zero)
    a, b = "XYZ".index(outer), "XYZ".index(inner)
    c = 3 - a - b
    v = _unit(np.asarray(rest, dtype=float))
    w = _unit(np.asarray(target, dtype=float))
    v, w = np.broadcast_arrays(v, w)
    zc = np.sqrt(np.maximum(1.0 - v[..., b] ** 2 - w[..., a] ** 2, 0.0))
    out = []
    for sign in (1.0, -1.0):
        z = np.empty_like(v)
        z[..., a], z[..., b], z[..., c] = w[..., a], v[..., b], sign * zc
        angle = {inner: _plane_angle(b, v, z), outer: _plane_angle(a, z, w)}
        angle[zero] = np.zeros_like(zc)
        out.append(np.stack([angle[ax] for ax in order], axis=-1))
    return np.degrees(np.stack(out, axis=-2))


def solve_two_angles(
    order: str,
    rest: np.ndarray,
    target: np.ndarray,
    *,
    zero: str | None = None,
    prefer: Literal["rest", "upright"] = "rest",
) -> Float[np.ndarray, "... 3"]:  # noqa: F722
    """One Euler triple (degrees, in ``order``) from :func:`two_angle_solutions`: the one nearest
    the rest pose (``prefer="rest"``: the smaller rotation angle) or the one keeping the joint's
    y axis up (``prefer="upright"``: the larger ``R[1, 1]``, for a root)."""
    both = two_angle_solutions(order, rest, target, zero=zero)
    rot = euler_to_matrix_np(both, order)
    if prefer == "rest":
        score = np.trace(rot, axis1=-2, axis2=-1)
    elif prefer == "upright":
        score = rot[..., 1, 1]
    else:
        raise IkfitError(f"prefer must be 'rest' or 'upright', got {prefer!r}")
    first = ~(score[..., 1] > score[..., 0])
    return np.where(first[..., None], both[..., 0, :], both[..., 1, :])


# -- skeleton helpers (numpy, vectorised over frames) ---------------------------------------


def _rotation_order(skeleton: Skeleton, i: int) -> str:
    return "".join(c[0] for c in skeleton.channels[i] if is_rotation(c))


def _rotation_slots(skeleton: Skeleton, i: int) -> list[int]:
    start = int(skeleton.channel_start[i])
    return [start + n for n, c in enumerate(skeleton.channels[i]) if is_rotation(c)]


def _set_rotation(skeleton: Skeleton, q: np.ndarray, i: int, angles: np.ndarray) -> None:
    q[:, _rotation_slots(skeleton, i)] = angles


def _world_transforms(skeleton: Skeleton, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """numpy forward kinematics over frames: ``R_world`` (frames, nodes, 3, 3) and ``p_world``
    (frames, nodes, 3), same conventions as ``ikfit.forward_kinematics``."""
    f = q.shape[0]
    rots = np.empty((f, skeleton.n_nodes, 3, 3))
    poss = np.empty((f, skeleton.n_nodes, 3))
    for i, parent in enumerate(skeleton.parents):
        t = np.broadcast_to(skeleton.offsets[i], (f, 3)).copy()
        start = int(skeleton.channel_start[i])
        for n, c in enumerate(skeleton.channels[i]):
            if not is_rotation(c):
                t[:, channel_axis(c)] = q[:, start + n]
        order = _rotation_order(skeleton, i)
        r_local = (
            euler_to_matrix_np(q[:, _rotation_slots(skeleton, i)], order)
            if order
            else np.broadcast_to(np.eye(3), (f, 3, 3))
        )
        if parent < 0:
            rots[:, i], poss[:, i] = r_local, t
        else:
            rots[:, i] = rots[:, parent] @ r_local
            poss[:, i] = poss[:, parent] + np.einsum("fij,fj->fi", rots[:, parent], t)
    return rots, poss


def _rest_vector(skeleton: Skeleton, a: int, b: int) -> np.ndarray:
    """Position of node b in node a's frame when every joint strictly between them is at zero
    rotation (the sum of the OFFSETs on the path)."""
    path = []
    i = b
    while i != a:
        if i < 0:
            raise IkfitError(f"{skeleton.names[b]!r} does not lie below {skeleton.names[a]!r}")
        path.append(i)
        i = skeleton.parents[i]
    return np.sum(skeleton.offsets[path], axis=0)


def _to_local(r_world: np.ndarray, v_world: np.ndarray) -> np.ndarray:
    """``R^T v`` over frames: a world vector in the frame whose world rotation is R."""
    return np.einsum("fji,fj->fi", r_world, v_world)


# -- the solver -----------------------------------------------------------------------------


def solve_analytic(
    skeleton: Skeleton,
    names: Sequence[str],
    positions: Float[np.ndarray, "frames markers 3"],  # noqa: F722
    *,
    k: float | None = None,
) -> AnalyticResult:
    """The paper's analytic solution for a skeleton with the ``paper`` preset's joints.

    ``positions``: (frames, markers, 3) in the skeleton's unit and axes (Y up), columns named by
    ``names``, which must include the 10 markers of ``PAPER_MARKERS`` (any order; others are
    ignored); NaN marks a gap. ``k``: the subject's scale against the figure (measured over
    standard inter-thigh distance); default the median over frames of ``|LTHI - RTHI|`` over the
    figure's. Channel orders are read from the skeleton. Returns an :class:`AnalyticResult`;
    the method and its corrections to the printed equations are in the module docstring.
    """
    sk = skeleton
    pos = np.asarray(positions, dtype=float)
    names = tuple(names)
    if pos.ndim != 3 or pos.shape[1:] != (len(names), 3):
        raise IkfitError(f"positions must be (frames, {len(names)} markers, 3), got {pos.shape}")
    missing = [m.name for m in PAPER_MARKERS if m.name not in names]
    if missing:
        raise IkfitError(f"analytic solver needs markers {missing} (have {list(names)})")

    def marker(name: str) -> np.ndarray:
        return pos[:, names.index(name)]

    hip = sk.index("Hip")
    if sk.parents[hip] != -1 or len(_rotation_order(sk, hip)) != 3:
        raise IkfitError("analytic solver: 'Hip' must be a root with three rotation channels")
    if sum(not is_rotation(c) for c in sk.channels[hip]) != 3:
        raise IkfitError("analytic solver: 'Hip' must have three position channels")
    solved = ["Chest"] + [f"{s} {j}" for s, _ in _SIDES for j, *_ in _LEG]
    for j in solved:
        if len(_rotation_order(sk, sk.index(j))) != 3:
            raise IkfitError(f"analytic solver: joint {j!r} must have three rotation channels")

    n_frames = pos.shape[0]
    q = np.zeros((n_frames, sk.n_channels))
    determined = np.zeros(sk.n_channels, dtype=bool)

    # Root: k, then R_Hip from the thigh line with Xrotation zero, then p_Hip (eqs 12-17).
    lt, rt = sk.index("Left Thigh"), sk.index("Right Thigh")
    l_left, l_right = _rest_vector(sk, hip, lt), _rest_vector(sk, hip, rt)
    d_rest = l_left - l_right
    d_meas = marker("LTHI") - marker("RTHI")
    if k is None:
        ratios = np.linalg.norm(d_meas, axis=-1) / np.linalg.norm(d_rest)
        if not np.isfinite(ratios).any():
            raise IkfitError("analytic solver: no frame sees both LTHI and RTHI, so k is unknown")
        k = float(np.nanmedian(ratios))
    k = float(k)
    if not (np.isfinite(k) and k > 0):
        raise IkfitError(f"analytic solver: k must be positive, got {k}")
    scaled = sk.with_offsets(sk.offsets * k)

    hip_order = _rotation_order(sk, hip)
    hip_angles = solve_two_angles(hip_order, d_rest, d_meas, zero="X", prefer="upright")
    r_hip = euler_to_matrix_np(hip_angles, hip_order)
    p_hip = 0.5 * (marker("LTHI") - k * (r_hip @ l_left) + marker("RTHI") - k * (r_hip @ l_right))
    _set_rotation(sk, q, hip, hip_angles)
    start = int(sk.channel_start[hip])
    for n, c in enumerate(sk.channels[hip]):
        if is_rotation(c):
            determined[start + n] = c[0] != "X"
        else:
            q[:, start + n] = p_hip[:, channel_axis(c)]
            determined[start + n] = True

    # Legs, root first (eq. 3): one level of both legs at a time, then the parents' rotations.
    for joint, start_m, end_m, end_joint in _LEG:
        rots, _ = _world_transforms(scaled, q)
        for side, s in _SIDES:
            i = sk.index(f"{side} {joint}")
            rest = _rest_vector(sk, i, sk.index(f"{side} {end_joint}"))
            seg_world = marker(s + end_m) - marker(s + start_m)
            seg_parent = _to_local(rots[:, sk.parents[i]], seg_world)
            angles = solve_two_angles(_rotation_order(sk, i), rest, seg_parent, zero="Y")
            _set_rotation(sk, q, i, angles)
            slots = _rotation_slots(sk, i)
            determined[slots] = [ax != "Y" for ax in _rotation_order(sk, i)]

    # Chest from the shoulder line and the direction to the shoulders' midpoint.
    chest = sk.index("Chest")
    rots, poss = _world_transforms(scaled, q)
    s_left = _rest_vector(sk, chest, sk.index("Left Shoulder"))
    s_right = _rest_vector(sk, chest, sk.index("Right Shoulder"))
    r_parent, p_chest = rots[:, sk.parents[chest]], poss[:, chest]
    a_left = _to_local(r_parent, marker("LSHO") - p_chest)
    a_right = _to_local(r_parent, marker("RSHO") - p_chest)
    t_rest = _triad(s_left - s_right, s_left + s_right)
    t_meas = _triad(a_left - a_right, a_left + a_right)
    r_chest = t_meas @ np.swapaxes(t_rest, -1, -2)
    chest_order = _rotation_order(sk, chest)
    _set_rotation(sk, q, chest, matrix_to_euler_np(r_chest, chest_order)[0])
    determined[_rotation_slots(sk, chest)] = True

    return AnalyticResult(frames=q, k=k, determined=determined, skeleton=scaled)


def _triad(primary: np.ndarray, secondary: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation whose columns are x along ``primary``, y along ``secondary`` made
    orthogonal to it, z = x cross y."""
    x = _unit(primary)
    y = _unit(secondary - np.sum(secondary * x, axis=-1, keepdims=True) * x)
    return np.stack([x, y, np.cross(x, y)], axis=-1)
