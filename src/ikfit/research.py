"""The research API: fitting methods compared on trials (``compare``), synthetic trials with
known truth and their artefacts (``synth``, soft tissue, noise, gaps, swaps, misplaced markers),
and the seed paper's two problems measured on any motion. Names are imported on first use."""

from __future__ import annotations

from typing import TYPE_CHECKING

from ._lazy import attach

_EXPORTS = {
    "METHODS": "._compare",
    "Comparison": "._compare",
    "Method": "._compare",
    "Trial": "._compare",
    "compare": "._compare",
    "default_markers": "._compare",
    "rows_to_csv": "._compare",
    "rows_to_markdown": "._compare",
    "synth": "._compare",
    "drop_gaps": "._synth_artifacts",
    "misplace_offsets": "._synth_artifacts",
    "soft_tissue_artifact": "._synth_artifacts",
    "swap_markers": "._synth_artifacts",
    "white_noise": "._synth_artifacts",
    "LegReport": "._metrics",
    "RotationReport": "._metrics",
    "abnormal_rotations": "._metrics",
    "find_legs": "._metrics",
    "joint_positions": "._metrics",
    "joint_rotations": "._metrics",
    "leg_intersections": "._metrics",
}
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
