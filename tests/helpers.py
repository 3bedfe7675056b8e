"""Shared test helpers: pytree comparison, random particle sets, the reduced grazing
configuration the grazing, inference and derivative tests run, the MPM step as a function
of the particle fields (the fused forward and adjoint rules' checks), and the check that a
figure function draws into its caller's Axes.

Plain functions and constants; the fixtures built from them are in conftest.py.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import jaxmpm
from jaxmpm import mpm as M
from jaxmpm.loops import repeated


def _leaf_problem(x, y, rtol, atol):
    x, y = np.asarray(x), np.asarray(y)
    if x.shape != y.shape:
        return f"shape {x.shape} != {y.shape}"
    if x.dtype != y.dtype:
        return f"dtype {x.dtype} != {y.dtype}"
    if np.issubdtype(x.dtype, np.inexact):
        ok = np.allclose(x, y, rtol=rtol, atol=atol, equal_nan=False)
    else:
        ok = np.array_equal(x, y)
    if not ok:
        err = np.max(np.abs(x.astype(np.float64) - y.astype(np.float64))) if x.size else 0.0
        return f"values differ (max abs error {err:.3e}, rtol={rtol}, atol={atol})"
    return None


def tree_problems(a, b, rtol: float, atol: float) -> list[str]:
    """Why the pytrees ``a`` and ``b`` are not close: a list of messages, empty if they are."""
    sa, sb = jax.tree.structure(a), jax.tree.structure(b)
    if sa != sb:
        return [f"tree structure {sa} != {sb}"]
    paths = jax.tree_util.tree_flatten_with_path(a)[0]
    out = []
    for (path, x), y in zip(paths, jax.tree.leaves(b)):
        msg = _leaf_problem(x, y, rtol, atol)
        if msg:
            out.append(f"{jax.tree_util.keystr(path)}: {msg}")
    return out


def tree_allclose(a, b, rtol: float, atol: float) -> bool:
    """True if ``a`` and ``b`` have the same tree structure and every pair of leaves has the
    same shape and dtype and is ``allclose`` (inexact leaves) or equal (others)."""
    return not tree_problems(a, b, rtol, atol)


def assert_tree_allclose(a, b, rtol: float, atol: float) -> None:
    problems = tree_problems(a, b, rtol, atol)
    assert not problems, "\n".join(problems)


def _rng(key_or_seed) -> np.random.Generator:
    if isinstance(key_or_seed, int | np.integer):
        return np.random.default_rng(int(key_or_seed))
    seed = jax.random.randint(key_or_seed, (), 0, 2**31 - 1, dtype=jnp.int32)
    return np.random.default_rng(int(seed))


def random_positions(key_or_seed, grid: jaxmpm.Grid, n: int, margin: float = 1e-3) -> np.ndarray:
    """``n`` uniform positions (float64 NumPy) strictly inside ``grid``: at least
    ``margin * dx`` away from its faces."""
    rng = _rng(key_or_seed)
    lo = np.asarray(grid.origin) + margin * grid.dx
    hi = np.asarray(grid.upper) - margin * grid.dx
    return lo + rng.random((n, grid.dim)) * (hi - lo)


def random_particles(
    key_or_seed,
    grid: jaxmpm.Grid,
    n: int,
    dim: int | None = None,
    dtype=jnp.float64,
    *,
    speed: float = 1.0,
    stress: float = 0.0,
    density: float = 1000.0,
    margin: float = 0.25,
) -> jaxmpm.Particles:
    """Random particles strictly inside ``grid``, at least ``margin * dx`` from its faces (the
    default keeps them inside for a step at Courant numbers <= 1).

    Velocities are uniform in ``[-speed, speed]`` per component, stresses uniform in
    ``[-stress, stress]`` per Voigt component, volumes ``(dx / 2)**dim`` times a factor in
    [0.5, 1.5] and masses ``density * volume``.
    """
    dim = grid.dim if dim is None else dim
    assert dim == grid.dim, (dim, grid.dim)
    rng = _rng(key_or_seed)
    x = random_positions(rng.integers(2**31), grid, n, margin)
    v = speed * rng.uniform(-1, 1, (n, dim))
    volume = (0.5 * grid.dx) ** dim * rng.uniform(0.5, 1.5, n)
    nv = 3 if dim == 2 else 6
    sig = stress * rng.uniform(-1, 1, (n, nv))
    return jaxmpm.particles(x, v, density * volume, volume, stress=sig, dtype=dtype)


def small_grid(dim: int, cells: int = 5, dx: float = 0.25, origin: float = -0.5) -> jaxmpm.Grid:
    return jaxmpm.Grid((origin,) * dim, dx, (cells,) * dim)


def elastic(E: float = 1.0e4, nu: float = 0.3, rho: float = 1000.0, dtype=jnp.float64):
    return jaxmpm.LinearElastic(E, nu, rho, dtype=dtype)


def datasets_without_units(path) -> list[str]:
    """The numeric datasets of the HDF5 file ``path`` without a ``units`` attribute that
    ``astropy.units.Unit`` parses (a string, or one string per column or entry), and the
    configuration entries of ``/config``'s ``units_json`` that it does not parse."""
    import json

    import astropy.units as u
    import h5py

    def parses(unit) -> bool:
        try:
            for x in np.atleast_1d(np.asarray(unit, dtype=object)).ravel():
                u.Unit(x.decode() if isinstance(x, bytes) else str(x))
        except (ValueError, TypeError):
            return False
        return True

    missing = []
    with h5py.File(path, "r") as f:
        f.visititems(
            lambda name, obj: (
                missing.append(name)
                if isinstance(obj, h5py.Dataset)
                and obj.dtype.kind in "biuf"
                and ("units" not in obj.attrs or not parses(obj.attrs["units"]))
                else None
            )
        )
        if "config" in f and "units_json" in f["config"].attrs:
            for key, unit in json.loads(f["config"].attrs["units_json"]).items():
                if not parses(unit):
                    missing.append(f"config/{key}")
    return missing


def assert_draws_into_the_callers_axes(path, figure, n: int | None) -> None:
    """``figure(f, ax=...)`` (``n`` None) or ``figure(f, axes=...)`` (``n`` Axes), ``f`` the
    open file ``path``, drawn into the rows below the first of the caller's one-column grid:
    it returns the caller's figure, draws into every Axes given, and leaves the first Axes
    and the figure's title alone."""
    from io import BytesIO

    from jaxmpm.io import read
    from jaxmpm.plot import subplots

    fig, grid = subplots(1 + (n or 1), 1)
    spare, target = grid[0], list(grid[1:])
    with read(path) as f:
        out = figure(f, ax=target[0]) if n is None else figure(f, axes=target)
    assert out is fig
    assert all(ax.has_data() for ax in target)
    assert not spare.has_data() and spare.get_title() == "" and spare.get_legend() is None
    assert fig.get_suptitle() == ""
    assert set(grid) <= set(fig.axes)  # a colour bar adds its own
    fig.savefig(BytesIO(), format="png")


# ------------------------------------------------------------- the reduced grazing impact
#: The reduced grazing configuration (600 patch particles, 33 impactor particles, float64):
#: as keyword arguments, as the configuration, and as the command line's ``--set`` items.
#: With the elastic-plastic model, which the pipeline's reference values were measured
#: with; the hydrodynamic default has its own tests (test_grazing_hydro.py).
SMALL = dict(
    length=600e3,
    width=300e3,
    spacing=30e3,
    layers=(("topsoil", 10e3), ("ice", 10e3), ("soil", 20e3)),
    impactor_particles=33,
    mpm_duration=40.0,
    t_end=3000.0,
    height=400e3,
    zone_radius=60e3,
    dtype="float64",
    physics="elastic-plastic",
)
CFG = jaxmpm.GrazingConfig().replace(**SMALL)
SMALL_SETS = [
    "length=600e3",
    "width=300e3",
    "spacing=30e3",
    "topsoil_thickness=10e3",
    "ice_thickness=10e3",
    "soil_thickness=20e3",
    "impactor_particles=33",
    "mpm_duration=40",
    "t_end=3000",
    "height=400e3",
    "zone_radius=60e3",
    "dtype=float64",
    "physics=elastic-plastic",
    "frames=3",
]


# ------------------------------------------- the MPM step as a function of particle fields
#: The differentiable particle fields, in the order the functions below take and return them.
FIELDS = ("x", "v", "mass", "volume", "stress", "energy", "damage")


def into_impact():
    """The reduced impact 40 steps in (contact and yield), its model, and an active mask
    with every 7th particle inactive (as if off the grid), so that the mask is exercised."""
    start = jaxmpm.impact.initial(CFG.nominal(), CFG)
    model = jaxmpm.impact.model_for(CFG)
    c = jax.jit(repeated(lambda c: jaxmpm.impact.coupled_step(model, c), 40))(start.coupled)
    p = c.state.particles
    on = (
        model.grid.contains(p.x)
        & (c.phase != jaxmpm.impact.LANDED)
        & (jnp.arange(p.x.shape[0]) % 7 > 0)
    )
    assert jaxmpm.impact.n_steps(CFG) > 40
    return model, c.state, on


def fields_step(model, state, active, n=1):
    """``f(leaves)``: the :data:`FIELDS` of ``state``'s particles replaced by ``leaves``,
    ``n`` steps of ``model`` (``active``: the mask or None), the same fields after them."""

    def f(leaves):
        p = state.particles
        parts = p.__class__(**dict(zip(FIELDS, leaves)), material=p.material)
        st = repeated(lambda s: M.step(model, s, active=active), n)(
            state.__class__(parts, state.time, state.step)
        )
        return tuple(getattr(st.particles, k) for k in FIELDS)

    return f


def field_primals(state):
    """The :data:`FIELDS` of ``state``'s particles."""
    return tuple(getattr(state.particles, f) for f in FIELDS)


def active_only(state, on):
    """The active particles alone (indices, state): every particle active and none
    leaving the grid, for the step without a mask."""
    idx = np.flatnonzero(np.asarray(on))
    sub = jax.tree.map(lambda a: a[idx] if np.ndim(a) and a.shape[0] == on.shape[0] else a, state)
    return idx, sub


def assert_fields_close(a, b, rtol=1e-10):
    """Each of the :data:`FIELDS` of ``a`` within ``rtol`` of ``b``'s, relative to the largest
    entry of ``b``'s field."""
    assert len(a) == len(b) == len(FIELDS), (len(a), len(b))
    for name, x, y in zip(FIELDS, a, b):
        x, y = np.asarray(x), np.asarray(y)
        assert x.shape == y.shape, f"{name}: shape {x.shape} != {y.shape}"
        scale = max(np.max(np.abs(y)), 1e-300)
        err = np.max(np.abs(x - y)) / scale
        assert err < rtol, f"{name}: relative error {err:.2e}"


def read_xdmf_with_vtk(path) -> list[tuple[float, np.ndarray, dict[str, np.ndarray]]]:
    """Every frame of an XDMF file as VTK's XDMF reader (the one ParaView uses) sees it:
    its time, the points (n x 3) and the point fields by name."""
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkCommonExecutionModel import vtkStreamingDemandDrivenPipeline
    from vtkmodules.vtkIOXdmf2 import vtkXdmfReader

    reader = vtkXdmfReader()
    reader.SetFileName(str(path))
    reader.UpdateInformation()
    times = reader.GetOutputInformation(0).Get(vtkStreamingDemandDrivenPipeline.TIME_STEPS())
    frames = []
    for t in times or ():
        reader.UpdateTimeStep(t)
        out = reader.GetOutputDataObject(0)
        if out.IsA("vtkMultiBlockDataSet"):
            out = out.GetBlock(0)
        pd = out.GetPointData()
        fields = {
            pd.GetArrayName(i): vtk_to_numpy(pd.GetArray(i)) for i in range(pd.GetNumberOfArrays())
        }
        frames.append((float(t), vtk_to_numpy(out.GetPoints().GetData()), fields))
    return frames


def assert_sidecar_matches(path) -> int:
    """The XDMF sidecar of run file ``path``, read by VTK, holds every snapshot of the file
    and nothing else: times, positions and every field, exactly.  Returns the frames."""
    import h5py

    from jaxmpm.io._xdmf import VOIGT_LABELS, sidecar_path

    frames = read_xdmf_with_vtk(sidecar_path(path))
    with h5py.File(path, "r") as f:
        snap, part = f["snapshots"], f["particles"]
        assert len(frames) == snap["time"].shape[0]
        for k, (t, points, fields) in enumerate(frames):
            assert t == snap["time"][k]
            x = snap["x"][k]
            np.testing.assert_array_equal(points[:, : x.shape[1]], x)
            np.testing.assert_array_equal(points[:, x.shape[1] :], 0.0)
            stress = snap["stress"][k]
            for c, name in enumerate(VOIGT_LABELS[stress.shape[1]]):
                np.testing.assert_array_equal(fields[f"stress_{name}"], stress[:, c])
            v = snap["v"][k]
            got = fields["v"] if "v" in fields else np.stack([fields["v_x"], fields["v_y"]], -1)
            np.testing.assert_array_equal(got, v)
            for name in ("energy", "damage", "phase", "volume"):
                if name in snap:
                    np.testing.assert_array_equal(fields[name], snap[name][k])
            for name in ("mass", "material", "body"):
                np.testing.assert_array_equal(fields[name], part[name][()])
    return len(frames)


def run_once(tmp_path_factory, scenario: str, sets, name: str = "run.h5"):
    """A complete ``jaxmpm run SCENARIO`` (``sets``: its further arguments) into a fresh
    temporary directory: the path of its file (a module fixture's body)."""
    from jaxmpm.cli import main

    path = tmp_path_factory.mktemp(scenario) / name
    assert main(["run", scenario, "--out", str(path), *sets]) == 0
    return path


def one_line(capsys):
    """The one line a refused command printed on stderr (asserted: one, no traceback)."""
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err.strip()
