"""The built-in example: a synthetic treadmill walk like the seed paper's test.

10 markers (the paper's set, at joint centres), 60 frames/s, 300 frames (5 s), 5.6 km/h, made from
the ``paper`` skeleton with gait angle curves shaped like normative adult walking (Winter's
sagittal hip, knee and ankle curves; pelvic rotation and obliquity; arm swing; trunk
counter-rotation), the stance foot kept on the floor. The markers are returned as a lab system
would write them: millimetres, Z up, the subject facing lab +Y, with 0.5 mm of measurement noise
per coordinate, so the demo exercises the unit and axis conversion of a real run. Limb twists, the Abdomen, the Collars and the Hip's tilt are zero, so
the paper's analytic solver can represent the motion exactly (up to the noise).
"""

from __future__ import annotations

import numpy as np

from ._fit.analytic import PAPER_MARKERS
from ._kinematics import MarkerModel, model_markers_batch, motion_poses
from ._markers import MarkerData
from ._presets import paper_skeleton
from ._skeleton import Skeleton
from ._units import unit_scale, up_rotation

SPEED_KMH = 5.6
RATE = 60.0
FRAMES = 300


def _bump(p, centre, width):
    d = (p - centre + 0.5) % 1.0 - 0.5  # periodic distance in phase
    return np.exp(-((d / width) ** 2))


def gait_angles(phase: np.ndarray) -> dict[str, np.ndarray]:
    """Sagittal angles in degrees over the gait cycle (phase 0 = heel strike), clinical signs:
    hip flexion +, knee flexion +, ankle dorsiflexion +."""
    p = phase % 1.0
    hip = 10.0 + 20.0 * np.cos(2 * np.pi * (p - 0.02)) + 3.0 * np.cos(4 * np.pi * (p - 0.1))
    knee = 4.0 + 14.0 * _bump(p, 0.14, 0.07) + 56.0 * _bump(p, 0.72, 0.11)
    ankle = (
        -4.0 * _bump(p, 0.05, 0.04)
        + 9.0 * _bump(p, 0.43, 0.12)
        - 18.0 * _bump(p, 0.62, 0.055)
        + 1.0
    )
    return {"hip": hip, "knee": knee, "ankle": ankle}


def demo_channels(
    skeleton: Skeleton, n_frames: int = FRAMES, rate: float = RATE, speed_kmh: float = SPEED_KMH
) -> np.ndarray:
    """BVH frame vectors (frames, channels) of the treadmill walk for the ``paper`` skeleton."""
    t = np.arange(n_frames) / rate
    speed = speed_kmh / 3.6  # m/s
    stride_m = 1.25 + 0.22 * speed  # a common adult stride-length/speed relation
    f = speed / stride_m  # strides per second
    phase_l = f * t
    phase_r = phase_l + 0.5
    q = np.zeros((n_frames, skeleton.n_channels))

    def set_(joint, chan, values):
        q[:, skeleton.channel_index(joint, chan)] = values

    w = 2 * np.pi * f * t
    set_("Hip", "Xposition", 0.4 * np.sin(w))
    set_("Hip", "Zposition", 0.3 * np.sin(2 * w))
    set_("Hip", "Yrotation", 4.0 * np.sin(w))  # pelvic rotation
    set_("Hip", "Zrotation", 3.0 * np.sin(2 * w + 0.6))  # pelvic obliquity
    set_("Chest", "Yrotation", -5.0 * np.sin(w))  # trunk counter-rotation
    set_("Chest", "Xrotation", 4.0 + 1.0 * np.sin(2 * w))  # slight forward lean
    set_("Chest", "Zrotation", -1.5 * np.sin(2 * w + 0.6))
    for side, phase, s in (("Left", phase_l, 1.0), ("Right", phase_r, -1.0)):
        a = gait_angles(phase)
        # Paper skeleton: +Xrotation of a Thigh swings the leg back (extension); of a Shin, flexes
        # the knee; of a Foot, lowers the toes (plantarflexion).
        set_(f"{side} Thigh", "Xrotation", -a["hip"])
        set_(f"{side} Thigh", "Zrotation", s * (2.0 + 2.5 * np.cos(2 * np.pi * phase)))  # abduction
        set_(f"{side} Shin", "Xrotation", a["knee"])
        set_(f"{side} Shin", "Zrotation", -s * 1.0 * _bump(phase % 1.0, 0.72, 0.11))
        set_(f"{side} Foot", "Xrotation", -a["ankle"])
        set_(f"{side} Foot", "Zrotation", s * 2.0)
        # Arms: down from the T-pose, swinging opposite to the leg of the same side.
        set_(f"{side} Shoulder", "Zrotation", -s * 80.0)
        set_(f"{side} Shoulder", "Yrotation", s * 15.0 * np.cos(2 * np.pi * phase))
        set_(f"{side} Forearm", "Yrotation", s * (20.0 + 8.0 * np.cos(2 * np.pi * phase)))
    # Hip height: the lowest foot point sits on the floor (y = 0) in every frame.
    q[:, skeleton.channel_index("Hip", "Yposition")] = 0.0
    feet = [
        skeleton.index(f"{s} {j}") for s in ("Left", "Right") for j in ("Foot", "Toe", "Toe End")
    ]
    pos = motion_poses(skeleton, q, rotations=False)[1]
    ankle_height = 2.6  # inches above the floor at the Foot joint when standing
    lowest = np.minimum(
        pos[:, feet[0::3], 1].min(1) - ankle_height, pos[:, feet[1::3] + feet[2::3], 1].min(1)
    )
    q[:, skeleton.channel_index("Hip", "Yposition")] = -lowest
    return q


def demo_markers(
    n_frames: int = FRAMES, rate: float = RATE, noise_mm: float = 0.5, seed: int = 2003
) -> tuple[MarkerData, np.ndarray]:
    """(MarkerData in mm, Z up, subject facing lab +Y; the true channel values)."""
    skeleton = paper_skeleton()
    q = demo_channels(skeleton, n_frames, rate)
    model = MarkerModel.build(skeleton, list(PAPER_MARKERS))
    p_bvh = model_markers_batch(model, q)  # skeleton units (in), Y up, facing +Z
    p_mm = p_bvh * unit_scale(skeleton.unit, "mm")
    # BVH (Y up, facing +Z) -> lab (Z up): the inverse of ikfit's Z-up conversion, so the lab
    # Y axis is BVH -Z; turn the subject so it faces lab +Y (a half turn about the vertical).
    half_turn = np.diag([-1.0, 1.0, -1.0])
    lab = p_mm @ half_turn.T @ up_rotation("z")  # row vectors: x_lab = R^T x_bvh
    rng = np.random.default_rng(seed)
    lab = lab + rng.normal(scale=noise_mm, size=lab.shape)
    data = MarkerData(
        names=tuple(m.name for m in PAPER_MARKERS),
        positions=lab,
        rate=rate,
        unit="mm",
        up="z",
        source="demo",
        meta={"description": "ikfit demo: synthetic treadmill walk, 5.6 km/h"},
    )
    return data, q


def demo_trial(n_frames: int = FRAMES, rate: float = RATE, noise_mm: float = 0.5,
               seed: int = 2003):  # fmt: skip
    """The demo as an ``ikfit.compare`` trial (paper preset). Its truth is the demo's motion
    turned by the half turn its markers were turned, so truth and fit share the frame ikfit fits
    in (Y up, the subject facing -Z): the root's rotation is pre-multiplied by that turn and its
    position channels turned with it."""
    from ._compare import Trial
    from ._config import preset_config
    from ._rotations import euler_to_matrix_np, matrix_to_euler_np, nearest_equivalent

    data, q = demo_markers(n_frames, rate, noise_mm, seed)
    cfg = preset_config("paper")
    sk = cfg.skeleton
    half_turn = np.diag([-1.0, 1.0, -1.0])
    chans = sk.channels[0]
    start = int(sk.channel_start[0])
    rot = [start + k for k, c in enumerate(chans) if c.endswith("rotation")]
    pos = {c[0]: start + k for k, c in enumerate(chans) if c.endswith("position")}
    order = "".join(chans[k - start][0] for k in rot)
    turned = q.copy()
    first, _ = matrix_to_euler_np(half_turn @ euler_to_matrix_np(q[:, rot], order), order)
    turned[:, rot] = nearest_equivalent(first, q[:, rot])
    for axis, sign in zip("XYZ", np.diag(half_turn), strict=True):
        if axis in pos:
            turned[:, pos[axis]] = sign * q[:, pos[axis]]
    return Trial("demo", data, cfg, truth=turned)
