"""The MPM step, written once: MUSL (Sulsky, Chen & Schreyer 1994) or USF, after Chen &
Brannon (2002, SAND2002-0482).

In the order of the algorithm (Massina, Roth & Gray, eqs. 1-12):

1. shape functions at the particle positions ``x^n`` (once; every transfer shares them);
2. P2G: ``m_i = sum_p N_ip m_p``, ``p_i = sum_p N_ip m_p v_p``,
   ``f_i = -sum_p V_p sigma_p . grad N_ip``  (one scatter for all channels; with a
   hydrostatic reference, a second for its residual, :mod:`jaxmpm.mpm._reference`);
3. grid update: ``f_i += m_i b(x_i)``, ``p_i^{n+1} = p_i + dt f_i``, boundary conditions,
   ``v_i^{n+1} = p_i^{n+1} / m_i``, ``a_i = (v_i^{n+1} - p_i / m_i) / dt``;
4. G2P: ``v_p += dt sum_i N_ip a_i``, ``x_p += dt sum_i N_ip v_i^{n+1}``;
5. MUSL remap: ``p_i^{n+1} = sum_p N_ip m_p v_p^{n+1}`` (weights at ``x^n``), boundary
   conditions, ``v_i^{n+1} = p_i^{n+1} / m_i``;
6. velocity gradient ``L_p = sum_i v_i^{n+1} (x) grad N_ip``;
7. stress, volume, specific internal energy and damage from the constitutive model's step
   (:mod:`jaxmpm.mpm.constitutive`; small-strain models: ``d eps_p = dt sym(L_p)``,
   ``V_p *= 1 + tr d eps_p``).

On an axisymmetric grid (:class:`~jaxmpm.mpm.Grid`) particles are rings: 2 adds the hoop
stress's force ``-V_p sigma_thth,p N_ip / r_p`` to the radial component, 6 the hoop rate
``L_thth = sum_i N_ip v_ir / r_p``, and the boundary conditions hold ``v_r = 0`` on the axis.

USF does 2 and 5-7 first (stress from the velocities at the start of the step), then the
force scatter, 3 and 4.  Plain USL is not offered: its strain rate from ``(p + dt f)/m`` at
nodes holding a sliver of a particle's mass blows up within tens of steps.

:func:`sequence` is the one place this order is written.  It runs on an *evaluator* that
says what a transfer, a pointwise piece and a piece of the model mean: plain evaluation
(:class:`Primal`, which JAX differentiates), values with a trailing axis of tangents (the
fused forward rule) or evaluation that keeps each model piece's pullback (the fused
adjoint's recomputation).  Every ``p / m`` treats nodes with ``m_i <= mass_cutoff`` as
empty (double ``where``, so the gradients stay finite too).
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp

from . import _kernels as k
from ._shape import Stencil, node_positions, stencil
from ._state import Particles, State
from ._transfer import g2p, p2g


def active_stencil(grid, x, active) -> Stencil:
    """The stencil of a step: zero weights for inactive particles (they neither give to
    the grid nor take), and on a block-sparse grid the blocks of the active ones."""
    s = stencil(grid, x, active)
    if active is None:
        return s
    return s._replace(N=k.keep(active, s.N, 0.0), dN=k.keep(active, s.dN, 0.0))


class Primal:
    """Plain evaluation of the sequence (the autodiff rule: JAX differentiates it)."""

    #: what is computed once before the transfers read it (see :func:`_kernels.materialise`)
    materialised = frozenset({"grid", "remap"})

    def __init__(self, model):
        self.model = model

    def start(self, p: Particles, active, step):
        """The stencil and the particle fields the step reads: ``s, N, grad N, x, v, m, V,
        sigma, e, D``."""
        s = active_stencil(self.model.grid, p.x, active)
        return s, s.N, s.dN, p.x, p.v, p.mass, p.volume, p.stress, p.energy, p.damage

    def apply(self, f, *args):
        """A pointwise piece without model parameters."""
        return f(*args)

    def linear(self, f, *args):
        """A linear piece (slices, joins, sums) that indexes only the leading axes, so
        that it applies unchanged to tangents with a trailing axis."""
        return f(*args)

    def model_apply(self, name: str, f, *args):
        """A pointwise piece of the model (``f(model, *args)``): boundaries, body force,
        constitutive update."""
        return f(self.model, *args)

    def p2g(self, s, values, packed: bool = False):
        return p2g(self.model.grid, s, values)

    def g2p(self, s, nodal, packed: bool = False):
        return g2p(s, nodal)

    def materialise(self, step, x, tag: str):
        return k.materialise(step, x) if tag in self.materialised else x


def _split(d):
    return lambda nodal: (nodal[:, 0], nodal[:, 1 : 1 + d], nodal[:, 1 + d :])


def _join(a, b):
    return jnp.concatenate([a, b], axis=1)


def sequence(model, state: State, active, ev) -> tuple[tuple, dict[str, Any]]:
    """One MPM step on the evaluator ``ev``.

    Returns the updated ``(x, v, volume, stress, energy, damage)`` of every particle (inactive ones
    included: :func:`finish` keeps their old state) and the tape of intermediates that the
    fused adjoint reads: stencil weights, nodal mass, gathered values, remapped velocities.
    """
    g, dt, d = model.grid, model.dt, model.dim
    step = state.step
    p = state.particles
    s, N, G, x, v, m_p, V, S, E, D = ev.start(p, active, step)
    nodes = node_positions(g, s, p.x.dtype)
    material = p.material
    Nm = ev.apply(k.nodal_mass, N, m_p)

    def stress_update(L, S, V, E, D):
        return ev.model_apply(
            "stress",
            lambda mo, L, S, V, m, E, D: k.material_step(mo, material, L, S, V, m, E, D),
            L,
            S,
            V,
            m_p,
            E,
            D,
        )

    if g.axisymmetric:  # the hoop terms need each ring's weights and radius
        grad_v, grad_s = k.velocity_gradient_axisymmetric, k.stress_gradient_axisymmetric
        ring = (N, ev.linear(lambda x: x[:, 0], x))
    else:
        grad_v, grad_s, ring = k.velocity_gradient, k.stress_gradient, ()

    def velocity_gradient(gv, G):
        return ev.apply(grad_v, gv, G, *ring)

    def stress_gradient(S, G):
        return ev.apply(grad_s, S, G, *ring)

    def remapped_velocity(mom, m, name):
        return ev.model_apply(name, lambda mo, mom, m: k.nodal_velocity(mo, nodes, mom, m), mom, m)

    if model.scheme == "usf":  # stress from the velocities at the start of the step
        m, mom = ev.linear(
            lambda a: (a[:, 0], a[:, 1:]), ev.p2g(s, ev.apply(k.mass_momentum, Nm, v))
        )
        gv = ev.g2p(s, remapped_velocity(mom, m, "usf_velocity"))
        S, V, E, D = stress_update(velocity_gradient(gv, G), S, V, E, D)
        sG = stress_gradient(S, G)
        fn = ev.p2g(s, ev.apply(k.internal_force, V, sG))
    else:
        sG = stress_gradient(S, G)
        m, mom, fn = ev.linear(_split(d), ev.p2g(s, ev.apply(k.first_scatter, Nm, v, V, sG)))

    nodal = (m, mom, fn)
    if model.reference is not None:  # the well-balanced assembly (see _reference)
        share = ev.model_apply("reference", k.reference_share, N, G, V, x)
        nodal += (ev.p2g(s, share),)
    a, v_new = ev.model_apply("grid", lambda mo, *nodal: k.grid_update(mo, nodes, *nodal), *nodal)
    # G2P: velocity from nodal acceleration, position from nodal velocity
    grid = ev.materialise(step, ev.linear(_join, a, v_new), "grid")
    gp = ev.g2p(s, grid)
    av = ev.apply(k.gather_sum, N, gp)
    x1, v1 = ev.linear(lambda x, v, av: (x + dt * av[:, d:], v + dt * av[:, :d]), x, v, av)
    v2 = ev.model_apply("particles", k.constrain_particles, x1, v1)
    v2 = ev.materialise(step, v2, "velocity")
    tape = dict(s=s, N=N, G=G, Nm=Nm, sG=sG, m=m, gp=gp, v2=v2)

    if model.scheme == "musl":  # momentum remapped from the new velocities (weights at x^n)
        mom2 = ev.p2g(s, ev.apply(k.momentum, Nm, v2), packed=True)
        vn = ev.materialise(step, remapped_velocity(mom2, m, "remap"), "remap")
        gv = ev.g2p(s, vn, packed=True)
        S, V, E, D = stress_update(velocity_gradient(gv, G), S, V, E, D)
        tape["gv"] = gv
    return (x1, v2, V, S, E, D), tape


def finish(model, state: State, x, v, volume, stress, energy, damage, active) -> State:
    """The state after a step: inactive particles keep theirs; the in-jit checks."""
    p0 = state.particles
    p = eqx.tree_at(
        lambda q: (q.x, q.v, q.volume, q.stress, q.energy, q.damage),
        p0,
        (x, v, volume, stress, energy, damage),
    )
    if active is not None:
        p = jax.tree.map(lambda new, old: k.keep(active, new, old), p, p0)
    if model.checks:
        p = check(model, p, active)
    return State(particles=p, time=state.time + model.dt, step=state.step + 1)


def signal_speed(materials, v, p: Particles | None = None, active=None) -> jnp.ndarray:
    """``max c + max |v|`` [m/s]: the speed in the CFL condition; ``c`` the materials'
    reference wave speed, or with ``p`` each (active) particle's in its current state."""
    if p is None:
        c = jnp.max(materials.wave_speed())
    else:
        c = materials.particle_wave_speed(p.material, p.density, p.energy)
        c = jnp.max(c if active is None else jnp.where(active, c, 0.0))
    return c + jnp.sqrt(jnp.max(jnp.sum(v * v, axis=-1)))


#: A Courant number above this is unstable for explicit MPM; runs stop there.
MAX_COURANT = 1.0


def check(model, p: Particles, active=None) -> Particles:
    """Stop the run (under jit, vmap and grad) on NaN, a CFL violation or a lost particle
    (with ``active``: the CFL condition over the active particles, and no lost particles)."""
    g = model.grid
    finite = (
        jnp.all(jnp.isfinite(p.x))
        & jnp.all(jnp.isfinite(p.v))
        & jnp.all(jnp.isfinite(p.stress))
        & jnp.all(jnp.isfinite(p.energy))
    )
    v = p.v if active is None else jnp.where(active[:, None], p.v, 0.0)
    speed = signal_speed(model.materials, v, p, active)
    speed = g.total(jax.lax.stop_gradient(speed), "max")  # a check: nothing to differentiate
    courant = model.dt * speed / g.dx
    inside = jnp.all(g.contains(p.x)) if active is None else jnp.asarray(True)
    if g.particle_axis is not None:  # every device stops alike
        finite = g.total((~finite).astype(jnp.int32)) == 0
        inside = g.total((~inside).astype(jnp.int32)) == 0
    # three separate checks rather than one branched check: under vmap a branched check
    # reports the message of the first batch member, which may be a healthy one
    x = eqx.error_if(
        p.x,
        ~finite,
        "jaxmpm: NaN or inf in the particle state; the run is "
        "unstable (reduce the Courant number or dt, or check the material constants)",
    )
    x = eqx.error_if(
        x,
        ~(courant <= MAX_COURANT),
        (  # NaN too (a NaN wave speed)
            f"jaxmpm: CFL condition violated: dt (c + max|v|) / dx > {MAX_COURANT} at dt = "
            f"{model.dt:g} s, dx = {model.grid.dx:g} m; particles moved too fast for this dt "
            "(lower the Courant number)"
        ),
    )
    x = eqx.error_if(x, ~inside, "jaxmpm: a particle left the grid; enlarge the grid or add walls")
    return eqx.tree_at(lambda q: q.x, p, x)
