"""read -> prepare -> (calibrate) -> fit -> judge -> write, as one function the CLI and scripts
share (``run``), one stage a module:

- ``inputs``: the config resolved or chosen, the file read, ``prepare`` (``Prepared``);
- ``calibration``: the subject's model identified from the trial or a static trial;
- ``methods``: ``fit_prepared``, the prepared capture fitted by a method (``FitResult``);
- ``diagnostics``: the verdict (``fit_problems``), what to look at although the fit stands
  (``fit_checks``) and the paper's two problems;
- ``outputs``: the BVH and the other files a run writes;
- ``runner``: ``run``, ``RunOptions`` (what ``ikfit run`` and ``ikfit batch`` share), ``RunResult``;
- ``summary``: the end-of-run text.

Data flows one way: file -> MarkerData -> (markers of the config, in the skeleton's unit and
Y-up axes) -> fit (analytic, least squares or OpenSim) -> FitResult -> BVH (written atomically).
The names below are the pipeline's face; each lives in the module named.
"""

from .calibration import calibrate_file, calibrated, calibrates_by_default, self_calibrated
from .diagnostics import (
    IMPLAUSIBLE_RMS_MM,
    fit_checks,
    fit_problems,
    marker_scale,
    measure_problems,
    plausibility_warning,
)
from .inputs import Prepared, choose_config, prepare, read_input, resolve_config
from .methods import OPENSIM_TOL_MM, analytic_applies, fit_prepared
from .outputs import write_extras, write_result_bvh, write_text
from .runner import RunOptions, RunResult, run
from .summary import format_summary, quality_lines

__all__ = [
    "IMPLAUSIBLE_RMS_MM",
    "OPENSIM_TOL_MM",
    "Prepared",
    "RunOptions",
    "RunResult",
    "analytic_applies",
    "calibrate_file",
    "calibrated",
    "calibrates_by_default",
    "choose_config",
    "fit_checks",
    "fit_prepared",
    "fit_problems",
    "format_summary",
    "marker_scale",
    "measure_problems",
    "plausibility_warning",
    "prepare",
    "quality_lines",
    "read_input",
    "resolve_config",
    "run",
    "self_calibrated",
    "write_extras",
    "write_result_bvh",
    "write_text",
]
