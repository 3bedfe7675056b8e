"""The XDMF sidecar of a run file: ``FILE.xdmf`` beside ``FILE.h5``, an XML description
(XDMF, the format ParaView and VisIt read) that points into the HDF5 datasets, so that
``paraview FILE.xdmf`` opens the run's particles with nothing copied.

One temporal collection of grids, one grid per snapshot: the particles as a polyvertex,
their positions and every per-particle field of the snapshot (vectors as vectors, the
stress as one scalar per Voigt component, named ``stress_xx`` and so on), the constant
per-particle fields of ``/particles/`` (mass, material, body), and the snapshot's time.
Each grid reads its frame out of the time-first datasets with a hyperslab.  The sidecar
is written anew, to a temporary name then moved over the old one (``os.replace``), each
time the run file gains snapshots, so that a reader never sees half of it and it never
names a frame the file does not hold.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET

import numpy as np

#: Labels of the stress's Voigt components, by their number.
VOIGT_LABELS = {3: ("xx", "yy", "xy"), 6: ("xx", "yy", "zz", "yz", "zx", "xy")}
#: The per-particle constants of ``/particles/`` that every grid carries.
CONSTANTS = ("mass", "material", "body")


def sidecar_path(path) -> str:
    """``FILE.xdmf`` for ``FILE.h5`` (or ``FILE`` + ``.xdmf`` for another suffix)."""
    root, ext = os.path.splitext(os.fspath(path))
    return (root if ext in (".h5", ".hdf5") else os.fspath(path)) + ".xdmf"


def _number(dtype: np.dtype) -> dict[str, str]:
    kind = "Float" if dtype.kind == "f" else ("UInt" if dtype.kind == "u" else "Int")
    return {"NumberType": kind, "Precision": str(dtype.itemsize)}


def _dims(shape) -> str:
    return " ".join(str(int(n)) for n in shape)


def _hdf(parent, file: str, ds) -> ET.Element:
    item = ET.SubElement(
        parent, "DataItem", Dimensions=_dims(ds.shape), Format="HDF", **_number(ds.dtype)
    )
    item.text = f"{file}:{ds.name}"
    return item


def _frame(parent, file: str, ds, k: int, column: int | None = None) -> ET.Element:
    """Frame ``k`` of a time-first dataset (``column``: one entry of its last axis)."""
    shape = ds.shape
    start = [k] + [0] * (len(shape) - 1)
    count = [1, *shape[1:]]
    if column is not None:
        start[-1], count[-1] = column, 1
    out = count[1:-1] if column is not None else count[1:]
    slab = ET.SubElement(
        parent, "DataItem", ItemType="HyperSlab", Dimensions=_dims(out), Type="HyperSlab"
    )
    sel = ET.SubElement(slab, "DataItem", Dimensions=f"3 {len(shape)}", Format="XML")
    sel.text = " ".join([_dims(start), _dims([1] * len(shape)), _dims(count)])
    _hdf(slab, file, ds)
    return slab


def _attribute(grid, name: str, kind: str) -> ET.Element:
    return ET.SubElement(grid, "Attribute", Name=name, AttributeType=kind, Center="Node")


def xdmf_tree(f, file: str) -> ET.ElementTree | None:
    """The XDMF description of run file ``f`` (an open h5py file) whose name, relative to
    the sidecar, is ``file``; None when the file holds no snapshot yet."""
    snap = f.get("snapshots")
    if snap is None or "x" not in snap or "time" not in snap:
        return None
    x, times = snap["x"], snap["time"][()]
    frames = min(len(times), x.shape[0])
    n, dim = x.shape[1], x.shape[2]
    fields = {
        k: ds
        for k, ds in snap.items()
        if k not in ("x", "time", "step") and ds.ndim >= 2 and ds.shape[1] == n
    }
    consts = f.get("particles", {})
    root = ET.Element("Xdmf", Version="3.0")
    domain = ET.SubElement(root, "Domain")
    series = ET.SubElement(
        domain, "Grid", Name="particles", GridType="Collection", CollectionType="Temporal"
    )
    for k in range(frames):
        grid = ET.SubElement(series, "Grid", Name=f"frame {k}", GridType="Uniform")
        ET.SubElement(grid, "Time", Value=repr(float(times[k])))
        ET.SubElement(
            grid, "Topology", TopologyType="Polyvertex", NumberOfElements=str(n),
            NodesPerElement="1",
        )  # fmt: skip
        geometry = ET.SubElement(grid, "Geometry", GeometryType="XYZ" if dim == 3 else "XY")
        _frame(geometry, file, x, k)
        for name, ds in fields.items():
            if ds.ndim == 2:
                _frame(_attribute(grid, name, "Scalar"), file, ds, k)
            elif name == "stress" and ds.shape[2] in VOIGT_LABELS:
                for c, label in enumerate(VOIGT_LABELS[ds.shape[2]]):
                    _frame(_attribute(grid, f"stress_{label}", "Scalar"), file, ds, k, c)
            elif ds.ndim == 3 and ds.shape[2] == 3:
                _frame(_attribute(grid, name, "Vector"), file, ds, k)
            elif ds.ndim == 3:
                for c in range(ds.shape[2]):
                    _frame(_attribute(grid, f"{name}_{'xyz'[c]}", "Scalar"), file, ds, k, c)
        for name in CONSTANTS:
            ds = consts.get(name)
            if ds is not None and ds.shape == (n,):
                _hdf(_attribute(grid, name, "Scalar"), file, ds)
    ET.indent(root)
    return ET.ElementTree(root)


def write_sidecar(f, path) -> str | None:
    """Write the XDMF sidecar of run file ``f`` (open, flushed) stored at ``path``:
    atomically, to a temporary name then moved over the old sidecar.  Returns its path,
    or None when there is nothing to describe yet."""
    side = sidecar_path(path)
    tree = xdmf_tree(f, os.path.basename(os.fspath(path)))
    if tree is None:
        return None
    tmp = side + ".tmp"
    with open(tmp, "wb") as out:
        tree.write(out, encoding="utf-8", xml_declaration=True)
        out.flush()
        os.fsync(out.fileno())
    os.replace(tmp, side)
    return side
