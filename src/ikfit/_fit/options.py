"""How each frame is solved: :class:`SolverOptions`, plain data (no JAX), so that loading a
config (``ikfit._config``) imports no solver. The solver (``ikfit._fit.driver``) reads
them. Their errors name the field (``SolverOptions: robust: ...``); the config loader says
``[solver]`` instead, where a TOML sets them."""

from __future__ import annotations

import dataclasses
import math
import numbers

from .._errors import IkfitError

SOLVERS = ("lm", "optx-lm", "gn", "dogleg")
PLAIN_PRIOR = 1e-6  # plain least squares' velocity prior: only keeps every frame well posed


def _bad(message: str) -> IkfitError:
    return IkfitError("SolverOptions: " + message)  # the config loader says "[solver] " instead


def channel_ref(item: str) -> tuple[str, str | None]:
    """``"Joint"`` -> ``("Joint", None)`` (all its channels), ``"Joint:Channel"`` -> ``("Joint",
    "Channel")``: how ``lock`` and ``free_positions`` name what they hold or free."""
    joint, _, chan = item.partition(":")
    return joint, chan or None


@dataclasses.dataclass(frozen=True)
class SolverOptions:
    """How each frame is solved. Tolerances are in channel units (degrees, skeleton units)."""

    solver: str = "lm"
    max_steps: int = 30  # per frame after the first
    first_max_steps: int = 300  # frame 0, from the analytic solution or a rigid alignment
    rtol: float = 1e-3  # optimistix's stock solvers: relative step tolerance
    atol: float = 1e-3  # ... and absolute (degrees, skeleton units); "lm" stops on tol_mm instead
    # ikfit's solver stops, converged, when a Gauss-Newton step from its answer would move the
    # markers less than this (mm, RMS per marker): an optimality test, see _normal_lm.
    tol_mm: float = 0.05
    # Velocity prior: pull toward the previous frame's pose, relative to the damping scale (a
    # tenth of the figure per radian). 0.03 steadies channels a frame's markers barely determine
    # (a wrist's twist between two hand markers), at ~0.04 mm of marker RMS on the demo;
    # PLAIN_PRIOR (plain least squares, ``plain()``) only keeps the normal equations definite.
    prior: float = 0.03
    # A channel whose markers are mostly gone in a frame (gaps, jumps, swaps left out: less than
    # `hold_below` of its marker leverage left) is held near its last pose by a prior `hold`
    # times stronger than the damping scale, instead of following what little is left (a
    # marker 10 mm off the joint turning a foot to its limit while the toe marker is missing).
    hold: float = 100.0
    hold_below: float = 0.05
    dtype: str = "float32"  # "float64" for exact-recovery checks
    lock: tuple[str, ...] = ()  # "Joint" (all its channels) or "Joint:Channel": fixed at rest
    free_positions: tuple[str, ...] = ()  # non-root joints whose position channels are fitted
    # Joints that turn about one axis only: ((joint, (x, y, z)), ...), the axis in the joint's
    # rest frame (its parent's axes: a BVH rest pose turns nothing), on a joint of three
    # rotation channels. Each is held to it by rows as stiff as a limit (``limit_stiffness``
    # per degree of tilt off the axis): a hinge whose axis no single BVH channel has, such as
    # OpenSim's oblique ankle (``ikfit._fit.problem.axis_rows``).
    hinge: tuple[tuple[str, tuple[float, float, float]], ...] = ()
    chunk: int = 2048  # frames per compiled scan (padded; the last chunk too)
    robust: str = "cauchy"  # "none", "huber" or "cauchy": loss on each marker's distance
    # Where the robust loss starts to discount: robust_adapt x the frame's median marker distance
    # (the residuals this model has on this capture), never below robust_scale_mm; 0 for a
    # fixed robust_scale_mm.
    robust_scale_mm: float = 20.0
    robust_adapt: float = 2.0
    # ... and, for each marker, at least robust_adapt x its own typical distance over the last
    # robust_memory_s of the trial (needs the frame rate: fit(rate=...); 0 for none), never
    # above robust_cap_mm: what the model always misses is averaged, what leaves it discounted.
    robust_memory_s: float = 2.0
    robust_cap_mm: float = 100.0
    robust_rounds: int = 2  # reweighting rounds per frame (the first from the warm start)
    limit_stiffness: float = 0.1  # penalty per degree beyond a limit, in figure heights
    extrapolate: float = 1.0  # warm start: previous pose + this x the last frame's change
    # ... and then, in a sequence, one Gauss-Newton step from the previous frame's answer on its
    # normal equations and this frame's markers (fewer steps a frame; False: the extrapolation).
    # Plain least squares on a large marker set only (where it pays, benchmarks/README.md).
    predict: bool = True
    retries: int = 50  # frames that did not converge, solved again from a fresh start

    def plain(self) -> SolverOptions:
        """These options as plain least squares: no robust loss, the least prior."""
        return dataclasses.replace(self, robust="none", prior=PLAIN_PRIOR)

    def __post_init__(self):
        if self.solver not in SOLVERS:
            raise _bad(f"solver: {self.solver!r} is not one of {', '.join(SOLVERS)}")
        if self.dtype not in ("float32", "float64"):
            raise _bad(f"dtype: {self.dtype!r} is not float32 or float64")
        if self.robust not in ("none", "huber", "cauchy"):
            raise _bad(f"robust: {self.robust!r} is not none, huber or cauchy")
        if self.robust_scale_mm <= 0 or self.robust_rounds < 1 or self.limit_stiffness <= 0:
            raise _bad("robust_scale_mm, robust_rounds, limit_stiffness must be > 0")
        if not self.robust_adapt >= 0 or not self.prior >= 0 or not self.robust_memory_s >= 0:
            raise _bad("robust_adapt, robust_memory_s and prior must be >= 0")
        if not self.robust_cap_mm > 0:
            raise _bad("robust_cap_mm must be > 0")
        if self.max_steps < 1 or self.first_max_steps < 1 or self.chunk < 1:
            raise _bad("max_steps, first_max_steps and chunk must be positive")
        if not isinstance(self.predict, bool):
            raise _bad(f"predict: {self.predict!r} is not true or false")
        for item in self.hinge:
            ok = isinstance(item, tuple) and len(item) == 2 and isinstance(item[0], str)
            axis = item[1] if ok else ()
            ok = ok and isinstance(axis, tuple) and len(axis) == 3 and all(
                isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)
                for v in axis)  # fmt: skip
            if not ok or not math.hypot(*axis) > 0:
                raise _bad(f"hinge: {item!r} is not (joint, (x, y, z)) with a nonzero axis")
