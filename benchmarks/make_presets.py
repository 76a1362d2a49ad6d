"""Write the marker-set presets in ``configs/``: their skeleton BVH files and TOML configs.

    python benchmarks/make_presets.py [--osim PATH]

The output is committed; ``tests/test_presets.py`` checks that this script reproduces it byte for
byte, so edit the numbers here and rerun, never the generated files.

Two skeletons are built from adult anthropometry, one from an OpenSim model:

- ``lower-body.bvh`` (``plug-in-gait-lower``, ``helen-hayes``) and ``full-body.bvh``
  (``plug-in-gait``): a nominal 1.75 m adult, millimetres, **Y up, facing +Z, its left is +X**,
  standing with straight legs and the arms hanging (palms facing the thighs). Root ``Pelvis`` at
  the midpoint of the hip joint centres. Hip joint centres from the ASIS by Harrington et al.'s
  regression (J Biomech 2007) for an inter-ASIS width PW = 250 mm and pelvis depth PD = 170 mm:
  posterior 0.24 PD + 9.9 = 51 mm, inferior 0.30 PW + 10.9 = 86 mm, lateral 0.33 PW + 7.3 = 90 mm;
  thigh 430 mm, shank 420 mm, ankle centre 85 mm above the floor (Winter's segment fractions of
  height: 0.245, 0.246, 0.039 H). Marker offsets are where the Plug-in Gait / Helen Hayes manuals
  put the markers, checked against the inter-marker distances of the real files in
  ``../shared/data`` (KNE 55 mm lateral of the knee centre, ANK 40 mm lateral of the ankle
  centre, HEE behind and TOE over the 2nd metatarsal head about 40 mm above the floor, ...).
  Rest-pose channels are zero; non-root channels are ``Xrotation Zrotation Yrotation``
  (flexion about the lateral X axis outermost, then ab/adduction about Z, then axial rotation
  about the segment's Y), the root's ``Yrotation Xrotation Zrotation`` (heading outermost).
- ``gait2354.bvh``: OpenSim's gait2354 as scaled for ``subject01`` (``subject01_simbody.osim``),
  converted to millimetres with OpenSim's own axes (X forward, Y up, Z to the right; every body
  frame at the default pose is aligned with the ground in this model, which the converter checks).
  Each BVH joint is an OpenSim body, placed at the joint that moves it; marker offsets are the
  model's marker locations in the body's frame. Approximations, because BVH rotates about the
  frame axes only: the knee's moving centre (its translations are splines of the knee angle) is a
  fixed hinge at its place at knee angle 0; the ankle is a 3-channel joint (``talus_*``) held to
  OpenSim's oblique ankle axis (``[solver] hinge``: the one coordinate of that joint), with
  ``calcn_*`` fused to it: the subtalar, which the example's IK setup holds at 0 (a coordinate
  task of weight 1000), moves nothing; ``mtp``, held the same way, is a ``Zrotation`` hinge no
  marker sees (locked). The left hip's adduction and rotation axes are
  OpenSim's negated, so those BVH angles have the opposite sign to OpenSim's ``*_l`` coordinates.
"""

from __future__ import annotations

import argparse
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from ikfit._skeleton import POSITION_CHANNELS, make_skeleton  # noqa: E402
from ikfit.io._bvh import format_bvh  # noqa: E402

XZY = ("Xrotation", "Zrotation", "Yrotation")
ZXY = ("Zrotation", "Xrotation", "Yrotation")
ROOT_CH = POSITION_CHANNELS + ("Yrotation", "Xrotation", "Zrotation")
SIDES = (("Left", "L", 1.0), ("Right", "R", -1.0))
DEFAULT_OSIM = ROOT.parent / "shared" / "data" / "opensim-gait2354" / "subject01_simbody.osim"

# -- the nominal adult (mm; X = the figure's left, Y up, Z forward) ------------------------------

HIP_HALF_WIDTH = 90.0  # 0.33 * 250 + 7.3
ASIS_FROM_HJC = (125.0, 86.0, 51.0)  # lateral, up, forward of the hip joint centre
PSIS_FROM_HJC = (50.0, 86.0, 51.0 - 170.0)
THIGH, SHANK, ANKLE_HEIGHT = 430.0, 420.0, 85.0


def _leg_rows(side: str, s: float):
    rows = [
        (f"{side}Hip", "Pelvis", (s * HIP_HALF_WIDTH, 0.0, 0.0), XZY),
        (f"{side}Knee", f"{side}Hip", (0.0, -THIGH, 0.0), XZY),
        (f"{side}Ankle", f"{side}Knee", (0.0, -SHANK, 0.0), XZY),
        (f"{side}Toe", f"{side}Ankle", (0.0, -60.0, 150.0), XZY),  # 2nd MTP joint
    ]
    return rows, {f"{side}Toe": (0.0, -15.0, 55.0)}


def lower_body_skeleton():
    rows = [("Pelvis", None, (0.0, THIGH + SHANK + ANKLE_HEIGHT, 0.0), ROOT_CH)]
    ends = {}
    for side, _, s in SIDES:
        r, e = _leg_rows(side, s)
        rows += r
        ends.update(e)
    return make_skeleton(rows, unit="mm", end_sites=ends)


def full_body_skeleton():
    rows = [
        ("Pelvis", None, (0.0, THIGH + SHANK + ANKLE_HEIGHT, 0.0), ROOT_CH),
        ("Spine", "Pelvis", (0.0, 150.0, -35.0), XZY),  # L5/S1, trunk segment L5 -> C7
        ("Neck", "Spine", (0.0, 395.0, -5.0), XZY),  # C7/T1
        ("Head", "Neck", (0.0, 120.0, 20.0), XZY),  # atlanto-occipital joint
    ]
    ends = {"Head": (0.0, 150.0, 10.0)}  # vertex: 1750 mm
    for side, _, s in SIDES:
        rows += [
            (f"{side}Collar", "Spine", (s * 20.0, 350.0, 75.0), XZY),  # sternoclavicular joint
            (f"{side}Shoulder", f"{side}Collar", (s * 160.0, 5.0, -70.0), XZY),  # glenohumeral
            (f"{side}Elbow", f"{side}Shoulder", (0.0, -290.0, 0.0), XZY),
            (f"{side}Wrist", f"{side}Elbow", (0.0, -260.0, 0.0), XZY),
        ]
        ends[f"{side}Wrist"] = (0.0, -180.0, 0.0)
    for side, _, s in SIDES:
        r, e = _leg_rows(side, s)
        rows += r
        ends.update(e)
    return make_skeleton(rows, unit="mm", end_sites=ends)


def _pelvis_markers(prefix_psis: bool):
    ax, ay, az = ASIS_FROM_HJC
    px, py, pz = PSIS_FROM_HJC
    out = [
        ("LASI", "Pelvis", (ax, ay, az)),
        ("RASI", "Pelvis", (-ax, ay, az)),
    ]
    if prefix_psis:
        out += [("LPSI", "Pelvis", (px, py, pz)), ("RPSI", "Pelvis", (-px, py, pz))]
    out.append(("SACR", "Pelvis", (0.0, py, pz)))  # the midpoint of the PSIS
    return out


def pig_leg_markers():
    out = []
    for side, c, s in SIDES:
        out += [
            (f"{c}THI", f"{side}Hip", (s * 75.0, -250.0, 0.0)),  # lateral, lower third
            (f"{c}KNE", f"{side}Hip", (s * 55.0, -THIGH, 0.0)),  # lateral femoral epicondyle
            (f"{c}TIB", f"{side}Knee", (s * 65.0, -200.0, 0.0)),  # lateral, lower half
            (f"{c}ANK", f"{side}Knee", (s * 40.0, -SHANK, 0.0)),  # lateral malleolus
            (f"{c}HEE", f"{side}Ankle", (0.0, -40.0, -55.0)),  # calcaneus, TOE's height
            (f"{c}TOE", f"{side}Ankle", (0.0, -42.0, 140.0)),  # 2nd metatarsal head
        ]
    return out


def pig_upper_markers():
    out = [
        ("LFHD", "Head", (70.0, 80.0, 95.0)),
        ("RFHD", "Head", (-70.0, 80.0, 95.0)),
        ("LBHD", "Head", (70.0, 45.0, -65.0)),
        ("RBHD", "Head", (-70.0, 45.0, -65.0)),
        ("C7", "Spine", (0.0, 415.0, -65.0)),
        ("T10", "Spine", (0.0, 165.0, -85.0)),
        ("CLAV", "Spine", (0.0, 355.0, 95.0)),  # jugular notch
        ("STRN", "Spine", (0.0, 185.0, 145.0)),  # xiphoid process
        ("RBAK", "Spine", (-80.0, 295.0, -90.0)),  # right scapula (the asymmetry marker)
    ]
    for side, c, s in SIDES:
        out += [
            (f"{c}SHO", f"{side}Collar", (s * 160.0, 60.0, -65.0)),  # acromion, 55 above the GH
            (f"{c}ELB", f"{side}Shoulder", (s * 40.0, -290.0, 0.0)),  # lateral epicondyle
            (f"{c}WRA", f"{side}Elbow", (0.0, -260.0, 40.0)),  # radial styloid (thumb side)
            (f"{c}WRB", f"{side}Elbow", (0.0, -260.0, -40.0)),  # ulnar styloid
            (f"{c}FIN", f"{side}Wrist", (s * 15.0, -85.0, 15.0)),  # 2nd metacarpal head, dorsum
        ]
    return out


def helen_hayes_markers():
    # Helen Hayes (Kadaba et al. 1990) as Motion Analysis Cortex labels it: thigh and shank
    # markers on lateral wands at mid-segment, the sacral marker above the PSIS midpoint.
    ax, ay, az = ASIS_FROM_HJC
    out = [
        ("RASI", "Pelvis", (-ax, ay, az)),
        ("LASI", "Pelvis", (ax, ay, az)),
        ("VSAC", "Pelvis", (0.0, 116.0, -150.0)),
    ]
    for side, c, s in (SIDES[1], SIDES[0]):
        out += [
            (f"{c}THI", f"{side}Hip", (s * 110.0, -250.0, 0.0)),  # wand, mid-thigh
            (f"{c}KNE", f"{side}Hip", (s * 55.0, -THIGH, 0.0)),  # lateral femoral epicondyle
            (f"{c}SHA", f"{side}Knee", (s * 100.0, -200.0, 0.0)),  # wand, mid-shank
            (f"{c}ANK", f"{side}Knee", (s * 40.0, -SHANK, 0.0)),  # lateral malleolus
            (f"{c}HEE", f"{side}Ankle", (0.0, -35.0, -60.0)),  # calcaneus
            (f"{c}.TO", f"{side}Ankle", (0.0, -30.0, 150.0)),  # between 2nd and 3rd MT heads
        ]
    return out


# -- OpenSim gait2354 -> BVH -----------------------------------------------------------------


def _natural_spline(x, y, at: float) -> float:
    from scipy.interpolate import CubicSpline

    return float(CubicSpline(np.asarray(x), np.asarray(y), bc_type="natural")(at))


def _floats(text: str) -> np.ndarray:
    return np.array([float(v) for v in text.split()])


def _axis_value(fn: ET.Element, q: float = 0.0) -> float:
    """An OpenSim TransformAxis function's value at coordinate value ``q``."""
    if fn.tag == "MultiplierFunction":
        inner = list(fn.find("function"))[0]
        return float(fn.findtext("scale")) * _axis_value(inner, q)
    if fn.tag == "Constant":
        return float(fn.findtext("value"))
    if fn.tag == "LinearFunction":
        a, b = _floats(fn.findtext("coefficients"))
        return a * q + b
    if fn.tag == "SimmSpline":
        return _natural_spline(_floats(fn.findtext("x")), _floats(fn.findtext("y")), q)
    raise ValueError(f"unsupported OpenSim function {fn.tag}")


GAIT2354_BODIES = {  # body: BVH channels (OpenSim's rotation axes, in their order)
    "pelvis": POSITION_CHANNELS + ZXY,  # pelvis_tilt (Z), list (X), rotation (Y)
    "femur_r": ZXY, "tibia_r": ("Zrotation",), "talus_r": ZXY, "calcn_r": (),
    "toes_r": ("Zrotation",),
    "femur_l": ZXY, "tibia_l": ("Zrotation",), "talus_l": ZXY, "calcn_l": (),
    "toes_l": ("Zrotation",),
    "torso": ZXY,  # lumbar extension (Z), bending (X), rotation (Y)
}  # fmt: skip


def gait2354(osim: Path):
    """The gait2354 skeleton (mm), its markers [(name, body, offset mm)] and its hinges
    [(body, axis)] from an .osim file: a body of three BVH rotation channels whose joint has one
    rotational coordinate turns about that coordinate's axis (the joint's parent frame is
    unrotated, checked below, so the axis is the BVH joint's rest frame's)."""
    doc = ET.parse(osim).getroot()
    rows, markers, hinges = [], [], []
    defaults = {c.get("name"): float(c.findtext("default_value")) for c in doc.iter("Coordinate")}
    for joint in doc.iter("CustomJoint"):
        frames = {f.get("name"): f for f in joint.iter("PhysicalOffsetFrame")}
        parent_f = frames[joint.findtext("socket_parent_frame")]
        child_f = frames[joint.findtext("socket_child_frame")]
        for f in (parent_f, child_f):
            if np.any(_floats(f.findtext("orientation")) != 0.0):
                raise ValueError(f"{joint.get('name')}: rotated offset frames are not supported")
        if np.any(_floats(child_f.findtext("translation")) != 0.0):
            raise ValueError(f"{joint.get('name')}: the child frame must sit at the body origin")
        parent = parent_f.findtext("socket_parent").rsplit("/", 1)[-1]
        child = child_f.findtext("socket_parent").rsplit("/", 1)[-1]
        # The joint's translation at the default pose (the knee's moving centre frozen there).
        t = np.zeros(3)
        for axis in joint.iter("TransformAxis"):
            if axis.get("name").startswith("translation"):
                coord = (axis.findtext("coordinates") or "").strip()
                value = _axis_value(list(axis)[-1], defaults.get(coord, 0.0))
                t += _floats(axis.findtext("axis")) * value
        offset = _floats(parent_f.findtext("translation")) + t
        turns = [_floats(axis.findtext("axis")) for axis in joint.iter("TransformAxis")
                 if axis.get("name").startswith("rotation")
                 and (axis.findtext("coordinates") or "").strip()]  # fmt: skip
        if sum(c.endswith("rotation") for c in GAIT2354_BODIES[child]) == 3 and len(turns) == 1:
            hinges.append((child, tuple(turns[0] / np.linalg.norm(turns[0]))))
        rows.append((child, None if parent == "ground" else parent, tuple(1000.0 * offset),
                     GAIT2354_BODIES[child]))  # fmt: skip
    for m in doc.iter("Marker"):
        body = m.findtext("socket_parent_frame").rsplit("/", 1)[-1]
        markers.append((m.get("name"), body, tuple(1000.0 * _floats(m.findtext("location")))))
    top = next(loc for name, body, loc in markers if name == "Top.Head")
    toe = {s: next(loc for n, b, loc in markers if n == f"{s.upper()}.Toe.Tip") for s in "rl"}
    mtp = {r[0]: r[2] for r in rows if r[0].startswith("toes_")}
    ends = {"torso": top}
    for s in "rl":
        ends[f"toes_{s}"] = tuple(np.subtract(toe[s], mtp[f"toes_{s}"]))
    return make_skeleton(rows, unit="mm", end_sites=ends), markers, hinges


# -- output ----------------------------------------------------------------------------------


def _num(v: float) -> str:
    text = f"{round(float(v), 3) + 0.0:.3f}".rstrip("0")
    return text + "0" if text.endswith(".") else text


def setup_weights(path: Path) -> dict[str, float]:
    """Marker weights of an OpenSim IK setup file (its applied IKMarkerTasks)."""
    root = ET.parse(path).getroot()
    return {t.get("name"): float(t.findtext("weight")) for t in root.iter("IKMarkerTask")
            if (t.findtext("apply") or "true").strip() == "true"}  # fmt: skip


# Wand and cluster markers, not bony landmarks: calibration lets them turn about their segment's
# long axis (Plug-in Gait and Helen Hayes thigh/shank/arm wands, gait2354's thigh and shank
# clusters).
TRACKING = re.compile(r"(THI|TIB|SHA|UPA|FRM)$|\.(Thigh|Shank)\.")


def _toml(header: str, bvh: str, markers, lock: list[str], lock_note: str, limits=(),
          weights=None, hinges=()) -> str:  # fmt: skip
    lines = [f"# {ln}" if ln else "#" for ln in header.strip().splitlines()]
    lines += ["", "[skeleton]", f'bvh = "{bvh}"', 'unit = "mm"', "", "[markers]"]
    keys = [n if n.replace("_", "").isalnum() else f'"{n}"' for n, _, _ in markers]
    width = max(len(k) for k in keys)
    for key, (name, joint, off) in zip(keys, markers, strict=True):
        vals = ", ".join(_num(v) for v in off)
        w = (weights or {}).get(name, 1.0)
        weight = f", weight = {w:g}" if w != 1.0 else ""
        track = ", tracking = true" if TRACKING.search(name) else ""
        lines.append(f'{key:<{width}} = {{ joint = "{joint}", offset = [{vals}]{weight}{track} }}')
    # A nominal skeleton leaves residuals of tens of mm, and LM then needs more than the default
    # 30 steps a frame to meet its tolerance on some frames (measured on the real files).
    lines += ["", "[solver]", 'method = "robust"', "max_steps = 100"]
    lines += [f"# {ln}" for ln in lock_note.strip().splitlines()]
    lines.append("lock = [")
    lines += [f'  "{x}",' for x in lock]
    lines.append("]")
    if hinges:
        lines.append("# Joints that turn about one axis (in their rest frame), as OpenSim's do.")
        lines.append("[solver.hinge]")
        lines += [f"{joint} = [{', '.join(f'{v:.8g}' for v in axis)}]" for joint, axis in hinges]
    if limits:
        note, rows = limits
        lines += ["", *[f"# {ln}" for ln in note.strip().splitlines()], "[limits]"]
        for joint, chans in rows:
            inner = ", ".join(f"{c} = [{lo}, {hi}]" for c, (lo, hi) in chans.items())
            lines.append(f'"{joint}" = {{ {inner} }}')
    return "\n".join(lines) + "\n"


PIG_LIMIT_NOTE = """Anatomical ranges in this skeleton's channels (degrees). Signs (facing +Z, left +X):
hip +Xrotation is extension, knee +Xrotation flexion, ankle +Xrotation plantarflexion, hip
+Zrotation moves the foot toward +X (abduction on the left, adduction on the right)."""


def _leg_limits():
    rows = []
    for side, abd in (("Left", (-30, 45)), ("Right", (-45, 30))):
        rows += [
            (f"{side}Hip", {"Xrotation": (-125, 30), "Zrotation": abd, "Yrotation": (-45, 45)}),
            (f"{side}Knee", {"Xrotation": (-10, 150), "Zrotation": (-15, 15), "Yrotation": (-30, 30)}),
            (f"{side}Ankle", {"Xrotation": (-30, 50), "Zrotation": (-30, 30), "Yrotation": (-30, 30)}),
        ]  # fmt: skip
    return rows


PIG_UPPER_LIMIT_NOTE = """The trunk, head and arms (arms hanging along -Y, the wrist markers' bar front to back, so
the thumb forward at rest): Spine and Neck +Xrotation bend forward; shoulder -Xrotation is
flexion (the arm forward), +Zrotation moves the hand toward +X (abduction on the left,
adduction on the right), Yrotation the humerus' turn about its long axis; elbow -Xrotation is
flexion, Yrotation pronation/supination; wrist Zrotation flexion/extension, Xrotation radial and
ulnar deviation. Loose ranges: they hold out the branches a nearly straight elbow leaves open
(the humerus turned half round and the elbow bent backwards fit the markers too), not the
motions people make."""


def _upper_limits():
    rows = [
        ("Spine", {"Xrotation": (-40, 100), "Zrotation": (-45, 45), "Yrotation": (-60, 60)}),
        ("Neck", {"Xrotation": (-70, 80), "Zrotation": (-50, 50), "Yrotation": (-80, 80)}),
    ]
    for side, abd in (("Left", (-90, 180)), ("Right", (-180, 90))):
        rows += [
            (f"{side}Collar", {"Zrotation": (-50, 50), "Yrotation": (-50, 50)}),
            (f"{side}Shoulder", {"Xrotation": (-180, 60), "Zrotation": abd, "Yrotation": (-90, 90)}),
            (f"{side}Elbow", {"Xrotation": (-160, 10), "Yrotation": (-100, 100)}),
            (f"{side}Wrist", {"Xrotation": (-45, 45), "Zrotation": (-90, 90)}),
        ]  # fmt: skip
    return rows


GAIT2354_LIMIT_NOTE = """Anatomical ranges in OpenSim's axes (degrees; X forward, Y up, Z right): femur +Z is hip
flexion, tibia -Z knee flexion, talus +Z dorsiflexion, torso +Z lumbar extension; femur_r +X is
adduction, femur_l +X abduction (its axis is OpenSim's negated)."""


def _gait2354_limits():
    return [
        ("femur_r", {"Zrotation": (-30, 125), "Xrotation": (-45, 30), "Yrotation": (-45, 45)}),
        ("femur_l", {"Zrotation": (-30, 125), "Xrotation": (-30, 45), "Yrotation": (-45, 45)}),
        ("tibia_r", {"Zrotation": (-150, 5)}),
        ("tibia_l", {"Zrotation": (-150, 5)}),
        ("talus_r", {"Zrotation": (-50, 30), "Xrotation": (-30, 30), "Yrotation": (-30, 30)}),
        ("talus_l", {"Zrotation": (-50, 30), "Xrotation": (-30, 30), "Yrotation": (-30, 30)}),
        ("torso", {"Zrotation": (-60, 45), "Xrotation": (-30, 30), "Yrotation": (-40, 40)}),
    ]


def _bvh_text(skeleton) -> str:
    return format_bvh(skeleton, np.zeros((0, skeleton.n_channels)), 0.01, precision=3)


COMMON = """Axes and units: the skeleton {bvh} is in millimetres, Y up, facing +Z, the
figure's left is +X; marker offsets are in the joint's frame (mm). Generated by
benchmarks/make_presets.py (edit the numbers there and rerun, not here)."""


def outputs(osim: Path | None) -> dict[str, str]:
    """File name in configs/ -> text."""
    out = {"lower-body.bvh": _bvh_text(lower_body_skeleton()),
           "full-body.bvh": _bvh_text(full_body_skeleton())}  # fmt: skip
    toes = ["LeftToe", "RightToe"]
    ankle_roll = ["LeftAnkle:Zrotation", "RightAnkle:Zrotation"]
    out["plug-in-gait-lower.toml"] = _toml(
        "Vicon Plug-in Gait, lower body: 17 markers (SACR or LPSI/RPSI, either is fine; the\n"
        "medial and cluster markers of CGM2 are not used). A nominal 1.75 m adult; no subject\n"
        "scaling.\n"
        + COMMON.format(bvh="lower-body.bvh"),
        "lower-body.bvh", _pelvis_markers(True) + pig_leg_markers(), toes + ankle_roll,
        "No marker sits on the toes; the foot's roll about its long axis (ankle Zrotation) is\n"
        "seen by HEE alone and is missing where HEE is (vicon370), as Plug-in Gait's own foot.",
        (PIG_LIMIT_NOTE, _leg_limits()),
    )  # fmt: skip
    out["plug-in-gait.toml"] = _toml(
        "Vicon Plug-in Gait, full body: 36 markers (head, thorax, arms, pelvis, legs). A nominal\n"
        "1.75 m adult with the arms hanging; no subject scaling.\n"
        + COMMON.format(bvh="full-body.bvh"),
        "full-body.bvh", pig_upper_markers() + _pelvis_markers(True) + pig_leg_markers(),
        toes + ankle_roll + ["Head", "LeftCollar:Xrotation", "RightCollar:Xrotation",
                             "LeftElbow:Zrotation", "RightElbow:Zrotation",
                             "LeftWrist:Yrotation", "RightWrist:Yrotation"],
        "Held at rest, as no marker determines them: the toes; the foot's roll; the head on the\n"
        "neck (the four head markers fit Neck's rotation); the clavicle's twist (SHO is its only\n"
        "marker); the elbow's carrying angle (the elbow is a hinge with pronation, Yrotation);\n"
        "the hand's twist about the forearm (FIN is the hand's only marker).",
        (PIG_LIMIT_NOTE + "\n" + PIG_UPPER_LIMIT_NOTE, _leg_limits() + _upper_limits()),
    )  # fmt: skip
    out["helen-hayes.toml"] = _toml(
        "Helen Hayes marker set (Kadaba et al. 1990) as Motion Analysis Cortex labels it: 15\n"
        "lower-body markers (R.TO/L.TO toes, VSAC sacrum, THI/SHA wands). The head and arm\n"
        "markers some labs add (THEA, RSHO, RELB, ...) are not part of it. Nominal 1.75 m adult.\n"
        + COMMON.format(bvh="lower-body.bvh"),
        "lower-body.bvh", helen_hayes_markers(), toes + ankle_roll,
        "No marker sits on the toes; the foot's roll (ankle Zrotation) has no marker but HEE.",
        (PIG_LIMIT_NOTE, _leg_limits()),
    )  # fmt: skip
    if osim is not None and osim.is_file():
        sk, markers, hinges = gait2354(osim)
        setup = osim.parent / "subject01_Setup_IK.xml"
        weights = setup_weights(setup) if setup.is_file() else None
        out["gait2354.bvh"] = _bvh_text(sk)
        out["gait2354.toml"] = _toml(
            "OpenSim gait2354 (the Gait2354 example's subject01, scaled: subject01_simbody.osim):\n"
            "its 39 model markers (static-only R/L.Knee.Lat/Med and Ankle.Lat/Med included) on\n"
            "its bodies, at the model's locations. The arm, elbow, wrist and temple markers of\n"
            "the example's TRC files are not on the model (it has no arms), so they are unused.\n"
            "Axes: OpenSim's (X forward, Y up, Z right), millimetres. The knee is a fixed hinge\n"
            "at its knee-angle-0 centre (OpenSim's moves along a spline). The ankle turns about\n"
            "OpenSim's oblique ankle axis only (talus_*, [solver.hinge]); calcn_* is fused to it,\n"
            "the subtalar and mtp held at 0 as the example's IK setup holds them (coordinate\n"
            "tasks of weight 1000): with a free 3-channel ankle and the model's own markers, the\n"
            "left knee and ankle flexion differ from OpenSim's by 4.5 and 1.6 deg RMS (r 0.990,\n"
            "0.973), with the hinge by 0.6 and 0.8 (r 1.000, 0.994). Marker weights are those of\n"
            "the example's IK setup (subject01_Setup_IK.xml: pelvis markers 10, head 0.1 ...;\n"
            "markers it does not list, 1): with equal weights the pelvis tilts 7 degrees from\n"
            "OpenSim's and the hip flexion follows it. Generated by benchmarks/make_presets.py\n"
            "from the .osim and the setup (edit that, not this).",
            "gait2354.bvh", markers, ["toes_r", "toes_l"],
            "The toes (mtp) carry no marker in gait2354 (the toe markers are on calcn).",
            (GAIT2354_LIMIT_NOTE, _gait2354_limits()), weights, hinges,
        )  # fmt: skip
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--osim", type=Path, default=DEFAULT_OSIM)
    ap.add_argument("--out", type=Path, default=ROOT / "configs")
    args = ap.parse_args(argv)
    if not args.osim.is_file():
        print(f"note: {args.osim} not found; gait2354 is not regenerated", file=sys.stderr)
    for name, text in outputs(args.osim).items():
        (args.out / name).write_text(text, encoding="utf-8")
        print(f"wrote {args.out / name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
