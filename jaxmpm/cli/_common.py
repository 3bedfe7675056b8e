"""What the commands share: one-line errors (status 2), ``--set`` parsing, and the guard
that turns an interruption or a failure of a long job into one line."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import warnings

from ..errors import ConfigError, reason

EXIT_BAD_INPUT = 2


class UsageError(ConfigError):
    """A command line that argparse refuses; ``prog`` names the (sub)command."""

    def __init__(self, prog: str, message: str):
        super().__init__(message)
        self.prog = prog


class Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, status 2
        raise UsageError(self.prog, message)


def error_line(e: ConfigError) -> str:
    """``PROG: error: MESSAGE``, the one line a refusal prints."""
    return f"{getattr(e, 'prog', 'jaxmpm')}: error: {e}"


def parse_sets(items: list[str]) -> dict[str, str]:
    """``--set key=value`` items as a dict (values still strings)."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set {item!r} is invalid: must be key=value")
        out[key.strip()] = value.strip()
    return out


def _sigterm_to_interrupt(signum, frame):
    raise KeyboardInterrupt


def _finished_any(path) -> bool:
    """Whether a file being written holds any finished chunk, step, member or iteration
    (its counters; True where it has none to read)."""
    import h5py

    try:
        with h5py.File(path, "r", locking=False) as f:
            for key in ("steps_done", "members_done", "particles_done"):
                if key in f.attrs:
                    return int(f.attrs[key]) > 0
            if "starts" in f:
                return any(g["loss"].shape[0] > 0 for g in f["starts"].values())
    except (OSError, KeyError, ValueError):
        return False
    return True


def guarded(call, out: str, kept: str, hints=()) -> int:
    """Run the long job ``call()`` (it returns the exit status): SIGTERM ends it like
    Ctrl-C, and an interruption (status 130) or a failure (status 1) is one line on stderr
    saying what ``out`` keeps (``kept``), never a traceback; ``hints`` are ``(words, what to
    do)`` pairs added to a failure whose reason contains the words.  Bad input
    (ConfigError) passes through to :func:`main` (status 2)."""
    import threading

    # handlers can only be installed from the main thread
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _sigterm_to_interrupt) if main_thread else None
    shown = warnings.showwarning
    # warnings (a fit start that stops, an undetermined parameter) as one line each
    warnings.showwarning = lambda message, *a, **k: print(
        f"jaxmpm: warning: {message}", file=sys.stderr
    )

    def what_is_kept():
        if not os.path.exists(out):
            return f"nothing was written to {out}"
        if _finished_any(out):
            return f"{out} keeps {kept}"
        return f"{out} has {kept.replace('every ', 'no ', 1)}"  # "no finished chunk"

    try:
        return call()
    except KeyboardInterrupt:
        print(f"jaxmpm: interrupted; {what_is_kept()}", file=sys.stderr)
        return 130
    except ConfigError:
        raise
    except Exception as e:
        why = reason(e)
        why += "".join(f"; {hint}" for words, hint in hints if words in why)
        print(f"jaxmpm: failed: {why} ({what_is_kept()})", file=sys.stderr)
        return 1
    finally:
        warnings.showwarning = shown
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
