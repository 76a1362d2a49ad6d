"""The skeleton as data: a BVH hierarchy flattened into arrays in topological order.

Conventions (used everywhere in ikfit):

- Nodes are the BVH joints and End Sites, in file order (a depth-first pre-order, so every parent
  comes before its children). ``parents[i]`` is the parent's index, ``-1`` for a root; several
  roots are allowed. An End Site is named ``"<parent> End"`` and has no channels.
- ``offsets[i]`` is the node's OFFSET in its parent's frame, in ``unit`` (mm, cm, m or in).
- ``channels[i]`` are the BVH channel names of node i in file order; a frame of motion is the
  concatenation of every node's channel values in node order (``channel_start[i]`` is where node
  i's values begin). Rotation channels are degrees; position channels are in ``unit``.
- The local transform of node i is ``T(t) @ R`` where ``t`` is the OFFSET, or, for a node with
  position channels, the position channel values (they replace the OFFSET, as Blender's importer
  reads them), and ``R`` is the product of the rotation channels' matrices in the order listed
  (``Zrotation Xrotation Yrotation`` means ``R = Rz @ Rx @ Ry``: intrinsic rotations, the first
  listed is outermost). Frames are right-handed, Y up.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from ._errors import IkfitError

ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
CHANNEL_NAMES = POSITION_CHANNELS + ROTATION_CHANNELS
END_SUFFIX = " End"


def channel_axis(name: str) -> int:
    """0, 1 or 2 for the X, Y or Z channel ``name``."""
    return "XYZ".index(name[0])


def is_rotation(name: str) -> bool:
    return name.endswith("rotation")


def hinge_problem(skeleton: Skeleton, joint: str) -> str | None:
    """Why ``joint`` cannot be held to one axis (``SolverOptions.hinge``), or None: a hinge
    turns a joint of three rotation channels against its parent."""
    if joint not in skeleton.names:
        return f"the skeleton has no joint {joint!r}"
    node = skeleton.index(joint)
    if skeleton.parents[node] < 0:
        return f"{joint!r} is the root (a hinge turns a joint against its parent)"
    n_rot = sum(is_rotation(c) for c in skeleton.channels[node])
    if n_rot != 3:
        return f"{joint!r} has {n_rot} rotation channels (a hinge holds a joint of 3)"
    return None


@dataclasses.dataclass(frozen=True, eq=False)
class Skeleton:
    """A BVH hierarchy as flat arrays; see the module docstring for the conventions.

    A JAX pytree (registered by ``ikfit._kinematics``, which every fitting path imports, so that
    reading files and configs imports no JAX): ``offsets`` is the only array leaf (so subject
    scaling can trace through it); names, parents, channel orders and the unit are static
    metadata (:data:`STATIC_FIELDS`).
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    channels: tuple[tuple[str, ...], ...]
    end_site: tuple[bool, ...]
    offsets: np.ndarray
    unit: str = "cm"

    def __post_init__(self):
        n = len(self.names)
        if not (len(self.parents) == len(self.channels) == len(self.end_site) == n):
            raise IkfitError("skeleton: names, parents, channels and end_site differ in length")
        if np.shape(self.offsets) != (n, 3):
            raise IkfitError(f"skeleton: offsets must have shape ({n}, 3)")
        if len(set(self.names)) != n:
            dup = sorted({x for x in self.names if self.names.count(x) > 1})
            raise IkfitError(f"skeleton: duplicate joint names {dup}")
        for i, p in enumerate(self.parents):
            if not -1 <= p < i:
                raise IkfitError(f"skeleton: joint {self.names[i]!r} is not in topological order")
            if p >= 0 and self.end_site[p]:
                raise IkfitError(f"skeleton: End Site {self.names[p]!r} cannot have children")
        for name, chans in zip(self.names, self.channels, strict=True):
            bad = [c for c in chans if c not in CHANNEL_NAMES]
            if bad or len(set(chans)) != len(chans):
                raise IkfitError(f"skeleton: joint {name!r} has bad channels {list(chans)}")

    # -- derived layout (cheap; computed from static metadata) --------------------------------

    @property
    def n_nodes(self) -> int:
        return len(self.names)

    @property
    def n_channels(self) -> int:
        return sum(len(c) for c in self.channels)

    @property
    def channel_start(self) -> np.ndarray:
        """Index into a frame vector where each node's channel values begin."""
        return np.concatenate([[0], np.cumsum([len(c) for c in self.channels])])[:-1]

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Names of the joints (End Sites left out)."""
        return tuple(n for n, e in zip(self.names, self.end_site, strict=True) if not e)

    def channel_labels(self) -> list[tuple[str, str]]:
        """(joint name, channel name) for every entry of a frame vector, in order."""
        return [(n, c) for n, chans in zip(self.names, self.channels, strict=True) for c in chans]

    def joint_rotation_columns(self) -> list[int]:
        """The entries of a frame vector that turn one segment against its parent: every
        rotation channel but the roots' (the roots' place the body in the room; the rest are
        the joint angles)."""
        root = {self.names[k] for k, p in enumerate(self.parents) if p < 0}
        return [c for c, (j, ch) in enumerate(self.channel_labels())
                if j not in root and ch.endswith("rotation")]  # fmt: skip

    def channel_index(self, joint: str, channel: str) -> int:
        i = self.index(joint)
        if channel not in self.channels[i]:
            raise IkfitError(f"joint {joint!r} has no channel {channel!r}")
        return int(self.channel_start[i]) + self.channels[i].index(channel)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise IkfitError(f"skeleton has no joint {name!r}") from None

    def children(self, i: int) -> list[int]:
        return [j for j, p in enumerate(self.parents) if p == i]

    def ancestors(self, i: int) -> list[int]:
        """Indices from node i up to its root, i included."""
        out = []
        while i >= 0:
            out.append(i)
            i = self.parents[i]
        return out

    def descendant_matrix(self) -> np.ndarray:
        """``D[a, b]`` is True when node b is node a or lies below it."""
        n = self.n_nodes
        d = np.eye(n, dtype=bool)
        for b in range(n):
            for a in self.ancestors(b):
                d[a, b] = True
        return d

    def rest_positions(self) -> np.ndarray:
        """World positions of every node with all channels zero and OFFSETs as translations."""
        pos = np.zeros((self.n_nodes, 3))
        for i, p in enumerate(self.parents):
            pos[i] = self.offsets[i] + (pos[p] if p >= 0 else 0.0)
        return pos

    def height(self) -> float:
        """Vertical (Y) extent of the rest pose: the figure's height, in ``unit``."""
        y = self.rest_positions()[:, 1]
        return float(y.max() - y.min())

    def with_offsets(self, offsets: np.ndarray) -> Skeleton:
        return Skeleton(
            self.names,
            self.parents,
            self.channels,
            self.end_site,
            np.asarray(offsets, dtype=float),
            self.unit,
        )

    def zero_frame(self) -> np.ndarray:
        """A frame vector with every channel zero except position channels, set to the OFFSET."""
        q = np.zeros(self.n_channels)
        for i, chans in enumerate(self.channels):
            for k, c in enumerate(chans):
                if not is_rotation(c):
                    q[self.channel_start[i] + k] = self.offsets[i][channel_axis(c)]
        return q


STATIC_FIELDS = ("names", "parents", "channels", "end_site", "unit")


def make_skeleton(
    joints: Sequence[tuple[str, str | None, Sequence[float], Sequence[str]]],
    *,
    unit: str = "cm",
    end_sites: dict[str, Sequence[float]] | None = None,
) -> Skeleton:
    """Build a Skeleton from ``(name, parent name or None, offset, channels)`` rows, parents
    first; ``end_sites`` maps a joint name to its End Site offset. The End Site follows its
    joint's other children in the node order, as BVH writes it."""
    end_sites = dict(end_sites or {})
    rows = [(n, p, tuple(map(float, o)), tuple(c), False) for n, p, o, c in joints]
    # Emit in depth-first order so the flat order matches what the BVH writer prints.
    by_parent: dict[str | None, list] = {}
    for r in rows:
        by_parent.setdefault(r[1], []).append(r)
    names, parents, chans, ends, offs = [], [], [], [], []

    def visit(row, parent_index):
        names.append(row[0])
        parents.append(parent_index)
        chans.append(row[3])
        ends.append(False)
        offs.append(row[2])
        me = len(names) - 1
        for child in by_parent.get(row[0], []):
            visit(child, me)
        if row[0] in end_sites:
            names.append(row[0] + END_SUFFIX)
            parents.append(me)
            chans.append(())
            ends.append(True)
            offs.append(tuple(map(float, end_sites[row[0]])))

    for root in by_parent.get(None, []):
        visit(root, -1)
    if len(names) != len(rows) + len(end_sites):
        raise IkfitError("make_skeleton: some joints have a parent that is not listed")
    return Skeleton(
        tuple(names), tuple(parents), tuple(chans), tuple(ends), np.array(offs, dtype=float), unit
    )
