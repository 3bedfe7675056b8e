"""Error types shared by the library, the scenarios and the command line."""

from __future__ import annotations

import jax
import numpy as np


class ConfigError(ValueError):
    """Bad input, found before anything compiles.

    The message names the parameter, the value given and the valid range, so that
    the command line can print it as one line and exit with status 2.
    """


def require(condition: bool | np.bool_, name: str, value, valid: str) -> None:
    """Raise :class:`ConfigError` unless ``condition`` holds.

    >>> require(2 > 0, "cells", 2, "an integer >= 1")
    """
    if not condition:
        raise ConfigError(f"{name} = {value!r} is invalid: must be {valid}")


def concrete(x):
    """The NumPy value of ``x``, or None while it is traced (the value is then checked in
    the run, with ``equinox.error_if``)."""
    try:
        return np.asarray(x)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None
