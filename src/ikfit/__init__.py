"""ikfit: optical motion-capture markers to BVH joint angles.

A differentiable forward-kinematics model of a BVH skeleton (JAX), fitted per frame by least
squares (optimistix) inside one jitted ``lax.scan``; the seed paper's analytic solver as a
baseline. The public API is flat: ``ikfit.read_bvh``, ``ikfit.fit``, ``ikfit.run`` ...

Names are imported on first use (PEP 562), so ``import ikfit`` and the commands that fit nothing
(``ikfit --help``, ``inspect``) import no JAX; a name's module is listed in ``_EXPORTS``.
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING

from ._lazy import attach

_EXPORTS = {
    "TrialRow": "._batch",
    "batch": "._batch",
    "enable_compilation_cache": "._cache",
    "METHODS": "._compare",
    "Comparison": "._compare",
    "Method": "._compare",
    "Trial": "._compare",
    "compare": "._compare",
    "rows_to_csv": "._compare",
    "rows_to_markdown": "._compare",
    "synth": "._compare",
    "Config": "._config",
    "load_config": "._config",
    "preset_config": "._config",
    "preset_names": "._config",
    "demo_markers": "._demo",
    "IkfitError": "._errors",
    "IkfitWarning": "._errors",
    "format_inspection": "._inspect",
    "marker_summary": "._inspect",
    "MarkerModel": "._kinematics",
    "Pose": "._kinematics",
    "forward_kinematics": "._kinematics",
    "marker_jacobian": "._kinematics",
    "marker_positions": "._kinematics",
    "model_markers": "._kinematics",
    "Marker": "._markers",
    "MarkerData": "._markers",
    "RunOptions": "._pipeline",
    "RunResult": "._pipeline",
    "format_summary": "._pipeline",
    "prepare": "._pipeline",
    "run": "._pipeline",
    "preset_skeleton": "._presets",
    "plot_methods": "._render",
    "Skeleton": "._skeleton",
    "make_skeleton": "._skeleton",
    "Bvh": ".io._bvh",
    "format_bvh": ".io._bvh",
    "parse_bvh": ".io._bvh",
    "read_bvh": ".io._bvh",
    "write_bvh": ".io._bvh",
    "read_c3d": ".io._c3d",
    "read_csv": ".io._csv",
    "write_csv": ".io._csv",
    "detect_format": ".io._detect",
    "read_markers": ".io._detect",
    "read_motive_csv": ".io._optitrack",
    "read_qtm_tsv": ".io._qualisys",
    "read_trc": ".io._trc",
    "write_trc": ".io._trc",
    "read_vicon_csv": ".io._vicon_csv",
    "PAPER_MARKERS": "._fit.analytic",
    "AnalyticResult": "._fit.analytic",
    "solve_analytic": "._fit.analytic",
    "fit_many": "._fit.driver",
    "FitResult": "._fit.result",
    "fit": "._fit.driver",
    "NormalLevenbergMarquardt": "._fit.normal_lm",
    "SolverOptions": "._fit.options",
}
# public sub-namespaces, imported on first use too: ikfit.io (readers and writers), ikfit.research
# (compare, synthetic trials, the paper's metrics), ikfit.viz (pictures, viewer, report)
__getattr__, __dir__, __all__ = attach(__name__, _EXPORTS, ("io", "research", "viz"))


if TYPE_CHECKING:  # what type checkers and IDEs see: the same names, imported eagerly
    from ._batch import TrialRow as TrialRow
    from ._batch import batch as batch
    from ._cache import enable_compilation_cache as enable_compilation_cache
    from ._compare import METHODS as METHODS
    from ._compare import Comparison as Comparison
    from ._compare import Method as Method
    from ._compare import Trial as Trial
    from ._compare import compare as compare
    from ._compare import rows_to_csv as rows_to_csv
    from ._compare import rows_to_markdown as rows_to_markdown
    from ._compare import synth as synth
    from ._config import Config as Config
    from ._config import load_config as load_config
    from ._config import preset_config as preset_config
    from ._config import preset_names as preset_names
    from ._demo import demo_markers as demo_markers
    from ._errors import IkfitError as IkfitError
    from ._errors import IkfitWarning as IkfitWarning
    from ._fit.analytic import PAPER_MARKERS as PAPER_MARKERS
    from ._fit.analytic import AnalyticResult as AnalyticResult
    from ._fit.analytic import solve_analytic as solve_analytic
    from ._fit.driver import fit as fit
    from ._fit.driver import fit_many as fit_many
    from ._fit.normal_lm import NormalLevenbergMarquardt as NormalLevenbergMarquardt
    from ._fit.options import SolverOptions as SolverOptions
    from ._fit.result import FitResult as FitResult
    from ._inspect import format_inspection as format_inspection
    from ._inspect import marker_summary as marker_summary
    from ._kinematics import MarkerModel as MarkerModel
    from ._kinematics import Pose as Pose
    from ._kinematics import forward_kinematics as forward_kinematics
    from ._kinematics import marker_jacobian as marker_jacobian
    from ._kinematics import marker_positions as marker_positions
    from ._kinematics import model_markers as model_markers
    from ._markers import Marker as Marker
    from ._markers import MarkerData as MarkerData
    from ._pipeline import RunOptions as RunOptions
    from ._pipeline import RunResult as RunResult
    from ._pipeline import format_summary as format_summary
    from ._pipeline import prepare as prepare
    from ._pipeline import run as run
    from ._presets import preset_skeleton as preset_skeleton
    from ._render import plot_methods as plot_methods
    from ._skeleton import Skeleton as Skeleton
    from ._skeleton import make_skeleton as make_skeleton
    from .io._bvh import Bvh as Bvh
    from .io._bvh import format_bvh as format_bvh
    from .io._bvh import parse_bvh as parse_bvh
    from .io._bvh import read_bvh as read_bvh
    from .io._bvh import write_bvh as write_bvh
    from .io._c3d import read_c3d as read_c3d
    from .io._csv import read_csv as read_csv
    from .io._csv import write_csv as write_csv
    from .io._detect import detect_format as detect_format
    from .io._detect import read_markers as read_markers
    from .io._optitrack import read_motive_csv as read_motive_csv
    from .io._qualisys import read_qtm_tsv as read_qtm_tsv
    from .io._trc import read_trc as read_trc
    from .io._trc import write_trc as write_trc
    from .io._vicon_csv import read_vicon_csv as read_vicon_csv

try:
    __version__ = version("ikfit")
except PackageNotFoundError:  # running from a source tree without installing
    __version__ = "0.0.0"
