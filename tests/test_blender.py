"""Blender's own BVH importer sees the motion ikfit's forward kinematics computes.

Each test writes (or takes) a BVH file, imports it with ``bpy.ops.import_anim.bvh`` (Blender's
``io_anim_bvh`` add-on, run inside ``bpy``, the Blender-as-a-module wheel), and compares the world
positions of every pose bone's head (and, where an End Site gives the bone its tail, the tail)
with ``ikfit.forward_kinematics`` of the same file, within 1e-4 of the figure's height.

What Blender 5.0's importer does, read from ``io_anim_bvh/import_bvh.py`` and ``__init__.py``
(nothing here is fitted):

- Axes: the operator builds ``axis_conversion(from_forward=axis_forward, from_up=axis_up)`` to
  Blender's Y-forward, Z-up frame, sets it as the armature's ``matrix_world`` and applies it
  (``transform_apply(rotation=True)``), so the armature ends with an identity world matrix and
  every point is ``global_scale * BLENDER_FROM_BVH @ p_bvh``. With the default ``-Z`` forward and
  ``Y`` up, ``BLENDER_FROM_BVH`` maps BVH -Z to Blender +Y and BVH Y to Blender +Z:
  ``(x, y, z) -> (x, -z, y)``, a +90 degree turn about X.
- Frames: BVH motion row k (0-based) is keyed at Blender frame ``frame_start + k`` (the importer's
  internal rest entry is its ``skip_frame``; no row of the file is dropped), with
  ``use_fps_scale=False``.
- Position channels, on any joint, are keyed as ``location = B^-1 (channel values - OFFSET)``
  (``B`` the bone's rest orientation) on a bone with local location, which puts the joint at
  ``parent + R_parent @ channel values``: the values replace the OFFSET, as ikfit reads them.
- Rotation channels: ``Euler(values, order[::-1])`` per joint in the file's channel order
  (``rotate_mode="NATIVE"`` keeps that order on the pose bone): ikfit's ``R = R_A R_B R_C``.
- Names: the words of a joint's name are joined with underscores (``JOINT Left Collar`` becomes
  the bone ``Left_Collar``; runs of blanks become one underscore).
- A joint with one or two rotation channels is refused: the importer's rotation-order table has no
  entry for a partial order and the import raises (a KeyError inside the operator).

Installing: ``bpy`` 5.0.1 (Python 3.11 only) pins ``numpy<2``, which jax (``numpy>=2``) cannot
share, so install it without its pins: ``pip install --no-deps bpy==5.0.1 requests zstandard``
(a 374 MB wheel, 821 MB installed). Under numpy 2 only Blender's audio module fails to load
("Unable to initialise audio", printed at import); the importer and the pose evaluation do not
use it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

bpy = pytest.importorskip(
    "bpy",
    reason="Blender as a Python module (bpy) is not installed; on Python 3.11: "
    "pip install --no-deps bpy==5.0.1 requests zstandard (see tests/test_blender.py)",
)

from bpy_extras.io_utils import axis_conversion  # noqa: E402

from ikfit._demo import demo_markers  # noqa: E402
from ikfit._kinematics import forward_kinematics  # noqa: E402
from ikfit._presets import paper_skeleton  # noqa: E402
from ikfit._skeleton import make_skeleton  # noqa: E402
from ikfit.io._bvh import read_bvh, write_bvh  # noqa: E402

# Blender world (Y forward, Z up) from BVH world (-Z forward, Y up): (x, y, z) -> (x, -z, y).
BLENDER_FROM_BVH = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
TOLERANCE = 1e-4  # of the figure's height


def blender_import(path, *, global_scale=1.0, frame_start=1):
    """Import ``path`` into an empty scene with Blender's importer; (scene, armature object)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    result = bpy.ops.import_anim.bvh(
        filepath=str(path),
        target="ARMATURE",
        global_scale=global_scale,
        frame_start=frame_start,
        rotate_mode="NATIVE",
        axis_forward="-Z",
        axis_up="Y",
        use_fps_scale=False,
        update_scene_fps=True,
        update_scene_duration=True,
        use_cyclic=False,
    )
    assert result == {"FINISHED"}
    scene = bpy.context.scene
    armatures = [o for o in scene.objects if o.type == "ARMATURE"]
    assert len(armatures) == 1
    return scene, armatures[0]


def blender_name(joint: str) -> str:
    """The bone name Blender's importer gives a BVH joint: its words joined by underscores."""
    return "_".join(joint.split())


def keyframes(arm):
    """The Blender frames keyed in the armature's action (the same on every F-curve)."""
    from bpy_extras import anim_utils

    adt = arm.animation_data
    bag = anim_utils.action_get_channelbag_for_slot(adt.action, adt.action_slot)
    frames = {tuple(k.co[0] for k in fc.keyframe_points) for fc in bag.fcurves}
    assert len(bag.fcurves) > 0 and len(frames) == 1
    return np.array(frames.pop())


def blender_points(scene, arm, skeleton, rows, *, frame_start=1, scale=1.0):
    """World positions Blender shows for every node of ``skeleton`` at BVH motion ``rows``:
    joints are pose-bone heads; an End Site is its joint's tail when the End Site's OFFSET gave
    the bone its tail (Blender moves zero-length tails, so those End Sites are NaN)."""
    out = np.full((len(rows), skeleton.n_nodes, 3), np.nan)
    for r, row in enumerate(rows):
        scene.frame_set(frame_start + int(row))
        mw = arm.matrix_world
        for i, name in enumerate(skeleton.names):
            if skeleton.end_site[i]:
                parent = skeleton.names[skeleton.parents[i]]
                length = float(np.linalg.norm(skeleton.offsets[i]))  # file units
                if length > 0.001 and length * scale >= 0.001:  # the importer's two tests
                    out[r, i] = np.array(mw @ arm.pose.bones[blender_name(parent)].tail)
            else:
                out[r, i] = np.array(mw @ arm.pose.bones[blender_name(name)].head)
    return out


def ikfit_points(bvh, rows, *, scale=1.0):
    """ikfit's forward kinematics of ``bvh`` at ``rows``, carried into Blender's world."""
    fk = jax.jit(jax.vmap(lambda q: forward_kinematics(bvh.skeleton, q).positions))
    p_bvh = np.asarray(fk(jnp.asarray(bvh.motion[np.asarray(rows)], dtype=jnp.float64)))
    return scale * p_bvh @ BLENDER_FROM_BVH.T


def assert_same_motion(path, unit, rows, *, global_scale=1.0, frame_start=1):
    """Import ``path`` in Blender and in ikfit; every joint (and End Site tail) agrees."""
    bvh = read_bvh(path, unit=unit)
    scene, arm = blender_import(path, global_scale=global_scale, frame_start=frame_start)
    joints = bvh.skeleton.joint_names
    assert sorted(b.name for b in arm.pose.bones) == sorted(map(blender_name, joints))
    assert np.allclose(np.array(arm.matrix_world), np.eye(4))  # the axis turn is applied
    got = blender_points(scene, arm, bvh.skeleton, rows, frame_start=frame_start,
                         scale=global_scale)  # fmt: skip
    want = ikfit_points(bvh, rows, scale=global_scale)
    compared = np.isfinite(got).all(axis=2)
    assert compared[:, ~np.array(bvh.skeleton.end_site)].all()
    err = np.linalg.norm(got - want, axis=2)[compared]
    height = bvh.skeleton.height() * global_scale
    assert err.max() < TOLERANCE * height, (err.max(), height)
    return bvh, scene, arm, got, want


def test_axis_conversion_is_a_quarter_turn_about_x():
    """The matrix the operator builds from its default axes, as the docstring states."""
    m = np.array(axis_conversion(from_forward="-Z", from_up="Y"))
    assert np.array_equal(m, BLENDER_FROM_BVH)
    assert np.isclose(np.linalg.det(m), 1.0)


@pytest.mark.parametrize("global_scale", [1.0, 0.0254])  # as written (in) and in metres
def test_paper_demo_walk(tmp_path, global_scale):
    """The demo walk on the ``paper`` skeleton (joint names with spaces) via ikfit's writer."""
    data, q = demo_markers()
    path = tmp_path / "demo walk.bvh"
    write_bvh(path, paper_skeleton(), q, 1.0 / data.rate)
    rows = [0, 1, 37, 150, 299]
    bvh, scene, arm, got, _ = assert_same_motion(path, "in", rows, global_scale=global_scale)
    assert "Left_Thigh" in arm.pose.bones and "Left Thigh" not in arm.pose.bones
    # Every End Site of the paper skeleton has a length, so every tail was compared.
    assert np.isfinite(got).all()
    # The capture's rate and length reach the scene; every row is a keyframe.
    assert scene.render.fps == 60 and np.isclose(scene.render.fps_base, 1.0)
    assert scene.frame_end == 1 + bvh.n_frames
    keys = keyframes(arm)
    assert keys.shape == (bvh.n_frames,) and np.array_equal(keys, 1 + np.arange(bvh.n_frames))


def test_cmu_file(data_dir):
    """A real CMU capture (120 Hz, root with six channels, Z Y X rotations, zero-length bones)."""
    path = data_dir / "bvh" / "cmu_131_01.bvh"
    bvh = read_bvh(path)
    rows = [0, 1, 250, 500, bvh.n_frames - 1]
    _, scene, arm, _, _ = assert_same_motion(path, "cm", rows)
    assert len(keyframes(arm)) == bvh.n_frames == 994
    assert scene.render.fps == 120
    assert np.isclose(scene.render.fps / scene.render.fps_base, bvh.rate)


def six_channel_skeleton():
    """A chain whose non-root joints carry position channels, in several channel orders."""
    pos = ("Xposition", "Yposition", "Zposition")
    return make_skeleton(
        [
            ("Base", None, (1.0, 2.0, 3.0), pos + ("Zrotation", "Xrotation", "Yrotation")),
            ("Slider", "Base", (0.0, 10.0, 0.0), pos + ("Yrotation", "Xrotation", "Zrotation")),
            ("Arm", "Slider", (4.0, 0.0, -2.0), ("Zrotation", "Yrotation", "Xrotation")),
            # Interleaved channels: translation still comes first, rotations in listed order.
            ("Hand", "Arm", (0.0, 0.0, 6.0),
             ("Xrotation", "Zposition", "Zrotation", "Xposition", "Yrotation", "Yposition")),
        ],
        unit="cm",
        end_sites={"Hand": (0.0, 3.0, 0.0), "Slider": (0.0, 0.0, 2.5)},
    )  # fmt: skip


def six_channel_motion(skeleton, frames=6, seed=7):
    rng = np.random.default_rng(seed)
    q = np.tile(skeleton.zero_frame(), (frames, 1))
    for i, chans in enumerate(skeleton.channels):
        for k, c in enumerate(chans):
            col = skeleton.channel_start[i] + k
            if c.endswith("rotation"):
                q[:, col] = rng.uniform(-150.0, 150.0, frames)
            else:  # move the joint far from its OFFSET
                q[:, col] += rng.uniform(-8.0, 8.0, frames)
    return q


def test_non_root_position_channels_replace_the_offset(tmp_path):
    """Position channels on non-root joints: Blender puts the joint at parent + R_parent @ values,
    exactly ikfit's reading, and not at parent + R_parent @ (OFFSET + values)."""
    sk = six_channel_skeleton()
    q = six_channel_motion(sk)
    path = tmp_path / "six.bvh"
    write_bvh(path, sk, q, 1.0 / 30.0)
    rows = list(range(q.shape[0]))
    bvh, _, arm, got, _ = assert_same_motion(path, "cm", rows, frame_start=5)
    assert np.array_equal(keyframes(arm), 5 + np.arange(len(rows)))  # row k at frame 5 + k

    # The other reading (values added to the OFFSET) is far from what Blender shows.
    additive = bvh.motion.copy()
    for i, chans in enumerate(sk.channels):
        if sk.parents[i] < 0:
            continue
        for k, c in enumerate(chans):
            if c.endswith("position"):
                additive[:, sk.channel_start[i] + k] += sk.offsets[i]["XYZ".index(c[0])]
    alt = ikfit_points(type(bvh)(sk, additive, bvh.frame_time), rows)
    slider = sk.index("Slider")
    gap = np.linalg.norm(got[:, slider] - alt[:, slider], axis=1)
    assert np.allclose(gap, np.linalg.norm(sk.offsets[slider]), rtol=1e-4)  # the whole OFFSET


def test_partial_rotation_channels_are_refused_by_blender(tmp_path):
    """Blender 5.0's importer cannot read a joint with two rotation channels (the seed paper's
    two angles a segment): write all three, with a zero channel, for files Blender must load."""
    sk = make_skeleton(
        [
            ("Root", None, (0.0, 0.0, 0.0), ("Xposition", "Yposition", "Zposition",
                                              "Zrotation", "Xrotation", "Yrotation")),
            ("Leg", "Root", (0.0, -10.0, 0.0), ("Xrotation", "Zrotation")),
        ],
        end_sites={"Leg": (0.0, -10.0, 0.0)},
    )  # fmt: skip
    path = tmp_path / "two.bvh"
    write_bvh(path, sk, np.zeros((3, sk.n_channels)), 1.0 / 60.0)
    assert read_bvh(path).skeleton.channels[1] == ("Xrotation", "Zrotation")  # ikfit reads it
    with pytest.raises(RuntimeError, match=r"_eul_order_lookup(.|\n)*KeyError: \(0, 2, None\)"):
        blender_import(path)
