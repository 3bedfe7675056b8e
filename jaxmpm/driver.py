"""Run a scenario in jitted chunks: progress shown, the HDF5 file written as it goes.

The chunk function (the steps between two snapshots, one ``lax.scan`` recording diagnostics
every step) compiles once per chunk size (at most two); between chunks the driver writes
the diagnostics and a particle snapshot and flushes the file, so an interrupted run keeps
every finished chunk.
"""

from __future__ import annotations

import logging
import sys
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from . import __version__
from .errors import ConfigError, reason
from .io import RunWriter
from .loops import trajectory
from .mpm import MPM, diagnostics, step
from .scenarios import Setup

log = logging.getLogger(__name__)


def observer(model: MPM, body_id: np.ndarray, n_bodies: int):
    """Diagnostics of one state, plus the momentum of every body."""
    body = jnp.asarray(body_id)

    def observe(state):
        d = diagnostics(model, state)
        p = state.particles
        d["body_momentum"] = jax.ops.segment_sum(
            (p.mass[:, None] * p.v).astype(d["momentum"].dtype), body, n_bodies
        )
        return d

    return observe


def make_chunk(setup: Setup, steps: int):
    """The jitted function advancing ``steps`` steps and returning their diagnostics."""
    model = setup.model
    observe = observer(model, setup.body_id, len(setup.bodies))
    chunk = trajectory(lambda s: step(model, s), steps, observe)
    return eqx.filter_jit(chunk), observe


class _Status:
    """Closes a writer with the run's status: complete, interrupted, or failed: <reason>."""

    def __init__(self, writer):
        self.writer = writer

    def __enter__(self):
        return self

    def __exit__(self, kind, exc, tb):
        if self.writer is None:
            return False
        if kind is None:
            status = "complete"
        elif issubclass(kind, KeyboardInterrupt):
            status = "interrupted"
        else:
            status = "failed: " + reason(exc)[:500]
        self.writer.close(status)
        return False


def run(
    setup: Setup, out: str | None = None, scenario: str = "", progress: bool = True
) -> tuple[Any, dict[str, np.ndarray]]:
    """Run ``setup`` to its end; write ``out`` (HDF5) as it goes if given.

    Returns the final state and the diagnostics (numpy arrays, initial row first).
    On KeyboardInterrupt the file is closed with ``status = "interrupted"`` and keeps every
    finished chunk; a runtime error (NaN, CFL) closes it with ``status = "failed: ..."``.
    """
    from .scenarios.base import chunk_schedule

    writer = RunWriter(out, setup, scenario, __version__) if out else None
    with (
        _Status(writer),  # from here on, an interruption or failure is the file's status
        tqdm(
            total=setup.n_steps,
            unit="step",
            disable=not progress,
            file=sys.stderr,
            desc=scenario or "run",
            dynamic_ncols=True,
        ) as bar,
    ):
        sizes = chunk_schedule(setup.n_steps, setup.config.get("frames", 1))
        chunks = {}
        for k in sizes:
            if k not in chunks:
                chunks[k], observe = make_chunk(setup, k)
        state = setup.state
        log.debug(
            "%s: %d particles, %d steps in %d chunks (%d compiled sizes)",
            scenario or "run",
            state.particles.mass.shape[0],
            setup.n_steps,
            len(sizes),
            len(chunks),
        )
        rows = [jax.tree.map(lambda a: np.asarray(a)[None], observe(state))]
        if writer:
            writer.append_diagnostics(rows[0])
            writer.append_snapshot(state, 0)
            writer.progress(0)
        done = 0
        for k in sizes:
            state, d = chunks[k](state)
            d = jax.tree.map(np.asarray, d)
            done += k
            rows.append(d)
            if writer:
                writer.append_diagnostics(d)
                writer.append_snapshot(state, done)
                writer.progress(done)
            log.debug("step %d of %d, t = %.6g s%s", done, setup.n_steps, float(state.time),
                      f", written to {out}" if writer else "")  # fmt: skip
            bar.update(k)
    return state, {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}


def run_orbits(
    setup, out: str | None = None, scenario: str = "orbits", progress: bool = True
) -> dict[str, Any]:
    """Propagate an :class:`~jaxmpm.scenarios.orbits.OrbitSetup` in chunks of particles,
    classify, and group the captured particles into fragments.

    Every chunk is written (and flushed) as soon as it is done.  Returns the outcome arrays
    and the fragment list.
    """
    from .gravity import FATES, fly
    from .gravity.capture import CAPTURED, CLASSES, capture_weight, classify, fragments
    from .gravity.orbits import elements
    from .io import OrbitWriter

    g, crit = setup.gravity, setup.criteria
    mu = float(g.mu)

    @jax.jit
    def outcome(r0, v0):
        f = fly(
            g,
            r0,
            v0,
            0.0,
            setup.t_end,
            surface_radius=crit.surface_radius,
            escape_radius=setup.escape_radius,
            rtol=setup.rtol,
            atol=setup.atol,
        )
        el = elements(f.r, f.v, mu)
        rows = {
            "fate": f.fate,
            "class": classify(f.r, f.v, f.fate, mu, crit),
            "t": f.t,
            "r": f.r,
            "v": f.v,
            "capture_weight": capture_weight(f.r, f.v, mu, crit),
            "steps": f.steps,
        }
        rows.update({k: getattr(el, k) for k in OrbitWriter.OUTCOME_UNITS if hasattr(el, k)})
        return rows

    n, c = len(setup.mass), min(setup.chunk, len(setup.mass))
    writer = OrbitWriter(out, setup, scenario, __version__, FATES, CLASSES) if out else None
    parts = []
    with (
        _Status(writer),
        tqdm(
            total=n,
            unit="particle",
            disable=not progress,
            file=sys.stderr,
            desc=scenario,
            dynamic_ncols=True,
        ) as bar,
    ):
        for start in range(0, n, c):
            stop = min(n, start + c)
            # pad the last chunk to the chunk size so that it reuses the compiled solve
            idx = np.minimum(np.arange(start, start + c), n - 1)
            rows = jax.tree.map(
                lambda a: np.asarray(a)[: stop - start], outcome(setup.r0[idx], setup.v0[idx])
            )
            parts.append(rows)
            if writer:
                writer.append(rows)
            bar.update(stop - start)
        res = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        cap = res["class"] == CAPTURED
        frags = fragments(res["r"][cap], res["v"][cap], setup.mass[cap], setup.linking_length, mu)
        if writer:
            writer.write_fragments(frags, setup.linking_length)
    res["fragments"] = frags
    return res


def _remaining(sizes: list[int], done: int) -> list[int]:
    """The chunks still to run after ``done`` steps (a resumed run restarts at a boundary)."""
    edges = np.cumsum([0] + sizes)
    if done not in edges:
        raise ValueError(f"steps_done = {done} is not at a chunk boundary of {sizes}")
    return sizes[int(np.searchsorted(edges, done)) :]


def _check_checkpoint(out, particles) -> None:
    """Refuse ``--resume`` (before anything is written) when the checkpoint in ``out`` does
    not have the shapes the configuration gives the particles."""
    from .io import GrazingWriter, latest_checkpoint, read, readable

    with readable(out, "--out"), read(out, name="--out") as f:
        g = latest_checkpoint(f)
        for k in GrazingWriter.CHECKPOINT:
            want = tuple(getattr(particles, k).shape)
            if k in g and tuple(g[k].shape) != want:
                raise ConfigError(
                    f"--out = {out!r} is invalid for --resume: its checkpoint's {k} has "
                    f"shape {tuple(g[k].shape)} where the stored configuration makes {want}"
                )


def run_grazing(
    setup,
    out: str | None = None,
    scenario: str = "grazing-mars",
    progress: bool = True,
    resume: bool = False,
):
    """The grazing impact as a long run: the MPM phase in jitted chunks (budgets, snapshots
    and a resumable checkpoint written after each), then the free flight, then the outcome.

    With ``resume=True`` an interrupted file is continued from its checkpoint; the result
    is the same as an uninterrupted run's (same chunks, same compiled steps).
    Returns ``(outcome, fragments)``: a :class:`jaxmpm.Outcome` (its ``budget`` is in
    the file) and the captured fragments.
    """
    from .gravity.capture import CAPTURED, fragments
    from .impact import FREE, Coupled, budget, initial, model_for, n_steps
    from .io import GrazingWriter, latest_checkpoint
    from .mpm import Autodiff
    from .outcome import control_run
    from .scenarios.base import chunk_schedule
    from .simulate import Outcome, ReverseMode, mpm_phase, outcome

    cfg = setup.cfg
    start = eqx.filter_jit(initial)(setup.params, cfg)  # compiled as inside simulate
    mode = ReverseMode(rule=Autodiff())  # the primal: every rule computes the same step
    n = n_steps(cfg)
    sizes = chunk_schedule(n, setup.frames)
    chunks = {}

    def chunk(k):
        if k not in chunks:
            chunks[k] = eqx.filter_jit(lambda c: mpm_phase(cfg, c, mode, steps=k, axes=start.axes))
        return chunks[k]

    c, done = start.coupled, 0
    if resume:
        _check_checkpoint(out, c.state.particles)  # before the file is touched
        writer = GrazingWriter.reopen(out)
        writer.resized(model_for(cfg).grid, setup.config)  # a new headroom, if any
    elif out:
        writer = GrazingWriter(out, setup, scenario, __version__, model_for(cfg), start, n)
    else:
        writer = None
    with _Status(writer):  # from here on, an interruption or failure is the file's status
        if resume:
            writer.rewind()
            g = latest_checkpoint(writer.f)
            p = c.state.particles
            # a schema-1 file has no internal energy or damage: its models carried none
            keys = [k for k in GrazingWriter.CHECKPOINT if k in g]
            parts = eqx.tree_at(
                lambda q: [getattr(q, k) for k in keys], p, [jnp.asarray(g[k][:]) for k in keys]
            )
            c = Coupled(
                type(c.state)(parts, jnp.asarray(g["time"][()]), jnp.asarray(g["step"][()])),
                jnp.asarray(g["phase"][:]),
            )
            done = int(g.attrs.get("steps_done", writer.f.attrs["steps_done"]))
        elif writer:
            rows = budget(c, model_for(cfg))
            writer.append_chunk({k: np.asarray(v)[None] for k, v in rows.items()}, c, 0)
        with tqdm(
            total=n,
            initial=done,
            unit="step",
            disable=not progress,
            file=sys.stderr,
            desc=f"{scenario}: MPM",
            dynamic_ncols=True,
        ) as bar:
            for k in _remaining(sizes, done):
                c, rows = chunk(k)(c)
                done += k
                if writer:
                    writer.append_chunk(jax.tree.map(np.asarray, rows), c, done)
                log.debug("MPM step %d of %d, t = %.6g s from contact%s", done, n,
                          float(c.state.time), ", checkpointed" if writer else "")  # fmt: skip
                bar.update(k)
        log.info(
            "%s: trench (with a control run of the patch alone) and the free flight of %d "
            "particles to t = %.6g s ...",
            scenario,
            int(np.sum(np.asarray(c.phase) == FREE)),
            cfg.flight.t_end,
        )
        control = control_run(cfg)
        tr, ej = eqx.filter_jit(outcome)(cfg, start, c, control)
        cap = np.asarray(ej.klass) == CAPTURED
        mass = np.asarray(c.state.particles.mass)
        frags = fragments(
            np.asarray(ej.r)[cap], np.asarray(ej.v)[cap], mass[cap], cfg.discretisation.spacing
        )
        if writer:
            melted = np.asarray(budget(c, model_for(cfg))["melted_mass"])
            writer.write_outcome(tr, ej, frags, cfg.discretisation.spacing, melted)
    return Outcome(trench=tr, ejecta=ej, budget=None, final=c, entry_time=start.entry_time), frags
