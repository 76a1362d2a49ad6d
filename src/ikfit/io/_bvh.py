"""BVH (BioVision Hierarchy) files: the reader and the writer, a matching pair that round-trips.

numpy only. The whole format: several ROOTs one after the other, JOINT and End Site nodes,
OFFSET, CHANNELS with any subset and order of the six channel names (non-root joints with six
channels included), names with spaces (``JOINT Left Collar`` is the joint ``Left Collar``: the
rest of the line, stripped), and the MOTION section. Nodes are kept in file order (depth-first
pre-order), End Sites named ``"<parent> End"`` (``ikfit._skeleton.END_SUFFIX``).

What the reader tolerates, because real files do it: a UTF-8 byte-order mark, CRLF or CR line
endings (mixed, too), tabs, blank lines, braces alone or on the line of the name, keywords and
channel names in any case, one frame wrapped over several lines (the seed paper's Figure 4) and
numbers run together where a minus sign separates them (``3.44-11.07`` is ``3.44`` and ``-11.07``;
``1e-5`` stays one number), and a ``Frames:`` count one off from the rows present (a warning).
Anything else wrong raises :class:`ikfit.IkfitError` naming the file, the line and what was
expected.

A BVH file states no length unit: the caller says which (``unit``), and it travels in the
skeleton. Motion values are stored as written: rotation channels in degrees, position channels in
the skeleton's unit (they replace the joint's OFFSET in forward kinematics, as Blender reads them).
"""

from __future__ import annotations

import dataclasses
import re
import warnings
from pathlib import Path

import numpy as np

from .._atomic import atomic_write
from .._errors import IkfitError, IkfitWarning
from .._markers import float_array
from .._skeleton import CHANNEL_NAMES, END_SUFFIX, Skeleton
from .._units import normalize_unit

__all__ = ["Bvh", "format_bvh", "parse_bvh", "read_bvh", "write_bvh"]

_CHANNELS_BY_KEY = {c.lower(): c for c in CHANNEL_NAMES}
# A decimal number as BVH writers print it (no NaN, no Inf, no hex, no underscores).
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_NUMBER_LINE = re.compile(r"\s*(?:[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?\s+)*"
                          r"(?:[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)?\s*")  # fmt: skip
# Where one number ends and the next begins with its sign: "3.44-11.07", but not "1e-5".
_SIGN_BOUNDARY = re.compile(r"(?<=[\d.])(?=[+-])")
_LINE_BREAK = re.compile(r"\r\n|\r|\n")
_FRAMES = re.compile(r"frames\s*:?\s*(\S*)\s*(.*)", re.IGNORECASE)
_FRAME_TIME = re.compile(r"frame\s*time\s*:?\s*(\S*)\s*(.*)", re.IGNORECASE)


@dataclasses.dataclass(frozen=True, eq=False)
class Bvh:
    """A BVH file's content: the skeleton, one row of channel values a frame, the frame time."""

    skeleton: Skeleton
    motion: np.ndarray  # (frames, skeleton.n_channels) float64, BVH channel order and units
    frame_time: float  # seconds per frame
    source: str = ""  # the file it came from, for messages

    def __post_init__(self):
        motion = np.asarray(self.motion, dtype=np.float64)
        object.__setattr__(self, "motion", motion)
        object.__setattr__(self, "frame_time", float(self.frame_time))
        where = self.source or None
        if motion.ndim != 2 or motion.shape[1] != self.skeleton.n_channels:
            raise IkfitError(
                f"motion must be (frames, {self.skeleton.n_channels} channels), got {motion.shape}",
                path=where,
            )
        if not (np.isfinite(self.frame_time) and self.frame_time > 0):
            raise IkfitError(f"frame time must be positive, got {self.frame_time}", path=where)

    @property
    def rate(self) -> float:
        """Frames per second."""
        return 1.0 / self.frame_time

    @property
    def n_frames(self) -> int:
        return self.motion.shape[0]


# -- reading --------------------------------------------------------------------------------------


def read_bvh(path, *, unit: str = "cm") -> Bvh:
    """Read a BVH file. BVH files state no length unit: ``unit`` says which (mm, cm, m or in)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise IkfitError("no such file", path=path) from None
    except OSError as e:
        raise IkfitError(f"cannot read: {e.strerror}", path=path) from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise IkfitError("not UTF-8 text; expected a BVH text file", path=path, line=line) from None
    return parse_bvh(text, unit=unit, source=str(path))


def parse_bvh(text: str, *, unit: str = "cm", source: str = "<string>") -> Bvh:
    """Parse the text of a BVH file; ``source`` names it in error messages."""
    unit = normalize_unit(unit, path=source)
    lines = _LINE_BREAK.split(text.removeprefix("\ufeff"))
    parser = _HierarchyParser(source)
    motion_line = parser.parse(lines)
    skeleton = parser.skeleton(unit)
    motion, frame_time = _parse_motion(lines, motion_line, skeleton.n_channels, source)
    return Bvh(skeleton, motion, frame_time, source=source)


@dataclasses.dataclass
class _Node:
    name: str
    parent: int
    end_site: bool
    line: int  # where the node is declared
    offset: tuple[float, float, float] | None = None
    channels: tuple[str, ...] | None = None
    has_end_site: bool = False


class _HierarchyParser:
    """HIERARCHY up to MOTION, as a small state machine over words and braces, line by line."""

    def __init__(self, source: str):
        self.source = source
        self.nodes: list[_Node] = []
        self.stack: list[int] = []  # open nodes (their '{' seen, their '}' not yet)
        self.pending: int | None = None  # a node declared whose '{' has not come yet
        self.seen_hierarchy = False

    def error(self, message: str, line: int) -> IkfitError:
        return IkfitError(message, path=self.source, line=line)

    def parse(self, lines: list[str]) -> int:
        """Parse the hierarchy; returns the index of the MOTION line."""
        for index, raw in enumerate(lines):
            line = index + 1
            pieces = re.split(r"([{}])", raw)
            for k, piece in enumerate(pieces):
                if piece == "{":
                    self.open_brace(line)
                elif piece == "}":
                    self.close_brace(line)
                elif piece.strip() and self.statement(piece, line):
                    if "".join(pieces[k + 1 :]).strip():
                        raise self.error("expected nothing after MOTION on its line", line)
                    self.finish(line)
                    return index
        self.finish(len(lines), eof=True)
        raise AssertionError("unreachable")

    def statement(self, piece: str, line: int) -> bool:
        """Consume the words of one piece of a line (between braces); True at MOTION."""
        words = piece.split()
        while words:
            key = words[0].lower()
            if self.pending is not None:
                name = self.nodes[self.pending].name
                raise self.error(f"expected '{{' after {name!r}, got {words[0]!r}", line)
            if not self.seen_hierarchy:
                if key != "hierarchy":
                    raise self.error(f"expected HIERARCHY, got {words[0]!r}", line)
                self.seen_hierarchy = True
                words = words[1:]
            elif key in ("root", "joint"):
                # The name is the rest of the piece, inner spaces kept as written.
                consumed = len(piece.split()) - len(words) + 1
                rest = piece.split(None, consumed)
                self.declare(key, rest[consumed] if len(rest) > consumed else "", line)
                return False
            elif key == "end":
                if len(words) < 2 or words[1].lower() != "site":
                    raise self.error(f"expected 'End Site', got {' '.join(words)!r}", line)
                self.declare("end", "", line)
                words = words[2:]
            elif key == "offset":
                words = self.offset(words[1:], line)
            elif key == "channels":
                words = self.channels(words[1:], line)
            elif key == "motion":
                if len(words) > 1:
                    raise self.error(f"expected nothing after MOTION, got {words[1]!r}", line)
                return True
            else:
                expected = "ROOT" if not self.stack else "JOINT, End Site, OFFSET, CHANNELS or '}'"
                raise self.error(f"expected {expected}, got {words[0]!r}", line)
        return False

    def declare(self, kind: str, name: str, line: int) -> None:
        name = name.strip()
        parent = self.stack[-1] if self.stack else -1
        if kind == "root":
            if self.stack:
                raise self.error(f"ROOT {name!r} inside {self.nodes[parent].name!r}", line)
        elif not self.stack:
            raise self.error(f"expected ROOT or MOTION, got {kind.upper()} outside any joint", line)
        elif self.nodes[parent].end_site:
            raise self.error("an End Site cannot have children; expected OFFSET or '}'", line)
        if kind == "end":
            if self.nodes[parent].has_end_site:
                raise self.error(f"a second End Site in {self.nodes[parent].name!r}", line)
            self.nodes[parent].has_end_site = True
            name = self.nodes[parent].name + END_SUFFIX
        elif not name:
            raise self.error(f"expected a joint name after {kind.upper()}", line)
        for node in self.nodes:
            if node.name == name:
                raise self.error(
                    f"joint name {name!r} already used at line {node.line}; expected unique names",
                    line,
                )
        self.nodes.append(_Node(name, parent, kind == "end", line))
        self.pending = len(self.nodes) - 1

    def current(self, keyword: str, line: int) -> _Node:
        if not self.stack:
            raise self.error(f"{keyword} outside any joint; expected ROOT", line)
        return self.nodes[self.stack[-1]]

    def offset(self, words: list[str], line: int) -> list[str]:
        node = self.current("OFFSET", line)
        if node.offset is not None:
            raise self.error(f"a second OFFSET in {node.name!r}", line)
        values = []
        for k in range(3):
            if k >= len(words) or not _NUMBER.fullmatch(words[k]):
                got = repr(words[k]) if k < len(words) else "the end of the line"
                raise self.error(f"expected OFFSET and three numbers, got {got}", line)
            values.append(float(words[k]))
        if not np.isfinite(values).all():
            raise self.error(f"OFFSET of {node.name!r} is not finite", line)
        node.offset = (values[0], values[1], values[2])
        return words[3:]

    def channels(self, words: list[str], line: int) -> list[str]:
        node = self.current("CHANNELS", line)
        if node.end_site:
            raise self.error("an End Site has no CHANNELS; expected OFFSET", line)
        if node.channels is not None:
            raise self.error(f"a second CHANNELS in {node.name!r}", line)
        if not words or not words[0].isdigit():
            got = repr(words[0]) if words else "the end of the line"
            raise self.error(f"expected CHANNELS and a count, got {got}", line)
        count = int(words[0])
        names = []
        rest = words[1:]
        while rest and rest[0].lower() not in ("offset", "joint", "end", "channels", "motion"):
            key = rest[0].lower()
            if key not in _CHANNELS_BY_KEY:
                raise self.error(
                    f"unknown channel {rest[0]!r}; expected one of {', '.join(CHANNEL_NAMES)}",
                    line,
                )
            names.append(_CHANNELS_BY_KEY[key])
            rest = rest[1:]
        if len(names) != count:
            raise self.error(f"CHANNELS {count} lists {len(names)} channel names", line)
        if len(set(names)) != len(names):
            raise self.error(f"a channel listed twice in CHANNELS {' '.join(names)}", line)
        node.channels = tuple(names)
        return rest

    def open_brace(self, line: int) -> None:
        if self.pending is None:
            raise self.error("unexpected '{'; expected it after ROOT, JOINT or End Site", line)
        self.stack.append(self.pending)
        self.pending = None

    def close_brace(self, line: int) -> None:
        if self.pending is not None:
            raise self.error(
                f"expected '{{' after {self.nodes[self.pending].name!r}, got '}}'", line
            )
        if not self.stack:
            raise self.error("unbalanced braces: '}' closes nothing", line)
        node = self.nodes[self.stack.pop()]
        if node.offset is None:
            raise self.error(f"{node.name!r} has no OFFSET; expected OFFSET before '}}'", line)

    def finish(self, line: int, *, eof: bool = False) -> None:
        if self.pending is not None:
            node = self.nodes[self.pending]
            raise self.error(f"expected '{{' after {node.name!r} (line {node.line})", line)
        if self.stack:
            node = self.nodes[self.stack[-1]]
            raise self.error(
                f"unbalanced braces: {node.name!r} opened at line {node.line} is not closed", line
            )
        if not self.seen_hierarchy:
            raise self.error("expected HIERARCHY; this is not a BVH file", line)
        if not self.nodes:
            raise self.error("expected ROOT: the hierarchy has no joints", line)
        if eof:
            raise self.error("missing MOTION section; expected MOTION after the hierarchy", line)

    def skeleton(self, unit: str) -> Skeleton:
        nodes = self.nodes
        return Skeleton(
            names=tuple(n.name for n in nodes),
            parents=tuple(n.parent for n in nodes),
            channels=tuple(n.channels or () for n in nodes),
            end_site=tuple(n.end_site for n in nodes),
            offsets=np.array([n.offset for n in nodes], dtype=np.float64).reshape(-1, 3),
            unit=unit,
        )


def _header_value(lines: list[str], start: int, pattern: re.Pattern, what: str, source: str):
    """The first non-blank line from ``start`` must match ``pattern``; returns (index, match)."""
    index = start
    while index < len(lines) and not lines[index].strip():
        index += 1
    if index == len(lines):
        raise IkfitError(f"missing '{what}'; expected it after MOTION", path=source, line=index)
    match = pattern.fullmatch(lines[index].strip())
    if match is None:
        got = lines[index].strip()
        raise IkfitError(f"expected '{what}', got {got!r}", path=source, line=index + 1)
    return index, match


def _parse_motion(lines: list[str], motion_index: int, n_channels: int, source: str):
    """Frames, Frame Time and every number after it as one stream, reshaped to rows."""
    i, m = _header_value(lines, motion_index + 1, _FRAMES, "Frames: <count>", source)
    if not m.group(1).isdigit() or m.group(2):
        raise IkfitError(
            f"expected 'Frames: <count>', got {lines[i].strip()!r}", path=source, line=i + 1
        )
    declared = int(m.group(1))
    i, m = _header_value(lines, i + 1, _FRAME_TIME, "Frame Time: <seconds>", source)
    if not _NUMBER.fullmatch(m.group(1)):
        raise IkfitError(
            f"expected 'Frame Time: <seconds>', got {lines[i].strip()!r}", path=source, line=i + 1
        )
    frame_time = float(m.group(1))
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise IkfitError(
            f"Frame Time must be positive seconds per frame, got {m.group(1)}",
            path=source,
            line=i + 1,
        )
    # The stream: what follows the frame time on its line, then every later line.
    stream = [(i, m.group(2))] + [(k, lines[k]) for k in range(i + 1, len(lines))]
    tokens: list[str] = []
    token_lines: list[int] = []
    for k, text in stream:
        if _NUMBER_LINE.fullmatch(text):
            words = text.split()
        else:
            words = [part for word in text.split() for part in _split_number(word, k + 1, source)]
        tokens += words
        token_lines += [k + 1] * len(words)
    values = np.array(tokens, dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        line = token_lines[bad[0]]
        raise IkfitError(f"value {tokens[bad[0]]} is out of range", path=source, line=line)
    last_line = token_lines[-1] if token_lines else i + 1
    if n_channels == 0:
        if values.size:
            raise IkfitError(
                "motion values present but the hierarchy declares no channels",
                path=source,
                line=token_lines[0],
            )
        return np.zeros((declared, 0)), frame_time
    if values.size % n_channels:
        got = values.size % n_channels
        raise IkfitError(
            f"truncated motion: the last row has {got} of {n_channels} channel values",
            path=source,
            line=last_line,
        )
    rows = values.size // n_channels
    if rows != declared:
        where = f"Frames: {declared} but {rows} rows of {n_channels} values follow"
        if abs(rows - declared) > 1 or rows == 0:
            raise IkfitError(f"{where}; expected {declared} rows", path=source, line=last_line)
        warnings.warn(
            f"{source}:{last_line}: {where}; using the {rows} rows present",
            IkfitWarning,
            stacklevel=3,
        )
    return values.reshape(rows, n_channels), frame_time


def _split_number(word: str, line: int, source: str) -> list[str]:
    """``"3.44-11.07"`` -> ``["3.44", "-11.07"]``; anything not made of numbers is an error."""
    parts = _SIGN_BOUNDARY.split(word)
    for part in parts:
        if not _NUMBER.fullmatch(part):
            if part.lower().lstrip("+-") in ("nan", "inf", "infinity"):
                raise IkfitError(
                    f"motion value {part!r}; expected finite numbers", path=source, line=line
                )
            raise IkfitError(
                f"expected a number in the motion data, got {word!r}", path=source, line=line
            )
    return parts


# -- writing --------------------------------------------------------------------------------------


def format_bvh(skeleton: Skeleton, motion, frame_time: float, *, precision: int = 6) -> str:
    """The BVH text for ``skeleton`` and ``motion`` (frames, channels): exactly what the skeleton
    declares (channel orders, End Site offsets, several roots), tab-indented, one frame a line,
    numbers with ``precision`` decimals (``-0`` printed as ``0``). Deterministic: the same input
    gives the same text. ``frame_time`` is printed with the fewest digits that read back exactly.

    End Sites are written as ``End Site`` whatever their name (BVH cannot name them); the reader
    names them ``"<parent> End"``.
    """
    motion = _check_motion(skeleton, motion)
    header = _format_header(skeleton, motion.shape[0], frame_time, precision)
    return header + _format_rows(motion, precision)


# Frames formatted at a time by write_bvh: the text of one block is held, never the whole file's.
WRITE_BLOCK_FRAMES = 4096


def write_bvh(
    path, skeleton: Skeleton, motion, frame_time: float, *, precision: int = 6, protect=()
) -> None:
    """Write :func:`format_bvh`'s text to ``path`` atomically (never over a ``protect`` path),
    streaming: the header, then the frames :data:`WRITE_BLOCK_FRAMES` at a time, into a
    temporary file renamed onto ``path`` at the end."""
    motion = _check_motion(skeleton, motion)
    header = _format_header(skeleton, motion.shape[0], frame_time, precision)
    with atomic_write(path, protect=protect) as f:
        f.write(header)
        for start in range(0, motion.shape[0], WRITE_BLOCK_FRAMES):
            block = np.asarray(motion[start : start + WRITE_BLOCK_FRAMES], dtype=np.float64)
            f.write(_format_rows(block, precision))


def _check_motion(skeleton: Skeleton, motion) -> np.ndarray:
    """The motion as an array of floats: float32 (a fit's own precision) stays float32, not a
    whole float64 copy of a long trial; each written block is formatted in float64."""
    motion = float_array(motion)
    if motion.ndim != 2 or motion.shape[1] != skeleton.n_channels:
        raise IkfitError(
            f"motion must be (frames, {skeleton.n_channels} channels), got {motion.shape}"
        )
    if not np.isfinite(motion).all():
        raise IkfitError("motion contains NaN or Inf; BVH holds finite numbers only")
    return motion


def _check_precision(precision) -> None:
    if isinstance(precision, bool) or not isinstance(precision, int | np.integer):
        raise IkfitError(f"precision must be an integer from 0 to 17, got {precision!r}")
    if not 0 <= precision <= 17:
        raise IkfitError(f"precision must be an integer from 0 to 17, got {precision!r}")


def _format_header(skeleton: Skeleton, n_frames: int, frame_time, precision: int) -> str:
    """HIERARCHY ... ``Frame Time:`` line, newline-terminated."""
    frame_time = float(frame_time)
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise IkfitError(f"frame time must be positive seconds per frame, got {frame_time}")
    _check_precision(precision)
    _check_writable(skeleton)

    fmt = f"%.{precision}f"
    zero, negative_zero = fmt % 0.0, "-" + fmt % 0.0

    def number(x: float) -> str:
        s = fmt % x
        return zero if s == negative_zero else s

    out = ["HIERARCHY"]
    children = [skeleton.children(i) for i in range(skeleton.n_nodes)]
    offsets = np.asarray(skeleton.offsets, dtype=np.float64)

    def node(i: int, depth: int) -> None:
        tab = "\t" * depth
        if skeleton.end_site[i]:
            out.append(f"{tab}End Site")
        else:
            out.append(f"{tab}{'ROOT' if skeleton.parents[i] < 0 else 'JOINT'} {skeleton.names[i]}")
        out.append(tab + "{")
        out.append(f"{tab}\tOFFSET {' '.join(number(v) for v in offsets[i])}")
        if not skeleton.end_site[i]:
            chans = skeleton.channels[i]
            out.append(f"{tab}\tCHANNELS {len(chans)}" + "".join(" " + c for c in chans))
        for child in children[i]:
            node(child, depth + 1)
        out.append(tab + "}")

    for root in (i for i, p in enumerate(skeleton.parents) if p < 0):
        node(root, 0)
    out.append("MOTION")
    out.append(f"Frames: {n_frames}")
    out.append(f"Frame Time: {np.format_float_positional(frame_time, unique=True, trim='-')}")
    return "\n".join(out) + "\n"


# A number that printed as minus zero ("-0", "-0.000"): a whole space-separated word.
_MINUS_ZERO = re.compile(r"(?<!\S)-(0(?:\.0*)?)(?!\S)")


def _format_rows(motion: np.ndarray, precision: int) -> str:
    """One line a frame, values space-separated with ``precision`` decimals, ``-0`` as ``0``."""
    if motion.shape[0] == 0:
        return ""
    line = " ".join([f"%.{precision}f"] * motion.shape[1]) if motion.shape[1] else ""
    text = "\n".join([line % tuple(row) for row in motion.tolist()]) + "\n"
    return _MINUS_ZERO.sub(r"\1", text)


def _check_writable(skeleton: Skeleton) -> None:
    """BVH stores the node order implicitly (depth-first pre-order) and names as bare text."""
    order: list[int] = []

    def visit(i: int) -> None:
        order.append(i)
        for child in skeleton.children(i):
            visit(child)

    for root in (i for i, p in enumerate(skeleton.parents) if p < 0):
        if skeleton.end_site[root]:
            raise IkfitError(
                f"End Site {skeleton.names[root]!r} has no parent; BVH cannot write it"
            )
        visit(root)
    if order != list(range(skeleton.n_nodes)):
        raise IkfitError(
            "skeleton nodes are not in depth-first pre-order, so BVH motion columns would not "
            "match; build it with make_skeleton or in file order"
        )
    for name, end in zip(skeleton.names, skeleton.end_site, strict=True):
        if end:
            continue
        if not name or name != name.strip() or re.search(r"[{}\r\n\x0b\x0c]", name):
            raise IkfitError(
                f"joint name {name!r} cannot be written to BVH: expected text without braces, "
                "line breaks or leading/trailing spaces"
            )
