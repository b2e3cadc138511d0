"""Geometry of the uniform staggered (MAC) grid: coordinates of cell centres and faces.

The domain is [0, n_x dx] x [0, n_y dx] x [0, n_z dx], cubic cells of size dx. Pressure,
density and the solid and liquid fractions of (4)-(6) live at cell centres; velocity
component c lives on the faces normal to axis c (storage in ``stonejax.boundaries``).
"""
from __future__ import annotations

import jax.numpy as jnp


def cell_coordinates(config, dx):
    """x, y, z of the cell centres, each of the cell shape [m]."""
    axes = [(jnp.arange(n) + 0.5) * dx for n in config.shape]
    return jnp.meshgrid(*axes, indexing="ij")


def face_coordinates(config, dx, comp):
    """x, y, z of the faces carrying component ``comp``, each of its stored shape [m]."""
    axes = []
    for a, n in enumerate(config.shape):
        if a == comp:
            m = config.face_shape(comp)[a]
            axes.append(jnp.arange(m) * dx)
        else:
            axes.append((jnp.arange(n) + 0.5) * dx)
    return jnp.meshgrid(*axes, indexing="ij")
