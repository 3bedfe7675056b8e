"""``jaxmpm converge``: a grazing scenario at three resolutions (particle spacings, or
Courant numbers), each a resumable run file of its own, and the outcome metrics' changes,
observed order and Richardson estimate (:mod:`jaxmpm.convergence`) in one HDF5 file and a
plot."""

from __future__ import annotations

import json
import math
import os
import sys
import time

import numpy as np

from ..errors import ConfigError

#: What the study can refine: the scenario parameter, its unit, and what it is.
VARIED = {"spacing": ("m", "particle spacing"), "courant": ("", "Courant number")}

#: The outcome metrics: name -> (unit, what it is).
METRICS = {
    "trench_length": ("m", "trench length"),
    "max_depth": ("m", "maximum depth (hard map)"),
    "smooth_max_depth": ("m", "maximum depth (smooth map, the losses')"),
    "volume": ("m^3", "excavated volume"),
    "soft_volume": ("m^3", "smooth excavated volume"),
    "mean_width": ("m", "mean width over the trench"),
    "melted_ice": ("kg", "melted ice"),
    "peak_pressure": ("Pa", "peak pressure on the grid"),
    "escaped_mass": ("kg", "escaped mass"),
    "captured_mass": ("kg", "bound (captured) mass"),
    "reimpacted_mass": ("kg", "re-impacted mass"),
}


def run_path(out: str, varied: str, value: float) -> str:
    """The run file of one resolution, beside the study file."""
    stem = out[:-3] if out.endswith(".h5") else out
    return f"{stem}.{varied}-{value:g}.h5"


def metrics(path: str) -> tuple[dict[str, float], np.ndarray, np.ndarray]:
    """The :data:`METRICS` of a finished grazing run file, and its width profile."""
    from ..io import load, read

    run = load(path)
    t, e = run.outcome["trench"], run.outcome["ejecta"]
    shock = run.outcome.get("shock", {})
    with read(path) as f:
        names = [str(n) for n in f["materials"].attrs["names"]]
    width = np.asarray(t["width"], np.float64)
    melted = np.asarray(shock.get("melted_mass", np.zeros(len(names))), np.float64)
    out = {
        "trench_length": float(t["length"]),
        "max_depth": float(t["max_depth"]),
        "smooth_max_depth": float(np.max(t["smooth_depth"])),
        "volume": float(t["volume"]),
        "soft_volume": float(t["soft_volume"]),
        "mean_width": float(width[width > 0].mean()) if np.any(width > 0) else 0.0,
        "melted_ice": float(melted[names.index("ice")]) if "ice" in names else 0.0,
        "peak_pressure": float(shock.get("peak_pressure", 0.0)),
        "escaped_mass": float(e["escaped_mass"]),
        "captured_mass": float(e["captured_mass"]),
        "reimpacted_mass": float(e["reimpacted_mass"]),
    }
    return out, np.asarray(t["s_centres"], np.float64), width


def resolution(setup) -> dict[str, float]:
    """What a configuration resolves: patch particles, particle rows per layer (the
    thinnest layer's), cells and impactor particles per impactor radius, Courant number."""
    from ..gravity import impactor_radius
    from ..impact import patch, patch_rows

    cfg = setup.cfg
    rows = [k for _, j, k in patch_rows(cfg) if j == 0]
    r = float(impactor_radius(setup.params.mass, setup.params.density))
    n_i = cfg.impactor_particles
    return {
        "patch_particles": float(len(patch(cfg).x)),
        "rows_per_layer": float(min(rows)),
        "cells_per_impactor_radius": r / cfg.discretisation.dx,
        "impactor_particles_per_radius": (3 * n_i / (4 * math.pi)) ** (1 / 3),
        "courant": float(cfg.discretisation.courant),
    }


def _setups(args, scenario, varied, values):
    from ._common import parse_sets

    sets = parse_sets(args.set)
    if varied in sets:
        raise ConfigError(
            f"--set {varied}={sets[varied]} is invalid with --{varied}s: the study sets it"
        )
    out = []
    for v in values:
        config = scenario.config({**sets, varied: v})
        out.append((config, scenario.builder(config)))  # refuses a bad one before any run
    return out


def _check_values(name: str, values) -> list[float] | None:
    if values is None:
        return None
    if len(values) != 3 or len(set(values)) != 3 or min(values) <= 0:
        raise ConfigError(
            f"--{name} = {' '.join(f'{v:g}' for v in values)} is invalid: must be three "
            "distinct values > 0"
        )
    return sorted(values, reverse=True)  # coarse first: the first answer comes soonest


def _write(out: str, scenario: str, varied: str, values, done, sets, status: str) -> None:
    """The study file, whole, from what is done (written again after every resolution)."""
    import h5py

    from ..convergence import study
    from ..io._base import SCHEMA_VERSIONS, provenance

    tmp = out + ".tmp"
    with h5py.File(tmp, "w") as f:
        f.attrs.update(
            kind="convergence",
            schema_version=SCHEMA_VERSIONS["convergence"],
            created=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            scenario=scenario,
            varied=varied,
            varied_unit=VARIED[varied][0],
            status=status,
            sets_json=json.dumps(sets),
            provenance_json=json.dumps(provenance(), sort_keys=True),
        )
        f.attrs["run_files"] = [os.path.basename(run_path(out, varied, v)) for v in values]
        f.create_dataset("values", data=np.asarray(values, np.float64)).attrs["units"] = VARIED[
            varied
        ][0]
        k = len(done)
        f.attrs["resolutions_done"] = k
        m = f.create_group("metrics")
        for name, (unit, what) in METRICS.items():
            ds = m.create_dataset(name, data=np.asarray([d["metrics"][name] for d in done]))
            ds.attrs.update(units=unit, description=what)
        r = f.create_group("resolution")
        for name in done[0]["resolution"] if done else ():
            r.create_dataset(name, data=np.asarray([d["resolution"][name] for d in done]))
        f.create_dataset("wall_time", data=np.asarray([d["wall"] for d in done])).attrs["units"] = (
            "s"
        )
        w = f.create_group("width_profile")
        for i, d in enumerate(done):
            g = w.create_group(str(i))
            g.create_dataset("s_centres", data=d["s"]).attrs["units"] = "m"
            g.create_dataset("width", data=d["width"]).attrs["units"] = "m"
        if k == 3:
            s = f.create_group("summary")
            for name in METRICS:
                c = study([d["metrics"][name] for d in done], values)
                g = s.create_group(name)
                g.attrs.update(
                    change=c.change,
                    order=c.order,
                    extrapolated=c.extrapolated,
                    gci=c.gci,
                    behaviour=c.behaviour,
                )
    os.replace(tmp, out)  # a reader sees the old file or the new one, never half of one


def table(values, done, varied: str) -> str:
    """The summary as text: each metric fine to coarse, its change, order and estimate."""
    from ..convergence import study

    unit = VARIED[varied][0]
    head = [f"{varied} [{unit}]" if unit else varied] + [f"{v:g}" for v in values]
    rows = [head + ["change", "order", "Richardson", "GCI", "behaviour"]]
    for key in ("patch_particles", "rows_per_layer", "cells_per_impactor_radius", "courant"):
        rows.append([key] + [f"{d['resolution'][key]:.3g}" for d in done] + [""] * 5)
    for name, (u, _) in METRICS.items():
        vals = [d["metrics"][name] for d in done]
        c = study(vals, values)
        rows.append(
            [f"{name} [{u}]"]
            + [f"{v:.4g}" for v in vals]
            + [
                f"{100 * c.change:.1f}%",
                f"{c.order:.2f}" if math.isfinite(c.order) else "-",
                f"{c.extrapolated:.4g}" if math.isfinite(c.extrapolated) else "-",
                f"{100 * c.gci:.1f}%" if math.isfinite(c.gci) else "-",
                c.behaviour,
            ]
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(x.ljust(w) for x, w in zip(r, widths)).rstrip() for r in rows)


def _done(f) -> list[dict]:
    """The finished resolutions of an open study file, as :func:`table` takes them."""
    k = int(f.attrs["resolutions_done"])
    return [
        dict(
            metrics={n: float(f["metrics"][n][i]) for n in METRICS},
            resolution={n: float(f["resolution"][n][i]) for n in f["resolution"]},
            wall=float(f["wall_time"][i]),
        )
        for i in range(k)
    ]


def info(path: str, f) -> int:
    """``jaxmpm info`` of a study file: what was refined, the run files, and the table."""
    from ._info import status

    done, values = _done(f), [float(v) for v in f["values"][:]]
    print(f"file:        {path} (convergence study, schema {int(f.attrs['schema_version'])})")
    print(f"scenario:    {f.attrs['scenario']}   status: {status(f.attrs)}")
    sets = " ".join(f"--set {k}={v}" for k, v in json.loads(f.attrs["sets_json"]).items())
    print(f"refined:     {f.attrs['varied']}, the rest as {sets or 'the defaults'}")
    walls = ", ".join(f"{d['wall']:.0f} s" for d in done)
    print(f"run files:   {', '.join(f.attrs['run_files'])} ({len(done)} of 3 done: {walls})")
    if len(done) == 3:
        print(table(values, done, str(f.attrs["varied"])))
    return 0


def cmd_converge(args) -> int:
    from .. import scenarios
    from ..io import check_writable, load
    from ._common import guarded, parse_sets

    scenario = scenarios.get(args.scenario)
    if scenario.kind != "grazing":
        raise ConfigError(
            f"SCENARIO = {args.scenario!r} is invalid for converge: its metrics are a grazing "
            "impact's (grazing-mars)"
        )
    given = [(n, _check_values(n, getattr(args, n))) for n in ("spacings", "courants")]
    given = [(n, v) for n, v in given if v is not None]
    if len(given) != 1:
        raise ConfigError(
            "--spacings and --courants are invalid together or both missing: give one"
        )
    name, values = given[0]
    varied = name[:-1]
    setups = _setups(args, scenario, varied, values)
    check_writable(args.out, force=args.force or args.resume, resumable=True)
    plot = args.plot or (args.out[:-3] if args.out.endswith(".h5") else args.out) + ".png"
    check_writable(plot, "--plot", force=True)
    paths = [run_path(args.out, varied, v) for v in values]
    for path, (config, _) in zip(paths, setups):
        check_writable(path, "run file", force=args.force or args.resume, resumable=True)
        if args.resume and os.path.exists(path) and load(path).config != config:
            raise ConfigError(
                f"run file = {path!r} holds another configuration: pass --force to run it anew"
            )
    from ..driver import run_grazing

    def job():
        done = []
        for value, path, (config, setup) in zip(values, paths, setups):
            t0 = time.perf_counter()
            state = load(path).status if os.path.exists(path) and args.resume else None
            if state != "complete":
                print(f"{varied} = {value:g}: running {path}", file=sys.stderr)
                run_grazing(
                    setup,
                    path,
                    scenario.name,
                    progress=not args.quiet,
                    resume=state is not None,
                )
            else:
                print(f"{varied} = {value:g}: {path} is complete, reused", file=sys.stderr)
            m, s, w = metrics(path)
            done.append(
                dict(
                    metrics=m,
                    s=s,
                    width=w,
                    resolution=resolution(setup),
                    wall=time.perf_counter() - t0,
                )
            )
            _write(
                args.out,
                scenario.name,
                varied,
                values,
                done,
                parse_sets(args.set),
                "complete" if len(done) == 3 else "running",
            )
        print(table(values, done, varied))
        from ..io import read
        from ..plot import convergence_figure

        with read(args.out) as f:
            convergence_figure(f).savefig(plot, dpi=110)
        print(f"wrote {args.out} and {plot}")
        return 0

    kept = "every finished resolution's run file, and its metrics"
    return guarded(job, args.out, kept)
