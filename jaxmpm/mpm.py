"""One explicit MPM step: MUSL (Sulsky, Chen & Schreyer 1994) or USF, after Chen & Brannon.

The step reads in the order of the algorithm (seed, eqs. 1-12; Chen & Brannon 2002, SAND2002-0482):

1. shape functions at the particle positions ``x^n`` (once; every transfer shares them);
2. P2G: ``m_i = sum_p N_ip m_p``, ``p_i = sum_p N_ip m_p v_p``,
   ``f_i = -sum_p V_p sigma_p . grad N_ip``  (one scatter for all channels);
3. grid update: ``f_i += m_i b(x_i)``, ``p_i^{n+1} = p_i + dt f_i``, boundary conditions,
   ``v_i^{n+1} = p_i^{n+1} / m_i``, ``a_i = (v_i^{n+1} - p_i / m_i) / dt``;
4. G2P: ``v_p += dt sum_i N_ip a_i``, ``x_p += dt sum_i N_ip v_i^{n+1}``;
5. MUSL remap: ``p_i^{n+1} = sum_p N_ip m_p v_p^{n+1}`` (weights at ``x^n``), boundary
   conditions, ``v_i^{n+1} = p_i^{n+1} / m_i``;
6. strain increment ``d eps_p = dt sym(sum_i v_i^{n+1} (x) grad N_ip)``;
7. stress ``sigma_p += C d eps_p`` (6x6 Voigt stiffness), volume ``V_p *= 1 + tr d eps_p``;
   with a strength model (:mod:`jaxmpm.plasticity`) the trial stress is then returned to
   the yield surface.

USF does 2 and 5-7 first (stress from the velocities at the start of the step), then the
force scatter, 3 and 4.  Plain USL is not offered: its strain rate from ``(p + dt f)/m`` at
nodes holding a sliver of a particle's mass blows up within tens of steps.

Every ``p / m`` treats nodes with ``m_i <= mass_cutoff`` as empty (double ``where``, so the
gradients stay finite too).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .boundary import AbstractBoundary
from .errors import ConfigError, require
from .forces import AbstractBodyForce, UniformBodyForce
from .grid import Grid, g2p, p2g, stencil
from .materials import LinearElastic, strain_to_voigt, voigt_to_tensor
from .plasticity import DruckerPrager
from .state import Particles, State

SCHEMES = ("musl", "usf")
JVP_RULES = ("autodiff", "fused")
VJP_RULES = ("autodiff", "fused")
#: A Courant number above this is unstable for explicit MPM; runs stop there.
MAX_COURANT = 1.0
#: Default nodal-mass cutoff, as a fraction of the smallest particle mass.
MASS_CUTOFF_FRACTION = 1e-9


class MPM(eqx.Module):
    """The system: grid, materials, body force, boundaries, time step and scheme.

    Physical parameters (material constants, body force, sphere geometry) are array leaves,
    so ``eqx.partition(model, eqx.is_inexact_array)`` gives what can be fitted or batched;
    the discretisation (grid, ``dt``, scheme) is static.
    """

    grid: Grid
    materials: LinearElastic
    body_force: AbstractBodyForce
    boundaries: tuple[AbstractBoundary, ...]
    dt: float = eqx.field(static=True)
    mass_cutoff: float = eqx.field(static=True)
    scheme: str = eqx.field(static=True, default="musl")
    checks: bool = eqx.field(static=True, default=True)
    strength: DruckerPrager | None = None  # None: linear elastic
    #: forward-mode rule of :func:`step`: "autodiff" (JAX's own; forward and reverse
    #: mode), or "fused" (:mod:`jaxmpm.forward`: tangents as extra channels of the
    #: transfers, MUSL only, forward mode only; for ``jacfwd`` over a few parameters)
    jvp: str = eqx.field(static=True, default="autodiff")
    #: reverse-mode rule of :func:`step`: "autodiff" (JAX's own), or "fused"
    #: (:mod:`jaxmpm.adjoint`: a hand-written adjoint that stores only the step's input,
    #: MUSL only, reverse mode only; for ``grad``)
    vjp: str = eqx.field(static=True, default="autodiff")

    def __check_init__(self):
        require(self.scheme in SCHEMES, "scheme", self.scheme, f"one of {SCHEMES}")
        require(self.jvp in JVP_RULES, "jvp", self.jvp, f"one of {JVP_RULES}")
        require(self.jvp == "autodiff" or self.scheme == "musl", "jvp", self.jvp,
                "'autodiff' with scheme 'usf' (the fused rule is written for MUSL)")
        require(self.vjp in VJP_RULES, "vjp", self.vjp, f"one of {VJP_RULES}")
        require(self.vjp == "autodiff" or self.scheme == "musl", "vjp", self.vjp,
                "'autodiff' with scheme 'usf' (the fused adjoint is written for MUSL)")
        require(self.jvp == "autodiff" or self.vjp == "autodiff", "jvp and vjp",
                (self.jvp, self.vjp), "not both 'fused' (one rule per step: pick forward or "
                "reverse mode)")
        require(self.dt > 0 and np.isfinite(self.dt), "dt", self.dt, "a finite number > 0 [s]")
        require(self.mass_cutoff >= 0, "mass_cutoff", self.mass_cutoff, ">= 0 [kg]")

    @property
    def dim(self) -> int:
        return self.grid.dim


def signal_speed(materials: LinearElastic, v: Float[Array, "n dim"]) -> Array:
    """``max c_p + max |v|`` [m/s]: the speed in the CFL condition."""
    return jnp.max(materials.p_wave_speed()) + jnp.sqrt(jnp.max(jnp.sum(v * v, axis=-1)))


def stable_dt(grid: Grid, materials: LinearElastic, particles: Particles,
              courant: float = 0.3) -> float:
    """``dt = C dx / (c_p + max|v|)`` from the CFL condition, for the initial state."""
    require(0 < courant <= MAX_COURANT, "courant", courant, f"in (0, {MAX_COURANT}]")
    return float(courant * grid.dx / signal_speed(materials, particles.v))


def mpm_model(grid: Grid, materials: LinearElastic, particles: Particles, *,
              courant: float = 0.3, dt: float | None = None,
              body_force: AbstractBodyForce | None = None,
              boundaries: tuple[AbstractBoundary, ...] = (), scheme: str = "musl",
              mass_cutoff: float | None = None, checks: bool = True,
              strength: DruckerPrager | None = None, jvp: str = "autodiff",
              vjp: str = "autodiff") -> MPM:
    """Build an :class:`MPM` model for ``particles``, with ``dt`` from the CFL condition.

    Args:
        courant: Courant number ``C`` in ``dt = C dx / (c_p + max|v|)``, in (0, 1].
        dt: a time step [s] to use instead; refused if above the stable limit
            ``dx / (c_p + max|v|)``.
        strength: a :class:`~jaxmpm.plasticity.DruckerPrager` table (one row per
            material) for elastic-plastic materials; None for linear elasticity.
        mass_cutoff: nodal mass [kg] at or below which a node counts as empty
            (default ``1e-9`` of the smallest particle mass).
        jvp, vjp: "autodiff" or "fused" (see :class:`MPM`).
    """
    require(particles.dim == grid.dim, "particle dimension", particles.dim,
            f"the grid dimension ({grid.dim})")
    mat = np.asarray(particles.material)
    require(mat.min() >= 0 and mat.max() < materials.count, "particle material ids",
            f"[{mat.min()}, {mat.max()}]", f"in [0, {materials.count - 1}]")
    inside = np.asarray(grid.contains(particles.x))
    if not inside.all():
        i = int(np.argmin(inside))
        raise ConfigError(f"particle {i} at {np.asarray(particles.x[i]).tolist()} is outside the "
                          f"grid: must lie in {list(grid.origin)} .. {list(grid.upper)} [m]")
    limit = stable_dt(grid, materials, particles, MAX_COURANT)
    if dt is None:
        dt = stable_dt(grid, materials, particles, courant)
    elif not (0 < dt <= limit):
        raise ConfigError(f"dt = {dt!r} s is invalid: must be in (0, {limit:.6g}] s, the CFL limit "
                          f"dx / (c_p + max|v|) for dx = {grid.dx:g} m")
    if strength is not None:
        require(strength.count == materials.count, "strength table rows", strength.count,
                f"the number of materials ({materials.count})")
    if mass_cutoff is None:
        mass_cutoff = MASS_CUTOFF_FRACTION * float(jnp.min(particles.mass))
    if body_force is None:
        body_force = UniformBodyForce(jnp.zeros(grid.dim, particles.x.dtype))
    return MPM(grid=grid, materials=materials, body_force=body_force,
               boundaries=tuple(boundaries), dt=float(dt), mass_cutoff=float(mass_cutoff),
               scheme=scheme, checks=checks, strength=strength, jvp=jvp, vjp=vjp)


def _constrain(model: MPM, nodes, p):
    for b in model.boundaries:
        p = b.apply_grid(model.grid, nodes, p)
    return p


def _divide(p, m, cutoff):
    """``p / m`` where ``m > cutoff``, else 0, with finite gradients (double where).

    Written as ``p * (1/m)``: the JVP of a quotient forms ``p dm`` before dividing by
    ``m^2``, which overflows float32 for planetary masses (1e21 kg m/s x 1e17 kg); the
    reciprocal's tangent ``-dm / m^2`` stays in range.
    """
    active = m > cutoff
    inv = jnp.where(active, 1.0 / jnp.where(active, m, 1.0), 0.0)
    return p * inv[:, None]


# The per-particle contractions below (3x3 by 3x8) are written as broadcast-multiply-sum,
# not einsum: XLA fuses them into the surrounding loops, while a batched dot_general of
# such tiny matrices costs, on the CPU, a quarter of the primal step and most of a
# vmapped forward-mode step (measured at seed scale).
def _internal_force(p: Particles, dN) -> Float[Array, "n k dim"]:
    sigma = voigt_to_tensor(p.stress, p.dim)  # (n, dim, dim)
    # f_pka = -V_p sum_b sigma_pab dN_pkb
    return -p.volume[:, None, None] * jnp.sum(sigma[:, None, :, :] * dN[:, :, None, :], -1)


def _stress_volume(model: MPM, material, L, stress, volume):
    """Stress and volume after a step with velocity gradient ``L`` (per particle)."""
    de = (0.5 * model.dt) * (L + jnp.swapaxes(L, -1, -2))
    stress = stress + model.materials.stress_increment(material, strain_to_voigt(de))
    if model.strength is not None:
        stress = model.strength(material, stress)
    return stress, volume * (1.0 + jnp.trace(de, axis1=-2, axis2=-1))


def _update_stress(model: MPM, p: Particles, s, v_nodes) -> Particles:
    # velocity gradient L_pab = sum_k v_pka dN_pkb
    L = jnp.sum(g2p(s, v_nodes)[..., :, None] * s.dN[..., None, :], axis=1)
    stress, volume = _stress_volume(model, p.material, L, p.stress, p.volume)
    return eqx.tree_at(lambda q: (q.stress, q.volume), p, (stress, volume))


def _grid_update(model: MPM, nodes, m, mom, f):
    """Nodal acceleration and updated velocity from nodal mass, momentum and force."""
    f = f + m[:, None] * model.body_force(nodes)
    v_old = _divide(mom, m, model.mass_cutoff)
    v_new = _divide(_constrain(model, nodes, mom + model.dt * f), m, model.mass_cutoff)
    return (v_new - v_old) / model.dt, v_new


def _materialise(step, *a):
    """Compute ``a`` once, here, before the transfers read it.

    Without this XLA fuses the producer of a gathered nodal array (the grid update: body
    force, divisions, the sphere's normals) into the gather, recomputing it for every
    particle-node read and channel: at seed scale the primal G2P cost 1.7 ms of a 6 ms
    step (measured, ``benchmarks/RESULTS.md``), and the fused forward rule's transfers 2x.
    A conditional is a fusion boundary on every backend (``optimization_barrier`` is
    dropped before fusion on the CPU); its predicate (``step >= 0``) always holds, but the
    compiler cannot know it, and the other branch would give NaN, which the step's checks
    stop."""
    out = jax.lax.cond(step >= 0, lambda: a, lambda: tuple(jnp.full_like(x, jnp.nan) for x in a))
    return out[0] if len(a) == 1 else out


def _constrain_particles(model: MPM, x, v):
    for b in model.boundaries:
        v = b.apply_particles(x, v)
    return v


def _check(model: MPM, p: Particles, active=None) -> Particles:
    """Stop the run (under jit, vmap and grad) on NaN, a CFL violation or a lost particle
    (with ``active``: the CFL condition over the active particles, and no lost particles)."""
    finite = jnp.all(jnp.isfinite(p.x)) & jnp.all(jnp.isfinite(p.v)) & jnp.all(
        jnp.isfinite(p.stress))
    v = p.v if active is None else jnp.where(active[:, None], p.v, 0.0)
    courant = model.dt * signal_speed(model.materials, v) / model.grid.dx
    inside = jnp.all(model.grid.contains(p.x)) if active is None else jnp.asarray(True)
    # three separate checks rather than one branched check: under vmap a branched check
    # reports the message of the first batch member, which may be a healthy one
    x = eqx.error_if(p.x, ~finite, "jaxmpm: NaN or inf in the particle state; the run is "
                     "unstable (reduce the Courant number or dt, or check the material constants)")
    x = eqx.error_if(x, ~(courant <= MAX_COURANT), (  # NaN too (a NaN wave speed)
        f"jaxmpm: CFL condition violated: dt (c_p + max|v|) / dx > {MAX_COURANT} at dt = "
        f"{model.dt:g} s, dx = {model.grid.dx:g} m; particles moved too fast for this dt "
        "(lower the Courant number)"))
    x = eqx.error_if(x, ~inside, "jaxmpm: a particle left the grid; enlarge the grid or add "
                     "walls")
    return eqx.tree_at(lambda q: q.x, p, x)


def step(model: MPM, state: State, active: Array | None = None) -> State:
    """Advance ``state`` by one time step ``model.dt``.  Pure; jit, vmap and grad apply.

    ``active`` (bool, per particle) restricts MPM to the particles that are on the grid:
    the others contribute nothing to it and keep their state (the coupling moves them).
    Without it every particle must stay on the grid (checked).

    With ``model.jvp == "fused"`` forward mode uses :func:`jaxmpm.forward.fused_step`'s
    rule (same derivative, tangents fused into the transfers); reverse mode is refused.
    With ``model.vjp == "fused"`` reverse mode uses :func:`jaxmpm.adjoint.fused_step`'s
    hand-written adjoint (same derivative, only the step's input stored); forward mode is
    refused.
    """
    if model.jvp == "fused":
        from .forward import fused_step

        return fused_step(model, state, active)
    if model.vjp == "fused":
        from .adjoint import fused_step

        return fused_step(model, state, active)
    return _step(model, state, active)


def _keep(active, new, old):
    """``new`` for the active particles, ``old`` (or a scalar) for the others."""
    return jnp.where(active.reshape((-1,) + (1,) * (jnp.ndim(new) - 1)), new, old)


def _active_stencil(s, active):
    """Zero weights for inactive particles: they neither give to the grid nor take."""
    if active is None:
        return s
    return s._replace(N=_keep(active, s.N, 0.0), dN=_keep(active, s.dN, 0.0))


def _finish(model: MPM, p: Particles, p0: Particles, active) -> Particles:
    """Inactive particles keep their state; the in-jit checks."""
    if active is not None:
        p = jax.tree.map(lambda new, old: _keep(active, new, old), p, p0)
    if model.checks:
        p = _check(model, p, active)
    return p


def _step(model: MPM, state: State, active: Array | None = None) -> State:
    p0 = p = state.particles
    g, dt, d = model.grid, model.dt, model.dim
    s = stencil(g, p.x)
    s = _active_stencil(s, active)
    nodes = g.node_positions(p.x.dtype).reshape(-1, d)
    Nm = s.N * p.mass[:, None]  # (n, k)
    cut = model.mass_cutoff

    if model.scheme == "usf":
        nodal = p2g(g, s, jnp.concatenate([Nm[..., None], Nm[..., None] * p.v[:, None]], -1))
        m, mom = nodal[:, 0], nodal[:, 1:]
        p = _update_stress(model, p, s, _divide(_constrain(model, nodes, mom), m, cut))
        f = p2g(g, s, _internal_force(p, s.dN))
    else:
        nodal = p2g(g, s, jnp.concatenate(
            [Nm[..., None], Nm[..., None] * p.v[:, None], _internal_force(p, s.dN)], -1))
        m, mom, f = nodal[:, 0], nodal[:, 1:1 + d], nodal[:, 1 + d:]

    a, v_new = _grid_update(model, nodes, m, mom, f)
    # G2P: velocity from nodal acceleration, position from nodal velocity
    av = jnp.sum(s.N[..., None] * g2p(s, _materialise(state.step, jnp.concatenate([a, v_new], -1))),
                 axis=1)
    v = p.v + dt * av[:, :d]
    x = p.x + dt * av[:, d:]
    v = _constrain_particles(model, x, v)

    if model.scheme == "musl":
        mom = p2g(g, s, Nm[..., None] * v[:, None])
        p = _update_stress(model, p, s, _materialise(
            state.step, _divide(_constrain(model, nodes, mom), m, cut)))

    p = _finish(model, eqx.tree_at(lambda q: (q.x, q.v), p, (x, v)), p0, active)
    return State(particles=p, time=state.time + dt, step=state.step + 1)


def _accumulate(x):
    """Sum in float64 when it is enabled (energy sums of float32 runs)."""
    wide = jnp.float64 if jax.config.jax_enable_x64 else x.dtype
    return jnp.sum(x.astype(wide), axis=0)


def kinetic_energy(state: State) -> Array:
    """``sum_p 1/2 m_p |v_p|^2`` [J] (J/m in 2D)."""
    p = state.particles
    return _accumulate(0.5 * p.mass * jnp.sum(p.v * p.v, axis=-1))


def strain_energy(model: MPM, state: State) -> Array:
    """``sum_p V_p 1/2 sigma_p . S sigma_p`` [J] (J/m in 2D)."""
    p = state.particles
    return _accumulate(p.volume * model.materials.strain_energy_density(p.material, p.stress))


def momentum(state: State) -> Array:
    """``sum_p m_p v_p`` [kg m/s]."""
    p = state.particles
    return _accumulate(p.mass[:, None] * p.v)


def total_mass(state: State) -> Array:
    return _accumulate(state.particles.mass)


def diagnostics(model: MPM, state: State) -> dict[str, Array]:
    """What is recorded every step: time [s], kinetic and strain energy [J], total mass [kg]
    (scalars) and momentum [kg m/s] (a ``(dim,)`` vector); per metre of thickness in 2D."""
    return {
        "time": state.time,
        "kinetic_energy": kinetic_energy(state),
        "strain_energy": strain_energy(model, state),
        "momentum": momentum(state),
        "mass": total_mass(state),
    }


def nodal_mass_momentum(model: MPM, particles: Particles) -> tuple[Array, Array]:
    """P2G of mass and momentum alone, on the grid's node shape (for tests and plots)."""
    g = model.grid
    s = stencil(g, particles.x)
    Nm = s.N * particles.mass[:, None]
    nodal = p2g(g, s, jnp.concatenate([Nm[..., None], Nm[..., None] * particles.v[:, None]], -1))
    return nodal[:, 0].reshape(g.shape), nodal[:, 1:].reshape(*g.shape, g.dim)


__all__ = ["MPM", "SCHEMES", "step", "mpm_model", "stable_dt", "diagnostics", "kinetic_energy",
           "strain_energy", "momentum", "total_mass", "nodal_mass_momentum", "ConfigError"]
