"""``jaxmpm plot``: the figures of any of the project's files, as PNGs."""

from __future__ import annotations

import sys

from ..errors import ConfigError


def cmd_plot(args) -> int:
    from ..io import read, readable

    with readable(args.file):
        return _plot(args, read)


def _plot(args, read) -> int:
    import os

    from ..plot import plot_run

    read(args.file).close()  # a bad input file is refused before anything is created
    if os.path.exists(args.out) and not os.path.isdir(args.out):
        raise ConfigError(f"--out = {args.out!r} cannot be written: it is a file, not a directory")
    try:
        os.makedirs(args.out, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"--out = {args.out!r} cannot be written: {e.strerror}") from None
    if not os.access(args.out, os.W_OK):
        raise ConfigError(f"--out = {args.out!r} cannot be written: permission denied")
    with read(args.file) as f:
        kind = f.attrs.get("kind", "mpm")
    if kind in ("fit", "ensemble", "fit-properties"):
        from . import _fitplots

        paths = {
            "fit": _fitplots.plot,
            "ensemble": _fitplots.plot_ensemble_file,
            "fit-properties": _fitplots.plot_properties,
        }[kind](args.file, args.out)
    else:
        paths = plot_run(args.file, args.out)
    for p in paths:
        print(f"wrote {p}")
    with read(args.file) as f:
        status, kind = str(f.attrs.get("status", "complete")), f.attrs.get("kind", "mpm")
        if kind in ("grazing", "orbits") and not f.attrs.get("complete", status == "complete"):
            # the figures of the outcome need the finished run: say so, not only what was drawn
            print(
                f"jaxmpm: warning: {args.file} is not complete (status: {status}); "
                f"{len(paths)} figure(s) of what it holds so far, none of its outcome",
                file=sys.stderr,
            )
        elif kind == "mpm" and status != "complete":  # the figures end where the run stopped
            print(
                f"jaxmpm: warning: {args.file} is not complete (status: {status}); the "
                f"figures show it up to its last snapshot",
                file=sys.stderr,
            )
    return 0
