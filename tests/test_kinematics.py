"""Forward kinematics against an independent implementation (numpy + scipy, 4x4 matrices, a
recursive walk of the parsed tree), and the jit / vmap / grad / Jacobian contract of
``ikfit._kinematics``. The reference uses nothing from ikfit but the parsed Skeleton's fields."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ikfit._kinematics import (
    MarkerModel,
    forward_kinematics,
    marker_jacobian,
    marker_positions,
    model_markers,
)
from ikfit._markers import Marker
from ikfit._skeleton import Skeleton
from ikfit.io._bvh import parse_bvh, read_bvh

# -- the independent reference ------------------------------------------------------------------


def reference_fk(skeleton: Skeleton, q: np.ndarray):
    """World 4x4 transform of every node, and (axis, origin) of every channel, by recursion.

    A node's local transform is a translation by its OFFSET, each axis replaced by that axis's
    position channel where it has one, times the rotation of its rotation channels as intrinsic
    Euler angles in the order listed (scipy: an uppercase order string is intrinsic).
    """
    q = np.asarray(q, dtype=float)
    n = len(skeleton.names)
    starts = np.cumsum([0] + [len(c) for c in skeleton.channels])
    children: dict[int, list[int]] = {i: [] for i in range(-1, n)}
    for i, p in enumerate(skeleton.parents):
        children[p].append(i)
    world = [None] * n
    axes = [None] * int(starts[-1])
    origins = [None] * int(starts[-1])

    def visit(i: int, t_world_parent: np.ndarray) -> None:
        values = q[starts[i] : starts[i + 1]]
        translation = np.array(skeleton.offsets[i], dtype=float)
        order, angles = "", []
        for name, value in zip(skeleton.channels[i], values, strict=True):
            if name.endswith("position"):
                translation["XYZ".index(name[0])] = value
            else:
                order += name[0]
                angles.append(value)
        t_parent_node = np.eye(4)
        t_parent_node[:3, 3] = translation
        if order:
            t_parent_node[:3, :3] = Rotation.from_euler(order, angles, degrees=True).as_matrix()
        world[i] = t_world_parent @ t_parent_node
        # Channel axes: a rotation channel turns about its axis in the frame left by the
        # rotation channels before it; a position channel moves along the parent's axis.
        r_parent = t_world_parent[:3, :3]
        done_order, done_angles = "", []
        for k, name in enumerate(skeleton.channels[i]):
            axis = "XYZ".index(name[0])
            if name.endswith("position"):
                axes[starts[i] + k] = r_parent[:, axis]
            else:
                partial = np.eye(3)
                if done_order:
                    partial = Rotation.from_euler(done_order, done_angles, degrees=True).as_matrix()
                axes[starts[i] + k] = (r_parent @ partial)[:, axis]
                done_order += name[0]
                done_angles.append(values[k])
            origins[starts[i] + k] = world[i][:3, 3]
        for child in children[i]:
            visit(child, world[i])

    for root in children[-1]:
        visit(root, np.eye(4))
    return np.stack(world), np.array(axes).reshape(-1, 3), np.array(origins).reshape(-1, 3)


# -- fixtures -------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cmu(data_dir):
    return read_bvh(data_dir / "bvh" / "cmu_131_01.bvh")


@pytest.fixture(scope="module")
def cmu_markers(cmu):
    """12 markers with random offsets on random nodes (End Sites included) of the CMU skeleton."""
    rng = np.random.default_rng(131)
    sk = cmu.skeleton
    nodes = rng.choice(sk.n_nodes, size=12, replace=False)
    markers = [
        Marker(f"M{k}", sk.names[j], tuple(rng.uniform(-3.0, 3.0, 3))) for k, j in enumerate(nodes)
    ]
    return MarkerModel.build(sk, markers)


# Several roots, a non-root joint with six channels in a mixed order, a joint with only two
# rotation channels, one with a lone position channel, one with none, End Sites.
SYNTHETIC = """\
HIERARCHY
ROOT Body
{
  OFFSET 100 200 300
  CHANNELS 6 Zposition Xposition Yposition Yrotation Xrotation Zrotation
  JOINT Free Arm
  {
    OFFSET 50 50 50
    CHANNELS 6 Xrotation Xposition Yrotation Yposition Zrotation Zposition
    End Site
    {
      OFFSET 5 0 0
    }
  }
  JOINT Hinge
  {
    OFFSET 0 -4 1
    CHANNELS 2 Zrotation Xrotation
    JOINT Slider
    {
      OFFSET 7 8 9
      CHANNELS 1 Yposition
      End Site
      {
        OFFSET 0 0 2
      }
    }
  }
}
ROOT Prop
{
  OFFSET -7 0 2.5
  CHANNELS 3 Yrotation Zrotation Xrotation
  JOINT Lid
  {
    OFFSET 0 1 0
    CHANNELS 0
  }
}
MOTION
Frames: 0
Frame Time: 0.01
"""


@pytest.fixture(scope="module")
def synthetic():
    return parse_bvh(SYNTHETIC).skeleton


fk_jit = jax.jit(forward_kinematics)


# -- forward kinematics equals the reference ------------------------------------------------------


def test_cmu_forward_kinematics_matches_the_reference(cmu):
    sk = cmu.skeleton
    for frame in np.linspace(0, cmu.n_frames - 1, 10).astype(int):
        q = cmu.motion[frame]
        pose = fk_jit(sk, jnp.asarray(q))
        world, axes, origins = reference_fk(sk, q)
        np.testing.assert_allclose(pose.positions, world[:, :3, 3], rtol=0, atol=1e-9)
        np.testing.assert_allclose(pose.rotations, world[:, :3, :3], rtol=0, atol=1e-9)
        np.testing.assert_allclose(pose.channel_axes, axes, rtol=0, atol=1e-9)
        np.testing.assert_allclose(pose.channel_origins, origins, rtol=0, atol=1e-9)
        # The root sits at its position channels; the figure spans more than a body length.
        np.testing.assert_allclose(pose.positions[0], q[:3], rtol=0, atol=1e-12)
        assert np.ptp(np.asarray(pose.positions), axis=0).max() > 20.0


def test_synthetic_forward_kinematics_matches_the_reference(synthetic):
    rng = np.random.default_rng(7)
    for _ in range(10):
        q = rng.uniform(-180.0, 180.0, synthetic.n_channels)
        pose = fk_jit(synthetic, jnp.asarray(q))
        world, axes, origins = reference_fk(synthetic, q)
        np.testing.assert_allclose(pose.positions, world[:, :3, 3], rtol=0, atol=1e-9)
        np.testing.assert_allclose(pose.rotations, world[:, :3, :3], rtol=0, atol=1e-9)
        np.testing.assert_allclose(pose.channel_axes, axes, rtol=0, atol=1e-9)
        np.testing.assert_allclose(pose.channel_origins, origins, rtol=0, atol=1e-9)


def test_zero_frame_gives_the_rest_pose(cmu, synthetic):
    for sk in (cmu.skeleton, synthetic):
        pose = fk_jit(sk, jnp.asarray(sk.zero_frame()))
        np.testing.assert_allclose(pose.positions, sk.rest_positions(), rtol=0, atol=1e-12)
        np.testing.assert_allclose(pose.rotations, np.broadcast_to(np.eye(3), (sk.n_nodes, 3, 3)))


def test_position_channels_replace_the_offset(synthetic):
    sk = synthetic
    q = np.zeros(sk.n_channels)

    def put(joint, channel, value):
        q[sk.channel_index(joint, channel)] = value

    for c, v in zip(("Xposition", "Yposition", "Zposition"), (1.0, 2.0, 3.0), strict=True):
        put("Body", c, v)
    put("Body", "Zrotation", 90.0)  # Rz(90): (x, y, z) -> (-y, x, z)
    for c, v in zip(("Xposition", "Yposition", "Zposition"), (4.0, 5.0, 6.0), strict=True):
        put("Free Arm", c, v)
    put("Slider", "Yposition", -1.0)
    pose = forward_kinematics(sk, jnp.asarray(q))
    p = dict(zip(sk.names, np.asarray(pose.positions), strict=True))
    # The root is at its position channels, not at OFFSET (100, 200, 300) added to them.
    np.testing.assert_allclose(p["Body"], [1.0, 2.0, 3.0], atol=1e-12)
    # The six-channel joint is at its position channels (4, 5, 6) in the root's turned frame,
    # not at its OFFSET (50, 50, 50).
    np.testing.assert_allclose(p["Free Arm"], [1.0 - 5.0, 2.0 + 4.0, 3.0 + 6.0], atol=1e-12)
    np.testing.assert_allclose(p["Free Arm End"], [-4.0, 6.0 + 5.0, 9.0], atol=1e-12)
    # Hinge: OFFSET (0, -4, 1) turned: (4, 0, 1). Slider: OFFSET (7, 8, 9) with Y replaced by
    # its one position channel -1: (7, -1, 9), turned: (1, 7, 9).
    np.testing.assert_allclose(p["Hinge"], [1.0 + 4.0, 2.0, 3.0 + 1.0], atol=1e-12)
    np.testing.assert_allclose(p["Slider"], [5.0 + 1.0, 2.0 + 7.0, 4.0 + 9.0], atol=1e-12)
    # A root without position channels stays at its OFFSET.
    np.testing.assert_allclose(p["Prop"], [-7.0, 0.0, 2.5], atol=1e-12)


# -- jit, vmap, grad ------------------------------------------------------------------------------


def test_jit_equals_eager(cmu):
    q = jnp.asarray(cmu.motion[500])
    eager, jitted = forward_kinematics(cmu.skeleton, q), fk_jit(cmu.skeleton, q)
    np.testing.assert_allclose(jitted.positions, eager.positions, rtol=0, atol=1e-12)
    np.testing.assert_allclose(jitted.rotations, eager.rotations, rtol=0, atol=1e-12)
    assert jitted.positions.dtype == jnp.float64


def test_vmap_over_frames_equals_each_frame(cmu):
    frames = np.arange(0, cmu.n_frames, 97)
    q = jnp.asarray(cmu.motion[frames])
    batched = jax.jit(jax.vmap(forward_kinematics, in_axes=(None, 0)))(cmu.skeleton, q)
    assert batched.positions.shape == (len(frames), cmu.skeleton.n_nodes, 3)
    for k, frame in enumerate(frames):
        one = fk_jit(cmu.skeleton, jnp.asarray(cmu.motion[frame]))
        np.testing.assert_allclose(batched.positions[k], one.positions, rtol=0, atol=1e-12)
        np.testing.assert_allclose(batched.rotations[k], one.rotations, rtol=0, atol=1e-12)
        np.testing.assert_allclose(batched.channel_axes[k], one.channel_axes, rtol=0, atol=1e-12)


def test_gradient_matches_central_differences(cmu, cmu_markers):
    weights = np.random.default_rng(3).normal(size=(len(cmu_markers.names), 3))

    def scalar(q):
        return jnp.sum(jnp.asarray(weights) * model_markers(cmu_markers, q))

    q0 = cmu.motion[400]
    grad = np.asarray(jax.jit(jax.grad(scalar))(jnp.asarray(q0)))
    # Central differences, one channel a row: f(q0 + h e_c) - f(q0 - h e_c), over 2h.
    h = 1e-4
    steps = h * np.eye(q0.size)
    f = jax.jit(jax.vmap(scalar))
    fd = (np.asarray(f(jnp.asarray(q0 + steps))) - np.asarray(f(jnp.asarray(q0 - steps)))) / (2 * h)
    np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-7)
    assert np.abs(grad).max() > 1.0  # the markers move: the test is not comparing zeros


def test_marker_jacobian_matches_jacfwd(cmu, cmu_markers):
    model = cmu_markers

    @jax.jit
    def analytic(q):  # the model is closed over
        pose = forward_kinematics(model.skeleton, q)
        return marker_jacobian(model, pose, marker_positions(model, pose))

    autodiff = jax.jit(jax.jacfwd(lambda q: model_markers(model, q)))
    for frame in (0, 333, 993):
        q = jnp.asarray(cmu.motion[frame])
        j = np.asarray(analytic(q))
        assert j.shape == (len(model.names), 3, cmu.skeleton.n_channels)
        np.testing.assert_allclose(j, np.asarray(autodiff(q)), rtol=0, atol=1e-10)
        # Only channels above a marker's node move it.
        moves = np.abs(j).max(axis=1) > 0
        assert not (moves & ~model.channel_mask()).any()


def test_marker_jacobian_matches_jacfwd_with_six_channel_joints(synthetic):
    model = MarkerModel.build(
        synthetic,
        [
            Marker("a", "Free Arm", (1.0, -2.0, 0.5)),
            Marker("b", "Free Arm End", (0.0, 0.3, 0.0)),
            Marker("c", "Slider End", (0.2, 0.0, -1.0)),
            Marker("d", "Lid", (0.0, 0.5, 0.5)),
            Marker("e", "Body", (0.0, 0.0, 0.0)),
        ],
    )
    rng = np.random.default_rng(11)
    for _ in range(5):
        q = jnp.asarray(rng.uniform(-120.0, 120.0, synthetic.n_channels))
        pose = forward_kinematics(synthetic, q)
        j = marker_jacobian(model, pose, marker_positions(model, pose))
        auto = jax.jacfwd(lambda q: model_markers(model, q))(q)
        np.testing.assert_allclose(j, auto, rtol=0, atol=1e-10)


def test_marker_jacobian_jits_with_the_model_as_an_argument(cmu, cmu_markers):
    @jax.jit
    def analytic(model, q):
        pose = forward_kinematics(model.skeleton, q)
        return marker_jacobian(model, pose, marker_positions(model, pose))

    q = jnp.asarray(cmu.motion[10])
    auto = jax.jacfwd(lambda q: model_markers(cmu_markers, q))(q)
    np.testing.assert_allclose(analytic(cmu_markers, q), auto, rtol=0, atol=1e-10)


def test_whole_motion_fk_in_chunks_matches_the_reference(cmu, cmu_markers, monkeypatch):
    """``motion_poses`` / ``model_markers_batch`` (numpy, ``ikfit._fk``) run chunks of
    ``MOTION_CHUNK`` frames: every frame, the last (short) chunk's included, is the independent
    4x4 reference's, and the markers are the traced JAX model's."""
    import ikfit._fk as fk
    import ikfit._kinematics as kin

    monkeypatch.setattr(fk, "MOTION_CHUNK", 16)
    sk = cmu.skeleton
    q = cmu.motion[:37]  # 16 + 16 + 5 frames
    rot, pos = kin.motion_poses(sk, q)
    none, pos_only = kin.motion_poses(sk, q, rotations=False)
    assert rot.shape == (37, sk.n_nodes, 3, 3) and none is None
    np.testing.assert_array_equal(pos_only, pos)
    for f in (0, 15, 16, 31, 32, 36):
        world, _, _ = reference_fk(sk, q[f])
        np.testing.assert_allclose(pos[f], world[:, :3, 3], rtol=0, atol=1e-9)
        np.testing.assert_allclose(rot[f], world[:, :3, :3], rtol=0, atol=1e-9)
    model = cmu_markers
    batch = kin.model_markers_batch(model, q)
    for f in (0, 20, 36):
        np.testing.assert_allclose(batch[f], model_markers(model, jnp.asarray(q[f])), atol=1e-9)
    assert kin.motion_poses(sk, q[:0])[1].shape == (0, sk.n_nodes, 3)


def test_numpy_forward_kinematics_matches_the_reference_over_many_frames(synthetic):
    """The arithmetic the fit traces in jax.numpy, run in numpy over a batch of frames (what
    render and the metrics use, with no JAX): transforms and channel axes are the independent
    reference's for every frame of the batch, six-channel joints and sliders included."""
    from ikfit._fk import world_transforms

    q = np.random.default_rng(5).uniform(-180.0, 180.0, (2, 4, synthetic.n_channels))
    rot, pos, axes, origins = world_transforms(synthetic, q)
    assert rot.shape == (2, 4, synthetic.n_nodes, 3, 3) and axes.shape == (2, 4, q.shape[-1], 3)
    for i, j in np.ndindex(2, 4):
        world, ref_axes, ref_origins = reference_fk(synthetic, q[i, j])
        np.testing.assert_allclose(pos[i, j], world[:, :3, 3], rtol=0, atol=1e-9)
        np.testing.assert_allclose(rot[i, j], world[:, :3, :3], rtol=0, atol=1e-9)
        np.testing.assert_allclose(axes[i, j], ref_axes, rtol=0, atol=1e-9)
        np.testing.assert_allclose(origins[i, j], ref_origins, rtol=0, atol=1e-9)


def test_whole_motion_markers_in_a_fits_dtype(cmu, cmu_markers):
    """``model_markers_batch(..., dtype)`` computes in that dtype: float32 agrees with float64 to
    float32's precision (micrometres on a figure in inches), not exactly."""
    import ikfit._kinematics as kin

    q = cmu.motion[:50]
    wide = kin.model_markers_batch(cmu_markers, q)
    narrow = kin.model_markers_batch(cmu_markers, q, np.float32)
    assert wide.dtype == narrow.dtype == np.float64
    err = np.abs(narrow - wide).max()
    assert 0 < err < 1e-4 * np.abs(wide).max()


def test_kabsch_recovers_a_known_turn_in_numpy_and_jax_alike():
    """``_rotations.kabsch`` (the fit's rigid realignment in JAX, calibration's landmark turns in
    numpy): points turned by a known rotation (scipy's) and moved come back to that rotation and
    those centroids, in both namespaces; a zero weight drops a point; points on a line, or fewer
    than three, give the identity (the turn about the line is not seen)."""
    from ikfit._rotations import kabsch

    rng = np.random.default_rng(4)
    truth = Rotation.from_rotvec([0.3, -1.1, 0.5]).as_matrix()
    a = rng.normal(size=(6, 3))
    b = (a - a.mean(0)) @ truth.T + np.array([1.0, 2.0, 3.0])
    b[5] += 10.0  # an outlier, weighted out below
    w = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 0.0])
    for xp in (np, jnp):
        rot, ca, cb = kabsch(xp, xp.asarray(a), xp.asarray(b), xp.asarray(w))
        np.testing.assert_allclose(np.asarray(rot), truth, atol=1e-9)
        np.testing.assert_allclose(np.asarray(ca), a[:5].mean(0), atol=1e-12)
        np.testing.assert_allclose(np.asarray(cb), b[:5].mean(0), atol=1e-9)
        line = np.outer(np.arange(4.0), [1.0, 2.0, 0.5])
        rot, _, _ = kabsch(xp, xp.asarray(line), xp.asarray(line @ truth.T), xp.ones(4))
        np.testing.assert_allclose(np.asarray(rot), np.eye(3), atol=0)
        rot, _, _ = kabsch(xp, xp.asarray(a), xp.asarray(b), xp.asarray([1.0, 1.0, 0, 0, 0, 0]))
        np.testing.assert_allclose(np.asarray(rot), np.eye(3), atol=0)
