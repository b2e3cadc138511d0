"""The fluid of the one-fluid model: advection, LES, pressure projection (and, with the
free surface, VOF and mixture properties)."""
