"""Forward mode through the MPM step with the tangents riding in the transfers' channels.

``jax.jvp`` of :func:`jaxmpm.step` is exact, but ``jacfwd`` over ``k`` parameters vmaps
it over ``k`` tangents, and the batching puts the tangent axis in front of every
particle-node array: each scatter becomes ``k`` strided scatters and the gathers,
products and sums around them stop fusing.  At seed scale that made 3 tangents cost 4.4x
to 5.6x the primal step on the CPU (measured, ``benchmarks/RESULTS.md``), where one
tangent costs about 1x.

Here :func:`step` gets a ``jax.custom_jvp`` whose tangent-linear step is written out for
the particle-grid transfers, the one part whose cost is per index rather than per value:
the tangents of a particle-node quantity go through one scatter or gather on the primal's
stencil (indices and weights computed once), with the tangent axis last: for ``k``
tangents, ``c k`` channels beside the primal's ``c`` for the first scatter and gather
(faster apart), ``c (1 + k)`` in one transfer for the MUSL remap and its gather (faster
together; both measured, ``benchmarks/RESULTS.md``).  In the code below ``k`` counts the
stencil's nodes and ``K`` the tangents.  Under ``vmap`` over the
tangents (``jacfwd``) a ``jax.custom_batching.custom_vmap`` rule moves the tangent axis
last and back.  The per-node and per-particle pieces (boundary conditions, nodal
divisions, stress update and return map) take their tangents from ``jax.jvp`` of the same
functions the primal step calls, so there is one definition of the physics.

Tangents of the shape functions for a displacement ``dx`` (trilinear, within a cell):
``dN_ip = grad N_ip . dx_p`` and ``d grad N_ip = H_ip dx_p`` with ``H`` the second
derivatives (:func:`jaxmpm.grid.stencil_hessian`).

Tangents of the model's parameters (materials, strength, body force, boundaries) are
handed to ``jax.jvp`` of the step instead (the fused rule carries the state's only).

Forward mode only: reverse mode through this rule is not possible (``custom_vmap`` has no
transpose); use ``MPM(jvp="autodiff")`` (the default) for ``grad``.  Equal to
``jax.jvp`` of the autodiff step to round-off (``tests/test_forward.py``).
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_batching import custom_vmap
from jax.custom_derivatives import SymbolicZero

from .grid import g2p, p2g, stencil, stencil_hessian
from .materials import voigt_to_tensor
from .state import Particles, State


def fused_step(model, state: State, active=None) -> State:
    """:func:`jaxmpm.step` with the fused forward-mode rule (``model.jvp == "fused"``)."""
    arrays, static = eqx.partition(model, eqx.is_array)
    return _fused(static, arrays, state, active)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _fused(static, arrays, state, active):
    from .mpm import _step

    return _step(eqx.combine(arrays, static), state, active)


_FIELDS = ("x", "v", "mass", "volume", "stress")


def _no_tangent(a):
    """The tangent of an integer array (material ids, the step counter)."""
    return np.zeros(np.shape(a), jax.dtypes.float0)


def _instantiate(t):
    if not isinstance(t, SymbolicZero):
        return t
    return np.zeros(t.shape, t.dtype) if t.dtype == jax.dtypes.float0 else jnp.zeros(t.shape,
                                                                                    t.dtype)


def _fused_jvp(static, primals, tangents):
    arrays, state, active = primals
    if not all(isinstance(t, SymbolicZero) for t in
               jax.tree.leaves(tangents[0], is_leaf=lambda t: isinstance(t, SymbolicZero))):
        # tangents of the model's parameters (materials, body force, boundaries): the fused
        # rule is written for the state's; JAX's own rule differentiates everything
        from .mpm import _step

        def f(arrays, state):
            return _step(eqx.combine(arrays, static), state, active)

        return jax.jvp(f, (arrays, state), jax.tree.map(
            _instantiate, tangents[:2], is_leaf=lambda t: isinstance(t, SymbolicZero)))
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
        last = tuple(jnp.moveaxis(a, 0, -1) if b else
                     jnp.broadcast_to(a[..., None], a.shape + (axis_size,))
                     for a, b in zip(t, t_b))
        new, dt = _dual(eqx.combine(arrays, static), state, active, last)
        return (new, tuple(jnp.moveaxis(a, -1, 0) for a in dt)), (
            jax.tree.map(lambda _: False, new), tuple(True for _ in dt))

    new, dt = tangent_step(arrays, state, active, t)
    # the tangents in the state's structure; not built by Particles(...) and State(...), whose
    # annotations (checked under jaxtyping's import hook) describe primals, not float0 leaves
    dparts = eqx.tree_at(lambda q: tuple(getattr(q, f) for f in _FIELDS + ("material",)),
                         new.particles, (*dt, _no_tangent(new.particles.material)))
    return new, eqx.tree_at(lambda s: (s.particles, s.time, s.step), new,
                            (dparts, _instantiate(tangents[1].time), _no_tangent(new.step)))


_fused.defjvp(_fused_jvp, symbolic_zeros=True)


def _jvp_last(f, primals, tangents):
    """``f(*primals)`` and its tangents, for tangents with a trailing batch axis."""
    return jax.vmap(lambda *t: jax.jvp(f, primals, t), in_axes=-1, out_axes=(None, -1))(
        *tangents)


def _pack(primal, tangent):
    """``(..., c)`` and ``(..., c, k)`` -> ``(..., c (1 + k))``: one transfer for both."""
    both = jnp.concatenate([primal[..., None], tangent], -1)
    return both.reshape(both.shape[:-2] + (-1,))


def _unpack(a, c):
    a = a.reshape(a.shape[:-1] + (c, -1))
    return a[..., 0], a[..., 1:]


def _p2g_last(g, s, values):
    """:func:`p2g` of ``(n, k, c, K)`` values with a trailing tangent axis -> ``(nodes, c, K)``."""
    return p2g(g, s, values.reshape(values.shape[:2] + (-1,))).reshape((-1,) + values.shape[2:])


def _g2p_last(s, nodal):
    """:func:`g2p` of ``(nodes, c, K)`` nodal values -> ``(n, k, c, K)``."""
    return g2p(s, nodal.reshape(nodal.shape[0], -1)).reshape(s.index.shape + nodal.shape[1:])


def _dual(model, state: State, active, t):
    """One MUSL step and its tangent-linear step; tangents ``t`` (x, v, mass, volume,
    stress) carry a trailing axis of ``K`` directions (``k``: the stencil's nodes)."""
    from .mpm import (
        _active_stencil,
        _constrain,
        _constrain_particles,
        _divide,
        _finish,
        _grid_update,
        _keep,
        _materialise,
        _stress_volume,
    )

    dx, dv, dm, dV, dS = t
    p = state.particles
    g, dt, d = model.grid, model.dt, model.dim
    s = _active_stencil(stencil(g, p.x), active)
    H = stencil_hessian(g, p.x)
    if active is not None:
        H = _keep(active, H, 0.0)
    N, G = s.N, s.dN  # (n, k), (n, k, d)
    Nt = jnp.sum(G[..., None] * dx[:, None], axis=2)  # (n, k, K)
    Gt = jnp.sum(H[..., None] * dx[:, None, None], axis=3)  # (n, k, d, K)
    N, G, Nt, Gt = _materialise(state.step, N, G, Nt, Gt)
    nodes = g.node_positions(p.x.dtype).reshape(-1, d)

    # P2G: mass, momentum and internal force, and their tangents
    m_p, v_p, V = p.mass, p.v, p.volume
    sig = voigt_to_tensor(p.stress, d)  # (n, d, d)
    dsig = jnp.moveaxis(voigt_to_tensor(jnp.moveaxis(dS, -1, 1), d), 1, -1)  # (n, d, d, K)
    Nm = N * m_p[:, None]
    Nm_t = Nt * m_p[:, None, None] + N[..., None] * dm[:, None]
    sG = jnp.sum(sig[:, None] * G[:, :, None, :], -1)  # (n, k, d): sigma . grad N
    f = -V[:, None, None] * sG
    f_t = -(dV[:, None, None] * sG[..., None]
            + V[:, None, None, None] * (jnp.sum(dsig[:, None] * G[:, :, None, :, None], 3)
                                        + jnp.sum(sig[:, None, :, :, None] * Gt[:, :, None], 3)))
    mv = Nm[..., None] * v_p[:, None]
    mv_t = Nm_t[:, :, None] * v_p[:, None, :, None] + Nm[..., None, None] * dv[:, None]
    # the primal and the tangents in two scatters on the same stencil, not one packed
    # transfer of their interleaved channels; with the grid update's gather below split the
    # same way (which is where the gain is), the fused step 6-9 % faster (A/B in one
    # process, four runs); splitting the remap and its gather too was slower
    # (benchmarks/RESULTS.md, session 11)
    nodal = p2g(g, s, jnp.concatenate([Nm[..., None], mv, f], -1))
    nodal_t = _p2g_last(g, s, jnp.concatenate([Nm_t[:, :, None], mv_t, f_t], 2))
    m, mom, fn = nodal[:, 0], nodal[:, 1:1 + d], nodal[:, 1 + d:]
    m_t, mom_t, fn_t = nodal_t[:, 0], nodal_t[:, 1:1 + d], nodal_t[:, 1 + d:]

    # grid update (autodiff of the same function), G2P of it and of its tangents
    (a, v_new), (a_t, v_new_t) = _jvp_last(
        lambda m, mom, f: _grid_update(model, nodes, m, mom, f), (m, mom, fn), (m_t, mom_t, fn_t))
    grid, grid_t = _materialise(state.step, jnp.concatenate([a, v_new], -1),
                                jnp.concatenate([a_t, v_new_t], 1))
    gp, gt = g2p(s, grid), _g2p_last(s, grid_t)
    av = jnp.sum(N[..., None] * gp, axis=1)
    av_t = jnp.sum(Nt[:, :, None] * gp[..., None] + N[..., None, None] * gt, axis=1)
    x, x_t = p.x + dt * av[:, d:], dx + dt * av_t[:, d:]
    v, v_t = _jvp_last(lambda x, v: _constrain_particles(model, x, v),
                       (x, p.v + dt * av[:, :d]), (x_t, dv + dt * av_t[:, :d]))
    # once per particle: fused into the remap's values below, the G2P sums and the sphere's
    # reflection were recomputed for each of the 8 nodes and 12 channels (1.7 ms a step)
    v, v_t = _materialise(state.step, v, v_t)

    # MUSL: momentum remapped from the updated particle velocities (weights at x^n)
    mv2 = Nm[..., None] * v[:, None]
    mv2_t = Nm_t[:, :, None] * v[:, None, :, None] + Nm[..., None, None] * v_t[:, None]
    mom2, mom2_t = _unpack(p2g(g, s, _pack(mv2, mv2_t)), d)
    vn, vn_t = _jvp_last(lambda mom, m: _divide(_constrain(model, nodes, mom), m,
                                                model.mass_cutoff), (mom2, m), (mom2_t, m_t))
    # (n, k, d), (n, k, d, K)
    gv, gv_t = _unpack(g2p(s, _materialise(state.step, _pack(vn, vn_t))), d)
    L = jnp.sum(gv[..., :, None] * G[..., None, :], axis=1)
    L_t = jnp.sum(gv_t[:, :, :, None] * G[:, :, None, :, None]
                  + gv[..., None, None] * Gt[:, :, None], axis=1)
    (stress, volume), (stress_t, volume_t) = _jvp_last(
        lambda L, s, V: _stress_volume(model, p.material, L, s, V), (L, p.stress, V),
        (L_t, dS, dV))

    new = Particles(x=x, v=v, mass=m_p, volume=volume, stress=stress, material=p.material)
    tangent = (x_t, v_t, dm, volume_t, stress_t)
    if active is not None:
        tangent = tuple(_keep(active, a, b) for a, b in zip(tangent, t))
    new = _finish(model, new, p, active)
    return State(particles=new, time=state.time + dt, step=state.step + 1), tangent
