"""jaxmpm: a differentiable simulator of grazing asteroid impacts, in JAX.

Importing jaxmpm changes no global setting.  The MPM phase runs in the dtype its
configuration names (float32 by default); the approach, the orbits and the free flights
need float64: switch it on with ``jax.config.update("jax_enable_x64", True)`` before
using them (the ``jaxmpm`` command does).

Subpackages: :mod:`jaxmpm.mpm` (the impact regime's numerics), :mod:`jaxmpm.gravity`
(approach, free flight, orbits, capture), :mod:`jaxmpm.impact` (the coupling),
:mod:`jaxmpm.outcome` (trench, ejecta), :mod:`jaxmpm.io`, :mod:`jaxmpm.scenarios`,
:mod:`jaxmpm.plot`.
"""

from importlib.metadata import PackageNotFoundError, version

from . import constants as constants
from . import gravity as gravity
from . import impact as impact
from . import mpm as mpm
from . import outcome as outcome
from .errors import ConfigError as ConfigError
from .gravity import ImpactParams as ImpactParams
from .gravity import capture as capture
from .gravity import impact_params as impact_params
from .gravity import orbits as orbits
from .impact import Discretisation as Discretisation
from .impact import FlightConfig as FlightConfig
from .impact import GrazingConfig as GrazingConfig
from .impact import Properties as Properties
from .impact import Site as Site
from .impact import properties as properties
from .loops import repeated as repeated
from .loops import trajectory as trajectory
from .mpm import MPM as MPM
from .mpm import BoxWalls as BoxWalls
from .mpm import Grid as Grid
from .mpm import LinearElastic as LinearElastic
from .mpm import Particles as Particles
from .mpm import PointMassGravity as PointMassGravity
from .mpm import ReflectingSphere as ReflectingSphere
from .mpm import State as State
from .mpm import UniformBodyForce as UniformBodyForce
from .mpm import diagnostics as diagnostics
from .mpm import init_state as init_state
from .mpm import mpm_model as mpm_model
from .mpm import particles as particles
from .mpm import stable_dt as stable_dt
from .mpm import step as step
from .outcome import Control as Control
from .outcome import control_run as control_run
from .simulate import AbstractMode as AbstractMode
from .simulate import ForwardMode as ForwardMode
from .simulate import Outcome as Outcome
from .simulate import ReverseMode as ReverseMode
from .simulate import simulate as simulate

try:
    __version__ = version("jaxmpm")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0"
