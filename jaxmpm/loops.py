"""Time loops over ``lax.scan``: a state after ``n`` steps, or a trajectory of observables.

``checkpoints`` picks the reverse-mode strategy:

* ``None``: a plain ``lax.scan``.  Forward mode (``jax.jvp``/``jacfwd``) needs nothing else
  and keeps memory constant in the number of steps.
* an ``int`` ``c``: ``equinox.internal.scan(kind="checkpointed")``, online treeverse with ``c``
  stored states, so reverse-mode memory is bounded by ``c`` states whatever the number of
  steps, for a logarithmic number of recomputations.
* ``"sqrt"``: two-level checkpointing with blocks of ``k = ceil(sqrt(n))`` steps: the
  state entering every block is stored, and a block being differentiated stores the state
  entering each of its steps.  Memory is about ``2 sqrt(n)`` states; each step is
  recomputed twice.  The cheapest bounded-memory choice when ``n`` is known.  With
  ``light_step=True`` (a step whose own reverse rule stores only its input, as
  :class:`jaxmpm.mpm.FusedAdjoint` does) the steps are not checkpointed again: the same memory,
  one recomputation fewer.
* ``"all"``: checkpoint every step (memory linear in steps; no recomputation beyond one
  step).

Reverse mode through the checkpointed loops is supported; forward mode is not (use
``checkpoints=None`` for ``jvp``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Literal

import equinox.internal as eqxi
import jax

Checkpoints = None | int | Literal["all", "sqrt"]


def scan(body, init, length: int, checkpoints: Checkpoints = None, light_step: bool = False):
    """``lax.scan(body, init, None, length)`` with the reverse-mode strategy ``checkpoints``
    (``light_step``: see the module doc)."""
    if checkpoints is None:
        return jax.lax.scan(body, init, None, length=length)
    if checkpoints == "sqrt":
        return _two_level(body, init, length, light_step)
    if not (checkpoints == "all" or (isinstance(checkpoints, int) and checkpoints >= 1)):
        raise ValueError(
            f"checkpoints = {checkpoints!r} is invalid: must be None, an int >= 1, 'sqrt' or 'all'"
        )
    return eqxi.scan(body, init, None, length=length, kind="checkpointed", checkpoints=checkpoints)


def _two_level(body, init, length: int, light_step: bool = False):
    k = max(1, math.ceil(math.sqrt(length)))
    blocks, rest = divmod(length, k)
    step = body if light_step else jax.checkpoint(body)

    @jax.checkpoint
    def block(c, _):
        return jax.lax.scan(step, c, None, length=k)

    carry, ys = jax.lax.scan(block, init, None, length=blocks)
    ys = jax.tree.map(lambda y: y.reshape((blocks * k,) + y.shape[2:]), ys)
    if rest:
        carry, tail = jax.lax.scan(step, carry, None, length=rest)
        ys = jax.tree.map(lambda a, b: jax.numpy.concatenate([a, b]), ys, tail)
    return carry, ys


def repeated(
    step: Callable[[Any], Any], n: int, checkpoints: Checkpoints = None, light_step: bool = False
):
    """Return ``f(state)`` that applies ``step`` ``n`` times (``light_step``: see the
    module doc)."""

    def f(state):
        final, _ = scan(lambda c, _: (step(c), None), state, n, checkpoints, light_step)
        return final

    return f


def trajectory(
    step: Callable[[Any], Any],
    n: int,
    observe: Callable[[Any], Any],
    checkpoints: Checkpoints = None,
    light_step: bool = False,
):
    """Return ``f(state) -> (final, observed)``, ``observed`` stacked over the ``n`` steps
    (the observation is taken after each step; ``light_step``: see the module doc)."""

    def body(c, _):
        c = step(c)
        return c, observe(c)

    def f(state):
        return scan(body, state, n, checkpoints, light_step)

    return f
