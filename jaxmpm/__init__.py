"""jaxmpm: a differentiable simulator of grazing asteroid impacts, in JAX.

Importing jaxmpm enables ``jax_enable_x64`` so that float64 is available for gradient
checks and orbits; MPM runs choose their dtype explicitly (float32 for speed).
"""

from importlib.metadata import PackageNotFoundError, version

import jax

jax.config.update("jax_enable_x64", True)

from . import approach as approach  # noqa: E402
from . import boundary as boundary  # noqa: E402
from . import capture as capture  # noqa: E402
from . import constants as constants  # noqa: E402
from . import gravity as gravity  # noqa: E402
from . import grazing as grazing  # noqa: E402
from . import grid as grid  # noqa: E402
from . import materials as materials  # noqa: E402
from . import orbits as orbits  # noqa: E402
from .boundary import BoxWalls as BoxWalls  # noqa: E402
from .boundary import ReflectingSphere as ReflectingSphere  # noqa: E402
from .errors import ConfigError as ConfigError  # noqa: E402
from .forces import PointMassGravity as PointMassGravity  # noqa: E402
from .forces import UniformBodyForce as UniformBodyForce  # noqa: E402
from .grazing import GrazingConfig as GrazingConfig  # noqa: E402
from .grazing import ImpactParams as ImpactParams  # noqa: E402
from .grazing import impact_params as impact_params  # noqa: E402
from .grazing import simulate as simulate  # noqa: E402
from .grid import Grid as Grid  # noqa: E402
from .loop import repeated as repeated  # noqa: E402
from .loop import trajectory as trajectory  # noqa: E402
from .materials import LinearElastic as LinearElastic  # noqa: E402
from .mpm import MPM as MPM  # noqa: E402
from .mpm import diagnostics as diagnostics  # noqa: E402
from .mpm import mpm_model as mpm_model  # noqa: E402
from .mpm import stable_dt as stable_dt  # noqa: E402
from .mpm import step as step  # noqa: E402
from .state import Particles as Particles  # noqa: E402
from .state import State as State  # noqa: E402
from .state import init_state as init_state  # noqa: E402
from .state import particles as particles  # noqa: E402

try:
    __version__ = version("jaxmpm")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0"
