"""TOML configuration -> frozen objects, with errors that name the file and the key.

The contract (users and later features rely on it)::

    [skeleton]
    bvh = "skeleton.bvh"      # hierarchy and rest pose from this file, relative to the config
    # or: preset = "paper"
    unit = "cm"               # unit of the BVH's offsets: mm, cm, m or in
    [input]
    up = "z"                  # up axis of the marker file (x, y or z); default: the file's, else from the markers
    unit = "mm"               # only where the file does not say
    rate = 60.0               # frames/s, only where the file does not say (plain CSV without time)
    clean = true              # leave out jumps (acceleration gate) and swapped labels
    lowpass_hz = 6.0          # zero-lag Butterworth of the markers before the fit (default: off)
    [markers]
    LKNE = { joint = "LeftKnee", offset = [4.5, 0.0, 0.0], weight = 1.0 }
    R_THIGH_1 = { joint = "RightHip" }   # no offset: calibration finds it (a tracking marker)
    # also per marker: stiffness = 5.0 (calibration's pull toward this offset, default 1:
    # anatomical landmarks stiffer, cluster markers softer), slack_mm = 10.0 (skin sliding
    # around the offset at little cost during the trial, default 0: see ikfit._soft_tissue),
    # tracking = true (a wand or cluster marker: free to turn about its segment's long axis in
    # calibration; default false, a bony landmark)
    [solver]
    method = "robust"         # (default) or "lsq", "analytic", "opensim": see METHODS
    solver = "lm"             # lm (default), optx-lm, gn, dogleg
    lock = ["Hip:Xrotation"]  # channels held at rest: "Joint" or "Joint:Channel"
    hinge = { talus_r = [-0.105, -0.174, 0.979] }  # joints turning about one axis (rest frame)
    # also: max_steps, first_max_steps, rtol, atol, prior, dtype, free_positions, chunk

Marker offsets are in that joint's frame, in the skeleton's unit. Unknown keys and markers on
joints the skeleton lacks are errors; markers the capture lacks are warned about by the pipeline.
"""

from __future__ import annotations

import dataclasses
import functools
import tomllib
from collections.abc import Sequence
from pathlib import Path

from ._errors import IkfitError
from ._fit.options import SolverOptions, channel_ref
from ._markers import Marker
from ._presets import PRESETS, preset_skeleton
from ._skeleton import Skeleton, hinge_problem
from ._units import normalize_unit
from .io._bvh import read_bvh

METHODS = ("robust", "lsq", "analytic", "opensim")
"""How a capture is fitted (``[solver] method``, ``ikfit run --method``, ``ikfit.Method``):

- ``robust`` (default): ikfit's least-squares fitter with the config's solver options, whose
  defaults are the robust pipeline: a Cauchy loss on each marker's distance with a scale that
  adapts to the residuals, the velocity prior and hold, jump/swap cleaning, joint limits.
- ``lsq``: plain least squares, the research baseline: the same fitter with no robust loss, the
  least prior (``SolverOptions.plain``), no cleaning and no joint limits.
- ``analytic``: the seed paper's closed-form solver (its 10 markers on its skeleton), no cleaning.
- ``opensim``: OpenSim's InverseKinematicsTool on the same model, markers, weights and limits.
"""
DEFAULT_METHOD = "robust"
_SECTIONS = {
    "skeleton": {"bvh", "preset", "unit", "calibrated"},
    "input": {"up", "unit", "rate", "clean", "lowpass_hz"},
    "markers": None,  # free keys: marker names
    "limits": None,  # free keys: joint names
    "solver": {"method"} | {f.name for f in dataclasses.fields(SolverOptions)},
}
_MARKER_KEYS = {"joint", "offset", "weight", "stiffness", "slack_mm", "tracking"}


@dataclasses.dataclass(frozen=True, eq=False)
class Config:
    """A loaded configuration: skeleton, marker set, input defaults and solver options."""

    skeleton: Skeleton
    markers: tuple[Marker, ...]
    method: str = DEFAULT_METHOD
    solver: SolverOptions = SolverOptions()
    input_up: str | None = None
    input_unit: str | None = None
    input_rate: float | None = None
    limits: dict = dataclasses.field(default_factory=dict)  # {joint: {channel: (lo, hi)}} degrees
    input_clean: bool = True  # leave out jumps and swapped labels
    input_lowpass_hz: float | None = None  # zero-lag Butterworth cutoff; None: no filter
    name: str = ""  # preset name or config file stem
    path: Path | None = None
    calibrated: bool = False  # the skeleton and markers are a subject's (ikfit calibrate)

    def replace(self, **changes) -> Config:
        return dataclasses.replace(self, **changes)


def method_config(config: Config, method: str | None = None) -> Config:
    """``config`` as the fitting ``method`` (default: its own) uses it, see ``METHODS``."""
    method = method or config.method
    if method not in METHODS:
        raise IkfitError(f"unknown method {method!r}; expected {', '.join(METHODS)}")
    if method == "lsq":
        return config.replace(method=method, solver=config.solver.plain(), limits={},
                              input_clean=False)  # fmt: skip
    if method == "analytic":
        return config.replace(method=method, input_clean=False)
    return config.replace(method=method)


def with_overrides(config: Config, *, robust: str | None = None, prior: float | None = None,
                   lowpass_hz: float | None = None) -> Config:  # fmt: skip
    """``config`` with the command line's solver and input overrides (None: the config's)."""
    solver = config.solver
    if robust is not None:
        solver = dataclasses.replace(solver, robust=robust)
    if prior is not None:
        if not prior >= 0:
            raise IkfitError(f"prior {prior}: expected a weight >= 0")
        solver = dataclasses.replace(solver, prior=float(prior))
    config = config.replace(solver=solver)
    if lowpass_hz is not None:
        if not lowpass_hz >= 0:
            raise IkfitError(f"lowpass {lowpass_hz}: expected a cutoff in Hz > 0 (0: off)")
        config = config.replace(input_lowpass_hz=float(lowpass_hz) or None)
    return config


def configs_dir() -> Path:
    """The folder of the built-in presets: ``ikfit/configs`` when installed, else the source
    tree's ``configs/``."""
    here = Path(__file__).resolve().parent
    for d in (here / "configs", here.parents[1] / "configs"):
        if d.is_dir():
            return d
    raise IkfitError("the built-in configs folder is missing from this installation")


def preset_names() -> list[str]:
    return sorted(p.stem for p in configs_dir().glob("*.toml"))


def preset_config(name: str) -> Config:
    """A built-in marker-set preset by name (``configs/NAME.toml``)."""
    path = configs_dir() / f"{name}.toml"
    if not path.is_file():
        raise IkfitError(f"unknown preset {name!r}; known: {', '.join(preset_names())}")
    return load_config(path)


def preset_unit(skeleton: Skeleton) -> str | None:
    """The length unit of the built-in preset whose skeleton has ``skeleton``'s nodes (the same
    names in the same order), else None. A BVH file states no unit; one that ikfit wrote for a
    preset, or for a subject calibrated on one, is in that preset's unit (``paper``: in; the
    others: mm)."""
    return _preset_units().get(tuple(skeleton.names))


@functools.cache
def _preset_units() -> dict[tuple[str, ...], str | None]:
    units: dict[tuple[str, ...], str | None] = {}
    for name in preset_names():
        sk = preset_config(name).skeleton
        key = tuple(sk.names)
        units[key] = sk.unit if units.get(key, sk.unit) == sk.unit else None  # two units: None
    return units


def load_config(path) -> Config:
    """Read and validate a TOML config file."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise IkfitError(f"cannot read config: {e.strerror}", path=path) from None
    try:
        doc = tomllib.loads(raw.decode("utf-8-sig"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise IkfitError(f"not valid TOML: {e}", path=path) from None
    return config_from_dict(doc, path=path)


def config_from_dict(doc: dict, *, path: Path | None = None) -> Config:
    """Validate a parsed TOML document (``path`` resolves relative BVH paths and names errors)."""
    where = path or "<config>"
    for section, value in doc.items():
        if section not in _SECTIONS:
            raise IkfitError(
                f"unknown section [{section}]; expected one of "
                f"{', '.join('[' + s + ']' for s in _SECTIONS)}",
                path=where,
            )
        if not isinstance(value, dict):
            raise IkfitError(f"[{section}] must be a table", path=where)
        allowed = _SECTIONS[section]
        if allowed is not None:
            for key in value:
                if key not in allowed:
                    raise IkfitError(
                        f"[{section}] unknown key {key!r}; expected one of "
                        f"{', '.join(sorted(allowed))}",
                        path=where,
                    )

    skeleton = _skeleton(doc.get("skeleton", {}), path, where)
    markers = _markers(doc.get("markers", {}), skeleton, where)
    limits = _limits(doc.get("limits", {}), skeleton, where)
    inp = doc.get("input", {})
    up = inp.get("up")
    if up is not None and str(up).lower() not in ("x", "y", "z"):
        raise IkfitError(f"[input] up: {up!r} is not x, y or z", path=where)
    unit = normalize_unit(inp["unit"], path=where, field="[input] unit") if "unit" in inp else None
    rate = inp.get("rate")
    if rate is not None and (not isinstance(rate, int | float) or rate <= 0):
        raise IkfitError(f"[input] rate: {rate!r} must be a positive number", path=where)

    sol = dict(doc.get("solver", {}))
    method = sol.pop("method", DEFAULT_METHOD)
    if method not in METHODS:
        raise IkfitError(
            f"[solver] method: {method!r} is not one of {', '.join(METHODS)}", path=where
        )
    for key in ("lock", "free_positions"):
        if key in sol:
            if not isinstance(sol[key], list) or not all(isinstance(x, str) for x in sol[key]):
                raise IkfitError(f"[solver] {key} must be a list of strings", path=where)
            sol[key] = tuple(sol[key])
    if "hinge" in sol:
        sol["hinge"] = _hinge(sol["hinge"], skeleton, where)
    try:
        options = SolverOptions(**sol)
    except (TypeError, IkfitError) as e:  # the options name their field; here it is [solver]'s
        raise IkfitError(str(e).replace("SolverOptions: ", "[solver] ", 1), path=where) from None
    for item in options.lock + options.free_positions:
        joint, chan = channel_ref(item)
        if joint not in skeleton.names:
            raise IkfitError(f"[solver] {item!r}: the skeleton has no joint {joint!r}", path=where)
        if chan and chan not in skeleton.channels[skeleton.index(joint)]:
            raise IkfitError(
                f"[solver] {item!r}: joint {joint!r} has no channel {chan!r}", path=where
            )
    return Config(
        skeleton=skeleton,
        markers=markers,
        method=method,
        solver=options,
        input_up=None if up is None else str(up).lower(),
        input_unit=unit,
        input_rate=None if rate is None else float(rate),
        limits=limits,
        input_clean=bool(inp.get("clean", True)),
        input_lowpass_hz=_lowpass(inp.get("lowpass_hz"), where),
        name=path.stem if path is not None else "",
        path=path,
        calibrated=_calibrated(doc.get("skeleton", {}), where),
    )


def _calibrated(sec: dict, where) -> bool:
    value = sec.get("calibrated", False)
    if not isinstance(value, bool):
        raise IkfitError(f"[skeleton] calibrated: {value!r} must be true or false", path=where)
    return value


def _skeleton(sec: dict, path: Path | None, where) -> Skeleton:
    if ("bvh" in sec) == ("preset" in sec):
        raise IkfitError(
            '[skeleton] needs exactly one of bvh = "FILE" or preset = "NAME"', path=where
        )
    if "preset" in sec:
        name = sec["preset"]
        if name not in PRESETS:
            raise IkfitError(
                f"[skeleton] preset: unknown {name!r}; known: {', '.join(PRESETS)}", path=where
            )
        skeleton = preset_skeleton(name)
        if "unit" in sec and normalize_unit(sec["unit"], path=where) != skeleton.unit:
            raise IkfitError(f"[skeleton] unit: preset {name!r} is in {skeleton.unit}", path=where)
        return skeleton

    unit = normalize_unit(sec.get("unit", "cm"), path=where, field="[skeleton] unit")
    bvh = Path(sec["bvh"])
    if not bvh.is_absolute() and path is not None:
        bvh = path.parent / bvh
    if not bvh.is_file():
        raise IkfitError(f"[skeleton] bvh: file {bvh} not found", path=where)
    return read_bvh(bvh, unit=unit).skeleton


def _markers(sec: dict, skeleton: Skeleton, where) -> tuple[Marker, ...]:
    if not sec:
        raise IkfitError("[markers] is empty: list at least one marker", path=where)
    out = []
    for name, spec in sec.items():
        if isinstance(spec, str):
            spec = {"joint": spec}
        if not isinstance(spec, dict) or "joint" not in spec:
            raise IkfitError(
                f'[markers] {name}: expected {{ joint = "...", offset = [x, y, z] }}', path=where
            )
        bad = set(spec) - _MARKER_KEYS
        if bad:
            raise IkfitError(
                f"[markers] {name}: unknown key {sorted(bad)[0]!r}; expected "
                f"{', '.join(sorted(_MARKER_KEYS))}",
                path=where,
            )
        joint = spec["joint"]
        if joint not in skeleton.names:
            raise IkfitError(f"[markers] {name}: the skeleton has no joint {joint!r}", path=where)
        estimated = "offset" not in spec  # only named: calibration finds where it sits
        offset = spec.get("offset", [0.0, 0.0, 0.0])
        if (
            not isinstance(offset, list)
            or len(offset) != 3
            or not all(isinstance(v, int | float) for v in offset)
        ):
            raise IkfitError(f"[markers] {name}: offset must be three numbers", path=where)
        weight = spec.get("weight", 1.0)
        if not isinstance(weight, int | float) or weight < 0:
            raise IkfitError(f"[markers] {name}: weight must be a number >= 0", path=where)
        stiffness = spec.get("stiffness", 1.0)
        if not _number(stiffness) or not 0 < stiffness < float("inf"):
            raise IkfitError(
                f"[markers] {name}: stiffness must be a number > 0, got {stiffness!r}", path=where
            )
        slack = spec.get("slack_mm", 0.0)
        if not _number(slack) or not 0 <= slack < float("inf"):
            raise IkfitError(
                f"[markers] {name}: slack_mm must be a number >= 0 (mm), got {slack!r}", path=where
            )
        tracking = spec.get("tracking", estimated)
        if not isinstance(tracking, bool):
            raise IkfitError(f"[markers] {name}: tracking must be true or false", path=where)
        out.append(Marker(name, joint, tuple(float(v) for v in offset), float(weight),
                          float(stiffness), float(slack), tracking, estimated))  # fmt: skip
    return tuple(out)


def _number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _hinge(sec, skeleton: Skeleton, where) -> tuple:
    """``[solver] hinge = { talus_r = [x, y, z] }``: joints of three rotation channels that
    turn about one axis (their rest frame's) -> ``SolverOptions.hinge``."""
    if not isinstance(sec, dict):
        raise IkfitError("[solver] hinge: expected { Joint = [x, y, z], ... }", path=where)
    out = []
    for joint, axis in sec.items():
        problem = hinge_problem(skeleton, joint)
        if problem:
            raise IkfitError(f"[solver] hinge: {problem}", path=where)
        # the axis is checked by SolverOptions (its error then names [solver])
        out.append((joint, tuple(axis) if isinstance(axis, list) else axis))
    return tuple(out)


def _limits(sec: dict, skeleton: Skeleton, where) -> dict:
    """``[limits] "Left Shin" = { Xrotation = [0, 150] }``: degrees, BVH channel values."""
    out = {}
    for joint, chans in sec.items():
        if joint not in skeleton.names:
            raise IkfitError(f"[limits] the skeleton has no joint {joint!r}", path=where)
        if not isinstance(chans, dict):
            raise IkfitError(
                f"[limits] {joint}: expected {{ Xrotation = [lo, hi], ... }}", path=where
            )
        for chan, rng in chans.items():
            if chan not in skeleton.channels[skeleton.index(joint)] or not chan.endswith(
                "rotation"
            ):
                raise IkfitError(f"[limits] {joint}: no rotation channel {chan!r}", path=where)
            if (not isinstance(rng, list) or len(rng) != 2
                    or not all(isinstance(v, int | float) for v in rng) or rng[0] > rng[1]):  # fmt: skip
                raise IkfitError(f"[limits] {joint}.{chan}: expected [lo, hi] degrees, lo <= hi",
                                 path=where)  # fmt: skip
            out.setdefault(joint, {})[chan] = (float(rng[0]), float(rng[1]))
    return out


def _lowpass(value, where) -> float | None:
    if value is None or value == 0:
        return None
    if not isinstance(value, int | float) or value < 0:
        raise IkfitError(
            f"[input] lowpass_hz: {value!r} must be a positive number (Hz)", path=where
        )
    return float(value)


def _toml_str(s: str) -> str:
    return '"' + str(s).replace("\\", "\\\\").replace('"', '\\"') + '"'


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return _toml_str(v)
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return f"{v:.10g}" if isinstance(v, float) else str(v)


def config_toml(config: Config, bvh: str, *, header: Sequence[str] = ()) -> str:
    """``config`` as TOML that ``load_config`` reads back to the same config: ``[skeleton]``
    naming ``bvh`` (the skeleton's file, written by the caller), ``[input]``, every marker with
    its offset, weight, stiffness and slack, the ``[solver]`` options that differ from the
    defaults, and ``[limits]``. ``header``: comment lines (without ``#``) to open with."""
    lines = [f"# {h}" if h else "#" for h in header]
    lines += ["" if header else None, "[skeleton]", f"bvh = {_toml_str(bvh)}",
              f"unit = {_toml_str(config.skeleton.unit)}"]  # fmt: skip
    if config.calibrated:
        lines.append("calibrated = true  # a subject's skeleton and markers: runs calibrate no more")
    inp = {"up": config.input_up, "unit": config.input_unit, "rate": config.input_rate,
           "clean": None if config.input_clean else False,
           "lowpass_hz": config.input_lowpass_hz}  # fmt: skip
    inp = {k: v for k, v in inp.items() if v is not None}
    if inp:
        lines += ["", "[input]"] + [f"{k} = {_toml_value(v)}" for k, v in inp.items()]
    lines += ["", "[markers]"]
    for m in config.markers:
        cells = [f"joint = {_toml_str(m.joint)}"]
        if not m.estimated:
            cells.append("offset = [" + ", ".join(f"{v:.6g}" for v in m.offset) + "]")
        default = Marker(m.name, m.joint)
        for key in ("weight", "stiffness", "slack_mm"):
            if getattr(m, key) != getattr(default, key):
                cells.append(f"{key} = {getattr(m, key):g}")
        if m.tracking != m.estimated:  # a named-only marker is a tracking one unless it says
            cells.append(f"tracking = {_toml_value(m.tracking)}")
        lines.append(f"{_toml_str(m.name)} = {{ {', '.join(cells)} }}")
    lines += ["", "[solver]", f"method = {_toml_str(config.method)}"]
    defaults = SolverOptions()
    for f in dataclasses.fields(SolverOptions):
        value = getattr(config.solver, f.name)
        if value == getattr(defaults, f.name):
            continue
        if f.name == "hinge":
            inner = ", ".join(f"{_toml_str(j)} = {_toml_value(a)}" for j, a in value)
            lines.append(f"hinge = {{ {inner} }}")
        else:
            lines.append(f"{f.name} = {_toml_value(value)}")
    if config.limits:
        lines += ["", "[limits]"]
        for joint, chans in config.limits.items():
            inner = ", ".join(f"{c} = [{lo:g}, {hi:g}]" for c, (lo, hi) in chans.items())
            lines.append(f"{_toml_str(joint)} = {{ {inner} }}")
    return "\n".join(x for x in lines if x is not None) + "\n"
