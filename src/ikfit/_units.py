"""Length units and lab axes: the conversions every reader, writer and the fit share.

Lengths: ``mm``, ``cm``, ``m`` and ``in``. Axes: the BVH world is Y up; lab data is often Z up
(C3D, most CSV exports). ``up_rotation(up)`` maps lab coordinates to Y-up coordinates by a
proper rotation (right-handed frames stay right-handed):

- ``up = "y"``: identity.
- ``up = "z"``: (x, y, z) -> (x, z, -y), a +90 deg turn about X (lab Z becomes Y, lab Y becomes -Z;
  a subject walking along lab +Y then walks along BVH -Z).
- ``up = "x"``: (x, y, z) -> (-y, x, z), a +90 deg turn about Z (lab X becomes Y).
"""

from __future__ import annotations

import numpy as np

from ._errors import IkfitError

METRES_PER_UNIT = {"mm": 1e-3, "cm": 1e-2, "m": 1.0, "in": 0.0254}
UNIT_ALIASES = {
    "mm": "mm",
    "millimeter": "mm",
    "millimeters": "mm",
    "millimetre": "mm",
    "millimetres": "mm",
    "cm": "cm",
    "centimeter": "cm",
    "centimeters": "cm",
    "centimetre": "cm",
    "centimetres": "cm",
    "m": "m",
    "meter": "m",
    "meters": "m",
    "metre": "m",
    "metres": "m",
    "in": "in",
    "inch": "in",
    "inches": "in",
}


def normalize_unit(unit: str, *, path: object = None, field: str = "unit") -> str:
    """``'Millimeters'`` -> ``'mm'``; raises IkfitError naming the field for anything else."""
    key = str(unit).strip().lower()
    if key not in UNIT_ALIASES:
        raise IkfitError(
            f"{field}: unknown length unit {unit!r}; expected one of mm, cm, m, in", path=path
        )
    return UNIT_ALIASES[key]


def unit_scale(from_unit: str, to_unit: str) -> float:
    """Factor that converts a length in ``from_unit`` to ``to_unit``."""
    return METRES_PER_UNIT[normalize_unit(from_unit)] / METRES_PER_UNIT[normalize_unit(to_unit)]


_UP_ROTATIONS = {
    "y": np.eye(3),
    "z": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),
    "x": np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
}


def up_rotation(up: str) -> np.ndarray:
    """3x3 rotation taking lab coordinates with ``up`` as vertical to Y-up coordinates."""
    key = str(up).strip().lower()
    if key not in _UP_ROTATIONS:
        raise IkfitError(f"up axis {up!r}: expected x, y or z")
    return _UP_ROTATIONS[key]
