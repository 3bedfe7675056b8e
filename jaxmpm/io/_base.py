"""The one HDF5 writer base: creation with a clear refusal, the kind and its schema version,
units on every dataset, growable datasets flushed as they grow."""

from __future__ import annotations

import datetime
import functools
import json
import os
import socket
import time

import h5py
import numpy as np

from ..errors import ConfigError

#: The layout version of each file kind (docs/file-format.md).
SCHEMA_VERSIONS = {
    "mpm": 2,
    "orbits": 1,
    "grazing": 2,
    "fit": 1,
    "fit-properties": 1,
    "ensemble": 1,
    "convergence": 1,
}


def check_writable(
    path: str, name: str = "--out", force: bool = True, resumable: bool = False
) -> None:
    """Refuse an output path that cannot be written, before anything runs (``name``: the
    parameter, for the message); unless ``force``, refuse one that exists (``resumable``:
    the message names ``--resume`` too)."""
    path = os.fspath(path)
    if not force and os.path.lexists(path) and not os.path.isdir(path):
        raise ConfigError(
            f"{name} = {path!r} exists: pass --force to replace it"
            + (" (or --resume to continue an interrupted run in it)" if resumable else "")
        )
    parent = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path):
        raise ConfigError(f"{name} = {path!r} cannot be written: it is a directory")
    if not os.path.isdir(parent):
        raise ConfigError(
            f"{name} = {path!r} cannot be written: directory {parent!r} does not exist"
        )
    if not os.access(parent, os.W_OK) or (os.path.exists(path) and not os.access(path, os.W_OK)):
        raise ConfigError(f"{name} = {path!r} cannot be written: permission denied")


#: The largest chunk of a growable dataset [bytes], unless one row is larger.
CHUNK_BYTES = 2**16


def growable_layout(first: np.ndarray, expected: int | None = None) -> dict:
    """Chunking and compression of a growable dataset whose first append is ``first``:
    chunks of at most CHUNK_BYTES (one row at least, at most 1024, and no more than the
    ``expected`` rows of the whole dataset, so that a short run's file is not mostly
    empty chunks), compressed (shuffle + gzip) only where a chunk is one row.

    Rows are appended in parts, and a kill may come at any moment.  A one-row chunk is
    written whole, once.  A chunk of several rows is filled over several appends; were it
    compressed, each append would write it again at a new size and a new address, its old
    space free for the next data, and a kill before the index is flushed would leave the
    index naming space that holds something else, the rows already checkpointed in that
    chunk unreadable.  Uncompressed, the chunk keeps its size and its address, and the
    rows already there are written again with the same bytes."""
    rows = max(1, min(1024, CHUNK_BYTES // max(1, first[0].nbytes), expected or 1024))
    kw = dict(maxshape=(None,) + first.shape[1:], chunks=(rows,) + first.shape[1:])
    if rows == 1:
        kw.update(compression="gzip", compression_opts=4, shuffle=True)
    return kw


def per_unit(units) -> list[str]:
    """The units of a derivative with respect to quantities in ``units`` (one per column):
    ``1 / u`` of each, as strings that ``astropy.units.Unit`` parses."""
    import astropy.units as u

    return [(u.Unit(x) ** -1).to_string() or "1" for x in units]


def product_units(units) -> list[list[str]]:
    """The units ``u_i u_j`` of a covariance of quantities in ``units``, as a matrix of
    strings that ``astropy.units.Unit`` parses."""
    import astropy.units as u

    return [[(u.Unit(a) * u.Unit(b)).to_string() or "1" for b in units] for a in units]


@functools.lru_cache(maxsize=1)
def _git_hash() -> str:
    """The commit of the jaxmpm source tree when it is a git checkout ("" otherwise)."""
    import subprocess

    here = os.path.dirname(os.path.abspath(__file__))
    try:
        r = subprocess.run(
            ["git", "-C", here, "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5
        )
    except (OSError, subprocess.SubprocessError):
        return ""
    if r.returncode != 0:
        return ""
    dirty = subprocess.run(
        ["git", "-C", here, "status", "--porcelain", "--untracked-files=no"],
        capture_output=True,
        text=True,
        timeout=5,
    ).stdout.strip()
    return r.stdout.strip() + ("-dirty" if dirty else "")


def provenance() -> dict[str, str | bool]:
    """What made a file: jaxmpm's version and commit, JAX's and jaxlib's versions, the
    backend and device kind, the float64 flag, ``XLA_FLAGS``, the Python version and host."""
    import platform

    import jax
    import jaxlib

    from .. import __version__

    device = jax.devices()[0]
    return {
        "jaxmpm_version": __version__,
        "git_commit": _git_hash(),
        "jax_version": jax.__version__,
        "jaxlib_version": jaxlib.__version__,
        "backend": jax.default_backend(),
        "device_kind": str(getattr(device, "device_kind", device.platform)),
        "device_count": str(jax.device_count()),
        "x64": bool(jax.config.jax_enable_x64),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "python": platform.python_version(),
        "host": socket.gethostname(),
    }


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def writer_gone(attrs) -> str:
    """For a file whose status is ``running``: why its writer is known to be gone ("" if
    it may still run: another host, or no record)."""
    pid, host = attrs.get("writer_pid"), attrs.get("writer_host")
    if pid is None or host != socket.gethostname():
        return ""
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return f"its writer (pid {int(pid)} on {host}) no longer runs: killed or crashed"
    except PermissionError:
        pass
    return ""


class FileWriter:
    """An HDF5 file of one kind opened for writing (``attrs``: more root attributes)."""

    def __init__(self, path, kind: str, name: str = "--out", **attrs):
        check_writable(path, name)
        self.path = os.fspath(path)
        try:
            self.f = h5py.File(self.path, "w")
        except OSError:
            raise ConfigError(
                f"{name} = {self.path!r} cannot be written (HDF5 could not create it there)"
            ) from None
        self.f.attrs.update(
            schema_version=SCHEMA_VERSIONS[kind],
            kind=kind,
            created=_now(),
            **attrs,
        )
        self.f.attrs["provenance_json"] = json.dumps(provenance(), sort_keys=True)
        self.claim()

    @classmethod
    def reopen(cls, path):
        """Open an unfinished file of this writer's kind to append to it (a resume):
        status ``running`` again, and this process its writer."""
        self = cls.__new__(cls)
        self.path = os.fspath(path)
        self.f = h5py.File(self.path, "r+")
        self.f.attrs["status"] = "running"
        self.claim()
        return self

    def claim(self) -> None:
        """Record the writing process (``writer_pid``, ``writer_host``) and its heartbeat, so
        that a reader can tell a running file from one whose writer was killed."""
        self.f.attrs.update(writer_pid=os.getpid(), writer_host=socket.gethostname())
        self.f.attrs["heartbeat"] = time.time()

    def flush(self) -> None:
        """The heartbeat, then everything written so far, to disk."""
        self.set(heartbeat=time.time())
        self.f.flush()

    def set(self, group=None, **attrs) -> None:
        """Numeric attributes of ``group`` (the root by default) changed in place: a value
        the same size as the old one, in the same place in the object's header, so that
        the flush rewrites one block rather than moving messages about."""
        a = (self.f if group is None else group).attrs
        for k, v in attrs.items():
            a.modify(k, v)

    def _rewrite(self, group, name, value, unit):
        """Dataset ``name`` of ``group`` holding ``value``: created the first time, written
        in place after (its space allocated once; nothing is freed and reused)."""
        value = np.asarray(value)
        if name in group and group[name].shape == value.shape:
            group[name][...] = value
            return group[name]
        if name in group:
            del group[name]
        return self._data(group, name, value, unit)

    #: The rows each growable group will hold, by group path (set by each writer):
    #: no chunk is larger than its whole dataset.
    expected: dict[str, int] = {}

    def _data(self, group, name, value, unit, growable=False):
        value = np.asarray(value)
        kw = {}
        if growable:
            kw = growable_layout(value, self.expected.get(group.name))
        ds = group.create_dataset(name, data=value, **kw)
        ds.attrs["units"] = unit
        return ds

    def _append(self, group, name, value, unit):
        value = np.asarray(value)
        if name not in group:
            self._data(group, name, value, unit, growable=True)
            return
        ds = group[name]
        n = ds.shape[0]
        ds.resize(n + value.shape[0], axis=0)
        ds[n:] = value

    def close(self) -> None:
        if self.f:
            self.f.close()
