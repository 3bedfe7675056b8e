"""``jaxmpm fit TARGET --out fit.h5``: fit angle, speed and mass of the grazing-mars
scenario to a target; ``jaxmpm fit-properties TARGET --free FIELD:NAME,...``: fit its
material constants and layer thicknesses; ``info`` and ``plot`` of fit and ensemble files.

TARGET is ``valles``, ``phobos-deimos``, ``valles+phobos-deimos`` or a grazing-mars run
file (its simulated trench becomes the target: a synthetic recovery).  The starting point
and the configuration are the scenario's (``--set angle=14 --set spacing=60e3 ...``).
"""

from __future__ import annotations

import math
import os
from types import SimpleNamespace

import h5py
import numpy as np

from inference import targets as tg
from jaxmpm.errors import ConfigError


def _run_file(name: str) -> bool:
    return name not in tg.TARGETS and os.path.isfile(name)


def _config(args, scenario):
    """The fit's grazing-mars configuration: a run file's own as the default when the target
    is one (so that the fit simulates what made the target), the scenario's otherwise;
    ``--set`` on top."""
    import json

    from jaxmpm.io import read

    from ._common import parse_sets

    sets = parse_sets(args.set)
    if _run_file(args.target):
        with read(args.target, "TARGET") as f:
            if f.attrs.get("kind") == "grazing" and "config" in f:
                sets = {**json.loads(f["config"].attrs["config_json"]), **sets}
    return scenario.config(sets)


def _target(name: str, scale: float, fit_cfg, out: str):
    _check_options(
        (("--target-scale", scale, scale > 0 and math.isfinite(scale), "a finite number > 0"),)
    )
    if name in tg.TARGETS:
        if scale != 1.0 and "valles" not in name:
            raise ConfigError(
                f"--target-scale = {scale!r} is invalid with TARGET {name!r}: "
                "it scales the Valles trench only"
            )
        return tg.named(name, scale)
    from jaxmpm.io import read

    if not os.path.isfile(name):
        raise ConfigError(
            f"TARGET = {name!r} is invalid: must be one of {', '.join(tg.TARGETS)}"
            " or a finished grazing-mars run file"
        )
    if scale != 1.0:
        raise ConfigError(
            f"--target-scale = {scale!r} is invalid with a run file as TARGET: it "
            "scales the Valles trench only"
        )
    if os.path.exists(out) and os.path.samefile(out, name):
        raise ConfigError(
            f"--out = {out!r} is invalid: it is the TARGET run file, which the fit would overwrite"
        )
    with read(name, "TARGET") as f:
        if f.attrs.get("kind") != "grazing" or "outcome/trench/smooth_depth" not in f:
            raise ConfigError(
                f"TARGET = {name!r} is invalid: must be one of "
                f"{', '.join(tg.TARGETS)} or a finished grazing-mars run file"
            )
        t = f["outcome/trench"]
        depth, s = t["smooth_depth"][...], t["s_centres"][...]
    import jax.numpy as jnp

    import jaxmpm
    from inference.losses import from_profiles, profiles

    trench = SimpleNamespace(smooth_depth=jnp.asarray(depth), s_centres=jnp.asarray(s))
    s_edges, _ = jaxmpm.outcome.trench_bins(fit_cfg)
    if len(s_edges) - 1 != len(s):
        raise ConfigError(
            f"TARGET = {name!r}: its trench map has {len(s)} bins along the "
            f"track, the fit's configuration {len(s_edges) - 1}; use the run's "
            "patch (--set length=..., spacing=...)"
        )
    return tg.Target(
        trench=from_profiles(profiles(trench, fit_cfg), name=os.path.basename(name)),
        name=os.path.basename(name),
    )


def _truth(path: str, scenario) -> list[float]:
    """The impact (angle [rad], speed [m/s], mass [kg]) of the run file that is the
    target."""
    import json

    from jaxmpm.io import read

    with read(path, "TARGET") as f:
        config = json.loads(f["config"].attrs["config_json"])
    p = scenario.builder(scenario.config(config)).params
    return [float(p.angle), float(p.speed), float(p.mass)]


def _check_options(checks):
    for name, value, ok, valid in checks:
        if not ok:
            raise ConfigError(f"{name} = {value!r} is invalid: must be {valid}")


def cmd_fit(args) -> int:
    from inference._optimise import NAMES, UNITS
    from inference.fit import MODES, OPTIMIZERS, fit, perturbed_starts
    from jaxmpm import scenarios
    from jaxmpm.io import check_writable

    from ._common import guarded

    scenario = scenarios.get("grazing-mars")
    config = _config(args, scenario)
    _check_options(
        (
            ("--steps", args.steps, args.steps >= 1, ">= 1"),
            ("--starts", args.starts, args.starts >= 1, ">= 1"),
            ("--optimizer", args.optimizer, args.optimizer in OPTIMIZERS, f"one of {OPTIMIZERS}"),
            ("--mode", args.mode, args.mode in MODES, f"one of {MODES}"),
            (
                "--lr",
                args.lr,
                args.lr is None or (args.lr > 0 and math.isfinite(args.lr)),
                "a finite number > 0",
            ),
            (
                "--lr",
                args.lr,
                args.lr is None or args.optimizer == "adam",
                "left out with --optimizer lbfgs (its line search sets the step)",
            ),
            (
                "--min-speed",
                args.min_speed,
                math.isfinite(args.min_speed) and args.min_speed >= 0,
                "a finite number >= 0 [m/s]",
            ),
            (
                "--slice",
                args.slice,
                args.slice == 0 or (args.slice >= 3 and args.slice % 2),
                "0 or an odd number >= 3 (so that the optimum is a point of the slice)",
            ),
        )
    )
    free = tuple(n.strip() for n in args.free.split(",") if n.strip())
    if not free or any(n not in NAMES for n in free):
        raise ConfigError(
            f"--free = {args.free!r} is invalid: must be a comma-separated "
            f"subset of {','.join(NAMES)}"
        )
    setup = scenario.builder(config)
    target = _target(args.target, args.target_scale, setup.cfg, args.out)
    check_writable(args.out, force=args.force)  # after the target: --out may name it
    p = setup.params
    x0 = np.asarray([float(p.angle), float(p.speed), float(p.mass)])
    truth = _truth(args.target, scenario) if _run_file(args.target) else None
    starts = perturbed_starts(x0, args.starts, free=free, min_speed=args.min_speed)

    def job():
        # --set checkpoints picks the reverse mode's checkpointing (default "sqrt")
        mode = (
            setup.reverse
            if args.mode == "reverse" and setup.reverse.checkpoints is not None
            else args.mode
        )
        res = fit(
            target,
            setup.cfg,
            starts,
            base=p,
            steps=args.steps,
            optimizer=args.optimizer,
            learning_rate=args.lr,
            mode=mode,
            free=free,
            min_speed=args.min_speed,
            out=args.out,
            progress=not args.quiet,
        )
        with h5py.File(args.out, "a") as f:
            f.attrs["target_scale"] = args.target_scale
            if truth is not None:  # what made the target run: a synthetic recovery's answer
                f["target"].attrs["truth"] = truth
                f["target"].attrs["truth_units"] = list(UNITS)
        a, v, m = (float(t) for t in (res.params.angle, res.params.speed, res.params.mass))
        print(
            f"best (start {res.best_start + 1}): loss {res.loss:.4g}; angle "
            f"{math.degrees(a):.3f} deg, speed {v:.1f} m/s, mass {m:.4g} kg"
        )
        if not args.no_laplace:
            from inference.uncertainty import LAPLACE_UNITS, jacobian_units, laplace

            lap = laplace(target, setup.cfg, [a, v, m], base=p, free=free)
            with h5py.File(args.out, "a") as f:
                g = f.create_group("laplace")
                g.attrs["sigma"] = lap.sigma
                g.attrs["coordinates"] = "angle [rad], speed [m/s], ln mass"
                g.attrs["free"] = list(lap.free)
                units = dict(LAPLACE_UNITS, jacobian=jacobian_units(lap.free))
                for k, unit in units.items():
                    g.create_dataset(k, data=getattr(lap, k)).attrs["units"] = unit
            print(lap.table())
        if args.slice:
            from inference.uncertainty import landscape, slice_axes

            sl = landscape(
                target, setup.cfg, [a, v, m], axes=slice_axes(free), n=args.slice, base=p
            )
            with h5py.File(args.out, "a") as f:
                g = f.create_group("slice")
                g.attrs["axes"] = [NAMES[k] for k in sl.axes]
                for k, data, units in (
                    ("values0", sl.values[0], UNITS[sl.axes[0]]),
                    ("values1", sl.values[1], UNITS[sl.axes[1]]),
                    ("loss", sl.loss, "1"),
                    ("x", sl.x, list(UNITS)),
                ):
                    g.create_dataset(k, data=data).attrs["units"] = units
        print(f"wrote {args.out}")
        return 0

    return guarded(job, args.out, "every finished iteration")


def cmd_fit_properties(args) -> int:
    """``jaxmpm fit-properties TARGET --free layers:ice,cohesion:soil --out F.h5``: fit
    material constants and layer thicknesses of the grazing-mars configuration at its
    impact (``--set``), by reverse mode (:func:`inference.fit_properties`)."""
    from inference.properties import FIELDS, entries, fit_properties
    from jaxmpm import scenarios
    from jaxmpm.io import check_writable

    from ._common import guarded

    scenario = scenarios.get("grazing-mars")
    config = _config(args, scenario)
    _check_options(
        (
            ("--steps", args.steps, args.steps >= 1, ">= 1"),
            ("--lr", args.lr, args.lr > 0 and math.isfinite(args.lr), "a finite number > 0"),
        )
    )
    items = [n.strip() for n in args.free.split(",") if n.strip()]
    free = [tuple(n.split(":")) for n in items]
    if not free or any(len(f) != 2 or not all(f) for f in free):
        raise ConfigError(
            f"--free = {args.free!r} is invalid: must be comma-separated "
            f"FIELD:NAME pairs, FIELD one of {','.join(FIELDS)} and NAME a "
            "material or (for layers) a layer, e.g. layers:ice,cohesion:soil"
        )
    setup = scenario.builder(config)
    entries(setup.cfg, free)  # names checked before the target is read
    target = _target(args.target, args.target_scale, setup.cfg, args.out)
    check_writable(args.out, force=args.force)  # after the target: --out may name it

    def job():
        res = fit_properties(
            target,
            setup.cfg,
            setup.params,
            free,
            steps=args.steps,
            learning_rate=args.lr,
            out=args.out,
            progress=not args.quiet,
            checkpoints=setup.reverse.checkpoints or "sqrt",
        )
        with h5py.File(args.out, "a") as f:
            f.attrs["target_scale"] = args.target_scale
        print(
            f"best: loss {res.loss:.4g}; "
            + ", ".join(
                f"{n} {v:.6g} {FIELDS[n.split(':')[0]][1]}" for n, v in zip(res.names, res.values)
            )
        )
        print(f"wrote {args.out}")
        return 0

    return guarded(job, args.out, "every finished iteration")


# ------------------------------------------------------------------------ info / plot
def info(path, f) -> int:
    a = f.attrs
    print(f"file:        {path} (schema {int(a['schema_version'])}, fit)")
    print(
        f"target:      {a['target']}   optimizer {a['optimizer']}, {a['mode']}-mode "
        f"gradients, {int(a['steps'])} steps per start"
    )
    for k in sorted(f["starts"], key=int):
        g = f["starts"][k]
        if g["loss"].shape[0] == 0:
            print(f"start {int(k) + 1}:     no finished iteration")
            continue
        x0, x1 = g["x"][0], g["x"][-1]
        loss = g["loss"][...]
        stopped = (
            ""
            if np.isfinite(loss[-1])
            else (
                " (stopped where the loss is not finite; best "
                f"{np.nanmin(loss) if np.isfinite(loss).any() else float('nan'):.4g})"
            )
        )
        print(
            f"start {int(k) + 1}:     {g['loss'].shape[0]} iterations, loss {g['loss'][0]:.4g}"
            f" -> {g['loss'][-1]:.4g}{stopped}; angle {math.degrees(x0[0]):.2f} -> "
            f"{math.degrees(x1[0]):.2f} deg, speed {x0[1]:.0f} -> {x1[1]:.0f} m/s, mass "
            f"{x0[2]:.3g} -> {x1[2]:.3g} kg"
        )
    if "best" in f:
        x = f["best/x"][...]
        print(
            f"best:        loss {float(f['best'].attrs['loss']):.4g} (start "
            f"{int(f['best'].attrs['start']) + 1}): angle {math.degrees(x[0]):.3f} deg, "
            f"speed {x[1]:.1f} m/s, mass {x[2]:.4g} kg"
        )
    else:
        print("best:        (fit not finished)")
    if "laplace" in f:
        g = f["laplace"]
        s = g["std"][...]
        c = g["correlation"][...]
        free = list(g.attrs.get("free", ["angle", "speed", "mass"]))
        std = [
            f"{n} " + (v if n in free else "held fixed")
            for n, v in zip(
                ("angle", "speed", "mass"),
                (f"{math.degrees(s[0]):.3g} deg", f"{s[1]:.3g} m/s", f"{s[2]:.3g} kg"),
            )
        ]
        print(f"laplace:     sigma {float(g.attrs['sigma']):g} (relative); std " + ", ".join(std))
        print(
            f"correlation: angle-speed {c[0, 1]:+.3f}, angle-ln mass {c[0, 2]:+.3f}, "
            f"speed-ln mass {c[1, 2]:+.3f}"
        )
    return 0


def info_ensemble(path, f) -> int:
    xs = f["params"][...]
    s = f["summary"]
    done = int(f.attrs.get("members_done", len(xs)))
    print(f"file:        {path} (schema {int(f.attrs['schema_version'])}, ensemble of {len(xs)})")
    from ._info import status

    state = status(f.attrs) if "status" in f.attrs else "complete"
    print(f"status:      {state}; {done} of {len(xs)} members done")
    if done == 0:
        return 0
    print(
        f"angles:      {np.degrees(xs[:, 0]).min():.2f} .. {np.degrees(xs[:, 0]).max():.2f} "
        f"deg; speeds {xs[:, 1].min():.0f} .. {xs[:, 1].max():.0f} m/s; masses "
        f"{xs[:, 2].min():.3g} .. {xs[:, 2].max():.3g} kg"
    )
    for k in ("trench_length", "trench_max_width", "trench_max_depth", "captured_mass"):
        v = s[k][:done]
        print(
            f"{k + ':':<18} min {v.min():.4g}, median {np.median(v):.4g}, max {v.max():.4g} "
            f"[{s[k].attrs['units']}]"
        )
    return 0


def info_properties(path, f) -> int:
    """``jaxmpm info`` of an :func:`inference.fit_properties` file."""
    a = f.attrs
    names, units = list(a["parameter_names"]), list(a["parameter_units"])
    print(f"file:        {path} (schema {int(a['schema_version'])}, fit of properties)")
    print(f"target:      {a['target']}   adam, reverse-mode gradients, {int(a['steps'])} steps")
    g = f["starts/0"]
    n = g["loss"].shape[0]
    if n == 0:
        print("iterations:  none finished")
    else:
        print(f"iterations:  {n}, loss {g['loss'][0]:.4g} -> {g['loss'][-1]:.4g}")
        for k, (name, unit) in enumerate(zip(names, units)):
            print(f"  {name + ':':<24} {g['x'][0, k]:.6g} -> {g['x'][-1, k]:.6g} [{unit}]")
    if "best" in f:
        x = f["best/x"][...]
        print(
            f"best:        loss {float(f['best'].attrs['loss']):.4g}: "
            + ", ".join(f"{name} {v:.6g} {unit}" for name, v, unit in zip(names, x, units))
        )
    else:
        print("best:        (fit not finished)")
    return 0
