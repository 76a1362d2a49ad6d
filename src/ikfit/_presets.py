"""Built-in skeletons.

``paper``: the Poser-style biped of the seed paper's Figure 2 (Fukudome et al., ~2003). Root
``Hip`` with ``Xposition Yposition Zposition Xrotation Zrotation Yrotation``; every other joint
``Xrotation Zrotation Yrotation`` as in the figure. The offsets of ``Chest``, ``Left/Right Collar``
and ``Left/Right Thigh`` are the figure's own; the rest are adult human proportions at the same
scale. Unit: inches (Poser's BVH unit). Read so, the figure's own trunk and pelvis offsets fit a
175 cm adult (shoulders 54 in above the floor, hip joints 9 in apart), and the whole figure
stands 69 in tall with the Hip 40.6 in above the floor. (The paper's Figure 4 prints a Hip
``Yposition`` of 53.71: its subject's data after its own scaling k, not this rest pose.)
The figure faces +Z, its left is +X, Y is up; the rest pose is a T-pose (arms along +-X).
"""

from __future__ import annotations

from ._errors import IkfitError
from ._skeleton import POSITION_CHANNELS, Skeleton, make_skeleton

XZY = ("Xrotation", "Zrotation", "Yrotation")
ROOT = POSITION_CHANNELS + XZY


def paper_skeleton() -> Skeleton:
    rows = [
        ("Hip", None, (0.0, 0.0, 0.0), ROOT),
        ("Abdomen", "Hip", (0.0, 0.0, 0.0), XZY),
        ("Chest", "Abdomen", (0.0, 5.018152, -1.882228), XZY),
        ("Neck", "Chest", (0.0, 11.4, 0.3), XZY),
        ("Head", "Neck", (0.0, 3.6, 0.5), XZY),
    ]
    ends = {"Head": (0.0, 8.2, 0.0)}
    for side, s in (("Left", 1.0), ("Right", -1.0)):
        rows += [
            (f"{side} Collar", "Chest", (s * 0.599237, 8.316447, 0.784897), XZY),
            (f"{side} Shoulder", f"{side} Collar", (s * 6.2, 0.0, -0.4), XZY),
            (f"{side} Forearm", f"{side} Shoulder", (s * 11.6, 0.0, 0.0), XZY),
            (f"{side} Hand", f"{side} Forearm", (s * 10.2, 0.0, 0.0), XZY),
            (f"{side} Thigh", "Hip", (s * 4.500466, -6.400484, -1.832696), XZY),
            (f"{side} Shin", f"{side} Thigh", (0.0, -16.6, 0.3), XZY),
            (f"{side} Foot", f"{side} Shin", (0.0, -15.9, -0.5), XZY),
            (f"{side} Toe", f"{side} Foot", (0.0, -2.2, 5.4), XZY),
        ]
        ends[f"{side} Hand"] = (s * 7.2, 0.0, 0.0)
        ends[f"{side} Toe"] = (0.0, -0.4, 2.2)
    # Order the rows as Figure 2 does: trunk and arms under Abdomen first, then the legs.
    order = ["Hip", "Abdomen", "Chest", "Neck", "Head"]
    for side in ("Left", "Right"):
        order += [f"{side} {j}" for j in ("Collar", "Shoulder", "Forearm", "Hand")]
    for side in ("Left", "Right"):
        order += [f"{side} {j}" for j in ("Thigh", "Shin", "Foot", "Toe")]
    by_name = {r[0]: r for r in rows}
    return make_skeleton([by_name[n] for n in order], unit="in", end_sites=ends)


PRESETS = {"paper": paper_skeleton}


def preset_skeleton(name: str) -> Skeleton:
    """A built-in skeleton by name (``paper``)."""
    try:
        return PRESETS[name]()
    except KeyError:
        raise IkfitError(f"unknown skeleton preset {name!r}; known: {', '.join(PRESETS)}") from None
