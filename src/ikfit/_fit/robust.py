"""The robust loss's iteratively reweighted least squares: each marker's weight from its distance
(Huber, Cauchy; soft-tissue slack), the scale it is judged by, and each marker's running
typical distance."""

from __future__ import annotations

import jax.numpy as jnp

from .._soft_tissue import slack_sqrt_weights


def _median_present(d, present):
    """Median of ``d`` over the entries where ``present`` (inf-padded sort; 0 if none)."""
    n = jnp.sum(present)
    srt = jnp.sort(jnp.where(present, d, jnp.inf))
    lo = srt[jnp.maximum((n - 1) // 2, 0)]
    hi = srt[jnp.maximum(n // 2, 0)]
    return jnp.where(n > 0, 0.5 * (lo + hi), 0.0)


def _robust_weights(robust: tuple, problem, y, base, measured, w_sqrt, typical):
    """IRLS weights (sqrt) per marker at pose ``y``: Huber ``min(1, c / d)``, Cauchy
    ``1 / (1 + (d / c)^2)`` (none for ``kind == "none"``), times each marker's soft-tissue slack
    weight (``ikfit._soft_tissue``) where the problem has slack, times the marker's own weight
    (zero for gaps). Returns ``(weights, d, c)``: the weights, each marker's distance at ``y``
    and its scale (skeleton units).

    ``robust = (kind, rounds, floor, adapt, memory, cap)``: the scale ``c`` is ``max(floor,
    adapt x the median distance of the frame's markers at y)``, so it follows the residuals
    this model actually has -- a nominal skeleton that misses every marker by 40 mm is not
    discounted whole, while a marker far beyond what the others leave still is -- and it is
    large where ``y`` predicts the frame badly (the first frame, one after a gap), where the
    loss then acts as plain least squares until the pose is found (graduated non-convexity,
    frame by frame). With a ``memory``, a marker's own scale is at least ``adapt x typical``
    (its running typical distance, ``_typical_update``), never above ``cap``: a marker this
    model always misses by some way (an acromion on a rigid trunk, 60-80 mm off in OpenSim's
    own IK of the gait2354 walk) is averaged like the rest instead of discounted as an outlier
    in every frame -- which turned that trunk 5-8 degrees away from OpenSim's -- while a marker
    that leaves its own usual distance is still discounted, and one that has fallen off (far
    beyond ``cap``) still is.
    """
    kind, _, floor, adapt, memory, cap = robust
    p = problem.markers(y, base)
    d = jnp.sqrt(jnp.sum((p - measured) ** 2, axis=1) + 1e-12)
    w_sqrt = w_sqrt * slack_sqrt_weights(d, problem.slack) if problem.has_slack else w_sqrt
    if kind == "none":
        return w_sqrt, d, jnp.full_like(d, jnp.inf)
    scale = jnp.full_like(d, floor)
    if adapt:
        scale = jnp.maximum(scale, adapt * _median_present(d, w_sqrt > 0))
        own = jnp.maximum(scale, jnp.minimum(adapt * typical, cap))
        scale = jnp.where(memory > 0, own, scale)
    if kind == "huber":
        w = jnp.minimum(1.0, scale / d)
    else:
        w = 1.0 / (1.0 + (d / scale) ** 2)
    return w_sqrt * jnp.sqrt(w), d, scale


# A marker's running typical distance counts each frame's distance clipped to this many times
# the marker's scale (an outlier moves it little), over at most ``memory`` rows.
TYPICAL_CLIP = 3.0


def _typical_update(typical, seen, d, scale, present, memory):
    """Each present marker's running mean distance (``typical``, over the last ~``memory`` rows
    it was present in; ``seen`` counts them, up to ``memory``), with this row's distance ``d``
    clipped to ``TYPICAL_CLIP x scale``: a plain mean while a marker has been seen less than
    ``memory`` times, an exponential one after."""
    n = jnp.where(present, jnp.minimum(seen + 1.0, jnp.maximum(memory, 1.0)), seen)
    step = jnp.where(present, 1.0 / jnp.maximum(n, 1.0), 0.0)
    return typical + step * (jnp.minimum(d, TYPICAL_CLIP * scale) - typical), n
