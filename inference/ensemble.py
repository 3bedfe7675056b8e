"""Ensembles: ``simulate`` over a batch of parameters, split across devices.

The batch is split evenly over every device (``jax.shard_map`` over a 1-D mesh
named ``"batch"``; padded to a multiple of the device count by repeating its last member,
the padding dropped from the results); one jit compiles it.  Each device runs its share
``chunk`` members at a time (``jax.lax.map``; within a chunk, ``vmap``): on CPUs one at a
time, since one simulation already keeps the cores busy and a vmapped batch of adaptive
solves steps until its slowest member is done; on accelerators the whole share vmapped.
To use several CPU cores as devices, set
``XLA_FLAGS=--xla_force_host_platform_device_count=N`` (or ``jax_num_cpu_devices``) before
JAX starts: two simulations then overlap their serial parts (8 members on 2 cores:
5.2-5.9x one run, against 8x on one device; ``benchmarks/RESULTS.md``).  Several
processes (``jax.distributed``, one or more hosts): the same code, over every process's
devices; ``python -m inference.multihost`` is a runnable example.

Samplers: :func:`grid` (a Cartesian product), :func:`random` (uniform speed, log-uniform
mass, angles from :func:`isotropic_angles`: for an isotropic flux of impactors onto a
plane the impact angle from the horizontal has ``P(theta < theta0) = sin^2 theta0``
(Shoemaker 1962), so ``theta = arcsin(sqrt(U))``).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
from typing import NamedTuple

import equinox as eqx
import h5py
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

import jaxmpm
from jaxmpm.errors import ConfigError, reason
from jaxmpm.gravity.capture import CAPTURED
from jaxmpm.io import FileWriter, check_writable

from .fit import as_vector, with_values


def isotropic_angles(key, n: int, dtype=jnp.float64):
    """``n`` impact angles [rad] of an isotropic flux: ``P(theta < theta0) = sin^2 theta0``."""
    _check_count(n)
    return jnp.arcsin(jnp.sqrt(jax.random.uniform(key, (n,), dtype)))


def _check_count(n):
    if not (isinstance(n, (int, np.integer)) and n >= 1):
        raise ConfigError(f"n = {n!r} is invalid: must be an integer >= 1")


def grid(angles, speeds, masses) -> np.ndarray:
    """Cartesian product of angles [rad], speeds [m/s], masses [kg]: ``(n, 3)``."""
    a, v, m = np.meshgrid(
        np.asarray(angles, float),
        np.asarray(speeds, float),
        np.asarray(masses, float),
        indexing="ij",
    )
    return np.stack([a.ravel(), v.ravel(), m.ravel()], -1)


def random(key, n: int, speed=(6e3, 15e3), mass=(1e17, 1e19)) -> np.ndarray:
    """``n`` samples: isotropic angles, uniform speed [m/s], log-uniform mass [kg] (each range
    ``(low, high)``)."""
    _check_count(n)
    for name, (lo, hi), unit in (("speed", speed, "m/s"), ("mass", mass, "kg")):
        if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo <= hi):
            raise ConfigError(
                f"{name} = {(lo, hi)!r} is invalid: must be (low, high) [{unit}] "
                "with 0 < low <= high, finite"
            )
    ka, kv, km = jax.random.split(key, 3)
    a = np.asarray(isotropic_angles(ka, n))
    v = np.asarray(jax.random.uniform(kv, (n,), jnp.float64, *speed))
    m = np.exp(np.asarray(jax.random.uniform(km, (n,), jnp.float64, *np.log(mass))))
    return np.stack([np.maximum(a, 1e-3), v, m], -1)


class Summary(NamedTuple):
    """Scalars of one outcome (what an ensemble keeps per member)."""

    trench_length: jax.Array
    trench_max_width: jax.Array
    trench_max_depth: jax.Array
    trench_volume: jax.Array
    captured_mass: jax.Array
    soft_captured_mass: jax.Array
    escaped_mass: jax.Array
    reimpacted_mass: jax.Array
    captured_count: jax.Array


UNITS = {
    "trench_length": "m",
    "trench_max_width": "m",
    "trench_max_depth": "m",
    "trench_volume": "m^3",
    "captured_mass": "kg",
    "soft_captured_mass": "kg",
    "escaped_mass": "kg",
    "reimpacted_mass": "kg",
    "captured_count": "1",
}


def summary(out) -> Summary:
    t, e = out.trench, out.ejecta
    return Summary(
        t.length,
        jnp.max(t.width),
        t.max_depth,
        t.volume,
        e.captured_mass,
        e.soft_captured_mass,
        e.escaped_mass,
        e.reimpacted_mass,
        jnp.sum(e.klass == CAPTURED),
    )


def sharded_map(fn, xs: np.ndarray, devices=None, chunk: int | str | None = "auto"):
    """``fn`` over the rows of ``xs``, the rows split evenly over ``devices`` (default:
    every device of every process, ``jax.devices()``; padded to a multiple of their
    number) with ``jax.shard_map``.  Returns host arrays, padding dropped.

    The one code path for one process and for several (``jax.distributed``): every
    process calls it with the same ``xs``, supplies the rows of its own devices
    (``jax.make_array_from_callback``), and gets every row's result back
    (``multihost_utils.process_allgather``).

    ``chunk``: how many rows each device runs at once (``vmap`` within a chunk, chunks one
    after another: ``jax.lax.map(batch_size=chunk)``); None vmaps a device's whole share.
    "auto": 1 on CPUs, where one simulation already keeps the cores busy and a vmapped
    batch of adaptive solves steps until its slowest member is done (8 members on 2 cores:
    vmapped 8-9.2x one run, one after another 7.5-8.5x; over 2 host devices 5.2-5.9x,
    measured), the whole share on accelerators.
    """
    devices = list(devices or jax.devices())
    xs = np.asarray(xs)
    n, k = xs.shape[0], len(devices)
    if n == 0:
        raise ConfigError("batch = [] is invalid: give at least one parameter set")
    if chunk == "auto":
        chunk = 1 if all(d.platform == "cpu" for d in devices) else None
    if not (chunk is None or (isinstance(chunk, int) and chunk >= 1)):
        raise ConfigError(f"chunk = {chunk!r} is invalid: must be an int >= 1, None or 'auto'")
    pad = (-n) % k
    xp = np.concatenate([xs, np.repeat(xs[-1:], pad, 0)]) if pad else xs
    share = xp.shape[0] // k
    f, sharding = _compiled(fn, tuple(devices), min(chunk or share, share))
    out = f(jax.make_array_from_callback(xp.shape, sharding, lambda index: xp[index]))
    if not all(d.process_index == jax.process_index() for d in devices):
        from jax.experimental import multihost_utils

        out = multihost_utils.process_allgather(out, tiled=True)
    return jax.tree.map(lambda a: np.asarray(a)[:n], out)


@functools.lru_cache(maxsize=16)
def _compiled(fn, devices: tuple, batch_size: int):
    """The jitted, sharded map (cached: a repeated ensemble does not compile again)."""
    mesh = jax.sharding.Mesh(np.asarray(devices), ("batch",))
    spec = PartitionSpec("batch")
    local = functools.partial(jax.lax.map, fn, batch_size=batch_size)
    # check_vma off: the simulation's loops carry values that are not per-device typed
    f = jax.jit(jax.shard_map(local, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False))
    return f, NamedSharding(mesh, spec)


def base_params(cfg: jaxmpm.GrazingConfig, density: float, azimuth: float) -> jaxmpm.ImpactParams:
    """The configuration's nominal impact with the impactor ``density`` and track
    ``azimuth`` [rad] that a batch shares (its rows give angle, speed and mass)."""
    nominal = cfg.nominal()
    return eqx.tree_at(
        lambda q: (q.density, q.azimuth),
        nominal,
        (jnp.asarray(density, nominal.density.dtype), jnp.asarray(azimuth, nominal.azimuth.dtype)),
    )


@functools.lru_cache(maxsize=16)
def _member(cfg: jaxmpm.GrazingConfig, density: float, azimuth: float):
    """``x -> summary(simulate(...))`` for one configuration (one function object per
    configuration, so that :func:`_compiled` finds it again)."""
    base = base_params(cfg, density, azimuth)
    control = jaxmpm.control_run(cfg)  # once, before the members are traced
    return lambda x: summary(jaxmpm.simulate(with_values(base, x), cfg, control=control))


def ensemble(
    xs,
    cfg: jaxmpm.GrazingConfig,
    base: jaxmpm.ImpactParams | None = None,
    *,
    devices=None,
    out: str | None = None,
    chunk: int | str | None = "auto",
    block: int | None = None,
    resume: bool = False,
) -> Summary:
    """:class:`Summary` of ``simulate`` for each row (angle [rad], speed [m/s], mass [kg])
    of ``xs``, split across ``devices`` (``chunk``: see :func:`sharded_map`).

    With ``out`` (HDF5) the batch runs ``block`` rows at a time (default: one row per
    device and chunk), and each finished block's summaries are appended to the file and
    flushed, so an interrupted or preempted ensemble keeps them; ``resume=True`` continues
    such a file (same rows, same configuration) with the rows it lacks.  An existing
    ``out`` is refused otherwise.

    Under ``jax.distributed`` every process calls it with the same arguments, and the
    rows are split over the devices of all of them (:func:`sharded_map`).  Process 0
    writes ``out`` and returns every row's summary; the others return the summaries of
    the rows this call ran (a resume reads the count from ``out``, which they must see
    too)."""
    xs = np.atleast_2d(np.asarray(xs, float))
    if xs.shape[-1] != 3:
        raise ConfigError(
            f"batch shape = {xs.shape} is invalid: must be (n, 3) rows of "
            "angle [rad], speed [m/s], mass [kg]"
        )
    bad = ~((xs[:, 0] > 0) & (xs[:, 0] <= math.pi / 2) & (xs[:, 1] > 0) & (xs[:, 2] > 0))
    if bad.any():
        i = int(np.argmax(bad))
        raise ConfigError(
            f"batch row {i} = {xs[i].tolist()} is invalid: angle must be in "
            "(0, pi/2] rad, speed > 0 m/s, mass > 0 kg"
        )
    if block is not None and not (isinstance(block, int) and block >= 1):
        raise ConfigError(f"block = {block!r} is invalid: must be an int >= 1 or None")
    base = base if base is not None else cfg.nominal()
    fn = _member(cfg, float(base.density), float(base.azimuth))
    if not out:
        return sharded_map(fn, xs, devices, chunk)
    config = json.dumps(dataclasses.asdict(cfg), default=repr)
    if jax.process_index() == 0:  # one writer; with several processes, process 0
        w, done = _EnsembleFile.open(out, xs, config, resume)
    else:  # the others run the same blocks (a resume: from the count in the file)
        w, done = None, _members_done(out) if resume else 0
    ndev = len(list(devices or jax.devices()))
    size = block or ndev * (chunk if isinstance(chunk, int) else 1)
    ran = []
    try:
        for start in range(done, xs.shape[0], size):
            rows = xs[start : start + size]
            # the last block padded to the block's size, so that every block reuses one
            # compilation (the padding's results are dropped)
            padded = np.concatenate([rows, np.repeat(rows[-1:], size - len(rows), 0)])
            res = jax.tree.map(
                lambda a, n=len(rows): a[:n], sharded_map(fn, padded, devices, chunk)
            )
            if w:
                w.append(res)
            ran.append(res)
        if w is None:  # the rows this call ran (a resume's earlier rows are in the file)
            if not ran:
                return Summary(*(np.zeros(0) for _ in Summary._fields))
            return jax.tree.map(lambda *a: np.concatenate(a), *ran)
        w.close("complete")
    except BaseException as e:
        if w:
            w.close("interrupted" if isinstance(e, KeyboardInterrupt) else f"failed: {reason(e)}")
        raise
    return read(out)[1]


def _members_done(path) -> int:
    """How many members an ensemble file holds (read without locking: another process
    writes it)."""
    if not os.path.isfile(path):
        raise ConfigError(f"out = {path!r} is invalid for resume: no such file")
    with h5py.File(path, "r", locking=False) as f:
        return int(f.attrs.get("members_done", 0))


class _EnsembleFile(FileWriter):
    """An ensemble's file written block by block: ``params`` (all rows) first, then the
    summaries of the finished rows, ``members_done`` of ``members_total``."""

    @classmethod
    def open(cls, path, xs, config: str, resume: bool):
        if resume:
            if not os.path.isfile(path):
                raise ConfigError(f"out = {path!r} is invalid for resume: no such file")
            with h5py.File(path, "r") as f:
                same = (
                    f.attrs.get("kind") == "ensemble"
                    and f["params"].shape == xs.shape
                    and np.array_equal(f["params"][...], xs)
                    and f.attrs.get("config") == config
                )
            if not same:
                raise ConfigError(
                    f"out = {path!r} is invalid for resume: it is not an ensemble of these "
                    "rows and this configuration"
                )
            self = cls.reopen(path)
            done = int(self.f.attrs["members_done"])
            for ds in self.f["summary"].values():  # rows written after the count: dropped
                if ds.shape[0] > done:
                    ds.resize(done, axis=0)
            return self, done
        check_writable(path, "out", force=False)
        self = cls(path, "ensemble", "out", config=config, status="running")
        d = self.f.create_dataset("params", data=xs)
        d.attrs["columns"] = ["angle", "speed", "mass"]
        d.attrs["units"] = ["rad", "m/s", "kg"]
        self.f.attrs.update(members_done=0, members_total=xs.shape[0])
        self.expected = {"/summary": xs.shape[0]}
        self.f.create_group("summary")
        self.flush()
        return self, 0

    def append(self, res: Summary) -> None:
        for name, value in res._asdict().items():
            self._append(self.f["summary"], name, np.asarray(value), UNITS[name])
        self.set(members_done=self.f["summary/trench_length"].shape[0])
        self.flush()

    def close(self, status: str = "complete") -> None:
        if self.f:
            self.f.attrs["status"] = status
        super().close()


def read(path) -> tuple[np.ndarray, Summary]:
    """The rows and the summaries of the finished members (all of them once complete)."""
    with h5py.File(path, "r", locking=False) as f:
        if f.attrs.get("kind") != "ensemble":
            raise ConfigError(f"{path} is not an ensemble file (kind = {f.attrs.get('kind')!r})")
        n = int(f.attrs.get("members_done", f["params"].shape[0]))
        return f["params"][:n], Summary(**{k: f[f"summary/{k}"][:n] for k in Summary._fields})


def plot(xs, res: Summary, out_dir) -> list[str]:
    """Trench length and width against angle and speed; captured mass against speed and
    mass.  Returns the files written."""
    import os

    import matplotlib

    from jaxmpm.plot import subplots

    os.makedirs(out_dir, exist_ok=True)
    a, v, m = np.degrees(xs[:, 0]), xs[:, 1] / 1e3, xs[:, 2]
    files = []
    fig, axs = subplots(2, 2, figsize=(10, 7), constrained_layout=True)
    for ax, y, lab in (
        (axs[0, 0], res.trench_length / 1e3, "trench length [km]"),
        (axs[1, 0], res.trench_max_width / 1e3, "max trench width [km]"),
    ):
        sc = ax.scatter(a, y, c=v, cmap="viridis")
        ax.set(xlabel="impact angle [deg]", ylabel=lab)
        fig.colorbar(sc, ax=ax, label="speed [km/s]")
    for ax, y, lab in (
        (axs[0, 1], res.trench_length / 1e3, "trench length [km]"),
        (axs[1, 1], res.trench_max_width / 1e3, "max trench width [km]"),
    ):
        sc = ax.scatter(v, y, c=a, cmap="plasma")
        ax.set(xlabel="speed [km/s]", ylabel=lab)
        fig.colorbar(sc, ax=ax, label="angle [deg]")
    fig.suptitle(f"trench against angle and speed ({len(a)} runs)")
    files.append(os.path.join(out_dir, "ensemble_trench.png"))
    fig.savefig(files[-1], dpi=110)
    fig, axs = subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    cap = np.asarray(res.soft_captured_mass, float)
    some = cap > 0  # (a failed run, NaN, is neither drawn nor counted as none captured)
    for ax, x, lab, c, clab in (
        (axs[0], v, "speed [km/s]", np.log10(m), "log10 mass [kg]"),
        (axs[1], m, "impactor mass [kg]", v, "speed [km/s]"),
    ):
        lo, hi = float(np.min(c)), float(np.max(c))
        norm = matplotlib.colors.Normalize(lo, hi if hi > lo else lo + 1.0)
        sc = ax.scatter(x[some], cap[some], c=c[some], cmap="viridis", norm=norm)
        if some.any():
            ax.set_yscale("log")
        none = cap == 0
        if none.any():  # none captured: on the axis floor, not at a made-up mass
            floor = 0.5 * cap[some].min() if some.any() else 0.0
            ax.scatter(
                x[none],
                np.full(none.sum(), floor),
                c=c[none],
                cmap="viridis",
                norm=norm,
                marker="v",
                label="none captured",
            )
            ax.legend(loc="best", fontsize=8)
        ax.set(xlabel=lab, ylabel="soft captured mass [kg]")
        if x is m:
            ax.set_xscale("log")
        if hi > lo:
            fig.colorbar(sc, ax=ax, label=clab)
        else:  # one value in every run: say it rather than draw a one-colour bar
            ax.set_title(f"{clab.replace(' [', ' = ' + f'{lo:.3g} [', 1)} in every run", fontsize=9)
    fig.suptitle("captured debris (smooth capture weight x mass)")
    files.append(os.path.join(out_dir, "ensemble_capture.png"))
    fig.savefig(files[-1], dpi=110)
    return files


__all__ = [
    "ensemble",
    "sharded_map",
    "grid",
    "random",
    "isotropic_angles",
    "Summary",
    "summary",
    "read",
    "plot",
    "as_vector",
]
