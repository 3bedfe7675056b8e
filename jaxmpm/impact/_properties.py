"""The materials and the layering of a run as differentiable inputs (fits of material
constants and layer thicknesses)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..constants import SI
from ..errors import ConfigError, concrete, require
from ..mpm import MAX_COURANT, DruckerPrager, LinearElastic
from ..mpm.constitutive import ELASTIC_RANGES, STRENGTH_RANGES
from ._frames import radial
from ._library import material_names, materials, strength_for
from ._target import grid_for, isotropic, lithostatic, patch, row_depths
from ._timestep import time_step


class Properties(eqx.Module):
    """The materials and the layering of a run as differentiable arrays, for ``simulate``'s
    ``properties=`` (fits of material constants and layer thicknesses, by reverse mode).

    Attributes:
        elastic: E, nu, rho, one row per material of :func:`material_names` (the layers',
            then the impactor's and its cores').  The impactor's mass and bulk density are
            :class:`ImpactParams`; its materials' densities only share its mass among
            cores (and enter the CFL check), so without cores they change nothing.
        strength: the Drucker-Prager table, the same rows (None with ``physics="elastic"``).
        layers: thickness [m] of each layer of ``cfg.layers``, top down.  Each layer keeps
            its number of particle rows (from the configuration's thicknesses): the rows
            move, thin or thicken with it, and so do their masses and lithostatic stress;
            the reflecting sphere moves with the patch's bottom.  For large changes set
            ``cfg.layers`` near the values instead, so that rows stay about a spacing thick
            (at paper scale each layer is one row); the trench threshold and the smoothing
            temperature also follow ``cfg.layers``.

    Values are checked (with the parameter and its valid range) wherever they are concrete
    when ``simulate`` is traced: built by :func:`properties`, passed eagerly, or closed
    over.  Traced values (the ones being differentiated or vmapped) are checked in the
    run: a thickness <= 0, a patch below the grid, NaNs and the CFL condition stop it.
    """

    elastic: LinearElastic
    strength: DruckerPrager | None
    layers: Float[Array, " layers"]


def properties(cfg, dtype=None) -> Properties:
    """The configuration's own properties (the material tables, ``cfg.layers``), in
    ``dtype`` (default the run's; ``simulate`` casts them to it)."""
    dtype = jnp.dtype(dtype or cfg.discretisation.dtype)
    return Properties(
        elastic=materials(cfg, dtype),
        strength=strength_for(cfg, dtype),
        layers=jnp.asarray(cfg.layer_thicknesses, dtype),
    )


def check_properties(cfg, props: Properties) -> None:
    """Refuse properties that do not fit ``cfg`` or the run (shapes always; values where
    they are concrete, i.e. before anything is traced), with the parameter and valid range."""

    if not isinstance(props, Properties):
        raise ConfigError(
            f"properties must be a jaxmpm.Properties (from "
            f"jaxmpm.properties(cfg)), got {type(props).__name__}"
        )
    names = material_names(cfg)
    require(
        props.elastic.names == names,
        "properties.elastic names",
        props.elastic.names,
        f"the configuration's materials {names}, in that order",
    )
    for f in ("youngs_modulus", "poissons_ratio", "density"):
        require(
            jnp.shape(getattr(props.elastic, f)) == (len(names),),
            f"properties.elastic.{f} shape",
            jnp.shape(getattr(props.elastic, f)),
            f"({len(names)},), one per material",
        )
    if cfg.physics == "elastic":
        require(
            props.strength is None,
            "properties.strength",
            type(props.strength).__name__,
            "None for physics = 'elastic'",
        )
    else:
        require(
            isinstance(props.strength, DruckerPrager),
            "properties.strength",
            type(props.strength).__name__,
            f"a DruckerPrager table for physics = {cfg.physics!r}",
        )
        for f in ("cohesion", "friction", "yield_max", "tension"):
            require(
                jnp.shape(getattr(props.strength, f)) == (len(names),),
                f"properties.strength.{f} shape",
                jnp.shape(getattr(props.strength, f)),
                f"({len(names)},), one per material",
            )
    require(
        jnp.shape(props.layers) == (len(cfg.layers),),
        "properties.layers shape",
        jnp.shape(props.layers),
        f"({len(cfg.layers)},), one thickness per layer",
    )
    with jax.ensure_compile_time_eval():  # concrete values are checked even under a trace
        _check_property_values(cfg, props, names)


def _check_property_values(cfg, props, names):
    def each(group, ranges):
        for f, ok, valid in ranges:
            a = concrete(getattr(getattr(props, group), f))
            if a is None:
                continue
            for name, v in zip(names, np.asarray(a, np.float64)):
                require(bool(ok(v)), f"properties.{group}.{f}[{name}]", float(v), valid)

    each("elastic", ELASTIC_RANGES)
    el = [
        concrete(getattr(props.elastic, f)) for f in ("youngs_modulus", "poissons_ratio", "density")
    ]
    if all(a is not None for a in el):
        cp = np.asarray(LinearElastic(*el, names=names).p_wave_speed())
        limit = MAX_COURANT * cfg.discretisation.dx / time_step(cfg)
        i = int(np.argmax(cp))
        require(
            cp[i] + cfg.nominal_speed < limit,
            f"p-wave speed of {names[i]} (properties.elastic)",
            f"{cp[i]:.6g} m/s",
            f"< {limit - cfg.nominal_speed:.6g} "
            "m/s: dx / dt of the configuration's time step (set from its own materials) "
            "less the nominal impact speed, the CFL condition; lower courant to allow "
            "stiffer or lighter materials",
        )
    if props.strength is not None:
        each("strength", STRENGTH_RANGES)
    t = concrete(props.layers)
    if t is not None:
        for (name, _), ti in zip(cfg.layers, t):
            require(
                bool(np.isfinite(ti) and ti > 0),
                f"properties.layers ({name} thickness)",
                float(ti),
                "> 0 [m]",
            )
        # the patch's bottom (the reflecting sphere) under every column must be on the grid
        x = patch(cfg).x
        depth0, n = radial(x)
        bottom = x - n * (float(np.sum(t)) - depth0)[:, None]
        inside = np.asarray(grid_for(cfg).contains(bottom))
        d = cfg.discretisation
        require(
            bool(inside.all()),
            "properties.layers (total thickness)",
            float(t.sum()),
            f"at most about {cfg.thickness + d.margin * d.dx:g} m, so that the patch's bottom "
            f"stays on the MPM grid, which is sized from cfg.layers ({cfg.thickness:g} m) "
            f"with {d.margin} free cells of {d.dx:g} m",
        )


def patch_state(cfg, props: Properties):
    """Positions, volumes, masses and lithostatic stress of the patch particles for
    ``props`` (differentiable in them; exactly the configuration's patch for its own), in
    float64 when it is enabled (as the configuration's patch), else in the run's dtype."""
    dtype = jnp.float64 if jax.config.jax_enable_x64 else jnp.dtype(cfg.discretisation.dtype)
    p = patch(cfg)
    R = SI["mars_radius"]
    el = props.elastic
    t = eqx.error_if(
        props.layers.astype(dtype),
        ~jnp.all(props.layers > 0),
        "jaxmpm: a layer thickness in properties.layers is <= 0 or NaN",
    )
    bad = ~jnp.all(jnp.stack([jnp.all(ok(getattr(el, f))) for f, ok, _ in ELASTIC_RANGES]))
    t = eqx.error_if(
        t,
        bad,
        "jaxmpm: properties.elastic out of range (E > 0, rho > 0 and nu "
        "in (-1, 0.5) per material) or NaN",
    )
    t0 = np.array(cfg.layer_thicknesses)
    d0, dr0 = row_depths(cfg, t0)
    # depth is linear in the thicknesses: the change of each row's depth and thickness
    dd, ddr = (a[p.row] for a in row_depths(cfg, t - jnp.asarray(t0, dtype), jnp))
    depth0, n = radial(p.x)

    def c(a):
        return jnp.asarray(a, dtype)

    x = c(p.x) - c(n) * dd[:, None]
    # a row's volume scales with its thickness and with r^2 (the columns' solid angle)
    volume = c(p.volume) * (1.0 + ddr / c(dr0[p.row])) * (1.0 - dd / c(R - d0[p.row])) ** 2
    rho = el.density.astype(dtype)
    mass = volume * rho[p.material]
    layer_ids = np.array([material_names(cfg).index(name) for name, _ in cfg.layers])
    stress = lithostatic(
        c(depth0) + dd,
        c(n),
        rho[layer_ids],
        [t[i] for i in range(len(cfg.layers))],
        jnp.full(p.material.shape, 0.5, dtype)  # isotropic: see _target.isotropic
        if isotropic(cfg)
        else el.poissons_ratio.astype(dtype)[p.material],
        jnp,
    )
    return x, volume, mass, stress
