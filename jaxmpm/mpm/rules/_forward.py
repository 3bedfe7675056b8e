"""Forward mode through the MPM step with the tangents riding in the transfers' channels.

``jax.jvp`` of :func:`jaxmpm.mpm.step` is exact, but ``jacfwd`` over ``k`` parameters vmaps
it over ``k`` tangents, and the batching puts the tangent axis in front of every
particle-node array: each scatter becomes ``k`` strided scatters and the gathers,
products and sums around them stop fusing.  At 12,000 particles that made 3 tangents cost 4.4x
to 5.6x the primal step on the CPU (measured, ``benchmarks/RESULTS.md``), where one
tangent costs about 1x.

Here the step gets a ``jax.custom_jvp`` whose tangent-linear step is the MUSL sequence of
:mod:`jaxmpm.mpm._musl` run on dual values, with the particle-grid transfers, the one part
whose cost is per index rather than per value, written out:
the tangents of a particle-node quantity go through one scatter or gather on the primal's
stencil (indices and weights computed once), with the tangent axis last: for ``k``
tangents, ``c k`` channels beside the primal's ``c`` for the first scatter and gather
(faster apart), ``c (1 + k)`` in one transfer for the MUSL remap and its gather (faster
together; both measured, ``benchmarks/RESULTS.md``).  ``K`` counts the tangents.  Under
``vmap`` over the
tangents (``jacfwd``) a ``jax.custom_batching.custom_vmap`` rule moves the tangent axis
last and back.  The per-node and per-particle pieces (boundary conditions, nodal
divisions, stress update and return map, and the products that feed the transfers) take
their tangents from ``jax.jvp`` of the same functions the primal step calls, so there is one
definition of the physics and of its order.

Tangents of the shape functions for a displacement ``dx`` (trilinear, within a cell):
``dN_ip = grad N_ip . dx_p`` and ``d grad N_ip = H_ip dx_p`` with ``H`` the second
derivatives (:func:`jaxmpm.mpm.stencil_hessian`).

Tangents of the model's parameters (materials, strength, body force, boundaries) are
handed to ``jax.jvp`` of the step instead (the fused rule carries the state's only).

Forward mode only: reverse mode through this rule is not possible (``custom_vmap`` has no
transpose); use :class:`~jaxmpm.mpm.Autodiff` (the default) or
:class:`~jaxmpm.mpm.FusedAdjoint` for ``grad``.  Equal to ``jax.jvp`` of the autodiff step
to round-off (``tests/test_forward.py``).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_batching import custom_vmap
from jax.custom_derivatives import SymbolicZero

from .. import _kernels as k
from .._kernels import keep, materialise
from .._musl import active_stencil, finish, sequence
from .._shape import stencil_hessian
from .._state import State
from .._transfer import g2p, g2p_last, p2g, p2g_last, pack, unpack
from ..constitutive import voigt_to_tensor
from ._base import AbstractRule, primal_step


class FusedForward(AbstractRule):
    """Forward mode with the tangents of the state fused into the transfers (MUSL only;
    ``jax.jvp`` / ``jacfwd`` only)."""

    schemes: tuple[str, ...] = eqx.field(static=True, default=("musl",))

    def step(self, model, state, active):
        arrays, static = eqx.partition(model, eqx.is_array)
        return _fused(static, arrays, state, active)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _fused(static, arrays, state, active):
    return primal_step(eqx.combine(arrays, static), state, active)


_FIELDS = ("x", "v", "mass", "volume", "stress", "energy", "damage")


def _no_tangent(a):
    """The tangent of an integer array (material ids, the step counter)."""
    return np.zeros(np.shape(a), jax.dtypes.float0)


def _instantiate(t):
    if not isinstance(t, SymbolicZero):
        return t
    return (
        np.zeros(t.shape, t.dtype) if t.dtype == jax.dtypes.float0 else jnp.zeros(t.shape, t.dtype)
    )


def _fused_jvp(static, primals, tangents):
    arrays, state, active = primals
    if not all(
        isinstance(t, SymbolicZero)
        for t in jax.tree.leaves(tangents[0], is_leaf=lambda t: isinstance(t, SymbolicZero))
    ):
        # tangents of the model's parameters (materials, body force, boundaries): the fused
        # rule is written for the state's; JAX's own rule differentiates everything
        def f(arrays, state):
            return primal_step(eqx.combine(arrays, static), state, active)

        return jax.jvp(
            f,
            (arrays, state),
            jax.tree.map(_instantiate, tangents[:2], is_leaf=lambda t: isinstance(t, SymbolicZero)),
        )
    dp = tangents[1].particles
    t = tuple(_instantiate(getattr(dp, f)) for f in _FIELDS)

    # the model's arrays are arguments, not a closure: custom_vmap does not close over tracers
    @custom_vmap
    def tangent_step(arrays, state, active, t):
        model = eqx.combine(arrays, static)
        new, dt = _dual(model, state, active, tuple(a[..., None] for a in t))
        return new, tuple(a[..., 0] for a in dt)

    @tangent_step.def_vmap
    def rule(axis_size, in_batched, arrays, state, active, t):
        ar_b, st_b, act_b, t_b = in_batched
        if any(jax.tree.leaves((ar_b, st_b, act_b))):
            # the primal itself is batched (an ensemble of derivatives): one member at a time
            axes = jax.tree.map(lambda b: 0 if b else None, (ar_b, st_b, act_b, t_b))
            out = jax.vmap(tangent_step.fun, in_axes=axes)(arrays, state, active, t)
            return out, jax.tree.map(lambda _: True, out)
        last = tuple(
            jnp.moveaxis(a, 0, -1) if b else jnp.broadcast_to(a[..., None], a.shape + (axis_size,))
            for a, b in zip(t, t_b)
        )
        new, dt = _dual(eqx.combine(arrays, static), state, active, last)
        return (new, tuple(jnp.moveaxis(a, -1, 0) for a in dt)), (
            jax.tree.map(lambda _: False, new),
            tuple(True for _ in dt),
        )

    new, dt = tangent_step(arrays, state, active, t)
    # the tangents in the state's structure; not built by Particles(...) and State(...), whose
    # annotations (checked under jaxtyping's import hook) describe primals, not float0 leaves
    dparts = eqx.tree_at(
        lambda q: tuple(getattr(q, f) for f in _FIELDS + ("material",)),
        new.particles,
        (*dt, _no_tangent(new.particles.material)),
    )
    return new, eqx.tree_at(
        lambda s: (s.particles, s.time, s.step),
        new,
        (dparts, _instantiate(tangents[1].time), _no_tangent(new.step)),
    )


_fused.defjvp(_fused_jvp, symbolic_zeros=True)


def _jvp_last(f, primals, tangents):
    """``f(*primals)`` and its tangents, for tangents with a trailing batch axis.

    Evaluated with that axis first and moved back: XLA vectorises the elementwise loops of
    ``(K, n)`` tangents along the particles, while with ``(n, K)`` the minor axis of 3 does
    not (the hydrodynamic update's three tangents at 12,189 particles: 7.6 against 13.7 ms,
    measured side by side)."""
    first = [jnp.moveaxis(t, -1, 0) for t in tangents]
    p, t = jax.vmap(lambda *t: jax.jvp(f, primals, t), in_axes=0, out_axes=(None, 0))(*first)
    return p, jax.tree.map(lambda a: jnp.moveaxis(a, 0, -1), t)


class Dual(NamedTuple):
    """A value and its tangents, with a trailing axis of ``K`` directions."""

    p: jax.Array
    t: jax.Array


def _duals(p, t):
    return jax.tree.map(Dual, p, t)


# Tangent-linear forms of the kernels that feed and read the transfers, with the tangent
# axis last (``K`` directions), written out: ``jax.jvp`` of the kernel under a ``vmap`` over
# a trailing axis moves that axis to the front and back around every product, and these
# (n, k, c, K) arrays are the largest of the step (``benchmarks/RESULTS.md``).  The fused
# step with them equals ``jax.jvp`` of the autodiff step to round-off
# (``tests/test_forward.py``).
def _nodal_mass_t(N, m):
    return N.t * m.p[:, None, None] + N.p[..., None] * m.t[:, None]


def _stress_gradient_t(S, G):
    d = G.p.shape[-1]
    sig = voigt_to_tensor(S.p, d)  # (n, d, d)
    dsig = jnp.moveaxis(voigt_to_tensor(jnp.moveaxis(S.t, -1, 1), d), 1, -1)  # (n, d, d, K)
    return jnp.sum(dsig[:, None] * G.p[:, :, None, :, None], 3) + jnp.sum(
        sig[:, None, :, :, None] * G.t[:, :, None], 3
    )


def _momentum_t(Nm, v):
    return Nm.t[:, :, None] * v.p[:, None, :, None] + Nm.p[..., None, None] * v.t[:, None]


def _internal_force_t(V, sG):
    return -(V.t[:, None, None] * sG.p[..., None] + V.p[:, None, None, None] * sG.t)


def _mass_momentum_t(Nm, v):
    return jnp.concatenate([Nm.t[:, :, None], _momentum_t(Nm, v)], 2)


def _first_scatter_t(Nm, v, V, sG):
    return jnp.concatenate([_mass_momentum_t(Nm, v), _internal_force_t(V, sG)], 2)


def _gather_sum_t(N, g):
    return jnp.sum(N.t[:, :, None] * g.p[..., None] + N.p[..., None, None] * g.t, axis=1)


def _velocity_gradient_t(gv, G):
    return jnp.sum(
        gv.t[:, :, :, None] * G.p[:, :, None, :, None] + gv.p[..., None, None] * G.t[:, :, None],
        axis=1,
    )


TANGENT_LINEAR = {
    k.nodal_mass: _nodal_mass_t,
    k.stress_gradient: _stress_gradient_t,
    k.momentum: _momentum_t,
    k.internal_force: _internal_force_t,
    k.mass_momentum: _mass_momentum_t,
    k.first_scatter: _first_scatter_t,
    k.gather_sum: _gather_sum_t,
    k.velocity_gradient: _velocity_gradient_t,
}


class _Tangents:
    """The MUSL sequence on :class:`Dual` values: the kernels around the transfers by their
    tangent-linear forms (:data:`TANGENT_LINEAR`), the model's pieces by ``jax.jvp``, each
    transfer on the primal's stencil for the primal and its tangents."""

    materialised = frozenset({"grid", "velocity", "remap"})

    def __init__(self, model, t):
        self.model, self.t = model, t

    def start(self, p, active, step):
        dx, dv, dm, dV, dS, dE, dD = self.t
        g = self.model.grid
        s = active_stencil(g, p.x, active)
        H = stencil_hessian(g, p.x)
        if active is not None:
            H = keep(active, H, 0.0)
        N, G = s.N, s.dN  # (n, k), (n, k, d)
        Nt = jnp.sum(G[..., None] * dx[:, None], axis=2)  # (n, k, K)
        Gt = jnp.sum(H[..., None] * dx[:, None, None], axis=3)  # (n, k, d, K)
        N, G, Nt, Gt = materialise(step, N, G, Nt, Gt)
        return (
            s,
            Dual(N, Nt),
            Dual(G, Gt),
            Dual(p.x, dx),
            Dual(p.v, dv),
            Dual(p.mass, dm),
            Dual(p.volume, dV),
            Dual(p.stress, dS),
            Dual(p.energy, dE),
            Dual(p.damage, dD),
        )

    def apply(self, f, *args):
        if f in TANGENT_LINEAR:
            return Dual(f(*(a.p for a in args)), TANGENT_LINEAR[f](*args))
        return _duals(*_jvp_last(f, tuple(a.p for a in args), tuple(a.t for a in args)))

    def linear(self, f, *args):
        return _duals(f(*(a.p for a in args)), f(*(a.t for a in args)))

    def model_apply(self, name, f, *args):
        return self.apply(lambda *a: f(self.model, *a), *args)

    def p2g(self, s, w, packed=False):
        g = self.model.grid
        if packed:
            return Dual(*unpack(p2g(g, s, pack(w.p, w.t)), w.p.shape[-1]))
        # the primal and the tangents in two scatters on the same stencil, not one packed
        # transfer of their interleaved channels: with the grid update's gather split the
        # same way (which is where the gain is), the fused step 6-9 % faster (A/B in one
        # process, four runs); splitting the remap and its gather too was slower
        return Dual(p2g(g, s, w.p), p2g_last(g, s, w.t))

    def g2p(self, s, nodal, packed=False):
        if packed:
            return Dual(*unpack(g2p(s, pack(nodal.p, nodal.t)), nodal.p.shape[-1]))
        return Dual(g2p(s, nodal.p), g2p_last(s, nodal.t))

    def materialise(self, step, x, tag):
        if tag not in self.materialised:
            return x
        return Dual(*materialise(step, x.p, x.t))


def _dual(model, state: State, active, t):
    """One MUSL step and its tangent-linear step; tangents ``t`` (x, v, mass, volume,
    stress, energy, damage) carry a trailing axis of ``K`` directions."""
    (x, v, V, S, E, D), _ = sequence(model, state, active, _Tangents(model, t))
    dm = t[2]
    tangent = (x.t, v.t, dm, V.t, S.t, E.t, D.t)
    if active is not None:
        tangent = tuple(keep(active, a, b) for a, b in zip(tangent, t))
    return finish(model, state, x.p, v.p, V.p, S.p, E.p, D.p, active), tangent
