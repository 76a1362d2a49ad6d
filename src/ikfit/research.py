"""The research API: fitting methods compared on trials (``compare``), synthetic trials with
known truth and their artefacts (``synth``, soft tissue, noise, gaps, swaps, misplaced markers),
and the seed paper's two problems measured on any motion. Names are imported on first use."""

from __future__ import annotations

from typing import TYPE_CHECKING

from ._lazy import attach, by_module

_EXPORTS = by_module({
    "._compare": (
        "METHODS", "Comparison", "Method", "Trial", "compare", "default_markers", "rows_to_csv",
        "rows_to_markdown", "synth",
    ),
    "._synth_artifacts": (
        "drop_gaps", "misplace_offsets", "soft_tissue_artifact", "swap_markers", "white_noise",
    ),
    "._metrics": (
        "LegReport", "RotationReport", "abnormal_rotations", "find_legs", "joint_positions",
        "joint_rotations", "leg_intersections",
    ),
})
__getattr__, __dir__, __all__ = attach(__name__, _EXPORTS)

if TYPE_CHECKING:  # what type checkers and IDEs see: the same names, imported eagerly
    from ._compare import METHODS as METHODS
    from ._compare import Comparison as Comparison
    from ._compare import Method as Method
    from ._compare import Trial as Trial
    from ._compare import compare as compare
    from ._compare import default_markers as default_markers
    from ._compare import rows_to_csv as rows_to_csv
    from ._compare import rows_to_markdown as rows_to_markdown
    from ._compare import synth as synth
    from ._metrics import LegReport as LegReport
    from ._metrics import RotationReport as RotationReport
    from ._metrics import abnormal_rotations as abnormal_rotations
    from ._metrics import find_legs as find_legs
    from ._metrics import joint_positions as joint_positions
    from ._metrics import joint_rotations as joint_rotations
    from ._metrics import leg_intersections as leg_intersections
    from ._synth_artifacts import drop_gaps as drop_gaps
    from ._synth_artifacts import misplace_offsets as misplace_offsets
    from ._synth_artifacts import soft_tissue_artifact as soft_tissue_artifact
    from ._synth_artifacts import swap_markers as swap_markers
    from ._synth_artifacts import white_noise as white_noise
