"""XDMF 3 index of HDF5 snapshots, for ParaView and VisIt.

``write_xdmf`` writes one temporal collection; per snapshot a spatial collection of

  fluid   a ``3DCoRectMesh`` of the cells: node Dimensions (nz+1, ny+1, nx+1), the XDMF
          order, slowest index first, with X fastest; origin and spacing (``ORIGIN_DXDYDZ``)
          in the same z, y, x order [m]; cell-centred attributes p [Pa], a and f [-] (those
          in the file) and the velocity vector [m/s], read from the snapshot's /fields,
          which ``stonejax.io.hdf5`` stores in this order, (nz, ny, nx[, 3]);
  stones  (where the snapshot has stones) a ``Polyvertex`` grid of the stone centres, XYZ
          geometry from /stones/x [m].

Every HDF DataItem names a dataset of its snapshot, with Dimensions equal to the dataset's
shape: the snapshots are opened and checked when the index is written. The file is written
to a temporary beside the target and moved onto it (``hdf5.atomic_path``), so a failure
never leaves a half-written index.
"""
from __future__ import annotations

import math
import pathlib
import xml.etree.ElementTree as ET

import h5py
import numpy as np

from .hdf5 import atomic_path

_CELL_FIELDS = ("p", "a", "f")
_NUMBER = {"f": "Float", "i": "Int", "u": "UInt", "b": "UChar"}


def describe(h5_path) -> dict:
    """What an index needs from a snapshot: its time [s] and the shape and dtype of each
    dataset under /fields and /stones, as ``{"time": t, "datasets": {"/fields/p": (shape,
    dtype), ...}}``."""
    h5_path = pathlib.Path(h5_path)
    if not h5_path.is_file():
        raise FileNotFoundError(f"write_xdmf: snapshot {h5_path}: no such file")
    datasets = {}
    with h5py.File(h5_path, "r") as f:
        for group in ("fields", "stones"):
            if group in f:
                for name, ds in f[group].items():
                    if isinstance(ds, h5py.Dataset):
                        datasets[f"/{group}/{name}"] = (ds.shape, ds.dtype)
        time = float(f.attrs["time"]) if "time" in f.attrs else math.nan
    return {"time": time, "datasets": datasets}


def _data_item(parent, h5_name, dataset, spec):
    shape, dtype = spec
    if dtype.kind not in _NUMBER:
        raise ValueError(f"write_xdmf: {h5_name}:{dataset} has dtype {dtype}, which XDMF cannot describe")
    item = ET.SubElement(parent, "DataItem", Dimensions=" ".join(str(n) for n in shape),
                         NumberType=_NUMBER[dtype.kind], Precision=str(dtype.itemsize), Format="HDF")
    item.text = f"{h5_name}:{dataset}"
    return item


def _inline(parent, name, values):
    item = ET.SubElement(parent, "DataItem", Name=name, Dimensions=str(len(values)), NumberType="Float",
                         Precision="8", Format="XML")
    item.text = " ".join(repr(float(v)) for v in values)


def _snapshot_grid(collection, time, h5_name, info, shape, dx, origin):
    cells = tuple(reversed(shape))
    data = info["datasets"]
    for key, want in (("/fields/p", cells), ("/fields/velocity", cells + (3,))):
        if key not in data:
            raise ValueError(f"write_xdmf: snapshot {h5_name}: dataset {key} is absent")
        if tuple(data[key][0]) != want:
            raise ValueError(f"write_xdmf: snapshot {h5_name}: {key} has shape {tuple(data[key][0])}; a grid "
                             f"of shape {tuple(shape)} cells (x, y, z) needs {want} (z, y, x)")
    step = ET.SubElement(collection, "Grid", Name=pathlib.PurePath(h5_name).stem, GridType="Collection",
                         CollectionType="Spatial")
    ET.SubElement(step, "Time", Value=repr(float(time)))
    fluid = ET.SubElement(step, "Grid", Name="fluid", GridType="Uniform")
    ET.SubElement(fluid, "Topology", TopologyType="3DCoRectMesh",
                  Dimensions=" ".join(str(n + 1) for n in cells))
    geometry = ET.SubElement(fluid, "Geometry", GeometryType="ORIGIN_DXDYDZ")
    _inline(geometry, "Origin", tuple(reversed(origin)))
    _inline(geometry, "Spacing", (dx, dx, dx))
    for name in _CELL_FIELDS:
        key = f"/fields/{name}"
        if key in data:
            if tuple(data[key][0]) != cells:
                raise ValueError(f"write_xdmf: snapshot {h5_name}: {key} has shape {tuple(data[key][0])}; "
                                 f"expected {cells}")
            attribute = ET.SubElement(fluid, "Attribute", Name=name, AttributeType="Scalar", Center="Cell")
            _data_item(attribute, h5_name, key, data[key])
    attribute = ET.SubElement(fluid, "Attribute", Name="velocity", AttributeType="Vector", Center="Cell")
    _data_item(attribute, h5_name, "/fields/velocity", data["/fields/velocity"])
    if "/stones/x" in data:
        n_stones = data["/stones/x"][0][0]
        stones = ET.SubElement(step, "Grid", Name="stones", GridType="Uniform")
        ET.SubElement(stones, "Topology", TopologyType="Polyvertex", NumberOfElements=str(n_stones),
                      NodesPerElement="1")
        geometry = ET.SubElement(stones, "Geometry", GeometryType="XYZ")
        _data_item(geometry, h5_name, "/stones/x", data["/stones/x"])


def _check_grid(shape, dx, origin):
    shape = tuple(shape)
    if len(shape) != 3 or not all(isinstance(n, (int, np.integer)) and n >= 1 for n in shape):
        raise ValueError(f"write_xdmf: shape = {shape!r}: must be three cell counts (nx, ny, nz) >= 1")
    dx = float(dx)
    if not (math.isfinite(dx) and dx > 0):
        raise ValueError(f"write_xdmf: dx = {dx!r}: must be a finite cell size > 0 [m]")
    origin = tuple(float(v) for v in origin)
    if len(origin) != 3 or not all(math.isfinite(v) for v in origin):
        raise ValueError(f"write_xdmf: origin = {origin!r}: must be three finite coordinates [m]")
    return tuple(int(n) for n in shape), dx, origin


def write_index(path, entries, *, shape, dx, origin=(0.0, 0.0, 0.0)):
    """``write_xdmf`` for snapshots already described: ``entries`` is a list of
    ``(time, h5_name, describe(...))``."""
    shape, dx, origin = _check_grid(shape, dx, origin)
    root = ET.Element("Xdmf", Version="3.0")
    domain = ET.SubElement(root, "Domain")
    collection = ET.SubElement(domain, "Grid", Name="snapshots", GridType="Collection", CollectionType="Temporal")
    for time, h5_name, info in entries:
        _snapshot_grid(collection, time, pathlib.PurePath(h5_name).as_posix(), info, shape, dx, origin)
    ET.indent(root)
    text = '<?xml version="1.0" ?>\n<!DOCTYPE Xdmf SYSTEM "Xdmf.dtd" []>\n' + ET.tostring(root, encoding="unicode")
    with atomic_path(path) as tmp, open(tmp, "x", encoding="utf-8") as f:
        f.write(text + "\n")
    return path


def write_xdmf(path, snapshots, *, shape, dx, origin=(0.0, 0.0, 0.0)):
    """Write the XDMF 3 file ``path`` indexing ``snapshots``, a list of ``(time [s],
    h5_filename)`` with each file name relative to the folder of ``path``.

    ``shape``: cells (nx, ny, nz); ``dx``: cell size [m]; ``origin``: the lower corner of
    the grid [m] (the grid of ``stonejax.grid`` has its origin at 0). Each snapshot is
    opened and its datasets checked against ``shape``; ``ValueError`` names a snapshot
    that does not fit. Returns ``path``."""
    folder = pathlib.Path(path).parent
    entries = [(time, name, describe(folder / name)) for time, name in snapshots]
    return write_index(path, entries, shape=shape, dx=dx, origin=origin)
