"""Reverse mode through the MPM step with a hand-written adjoint of the transfers.

``jax.grad`` of :func:`jaxmpm.mpm.step` is exact, but JAX's linearisation stores every
particle-node intermediate of every step (the stencil, the gathered nodal values, the
products that fed each scatter) and its transpose reads them back: at 12,000 particles the
backward pass of one step costs 6x the step, and most of that is writing and reading
those residuals (measured, ``benchmarks/RESULTS.md``).

Here the step gets a ``jax.custom_vjp`` that keeps only the step's **input** as its
residual.  The backward pass recomputes the step's intermediates from it (the MUSL sequence
of :mod:`jaxmpm.mpm._musl` again, keeping each model piece's pullback: about one primal
step) and runs the adjoint MUSL step: each gather's
adjoint is a scatter and each scatter's adjoint is a gather, of all the channels of a
transfer at once, on the same stencil.  The per-node and per-particle pieces (body force,
boundary conditions, nodal divisions, stress update and return map) take their adjoints
from ``jax.vjp`` of the same functions the primal step calls, so there is one definition
of the physics, and the model's parameters (materials, strength, body force, boundaries)
get their cotangents too (reverse mode is what fits of many material constants use).

The shape functions move with the particles: for ``N_ip(x_p)``, ``d N_ip / d x_p =
grad N_ip`` and ``d grad N_ip / d x_p = H_ip`` (:func:`jaxmpm.mpm.stencil_hessian`,
here its independent entries, :func:`jaxmpm.mpm.stencil_hessian_pairs`).

Reverse mode only: ``jax.jvp`` of a ``custom_vjp`` is refused by JAX; use
:class:`~jaxmpm.mpm.FusedForward` or :class:`~jaxmpm.mpm.Autodiff` for forward mode.
Equal to ``jax.grad`` of the autodiff step to round-off (``tests/test_adjoint.py``).
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp

from .._kernels import keep, materialise
from .._musl import Primal, active_stencil, sequence
from .._shape import hessian_apply, stencil_hessian_pairs
from .._slabs import owned
from .._state import Particles, State
from .._transfer import g2p, p2g
from ..constitutive import voigt_to_tensor
from ._base import AbstractRule, primal_step


class FusedAdjoint(AbstractRule):
    """Reverse mode by a hand-written adjoint that stores only the step's input (MUSL
    only; ``jax.grad`` / ``jax.vjp`` only)."""

    schemes: tuple[str, ...] = eqx.field(static=True, default=("musl",))

    def step(self, model, state, active):
        arrays, static = eqx.partition(model, eqx.is_array)
        return _fused(static, arrays, state, active)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _fused(static, arrays, state, active):
    return primal_step(eqx.combine(arrays, static), state, active)


def _fused_fwd(static, arrays, state, active):
    return _fused(static, arrays, state, active), (arrays, state, active)


def _fused_bwd(static, res, ct):
    arrays, state, active = res
    d_arrays, d_particles = _adjoint(static, arrays, state, active, ct.particles)
    # in the state's structure, not through State(...), whose annotations describe primals
    d_state = eqx.tree_at(
        lambda s: (s.particles, s.time, s.step), state, (d_particles, ct.time, None)
    )
    return d_arrays, d_state, None


_fused.defvjp(_fused_fwd, _fused_bwd)


def _dot(a, b):
    """``sum_c a[..., c] b[..., c]`` for a short last axis, written out rather than reduced
    (with the materialised stencil in :func:`_adjoint`: value and gradient through a
    paper-scale step 17.9 -> 15.7 ms, the two measured together)."""
    return functools.reduce(jnp.add, [a[..., c] * b[..., c] for c in range(a.shape[-1])])


def _nodal(grid, layout, pull, ct):
    """The pullback ``pull`` of a piece on the nodes, at the cotangents ``ct`` of its
    outputs, with the model's cotangents (its first output) counted once per node where a
    simulation runs over devices: where the particles are split (``grid.particle_axis``)
    every device computes the whole grid, so the whole cotangent, which the devices' sum
    would count once per device; where the grid is cut into slabs, the nodes that two
    boxes share count on the device that owns them."""
    out = pull(ct)
    if grid.particle_axis is None:
        return out
    if grid.slabs:
        w = owned(grid, jax.tree.leaves(ct)[0].dtype, layout)
        ar = pull(jax.tree.map(lambda c: c * w.reshape((-1,) + (1,) * (c.ndim - 1)), ct))[0]
    else:
        n = jax.lax.psum(1, grid.particle_axis)
        ar = jax.tree.map(lambda c: c / n, out[0])
    return (ar,) + tuple(out[1:])


def _add(a, b):
    """Sum of two cotangent trees of the model's arrays (``None`` where not an array)."""
    return jax.tree.map(lambda x, y: x + y, a, b)


class _Recorded(Primal):
    """The sequence again, for the adjoint: the stencil and the stored state materialised
    once, and each piece of the model evaluated by ``jax.vjp`` (its pullback kept, for the
    cotangents of the state and of the model's parameters)."""

    materialised = frozenset({"grid", "remap"})

    def __init__(self, model, arrays, static):
        super().__init__(model)
        self.arrays, self.static, self.pulls = arrays, static, {}
        self.H = self.stored = None

    def start(self, p, active, step):
        g = self.model.grid
        s = active_stencil(g, p.x, active)
        # H's independent entries only: 3 of 9 per particle-node to store and read back
        # (value and gradient of 20 steps at 12,000 particles 18.3 -> 18.0 ms a step,
        # measured together; marginal, and the largest array materialised here is a third
        # of its size); the inactive particles' cotangents are masked below
        H = stencil_hessian_pairs(g, p.x)
        # once: fused into their readers, the stencil and the stored state would be
        # recomputed and re-read for every particle-node channel
        N, G, self.H, m, v, V, S, E, D = materialise(
            step, s.N, s.dN, H, p.mass, p.v, p.volume, p.stress, p.energy, p.damage
        )
        self.stored = (m, v, V, S)
        return s._replace(N=N, dN=G), N, G, p.x, v, m, V, S, E, D

    def model_apply(self, name, f, *args):
        static = self.static
        out, self.pulls[name] = jax.vjp(
            lambda ar, *a: f(eqx.combine(ar, static), *a), self.arrays, *args
        )
        return out


def _adjoint(static, arrays, state: State, active, ct: Particles):
    """Cotangents of the model's arrays and of the particles entering one MUSL step, for
    the cotangents ``ct`` of the particles leaving it."""
    model = eqx.combine(arrays, static)
    p = state.particles
    g, dt, d = model.grid, model.dt, model.dim
    step = state.step
    rec = _Recorded(model, arrays, static)
    _, tape = sequence(model, state, active, rec)
    s, N, G, H, Nm, sG, gp, v2, gv = (
        tape["s"],
        tape["N"],
        tape["G"],
        rec.H,
        tape["Nm"],
        tape["sG"],
        tape["gp"],
        tape["v2"],
        tape["gv"],
    )
    m_p, v_p, V, S = rec.stored
    sig = voigt_to_tensor(S, d)  # (n, d, d)
    grid_pull, particle_pull, remap_pull, stress_pull = (
        rec.pulls[k] for k in ("grid", "particles", "remap", "stress")
    )

    # ---- cotangents of the outputs: the inactive particles' pass straight through
    def new(c):
        return c if active is None else keep(active, c, 0.0)

    x_o, v_o, V_o, S_o, E_o, D_o = (
        new(c) for c in (ct.x, ct.v, ct.volume, ct.stress, ct.energy, ct.damage)
    )

    # stress, volume and energy from L = sum_k gv (x) grad N
    d_ar, L_b, S_b, V_b, m_b3, E_b, D_b = stress_pull((S_o, V_o, E_o, D_o))
    gv_b = jnp.stack([_dot(L_b[:, None, a], G) for a in range(d)], -1)  # (n, k, d)
    # the gather of the remapped velocities -> a scatter of their cotangents
    ar_b, mom2_b, m_b = _nodal(g, s.layout, remap_pull, p2g(g, s, gv_b))
    d_ar = _add(d_ar, ar_b)
    # the remap's scatter -> a gather
    gm = g2p(s, materialise(step, mom2_b))  # (n, k, d)
    v2_b = v_o + jnp.sum(Nm[..., None] * gm, 1)
    Nm_b = _dot(v2[:, None], gm)  # (n, k)
    ar_b, x1_b, v1_b = particle_pull(v2_b)
    d_ar = _add(d_ar, ar_b)
    x1_b = x1_b + x_o
    av_b = dt * jnp.concatenate([v1_b, x1_b], -1)  # (n, 2d)
    N_b = _dot(gp, av_b[:, None])  # (n, k)
    # the G2P gather -> a scatter
    nodal_b = p2g(g, s, N[..., None] * av_b[:, None])
    ar_b, m_b2, mom_b, fn_b, *ref_b = _nodal(
        g, s.layout, grid_pull, (nodal_b[:, :d], nodal_b[:, d:])
    )
    d_ar = _add(d_ar, ar_b)
    N_rb = G_rb = V_rb = x_rb = 0.0
    if ref_b:  # the hydrostatic reference's scatter -> a gather, then its pullback
        ar_b, N_rb, G_rb, V_rb, x_rb = rec.pulls["reference"](g2p(s, materialise(step, ref_b[0])))
        d_ar = _add(d_ar, ar_b)
    # the first scatter (mass, momentum, internal force) -> a gather
    gb = g2p(s, materialise(step, jnp.concatenate([(m_b + m_b2)[:, None], mom_b, fn_b], -1)))
    mv_b, f_b = gb[..., 1 : 1 + d], gb[..., 1 + d :]  # (n, k, d)
    Nm_b = Nm_b + gb[..., 0] + _dot(v_p[:, None], mv_b)
    v_b = v1_b + jnp.sum(Nm[..., None] * mv_b, 1)
    # f = -V sigma . grad N
    V_b = V_b - jnp.sum(f_b * sG, (1, 2))
    sig_b = -V[:, None, None] * jnp.sum(f_b[..., :, None] * G[:, :, None, :], 1)  # (n, d, d)
    m_pb = jnp.sum(N * Nm_b, 1) + m_b3
    # the stencil's cotangents (n, k) and (n, k, d), from L and from the internal force,
    # once; zero for the particles off the grid (their gathers read real nodal values)
    G_b = jnp.stack(
        [
            sum(
                L_b[:, None, a, b] * gv[..., a] - V[:, None] * f_b[..., a] * sig[:, None, a, b]
                for a in range(d)
            )
            for b in range(d)
        ],
        -1,
    )
    N_b = N_b + m_p[:, None] * Nm_b
    N_b, G_b, V_b = N_b + N_rb, G_b + G_rb, V_b + V_rb
    if active is not None:
        N_b, G_b = keep(active, N_b, 0.0), keep(active, G_b, 0.0)
    N_b, G_b = materialise(step, N_b, G_b)
    # the shape functions move with the particles: dN/dx = grad N, d grad N / dx = H
    x_b = x1_b + x_rb + jnp.sum(N_b[..., None] * G + hessian_apply(H, G_b, d), 1)
    (S_sig,) = jax.vjp(lambda S: voigt_to_tensor(S, d), S)[1](sig_b)

    def old(c, c_new):
        return c_new if active is None else c_new + keep(~active, c, 0.0)

    # the primal's structure with the cotangents (None for the material ids); not through
    # Particles(...), whose annotations describe primal particles
    d_particles = eqx.tree_at(
        lambda q: (q.x, q.v, q.mass, q.volume, q.stress, q.material, q.energy, q.damage),
        p,
        (
            old(ct.x, x_b),
            old(ct.v, v_b),
            ct.mass + m_pb,
            old(ct.volume, V_b),
            old(ct.stress, S_b + S_sig),
            None,
            old(ct.energy, E_b),
            old(ct.damage, D_b),
        ),
    )
    return d_ar, d_particles
