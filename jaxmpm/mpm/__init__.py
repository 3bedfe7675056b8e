"""The impact regime's numerics: the Material Point Method (MUSL after Chen & Brannon).

Particles and state, the grid and its shape functions, the transfers (the only scatters and
gathers), the MUSL/USF sequence written once (:mod:`jaxmpm.mpm._musl`), the :class:`MPM`
system and its step, derivative rules as objects, constitutive models, boundaries, body
forces and diagnostics.
"""

from . import constitutive as constitutive
from ._absorbing import Dashpots as Dashpots
from ._absorbing import dashpots as dashpots
from ._absorbing import face_points as face_points
from ._balance import balance_at as balance_at
from ._balance import rest_balance as rest_balance
from ._boundary import AbstractBoundary as AbstractBoundary
from ._boundary import BoxWalls as BoxWalls
from ._boundary import ReflectingSphere as ReflectingSphere
from ._boundary import SphericalSides as SphericalSides
from ._diagnostics import diagnostics as diagnostics
from ._diagnostics import internal_energy as internal_energy
from ._diagnostics import kinetic_energy as kinetic_energy
from ._diagnostics import momentum as momentum
from ._diagnostics import nodal_mass_momentum as nodal_mass_momentum
from ._diagnostics import strain_energy as strain_energy
from ._diagnostics import total_energy as total_energy
from ._diagnostics import total_mass as total_mass
from ._forces import AbstractBodyForce as AbstractBodyForce
from ._forces import PointMassGravity as PointMassGravity
from ._forces import RotatingFrame as RotatingFrame
from ._forces import UniformBodyForce as UniformBodyForce
from ._forces import kdk as kdk
from ._grid import Grid as Grid
from ._model import MASS_CUTOFF_FRACTION as MASS_CUTOFF_FRACTION
from ._model import MPM as MPM
from ._model import SCHEMES as SCHEMES
from ._model import mpm_model as mpm_model
from ._model import stable_dt as stable_dt
from ._model import step as step
from ._musl import MAX_COURANT as MAX_COURANT
from ._musl import signal_speed as signal_speed
from ._parallel import over_devices as over_devices
from ._parallel import over_slabs as over_slabs
from ._parallel import slab_trajectory as slab_trajectory
from ._reference import AbstractReference as AbstractReference
from ._reference import ColumnReference as ColumnReference
from ._reference import RadialReference as RadialReference
from ._seeding import ball as ball
from ._seeding import box as box
from ._seeding import lattice as lattice
from ._seeding import ring_volumes as ring_volumes
from ._shape import Stencil as Stencil
from ._shape import block_order as block_order
from ._shape import hessian_apply as hessian_apply
from ._shape import stencil as stencil
from ._shape import stencil_hessian as stencil_hessian
from ._shape import stencil_hessian_pairs as stencil_hessian_pairs
from ._shape import stencil_offsets as stencil_offsets
from ._slabs import balanced_edges as balanced_edges
from ._state import Particles as Particles
from ._state import State as State
from ._state import concatenate as concatenate
from ._state import init_state as init_state
from ._state import particles as particles
from ._transfer import g2p as g2p
from ._transfer import p2g as p2g
from .constitutive import AbstractConstitutiveModel as AbstractConstitutiveModel
from .constitutive import AbstractEOS as AbstractEOS
from .constitutive import ArtificialViscosity as ArtificialViscosity
from .constitutive import DruckerPrager as DruckerPrager
from .constitutive import ElasticPlastic as ElasticPlastic
from .constitutive import Hydrodynamic as Hydrodynamic
from .constitutive import IdealGas as IdealGas
from .constitutive import LinearElastic as LinearElastic
from .rules import AbstractRule as AbstractRule
from .rules import Autodiff as Autodiff
from .rules import FusedAdjoint as FusedAdjoint
from .rules import FusedForward as FusedForward
