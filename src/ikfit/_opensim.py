"""OpenSim interop: the ikfit skeleton and marker set as an OpenSim model, and OpenSim's IK on it.

``osim_model_text`` writes an OpenSim 4 model (``.osim`` XML, no ``opensim`` package needed) that
is the same kinematic model as ikfit's, so both tools can solve identical work:

- one ``Body`` per BVH joint (and per End Site that carries a marker), mass 1 kg (IK ignores it);
- one ``CustomJoint`` per joint with rotation channels: its parent frame sits at the joint's BVH
  OFFSET in the parent body, and its ``SpatialTransform`` rotations are the BVH rotation channels
  in file order (``rotation1`` is the first listed: intrinsic, the first listed outermost, exactly
  ikfit's ``R = R1 @ R2 @ R3``; unused rotation slots get the remaining axes with a constant 0);
- position channels become translation coordinates along the parent's axes (they replace the
  OFFSET's components, as in ikfit), so ``T = T(t) @ R`` as in BVH;
- joints without channels are ``WeldJoint``s;
- coordinates are named ``Joint_Channel`` (spaces as underscores, as ikfit's ``.mot`` writer
  names its columns); rotations in radians, lengths in metres (OpenSim's units); channels the fit
  holds (locked, or moving no marker) are ``locked`` at 0; joint limits become clamped ranges;
- markers sit on their joint's body at their offsets (metres), axes unchanged (Y up);
- a joint held to one axis (``hinges``, ``SolverOptions.hinge``) keeps its three coordinates,
  two of them tied to the one whose axis lies nearest the hinge's by
  ``CoordinateCouplerConstraint``s: ``SimmSpline``s of the Euler angles of a turn about the
  axis, sampled every 2 degrees of it over +-90 (``_hinge_couplers``), so OpenSim's IK turns the
  joint about that axis as ikfit's fit does.

``run_opensim_ik`` runs OpenSim's ``InverseKinematicsTool`` (needs the ``opensim`` package, 4.6
from PyPI) on a TRC file with per-marker weights, and ``channels_from_mot`` reads its ``.mot``
result back into BVH channel values on the skeleton (degrees, skeleton units). ``fit_opensim``
does all three on ikfit's own problem (a ``MarkerModel`` and an array of marker positions), so
OpenSim is one more fitting method (``ikfit run --method opensim``, ``ikfit.Method("opensim")``).
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np

from ._atomic import atomic_write
from ._errors import IkfitError
from ._kinematics import MarkerModel
from ._markers import Marker, MarkerData
from ._skeleton import Skeleton, channel_axis, is_rotation
from ._units import unit_scale
from .io._angles import read_angles
from .io._trc import write_trc

_AXES = ((1, 0, 0), (0, 1, 0), (0, 0, 1))


def osim_name(name: str) -> str:
    """An OpenSim-safe component name (OpenSim refuses slashes, spaces and a few others)."""
    return re.sub(r"[^A-Za-z0-9_.\-]", "_", name.replace(" ", "_"))


def coordinate_names(skeleton: Skeleton) -> list[str]:
    """The OpenSim coordinate name of every channel, in BVH order (``Joint_Channel``)."""
    return [osim_name(f"{j}_{c}") for j, c in skeleton.channel_labels()]


def _vec(v) -> str:
    return " ".join(repr(float(x)) for x in v)


def _offset_frame(name: str, parent_path: str, translation) -> str:
    return (f'<PhysicalOffsetFrame name="{name}"><socket_parent>{parent_path}</socket_parent>'
            f"<translation>{_vec(translation)}</translation><orientation>0 0 0</orientation>"
            "</PhysicalOffsetFrame>")  # fmt: skip


def _axis(name: str, coord: str | None, axis) -> str:
    fn = ('<LinearFunction name="function"><coefficients>1 0</coefficients></LinearFunction>'
          if coord else '<Constant name="function"><value>0</value></Constant>')  # fmt: skip
    return (f'<TransformAxis name="{name}"><coordinates>{coord or ""}</coordinates>'
            f"<axis>{_vec(axis)}</axis>{fn}</TransformAxis>")  # fmt: skip


def _hinge_couplers(skeleton: Skeleton, hinges, locked) -> str:
    """``CoordinateCouplerConstraint`` XML holding each hinge's joint to its axis (module
    docstring); a hinge with a locked coordinate is left out (the fit holds its free channels
    only, which OpenSim's couplers cannot say)."""
    from ._rotations import matrix_to_euler_np

    coords = coordinate_names(skeleton)
    out = []
    for joint, axis in hinges:
        node = skeleton.index(joint)
        start = int(skeleton.channel_start[node])
        rot = [(start + k, c) for k, c in enumerate(skeleton.channels[node]) if is_rotation(c)]
        if len(rot) != 3 or any(c in locked for c, _ in rot):
            continue
        a = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
        order = "".join(c[0] for _, c in rot)
        theta = np.radians(np.arange(-90.0, 90.0 + 1e-9, 2.0))
        k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        turns = [np.eye(3) + np.sin(t) * k + (1 - np.cos(t)) * k @ k for t in theta]
        angles = np.radians(np.array([matrix_to_euler_np(r, order)[0] for r in turns]))
        lead = int(np.argmax([abs(a[channel_axis(c)]) for _, c in rot]))
        if np.all(np.diff(angles[:, lead]) < 0):  # the lead angle falls as the turn grows
            angles = angles[::-1]
        if not np.all(np.diff(angles[:, lead]) > 0):  # no lead angle to follow the turn by
            continue
        for d in range(3):
            if d == lead:
                continue
            xs, ys = angles[:, lead], angles[:, d]
            out.append(f'<CoordinateCouplerConstraint name="{osim_name(f"{joint}_hinge_{d}")}">'
                       "<isEnforced>true</isEnforced><coupled_coordinates_function><SimmSpline>"
                       f"<x>{_vec(xs)}</x><y>{_vec(ys)}</y></SimmSpline>"
                       "</coupled_coordinates_function><independent_coordinate_names>"
                       f"{coords[rot[lead][0]]}</independent_coordinate_names>"
                       f"<dependent_coordinate_name>{coords[rot[d][0]]}"
                       "</dependent_coordinate_name><scale_factor>1</scale_factor>"
                       "</CoordinateCouplerConstraint>")  # fmt: skip
    return "".join(out)


def osim_model_text(skeleton: Skeleton, markers: Sequence[Marker], *, locked: Sequence[int] = (),
                    limits: Mapping | None = None, name: str = "ikfit",
                    hinges: Sequence = ()) -> str:  # fmt: skip
    """The OpenSim 4 model (XML text) of ``skeleton`` with ``markers``; see the module docstring.

    ``locked``: channel indices to lock at 0 (what ikfit's fit does not vary: ``fixed_channels``,
    the locked ones and those no marker moves). ``limits``: ``{joint: {channel: (lo_deg, hi_deg)}}``, clamped.
    ``hinges``: ``SolverOptions.hinge``, joints held to one axis by coordinate couplers.
    """
    m_per_unit = unit_scale(skeleton.unit, "m")
    coords = coordinate_names(skeleton)
    locked = set(int(i) for i in locked)
    limits = limits or {}
    hosting = {m.joint for m in markers}
    bodies, joints = [], []
    body_path = {}
    for i, node in enumerate(skeleton.names):
        if skeleton.end_site[i] and node not in hosting:
            continue
        parent = skeleton.parents[i]
        if parent >= 0 and skeleton.names[parent] not in body_path:
            continue
        body = osim_name(node)
        body_path[node] = f"/bodyset/{body}"
        bodies.append(f'<Body name="{body}"><mass>1</mass><mass_center>0 0 0</mass_center>'
                      "<inertia>0.01 0.01 0.01 0 0 0</inertia></Body>")  # fmt: skip
        parent_path = "/ground" if parent < 0 else body_path[skeleton.names[parent]]
        chans = skeleton.channels[i]
        start = int(skeleton.channel_start[i])
        location = np.asarray(skeleton.offsets[i], dtype=float) * m_per_unit
        for c in chans:
            if not is_rotation(c):
                location[channel_axis(c)] = 0.0  # the position channel replaces it
        jname = osim_name(f"{node}_joint")
        frames = (f"<frames>{_offset_frame(f'{body}_in_parent', parent_path, location)}"
                  f"{_offset_frame(f'{body}_origin', body_path[node], (0, 0, 0))}</frames>")  # fmt: skip
        sockets = (f"<socket_parent_frame>{body}_in_parent</socket_parent_frame>"
                   f"<socket_child_frame>{body}_origin</socket_child_frame>")  # fmt: skip
        if not chans:
            joints.append(f'<WeldJoint name="{jname}">{sockets}{frames}</WeldJoint>')
            continue
        coord_xml, rot, trans = [], [], {}
        for k, c in enumerate(chans):
            cn = coords[start + k]
            lo, hi = limits.get(node, {}).get(c, (None, None))
            rotation = is_rotation(c)
            if lo is None:
                lo, hi, clamped = (
                    (-4 * np.pi, 4 * np.pi, "false") if rotation else (-1e3, 1e3, "false")
                )
            else:
                lo, hi, clamped = np.radians(lo), np.radians(hi), "true"
            is_locked = "true" if start + k in locked else "false"
            coord_xml.append(f'<Coordinate name="{cn}"><default_value>0</default_value>'
                             f"<range>{_vec((lo, hi))}</range><clamped>{clamped}</clamped>"
                             f"<locked>{is_locked}</locked></Coordinate>")  # fmt: skip
            if rotation:
                rot.append((cn, channel_axis(c)))
            else:
                trans[channel_axis(c)] = cn
        used = [a for _, a in rot]
        spare = [a for a in (0, 1, 2) if a not in used]
        slots = rot + [(None, a) for a in spare[: 3 - len(rot)]]
        axes = [_axis(f"rotation{k + 1}", cn, _AXES[a]) for k, (cn, a) in enumerate(slots)]
        axes += [_axis(f"translation{a + 1}", trans.get(a), _AXES[a]) for a in (0, 1, 2)]
        joints.append(f'<CustomJoint name="{jname}">{sockets}<coordinates>{"".join(coord_xml)}'
                      f"</coordinates>{frames}<SpatialTransform>{''.join(axes)}"
                      "</SpatialTransform></CustomJoint>")  # fmt: skip
    marker_xml = []
    for mk in markers:
        if mk.joint not in body_path:
            raise IkfitError(f"marker {mk.name!r}: joint {mk.joint!r} is not in the skeleton")
        loc = np.asarray(mk.offset, dtype=float) * m_per_unit
        marker_xml.append(f'<Marker name="{escape(osim_name(mk.name))}"><socket_parent_frame>'
                          f"{body_path[mk.joint]}</socket_parent_frame><location>{_vec(loc)}"
                          "</location><fixed>false</fixed></Marker>")  # fmt: skip
    couplers = _hinge_couplers(skeleton, hinges, locked)
    return ('<?xml version="1.0" encoding="UTF-8" ?>\n<OpenSimDocument Version="40000">'
            f'<Model name="{escape(osim_name(name))}"><gravity>0 -9.80665 0</gravity>'
            "<length_units>meters</length_units><force_units>N</force_units>"
            f'<BodySet name="bodyset"><objects>{"".join(bodies)}</objects></BodySet>'
            f'<JointSet name="jointset"><objects>{"".join(joints)}</objects></JointSet>'
            f'<ConstraintSet name="constraintset"><objects>{couplers}</objects></ConstraintSet>'
            f'<MarkerSet name="markerset"><objects>{"".join(marker_xml)}</objects></MarkerSet>'
            "</Model></OpenSimDocument>\n")  # fmt: skip


def write_osim(path, skeleton: Skeleton, markers: Sequence[Marker], *, protect=(),
               **kwargs) -> None:  # fmt: skip
    """``osim_model_text(skeleton, markers, **kwargs)`` to ``path`` (atomically; never over a
    path in ``protect``)."""
    with atomic_write(path, protect=protect) as f:
        f.write(osim_model_text(skeleton, markers, **kwargs))


def to_opensim_values(skeleton: Skeleton, channels: np.ndarray) -> np.ndarray:
    """BVH channel values (degrees, skeleton units) -> OpenSim coordinate values (rad, m)."""
    q = np.array(channels, dtype=float)
    rot = np.array([is_rotation(c) for _, c in skeleton.channel_labels()], dtype=bool)
    q[..., rot] = np.radians(q[..., rot])
    q[..., ~rot] *= unit_scale(skeleton.unit, "m")
    return q


def channels_from_mot(skeleton: Skeleton, labels: Sequence[str], values: np.ndarray,
                      in_degrees: bool = True) -> np.ndarray:  # fmt: skip
    """OpenSim's IK ``.mot`` columns (rotations in degrees when ``in_degrees``, translations in
    metres) back to BVH channel values on ``skeleton``; coordinates it lacks read 0."""
    index = {n: k for k, n in enumerate(labels)}
    values = np.asarray(values, dtype=float)
    out = np.zeros((values.shape[0], skeleton.n_channels))
    to_unit = unit_scale("m", skeleton.unit)
    for c, ((_, chan), name) in enumerate(
        zip(skeleton.channel_labels(), coordinate_names(skeleton), strict=True)
    ):
        if name in index:
            v = values[:, index[name]]
            if is_rotation(chan):
                out[:, c] = v if in_degrees else np.degrees(v)
            else:
                out[:, c] = v * to_unit
    return out


def import_opensim():
    """The ``opensim`` module, quiet (errors only, no ``opensim.log`` in the working folder)."""
    try:
        import opensim
    except ImportError:
        raise IkfitError(
            "the opensim package is not installed (pip install opensim==4.6)"
        ) from None
    opensim.Logger.removeFileSink()
    opensim.Logger.setLevelString("error")
    return opensim


def fit_opensim(model: MarkerModel, positions: np.ndarray, rate: float, *, weights,
                locked: Sequence[int] = (), limits: Mapping | None = None, accuracy: float = 1e-5,
                folder=None, hinges: Sequence = ()) -> tuple[np.ndarray, float]:  # fmt: skip
    """OpenSim's IK on ikfit's problem: ``positions`` (frames, markers, 3; skeleton units, Y up,
    NaN gaps) go to a TRC (mm), the model to an ``.osim`` with the ``locked`` channels locked and
    ``limits`` clamped, ``hinges`` coupled, markers weighted by ``weights``; returns (channels (frames, C) as BVH
    values, seconds of the tool's run). The files go to a temporary folder, or stay in
    ``folder`` (``trial.trc``, ``model.osim``, ``trial_ik.mot``, the marker errors)."""
    import tempfile

    sk = model.skeleton
    positions = np.asarray(positions, dtype=float)
    with contextlib.ExitStack() as stack:
        if folder is None:
            folder = stack.enter_context(tempfile.TemporaryDirectory(prefix="ikfit-opensim-"))
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        trc = folder / "trial.trc"
        mm = unit_scale(sk.unit, "mm")
        write_trc(trc, MarkerData(model.names, positions * mm, rate, unit="mm", up="y"))
        osim_path = folder / "model.osim"
        write_osim(osim_path, sk, model.markers(), locked=locked, limits=limits, hinges=hinges)
        w = {n: float(x) for n, x in zip(model.names, np.asarray(weights), strict=True) if x > 0}
        mot, seconds = run_opensim_ik(osim_path, trc, folder, weights=w, accuracy=accuracy)
        labels, _, values = read_angles(mot)
    if len(values) != len(positions):
        raise IkfitError(f"OpenSim's IK returned {len(values)} frames of {len(positions)}")
    return channels_from_mot(sk, labels, values), seconds


@contextlib.contextmanager
def _quiet_stdout():
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def run_opensim_ik(osim_path, trc_path, out_dir, *, weights: Mapping[str, float],
                   time_range: tuple[float, float] | None = None,
                   accuracy: float = 1e-5) -> tuple[Path, float]:  # fmt: skip
    """OpenSim's ``InverseKinematicsTool`` on ``trc_path`` with ``weights`` per marker (markers
    left out get no task); returns ``(mot path, seconds of tool.run())``. Marker errors are
    reported next to the ``.mot`` (``*_ik_marker_errors.sto``)."""
    osim = import_opensim()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    model = osim.Model(str(osim_path))
    model.initSystem()
    tool = osim.InverseKinematicsTool()
    tool.setName(osim_name(Path(trc_path).stem))
    tool.setModel(model)
    tool.setMarkerDataFileName(str(trc_path))
    tasks = tool.getIKTaskSet()
    for name, w in weights.items():
        task = osim.IKMarkerTask()
        task.setName(osim_name(name))
        task.setWeight(float(w))
        task.setApply(True)
        tasks.cloneAndAppend(task)
    if time_range is not None:
        tool.setStartTime(float(time_range[0]))
        tool.setEndTime(float(time_range[1]))
    else:
        table = osim.TimeSeriesTableVec3(str(trc_path))
        times = table.getIndependentColumn()
        tool.setStartTime(float(times[0]))
        tool.setEndTime(float(times[-1]))
    tool.set_accuracy(accuracy)
    mot = out_dir / f"{osim_name(Path(trc_path).stem)}_ik.mot"
    tool.setOutputMotionFileName(str(mot))
    tool.setResultsDir(str(out_dir))
    tool.set_report_errors(True)
    with _quiet_stdout():  # the tool prints the model's summary on C++'s stdout
        t0 = time.perf_counter()
        ok = tool.run()
        seconds = time.perf_counter() - t0
    if not ok or not mot.is_file():
        raise IkfitError("OpenSim's InverseKinematicsTool failed", path=trc_path)
    return mot, seconds


def markers_from_mot(osim_path, mot_path) -> MarkerData:
    """OpenSim's own forward kinematics: the markers of the model at ``osim_path`` where its
    coordinates take the values of ``mot_path`` (an IK result: rotational coordinates in degrees,
    or radians where its header says ``inDegrees=no``; translational in metres) in every row, as
    a MarkerData (mm, the
    model's axes, Y up; the rate from the ``.mot``'s times). Coordinates the ``.mot`` does not
    list keep their defaults, a column that is no coordinate of the model is an error; a coordinate driven by another (a CustomJoint's spline, such as
    gait2354's knee translations) follows it as OpenSim computes it. Synthetic captures whose
    true angles are a peer's (``tests/test_references.py``)."""
    osim = import_opensim()
    labels, times, values = read_angles(mot_path)
    header = Path(mot_path).read_text(encoding="utf-8-sig").split("endheader")[0]
    per_unit = 1.0 if "indegrees=no" in header.replace(" ", "").lower() else np.pi / 180.0
    model = osim.Model(str(osim_path))
    with _quiet_stdout():
        state = model.initSystem()
    coords = model.getCoordinateSet()
    unknown = sorted(set(labels) - {coords.get(i).getName() for i in range(coords.getSize())})
    if unknown:  # a table of another model: its values would be dropped without a word
        raise IkfitError(f"{len(unknown)} column(s) are not coordinates of "
                         f"{Path(osim_path).name}: {', '.join(unknown[:5])}", path=mot_path)  # fmt: skip
    columns = []
    for i in range(coords.getSize()):
        c = coords.get(i)
        if c.getName() in labels:
            rotational = c.getMotionType() == osim.Coordinate.Rotational
            columns.append((c, labels.index(c.getName()), per_unit if rotational else 1.0))
    marker_set = model.getMarkerSet()
    names = tuple(marker_set.get(j).getName() for j in range(marker_set.getSize()))
    positions = np.empty((len(times), len(names), 3))
    for k in range(len(times)):
        for c, col, to_si in columns:
            c.setValue(state, float(values[k, col]) * to_si, False)
        model.realizePosition(state)
        for j in range(len(names)):
            p = marker_set.get(j).getLocationInGround(state)
            positions[k, j] = (p.get(0), p.get(1), p.get(2))
    rate = (len(times) - 1) / float(times[-1] - times[0]) if len(times) > 1 else 1.0
    return MarkerData(names, positions * 1000.0, rate, unit="mm", up="y",
                      source=f"{Path(mot_path).name} through {Path(osim_path).name}")  # fmt: skip


def model_capture(osim_path, mot_path, *, leave_out=(), noise_mm: float = 1.0,
                  gaps: float = 0.03, seed: int = 0) -> MarkerData:  # fmt: skip
    """A synthetic capture whose true angles are the ``.mot``'s: ``markers_from_mot``'s markers
    without those named in ``leave_out``, with ``noise_mm`` of Gaussian noise per coordinate
    (seed ``seed``) and ``gaps`` of the samples dropped in runs (seed ``seed + 1``;
    ``_synth_artifacts``)."""
    from ._synth_artifacts import drop_gaps, white_noise

    truth = markers_from_mot(osim_path, mot_path)
    leave = set(leave_out)
    keep = [i for i, n in enumerate(truth.names) if n not in leave]
    p = white_noise(truth.positions[:, keep], noise_mm, mm_per_unit=1.0, seed=seed)
    return MarkerData(tuple(truth.names[i] for i in keep), drop_gaps(p, gaps, seed=seed + 1),
                      truth.rate, unit="mm", up="y", source=f"{truth.source}, synthetic")  # fmt: skip
