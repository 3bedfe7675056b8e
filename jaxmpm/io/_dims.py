"""Named dimensions of a run file's arrays: HDF5 dimension scales (the convention netCDF-4
builds on), so that ``xarray.open_dataset(FILE, engine="h5netcdf", group="snapshots")``
shows ``(time, particle, axis)`` with ``time`` as the coordinate, not phony dimensions.

A time-first group's ``time`` dataset is the scale of its first axis.  The other
dimensions have their scales at the file's root, shared by every group: ``particle``
(the particle's index), ``axis`` (``x``, ``y``, ``z``), ``voigt`` (the stress's Voigt
components, ``xx``, ``yy``, ``zz``, ``yz``, ``zx``, ``xy``; ``xx``, ``yy``, ``xy`` in plane
strain), ``material_name`` and ``body_name``.  The scales are attached once, when a
group's datasets are first written: nothing is rewritten as the run goes.
"""

from __future__ import annotations

import h5py
import numpy as np

from ._xdmf import VOIGT_LABELS

#: The dimensions of the per-particle datasets of MPM and grazing runs.
PARTICLE_DIMS = {
    "time": ("time",),
    "step": ("time",),
    "x": ("time", "particle", "axis"),
    "v": ("time", "particle", "axis"),
    "stress": ("time", "particle", "voigt"),
    "volume": ("time", "particle"),
    "energy": ("time", "particle"),
    "damage": ("time", "particle"),
    "phase": ("time", "particle"),
    # the constants of /particles/
    "material": ("particle",),
    "body": ("particle",),
    "mass": ("particle",),
    "x0": ("particle", "axis"),
}
#: The dimensions of one state's per-particle arrays (a checkpoint, the ejecta's ends).
STATE_DIMS = {
    "x": ("particle", "axis"),
    "v": ("particle", "axis"),
    "r": ("particle", "axis"),
    "stress": ("particle", "voigt"),
    **{k: ("particle",) for k in ("mass", "volume", "energy", "damage", "phase", "material")},
    **{k: ("particle",) for k in ("fate", "class", "t", "capture_weight")},
}
#: The dimensions of a grazing run's trench maps: bins along and across the track.
TRENCH_DIMS = {
    "depth": ("s_centres", "w_centres"),
    "top_material": ("s_centres", "w_centres"),
    "smooth_depth": ("s_centres", "w_centres"),
    "width": ("s_centres",),
}
#: The dimensions of the MPM runs' diagnostics and the grazing runs' budget.
SERIES_DIMS = {
    "momentum": ("time", "axis"),
    "body_momentum": ("time", "body_name", "axis"),
    "melted_mass": ("time", "material_name"),
}


def coordinates(f) -> dict[str, np.ndarray]:
    """The values of the root's dimension scales, from what run file ``f`` holds."""
    text = h5py.string_dtype()
    dim = int(f.attrs.get("dim", 3))
    stress = f.get("snapshots/stress")
    voigt = stress.shape[-1] if stress is not None else (6 if dim == 3 else 3)
    names = f["materials"].attrs.get("names", []) if "materials" in f else []
    bodies = f["bodies"].attrs.get("names", []) if "bodies" in f else []
    return {
        "particle": np.arange(f["particles/mass"].shape[0], dtype=np.int64),
        "axis": np.array(list("xyz"[:dim]), dtype=text),
        "voigt": np.array(VOIGT_LABELS.get(voigt, [str(k) for k in range(voigt)]), dtype=text),
        "material_name": np.array([str(x) for x in names], dtype=text),
        "body_name": np.array([str(x) for x in bodies], dtype=text),
    }


def _scale(f, name: str, coords) -> h5py.Dataset:
    if name not in f:
        ds = f.create_dataset(name, data=coords[name])
        ds.attrs["units"] = "1"
        ds.make_scale(name)
    return f[name]


def label(f, group, dims: dict[str, tuple[str, ...]]) -> None:
    """Attach dimension scales to the datasets of ``group`` that ``dims`` names (and whose
    rank matches; in a time-first group, any other 1-D dataset is a series in ``time``).
    A name that is a 1-D dataset of the group itself (its ``time``, a trench's bin
    centres) is that dataset, made a scale; the other names are root scales
    (:func:`coordinates`), made on first use.  Once: a dataset's axis that has a scale
    already is left as it is, and a time-first group whose ``time`` is a scale is
    labelled already."""
    t = group.get("time")
    timed = isinstance(t, h5py.Dataset) and t.ndim == 1
    if timed and h5py.h5ds.is_scale(t.id):
        return
    own = {
        k: ds
        for k, ds in group.items()
        if isinstance(ds, h5py.Dataset) and ds.ndim == 1 and any(k in n for n in dims.values())
    }
    if timed:
        own["time"] = t
    for k, ds in own.items():
        if not h5py.h5ds.is_scale(ds.id):
            ds.make_scale(k)
    coords = None
    for key, ds in group.items():
        names = dims.get(key, ("time",) if timed else None)
        if key in own or not isinstance(ds, h5py.Dataset) or names is None:
            continue
        if len(names) != ds.ndim:
            continue
        for axis, name in enumerate(names):
            if name not in own and name not in f:
                coords = coordinates(f) if coords is None else coords
            scale = own[name] if name in own else _scale(f, name, coords)
            if scale.shape[0] != ds.shape[axis] and name != "time":
                continue
            if not ds.dims[axis].keys():
                ds.dims[axis].attach_scale(scale)
