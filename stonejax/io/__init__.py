"""Output: HDF5 snapshots of the State (restarts, bitwise), their XDMF index for ParaView,
the ``Output`` folder of a run, and PNG images of fields."""
from .hdf5 import read_snapshot, write_snapshot
from .output import Output
from .xdmf import write_xdmf

__all__ = ["Output", "read_snapshot", "write_snapshot", "write_xdmf"]
