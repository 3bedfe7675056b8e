"""Write the notebooks (outputs stripped) from the cells below: ``python notebooks/build.py
[OUT_DIR]``.

The notebooks are the product; this script keeps their source reviewable as Python.  Each
notebook reads ``JAXMPM_NOTEBOOK_SMALL=1`` (the test suite sets it) to run a reduced
configuration in about a minute.
"""

import os

import nbformat as nbf

HERE = os.path.dirname(os.path.abspath(__file__))

SETUP_TEMPLATE = """import math, os, time
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import numpy as np
import matplotlib.pyplot as plt
import jaxmpm

SMALL = os.environ.get("JAXMPM_NOTEBOOK_SMALL") == "1"
if SMALL:  # 600 patch particles, DURATION s of MPM (what the test suite runs)
    cfg = jaxmpm.GrazingConfig().replace(length=600e3, width=300e3, spacing=30e3, impactor_particles=33,
                           layers=(("topsoil", 10e3), ("ice", 10e3), ("soil", 20e3)),
                           mpm_duration=DURATION.0, t_end=3000.0, height=HEIGHTe3, zone_radius=60e3,
                           dtype="float64")
else:  # the paper's scale: about 12,000 particles, 10 min of MPM, a Phobos month of orbits
    cfg = jaxmpm.GrazingConfig()
control = jaxmpm.control_run(cfg)  # the impactor-free run the trench is measured against
print("patch particles:", len(jaxmpm.impact.patch(cfg).x), " MPM steps:", jaxmpm.impact.n_steps(cfg))"""


def setup(duration: int = 40, height: int = 400) -> str:
    """The first code cell; its small configuration runs ``duration`` s of MPM under a grid
    ``height`` km high (80 s under 150 km: long enough for debris to leave the grid)."""
    return SETUP_TEMPLATE.replace("DURATION", str(duration)).replace("HEIGHT", str(height))


SETUP = setup()

EXPLORE = [
    (
        "md",
        """# 01 · Explore a grazing impact

One call of `jaxmpm.simulate` runs the three regimes of Massina, Roth & Gray (2009): the impactor's
approach under two-body gravity (diffrax, exact zone-entry event), the impact on a layered
topsoil / ice / soil patch (MPM, Drucker-Prager strength), and the free flight of the debris
(point mass + J2) to the end time, with classification. Set `JAXMPM_NOTEBOOK_SMALL=1` for a
one-minute version.""",
    ),
    ("code", setup(80, 150)),
    (
        "code",
        """params = jaxmpm.impact_params(math.radians(10.0), 10e3, cfg.nominal_mass)  # angle, speed, mass
run = jax.jit(lambda p: jaxmpm.simulate(p, cfg, control=control))
t0 = time.perf_counter()
out = jax.block_until_ready(run(params))
print(f"simulate: {time.perf_counter() - t0:.1f} s (with compilation)")
print(f"zone entry {-float(out.entry_time):.2f} s before first contact")""",
    ),
    (
        "md",
        """## The regimes in the mass budget
Mass on the grid (MPM), in free flight off the grid, and landed, during the MPM phase: the
fast straight-line ejecta leave first, then the curving debris while the trench is cut
(left). Then the free flights to the end time: re-impacted and escaped mass as the flights
end, and what is captured at the end (right). `jaxmpm.plot` draws `simulate`'s results
into the Axes it is given.""",
    ),
    (
        "code",
        """import jaxmpm.plot
b, e, mass = out.budget, out.ejecta, out.final.state.particles.mass
fig, axs = plt.subplots(1, 2, figsize=(12, 4), layout="constrained")
jaxmpm.plot.plot_ejecta_budget(b, e.fate, e.t, mass, e.captured_mass, e.escaped_mass,
                               cfg.flight.t_end, axes=axs)
plt.show()
total = b["mass_on_grid"] + b["mass_free"] + b["mass_landed"]
print("mass budget closes to", float(jnp.max(jnp.abs(total / total[0] - 1))))""",
    ),
    ("md", "## The trench"),
    (
        "code",
        """tr = out.trench
fig, axs = plt.subplots(2, 1, figsize=(10, 6), sharex=True, height_ratios=(2, 1))
jaxmpm.plot.plot_trench(tr.s_centres, tr.w_centres, tr.depth, tr.width, axes=axs,
                        title="excavation depth and width along the track")
plt.show()
print(f"length {float(tr.length)/1e3:.0f} km, max depth {float(tr.max_depth)/1e3:.1f} km, "
      f"volume {float(tr.volume):.3g} m^3, ice exposed {float(tr.ice_exposed_area)/1e6:.3g} km^2")""",
    ),
    (
        "md",
        """## Obliquity
A vertical impact digs a round crater, a 10° impact an elongated one (Gault & Wedekind
1978): the depth-weighted elongation, one `vmap` over two angles.""",
    ),
    (
        "code",
        """angles = jnp.radians(jnp.asarray([10.0, 90.0]))
batch = jax.tree.map(lambda *x: jnp.stack(x),
                     *[jaxmpm.impact_params(float(a), 10e3, cfg.nominal_mass) for a in angles])
trs = jax.jit(jax.vmap(lambda p: jaxmpm.simulate(p, cfg, control=control).trench))(batch)
el = jax.vmap(jaxmpm.outcome.elongation)(trs.depth, trs.s_centres, trs.w_centres)
for a, e in zip((10, 90), el):
    print(f"{a:3d} deg: elongation {float(e):.2f}")""",
    ),
    ("md", "## Debris orbits"),
    (
        "code",
        """from jaxmpm import orbits
from jaxmpm.gravity.capture import CAPTURED, fragments, moon_table
e = out.ejecta
print(f"captured {float(e.captured_mass):.3g} kg, escaped {float(e.escaped_mass):.3g} kg, "
      f"re-impacted {float(e.reimpacted_mass):.3g} kg, on the grid {float(e.grid_mass):.3g} kg")
# every particle that left the grid, by its fate: a_eq = h^2 / GM is positive on escaping
# (hyperbolic) orbits too, where the semi-major axis is negative
klass = np.asarray(e.klass)
el = orbits.elements(e.r, e.v, jaxmpm.constants.SI["mars_gm"])
fig, ax = plt.subplots(figsize=(7, 4.5), layout="constrained")
for k, name in enumerate(("captured", "re-impacted", "escaped")):
    on = klass == k
    ax.scatter(np.asarray(el.a_eq)[on] / 1e3, np.asarray(el.e)[on], s=6, label=f"{name} ({on.sum()})")
ax.plot([9376, 23458], [0.0151, 0.0002], "k*", ms=12, label="Phobos, Deimos")
ax.axvline(jaxmpm.constants.SI["mars_radius"] / 1e3, color="0.5", ls=":", label="Mars's radius")
ax.set(xlabel="a_eq = h^2 / GM [km]", ylabel="eccentricity", xscale="log", yscale="log",
       title="debris orbits at the end of the free flight"); ax.legend(fontsize=8); plt.show()
print("debris drawn:", int(np.sum(klass >= 0)))
cap = np.asarray(e.klass) == CAPTURED
mass = np.asarray(out.final.state.particles.mass)
print(moon_table(fragments(np.asarray(e.r)[cap], np.asarray(e.v)[cap], mass[cap], cfg.discretisation.spacing)))""",
    ),
]

LOADER = [
    (
        "md",
        """## The same impact as a run file
`jaxmpm run grazing-mars` writes a run as it goes (HDF5, crash-safe, resumable), with an XDMF
sidecar for ParaView (`paraview run.xdmf`) and named dimensions for xarray.
`jaxmpm.io.load` reads it back as one typed result: configuration with units, provenance,
the budget, the snapshots and the outcome. Here, the patch in a section along the track at
each snapshot.""",
    ),
    (
        "code",
        """from jaxmpm.cli import main
small = ["length=600e3", "width=300e3", "spacing=30e3", "impactor_particles=33", "mpm_duration=80",
         "t_end=3000", "height=150e3", "zone_radius=60e3", "dtype=float64", "topsoil_thickness=10e3",
         "ice_thickness=10e3", "soil_thickness=20e3", "frames=3"]
sets = [a for kv in (small if SMALL else []) for a in ("--set", kv)]
assert main(["run", "grazing-mars", "--out", "run.h5", "--force", "--quiet", *sets]) == 0
run = jaxmpm.io.load("run.h5")
print(run.status, "|", run.frames, "snapshots |", run.provenance["jax_version"], run.provenance["backend"])
print({k: f"{v} {run.units.get(k, '')}".strip() for k, v in run.config.items() if k in ("angle", "speed", "spacing")})
x, phase, t = run.snapshots["x"], run.snapshots["phase"], run.snapshots["time"]
mid = np.abs(run.particles["x0"][:, 1]) < 0.5 * run.config["spacing"]  # a section along the track
fig, axs = plt.subplots(run.frames, 1, figsize=(10, 2.2 * run.frames), sharex=True, layout="constrained")
for k, ax in enumerate(axs):
    on = mid & (phase[k] == 0)
    ax.scatter(x[k, on, 0] / 1e3, x[k, on, 2] / 1e3, s=4, c=run.particles["material"][on], cmap="tab10", vmin=0, vmax=9)
    ax.set(ylabel="z [km]", title=f"t = {t[k]:.0f} s from contact", aspect="equal")
axs[-1].set_xlabel("along track [km] (site frame)"); plt.show()
print("trench:", {k: float(run.outcome["trench"][k]) for k in ("length", "max_depth", "volume")})""",
    ),
]

ENSEMBLE = [
    (
        "md",
        """# 02 · An ensemble

`inference.ensemble` runs `simulate` over a batch of parameters as one compiled program,
sharded across all local devices (`jax.sharding`): each device runs its share vmapped on an
accelerator, one member after another on a CPU, where one run already keeps the cores busy
(on a CPU, set `XLA_FLAGS=--xla_force_host_platform_device_count=2` before JAX starts to use
two cores as two devices). Here: a sweep in angle and speed, then the isotropic-flux angle distribution.""",
    ),
    ("code", SETUP),
    (
        "code",
        """import inference as inf
angles = np.radians([10.0, 45.0] if SMALL else [5.0, 10.0, 20.0, 45.0])
speeds = [8e3, 12e3] if SMALL else [6e3, 9e3, 12e3, 15e3]
xs = inf.grid(angles, speeds, [cfg.nominal_mass])
print(len(xs), "runs on", jax.device_count(), "device(s)")
t0 = time.perf_counter()
res = inf.ensemble(xs, cfg, out="ensemble.h5")
print(f"{time.perf_counter() - t0:.1f} s")
for x, length, w, v in zip(xs, res.trench_length, res.trench_max_width, res.trench_volume):
    print(f"angle {math.degrees(x[0]):5.1f} deg, speed {x[1]/1e3:5.1f} km/s: "
          f"length {length/1e3:6.0f} km, "
          f"max width {w/1e3:5.0f} km, volume {v:.3g} m^3")""",
    ),
    (
        "code",
        """files = inf.ensemble_plot(xs, res, "ensemble_plots")
from IPython.display import Image, display
for f in files:
    display(Image(f))""",
    ),
    (
        "md",
        """What it shows: the excavated volume grows with the vertical velocity component (the
steeper and faster, the larger), and at grazing angles the trench is longer than it is wide.

## Impact angles of an isotropic flux
For impactors arriving isotropically, the angle from the horizontal has
P(θ < θ₀) = sin²θ₀ (Shoemaker 1962): 45° is the median, and grazing impacts below 10° are 3%.""",
    ),
    (
        "code",
        """a = np.degrees(np.asarray(inf.isotropic_angles(jax.random.key(0), 20000)))
th = np.linspace(0, 90, 200)
plt.hist(a, bins=45, density=True, alpha=0.6, label="samples")
plt.plot(th, np.sin(np.radians(2 * th)) * np.pi / 180, label="sin 2θ (density)")
plt.xlabel("impact angle [deg]"); plt.legend(); plt.show()
print(f"P(theta < 10 deg) = {np.mean(a < 10):.3f} (sin^2 10 deg = {math.sin(math.radians(10))**2:.3f})")""",
    ),
]

FIT = [
    (
        "md",
        """# 03 · Fit to a trench and to Phobos / Deimos, with uncertainty

A fit searches angle, speed and mass by gradient (forward mode through the whole
simulation) with optax. In the small version the target is synthetic (a trench simulated from
known parameters) so that the recovery can be judged; the full version fits the parametric
Valles Marineris (`inference.valles_marineris()`, 4000 km) on the paper-scale patch.""",
    ),
    ("code", SETUP),
    (
        "code",
        """import inference as inf
truth = np.array([math.radians(10.0), 10e3, cfg.nominal_mass])
run = jax.jit(lambda p: jaxmpm.simulate(p, cfg, control=control))  # compiled once, used twice
if SMALL:
    out = run(inf.with_values(cfg.nominal(), truth))
    target = inf.Target(trench=inf.from_profiles(inf.profiles(out.trench, cfg)), name="synthetic")
else:
    target = inf.named("valles")
t = target.trench
fig, ax = plt.subplots(figsize=(7, 3))
ax.plot(t.s / 1e3, t.width / 1e3, label="width [km]"); ax.plot(t.s / 1e3, t.depth / 1e3, label="depth [km]")
ax.set(xlabel="along track [km]", title=target.name); ax.legend(); plt.show()""",
    ),
    (
        "code",
        """start = np.array([math.radians(14.0), 11.5e3, 1.6 * cfg.nominal_mass])
t0 = time.perf_counter()
res = inf.fit(target, cfg, [start], steps=20 if SMALL else 40, learning_rate=0.1, out="fit.h5",
              progress=False)
print(f"{time.perf_counter() - t0:.0f} s")
x = inf.as_vector(res.params)
print(f"loss {res.history[0]['loss'][0]:.3g} -> {res.loss:.3g}; angle {math.degrees(x[0]):.2f} deg, "
      f"speed {x[1]:.0f} m/s, mass {x[2]:.3g} kg")
if SMALL:
    print(f"truth: angle 10 deg, speed 10000 m/s, mass {truth[2]:.3g} kg")""",
    ),
    (
        "code",
        """h = res.history[0]
fig, axs = plt.subplots(1, 3, figsize=(12, 3))
axs[0].semilogy(h["loss"]); axs[0].set(xlabel="iteration", ylabel="loss")
axs[1].plot(np.degrees(h["x"][:, 0])); axs[1].set(xlabel="iteration", ylabel="angle [deg]")
axs[2].plot(0.5 * h["x"][:, 2] * h["x"][:, 1] ** 2); axs[2].set(xlabel="iteration", ylabel="kinetic energy [J]")
plt.tight_layout(); plt.show()""",
    ),
    (
        "md",
        """## Uncertainty
The Laplace approximation at the optimum, from the forward-mode Jacobian of the residuals
(relative noise 5%): standard deviations and correlations. A correlation near ±1 is a
degeneracy the trench alone cannot break.""",
    ),
    (
        "code",
        """lap = inf.laplace(target, cfg, x)
print(lap.table())
sl = inf.landscape(target, cfg, x, axes=(0, 2), spans=(0.3, 0.4), n=3 if SMALL else 7)
inf.plot_slice(sl, "slice.png", truth=truth if SMALL else None)
from IPython.display import Image, display
display(Image("slice.png"))""",
    ),
    (
        "md",
        """## Phobos and Deimos
The orbit loss compares captured debris, weighted by the smooth capture weight, with the
nearest of Phobos and Deimos in (a_eq, e, i), plus the captured mass.""",
    ),
    (
        "code",
        """out = run(res.params)
orb = inf.Target(orbits=inf.phobos_deimos(), name="phobos-deimos")
print("orbit loss at the fit:", float(inf.loss(out, cfg, orb)))
print("soft captured mass:", float(out.ejecta.soft_captured_mass), "kg; target",
      inf.phobos_deimos().mass, "kg")""",
    ),
]


def write(name, cells, out_dir=HERE):
    nb = nbf.v4.new_notebook()
    nb.metadata["kernelspec"] = {
        "name": "python3",
        "display_name": "Python 3",
        "language": "python",
    }
    nb.cells = [
        nbf.v4.new_markdown_cell(src) if kind == "md" else nbf.v4.new_code_cell(src)
        for kind, src in cells
    ]
    for k, c in enumerate(nb.cells):  # stable ids: the files only change with their cells
        c.id = f"{os.path.splitext(name)[0]}-{k}"
    nbf.write(nb, os.path.join(out_dir, name))


if __name__ == "__main__":
    import sys

    out = sys.argv[1] if len(sys.argv) > 1 else HERE
    write("01_explore.ipynb", EXPLORE + LOADER, out)
    write("02_ensemble.ipynb", ENSEMBLE, out)
    write("03_fit.ipynb", FIT, out)
