"""What the fits share: the optimisers, the iteration loop with step halving, and the fit
file written as the iterations go."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxmpm.io import FileWriter, per_unit

NAMES = ("angle", "speed", "mass")
UNITS = ("rad", "m/s", "kg")
ADAM_LEARNING_RATE, ADAM_CLIP = 0.1, 1.0


def optimizer_for(name, learning_rate=ADAM_LEARNING_RATE, clip=ADAM_CLIP, steps=1):
    """Adam (cosine-decayed ``learning_rate``, global-norm ``clip``, non-finite updates
    skipped) or L-BFGS with a backtracking line search (which takes neither)."""
    if name == "adam":
        # cosine decay to 5%: the loss is piecewise smooth (particles change trench bins),
        # and a constant step keeps Adam circling the minimum
        lr = optax.cosine_decay_schedule(learning_rate, max(steps, 1), alpha=0.05)
        return optax.apply_if_finite(
            optax.chain(optax.clip_by_global_norm(clip), optax.adam(lr)), max_consecutive_errors=5
        )
    # a backtracking (Armijo) line search: it evaluates the loss only, so the update
    # compiles the plain simulation, not its derivative (the zoom search of optax's default
    # traces value-and-gradient twice: minutes of compilation)
    return optax.lbfgs(
        linesearch=optax.scale_by_backtracking_linesearch(
            max_backtracking_steps=12, store_grad=False
        )
    )


class FitWriter(FileWriter):
    """The fit's HDF5 file, appended to every iteration (flushed: nothing lost)."""

    def __init__(self, path, target, cfg, info, names=NAMES, units=UNITS, kind="fit"):
        super().__init__(path, kind, "out", target=target.name, **info)
        self.f.attrs["config"] = json.dumps(dataclasses.asdict(cfg), default=repr)
        self.f.attrs["parameter_names"] = list(names)
        self.f.attrs["parameter_units"] = list(units)
        self.units = list(units)
        self.n = len(names)
        if target.trench is not None:
            g = self.f.create_group("target/trench")
            for k in ("s", "width", "depth"):
                g.create_dataset(k, data=np.asarray(getattr(target.trench, k))).attrs["units"] = "m"
        if target.orbits is not None:
            g = self.f.create_group("target/orbits")
            g.attrs["elements"] = target.orbits.elements
            g.attrs["mass"] = target.orbits.mass
            g.create_dataset("names", data=[m.name for m in target.orbits.moons])
            g.create_dataset("a", data=[m.a for m in target.orbits.moons]).attrs["units"] = "m"
            g.create_dataset("e", data=[m.e for m in target.orbits.moons]).attrs["units"] = "1"
            g.create_dataset("i", data=[m.i for m in target.orbits.moons]).attrs["units"] = "rad"
        self.f.flush()  # readable (jaxmpm info) while the first evaluation compiles

    def start(self, k):
        g = self.f.create_group(f"starts/{k}")
        n = (self.n,)
        for name, shape in (("x", n), ("grad", n), ("loss", ()), ("u", n), ("time", ())):
            d = g.create_dataset(name, shape=(0, *shape), maxshape=(None, *shape), dtype="f8")
            d.attrs["units"] = {
                "x": self.units,
                "grad": per_unit(self.units),
                "loss": "1",
                "u": "1",
                "time": "s",
            }[name]
        self.g = g
        self.f.flush()

    def append(self, **row):
        for k, v in row.items():
            d = self.g[k]
            d.resize(d.shape[0] + 1, axis=0)
            d[-1] = v
        self.f.flush()

    def close(self, x=None, loss=None, start=None, trench=None):
        """Write ``/best`` (``x`` with its units, attrs ``loss`` and ``start`` if given) when
        ``x`` is given, with the model's trench there (``trench``: arrays in metres by name,
        ``/best/trench/``), and close the file."""
        if x is not None:
            g = self.f.create_group("best")
            g.attrs["loss"] = loss
            if start is not None:
                g.attrs["start"] = start
            g.create_dataset("x", data=np.asarray(x)).attrs["units"] = self.units
            for k, v in (trench or {}).items():
                g.create_dataset(f"trench/{k}", data=np.asarray(v)).attrs["units"] = "m"
        super().close()


@contextlib.contextmanager
def closed_unless_finished(writer):
    """Close the fit's file (keeping every row written) if the fit ends by an exception."""
    try:
        yield
    except BaseException:
        if writer:
            writer.close()
        raise


def require_finite(best_x, which: str):
    if best_x is None:
        raise FloatingPointError(
            f"every iteration{which} gave a non-finite loss or gradient "
            "(the simulation fails at the start)"
        )


#: How many times a step that lands where the loss or its gradient is not finite is halved
#: back towards the last finite point before the start stops.
HALVINGS = 3


def iterate(
    vg, update, opt, u0, steps, tol, physical, grad_physical, writer, bar, postfix, label="fit"
):
    """One start of a fit: at most ``steps`` evaluations from ``u0`` (unbounded), each
    one's physical values, loss and gradient recorded (and written, flushed) as a row;
    returns the rows and the best finite (loss, values).

    The simulation is deterministic, so skipping a step at a point where the loss or the
    gradient is not finite would meet the same point again: the step is halved back towards
    the last finite point instead (:data:`HALVINGS` times), and then the start stops with a
    warning (its best iteration stands).  The non-finite evaluations are rows too, and count
    towards ``steps``."""
    u = jnp.asarray(u0)
    with jax.numpy_dtype_promotion("standard"):
        state = opt.init(u)
    rows = {"x": [], "loss": [], "grad": []}
    best = (np.inf, None)
    last, halvings = None, 0  # the last finite point (unbounded)
    t0 = time.perf_counter()
    for it in range(steps):
        value, g = vg(u)
        x, gx = physical(u), grad_physical(u, g)
        rows["x"].append(x)
        rows["loss"].append(float(value))
        rows["grad"].append(gx)
        if writer:
            writer.append(
                x=x, grad=gx, loss=float(value), u=np.asarray(u), time=time.perf_counter() - t0
            )
        finite = bool(np.isfinite(value)) and bool(np.all(np.isfinite(np.asarray(g))))
        if finite and value < best[0]:
            best = (float(value), x)
        if bar is not None:
            bar.set_postfix(**postfix(float(value), x))
            bar.update()
        if not finite:
            if last is None or halvings == HALVINGS:
                where = (
                    ", ".join(
                        f"{k} {v}" for k, v in postfix(float(value), x).items() if k != "loss"
                    )
                    or f"values {np.asarray(x).tolist()}"
                )
                tried = f", the step halved {HALVINGS} times" if last is not None else ""
                warnings.warn(
                    f"{label}: the loss or its gradient is not finite at iteration {it + 1} "
                    f"({where}{tried}): the simulation fails there (run jaxmpm.simulate at "
                    "these values to see why); this start stops at its best iteration",
                    RuntimeWarning,
                    stacklevel=3,
                )
                break
            halvings += 1
            u = last + 0.5 * (u - last)
            continue
        last, halvings = u, 0
        if value <= tol or it == steps - 1:  # (no update whose point is never evaluated)
            break
        u, state = update(u, state, value, g)
    else:
        if halvings:
            warnings.warn(
                f"{label}: the last {halvings} evaluation(s) were not finite (the "
                "steps ran out while halving back); the best iteration stands",
                RuntimeWarning,
                stacklevel=3,
            )
    if bar is not None:
        bar.close()
    return {k: np.asarray(v) for k, v in rows.items()}, best


def compiled(f, opt, optimizer):
    """The jitted value-and-gradient and optimiser update of objective ``f``."""
    vg = jax.jit(jax.value_and_grad(f))

    @jax.jit
    def update(u, state, value, grad):
        # optax mixes int32 counters with floats: trace it under standard promotion even
        # where a caller (the test suite) asks for strict
        with jax.numpy_dtype_promotion("standard"):
            if optimizer == "lbfgs":
                upd, state = opt.update(grad, state, u, value=value, grad=grad, value_fn=f)
            else:
                upd, state = opt.update(grad, state, u)
            return optax.apply_updates(u, upd), state

    return vg, update


def progress_bar(show, total, desc):
    if not show:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, leave=False)
