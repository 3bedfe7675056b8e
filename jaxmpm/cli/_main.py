"""The ``jaxmpm`` command: ``scenarios``, ``run``, ``info``, ``plot``, ``fit``,
``fit-properties``.

Bad input exits with status 2 and one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import warnings

from ..errors import ConfigError
from ._common import EXIT_BAD_INPUT, Parser, error_line, guarded, parse_sets
from ._fitargs import add_fit_commands
from ._info import cmd_info
from ._plot import cmd_plot

#: The status of a command whose output pipe closed (as a Unix tool killed by SIGPIPE).
EXIT_BROKEN_PIPE = 128 + 13


#: what ``--set`` may change on ``--resume``: a block-sparse grid's capacity, for a run that
#: stopped on a full grid (the layout of the nodal arrays, not the numbers), and the devices
#: that the MPM phase runs over, with their particle slots (the numbers to round-off)
RESUMABLE = ("grid_headroom", "slabs", "slab_headroom")


def _resume_config(args, scenario) -> dict:
    """The configuration stored in an interrupted run file, for ``--resume``."""
    from ..io import latest_checkpoint, read

    if scenario.kind != "grazing":
        raise ConfigError(
            f"--resume is invalid for scenario {scenario.name!r}: only "
            "grazing-mars runs can be resumed"
        )
    sets = parse_sets(args.set)
    other = sorted(set(sets) - set(RESUMABLE))
    if other:
        raise ConfigError(
            f"--set {other[0]} is invalid with --resume: the run continues with the "
            f"configuration stored in its file (only {', '.join(RESUMABLE)} may change: "
            "the grid's room and the devices, which change the numbers by round-off at most)"
        )
    with read(args.out, name="--out") as f:
        if f.attrs.get("scenario") != scenario.name:
            raise ConfigError(
                f"--out = {args.out!r} is invalid for --resume: it holds a "
                f"{f.attrs.get('scenario')!r} run, not {scenario.name!r}"
            )
        if f.attrs.get("status") == "complete":
            raise ConfigError(
                f"--out = {args.out!r} is invalid for --resume: the run is already complete"
            )
        if latest_checkpoint(f) is None:
            raise ConfigError(
                f"--out = {args.out!r} is invalid for --resume: it has no "
                "checkpoint (interrupted before the first chunk)"
            )
        return scenario.config({**json.loads(f["config"].attrs["config_json"]), **sets})


def _toml_value(v) -> str:
    """``v`` as a TOML value (bool, int, float or string)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    return json.dumps(str(v))  # a basic TOML string: JSON's escapes are TOML's


def case_file(s) -> str:
    """A complete case file of scenario ``s``: every parameter at its default, with its unit,
    meaning and valid range as a comment (``jaxmpm scenarios NAME --toml``)."""
    lines = [
        f"# {s.name}: {s.summary}",
        f"# jaxmpm run {s.name} --config THIS.toml --out run.h5   (--set overrides a value)",
        "",
    ]
    for p in s.parameters:
        unit = "" if p.unit in ("", "-") else f"[{p.unit}] "
        valid = (
            f"; one of {', '.join(p.choices)}" if p.choices else (f"; {p.valid}" if p.valid else "")
        )
        lines.append(f"{p.name} = {_toml_value(p.default)}  # {unit}{p.doc}{valid}")
    return "\n".join(lines) + "\n"


def _case(path: str) -> dict:
    """The parameters of a TOML case file (``--config``), refused in one line when the file
    is missing, is not TOML, or holds tables or arrays."""
    import tomllib

    if not os.path.isfile(path):
        raise ConfigError(f"--config = {path!r} is invalid: no such file")
    try:
        with open(path, "rb") as f:
            values = tomllib.load(f)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"--config = {path!r} is invalid: not TOML ({e})") from None
    for key, value in values.items():
        if isinstance(value, dict | list):
            raise ConfigError(
                f"--config {path!r}: {key} = {value!r} is invalid: must be a number, a boolean "
                "or a string (a case file is flat: one scenario parameter per line)"
            )
    return values


def _stored_config(path: str, scenario) -> dict:
    """The configuration stored in a run file (``--from``), for a run of the same scenario."""
    from ..io import read, readable

    with readable(path, "--from"), read(path, name="--from") as f:
        if f.attrs.get("scenario") != scenario.name:
            raise ConfigError(
                f"--from = {path!r} is invalid: it holds a {f.attrs.get('scenario')!r} run, "
                f"not {scenario.name!r}"
            )
        return json.loads(f["config"].attrs["config_json"])


def cmd_scenarios(args) -> int:
    from .. import scenarios

    if args.toml:
        if not args.name:
            raise ConfigError("--toml is invalid without NAME: a case file is of one scenario")
        print(case_file(scenarios.get(args.name)), end="")
        return 0
    names = [args.name] if args.name else scenarios.names()
    for name in names:
        s = scenarios.get(name)
        print(f"{s.name}: {s.summary}")
        width = max(len(p.name) for p in s.parameters)
        for p in s.parameters:
            unit = "" if p.unit in ("", "-") else f" [{p.unit}]"
            valid = (
                f"; one of {', '.join(p.choices)}"
                if p.choices
                else (f"; {p.valid}" if p.valid else "")
            )
            print(f"  {p.name:<{width}}  = {p.default!r}{unit}  {p.doc}{valid}")
        print()
    return 0


def cmd_converge(args) -> int:
    from ._converge import cmd_converge as run

    return run(args)


def cmd_run(args) -> int:
    from .. import scenarios
    from ..io import check_writable

    scenario = scenarios.get(args.scenario)
    if args.resume:
        if args.config or args.from_file:
            raise ConfigError(
                "--config and --from are invalid with --resume: the run continues with the "
                "configuration stored in its file"
            )
        config = _resume_config(args, scenario)
    else:
        # defaults, then a stored run's configuration, then the case file, then --set
        values = _stored_config(args.from_file, scenario) if args.from_file else {}
        values.update(_case(args.config) if args.config else {})
        values.update(parse_sets(args.set))
        config = scenario.config(values)
        check_writable(args.out, force=args.force, resumable=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        setup = scenario.builder(config)  # may raise ConfigError (e.g. dt above the CFL limit)
    for w in caught:
        print(f"jaxmpm: warning: {w.message}", file=sys.stderr)
    from ..driver import run, run_grazing, run_orbits

    runner = {"orbits": run_orbits, "grazing": run_grazing}.get(scenario.kind, run)
    kw = {"resume": True} if args.resume else {}

    def job():
        runner(setup, args.out, scenario.name, progress=not args.quiet, **kw)
        print(f"wrote {args.out}")
        return 0

    full = (
        "than its capacity",
        f"continue with a larger one: jaxmpm run {scenario.name} --out {args.out} --resume "
        "--set grid_headroom=...",
    )
    kept = "every finished chunk (its status says interrupted or failed)"
    return guarded(job, args.out, kept, hints=(full,) if scenario.kind == "grazing" else ())


#: The examples each command's --help ends with.
EXAMPLES = {
    "scenarios": (
        "  jaxmpm scenarios\n  jaxmpm scenarios grazing-mars\n"
        "  jaxmpm scenarios grazing-mars --toml > case.toml"
    ),
    "run": (
        "  jaxmpm run grazing-mars --out run.h5\n"
        "  jaxmpm run grazing-mars --out run.h5 --set angle=30 --set speed=9000\n"
        "  jaxmpm run grazing-mars --out run.h5 --resume     # after an interruption\n"
        "  jaxmpm run disks --out disks.h5 --set t_end=2 --force\n"
        "  jaxmpm run grazing-mars --config case.toml --set spacing=25e3 --out run.h5\n"
        "  jaxmpm run grazing-mars --from run.h5 --set angle=20 --out run20.h5"
    ),
    "info": "  jaxmpm info run.h5",
    "converge": (
        "  jaxmpm converge grazing-mars --spacings 36e3 25e3 18e3 --out study.h5\n"
        "  jaxmpm converge grazing-mars --courants 0.6 0.3 0.15 --out dt.h5\n"
        "  jaxmpm converge grazing-mars --spacings 36e3 25e3 18e3 --out study.h5 --resume"
    ),
    "plot": "  jaxmpm plot run.h5 --out figures/",
    "fit": (
        "  jaxmpm fit valles --out fit.h5 --steps 20\n"
        "  jaxmpm fit run.h5 --out fit.h5 --free angle,speed --starts 4 --optimizer lbfgs"
    ),
    "fit-properties": (
        "  jaxmpm fit-properties run.h5 --out props.h5 --free layers:ice,cohesion:soil"
    ),
}


def _command(sub, name: str, help: str):
    return sub.add_parser(
        name,
        help=help,
        description=help[0].upper() + help[1:] + ".",
        epilog="examples:\n" + EXAMPLES[name],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__

    ap = Parser(
        prog="jaxmpm",
        description="Differentiable MPM simulator of grazing impacts.",
        epilog=(
            "examples:\n"
            "  jaxmpm scenarios grazing-mars\n"
            "  jaxmpm run grazing-mars --out run.h5 && jaxmpm info run.h5\n"
            "  jaxmpm plot run.h5 --out figures/     # and: paraview run.xdmf\n"
            "  jaxmpm fit run.h5 --out fit.h5 --set angle=13\n"
            "'jaxmpm COMMAND --help' describes each command, with examples."
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--version", action="version", version=f"jaxmpm {__version__}")
    ap.add_argument(
        "-v",
        "--verbose",
        action="store_true",
        help="log the library's debug messages too (before the command)",
    )
    sub = ap.add_subparsers(dest="command", required=True, parser_class=Parser)
    p = _command(sub, "scenarios", "list scenarios with every parameter, default and unit")
    p.add_argument("name", nargs="?", help="show only this scenario")
    p.add_argument(
        "--toml", action="store_true", help="print NAME's complete case file (for run --config)"
    )
    p.set_defaults(fn=cmd_scenarios)
    p = _command(sub, "run", "run a scenario and write an HDF5 file as it goes")
    p.add_argument("scenario")
    p.add_argument("--out", required=True, help="output HDF5 file")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario parameter (repeatable)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--force", action="store_true", help="replace --out if it exists")
    p.add_argument(
        "--config", metavar="CASE.toml", help="parameters from a TOML case file (--set overrides)"
    )
    p.add_argument(
        "--from",
        dest="from_file",
        metavar="RUN.h5",
        help="rerun the configuration stored in a run file (--config and --set override)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted grazing-mars run in --out from its checkpoint",
    )
    p.set_defaults(fn=cmd_run)
    p = _command(sub, "info", "print a summary of a run file")
    p.add_argument("file")
    p.set_defaults(fn=cmd_info)
    p = _command(sub, "plot", "write PNG figures of a run file")
    p.add_argument("file")
    p.add_argument("--out", required=True, help="directory for the PNGs")
    p.set_defaults(fn=cmd_plot)
    p = _command(
        sub,
        "converge",
        "run a grazing scenario at three resolutions and report each outcome metric's convergence",
    )
    p.add_argument("scenario", help="the grazing scenario (grazing-mars)")
    p.add_argument(
        "--spacings", type=float, nargs="+", metavar="M", help="three particle spacings [m]"
    )
    p.add_argument("--courants", type=float, nargs="+", metavar="C", help="three Courant numbers")
    p.add_argument(
        "--out",
        required=True,
        help="the study's HDF5 file; each resolution's run file is written beside it "
        "(OUT less .h5, then .spacing-VALUE.h5)",
    )
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="scenario parameter"
    )
    p.add_argument("--plot", default=None, help="the figure (PNG; OUT less .h5, then .png)")
    p.add_argument(
        "--resume",
        action="store_true",
        help="reuse the complete run files and continue the interrupted one",
    )
    p.add_argument("--force", action="store_true", help="replace OUT and the run files")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(fn=cmd_converge)
    add_fit_commands(sub, _command)
    return ap


def _stderr_handler():
    """A logging handler that writes to whatever ``sys.stderr`` is when a message comes
    (one that kept the stream of its creation would write to a replaced one)."""
    import logging

    class Stderr(logging.StreamHandler):
        @property
        def stream(self):
            return sys.stderr

        @stream.setter
        def stream(self, value):
            pass

    return Stderr()


def _logging(args) -> None:
    """The library's log messages on stderr as ``jaxmpm: ...`` lines: informational ones
    unless ``--quiet``, debug ones with ``-v``."""
    import logging

    level = (
        logging.DEBUG
        if args.verbose
        else logging.WARNING
        if getattr(args, "quiet", False)
        else logging.INFO
    )
    logger = logging.getLogger("jaxmpm")
    logger.setLevel(level)
    if not any(getattr(h, "jaxmpm_cli", False) for h in logger.handlers):
        handler = _stderr_handler()
        handler.setFormatter(logging.Formatter("jaxmpm: %(message)s"))
        handler.jaxmpm_cli = True
        logger.addHandler(handler)


def main(argv: list[str] | None = None) -> int:
    import jax

    # orbits, the approach and the free flights need float64; the MPM phase runs in the
    # dtype its configuration names
    jax.config.update("jax_enable_x64", True)
    try:
        args = build_parser().parse_args(argv)
        _logging(args)
        return args.fn(args)
    except ConfigError as e:
        print(error_line(e), file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:  # the reader went away (``jaxmpm info run.h5 | head``)
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so that the exit's flush does not fail again
        return EXIT_BROKEN_PIPE
