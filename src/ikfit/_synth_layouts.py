"""The same motion in the skeleton layouts real BVH files have, for tests and benchmarks (numpy).

A fitter that is right on one layout must be right on all of these, since each describes the very
same poses:

- :func:`with_dummy_root`: the hierarchy under a static root at the origin (six channels, zero
  in every frame), its old root given a rest OFFSET far away (vendor exports: ``joint_Root`` with
  the pelvis metres from it). The old root's position channels still carry the motion: they
  replace its OFFSET (ikfit's and Blender's reading), so the poses are unchanged.
- :func:`with_position_channels`: six channels on every joint, the new position channels at the
  joint's OFFSET in every frame (the poses are unchanged).
- :func:`in_unit`: offsets and position channels in another length unit.
- :func:`resample`: the motion at another frame rate (each channel interpolated linearly in
  time; for a synthetic truth, the resampled channels *are* the truth).

Each returns ``(skeleton, channels)``; channels are BVH values (degrees, skeleton units).

And the same markers under another lab's names: :func:`qualisys_names` (Plug-in Gait's
``LASI`` ... as a Qualisys / IOR lab names the same points, ``L_IAS`` ...), under a
mirrored labelling: :func:`swapped_sides` (every left label the right's), and elsewhere in the
lab: :func:`turned_on_floor`. With the markers CGM 2.x adds to Plug-in Gait's, and its truth:
:func:`cgm2_walk`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ._errors import IkfitError
from ._skeleton import POSITION_CHANNELS, Skeleton, is_rotation
from ._units import unit_scale

SIX = ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")


def with_dummy_root(skeleton: Skeleton, channels: np.ndarray, offset: Sequence[float], *,
                    name: str = "joint_Root") -> tuple[Skeleton, np.ndarray]:  # fmt: skip
    """A static six-channel root ``name`` at the origin above the (single-rooted) hierarchy,
    whose old root gets the rest OFFSET ``offset`` (skeleton units)."""
    if name in skeleton.names:
        raise IkfitError(f"with_dummy_root: the skeleton already has a joint {name!r}")
    roots = [i for i, p in enumerate(skeleton.parents) if p < 0]
    if len(roots) != 1:
        raise IkfitError(f"with_dummy_root: expected one root, the skeleton has {len(roots)}")
    offsets = np.vstack([np.zeros((1, 3)), skeleton.offsets])
    offsets[1 + roots[0]] = np.asarray(offset, dtype=float)
    sk = Skeleton((name,) + skeleton.names, (-1,) + tuple(p + 1 for p in skeleton.parents),
                  (SIX,) + skeleton.channels, (False,) + skeleton.end_site, offsets,
                  skeleton.unit)  # fmt: skip
    q = np.asarray(channels, dtype=float)
    return sk, np.hstack([np.zeros((len(q), 6)), q])


def with_position_channels(skeleton: Skeleton, channels: np.ndarray) -> tuple[Skeleton, np.ndarray]:
    """Every joint without position channels gets ``Xposition Yposition Zposition`` before its
    rotations, holding its OFFSET in every frame."""
    q = np.asarray(channels, dtype=float)
    start = skeleton.channel_start
    chans, cols = [], []
    for i, own in enumerate(skeleton.channels):
        block = q[:, start[i] : start[i] + len(own)]
        if skeleton.end_site[i] or any(not is_rotation(c) for c in own):
            chans.append(own)
            cols.append(block)
            continue
        chans.append(POSITION_CHANNELS + own)
        cols += [np.tile(skeleton.offsets[i], (len(q), 1)), block]
    sk = Skeleton(skeleton.names, skeleton.parents, tuple(chans), skeleton.end_site,
                  skeleton.offsets, skeleton.unit)  # fmt: skip
    return sk, np.hstack(cols) if cols else np.zeros((len(q), 0))


def in_unit(skeleton: Skeleton, channels: np.ndarray, unit: str) -> tuple[Skeleton, np.ndarray]:
    """Offsets and position channels converted to ``unit`` (mm, cm, m or in)."""
    s = unit_scale(skeleton.unit, unit)
    q = np.asarray(channels, dtype=float).copy()
    pos = [k for k, (_, c) in enumerate(skeleton.channel_labels()) if not is_rotation(c)]
    q[:, pos] *= s
    sk = Skeleton(skeleton.names, skeleton.parents, skeleton.channels, skeleton.end_site,
                  skeleton.offsets * s, unit)  # fmt: skip
    return sk, q


def resample(channels: np.ndarray, rate: float, new_rate: float) -> np.ndarray:
    """``channels`` (frames, C) at ``rate`` resampled to ``new_rate`` over the same duration."""
    q = np.asarray(channels, dtype=float)
    if not (rate > 0 and new_rate > 0):
        raise IkfitError("resample: rates must be positive")
    t = np.arange(len(q)) / rate
    t_new = np.arange(0.0, t[-1] + 1e-9, 1.0 / new_rate)
    return np.stack([np.interp(t_new, t, q[:, c]) for c in range(q.shape[1])], axis=1)


# Plug-in Gait's lower-body names (and pyCGM2's extra wand and foot markers) as a Qualisys / IOR
# lab names the same points: the iliac spines, the lateral femoral epicondyle, the lateral
# malleolus, the calcaneus, the metatarsal heads; the extra wands numbered
QUALISYS = {"ASI": "IAS", "PSI": "IPS", "THI": "THI", "THAP": "TH1", "THAD": "TH2", "KNE": "FLE",
            "TIB": "SHA", "TIAP": "SH1", "TIAD": "SH2", "ANK": "FAL", "HEE": "FCC", "TOE": "FM2",
            "FMH": "FM1", "VMH": "FM5"}  # fmt: skip


def qualisys_names(names: Sequence[str]) -> tuple[str, ...]:
    """Plug-in Gait's sided lower-body names (``LASI``, ``RTHAP`` ...) as ``L_IAS``, ``R_TH1``
    ...; other names as they are."""
    return tuple(f"{n[0]}_{QUALISYS[n[1:]]}" if n[:1] in ("L", "R") and n[1:] in QUALISYS else n
                 for n in names)  # fmt: skip


def swapped_sides(names: Sequence[str]) -> tuple[str, ...]:
    """Every name's leading ``L`` a ``R`` and back (``LASI`` <-> ``RASI``, ``L.Heel`` <->
    ``R.Heel``): a capture labelled as its own mirror image."""
    return tuple({"L": "R", "R": "L"}.get(n[:1], n[:1]) + n[1:] for n in names)


def turned_on_floor(data, deg: float, shift_mm: tuple[float, float]):
    """``data`` (MarkerData, its up axis stated, else Y) turned ``deg`` about its vertical and
    moved ``shift_mm`` along its two floor axes (in the order x, y, z less the vertical): the
    same motion in another place of the lab."""
    up = "xyz".index(data.up or "y")
    i, j = [k for k in range(3) if k != up]
    a = np.radians(deg)
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = np.cos(a), -np.sin(a), np.sin(a), np.cos(a)
    shift = np.zeros(3)
    shift[i], shift[j] = shift_mm
    return data.replace(positions=data.positions @ R.T + shift / unit_scale(data.unit, "mm"))


# CGM 2.x's thigh and shank markers beside Plug-in Gait's: ``{side}{name}`` on the preset's
# ``{Side}Hip`` (thigh) or ``{Side}Knee`` (shank), rest offsets in mm before the figure's scale
# (anterior, proximal and distal on the segment; each drawn 10 mm about them)
CGM2_EXTRAS = (("THAP", "Hip", (0.0, -120.0, 70.0)), ("THAD", "Hip", (0.0, -300.0, 60.0)),
               ("TIAP", "Knee", (0.0, -100.0, 60.0)), ("TIAD", "Knee", (0.0, -280.0, 50.0)))  # fmt: skip


def cgm2_walk(motion: str = "walk", seed: int = 0, seconds: float = 4.0, rate: float = 100.0):
    """A synthetic lower-body capture with CGM 2.x's thigh and shank markers beside Plug-in
    Gait's (``CGM2_EXTRAS``), and its truth: ``(Trial, truth skeleton, truth channels)``.
    ``plug-in-gait-lower``'s skeleton at 0.92x (the pelvis 1.1x as wide); a walk, a run
    (``"run"``) or a squat (``"squat"``) in flexion, with the hips and knees turning about their
    long axes (+-8 and +-6 deg), which the thigh and shank markers see; every Plug-in Gait marker
    12 mm off the preset's place, 15 mm soft tissue, 1 mm noise, 3 % gaps (``ikfit.synth``)."""
    from ._compare import synth
    from ._config import preset_config
    from ._markers import Marker
    from ._synth_artifacts import misplace_offsets

    cfg = preset_config("plug-in-gait-lower")
    sk, s = cfg.skeleton, 0.92
    off = sk.offsets * s
    for hip in ("LeftHip", "RightHip"):
        off[sk.names.index(hip), 0] *= 1.1 / s
    truth = sk.with_offsets(off)
    t = np.arange(int(seconds * rate)) / rate
    period, hip0, hip1, knee0, knee1 = {"walk": (1.1, -10, 20, 30, 30), "run": (0.7, -15, 30, 50, 45),
                                        "squat": (3.0, -45, 45, 57, 57)}[motion]  # fmt: skip
    q = np.zeros((t.size, sk.n_channels))
    q[:, sk.channel_index("Pelvis", "Yposition")] = 935.0 * s
    rng = np.random.default_rng(seed + 7)
    markers = []
    for side, ph in (("Left", 0.0), ("Right", 0.0 if motion == "squat" else np.pi)):
        w = 2 * np.pi * t / period + ph
        q[:, sk.channel_index(f"{side}Hip", "Xrotation")] = hip0 - hip1 * np.sin(w)
        q[:, sk.channel_index(f"{side}Knee", "Xrotation")] = knee0 + knee1 * np.sin(w + 1.2)
        q[:, sk.channel_index(f"{side}Ankle", "Xrotation")] = 5 * np.sin(w - 0.5)
        q[:, sk.channel_index(f"{side}Hip", "Yrotation")] = 8 * np.sin(w)
        q[:, sk.channel_index(f"{side}Knee", "Yrotation")] = 6 * np.sin(w + 0.7)
        for name, joint, base in CGM2_EXTRAS:
            o = (np.asarray(base) + rng.normal(scale=10.0, size=3)) * s
            markers.append(Marker(side[0] + name, side + joint, tuple(o), tracking=True))
    placed = misplace_offsets(list(cfg.markers), 12.0, mm_per_unit=1.0, seed=seed + 50)
    markers = [Marker(m.name, m.joint, tuple(np.asarray(m.offset) * s), tracking=m.tracking)
               for m in placed] + markers  # fmt: skip
    trial = synth(truth, q, markers, rate=rate, soft_tissue_mm=15, noise_mm=1, gaps=0.03,
                  misplace_mm=0, seed=seed, config=cfg)  # fmt: skip
    return trial, truth, q
