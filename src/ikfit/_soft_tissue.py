"""Soft-tissue slack: a skin marker may slide a little around its calibrated offset, at a cost,
so that one sliding marker cannot drag a joint.

Model. Marker m has a slack ``s_m`` (``[markers] NAME = { ..., slack_mm = 10 }``; 0, the
default, means none). For the distance ``d`` between where the pose puts the marker and where it
was measured, the fit pays

    rho_m(d) = d^2                  for d <= s_m
    rho_m(d) = 2 s_m d - s_m^2      for d >  s_m

quadratic inside the slack (skin moving as far as skin moves is an ordinary residual, the marker
counts fully), then growing only linearly: value and slope are continuous at ``s_m``, and a
marker that slides on pulls on the pose with a constant force ``2 s_m`` instead of ``2 d`` (one
sliding three times its slack pulls a third as hard as a rigid marker would). It is a Huber loss
with a per-marker scale, minimised by iteratively reweighted least squares inside each frame's
solve (``ikfit._fit.driver``): the weight ``rho'(d) / 2d`` is 1 inside the slack and
``s_m / d`` beyond. The tail is linear, not logarithmic, on purpose: the cost stays convex in
the residual, so a frame that starts far off (frame 0, from a rigid alignment) is pulled in
rather than left where its markers looked like sliding skin (with a redescending tail such
as Cauchy's times the global robust loss, a whole arm 20 cm off was given up on). It multiplies the global robust loss's weight where both
are on; the global loss is for gross outliers (a wrong label, a reflection), the slack for the
skin under each marker (larger on the thigh than over bony landmarks).
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float


def slack_cost(
    d: Float[Array, " markers"], slack: Float[Array, " markers"]
) -> Float[Array, " markers"]:
    """``rho_m(d)`` above, per marker (``d`` and ``slack`` in the same unit; slack 0: ``d^2``)."""
    beyond = (slack > 0) & (d > slack)
    return jnp.where(beyond, 2.0 * slack * d - slack**2, d**2)


def slack_sqrt_weights(
    d: Float[Array, " markers"], slack: Float[Array, " markers"]
) -> Float[Array, " markers"]:
    """Square roots of the IRLS weights ``rho_m'(d) / 2d``: 1 inside the slack (and for markers
    without one), ``sqrt(s_m / d)`` beyond."""
    beyond = (slack > 0) & (d > slack)
    return jnp.where(beyond, jnp.sqrt(slack / jnp.where(beyond, d, 1.0)), 1.0)
