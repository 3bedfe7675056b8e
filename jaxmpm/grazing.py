"""The grazing impact end to end: approach -> MPM (with free flight off the grid) -> orbits.

Frames.  The *site frame* has its origin at the contact point on the surface, ``z`` up,
``x`` along the track (the horizontal direction of the impactor's velocity), ``y = z x x``
across it; the planet centre is at ``(0, 0, -R)``.  MPM runs in this frame (local
coordinates keep float32 resolution); free flight after the MPM phase runs in the
planet-centred frame (``z`` the rotation axis), where J2 is defined.  The planet's rotation
is neglected during the MPM phase (minutes) and the frame is inertial.

Regimes (seed, section II):

1. the approach (:mod:`jaxmpm.approach`) hands the impactor to MPM at the exact time its
   sphere enters the collision zone;
2. MPM on a grid that covers the layered patch and extends well above the surface, with
   gravity toward the planet centre on every node and a reflecting sphere (the rest of the
   planet) under the patch.  Each step a particle is on the grid (MPM) or off it (free
   flight by the symplectic kick-drift-kick step under the same gravity); one that comes
   back is MPM's again; one that falls below the surface off the grid has landed;
3. after the MPM phase every free particle is propagated with diffrax (point mass + J2) to
   the end time, then classified (escaped / re-impacted / captured).

``simulate(params, config)`` is all of it as one pure function: ``params`` holds the
differentiable leaves (impact angle, speed, impactor mass, density, azimuth), ``config`` the
static choices.  It compiles once per config, vmaps over params, and differentiates.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from . import approach as ap
from .boundary import ReflectingSphere
from .capture import CAPTURED, CLASS_ESCAPED, CLASS_REIMPACTED, Criteria, capture_weight, classify
from .constants import SI
from .errors import ConfigError, require
from .forces import PointMassGravity
from .gravity import ESCAPED, REIMPACTED, PlanetGravity, fly, kdk, unflown
from .grid import Grid
from .loop import repeated, trajectory
from .materials import RANGES as ELASTIC_RANGES
from .materials import LinearElastic
from .mpm import MPM, step
from .plasticity import RANGES as STRENGTH_RANGES
from .plasticity import DruckerPrager
from .state import Particles, State

ON_GRID, FREE, LANDED = 0, 1, 2
PHASES = ("on grid", "free flight", "landed")

#: Materials (docs/REFERENCE.md, "Materials"): E [Pa], nu, rho [kg/m^3].
MATERIALS = {
    "topsoil": (50e6, 0.3, 1500.0),
    "ice": (9.5e9, 0.32, 920.0),
    "soil": (5e9, 0.3, 2100.0),
    "basalt": (70e9, 0.25, 3000.0),
    "iron": (200e9, 0.29, 7800.0),
}
LAYERS = ("topsoil", "ice", "soil")

#: Strength (:class:`jaxmpm.plasticity.DruckerPrager`): cohesion c [Pa], friction mu =
#: tan(phi), von Mises cap Y_max [Pa], tensile strength T [Pa].  Regolith and soil from
#: docs/REFERENCE.md (Viking: c 0.2-10 kPa, phi 27-39 deg; megaregolith phi 30-40 deg);
#: ice, basalt and iron are the damaged-material values of impact codes (Collins, Melosh &
#: Ivanov 2004; Bray et al. 2008 for ice): representative, not fitted.
STRENGTH = {
    "topsoil": (5e3, math.tan(math.radians(33.0)), 1e9, 5e3),
    "ice": (1e6, 0.5, 100e6, 1e6),
    "soil": (100e3, math.tan(math.radians(35.0)), 1e9, 100e3),
    "basalt": (10e6, 0.6, 3.5e9, 10e6),
    "iron": (1e9, 0.0, 1e9, 1e9),
}
STRENGTH_MODELS = ("drucker-prager", "elastic")


class ImpactParams(eqx.Module):
    """Differentiable impact parameters (SI, radians)."""

    angle: Float[Array, ""]  # from the local horizontal at first contact
    speed: Float[Array, ""]  # at first contact [m/s]
    mass: Float[Array, ""]  # impactor mass [kg]
    density: Float[Array, ""]  # impactor bulk density [kg/m^3]
    azimuth: Float[Array, ""]  # of the track, clockwise from north [rad]


def impact_params(angle, speed, mass, density=3000.0, azimuth=math.radians(105.0)):
    imp = ap.impactor(angle, speed, mass, density, azimuth)  # checks ranges, converts units
    return ImpactParams(angle=imp.angle, speed=imp.speed, mass=imp.mass, density=imp.density,
                        azimuth=imp.azimuth)


@dataclasses.dataclass(frozen=True)
class GrazingConfig:
    """Static configuration (hashable: a new value compiles anew).  SI units."""

    length: float = 4.4e6  # patch extent along the track (arc) [m]
    width: float = 1.2e6  # patch extent across the track (arc) [m]
    upstream: float = 0.2  # fraction of the patch before the contact point
    layers: tuple[tuple[str, float], ...] = (("topsoil", 10e3), ("ice", 10e3), ("soil", 40e3))
    spacing: float = 36e3  # patch particle spacing along the surface [m]
    impactor_particles: int = 111  # as the seed
    cores: tuple[tuple[str, float, float], ...] = ()  # (material, radius fraction, offset fraction)
    impactor_material: str = "basalt"
    cell: float = 0.0  # MPM cell size [m]; 0: 2 x spacing
    height: float = 1.5e6  # grid extent above the surface [m]
    margin: int = 2  # free cells around the patch
    latitude: float = math.radians(-13.9)  # contact point (Valles's centre) [rad]
    longitude: float = math.radians(-59.2)
    zone_radius: float = 150e3  # collision zone about the contact point [m]
    start_distance: float = 10 * 3389.5e3  # approach start, from the planet centre [m]
    mpm_duration: float = 600.0  # [s]
    courant: float = 0.3
    t_end: float = SI["phobos_month"]  # end of the free flight, from first contact [s]
    j2: bool = True
    rtol: float = 1e-9  # free-flight tolerances
    atol: float = 1e-3
    margin_capture: float = 0.0  # periapsis margin above the surface for capture [m]
    trench_threshold: float = 0.0  # depth counted as trench [m]; 0: half the top layer's
    # particle-row spacing (from cfg.layers, also when properties= moves the layers)
    dtype: str = "float32"
    strength: str = "drucker-prager"  # or "elastic" (linear elasticity only, as the seed)
    checkpoints: object = None  # reverse-mode checkpointing of the MPM loop (see loop.py)
    # nominal parameters: they size the grid and the time step (params may vary around them)
    nominal_angle: float = math.radians(10.0)
    nominal_speed: float = 10e3
    nominal_mass: float = 1.78e18
    nominal_density: float = 3000.0

    def __post_init__(self):
        require(self.length > 0, "length", self.length, "> 0 [m]")
        require(self.width > 0, "width", self.width, "> 0 [m]")
        require(0 <= self.upstream < 1, "upstream", self.upstream, "in [0, 1)")
        require(self.spacing > 0, "spacing", self.spacing, "> 0 [m]")
        require(self.length >= 2 * self.spacing and self.width >= 2 * self.spacing, "spacing",
                self.spacing, "<= half the patch length and width "
                f"({min(self.length, self.width) / 2:g} m), so that the trench map has at least "
                "one bin")
        require(self.impactor_particles >= 1, "impactor_particles", self.impactor_particles,
                ">= 1")
        for name, t in self.layers:
            require(name in MATERIALS, "layer material", name, f"one of {tuple(MATERIALS)}")
            require(t > 0, f"{name} thickness", t, "> 0 [m]")
        for mat, rf, off in self.cores:
            require(mat in MATERIALS, "core material", mat, f"one of {tuple(MATERIALS)}")
            require(0 < rf < 1 and abs(off) + rf <= 1, "core radius/offset", (rf, off),
                    "radius fraction in (0, 1) and |offset| + radius <= 1")
        require(self.height > 0, "height", self.height, "> 0 [m]")
        require(self.mpm_duration > 0, "mpm_duration", self.mpm_duration, "> 0 [s]")
        require(0 < self.courant <= 1, "courant", self.courant, "in (0, 1]")
        require(self.t_end > self.mpm_duration, "t_end", self.t_end,
                f"> mpm_duration ({self.mpm_duration} s)")
        require(self.dtype in ("float32", "float64"), "dtype", self.dtype, "float32 or float64")
        require(self.strength in STRENGTH_MODELS, "strength", self.strength,
                f"one of {STRENGTH_MODELS}")

    @property
    def thickness(self) -> float:
        return float(sum(self.layer_thicknesses))

    @property
    def layer_thicknesses(self) -> tuple[float, ...]:
        return tuple(t for _, t in self.layers)

    @property
    def dx(self) -> float:
        return self.cell or 2 * self.spacing

    def nominal(self) -> ImpactParams:
        return impact_params(self.nominal_angle, self.nominal_speed, self.nominal_mass,
                             self.nominal_density)


# ----------------------------------------------------------------------------- geometry
def site_axes(latitude, longitude, azimuth):
    """Unit vectors of the site frame's x (along track), y (across), z (up), in the
    planet-centred frame, as the rows of a 3 x 3 matrix."""
    up, north, east = ap.local_frame(latitude, longitude)
    along = jnp.cos(azimuth) * north + jnp.sin(azimuth) * east
    return jnp.stack([along, jnp.cross(up, along), up])


def to_planet(x, axes, R):
    """Site-frame positions -> planet-centred."""
    centre = jnp.broadcast_to(jnp.asarray([0.0, 0.0, R], x.dtype), x.shape)
    return (x + centre) @ axes.astype(x.dtype)


def to_site(r, axes, R):
    x = r @ axes.T.astype(r.dtype)
    return x - jnp.broadcast_to(jnp.asarray([0.0, 0.0, R], r.dtype), x.shape)


def _surface_point(s, w, r, R):
    """Site-frame point at arc ``s`` along and ``w`` across the track, radius ``r``."""
    phi, lam = s / R, w / R
    u = np.stack([np.sin(phi) * np.cos(lam), np.sin(lam), np.cos(phi) * np.cos(lam)], -1)
    return u * r[..., None] - np.array([0.0, 0.0, R])


class Patch(NamedTuple):
    x: np.ndarray  # (n, 3) site frame
    volume: np.ndarray
    material: np.ndarray  # index into the config's material list
    bin: np.ndarray  # (s, w) surface bin of each particle's column
    bins: tuple[int, int]
    s_edges: np.ndarray
    w_edges: np.ndarray
    top_sub: float  # sub-spacing of the top layer [m]
    row: np.ndarray  # particle row (index into :func:`patch_rows`) of each particle


def patch_rows(cfg: GrazingConfig) -> tuple[tuple[int, int, int], ...]:
    """``(layer, j, k)`` of every particle row, top down: row ``j`` of the ``k`` rows that
    cut layer ``layer`` (``k = max(1, round(thickness / spacing))``, so that every layer
    exists)."""
    return tuple((i, j, max(1, round(t / cfg.spacing))) for i, (_, t) in enumerate(cfg.layers)
                 for j in range(max(1, round(t / cfg.spacing))))


def row_depths(cfg: GrazingConfig, thickness, xp=np):
    """Depth of the centre of every particle row and the rows' thicknesses [m] for layer
    thicknesses ``thickness`` (NumPy, or ``xp=jnp``: traced and differentiable)."""
    tops, top = [], 0.0
    for i in range(len(cfg.layers)):
        tops.append(top)
        top = top + thickness[i]
    rows = patch_rows(cfg)
    return (xp.stack([tops[i] + (j + 0.5) * thickness[i] / k for i, j, k in rows]),
            xp.stack([thickness[i] / k for i, _, k in rows]))


@functools.lru_cache(maxsize=8)
def patch(cfg: GrazingConfig) -> Patch:
    """The layered curved slab: columns on a (s, w) lattice of ``spacing``, each layer cut
    into particle rows (:func:`patch_rows`)."""
    R, h = SI["mars_radius"], cfg.spacing
    ns, nw = max(1, round(cfg.length / h)), max(1, round(cfg.width / h))
    s_edges = -cfg.upstream * cfg.length + h * np.arange(ns + 1)
    w_edges = -0.5 * nw * h + h * np.arange(nw + 1)
    sc, wc = 0.5 * (s_edges[1:] + s_edges[:-1]), 0.5 * (w_edges[1:] + w_edges[:-1])
    S, W = np.meshgrid(sc, wc, indexing="ij")
    names = material_names(cfg)
    depth, dr = row_depths(cfg, np.array(cfg.layer_thicknesses))
    xs, vols, mats, bins, row_ids = [], [], [], [], []
    for r, (i, _, _) in enumerate(patch_rows(cfg)):
        d = depth[r]
        xs.append(_surface_point(S, W, np.full(S.shape, R - d), R).reshape(-1, 3))
        vols.append(np.full(S.size, h * h * dr[r] * ((R - d) / R) ** 2))
        mats.append(np.full(S.size, names.index(cfg.layers[i][0])))
        bins.append(np.arange(S.size))
        row_ids.append(np.full(S.size, r))
    return Patch(np.concatenate(xs), np.concatenate(vols), np.concatenate(mats).astype(np.int32),
                 np.concatenate(bins).astype(np.int32), (ns, nw), s_edges, w_edges, float(dr[0]),
                 np.concatenate(row_ids).astype(np.int32))


def material_names(cfg: GrazingConfig) -> tuple[str, ...]:
    names = [n for n, _ in cfg.layers] + [cfg.impactor_material] + [m for m, _, _ in cfg.cores]
    return tuple(dict.fromkeys(names))


@functools.lru_cache(maxsize=8)
def unit_ball(n: int) -> np.ndarray:
    """``n`` points filling the unit ball evenly: the ``n`` lattice points nearest the centre
    of a cubic lattice scaled so that each stands for an equal share of the volume."""
    a = (4 * np.pi / 3 / n) ** (1 / 3)  # lattice constant for volume 4/3 pi over n points
    k = int(np.ceil(1.5 / a)) + 1
    g = (np.arange(-k, k + 1) + 0.5) * a
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    d = np.linalg.norm(pts, axis=-1)
    return pts[np.argsort(d, kind="stable")[:n]]


def impactor_materials(cfg: GrazingConfig) -> np.ndarray:
    names = material_names(cfg)
    u = unit_ball(cfg.impactor_particles)
    mat = np.full(len(u), names.index(cfg.impactor_material), np.int32)
    for m, rf, off in cfg.cores:  # cores along the track axis (the seed's Fig. 6)
        inside = np.linalg.norm(u - np.array([off, 0.0, 0.0]), axis=-1) < rf
        mat[inside] = names.index(m)
    return mat


@functools.lru_cache(maxsize=8)
def grid_for(cfg: GrazingConfig) -> Grid:
    """A grid covering the patch, the impactor at zone entry (nominal parameters) and
    ``height`` above the surface, with ``margin`` free cells."""
    p = patch(cfg)
    dx = cfg.dx
    r_i = (3 * cfg.nominal_mass / (4 * math.pi * cfg.nominal_density)) ** (1 / 3)
    entry = cfg.zone_radius + 2 * r_i
    lo = np.minimum(p.x.min(0), [-entry - r_i, -r_i, 0.0])
    hi = np.maximum(p.x.max(0), [r_i, r_i, cfg.height])
    hi[2] = max(hi[2], entry + 2 * r_i)
    lo = lo - (cfg.margin + 0.5) * dx
    hi = hi + (cfg.margin + 0.5) * dx
    cells = np.ceil((hi - lo) / dx).astype(int)
    return Grid(tuple(lo), dx, tuple(int(c) for c in cells))


def materials(cfg: GrazingConfig, dtype) -> LinearElastic:
    names = material_names(cfg)
    E, nu, rho = zip(*(MATERIALS[n] for n in names))
    return LinearElastic(E, nu, rho, names=names, dtype=dtype)


@functools.lru_cache(maxsize=32)
def stable_dt(cfg: GrazingConfig) -> float:
    """``C dx / (c_p,max + v)`` with ``v`` 1.5 times the nominal impact speed plus the
    escape speed: ejecta can outrun the impactor, and the step is static."""
    from .materials import lame

    c = max(math.sqrt((sum(lame(E, nu)) + lame(E, nu)[1]) / rho)
            for E, nu, rho in (MATERIALS[n] for n in material_names(cfg)))
    return cfg.courant * cfg.dx / (c + 1.5 * cfg.nominal_speed + SI["mars_escape_speed"])


def n_steps(cfg: GrazingConfig) -> int:
    return max(1, math.ceil(cfg.mpm_duration / stable_dt(cfg)))


# -------------------------------------------------------------------- coupled MPM state
class Coupled(eqx.Module):
    state: State
    phase: Int[Array, " n"]  # ON_GRID, FREE or LANDED


def strength_for(cfg: GrazingConfig, dtype) -> DruckerPrager | None:
    if cfg.strength == "elastic":
        return None
    return DruckerPrager(*zip(*(STRENGTH[n] for n in material_names(cfg))), dtype=dtype)


def model_for(cfg: GrazingConfig, jvp: str = "autodiff", vjp: str = "autodiff",
              props: Properties | None = None) -> MPM:
    """The MPM model of the impact zone (``jvp``, ``vjp``: see :class:`jaxmpm.MPM`;
    ``simulate`` uses the fused rules), with the materials of ``props`` if given."""
    dtype = jnp.dtype(cfg.dtype)
    R = SI["mars_radius"]
    with jax.ensure_compile_time_eval():
        centre = jnp.asarray([0.0, 0.0, -R], dtype)
        if props is None:
            mats, strength = materials(cfg, dtype), strength_for(cfg, dtype)
            bottom = R - cfg.thickness
        else:
            check_properties(cfg, props)
            # in the run's dtype (a float64 table would promote the float32 step)
            mats, strength = jax.tree.map(lambda a: a.astype(dtype),
                                          (props.elastic, props.strength))
            bottom = R - cfg.thickness - jnp.sum(props.layers - jnp.asarray(
                cfg.layer_thicknesses, props.layers.dtype))
    grid = grid_for(cfg)
    return MPM(grid=grid, materials=mats, body_force=PointMassGravity(centre, SI["mars_gm"], dtype),
               boundaries=(ReflectingSphere(centre, bottom, dtype),),
               dt=stable_dt(cfg), mass_cutoff=1e-9 * float(
                   np.min(patch(cfg).volume) * min(MATERIALS[n][2] for n in mats.names)),
               scheme="musl", checks=True, strength=strength, jvp=jvp, vjp=vjp)


def _lithostatic(depth, n, rho, thickness, nu, xp=np):
    """Voigt stress from the weight of the layers above (densities ``rho``, thicknesses
    ``thickness``, top down) at ``depth``: vertical ``sigma_v`` along the local radial unit
    ``n``, horizontal ``K0 sigma_v`` with ``K0 = nu / (1 - nu)``."""
    g = SI["mars_gm"] / SI["mars_radius"] ** 2
    sv = xp.zeros(depth.shape, depth.dtype)
    top = 0.0
    for i in range(len(thickness)):
        sv = sv - rho[i] * g * xp.clip(depth - top, 0.0, thickness[i])
        top = top + thickness[i]
    sh = nu / (1 - nu) * sv
    sig = sh[:, None, None] * (xp.eye(3, dtype=n.dtype)[None] - n[:, :, None] * n[:, None, :]) + \
        sv[:, None, None] * n[:, :, None] * n[:, None, :]
    return xp.stack([sig[:, 0, 0], sig[:, 1, 1], sig[:, 2, 2], sig[:, 1, 2], sig[:, 2, 0],
                     sig[:, 0, 1]], -1)


def _radial(x):
    """Depth below the surface and the outward radial unit vector of site-frame points."""
    R = SI["mars_radius"]
    rc = x + np.array([0.0, 0.0, R])
    r = np.linalg.norm(rc, axis=-1)
    return R - r, rc / r[:, None]


def _geostatic(cfg, x, material, dtype):
    """Lithostatic initial stress of the table's materials (see :func:`_lithostatic`)."""
    names = material_names(cfg)
    depth, n = _radial(x)
    rho = [MATERIALS[name][2] for name, _ in cfg.layers]
    nu = np.array([MATERIALS[m][1] for m in names])[material]
    return jnp.asarray(_lithostatic(depth, n, rho, cfg.layer_thicknesses, nu), dtype)


class Properties(eqx.Module):
    """The materials and the layering of a run as differentiable arrays, for ``simulate``'s
    ``properties=`` (fits of material constants and layer thicknesses, by reverse mode).

    Attributes:
        elastic: E, nu, rho, one row per material of :func:`material_names` (the layers',
            then the impactor's and its cores').  The impactor's mass and bulk density are
            :class:`ImpactParams`; its materials' densities only share its mass among
            cores (and enter the CFL check), so without cores they change nothing.
        strength: the Drucker-Prager table, the same rows (None with ``strength="elastic"``).
        layers: thickness [m] of each layer of ``cfg.layers``, top down.  Each layer keeps
            its number of particle rows (from the configuration's thicknesses): the rows
            move, thin or thicken with it, and so do their masses and lithostatic stress;
            the reflecting sphere moves with the patch's bottom.  For large changes set
            ``cfg.layers`` near the values instead, so that rows stay about a spacing thick
            (at seed scale each layer is one row); the trench threshold and the smoothing
            temperature also follow ``cfg.layers``.

    Values are checked (with the parameter and its valid range) wherever they are concrete
    when ``simulate`` is traced: built by :func:`properties`, passed eagerly, or closed
    over.  Traced values (the ones being differentiated or vmapped) are checked in the
    run: a thickness <= 0, a patch below the grid, NaNs and the CFL condition stop it.
    """

    elastic: LinearElastic
    strength: DruckerPrager | None
    layers: Float[Array, " layers"]


def properties(cfg: GrazingConfig, dtype=None) -> Properties:
    """The configuration's own properties (the material tables, ``cfg.layers``), in
    ``dtype`` (default the run's; ``simulate`` casts them to it)."""
    dtype = jnp.dtype(dtype or cfg.dtype)
    return Properties(elastic=materials(cfg, dtype), strength=strength_for(cfg, dtype),
                      layers=jnp.asarray(cfg.layer_thicknesses, dtype))


def _concrete(a):
    try:
        return np.asarray(a)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None


def check_properties(cfg: GrazingConfig, props: Properties) -> None:
    """Refuse properties that do not fit ``cfg`` or the run (shapes always; values where
    they are concrete, i.e. before anything is traced), with the parameter and valid range."""

    if not isinstance(props, Properties):
        raise ConfigError(f"properties must be a jaxmpm.grazing.Properties (from "
                          f"grazing.properties(cfg)), got {type(props).__name__}")
    names = material_names(cfg)
    require(props.elastic.names == names, "properties.elastic names", props.elastic.names,
            f"the configuration's materials {names}, in that order")
    for f in ("youngs_modulus", "poissons_ratio", "density"):
        require(jnp.shape(getattr(props.elastic, f)) == (len(names),), f"properties.elastic.{f} "
                "shape", jnp.shape(getattr(props.elastic, f)), f"({len(names)},), one per material")
    if cfg.strength == "elastic":
        require(props.strength is None, "properties.strength", type(props.strength).__name__,
                "None for strength = 'elastic'")
    else:
        require(isinstance(props.strength, DruckerPrager), "properties.strength",
                type(props.strength).__name__, f"a DruckerPrager table for strength = "
                f"{cfg.strength!r}")
        for f in ("cohesion", "friction", "yield_max", "tension"):
            require(jnp.shape(getattr(props.strength, f)) == (len(names),),
                    f"properties.strength.{f} shape", jnp.shape(getattr(props.strength, f)),
                    f"({len(names)},), one per material")
    require(jnp.shape(props.layers) == (len(cfg.layers),), "properties.layers shape",
            jnp.shape(props.layers), f"({len(cfg.layers)},), one thickness per layer")
    with jax.ensure_compile_time_eval():  # concrete values are checked even under a trace
        _check_property_values(cfg, props, names)


def _check_property_values(cfg, props, names):
    from .mpm import MAX_COURANT

    def each(group, ranges):
        for f, ok, valid in ranges:
            a = _concrete(getattr(getattr(props, group), f))
            if a is None:
                continue
            for name, v in zip(names, np.asarray(a, np.float64)):
                require(bool(ok(v)), f"properties.{group}.{f}[{name}]", float(v), valid)

    each("elastic", ELASTIC_RANGES)
    el = [_concrete(getattr(props.elastic, f)) for f in ("youngs_modulus", "poissons_ratio",
                                                          "density")]
    if all(a is not None for a in el):
        cp = np.asarray(LinearElastic(*el, names=names).p_wave_speed())
        limit = MAX_COURANT * cfg.dx / stable_dt(cfg)
        i = int(np.argmax(cp))
        require(cp[i] + cfg.nominal_speed < limit, f"p-wave speed of {names[i]} "
                "(properties.elastic)", f"{cp[i]:.6g} m/s", f"< {limit - cfg.nominal_speed:.6g} "
                "m/s: dx / dt of the configuration's time step (set from its own materials) "
                "less the nominal impact speed, the CFL condition; lower courant to allow "
                "stiffer or lighter materials")
    if props.strength is not None:
        each("strength", STRENGTH_RANGES)
    t = _concrete(props.layers)
    if t is not None:
        for (name, _), ti in zip(cfg.layers, t):
            require(bool(np.isfinite(ti) and ti > 0), f"properties.layers ({name} thickness)",
                    float(ti), "> 0 [m]")
        # the patch's bottom (the reflecting sphere) under every column must be on the grid
        x = patch(cfg).x
        depth0, n = _radial(x)
        bottom = x - n * (float(np.sum(t)) - depth0)[:, None]
        inside = np.asarray(grid_for(cfg).contains(bottom))
        require(bool(inside.all()), "properties.layers (total thickness)", float(t.sum()),
                f"at most about {cfg.thickness + cfg.margin * cfg.dx:g} m, so that the "
                f"patch's bottom stays on the MPM grid, which is sized from cfg.layers "
                f"({cfg.thickness:g} m) with {cfg.margin} free cells of {cfg.dx:g} m")


def _patch_state(cfg: GrazingConfig, props: Properties):
    """Positions, volumes, masses and lithostatic stress of the patch particles for
    ``props`` (differentiable in them; exactly the configuration's patch for its own), in
    float64 when it is enabled (as the configuration's patch), else in the run's dtype."""
    dtype = jnp.float64 if jax.config.jax_enable_x64 else jnp.dtype(cfg.dtype)
    p = patch(cfg)
    R = SI["mars_radius"]
    el = props.elastic
    t = eqx.error_if(props.layers.astype(dtype), ~jnp.all(props.layers > 0),
                     "jaxmpm: a layer thickness in properties.layers is <= 0 or NaN")
    bad = ~jnp.all(jnp.stack([jnp.all(ok(getattr(el, f))) for f, ok, _ in ELASTIC_RANGES]))
    t = eqx.error_if(t, bad, "jaxmpm: properties.elastic out of range (E > 0, rho > 0 and nu "
                     "in (-1, 0.5) per material) or NaN")
    t0 = np.array(cfg.layer_thicknesses)
    d0, dr0 = row_depths(cfg, t0)
    # depth is linear in the thicknesses: the change of each row's depth and thickness
    dd, ddr = (a[p.row] for a in row_depths(cfg, t - jnp.asarray(t0, dtype), jnp))
    depth0, n = _radial(p.x)

    def c(a):
        return jnp.asarray(a, dtype)

    x = c(p.x) - c(n) * dd[:, None]
    # a row's volume scales with its thickness and with r^2 (the columns' solid angle)
    volume = c(p.volume) * (1.0 + ddr / c(dr0[p.row])) * (1.0 - dd / c(R - d0[p.row])) ** 2
    rho = el.density.astype(dtype)
    mass = volume * rho[p.material]
    layer_ids = np.array([material_names(cfg).index(name) for name, _ in cfg.layers])
    stress = _lithostatic(c(depth0) + dd, c(n), rho[layer_ids],
                          [t[i] for i in range(len(cfg.layers))],
                          el.poissons_ratio.astype(dtype)[p.material], jnp)
    return x, volume, mass, stress


class Start(NamedTuple):
    coupled: Coupled
    entry_time: Array  # [s] from first contact (negative)
    axes: Array  # site-frame axes in the planet frame
    n_patch: int


def initial(params: ImpactParams, cfg: GrazingConfig, adjoint=None,
            props: Properties | None = None) -> Start:
    """Patch at rest (geostatic stress) and the impactor at zone entry, in the site frame.

    ``adjoint``: the diffrax adjoint of the approach (``diffrax.ForwardMode()`` for jvp);
    ``props``: materials and layering (:class:`Properties`; None: the configuration's)."""
    if props is not None:
        check_properties(cfg, props)  # before the approach is traced
    dtype = jnp.dtype(cfg.dtype)
    R = SI["mars_radius"]
    p = patch(cfg)
    imp = ap.Impactor(angle=params.angle, speed=params.speed, azimuth=params.azimuth,
                      mass=params.mass, density=params.density,
                      latitude=jnp.asarray(cfg.latitude), longitude=jnp.asarray(cfg.longitude))
    a = ap.approach(imp, start_distance=cfg.start_distance, zone_radius=cfg.zone_radius,
                    rtol=1e-10, adjoint=adjoint)
    axes = site_axes(jnp.asarray(cfg.latitude), jnp.asarray(cfg.longitude), params.azimuth)
    centre = to_site(a.entry_r[None], axes, R)[0]
    v_site = a.entry_v @ axes.T
    r_i = ap.impactor_radius(params.mass, params.density)
    unit = jnp.asarray(unit_ball(cfg.impactor_particles))
    xi = centre[None] + r_i * unit
    n_i = cfg.impactor_particles
    mat_i = impactor_materials(cfg)
    # the cores are denser: particle masses follow the material densities, scaled so that
    # the impactor has the requested mass (bulk density = mass / volume)
    rho_all = (jnp.asarray([MATERIALS[n][2] for n in material_names(cfg)]) if props is None
               else props.elastic.density.astype(params.mass.dtype))
    rho = rho_all[mat_i]
    vol_i = jnp.full(n_i, 4 / 3 * jnp.pi * r_i**3 / n_i)
    m_i = params.mass * rho / jnp.sum(rho)
    if props is None:
        rho_layers = np.array([MATERIALS[n][2] for n in material_names(cfg)])
        xp, vp, mp = jnp.asarray(p.x), jnp.asarray(p.volume), jnp.asarray(
            p.volume * rho_layers[p.material])
        sp = _geostatic(cfg, p.x, p.material, jnp.float64)
    else:
        xp, vp, mp, sp = _patch_state(cfg, props)
    x = jnp.concatenate([xp.astype(dtype), xi.astype(dtype)])
    v = jnp.concatenate([jnp.zeros_like(jnp.asarray(p.x)), jnp.broadcast_to(v_site, (n_i, 3))])
    mass = jnp.concatenate([mp.astype(dtype), m_i.astype(dtype)])
    volume = jnp.concatenate([vp.astype(dtype), vol_i.astype(dtype)])
    stress = jnp.concatenate([sp.astype(dtype), jnp.zeros((n_i, 6), dtype)])
    parts = Particles(x=x, v=v.astype(dtype), mass=mass.astype(dtype),
                      volume=volume.astype(dtype), stress=stress.astype(dtype),
                      material=jnp.concatenate([jnp.asarray(p.material), jnp.asarray(mat_i)]))
    st = State(particles=parts, time=a.entry_time.astype(dtype), step=jnp.zeros((), jnp.int32))
    grid = grid_for(cfg)
    x = eqx.error_if(x, ~jnp.all(grid.contains(xi.astype(dtype))),
                     "jaxmpm: the impactor at zone entry lies outside the MPM grid; raise "
                     "height or zone_radius, or move the nominal parameters closer")
    if props is not None:
        x = eqx.error_if(x, ~jnp.all(grid.contains(x[:len(p.x)])),
                         "jaxmpm: patch particles lie below the MPM grid (properties.layers "
                         "thicker than the configuration's layers by more than the grid margin)")
    st = eqx.tree_at(lambda q: q.particles.x, st, x)
    phase = jnp.zeros(x.shape[0], jnp.int32)
    return Start(Coupled(st, phase), a.entry_time, axes, len(p.x))




def coupled_step(model: MPM, c: Coupled) -> Coupled:
    """One step: MPM for the particles on the grid, kick-drift-kick for the free ones,
    landing for free ones that fall below the surface."""
    p = c.state.particles
    R = SI["mars_radius"]
    on = model.grid.contains(p.x) & (c.phase != LANDED)
    new = step(model, c.state, active=on)
    free = ~on & (c.phase != LANDED)
    xk, vk = kdk(model.body_force, p.x, p.v, model.dt)
    x = jnp.where(free[:, None], xk, new.particles.x)
    v = jnp.where(free[:, None], vk, new.particles.v)
    rc = x + jnp.asarray([0.0, 0.0, R], x.dtype)[None]  # from the planet centre
    landed = (c.phase == LANDED) | (free & (jnp.sum(rc * rc, -1) < R * R))
    v = jnp.where(landed[:, None], 0.0, v)
    phase = jnp.where(landed, LANDED, jnp.where(model.grid.contains(x), ON_GRID, FREE))
    parts = eqx.tree_at(lambda q: (q.x, q.v), new.particles, (x, v))
    return Coupled(State(parts, new.time, new.step), phase.astype(jnp.int32))


def budget(c: Coupled) -> dict[str, Array]:
    """Mass on the grid, in free flight and landed; total momentum (for the budgets)."""
    p = c.state.particles
    m = p.mass.astype(jnp.float64) if jax.config.jax_enable_x64 else p.mass
    return {"time": c.state.time,
            "mass_on_grid": jnp.sum(jnp.where(c.phase == ON_GRID, m, 0.0)),
            "mass_free": jnp.sum(jnp.where(c.phase == FREE, m, 0.0)),
            "mass_landed": jnp.sum(jnp.where(c.phase == LANDED, m, 0.0)),
            "momentum": jnp.sum(m[:, None] * p.v.astype(m.dtype), 0)}


# -------------------------------------------------------------------------- the outcome
def elongation(depth, s_centres, w_centres):
    """Depth-weighted elongation of the excavation: ``sqrt(var_s / var_w)`` of the depth map
    (1 for a round crater; above 1 when stretched along the track)."""
    wgt = depth / jnp.maximum(jnp.sum(depth), 1e-30)
    S, W = jnp.meshgrid(s_centres, w_centres, indexing="ij")
    ms, mw = jnp.sum(wgt * S), jnp.sum(wgt * W)
    return jnp.sqrt(jnp.sum(wgt * (S - ms) ** 2) / jnp.maximum(jnp.sum(wgt * (W - mw) ** 2),
                                                                  1e-30))


class Trench(NamedTuple):
    depth: Array  # (ns, nw) excavation depth map [m]: original surface minus final surface
    top_material: Array  # (ns, nw) material of the top particle at the end (-1: none)
    s_centres: Array  # bin centres along the track [m]
    w_centres: Array
    width: Array  # (ns,) width of the trench along the track [m]
    length: Array  # [m]
    max_depth: Array  # [m]
    volume: Array  # excavated volume [m^3]
    ice_exposed_area: Array  # [m^2]
    soft_volume: Array  # smooth excavated volume (soft maximum per column) [m^3]
    smooth_depth: Array  # (ns, nw) depth map smooth in the particle positions [m]


def trench_bins(cfg: GrazingConfig):
    """Edges (along, across) of the trench-map bins: two particle spacings, so that every
    bin holds several columns and a small sideways shift empties none."""
    p = patch(cfg)
    return p.s_edges[::2], p.w_edges[::2]


def _surface_coordinates(x, n_patch):
    """Arc along (s) and across (w) the track and altitude of the patch particles [m], in
    float64 when it is enabled."""
    R = SI["mars_radius"]
    xp = x[:n_patch].astype(jnp.float64) if jax.config.jax_enable_x64 else x[:n_patch]
    r = xp + jnp.asarray([0.0, 0.0, R], xp.dtype)[None]
    rn = jnp.linalg.norm(r, axis=-1)
    s = R * jnp.arctan2(r[:, 0], r[:, 2])
    w = R * jnp.arcsin(jnp.clip(r[:, 1] / rn, -1, 1))
    return s, w, rn - R


def _columns(cfg, x, alive, n_patch):
    """Top altitude of the patch in every surface bin (bins by current position)."""
    s_edges, w_edges = trench_bins(cfg)
    ns, nw = len(s_edges) - 1, len(w_edges) - 1
    bin_size = float(s_edges[1] - s_edges[0])
    s, w, alt = _surface_coordinates(x, n_patch)
    i = jnp.floor((s - s_edges[0]) / bin_size).astype(jnp.int32)
    j = jnp.floor((w - w_edges[0]) / bin_size).astype(jnp.int32)
    ok = alive & (i >= 0) & (i < ns) & (j >= 0) & (j < nw)
    b = jnp.where(ok, i * nw + j, ns * nw)
    top = jax.ops.segment_max(jnp.where(ok, alt, -jnp.inf), b, ns * nw + 1)[:-1]
    return top.reshape(ns, nw), b, alt


def _surface(cfg, c: Coupled, n_patch: int):
    """Top altitude per bin of what rests on the ground: patch particles on the grid, not
    airborne; an empty column counts as dug to the bottom of the patch."""
    x = c.state.particles.x
    _, _, alt_now = _columns(cfg, x, jnp.ones(n_patch, bool), n_patch)
    resting = (c.phase[:n_patch] == ON_GRID) & (alt_now < 2 * cfg.spacing)
    top, b, alt = _columns(cfg, x, resting, n_patch)
    return jnp.where(jnp.isfinite(top), top, -cfg.thickness), b, alt, resting


#: Fields of :class:`GrazingConfig` that only the free flights (or the reverse mode's
#: checkpointing) read: the control run does not depend on them.
FLIGHT_FIELDS = ("checkpoints", "j2", "rtol", "atol", "margin_capture")


def control_state(cfg: GrazingConfig) -> dict[str, np.ndarray]:
    """Patch positions ("x"), phases and surfaces (hard "surface" and "smooth_surface" per
    trench bin) at the end of the MPM phase *without* an impactor (a
    control run of the same patch, grid and steps).  A slab a cell or two thick settles
    elastically under its own weight by a fraction of a cell at seed resolution; measuring
    the trench against the control removes that numerical settling from the excavation
    depth.

    It depends on the configuration only, is computed once and cached, and shared by
    configurations that differ in :data:`FLIGHT_FIELDS` only (a reverse-mode fit's
    ``checkpoints="sqrt"`` reuses the forward run's control).  It runs in a worker thread
    because ``simulate`` may call it while being traced (JAX's trace is per thread).
    """
    defaults = GrazingConfig.__dataclass_fields__
    return _control_state(dataclasses.replace(cfg, **{k: defaults[k].default
                                                      for k in FLIGHT_FIELDS}))


@functools.lru_cache(maxsize=8)
def _control_state(cfg: GrazingConfig) -> dict[str, np.ndarray]:
    import concurrent.futures

    def run():
        final, n_patch = control_run(cfg)
        return {"x": np.asarray(final.state.particles.x[:n_patch]),
                "phase": np.asarray(final.phase[:n_patch]),
                **{k: np.asarray(v) for k, v in control_surfaces(cfg, final, n_patch).items()}}

    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        return pool.submit(run).result()


def control_run(cfg: GrazingConfig, props: Properties | None = None, jvp: str = "autodiff",
                vjp: str = "autodiff", checkpoints=None) -> tuple[Coupled, int]:
    """The control run (the patch alone, the impactor's particles held as landed): its final
    state and the number of patch particles.  Jitted when ``props`` is None (the cached
    :func:`control_state`); traced as part of ``simulate`` for other properties."""
    start = initial(cfg.nominal(), cfg, props=props)
    n_patch = start.n_patch
    c = start.coupled
    c = eqx.tree_at(lambda q: q.phase, c, c.phase.at[n_patch:].set(LANDED))
    model = model_for(cfg, jvp, vjp, props)
    run = repeated(lambda c: coupled_step(model, c), n_steps(cfg), checkpoints, light_step=True)
    return (jax.jit(run)(c) if props is None else run(c)), n_patch


def control_surfaces(cfg: GrazingConfig, final: Coupled, n_patch: int) -> dict[str, Array]:
    """Hard ("surface") and smooth ("smooth_surface") top altitude per trench bin."""
    return {"surface": _surface(cfg, final, n_patch)[0],
            "smooth_surface": smooth_surface(cfg, final.state.particles.x, final.phase, n_patch)}


def control_surface(cfg: GrazingConfig) -> np.ndarray:
    """Top altitude per trench bin of the control run (see :func:`control_state`)."""
    return control_state(cfg)["surface"]


def _bspline(t):
    """Quadratic B-spline of ``t`` in bin units (support (-1.5, 1.5), partition of unity)."""
    a = jnp.abs(t)
    return jnp.where(a < 0.5, 0.75 - a * a, jnp.where(a < 1.5, 0.5 * (1.5 - a) ** 2, 0.0))


def smooth_surface(cfg: GrazingConfig, x, phase, n_patch: int):
    """A surface altitude per trench bin that is a smooth function of the particle
    positions (for losses and gradients; :func:`trench`'s map is piecewise constant in
    them, as particles change bins).

    Each patch particle on the grid and near the ground (weight 1 below one spacing of
    altitude, 0 above three, smooth between) spreads over the 3 x 3 bins about it with
    quadratic B-spline weights ``K``; a bin's top is the weighted log-sum-exp
    ``T log(sum_p K_p exp(alt_p / T) + exp(-thickness / T))`` at temperature ``T`` = half
    the trench threshold (the last term: an empty bin is dug to the bottom of the patch).
    """
    s_edges, w_edges = trench_bins(cfg)
    ns, nw = len(s_edges) - 1, len(w_edges) - 1
    b = float(s_edges[1] - s_edges[0])
    s, w, alt = _surface_coordinates(x, n_patch)
    ts, tw = (s - s_edges[0]) / b - 0.5, (w - w_edges[0]) / b - 0.5  # in bin-centre units
    i0 = jax.lax.stop_gradient(jnp.floor(ts + 0.5)).astype(jnp.int32)
    j0 = jax.lax.stop_gradient(jnp.floor(tw + 0.5)).astype(jnp.int32)
    sp = cfg.spacing
    u = jnp.clip((3 * sp - alt) / (2 * sp), 0.0, 1.0)
    near = jnp.where(phase[:n_patch] == ON_GRID, u * u * (3 - 2 * u), 0.0)
    T = 0.5 * (cfg.trench_threshold or 0.5 * patch(cfg).top_sub)
    ref = jax.lax.stop_gradient(jnp.max(jnp.where(near > 0, alt, -cfg.thickness)))
    e = near * jnp.exp((alt - ref) / T)
    acc = jnp.zeros(ns * nw + 1, alt.dtype)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            i, j = i0 + di, j0 + dj
            k = _bspline(ts - i.astype(ts.dtype)) * _bspline(tw - j.astype(tw.dtype))
            ok = (i >= 0) & (i < ns) & (j >= 0) & (j < nw)
            acc = acc.at[jnp.where(ok, i * nw + j, ns * nw)].add(jnp.where(ok, k * e, 0.0))
    floor = jnp.exp((-cfg.thickness - ref) / T)
    return (ref + T * jnp.log(acc[:-1] + floor)).reshape(ns, nw)


def smooth_depth(cfg: GrazingConfig, c: Coupled, n_patch: int, control=None):
    """Excavation depth per trench bin, smooth in the particle positions: the control's
    smooth surface minus this state's, through a softplus at temperature ``T`` (see
    :func:`smooth_surface`; zero-biased on untouched ground, where both agree).
    ``control``: :func:`control_surfaces` of another control run (None: the cached one)."""
    T = 0.5 * (cfg.trench_threshold or 0.5 * patch(cfg).top_sub)
    top = smooth_surface(cfg, c.state.particles.x, c.phase, n_patch)
    top0 = jnp.asarray((control or control_state(cfg))["smooth_surface"], top.dtype)
    return T * jax.nn.softplus((top0 - top) / T) - T * np.log(2.0)


def trench(cfg: GrazingConfig, c: Coupled, n_patch: int, control=None) -> Trench:
    """The trench of state ``c`` against the control surface (see :func:`control_surface`;
    ``control``: :func:`control_surfaces` of another control run)."""
    p = patch(cfg)
    s_edges, w_edges = trench_bins(cfg)
    ns, nw = len(s_edges) - 1, len(w_edges) - 1
    bin_size = float(s_edges[1] - s_edges[0])
    top0 = jnp.asarray(control_surface(cfg) if control is None else control["surface"])
    top1, b, alt, resting = _surface(cfg, c, n_patch)
    depth = jnp.maximum(top0 - top1, 0.0)
    # material on top: the particle whose altitude is the column maximum
    mat = jnp.asarray(p.material)
    is_top = resting & (alt >= top1.reshape(-1)[jnp.minimum(b, ns * nw - 1)] - 1e-6)
    top_mat = jax.ops.segment_max(jnp.where(is_top, mat, -1), b, ns * nw + 1)[:-1].reshape(ns, nw)
    thr = cfg.trench_threshold or 0.5 * p.top_sub
    dug = depth > thr
    width = jnp.sum(dug, axis=1).astype(depth.dtype) * bin_size
    rows = jnp.nonzero(jnp.any(dug, axis=1), size=ns, fill_value=-1)[0]
    first = jnp.min(jnp.where(rows >= 0, rows, ns))
    last = jnp.max(rows)
    length = jnp.where(last >= 0, (last - first + 1).astype(depth.dtype) * bin_size, 0.0)
    area = bin_size**2
    names = material_names(cfg)
    ice = names.index("ice") if "ice" in names else -2
    # smooth counterpart for gradients: a log-sum-exp top per column (temperature T, half
    # the depth threshold) and a softplus depth
    T = 0.5 * (cfg.trench_threshold or 0.5 * p.top_sub)
    nb = ns * nw
    ref = jax.lax.stop_gradient(top1.reshape(-1))[jnp.minimum(b, nb - 1)]
    use = resting & (b < nb)  # for these alt <= ref (ref is their column's maximum)
    z = jnp.where(use, jnp.exp(jnp.where(use, (alt - ref) / T, 0.0)), 0.0)
    lse = jax.ops.segment_sum(z, b, nb + 1)[:-1]
    has = lse > 0
    top_soft = jnp.where(has, jax.lax.stop_gradient(top1.reshape(-1)) + T * jnp.log(
        jnp.where(has, lse, 1.0)), -cfg.thickness).reshape(ns, nw)
    # a smooth relu(depth - thr) with thr = 2 T, the hard threshold
    soft = jnp.sum(T * jax.nn.softplus((top0 - top_soft) / T - 2.0)) * area
    return Trench(depth=depth, top_material=top_mat,
                  s_centres=jnp.asarray(0.5 * (s_edges[1:] + s_edges[:-1])),
                  w_centres=jnp.asarray(0.5 * (w_edges[1:] + w_edges[:-1])), width=width,
                  length=length, max_depth=jnp.max(depth), volume=jnp.sum(depth) * area,
                  ice_exposed_area=jnp.sum(dug & (top_mat == ice)).astype(depth.dtype) * area,
                  soft_volume=soft, smooth_depth=smooth_depth(cfg, c, n_patch, control))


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
    blocks = jax.tree.map(lambda a: a[order].reshape((chunks, chunk) + a.shape[1:]),
                          (r, v, t1, free))

    def solve_free(r, v, t1, fr):
        # the others were solved over 1e-9 s; keep them exactly, whatever the chunking
        return jax.tree.map(lambda a, b: jnp.where(fr.reshape(fr.shape + (1,) * (a.ndim - 1)),
                                                   a, b), fly_chunk(r, v, t1), unflown(r, v, t1))

    def one(b):
        r, v, t1, fr = b
        # skipped chunks build their Flight directly (an eval_shape of the solve for its
        # shapes would trace the vmapped diffrax solve a second time: seconds)
        return jax.lax.cond(jnp.any(fr), solve_free, lambda r, v, t1, fr: unflown(r, v, t1),
                            r, v, t1, fr)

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
    return jax.vmap(lambda r, v, t1: fly(gravity, r, v, t0, t1, surface_radius=SI["mars_radius"],
                                         escape_radius=0.49 * SI["mars_hill_radius"], rtol=rtol,
                                         atol=atol, throw=False, adjoint=adjoint))(r, v, t1)


def ejecta(cfg: GrazingConfig, start: Start, c: Coupled, gravity: PlanetGravity,
           idx=None, adjoint=None) -> Ejecta:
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
    t1 = jnp.where(free, cfg.t_end, t0 + 1e-9)  # the others' flights are not kept
    crit = Criteria(margin=cfg.margin_capture)
    f = _free_flights(lambda r, v, t1: _fly_chunk(gravity, r, v, t0, t1, cfg.rtol, cfg.atol,
                                                  adjoint), r_pc, v_pc, t1, free)
    cls = classify(f.r, f.v, f.fate, SI["mars_gm"], crit)
    cls = jnp.where(free, cls, jnp.where(phase == LANDED, CLASS_REIMPACTED, -1))
    w = jnp.where(free & (f.fate != REIMPACTED) & (f.fate != ESCAPED),
                  capture_weight(f.r, f.v, SI["mars_gm"], crit), 0.0)
    m64 = m.astype(jnp.float64)
    r_out = eqx.error_if(f.r, jnp.any(free & f.failed),
                         "jaxmpm: the free flight failed for some particle (max_steps); loosen "
                         "rtol or shorten t_end")
    return Ejecta(fate=jnp.where(free, f.fate, -1), klass=cls, t=f.t, r=r_out, v=f.v,
                  capture_weight=w, captured_mass=jnp.sum(jnp.where(cls == CAPTURED, m64, 0)),
                  escaped_mass=jnp.sum(jnp.where(cls == CLASS_ESCAPED, m64, 0)),
                  reimpacted_mass=jnp.sum(jnp.where(cls == CLASS_REIMPACTED, m64, 0)),
                  grid_mass=jnp.sum(jnp.where(cls == -1, m64, 0)),
                  soft_captured_mass=jnp.sum(w * m64))


class Outcome(NamedTuple):
    trench: Trench
    ejecta: Ejecta
    budget: dict  # per MPM step: time, mass on grid / free / landed, momentum
    final: Coupled  # state at the end of the MPM phase (site frame)
    entry_time: Array


def gravity_for(cfg: GrazingConfig) -> PlanetGravity:
    return PlanetGravity(j2=SI["mars_j2"] if cfg.j2 else 0.0)


def simulate(params: ImpactParams, cfg: GrazingConfig, forward_mode: bool = False,
             properties: Properties | None = None) -> Outcome:
    """The whole grazing impact as one pure function of ``params`` (see the module doc).

    ``forward_mode=True`` makes the diffrax solves forward-differentiable and uses the MPM
    step's fused forward rule (:mod:`jaxmpm.forward`), for ``jax.jvp`` and ``jacfwd``, the
    default for a few parameters; otherwise reverse mode applies, through the step's
    hand-written adjoint (:mod:`jaxmpm.adjoint`) and ``cfg.checkpoints``.

    ``properties`` (:class:`Properties`, from :func:`properties`) makes the materials'
    constants and the layer thicknesses inputs too, for fits of many parameters (reverse
    mode; forward mode works but costs one tangent per parameter).  The control run that
    the trench is measured against then runs with them, inside this function (about one
    more MPM phase of the patch): the patch's own settling depends on them.  None: the
    configuration's tables and its cached control run.
    """
    import diffrax

    adjoint = diffrax.ForwardMode() if forward_mode else None
    start = initial(params, cfg, adjoint, properties)
    rules = dict(jvp="fused" if forward_mode else "autodiff",
                 vjp="autodiff" if forward_mode else "fused")
    checkpoints = None if forward_mode else cfg.checkpoints
    model = model_for(cfg, props=properties, **rules)
    run = trajectory(lambda c: coupled_step(model, c), n_steps(cfg), budget,
                     checkpoints=checkpoints, light_step=True)
    final, hist = run(start.coupled)
    control = None
    if properties is not None:
        control = control_surfaces(cfg, *control_run(cfg, properties, checkpoints=checkpoints,
                                                     **rules))
    tr = trench(cfg, final, start.n_patch, control)
    ej = ejecta(cfg, start, final, gravity_for(cfg), adjoint=adjoint)
    return Outcome(trench=tr, ejecta=ej, budget=hist, final=final, entry_time=start.entry_time)
