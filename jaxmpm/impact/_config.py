"""The static configuration of a grazing impact: what is compiled, not differentiated.

Nested by what reads it: the patch, the impactor and the physics at the top; the impact
site, the discretisation of the MPM phase and the free flight in their own groups.  The
control run depends on everything but the flight group, so its cache key is the
configuration with that group reset (:meth:`GrazingConfig.without_flight`): a field added
to any group is in the key exactly when it can change the control run.
"""

from __future__ import annotations

import dataclasses
import math

from ..constants import SI
from ..errors import ConfigError, require
from ..gravity import ImpactParams, impact_params
from ._library import MATERIALS, PHYSICS


@dataclasses.dataclass(frozen=True)
class Site:
    """Where the impact happens and where the approach starts (SI, radians)."""

    latitude: float = math.radians(-13.9)  # contact point (Valles's centre) [rad]
    longitude: float = math.radians(-59.2)
    zone_radius: float = 150e3  # collision zone about the contact point [m]
    start_distance: float = 10 * 3389.5e3  # approach start, from the planet centre [m]
    #: Mars's rotation: the MPM phase in the frame that turns with the surface (Coriolis
    #: and centrifugal forces; the impactor enters it at its inertial state less the
    #: surface's motion), and the flight from the inertial state (jaxmpm.impact._frames)
    rotating: bool = False

    def __post_init__(self):
        require(
            abs(self.latitude) <= math.pi / 2, "latitude", self.latitude, "in [-pi/2, pi/2] rad"
        )
        require(math.isfinite(self.longitude), "longitude", self.longitude, "finite [rad]")
        require(self.zone_radius > 0, "zone_radius", self.zone_radius, "> 0 [m]")
        require(self.start_distance > 0, "start_distance", self.start_distance, "> 0 [m]")


@dataclasses.dataclass(frozen=True)
class Discretisation:
    """The MPM phase's particles, grid, duration and time step."""

    spacing: float = 36e3  # patch particle spacing along the surface [m]
    cell: float = 0.0  # MPM cell size [m]; 0: 2 x spacing
    height: float = 1.5e6  # grid extent above the surface [m]
    margin: int = 2  # free cells around the patch
    mpm_duration: float = 600.0  # [s]
    courant: float = 0.3
    dtype: str = "float32"
    block: int = 0  # nodes per block edge of a block-sparse MPM grid; 0: the dense box
    headroom: float = 2.0  # a block-sparse grid's capacity over the blocks used at the start
    slabs: int = 0  # devices the MPM phase runs over, one slab of the grid's track axis each
    slab_headroom: float = 2.0  # a device's particle slots over its slab's patch at the start
    sort: bool = False  # the particles sorted by grid block at the start of every chunk

    def __post_init__(self):
        require(
            self.spacing > 0 and math.isfinite(self.spacing),
            "spacing",
            self.spacing,
            "a finite number > 0 [m]",
        )
        require(self.cell >= 0, "cell", self.cell, ">= 0 [m] (0: twice the spacing)")
        require(self.height > 0, "height", self.height, "> 0 [m]")
        require(self.margin >= 0, "margin", self.margin, "an integer >= 0")
        require(self.mpm_duration > 0, "mpm_duration", self.mpm_duration, "> 0 [s]")
        require(0 < self.courant <= 1, "courant", self.courant, "in (0, 1]")
        require(self.dtype in ("float32", "float64"), "dtype", self.dtype, "float32 or float64")
        require(self.block in (0, 2, 4, 8), "block", self.block, "0 (dense), 2, 4 or 8 nodes")
        require(self.headroom >= 1, "headroom", self.headroom, ">= 1")
        require(
            self.slabs == 0 or self.slabs >= 2,
            "slabs",
            self.slabs,
            "0 (one device) or an integer >= 2 (devices)",
        )
        require(self.slab_headroom >= 1, "slab_headroom", self.slab_headroom, ">= 1")

    @property
    def dx(self) -> float:
        """The MPM cell size [m]."""
        return self.cell or 2 * self.spacing


@dataclasses.dataclass(frozen=True)
class FlightConfig:
    """The free flight after the MPM phase and the classification of its end."""

    t_end: float = SI["phobos_month"]  # end of the free flight, from first contact [s]
    j2: bool = True
    rtol: float = 1e-9  # free-flight tolerances
    atol: float = 1e-3
    margin_capture: float = 0.0  # periapsis margin above the surface for capture [m]

    def __post_init__(self):
        require(0 < self.rtol < 1, "rtol", self.rtol, "in (0, 1)")
        require(self.atol > 0, "atol", self.atol, "> 0 [m]")
        require(self.margin_capture >= 0, "margin_capture", self.margin_capture, ">= 0 [m]")


SIDES = ("roller", "free", "absorbing")
BASES = ("reflecting", "absorbing")
RESTS = ("balanced", "plain")

_GROUPS = {"site": Site, "discretisation": Discretisation, "flight": FlightConfig}


@dataclasses.dataclass(frozen=True)
class GrazingConfig:
    """Static configuration (hashable: a new value compiles anew).  SI units."""

    length: float = 4.4e6  # patch extent along the track (arc) [m]
    width: float = 1.2e6  # patch extent across the track (arc) [m]
    upstream: float = 0.2  # fraction of the patch before the contact point
    layers: tuple[tuple[str, float], ...] = (("topsoil", 10e3), ("ice", 10e3), ("soil", 40e3))
    impactor_particles: int = 111  # as Massina, Roth & Gray
    cores: tuple[tuple[str, float, float], ...] = ()  # (material, radius fraction, offset fraction)
    impactor_material: str = "basalt"
    #: the material model: "hydrodynamic" (Tillotson pressure, Drucker-Prager strength with
    #: melting, internal energy, artificial viscosity), "elastic-plastic" (linear
    #: elasticity with Drucker-Prager strength) or "elastic" (linear elasticity only, as the
    #: paper)
    physics: str = "hydrodynamic"
    #: artificial viscosity of the hydrodynamic model: quadratic and linear coefficients
    #: (jaxmpm.mpm.ArtificialViscosity; LS-DYNA's defaults)
    viscosity_quadratic: float = 1.5
    viscosity_linear: float = 0.06
    #: the patch's four sides: "roller" (held along their normals below the surface, as if
    #: the shell went on), "free" (a free edge that the patch's own stress pushes out) or
    #: "absorbing" (Lysmer-Kuhlemeyer dashpots: waves leave; needs rest="balanced")
    sides: str = "roller"
    #: the rest of the planet below the patch: "reflecting" (a rigid sphere; waves ring
    #: in the patch) or "absorbing" (Lysmer-Kuhlemeyer dashpots on the base sphere: waves
    #: leave; the patch's weight is held by the balance field, so rest="balanced")
    base: str = "reflecting"
    #: the patch at rest: "balanced" (its discrete imbalance at rest cancelled by a fixed
    #: nodal field, jaxmpm.mpm.rest_balance, so that the patch alone stays put) or "plain"
    #: (the grid's force as it is: the patch alone settles and creeps)
    rest: str = "balanced"
    trench_threshold: float = 0.0  # depth counted as trench [m]; 0: half the top layer's
    # particle-row spacing (from cfg.layers, also when properties= moves the layers)
    # nominal parameters: they size the grid and the time step (params may vary around them)
    nominal_angle: float = math.radians(10.0)
    nominal_speed: float = 10e3
    nominal_mass: float = 1.78e18
    nominal_density: float = 3000.0
    site: Site = Site()
    discretisation: Discretisation = Discretisation()
    flight: FlightConfig = FlightConfig()

    def __post_init__(self):
        for name, cls in _GROUPS.items():
            require(
                isinstance(getattr(self, name), cls),
                name,
                getattr(self, name),
                f"a jaxmpm.{cls.__name__}",
            )
        sp = self.discretisation.spacing
        require(self.length > 0, "length", self.length, "> 0 [m]")
        require(self.width > 0, "width", self.width, "> 0 [m]")
        require(0 <= self.upstream < 1, "upstream", self.upstream, "in [0, 1)")
        require(
            self.length >= 2 * sp and self.width >= 2 * sp,
            "spacing",
            sp,
            "<= half the patch length and width "
            f"({min(self.length, self.width) / 2:g} m), so that the trench map has at least "
            "one bin",
        )
        require(self.impactor_particles >= 1, "impactor_particles", self.impactor_particles, ">= 1")
        for name in ("viscosity_quadratic", "viscosity_linear"):
            v = getattr(self, name)
            require(v >= 0 and math.isfinite(v), name, v, ">= 0")
        require(len(self.layers) >= 1, "layers", self.layers, "at least one (name, thickness)")
        for name, t in self.layers:
            require(name in MATERIALS, "layer material", name, f"one of {tuple(MATERIALS)}")
            require(t > 0, f"{name} thickness", t, "> 0 [m]")
        require(
            self.impactor_material in MATERIALS,
            "impactor_material",
            self.impactor_material,
            f"one of {tuple(MATERIALS)}",
        )
        for mat, rf, off in self.cores:
            require(mat in MATERIALS, "core material", mat, f"one of {tuple(MATERIALS)}")
            require(
                0 < rf < 1 and abs(off) + rf <= 1,
                "core radius/offset",
                (rf, off),
                "radius fraction in (0, 1) and |offset| + radius <= 1",
            )
        require(
            self.flight.t_end > self.discretisation.mpm_duration,
            "t_end",
            self.flight.t_end,
            f"> mpm_duration ({self.discretisation.mpm_duration} s)",
        )
        require(self.physics in PHYSICS, "physics", self.physics, f"one of {PHYSICS}")
        require(self.sides in SIDES, "sides", self.sides, f"one of {SIDES}")
        require(self.rest in RESTS, "rest", self.rest, f"one of {RESTS}")
        require(self.base in BASES, "base", self.base, f"one of {BASES}")
        for name, others in (("base", "reflecting"), ("sides", "roller or free")):
            require(
                getattr(self, name) != "absorbing" or self.rest == "balanced",
                name,
                getattr(self, name),
                f'{others} with rest="plain" (dashpots carry no static load: only the balance '
                "field holds the patch's weight)",
            )

    def replace(self, **changes) -> GrazingConfig:
        """A copy with fields replaced by name, in whichever group holds them
        (``cfg.replace(mpm_duration=15.0, j2=False)``); a group may be replaced whole."""
        top = {f.name for f in dataclasses.fields(self)}
        groups: dict[str, dict] = {}
        own = {}
        for key, value in changes.items():
            if key in top:
                own[key] = value
                continue
            for name, cls in _GROUPS.items():
                if key in {f.name for f in dataclasses.fields(cls)}:
                    groups.setdefault(name, {})[key] = value
                    break
            else:
                raise ConfigError(
                    f"configuration field = {key!r} is invalid: must be one of "
                    f"{sorted(self.field_names())}"
                )
        for name, kw in groups.items():
            own[name] = dataclasses.replace(own.get(name, getattr(self, name)), **kw)
        return dataclasses.replace(self, **own)

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Every field's name, the groups' included (what :meth:`replace` takes)."""
        names = [f.name for f in dataclasses.fields(cls) if f.name not in _GROUPS]
        for g in _GROUPS.values():
            names += [f.name for f in dataclasses.fields(g)]
        return tuple(names)

    def without_flight(self) -> GrazingConfig:
        """This configuration with the default flight group: what the control run reads."""
        return dataclasses.replace(self, flight=FlightConfig())

    @property
    def thickness(self) -> float:
        return float(sum(self.layer_thicknesses))

    @property
    def layer_thicknesses(self) -> tuple[float, ...]:
        return tuple(t for _, t in self.layers)

    def nominal(self) -> ImpactParams:
        return impact_params(
            self.nominal_angle, self.nominal_speed, self.nominal_mass, self.nominal_density
        )
