"""The coupled step of the impact regime: MPM for the particles on the grid, free flight
(kick-drift-kick under the same gravity) for the ones off it, landing for those that fall
below the surface; and the hand-off from the approach.

The planet's rotation is neglected during the MPM phase (minutes) and the site frame is
inertial.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Int

from ..constants import SI
from ..gravity import (
    Impactor,
    ImpactParams,
    PlanetGravity,
    approach,
    check_params,
    impactor_radius,
)
from ..mpm import (
    MPM,
    AbstractRule,
    Autodiff,
    Particles,
    PointMassGravity,
    RotatingFrame,
    State,
    kdk,
    rest_balance,
    stencil,
    step,
)
from ._bounds import boundaries_for
from ._config import GrazingConfig
from ._frames import axes_for, from_inertial, site_omega, to_site
from ._impactor import impactor_materials, unit_ball
from ._library import MATERIALS, constitutive_for, material_names, materials
from ._properties import Properties, check_properties, patch_state
from ._target import geostatic, grid_for, patch
from ._timestep import time_step

ON_GRID, FREE, LANDED = 0, 1, 2
PHASES = ("on grid", "free flight", "landed")


class Coupled(eqx.Module):
    state: State
    phase: Int[Array, " n"]  # ON_GRID, FREE or LANDED


def model_for(
    cfg, rule: AbstractRule = Autodiff(), props: Properties | None = None, axes=None
) -> MPM:
    """The MPM model of the impact zone (``rule``: see :class:`jaxmpm.mpm.MPM`; ``simulate``
    uses the fused rules), with the materials of ``props`` if given.  With the planet's
    rotation (``cfg.site.rotating``) the body force is that of the turning site frame
    whose ``axes`` (:func:`site_axes`; default the nominal azimuth's) the run has."""
    dtype = jnp.dtype(cfg.discretisation.dtype)
    R = SI["mars_radius"]
    with jax.ensure_compile_time_eval():
        centre = jnp.asarray([0.0, 0.0, -R], dtype)
        if props is None:
            mats = constitutive_for(cfg, dtype)
            bottom = R - cfg.thickness
        else:
            check_properties(cfg, props)
            # in the run's dtype (a float64 table would promote the float32 step)
            mats = constitutive_for(
                cfg,
                dtype,
                *jax.tree.map(lambda a: a.astype(dtype), (props.elastic, props.strength)),
            )
            bottom = (
                R
                - cfg.thickness
                - jnp.sum(props.layers - jnp.asarray(cfg.layer_thicknesses, props.layers.dtype))
            )
    grid = grid_for(cfg)
    if props is None:
        with jax.ensure_compile_time_eval():
            boundaries = boundaries_for(cfg, centre, bottom, dtype, materials(cfg, dtype))
    else:
        elastic = jax.tree.map(lambda a: a.astype(dtype), props.elastic)
        boundaries = boundaries_for(cfg, centre, bottom, dtype, elastic, props.layers)
    body = PointMassGravity(centre, SI["mars_gm"], dtype)
    if cfg.site.rotating:
        omega = site_omega(axes_for(cfg, cfg.nominal().azimuth) if axes is None else axes)
        body = RotatingFrame(body, omega.astype(dtype), centre, dtype)
    model = MPM(
        grid=grid,
        materials=mats,
        body_force=body,
        boundaries=boundaries,
        dt=time_step(cfg),
        mass_cutoff=1e-9
        * float(np.min(patch(cfg).volume) * min(MATERIALS[n][2] for n in mats.names)),
        scheme="musl",
        checks=True,
        rule=rule,
    )
    if cfg.rest == "plain":
        return model
    # the patch at rest held in the grid's balance (jaxmpm.mpm.rest_balance): a constant
    # of the configuration, or traced with the properties (whose checks must not run
    # under compile-time evaluation)
    if props is None:
        with jax.ensure_compile_time_eval():
            balance = rest_balance(model, patch_at_rest(cfg))
    else:
        balance = rest_balance(model, patch_at_rest(cfg, props))
    return eqx.tree_at(lambda m: m.balance, model, balance, is_leaf=lambda a: a is None)


def _materials(cfg, props, dtype):
    tables = () if props is None else (props.elastic, props.strength)
    return constitutive_for(cfg, dtype, *jax.tree.map(lambda a: a.astype(dtype), tables))


def _at_rest(cfg, props, mass, volume, stress, material):
    """Volumes at which the equation of state balances the initial stress (the patch's
    lithostatic pressure; zero for the impactor), so that nothing moves before contact."""
    dtype = volume.dtype
    mats = _materials(cfg, props, dtype)
    pressure = -jnp.mean(stress[:, :3], axis=-1)
    rho = mats.density_at(jnp.asarray(material), pressure, jnp.zeros_like(pressure))
    return (mass / rho).astype(dtype)


def patch_at_rest(cfg, props: Properties | None = None) -> Particles:
    """The patch's particles at rest in the run's dtype: lithostatic stress and, for the
    hydrodynamic model, the volumes at which the equation of state holds it; with
    ``props``, those of its materials and layers (differentiable in them).  Isotropic for
    the models with strength (:func:`jaxmpm.impact._target.isotropic`), so that the first
    step's return map has nothing to cap."""
    dtype = jnp.dtype(cfg.discretisation.dtype)
    p = patch(cfg)
    if props is None:
        rho_layers = np.array([MATERIALS[n][2] for n in material_names(cfg)])
        xp, vp, mp = (
            jnp.asarray(p.x),
            jnp.asarray(p.volume),
            jnp.asarray(p.volume * rho_layers[p.material]),
        )
        sp = geostatic(cfg, p.x, p.material, jnp.float64)
    else:
        xp, vp, mp, sp = patch_state(cfg, props)
    xp, vp, mp, sp = (a.astype(dtype) for a in (xp, vp, mp, sp))
    if cfg.physics == "hydrodynamic":
        vp = _at_rest(cfg, props, mp, vp, sp, p.material)
    zero = jnp.zeros(xp.shape[:1], dtype)
    return Particles(
        x=xp,
        v=jnp.zeros_like(xp),
        mass=mp,
        volume=vp,
        stress=sp,
        material=jnp.asarray(p.material),
        energy=zero,
        damage=zero,
    )


class Start(NamedTuple):
    coupled: Coupled
    entry_time: Array  # [s] from first contact (negative)
    axes: Array  # site-frame axes in the planet frame
    n_patch: int


def initial(params: ImpactParams, cfg, adjoint=None, props: Properties | None = None) -> Start:
    """Patch at rest (geostatic stress) and the impactor at zone entry, in the site frame.

    ``adjoint``: the diffrax adjoint of the approach (``diffrax.ForwardMode()`` for jvp);
    ``props``: materials and layering (:class:`Properties`; None: the configuration's)."""
    if props is not None:
        check_properties(cfg, props)  # before the approach is traced
    params = check_params(params)
    dtype = jnp.dtype(cfg.discretisation.dtype)
    R = SI["mars_radius"]
    p = patch(cfg)
    imp = Impactor(
        params=params,
        latitude=jnp.asarray(cfg.site.latitude, params.angle.dtype),
        longitude=jnp.asarray(cfg.site.longitude, params.angle.dtype),
    )
    a = approach(
        imp,
        start_distance=cfg.site.start_distance,
        zone_radius=cfg.site.zone_radius,
        rtol=1e-10,
        adjoint=adjoint,
    )
    axes = axes_for(cfg, params.azimuth)
    entry_r, entry_v = a.entry_r, a.entry_v
    if cfg.site.rotating:  # into the frame that turns with the surface
        entry_r, entry_v = from_inertial(entry_r, entry_v, a.entry_time)
    centre = to_site(entry_r[None], axes, R)[0]
    v_site = entry_v @ axes.T
    r_i = impactor_radius(params.mass, params.density)
    unit = jnp.asarray(unit_ball(cfg.impactor_particles))
    xi = centre[None] + r_i * unit
    n_i = cfg.impactor_particles
    mat_i = impactor_materials(cfg)
    # the cores are denser: particle masses follow the material densities, scaled so that
    # the impactor has the requested mass (bulk density = mass / volume)
    rho_all = (
        jnp.asarray([MATERIALS[n][2] for n in material_names(cfg)])
        if props is None
        else props.elastic.density.astype(params.mass.dtype)
    )
    rho = rho_all[mat_i]
    vol_i = jnp.full(n_i, 4 / 3 * jnp.pi * r_i**3 / n_i)
    m_i = params.mass * rho / jnp.sum(rho)
    rest = patch_at_rest(cfg, props)
    vol_i = vol_i.astype(dtype)
    if cfg.physics == "hydrodynamic":
        zero = jnp.zeros((n_i, 6), dtype)
        vol_i = _at_rest(cfg, props, m_i.astype(dtype), vol_i, zero, mat_i)
    x = jnp.concatenate([rest.x, xi.astype(dtype)])
    v_i = jnp.broadcast_to(v_site, (n_i, 3))
    if cfg.site.rotating:  # not spinning in the inertial frame: -Omega x (x - centre) here
        omega = jnp.broadcast_to(site_omega(axes), (n_i, 3))
        v_i = v_i - jnp.cross(omega, xi - centre[None])
    v = jnp.concatenate([rest.v, v_i.astype(dtype)])
    mass = jnp.concatenate([rest.mass, m_i.astype(dtype)])
    volume = jnp.concatenate([rest.volume, vol_i])
    stress = jnp.concatenate([rest.stress, jnp.zeros((n_i, 6), dtype)])
    parts = Particles(
        x=x,
        v=v.astype(dtype),
        mass=mass.astype(dtype),
        volume=volume.astype(dtype),
        stress=stress.astype(dtype),
        material=jnp.concatenate([rest.material, jnp.asarray(mat_i)]),
        energy=jnp.zeros(x.shape[:1], dtype),
        damage=jnp.zeros(x.shape[:1], dtype),
    )
    st = State(particles=parts, time=a.entry_time.astype(dtype), step=jnp.zeros((), jnp.int32))
    grid = grid_for(cfg)
    x = eqx.error_if(
        x,
        ~jnp.all(grid.contains(xi.astype(dtype))),
        "jaxmpm: the impactor at zone entry lies outside the MPM grid; raise "
        "height or zone_radius, or move the nominal parameters closer",
    )
    if props is not None:
        x = eqx.error_if(
            x,
            ~jnp.all(grid.contains(x[: len(p.x)])),
            "jaxmpm: patch particles lie below the MPM grid (properties.layers "
            "thicker than the configuration's layers by more than the grid margin)",
        )
    st = eqx.tree_at(lambda q: q.particles.x, st, x)
    phase = jnp.zeros(x.shape[0], jnp.int32)
    return Start(Coupled(st, phase), a.entry_time, axes, len(p.x))


def coupled_step(model: MPM, c: Coupled, held=None) -> Coupled:
    """One step: MPM for the particles on the grid, kick-drift-kick for the free ones,
    landing for free ones that fall below the surface (``held``: the particles to step,
    the others left as they are; None: all)."""
    p = c.state.particles
    R = SI["mars_radius"]
    live = c.phase != LANDED if held is None else (c.phase != LANDED) & held
    on = model.grid.contains(p.x) & live
    new = step(model, c.state, active=on)
    free = ~on & live
    xk, vk = kdk(model.body_force, p.x, p.v, model.dt)
    x = jnp.where(free[:, None], xk, new.particles.x)
    v = jnp.where(free[:, None], vk, new.particles.v)
    rc = x + jnp.asarray([0.0, 0.0, R], x.dtype)[None]  # from the planet centre
    landed = (c.phase == LANDED) | (free & (jnp.sum(rc * rc, -1) < R * R))
    v = jnp.where(landed[:, None], 0.0, v)
    phase = jnp.where(landed, LANDED, jnp.where(model.grid.contains(x), ON_GRID, FREE))
    parts = eqx.tree_at(lambda q: (q.x, q.v), new.particles, (x, v))
    return Coupled(State(parts, new.time, new.step), phase.astype(jnp.int32))


def budget(c: Coupled, model: MPM | None = None, held=None) -> dict[str, Array]:
    """Mass on the grid, in free flight and landed; total momentum; with ``model``, the
    peak pressure on the grid and the melted mass of each material (for the budgets).
    ``held``: the particles to count (None: all); with ``model``, the sums and the peak
    are over the devices that share the particles (``model.grid.total``)."""
    p = c.state.particles
    m = p.mass.astype(jnp.float64) if jax.config.jax_enable_x64 else p.mass
    if held is not None:
        m = jnp.where(held, m, 0.0)
    total = (lambda x, op="sum": x) if model is None else model.grid.total
    rows = {
        "time": c.state.time,
        "mass_on_grid": total(jnp.sum(jnp.where(c.phase == ON_GRID, m, 0.0))),
        "mass_free": total(jnp.sum(jnp.where(c.phase == FREE, m, 0.0))),
        "mass_landed": total(jnp.sum(jnp.where(c.phase == LANDED, m, 0.0))),
        "momentum": total(jnp.sum(m[:, None] * p.v.astype(m.dtype), 0)),
    }
    if model is not None:
        mats = model.materials
        on = c.phase == ON_GRID
        if held is not None:
            on = on & held
        pressure = jnp.max(jnp.where(on, -jnp.mean(p.stress[:, :3], -1), 0.0))
        rows["peak_pressure"] = total(pressure, "max")
        melted = (
            mats.melted(p.material, p.energy)
            if hasattr(mats, "melted")
            else jnp.zeros(p.material.shape, bool)
        )
        ids = jnp.arange(mats.count, dtype=p.material.dtype)
        rows["melted_mass"] = total(
            jnp.sum(
                jnp.where(melted[:, None] & (p.material[:, None] == ids[None]), m[:, None], 0.0),
                0,
            )
        )
        if model.grid.block:  # how full the block-sparse grid is (over all devices)
            rows["grid_blocks"] = total(stencil(model.grid, p.x, on).layout.count)
    return rows


def gravity_for(cfg: GrazingConfig) -> PlanetGravity:
    """Mars's gravity for the free flight (point mass, and J2 unless switched off)."""
    return PlanetGravity(j2=SI["mars_j2"] if cfg.flight.j2 else 0.0)
