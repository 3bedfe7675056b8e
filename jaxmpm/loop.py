"""Time loops over ``lax.scan``: a state after ``n`` steps, or a trajectory of observables.

``checkpoints`` picks the reverse-mode strategy:

* ``None``: a plain ``lax.scan``.  Forward mode (``jax.jvp``/``jacfwd``) needs nothing else
  and keeps memory constant in the number of steps.
* an ``int`` ``c``: ``equinox.internal.scan(kind="checkpointed")``, online treeverse with ``c``
  stored states, so reverse-mode memory is bounded by ``c`` states whatever the number of
  steps, for a logarithmic number of recomputations.
* ``"all"``: checkpoint every step (memory linear in steps; no recomputation beyond one
  step).

Reverse mode through the checkpointed loops is supported; forward mode is not (use
``checkpoints=None`` for ``jvp``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

import equinox.internal as eqxi
import jax

Checkpoints = None | int | Literal["all"]


def _scan(body, init, length: int, checkpoints: Checkpoints):
    if checkpoints is None:
        return jax.lax.scan(body, init, None, length=length)
    return eqxi.scan(body, init, None, length=length, kind="checkpointed", checkpoints=checkpoints)


def repeated(step: Callable[[Any], Any], n: int, checkpoints: Checkpoints = None):
    """Return ``f(state)`` that applies ``step`` ``n`` times."""

    def f(state):
        final, _ = _scan(lambda c, _: (step(c), None), state, n, checkpoints)
        return final

    return f


def trajectory(step: Callable[[Any], Any], n: int, observe: Callable[[Any], Any],
               checkpoints: Checkpoints = None):
    """Return ``f(state) -> (final, observed)``, ``observed`` stacked over the ``n`` steps
    (the observation is taken after each step)."""

    def body(c, _):
        c = step(c)
        return c, observe(c)

    def f(state):
        return _scan(body, state, n, checkpoints)

    return f
