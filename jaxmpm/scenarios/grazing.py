"""Scenario ``grazing-mars``: Massina, Roth & Gray's grazing impact on Mars, end to end."""

from __future__ import annotations

import dataclasses
import math
import warnings
from typing import Any, NamedTuple

from ..constants import SI
from ..errors import ConfigError
from ..gravity import ImpactParams, impact_params
from ..impact import (
    BASES,
    PHYSICS,
    RESTS,
    SIDES,
    Discretisation,
    FlightConfig,
    GrazingConfig,
    Site,
    check_slabs,
)
from ..impact._target import footprint
from ..simulate import ReverseMode
from .base import Parameter, Scenario, at_least, positive, register

PHOBOS_RADIUS = 11.08e3

#: Massina, Roth & Gray's Table 2 read two consistent ways, and literally (docs/reference.md).
PRESETS = {
    # a rocky body of the Table's radius (4.7 Phobos radii = 52 km)
    "rocky-52km": {
        "mass": 3000.0 * 4 / 3 * math.pi * (4.7 * PHOBOS_RADIUS) ** 3,
        "density": 3000.0,
    },
    # a rocky body of the Table's mass (0.011 Mars masses): radius 825 km
    "rocky-0.011-mars": {"mass": 0.011 * SI["mars_mass"], "density": 3000.0},
    # the Table literally: 0.011 Mars masses in 52 km, i.e. 1.19e7 kg/m^3 (impossible)
    "table2-literal": {
        "mass": 0.011 * SI["mars_mass"],
        "density": 0.011 * SI["mars_mass"] / (4 / 3 * math.pi * (4.7 * PHOBOS_RADIUS) ** 3),
    },
}
CORES = {
    "none": (),
    "single": (("iron", 0.5, 0.0),),
    "double": (("iron", 0.35, -0.45), ("iron", 0.35, 0.45)),
}


class GrazingSetup(NamedTuple):
    params: ImpactParams
    cfg: GrazingConfig
    config: dict[str, Any]
    frames: int
    reverse: ReverseMode  # the reverse mode a fit of this setup uses (its checkpointing)


#: Memory per particle and per grid node [bytes] of a grazing run (the MPM phase with its
#: derivative-free primal, the control run, the free flight and the snapshots): fitted
#: conservatively to the peak resident memory of the default run (12,189 particles, 84k
#: nodes: 0.85 GB) and of spacing = 18 km (65,503 particles, 521k nodes: 1.08 GB), each
#: rate alone explaining the difference.
BYTES_PER_PARTICLE, BYTES_PER_NODE = 4096, 600

#: ``grid_block = -1``: the block-sparse grid (blocks of 4^3 nodes) where the dense box would
#: have more than this many nodes.  Measured side by side (``benchmarks/bench_sparse.py``),
#: the coupled step on blocks of 4^3 against the dense box: 0.93x at 66k nodes (12k
#: particles), 1.09x at 175k (34k), 1.10x at 692k (117k).
AUTO_BLOCK, SPARSE_FROM_NODES = -1, 100_000


def memory_limit() -> float:
    """The memory a run may use [bytes]: the default device's limit where JAX reports one
    (GPUs), else the host's physical memory."""
    import os

    import jax

    stats = jax.devices()[0].memory_stats() or {}
    if "bytes_limit" in stats:
        return float(stats["bytes_limit"])
    return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))


def require_fits(cfg: GrazingConfig) -> None:
    """Refuse, before any array is built, a configuration whose particles or grid cannot
    be indexed (2^31) or would need more memory than :func:`memory_limit` (the estimate
    and the counts in the message)."""
    particles, nodes = footprint(cfg)
    need = BYTES_PER_PARTICLE * particles + BYTES_PER_NODE * nodes
    have = memory_limit()
    what = f"{particles:.3g} particles and a grid of {nodes:.3g} nodes"
    # the parameter to blame: the impactor's particle count where they are most of them
    impactor = cfg.impactor_particles
    if impactor > particles - impactor and BYTES_PER_PARTICLE * impactor > BYTES_PER_NODE * nodes:
        name, value, fix = "impactor_particles", impactor, "lower impactor_particles"
    else:
        name, value = "spacing", cfg.discretisation.spacing
        fix = "raise spacing, or shrink length and width"
    if max(particles, nodes) >= 2**31:
        raise ConfigError(
            f"{name} = {value!r} is invalid: it makes {what}, more than 32-bit indices "
            f"reach (2^31); {fix}"
        )
    if need > have:
        raise ConfigError(
            f"{name} = {value!r} is invalid: {what} need about {need / 2**30:.3g} GiB, and "
            f"this machine has {have / 2**30:.3g} GiB; {fix}"
        )


def _build(c) -> GrazingSetup:
    preset = PRESETS[c["preset"]]
    mass = c["mass"] or preset["mass"]
    density = c["density"] or preset["density"]
    if c["preset"] == "table2-literal" and not c["density"]:
        warnings.warn(
            f"preset table2-literal: {mass:.4g} kg in a 52.1 km sphere implies a density of "
            f"{density:.3g} kg/m^3, about 1500 times that of iron: physically impossible "
            "(docs/reference.md, Table 2); it runs only to reproduce the paper's table literally",
            stacklevel=2,
        )
    layers = tuple(
        (n, c[f"{n}_thickness"]) for n in ("topsoil", "ice", "soil") if c[f"{n}_thickness"] > 0
    )
    if not layers:
        raise ConfigError(
            "topsoil_thickness, ice_thickness, soil_thickness = 0 are invalid: "
            "at least one layer must be thicker than 0 m"
        )
    cfg = GrazingConfig(
        length=c["length"],
        width=c["width"],
        layers=layers,
        impactor_particles=c["impactor_particles"],
        cores=CORES[c["cores"]],
        physics=c["physics"],
        sides=c["sides"],
        base=c["base"],
        rest=c["rest"],
        viscosity_quadratic=c["viscosity_quadratic"],
        viscosity_linear=c["viscosity_linear"],
        nominal_angle=math.radians(c["angle"]),
        nominal_speed=c["speed"],
        nominal_mass=mass,
        nominal_density=density,
        site=Site(
            latitude=math.radians(c["latitude"]),
            longitude=math.radians(c["longitude"]),
            zone_radius=c["zone_radius"],
            rotating=c["rotation"],
        ),
        discretisation=Discretisation(
            spacing=c["spacing"],
            height=c["height"],
            mpm_duration=c["mpm_duration"],
            courant=c["courant"],
            dtype=c["dtype"],
            block=max(c["grid_block"], 0),
            headroom=c["grid_headroom"],
            slabs=c["slabs"],
            slab_headroom=c["slab_headroom"],
            sort=c["sort_particles"],
        ),
        flight=FlightConfig(t_end=c["t_end"], j2=c["j2"], margin_capture=c["capture_margin"]),
    )
    if c["grid_block"] == AUTO_BLOCK and footprint(cfg)[1] > SPARSE_FROM_NODES:
        d = dataclasses.replace(cfg.discretisation, block=4)
        cfg = dataclasses.replace(cfg, discretisation=d)
    require_fits(cfg)
    check_slabs(cfg)
    params = impact_params(
        math.radians(c["angle"]), c["speed"], mass, density, math.radians(c["azimuth"])
    )
    reverse = ReverseMode(None if c["checkpoints"] == "none" else c["checkpoints"])
    return GrazingSetup(params, cfg, dict(c), c["frames"], reverse)


GRAZING = register(
    Scenario(
        "grazing-mars",
        "Massina, Roth & Gray's grazing impact on Mars: approach -> MPM (layered patch on a "
        "reflecting "
        "sphere, free flight off the grid) -> 7.6 h of orbits; trench and ejecta outcome",
        (
            Parameter(
                "preset",
                "rocky-52km",
                "-",
                "impactor reading of Massina, Roth & Gray's Table 2",
                choices=tuple(PRESETS),
            ),
            Parameter(
                "angle",
                10.0,
                "deg",
                "impact angle from the local horizontal",
                "in (0, 90]",
                lambda v: 0 < v <= 90,
            ),
            Parameter(
                "speed",
                10e3,
                "m/s",
                "impact speed at first contact (above Mars's escape speed, "
                f"{SI['mars_escape_speed']:.0f}, a hyperbolic approach; below it a bound orbit "
                "approached from its apoapsis)",
                "> 0",
                lambda v: v > 0,
            ),
            Parameter(
                "mass", 0.0, "kg", "impactor mass; 0 takes the preset's", ">= 0", lambda v: v >= 0
            ),
            Parameter(
                "density",
                0.0,
                "kg/m^3",
                "impactor bulk density; 0 takes the preset's",
                ">= 0",
                lambda v: v >= 0,
            ),
            Parameter(
                "azimuth",
                105.0,
                "deg",
                "track direction clockwise from north (Valles runs WNW-ESE)",
                "finite",
                lambda v: True,
            ),
            Parameter(
                "cores",
                "none",
                "-",
                "impactor cores of iron (the paper's Fig. 6: double)",
                choices=tuple(CORES),
            ),
            at_least(
                "impactor_particles", 111, 1, "-", "particles in the impactor (the paper: 111)"
            ),
            Parameter(
                "latitude",
                -13.9,
                "deg",
                "contact point latitude (Valles's centre)",
                "in [-90, 90]",
                lambda v: -90 <= v <= 90,
            ),
            Parameter(
                "longitude", -59.2, "deg", "contact point longitude", "finite", lambda v: True
            ),
            positive("length", 4.4e6, "m", "patch extent along the track (arc)"),
            positive("width", 1.2e6, "m", "patch extent across the track (arc)"),
            positive(
                "spacing", 36e3, "m", "patch particle spacing (36 km: about 12,000 particles)"
            ),
            Parameter("topsoil_thickness", 10e3, "m", "top layer", ">= 0", lambda v: v >= 0),
            Parameter("ice_thickness", 10e3, "m", "subsurface ice layer", ">= 0", lambda v: v >= 0),
            Parameter("soil_thickness", 40e3, "m", "soil layer", ">= 0", lambda v: v >= 0),
            positive("height", 1.5e6, "m", "grid extent above the surface"),
            positive("zone_radius", 150e3, "m", "collision zone radius about the contact point"),
            positive("mpm_duration", 600.0, "s", "duration of the MPM phase"),
            Parameter("courant", 0.3, "", "Courant number", "in (0, 1]", lambda v: 0 < v <= 1),
            Parameter(
                "grid_block",
                AUTO_BLOCK,
                "-",
                "MPM grid: 0 the dense box; 2, 4 or 8 block-sparse with blocks of this many "
                "nodes per edge (only the blocks that particles touch are stored); -1 "
                f"blocks of 4 where the dense box would have more than {SPARSE_FROM_NODES:,} "
                "nodes (where they are faster), else dense",
                "-1, 0, 2, 4 or 8",
                lambda v: v in (AUTO_BLOCK, 0, 2, 4, 8),
            ),
            Parameter(
                "grid_headroom",
                2.0,
                "",
                "block-sparse grid: capacity over the patch's blocks at the start (a run that "
                "fills it stops with the reason)",
                ">= 1",
                lambda v: v >= 1,
            ),
            Parameter(
                "slabs",
                0,
                "-",
                "the MPM phase over this many devices, the grid cut into one slab each along "
                "the track (0: one device)",
                "0 or an integer from 2 to the devices of this process",
                lambda v: v == 0 or v >= 2,
            ),
            Parameter(
                "slab_headroom",
                2.0,
                "",
                "slabs: a device's particle slots over the most patch particles in one slab "
                "at the start, plus the impactor's (a run that fills them stops with the reason)",
                ">= 1",
                lambda v: v >= 1,
            ),
            Parameter(
                "sort_particles",
                False,
                "-",
                "the particles sorted by grid block at the start of every chunk of the MPM "
                "phase, so that neighbours in memory scatter to neighbouring nodes",
            ),
            Parameter(
                "t_end",
                SI["phobos_month"],
                "s",
                "end of the free flight (from contact)",
                "> mpm_duration",
                lambda v: v > 0,
            ),
            Parameter("j2", True, "-", "Mars's J2 in the free flight"),
            Parameter(
                "rotation",
                False,
                "-",
                "Mars's rotation: the MPM phase in the frame turning with the surface "
                "(Coriolis and centrifugal forces), the flight from the inertial state",
            ),
            Parameter(
                "capture_margin",
                0.0,
                "m",
                "periapsis margin above the surface",
                ">= 0",
                lambda v: v >= 0,
            ),
            Parameter(
                "physics",
                "hydrodynamic",
                "-",
                "material model: hydrodynamic (Tillotson pressure, strength, internal energy, "
                "artificial viscosity), elastic-plastic (Drucker-Prager strength) or elastic "
                "(linear elasticity only, as the paper)",
                choices=PHYSICS,
            ),
            Parameter(
                "sides",
                "roller",
                "-",
                "the patch's four sides: roller (held along their normals below the surface, "
                "as if the shell went on), free (free edges) or absorbing (Lysmer-Kuhlemeyer "
                "dashpots: waves leave; needs rest=balanced)",
                choices=SIDES,
            ),
            Parameter(
                "base",
                "reflecting",
                "-",
                "the planet below the patch: reflecting (a rigid sphere) or absorbing "
                "(Lysmer-Kuhlemeyer dashpots on the base: waves leave; needs rest=balanced)",
                choices=BASES,
            ),
            Parameter(
                "rest",
                "balanced",
                "-",
                "the patch at rest: balanced (the grid's imbalance of the resting patch "
                "cancelled by a fixed nodal field, so that the patch alone stays put) or plain "
                "(the grid's force as it is: the patch alone settles and creeps)",
                choices=RESTS,
            ),
            Parameter(
                "viscosity_quadratic",
                1.5,
                "-",
                "artificial viscosity, quadratic coefficient C_Q (hydrodynamic physics)",
                ">= 0",
                lambda v: v >= 0,
            ),
            Parameter(
                "viscosity_linear",
                0.06,
                "-",
                "artificial viscosity, linear coefficient C_L (hydrodynamic physics)",
                ">= 0",
                lambda v: v >= 0,
            ),
            Parameter(
                "checkpoints",
                "none",
                "-",
                "reverse-mode checkpointing of the MPM loop "
                "(jaxmpm fit --mode reverse uses sqrt when none)",
                choices=("none", "sqrt", "all"),
            ),
            Parameter(
                "dtype",
                "float32",
                "-",
                "precision of the MPM phase",
                choices=("float32", "float64"),
            ),
            at_least("frames", 12, 1, "-", "particle snapshots of the MPM phase"),
        ),
        _build,
        kind="grazing",
    )
)
