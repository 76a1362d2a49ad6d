"""ikfit: optical motion-capture markers to BVH joint angles.

A differentiable forward-kinematics model of a BVH skeleton (JAX), fitted per frame by least
squares (optimistix) inside one jitted ``lax.scan``; the seed paper's analytic solver as a
baseline. The public API is flat: ``ikfit.read_bvh``, ``ikfit.fit``, ``ikfit.run`` ...
"""

from importlib.metadata import PackageNotFoundError, version

from ._errors import IkfitError as IkfitError
from ._errors import IkfitWarning as IkfitWarning
from ._kinematics import MarkerModel as MarkerModel
from ._kinematics import Pose as Pose
from ._kinematics import forward_kinematics as forward_kinematics
from ._kinematics import marker_jacobian as marker_jacobian
from ._kinematics import marker_positions as marker_positions
from ._kinematics import model_markers as model_markers
from ._markers import Marker as Marker
from ._markers import MarkerData as MarkerData
from ._presets import preset_skeleton as preset_skeleton
from ._skeleton import Skeleton as Skeleton
from ._skeleton import make_skeleton as make_skeleton

try:
    __version__ = version("ikfit")
except PackageNotFoundError:  # running from a source tree without installing
    __version__ = "0.0.0"
