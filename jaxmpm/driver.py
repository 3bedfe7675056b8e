"""Run a scenario in jitted chunks: progress shown, the HDF5 file written as it goes.

The chunk function (``frame_every`` steps of ``lax.scan``, recording diagnostics every step)
compiles once; between chunks the driver writes the diagnostics and a particle snapshot and
flushes the file, so an interrupted run keeps every finished chunk.
"""

from __future__ import annotations

import sys
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from . import __version__
from .io import RunWriter
from .loop import trajectory
from .mpm import MPM, diagnostics, step
from .scenarios import Setup


def observer(model: MPM, body_id: np.ndarray, n_bodies: int):
    """Diagnostics of one state, plus the momentum of every body."""
    body = jnp.asarray(body_id)

    def observe(state):
        d = diagnostics(model, state)
        p = state.particles
        d["body_momentum"] = jax.ops.segment_sum(
            (p.mass[:, None] * p.v).astype(d["momentum"].dtype), body, n_bodies)
        return d

    return observe


def make_chunk(setup: Setup):
    """The jitted function advancing ``frame_every`` steps and returning their diagnostics."""
    model = setup.model
    observe = observer(model, setup.body_id, len(setup.bodies))
    chunk = trajectory(lambda s: step(model, s), setup.frame_every, observe)
    return eqx.filter_jit(chunk), observe


def run(setup: Setup, out: str | None = None, scenario: str = "", progress: bool = True
        ) -> tuple[Any, dict[str, np.ndarray]]:
    """Run ``setup`` to its end; write ``out`` (HDF5) as it goes if given.

    Returns the final state and the diagnostics (numpy arrays, initial row first).
    On KeyboardInterrupt the file is closed with ``status = "interrupted"`` and keeps every
    finished chunk; a runtime error (NaN, CFL) closes it with ``status = "failed: ..."``.
    """
    writer = RunWriter(out, setup, scenario, __version__) if out else None
    chunk, observe = make_chunk(setup)
    state = setup.state
    rows = [jax.tree.map(lambda a: np.asarray(a)[None], observe(state))]
    if writer:
        writer.append_diagnostics(rows[0])
        writer.append_snapshot(state, 0)
        writer.progress(0)
    status = "failed: unknown"
    bar = tqdm(total=setup.n_steps, unit="step", disable=not progress, file=sys.stderr,
               desc=scenario or "run", dynamic_ncols=True)
    done = 0
    try:
        while done < setup.n_steps:
            state, d = chunk(state)
            d = jax.tree.map(np.asarray, d)
            done += setup.frame_every
            rows.append(d)
            if writer:
                writer.append_diagnostics(d)
                writer.append_snapshot(state, done)
                writer.progress(done)
            bar.update(setup.frame_every)
        status = "complete"
    except KeyboardInterrupt:
        status = "interrupted"
        raise
    except Exception as e:  # recorded in the file, then re-raised for the caller
        status = "failed: " + str(e).strip().splitlines()[0][:500] if str(e).strip() else \
            "failed: " + type(e).__name__
        raise
    finally:
        bar.close()
        if writer:
            writer.close(status)
    return state, {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}
