"""The ejecta: free flight of every particle off the grid to the end time, then its fate."""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array

from ..constants import SI
from ..gravity import ESCAPED, REIMPACTED, PlanetGravity, fly, unflown
from ..gravity.capture import (
    CAPTURED,
    CLASS_ESCAPED,
    CLASS_REIMPACTED,
    Criteria,
    capture_weight,
    classify,
)
from ..impact import FREE, LANDED, Coupled, Start, to_inertial, to_planet


class Ejecta(NamedTuple):
    fate: Array  # per particle, of the free flight (FLYING / REIMPACTED / ESCAPED)
    klass: Array  # CAPTURED / CLASS_REIMPACTED / CLASS_ESCAPED; -1 for particles on the grid
    t: Array  # when the flight ended [s from contact]
    r: Array  # planet-centred state at the end [m]
    v: Array
    capture_weight: Array
    captured_mass: Array
    escaped_mass: Array
    reimpacted_mass: Array  # landed during MPM plus re-impacted in flight
    grid_mass: Array  # still on the grid at the end of the MPM phase
    soft_captured_mass: Array


def flight_chunk() -> int:
    """Flights solved together in :func:`ejecta`: 256 on CPUs, 4096 on accelerators."""
    return 256 if jax.default_backend() == "cpu" else 4096


def _free_flights(fly_chunk, r, v, t1, free):
    """``fly_chunk(r, v, t1)`` (the flights of a chunk of particles) for the ``free``
    particles; the others keep ``(r, v)`` at ``t1`` (fate FLYING, no steps, not failed).

    A vmapped adaptive solve costs its longest member's steps for every member, and at the
    end of the impact most particles are still on the grid (89 of 12,189 free at seed
    scale): the free particles are sorted first and solved :func:`flight_chunk` at a time,
    and chunks without a free particle are skipped (a conditional per chunk; under ``vmap``
    with a batched predicate both branches run, so every chunk is solved).
    """
    n, chunk = free.shape[0], min(flight_chunk(), free.shape[0])
    chunks = -(-n // chunk)
    order = jnp.argsort(~free, stable=True)  # free first; integer, so no gradient
    order = jnp.concatenate([order, jnp.broadcast_to(order[-1:], (chunks * chunk - n,))])
    blocks = jax.tree.map(
        lambda a: a[order].reshape((chunks, chunk) + a.shape[1:]), (r, v, t1, free)
    )

    def solve_free(r, v, t1, fr):
        # the others were solved over 1e-9 s; keep them exactly, whatever the chunking
        return jax.tree.map(
            lambda a, b: jnp.where(fr.reshape(fr.shape + (1,) * (a.ndim - 1)), a, b),
            fly_chunk(r, v, t1),
            unflown(r, v, t1),
        )

    def one(b):
        r, v, t1, fr = b
        # skipped chunks build their Flight directly (an eval_shape of the solve for its
        # shapes would trace the vmapped diffrax solve a second time: seconds)
        return jax.lax.cond(
            jnp.any(fr), solve_free, lambda r, v, t1, fr: unflown(r, v, t1), r, v, t1, fr
        )

    out = jax.lax.map(one, blocks)
    back = jnp.zeros(n, order.dtype).at[order[:n]].set(jnp.arange(n, dtype=order.dtype))
    return jax.tree.map(lambda a: a.reshape((chunks * chunk,) + a.shape[2:])[back], out)


@eqx.filter_jit
def _fly_chunk(gravity, r, v, t0, t1, rtol, atol, adjoint):
    """One chunk of :func:`_free_flights`: the vmapped :func:`~jaxmpm.gravity.fly`.

    Jitted on its own so that its trace (the diffrax solve, seconds) is cached by the
    chunk's shapes and the static settings: every ``simulate`` traced in one process (a
    fit's loss and its gradient, an ensemble, the tests' runs) traces it once, and JAX
    caches its derivatives' traces too.  XLA inlines it into the caller's program."""
    return jax.vmap(
        lambda r, v, t1: fly(
            gravity,
            r,
            v,
            t0,
            t1,
            surface_radius=SI["mars_radius"],
            escape_radius=0.49 * SI["mars_hill_radius"],
            rtol=rtol,
            atol=atol,
            throw=False,
            adjoint=adjoint,
        )
    )(r, v, t1)


def ejecta(cfg, start: Start, c: Coupled, gravity: PlanetGravity, idx=None, adjoint=None) -> Ejecta:
    """Free flight (diffrax, point mass + J2) of every particle off the grid, to ``t_end``,
    then classification.  Particles on the grid or landed are not propagated (their flight
    has zero length)."""
    R = SI["mars_radius"]
    p = c.state.particles
    sl = slice(None) if idx is None else idx
    x, v, phase, m = p.x[sl], p.v[sl], c.phase[sl], p.mass[sl]
    r_pc = to_planet(x.astype(jnp.float64), start.axes, R)
    v_pc = v.astype(jnp.float64) @ start.axes.astype(jnp.float64)
    free = phase == FREE
    t0 = c.state.time.astype(jnp.float64)
    if cfg.site.rotating:  # the turning site frame's state, inertial
        r_pc, v_pc = to_inertial(r_pc, v_pc, t0)
    t1 = jnp.where(free, cfg.flight.t_end, t0 + 1e-9)  # the others' flights are not kept
    crit = Criteria(margin=cfg.flight.margin_capture)
    f = _free_flights(
        lambda r, v, t1: _fly_chunk(
            gravity, r, v, t0, t1, cfg.flight.rtol, cfg.flight.atol, adjoint
        ),
        r_pc,
        v_pc,
        t1,
        free,
    )
    cls = classify(f.r, f.v, f.fate, SI["mars_gm"], crit)
    cls = jnp.where(free, cls, jnp.where(phase == LANDED, CLASS_REIMPACTED, -1))
    w = jnp.where(
        free & (f.fate != REIMPACTED) & (f.fate != ESCAPED),
        capture_weight(f.r, f.v, SI["mars_gm"], crit),
        0.0,
    )
    m64 = m.astype(jnp.float64)
    r_out = eqx.error_if(
        f.r,
        jnp.any(free & f.failed),
        "jaxmpm: the free flight failed for some particle (max_steps); loosen "
        "rtol or shorten t_end",
    )
    return Ejecta(
        fate=jnp.where(free, f.fate, -1),
        klass=cls,
        t=f.t,
        r=r_out,
        v=f.v,
        capture_weight=w,
        captured_mass=jnp.sum(jnp.where(cls == CAPTURED, m64, 0)),
        escaped_mass=jnp.sum(jnp.where(cls == CLASS_ESCAPED, m64, 0)),
        reimpacted_mass=jnp.sum(jnp.where(cls == CLASS_REIMPACTED, m64, 0)),
        grid_mass=jnp.sum(jnp.where(cls == -1, m64, 0)),
        soft_captured_mass=jnp.sum(w * m64),
    )
