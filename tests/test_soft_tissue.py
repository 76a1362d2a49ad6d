"""Soft-tissue slack (``ikfit._soft_tissue``): the cost, its IRLS weights, the per-marker config
key, and a sliding skin marker that drags the joint less with slack than without."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ikfit._config import config_from_dict, preset_config
from ikfit._demo import demo_channels
from ikfit._errors import IkfitError
from ikfit._fit.driver import fit
from ikfit._fit.options import SolverOptions
from ikfit._kinematics import MarkerModel, model_markers_batch
from ikfit._markers import Marker
from ikfit._metrics import joint_rotations
from ikfit._soft_tissue import slack_cost, slack_sqrt_weights

MM = 1 / 25.4  # the paper skeleton is in inches


def test_slack_cost_is_quadratic_inside_then_linear_with_a_continuous_slope():
    s = jnp.array([10.0, 10.0, 10.0, 0.0])
    d = jnp.array([4.0, 10.0, 40.0, 40.0])
    np.testing.assert_allclose(slack_cost(d, s), [16.0, 100.0, 700.0, 1600.0])
    grad = jax.vmap(jax.grad(lambda dd, ss: slack_cost(dd[None], ss[None])[0]))
    below, above = (
        grad(jnp.array([10.0 - 1e-4]), jnp.array([10.0])),
        grad(jnp.array([10.0 + 1e-4]), jnp.array([10.0])),
    )
    np.testing.assert_allclose(below, above, rtol=1e-3)  # slope 2 s on both sides
    # the IRLS weight is rho'(d) / 2d: 1 inside, s / d beyond, 1 without slack
    w = slack_sqrt_weights(d, s) ** 2
    rho_prime = grad(d, s)
    np.testing.assert_allclose(w, rho_prime / (2 * d), rtol=1e-6)
    np.testing.assert_allclose(w, [1.0, 1.0, 1 / 4, 1.0])


def _thigh_case(slide_mm: float):
    """The paper walk with three markers on each leg segment and the pelvis (offsets ~6 cm), and
    one left-thigh marker sliding ``slide_mm`` over its skin in frames 20-59 (a smooth bump)."""
    cfg = preset_config("paper")
    sk = cfg.skeleton
    rng = np.random.default_rng(1)
    joints = ["Hip", "Left Thigh", "Left Shin", "Left Foot", "Right Thigh", "Right Shin",
              "Right Foot", "Chest", "Left Shoulder", "Right Shoulder"]  # fmt: skip
    markers = [Marker(f"{j}_{k}", j, tuple(rng.normal(scale=60 * MM, size=3)))
               for j in joints for k in range(3)]  # fmt: skip
    q = demo_channels(sk, n_frames=80)
    model = MarkerModel.build(sk, markers)
    p = model_markers_batch(model, q).copy()
    slide = np.zeros(len(q))
    slide[20:60] = np.sin(np.linspace(0, np.pi, 40)) * slide_mm * MM
    k = [m.name for m in markers].index("Left Thigh_0")
    p[:, k] += slide[:, None] * np.array([0.0, 0.0, 1.0])
    return cfg, model, q, p


def test_one_sliding_skin_marker_drags_the_thigh_less_with_slack():
    cfg, model, q, p = _thigh_case(30.0)
    sk = cfg.skeleton
    # the squared loss (no robust loss, the least prior): slack against a rigid marker alone
    opts = SolverOptions(dtype="float64", lock=("Abdomen", "Left Collar", "Right Collar"),
                         robust="none", prior=1e-6)
    thigh = sk.index("Left Thigh")
    truth = joint_rotations(sk, q)[:, thigh]

    def thigh_err_deg(res):  # angle of R_true^T R_fit, the thigh's orientation error
        rel = np.einsum("fji,fjk->fik", truth, joint_rotations(sk, res.channels)[:, thigh])
        cos = (np.trace(rel, axis1=1, axis2=2) - 1) / 2
        return np.degrees(np.arccos(np.clip(cos, -1, 1)))

    rigid = fit(model, p, options=opts)
    slack = fit(model, p, options=opts, slack_mm=np.full(len(model.names), 5.0))
    e_rigid, e_slack = thigh_err_deg(rigid)[30:50], thigh_err_deg(slack)[30:50]
    assert e_rigid.max() > 2.5  # the slid marker turns the thigh without slack (3.4 deg)
    # with 5 mm of slack the slid marker pulls with a constant force: about 1.2 deg
    assert e_slack.mean() < 0.5 * e_rigid.mean() and e_slack.max() < 0.65 * e_rigid.max()
    # where nothing slides, slack changes nothing (every residual is inside it): the same pose
    # to the solver's tolerance (0.05 mm of marker motion)
    np.testing.assert_allclose(slack.model_markers[:15], rigid.model_markers[:15], atol=0.05 * MM)


def test_slack_is_read_per_marker_and_bad_values_are_named():
    doc = {"skeleton": {"preset": "paper"},
           "markers": {"LKNE": {"joint": "Left Shin", "slack_mm": 12, "stiffness": 4.0},
                       "LANK": {"joint": "Left Foot"}}}  # fmt: skip
    cfg = config_from_dict(doc)
    by = {m.name: m for m in cfg.markers}
    assert (by["LKNE"].slack_mm, by["LKNE"].stiffness) == (12.0, 4.0)
    assert (by["LANK"].slack_mm, by["LANK"].stiffness) == (0.0, 1.0)
    for key, value, expect in [("slack_mm", -1, "slack_mm must be a number >= 0"),
                               ("slack_mm", "10", "slack_mm must be a number >= 0"),
                               ("stiffness", 0, "stiffness must be a number > 0"),
                               ("stiffness", True, "stiffness must be a number > 0"),
                               ("stifness", 1.0, "unknown key 'stifness'")]:  # fmt: skip
        bad = {"skeleton": {"preset": "paper"},
               "markers": {"LKNE": {"joint": "Left Shin", key: value}}}  # fmt: skip
        with pytest.raises(IkfitError, match=rf"\[markers\] LKNE: {expect}"):
            config_from_dict(bad)


def test_fit_refuses_slack_of_the_wrong_shape():
    cfg, model, _, p = _thigh_case(0.0)
    with pytest.raises(IkfitError, match="slack_mm"):
        fit(model, p[:3], slack_mm=[1.0, 2.0])
