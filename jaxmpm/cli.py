"""The ``jaxmpm`` command: ``scenarios``, ``run``, ``info``, ``plot``, ``fit``,
``fit-properties``.

Bad input exits with status 2 and one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import warnings

from .errors import ConfigError

EXIT_BAD_INPUT = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, status 2
        raise ConfigError(f"{self.prog}: {message}")


def _parse_sets(items: list[str]) -> dict[str, str]:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set {item!r} is invalid: must be key=value")
        out[key.strip()] = value.strip()
    return out


def cmd_scenarios(args) -> int:
    from . import scenarios

    names = [args.name] if args.name else scenarios.names()
    for name in names:
        s = scenarios.get(name)
        print(f"{s.name}: {s.summary}")
        width = max(len(p.name) for p in s.parameters)
        for p in s.parameters:
            unit = "" if p.unit in ("", "-") else f" [{p.unit}]"
            valid = f"; one of {', '.join(p.choices)}" if p.choices else \
                (f"; {p.valid}" if p.valid else "")
            print(f"  {p.name:<{width}}  = {p.default!r}{unit}  {p.doc}{valid}")
        print()
    return 0


def _resume_config(args, scenario) -> dict:
    """The configuration stored in an interrupted run file, for ``--resume``."""
    from .io import read

    if scenario.kind != "grazing":
        raise ConfigError(f"--resume is invalid for scenario {scenario.name!r}: only "
                          "grazing-mars runs can be resumed")
    if args.set:
        raise ConfigError("--set is invalid with --resume: the run continues with the "
                          "configuration stored in its file")
    with read(args.out, name="--out") as f:
        if f.attrs.get("scenario") != scenario.name:
            raise ConfigError(f"--out = {args.out!r} is invalid for --resume: it holds a "
                              f"{f.attrs.get('scenario')!r} run, not {scenario.name!r}")
        if f.attrs.get("status") == "complete":
            raise ConfigError(f"--out = {args.out!r} is invalid for --resume: the run is "
                              "already complete")
        if "checkpoint" not in f:
            raise ConfigError(f"--out = {args.out!r} is invalid for --resume: it has no "
                              "checkpoint (interrupted before the first chunk)")
        return scenario.config(json.loads(f["config"].attrs["config_json"]))


def _sigterm_to_interrupt(signum, frame):
    raise KeyboardInterrupt


def guarded(call, out: str, kept: str) -> int:
    """Run the long job ``call()`` (it returns the exit status): SIGTERM ends it like
    Ctrl-C, and an interruption (status 130) or a failure (status 1) is one line on stderr
    saying what ``out`` keeps (``kept``), never a traceback.  Bad input (ConfigError)
    passes through to :func:`main` (status 2)."""
    import threading

    # handlers can only be installed from the main thread
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _sigterm_to_interrupt) if main_thread else None
    shown = warnings.showwarning
    # warnings (a fit start that stops, an undetermined parameter) as one line each
    warnings.showwarning = lambda message, *a, **k: print(f"jaxmpm: warning: {message}",
                                                          file=sys.stderr)
    try:
        return call()
    except KeyboardInterrupt:
        print(f"jaxmpm: interrupted; {out} keeps {kept}", file=sys.stderr)
        return 130
    except ConfigError:
        raise
    except Exception as e:
        msg = str(e).strip().splitlines()
        print(f"jaxmpm: failed: {msg[0] if msg else type(e).__name__} ({out} keeps {kept})",
              file=sys.stderr)
        return 1
    finally:
        warnings.showwarning = shown
        if main_thread:
            signal.signal(signal.SIGTERM, previous)


def cmd_run(args) -> int:
    from . import scenarios
    from .io import check_writable

    scenario = scenarios.get(args.scenario)
    if args.resume:
        config = _resume_config(args, scenario)
    else:
        config = scenario.config(_parse_sets(args.set))
        check_writable(args.out)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        setup = scenario.builder(config)  # may raise ConfigError (e.g. dt above the CFL limit)
    for w in caught:
        print(f"jaxmpm: warning: {w.message}", file=sys.stderr)
    from .driver import run, run_grazing, run_orbits

    runner = {"orbits": run_orbits, "grazing": run_grazing}.get(scenario.kind, run)
    kw = {"resume": True} if args.resume else {}

    def job():
        runner(setup, args.out, scenario.name, progress=not args.quiet, **kw)
        print(f"wrote {args.out}")
        return 0

    return guarded(job, args.out, "every finished chunk (its status says interrupted or "
                   "failed)")


def cmd_info(args) -> int:
    import numpy as np

    from .io import read

    with read(args.file) as f:
        if f.attrs.get("kind") in ("fit", "ensemble", "fit-properties"):
            from inference import cli as icli

            return {"fit": icli.info, "ensemble": icli.info_ensemble,
                    "fit-properties": icli.info_properties}[f.attrs["kind"]](args.file, f)
        if f.attrs.get("kind", "mpm") == "orbits":
            return _info_orbits(args.file, f)
        if f.attrs.get("kind", "mpm") == "grazing":
            return _info_grazing(args.file, f)
        a = f.attrs
        cfg = json.loads(f["config"].attrs["config_json"])
        print(f"file:        {args.file} (schema {int(a['schema_version'])}, jaxmpm "
              f"{a['jaxmpm_version']})")
        print(f"scenario:    {a['scenario']}   status: {a['status']}")
        print(f"steps:       {int(a['steps_done'])} of {int(a['steps_total'])}, "
              f"dt = {float(a['dt']):.6g} s")
        g = f["grid"].attrs
        n = f["particles/mass"].shape[0]
        print(f"grid:        {tuple(int(c) for c in g['cells'])} cells, dx = {float(g['dx']):.6g} "
              f"m; {n} particles; materials: {', '.join(map(str, f['materials'].attrs['names']))}")
        print("config:      " + ", ".join(f"{k}={v}" for k, v in sorted(cfg.items())))
        d = f["diagnostics"]
        if "time" in d and d["time"].shape[0]:
            t = d["time"][:]
            e = d["kinetic_energy"][:] + d["strain_energy"][:]
            p = d["momentum"][:]
            unit = d["kinetic_energy"].attrs["units"]
            print(f"time:        {t[0]:.6g} .. {t[-1]:.6g} s ({len(t)} diagnostic rows, "
                  f"{f['snapshots/time'].shape[0]} snapshots)")
            print(f"energy:      initial {e[0]:.6g} {unit}, final {e[-1]:.6g} {unit}; "
                  f"max |drift| {100 * np.max(np.abs(e - e[0])) / abs(e[0]):.3g} %"
                  if e[0] else f"energy: initial 0, final {e[-1]:.6g} {unit}")
            print(f"kinetic:     min {d['kinetic_energy'][:].min():.6g} {unit}, strain: max "
                  f"{d['strain_energy'][:].max():.6g} {unit}")
            print(f"momentum:    initial {np.array2string(p[0], precision=6)}, max |change| "
                  f"{np.max(np.abs(p - p[0])):.3g} {d['momentum'].attrs['units']}")
            print(f"mass:        max |change| {np.max(np.abs(d['mass'][:] - d['mass'][0])):.3g} "
                  f"{d['mass'].attrs['units']}")
            names = [str(x) for x in f["bodies"].attrs["names"]]
            body, mass = f["particles/body"][:], f["particles/mass"][:]
            bm = d["body_momentum"]
            for b, name in enumerate(names):
                mb = mass[body == b].sum()
                print(f"body {name}: centre-of-mass velocity "
                      f"{np.array2string(bm[0, b] / mb, precision=4)} -> "
                      f"{np.array2string(bm[-1, b] / mb, precision=4)} m/s")
    return 0


def _info_orbits(path, f) -> int:

    from .capture import moon_table
    from .io import read_fragments

    a = f.attrs
    cfg = json.loads(f["config"].attrs["config_json"])
    print(f"file:        {path} (schema {int(a['schema_version'])}, jaxmpm {a['jaxmpm_version']})")
    print(f"scenario:    {a['scenario']}   status: {a['status']}")
    print(f"particles:   {int(a['particles_done'])} of {int(a['particles_total'])} propagated "
          f"for {cfg['t_end']:.6g} s (J2 {'on' if cfg['j2'] else 'off'}, rtol {cfg['rtol']:g})")
    print("config:      " + ", ".join(f"{k}={v}" for k, v in sorted(cfg.items())))
    out = f["outcome"]
    if "class" not in out:
        print("outcome:     (no chunk finished)")
        return 0
    cls, mass = out["class"][:], f["initial/mass"][: out["class"].shape[0]]
    names = [str(c) for c in out.attrs["classes"]]
    total = mass.sum()
    for k, name in enumerate(names):
        m = mass[cls == k].sum()
        print(f"{name + ':':<13}{int((cls == k).sum()):>8d} particles, {m:.4g} kg "
              f"({100 * m / total:.3g} % of the mass)")
    if "fragments" in f:
        g = f["fragments"]
        frags = read_fragments(g)
        print(f"fragments:   {len(frags)} (friends-of-friends, linking length "
              f"{float(g.attrs['linking_length']):.4g} m); largest:")
        print(moon_table(frags))
    else:
        print("fragments:   not computed (run incomplete)")
    return 0


def _info_grazing(path, f) -> int:
    import numpy as np

    from .capture import moon_table
    from .io import read_fragments

    a = f.attrs
    cfg = json.loads(f["config"].attrs["config_json"])
    n = f["particles/mass"].shape[0]
    print(f"file:        {path} (schema {int(a['schema_version'])}, jaxmpm {a['jaxmpm_version']})")
    print(f"scenario:    {a['scenario']}   status: {a['status']}   stage: {a['stage']}")
    print(f"MPM phase:   {int(a['steps_done'])} of {int(a['steps_total'])} steps, dt = "
          f"{float(a['dt']):.4g} s, from t = {float(a['entry_time']):.4g} s (zone entry); "
          f"{n} particles, grid {tuple(int(c) for c in f['grid'].attrs['cells'])} cells of "
          f"{float(f['grid'].attrs['dx']) / 1e3:.4g} km")
    print(f"impact:      preset {cfg['preset']}, angle {cfg['angle']} deg, speed "
          f"{cfg['speed']} m/s, azimuth {cfg['azimuth']} deg, mass "
          f"{float(f['particles/mass'][:][f['particles/body'][:] == 1].sum()):.4g} kg, "
          f"cores {cfg['cores']}")
    b = f["budget"]
    if "time" in b:
        i = -1
        total = float(b["mass_on_grid"][0] + b["mass_free"][0] + b["mass_landed"][0])
        print(f"budget:      at t = {b['time'][i]:.4g} s: on grid {b['mass_on_grid'][i]:.4g} kg, "
              f"free {b['mass_free'][i]:.4g} kg, landed {b['mass_landed'][i]:.4g} kg "
              f"(total {total:.6g} kg)")
    if "outcome" not in f:
        print("outcome:     not yet (run incomplete; continue with jaxmpm run grazing-mars "
              f"--out {path} --resume)")
        return 0
    t = f["outcome/trench"]
    w = t["width"][:]
    dug = np.nonzero(w > 0)[0]
    print(f"trench:      length {float(t['length'][()]) / 1e3:.1f} km, max depth "
          f"{float(t['max_depth'][()]) / 1e3:.2f} km, volume {float(t['volume'][()]):.4g} m^3, "
          f"ice exposed over {float(t['ice_exposed_area'][()]) / 1e6:.4g} km^2")
    if len(dug):
        seg = w[dug[0]: dug[-1] + 1]
        k = max(1, len(seg) // 3)  # about a third at each end; the rest is the middle
        mid = seg[k:len(seg) - k] if len(seg) > 2 * k else seg
        print(f"width:       mean {np.mean(np.r_[seg[:k], seg[-k:]]) / 1e3:.0f} km over the "
              f"first and last {k} bins, {np.mean(mid) / 1e3:.0f} km over the middle "
              f"{len(mid)}, max {seg.max() / 1e3:.0f} km (along {len(seg)} bins)")
    e = f["outcome/ejecta"]
    print(f"ejecta:      captured {float(e['captured_mass'][()]):.4g} kg, escaped "
          f"{float(e['escaped_mass'][()]):.4g} kg, re-impacted "
          f"{float(e['reimpacted_mass'][()]):.4g} kg, still on the grid "
          f"{float(e['grid_mass'][()]):.4g} kg")
    g = f["outcome/fragments"]
    frags = read_fragments(g)
    print(f"fragments:   {len(frags)} captured (friends-of-friends, linking length "
          f"{float(g.attrs['linking_length']) / 1e3:.4g} km)")
    print(moon_table(frags))
    return 0


def cmd_plot(args) -> int:
    import os

    from .io import read
    from .plot import plot_run

    read(args.file).close()  # a bad input file is refused before anything is created
    if os.path.exists(args.out) and not os.path.isdir(args.out):
        raise ConfigError(f"--out = {args.out!r} cannot be written: it is a file, not a "
                          "directory")
    try:
        os.makedirs(args.out, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"--out = {args.out!r} cannot be written: {e.strerror}") from None
    if not os.access(args.out, os.W_OK):
        raise ConfigError(f"--out = {args.out!r} cannot be written: permission denied")
    with read(args.file) as f:
        kind = f.attrs.get("kind", "mpm")
    if kind in ("fit", "ensemble", "fit-properties"):
        from inference import cli as icli

        paths = {"fit": icli.plot, "ensemble": icli.plot_ensemble_file,
                 "fit-properties": icli.plot_properties}[kind](args.file, args.out)
    else:
        paths = plot_run(args.file, args.out)
    for p in paths:
        print(f"wrote {p}")
    return 0


def cmd_fit(args) -> int:
    from inference.cli import cmd_fit as run_fit  # the inference layer sits above the CLI's

    return run_fit(args)


def cmd_fit_properties(args) -> int:
    from inference.cli import cmd_fit_properties as run_fit

    return run_fit(args)


def _fit_arguments(p, run_file: str, sets: str):
    """The arguments ``fit`` and ``fit-properties`` share (``run_file``, ``sets``: what
    their help adds about a run file as TARGET and about --set)."""
    p.add_argument("target", help="valles, phobos-deimos, valles+phobos-deimos, or a finished "
                   "grazing-mars run file whose trench is the target (its configuration is "
                   f"then the fit's: --set changes it{run_file})")
    p.add_argument("--out", required=True, help="output HDF5 file (written every iteration)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help=f"grazing-mars parameter (repeatable){sets}")
    p.add_argument("--target-scale", type=float, default=1.0,
                   help="scale the Valles trench by this factor (for reduced patches)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="jaxmpm", description="Differentiable MPM simulator of grazing impacts.")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p = sub.add_parser("scenarios", help="list scenarios with every parameter, default and unit")
    p.add_argument("name", nargs="?", help="show only this scenario")
    p.set_defaults(fn=cmd_scenarios)
    p = sub.add_parser("run", help="run a scenario and write an HDF5 file as it goes")
    p.add_argument("scenario")
    p.add_argument("--out", required=True, help="output HDF5 file")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario parameter (repeatable)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted grazing-mars run in --out from its checkpoint")
    p.set_defaults(fn=cmd_run)
    p = sub.add_parser("info", help="print a summary of a run file")
    p.add_argument("file")
    p.set_defaults(fn=cmd_info)
    p = sub.add_parser("plot", help="write PNG figures of a run file")
    p.add_argument("file")
    p.add_argument("--out", required=True, help="directory for the PNGs")
    p.set_defaults(fn=cmd_plot)
    p = sub.add_parser("fit", help="fit impact angle, speed and mass to a target (optax)")
    _fit_arguments(p, "; angle, speed or mass move the start off the run's own impact",
                   "; angle, speed and mass set the start")
    p.add_argument("--steps", type=int, default=30, help="iterations per start (30)")
    p.add_argument("--starts", type=int, default=1,
                   help="number of starts: the given one and perturbations of it (1)")
    p.add_argument("--optimizer", default="adam", help="adam (default) or lbfgs")
    p.add_argument("--lr", type=float, default=None, help="Adam learning rate (0.1)")
    p.add_argument("--mode", default="forward", help="forward (jacfwd, default) or reverse")
    p.add_argument("--free", default="angle,speed,mass",
                   help="parameters fitted, comma-separated (angle,speed,mass)")
    p.add_argument("--no-laplace", action="store_true",
                   help="skip the Laplace covariance at the optimum")
    p.add_argument("--slice", type=int, default=0, metavar="N",
                   help="also evaluate an N x N loss slice about the optimum, N odd (0: "
                   "none), in speed and mass (or in the two --free parameters, or the one "
                   "and speed or mass)")
    p.set_defaults(fn=cmd_fit)
    p = sub.add_parser("fit-properties", help="fit material constants and layer thicknesses "
                       "to a target (reverse mode)")
    _fit_arguments(p, "", ": the impact, and the layer thicknesses the fit starts from")
    p.add_argument("--free", required=True, metavar="FIELD:NAME,...",
                   help="entries fitted, comma-separated, e.g. layers:ice,cohesion:soil; FIELD "
                   "is youngs_modulus, density, cohesion, friction, yield_max, tension or "
                   "layers, NAME a material (or a layer)")
    p.add_argument("--steps", type=int, default=30, help="Adam iterations (30)")
    p.add_argument("--lr", type=float, default=0.05,
                   help="Adam learning rate in the log of each value (0.05)")
    p.set_defaults(fn=cmd_fit_properties)
    return ap


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        return args.fn(args)
    except ConfigError as e:
        print(f"jaxmpm: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
