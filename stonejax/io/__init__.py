"""Output: images of fields (HDF5/XDMF snapshots come with the scenes that need them)."""
