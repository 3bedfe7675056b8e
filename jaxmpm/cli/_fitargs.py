"""The command line's ``fit`` and ``fit-properties`` commands: their arguments (the work
is in :mod:`jaxmpm.cli._fit`, imported when a fit runs, so that the parser stays light)."""

from __future__ import annotations

from ..constants import SI


def cmd_fit(args) -> int:
    from ._fit import cmd_fit as run_fit

    return run_fit(args)


def cmd_fit_properties(args) -> int:
    from ._fit import cmd_fit_properties as run_fit

    return run_fit(args)


def _fit_arguments(p, run_file: str, sets: str):
    """The arguments ``fit`` and ``fit-properties`` share (``run_file``, ``sets``: what
    their help adds about a run file as TARGET and about --set)."""
    p.add_argument(
        "target",
        help="valles, phobos-deimos, valles+phobos-deimos, or a finished "
        "grazing-mars run file whose trench is the target (its configuration is "
        f"then the fit's: --set changes it{run_file})",
    )
    p.add_argument("--out", required=True, help="output HDF5 file (written every iteration)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help=f"grazing-mars parameter (repeatable){sets}",
    )
    p.add_argument(
        "--target-scale",
        type=float,
        default=1.0,
        help="scale the Valles trench by this factor (for reduced patches)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--force", action="store_true", help="replace --out if it exists")


def add_fit_commands(sub, command) -> None:
    """``fit`` and ``fit-properties`` on the subcommand parsers ``sub`` (``command(sub,
    name, help)`` makes one)."""
    p = command(sub, "fit", "fit impact angle, speed and mass to a target (optax)")
    _fit_arguments(
        p,
        "; angle, speed or mass move the start off the run's own impact",
        "; angle, speed and mass set the start",
    )
    p.add_argument("--steps", type=int, default=30, help="iterations per start (30)")
    p.add_argument(
        "--starts",
        type=int,
        default=1,
        help="number of starts: the given one and perturbations of it (1)",
    )
    p.add_argument(
        "--optimizer", default="adam", choices=("adam", "lbfgs"), help="optimiser (adam)"
    )
    p.add_argument("--lr", type=float, default=None, help="Adam learning rate (0.1)")
    p.add_argument(
        "--mode",
        default="forward",
        choices=("forward", "reverse"),
        help="derivative mode: forward (jacfwd, default) or reverse",
    )
    p.add_argument(
        "--free",
        default="angle,speed,mass",
        help="parameters fitted, comma-separated (angle,speed,mass)",
    )
    p.add_argument(
        "--min-speed",
        type=float,
        default=SI["mars_escape_speed"],
        help=f"the lowest speed searched, m/s (Mars's escape speed, "
        f"{SI['mars_escape_speed']:.0f}: hyperbolic approaches; below it a bound orbit "
        "approached from its apoapsis; 0: every speed)",
    )
    p.add_argument(
        "--no-laplace", action="store_true", help="skip the Laplace covariance at the optimum"
    )
    p.add_argument(
        "--slice",
        type=int,
        default=0,
        metavar="N",
        help="also evaluate an N x N loss slice about the optimum, N odd (0: "
        "none), in speed and mass (or in the two --free parameters, or the one "
        "and speed or mass)",
    )
    p.set_defaults(fn=cmd_fit)
    p = command(
        sub,
        "fit-properties",
        "fit material constants and layer thicknesses to a target (reverse mode)",
    )
    _fit_arguments(p, "", ": the impact, and the layer thicknesses the fit starts from")
    p.add_argument(
        "--free",
        required=True,
        metavar="FIELD:NAME,...",
        help="entries fitted, comma-separated, e.g. layers:ice,cohesion:soil; FIELD "
        "is youngs_modulus, density, cohesion, friction, yield_max, tension or "
        "layers, NAME a material (or a layer)",
    )
    p.add_argument("--steps", type=int, default=30, help="Adam iterations (30)")
    p.add_argument(
        "--lr", type=float, default=0.05, help="Adam learning rate in the log of each value (0.05)"
    )
    p.set_defaults(fn=cmd_fit_properties)
