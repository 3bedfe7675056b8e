"""The MPM system (grid, constitutive model, body force, boundaries, time step, scheme and
derivative rule), its builder and its step.  The step itself is written once, in
:mod:`jaxmpm.mpm._musl`.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..errors import ConfigError, require
from ._blocks import count_blocks
from ._boundary import AbstractBoundary
from ._forces import AbstractBodyForce, UniformBodyForce
from ._grid import Grid
from ._musl import MAX_COURANT, signal_speed
from ._reference import AbstractReference
from ._state import Particles, State
from .constitutive import AbstractConstitutiveModel, DruckerPrager, ElasticPlastic
from .rules import AbstractRule, Autodiff, FusedAdjoint

SCHEMES = ("musl", "usf")
#: Default nodal-mass cutoff, as a fraction of the smallest particle mass.
MASS_CUTOFF_FRACTION = 1e-9


class MPM(eqx.Module):
    """The system: grid, materials, body force, boundaries, time step and scheme.

    Physical parameters (material constants, body force, sphere geometry) are array leaves,
    so ``eqx.partition(model, eqx.is_inexact_array)`` gives what can be fitted or batched;
    the discretisation (grid, ``dt``, scheme) is static.
    """

    grid: Grid
    materials: AbstractConstitutiveModel
    body_force: AbstractBodyForce
    boundaries: tuple[AbstractBoundary, ...]
    dt: float = eqx.field(static=True)
    mass_cutoff: float = eqx.field(static=True)
    scheme: str = eqx.field(static=True, default="musl")
    checks: bool = eqx.field(static=True, default=True)
    #: how the step is differentiated: :class:`~jaxmpm.mpm.Autodiff` (JAX's own; forward
    #: and reverse mode), :class:`~jaxmpm.mpm.FusedForward` (tangents as extra channels of
    #: the transfers; forward mode only, for ``jacfwd`` over a few parameters) or
    #: :class:`~jaxmpm.mpm.FusedAdjoint` (a hand-written adjoint that stores only the
    #: step's input; reverse mode only, for ``grad``)
    rule: AbstractRule = Autodiff()
    #: a hydrostatic reference state (:class:`~jaxmpm.mpm.ColumnReference`,
    #: :class:`~jaxmpm.mpm.RadialReference`) whose balance with the body force the force
    #: assembly takes exactly (:mod:`jaxmpm.mpm._reference`); None for the plain assembly
    reference: AbstractReference | None = None
    #: the nodal acceleration that holds a resting state in the discrete balance
    #: (:func:`~jaxmpm.mpm.rest_balance`, on the dense box's nodes), added to the body
    #: force at every node (:mod:`jaxmpm.mpm._balance`); None for none
    balance: Float[Array, "nodes dim"] | None = None

    def __check_init__(self):
        require(self.scheme in SCHEMES, "scheme", self.scheme, f"one of {SCHEMES}")
        require(
            isinstance(self.rule, AbstractRule),
            "rule",
            self.rule,
            "a jaxmpm.mpm rule object: Autodiff(), FusedForward() or FusedAdjoint()",
        )
        self.rule.check(self.scheme)
        require(
            not (self.grid.axisymmetric and isinstance(self.rule, FusedAdjoint)),
            "rule",
            self.rule,
            "Autodiff() or FusedForward() on an axisymmetric grid (the fused adjoint is "
            "written for Cartesian grids)",
        )
        require(
            self.reference is None or isinstance(self.reference, AbstractReference),
            "reference",
            self.reference,
            "None or a jaxmpm.mpm reference object: ColumnReference(...), RadialReference(...)",
        )
        require(
            self.reference is None or not self.grid.block,
            "reference",
            self.reference,
            "None on a block-sparse grid (the well-balanced assembly reads the dense box's "
            "columns; use grid.dense())",
        )
        if self.balance is not None:
            nodes = int(np.prod(self.grid.shape))
            require(
                tuple(self.balance.shape) == (nodes, self.grid.dim),
                "balance",
                f"shape {tuple(self.balance.shape)}",
                f"({nodes}, {self.grid.dim}): one acceleration per node of the dense box",
            )
        require(self.dt > 0 and np.isfinite(self.dt), "dt", self.dt, "a finite number > 0 [s]")
        require(self.mass_cutoff >= 0, "mass_cutoff", self.mass_cutoff, ">= 0 [kg]")

    @property
    def dim(self) -> int:
        return self.grid.dim


def stable_dt(
    grid: Grid, materials: AbstractConstitutiveModel, particles: Particles, courant: float = 0.3
) -> float:
    """``dt = C dx / (c + max|v|)`` from the CFL condition, for the initial state."""
    require(0 < courant <= MAX_COURANT, "courant", courant, f"in (0, {MAX_COURANT}]")
    return float(courant * grid.dx / signal_speed(materials, particles.v))


def mpm_model(
    grid: Grid,
    materials: AbstractConstitutiveModel,
    particles: Particles,
    *,
    courant: float = 0.3,
    dt: float | None = None,
    body_force: AbstractBodyForce | None = None,
    boundaries: tuple[AbstractBoundary, ...] = (),
    scheme: str = "musl",
    mass_cutoff: float | None = None,
    checks: bool = True,
    strength: DruckerPrager | None = None,
    rule: AbstractRule = Autodiff(),
    reference: AbstractReference | None = None,
) -> MPM:
    """Build an :class:`MPM` model for ``particles``, with ``dt`` from the CFL condition.

    Args:
        courant: Courant number ``C`` in ``dt = C dx / (c_p + max|v|)``, in (0, 1].
        dt: a time step [s] to use instead; refused if above the stable limit
            ``dx / (c_p + max|v|)``.
        strength: a :class:`~jaxmpm.mpm.DruckerPrager` table (one row per material):
            the materials become :class:`~jaxmpm.mpm.ElasticPlastic`; None keeps them.
        mass_cutoff: nodal mass [kg] at or below which a node counts as empty
            (default ``1e-9`` of the smallest particle mass).
        rule: the derivative rule (see :class:`MPM`).
        reference: a hydrostatic reference state (see :class:`MPM`), or None.
    """
    require(
        particles.dim == grid.dim,
        "particle dimension",
        particles.dim,
        f"the grid dimension ({grid.dim})",
    )
    require(
        particles.stress.shape[-1] == grid.stress_components,
        "particle stress components",
        particles.stress.shape[-1],
        f"{grid.stress_components} on this grid"
        + (
            " (axisymmetric: build the particles with axisymmetric=True)"
            if grid.axisymmetric
            else ""
        ),
    )
    mat = np.asarray(particles.material)
    require(
        mat.min() >= 0 and mat.max() < materials.count,
        "particle material ids",
        f"[{mat.min()}, {mat.max()}]",
        f"in [0, {materials.count - 1}]",
    )
    inside = np.asarray(grid.contains(particles.x))
    if not inside.all():
        i = int(np.argmin(inside))
        raise ConfigError(
            f"particle {i} at {np.asarray(particles.x[i]).tolist()} is outside the "
            f"grid: must lie in {list(grid.origin)} .. {list(grid.upper)} [m]"
        )
    if grid.block:
        used = count_blocks(grid, np.asarray(particles.x))
        require(
            used <= grid.capacity,
            "grid capacity",
            grid.capacity,
            f">= {used} blocks, the blocks that the particles touch at the start "
            "(Grid.sparse(x, headroom=...) sizes it)",
        )
    limit = stable_dt(grid, materials, particles, MAX_COURANT)
    if dt is None:
        dt = stable_dt(grid, materials, particles, courant)
    elif not (0 < dt <= limit):
        raise ConfigError(
            f"dt = {dt!r} s is invalid: must be in (0, {limit:.6g}] s, the CFL limit "
            f"dx / (c_p + max|v|) for dx = {grid.dx:g} m"
        )
    if strength is not None:
        require(
            strength.count == materials.count,
            "strength table rows",
            strength.count,
            f"the number of materials ({materials.count})",
        )
        materials = ElasticPlastic(materials.elastic, strength)
    if mass_cutoff is None:
        mass_cutoff = MASS_CUTOFF_FRACTION * float(jnp.min(particles.mass))
    if body_force is None:
        body_force = UniformBodyForce(jnp.zeros(grid.dim, particles.x.dtype))
    return MPM(
        grid=grid,
        materials=materials,
        body_force=body_force,
        boundaries=tuple(boundaries),
        dt=float(dt),
        mass_cutoff=float(mass_cutoff),
        scheme=scheme,
        checks=checks,
        rule=rule,
        reference=reference,
    )


def step(model: MPM, state: State, active: Array | None = None) -> State:
    """Advance ``state`` by one time step ``model.dt``.  Pure; jit, vmap and grad apply.

    ``active`` (bool, per particle) restricts MPM to the particles that are on the grid:
    the others contribute nothing to it and keep their state (the coupling moves them).
    Without it every particle must stay on the grid (checked).

    ``model.rule`` says how it is differentiated (the same derivative, by different means).
    """
    return model.rule.step(model, state, active)
