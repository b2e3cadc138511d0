"""One-fluid mixture properties, equation (4) of the paper:

    phi = a phi_s + (1 - a) phi_f,   phi_f = f phi_l + (1 - f) phi_g,

for the density rho and the dynamic viscosity mu, with a the solid fraction and f the
liquid fraction of a cell. A scene without solid and without free surface has one density
and one viscosity: they stay scalars and every stencil takes its uniform fast path.

Face densities (for the pressure equation and the viscous term) are the arithmetic mean
of the two neighbouring cells: the face then carries the mean mass of the two half-cells
it joins, which is what the momentum of the face control volume weighs.
"""
from __future__ import annotations

import jax.numpy as jnp

from ..ops import cell_to_faces


def properties(config, params, state, with_solid: bool = True):
    """Cell density [kg/m^3] and dynamic viscosity [Pa s]; scalars where uniform. Without
    ``with_solid``, those of the fluid part alone (the water and air of (4))."""
    rho, mu = params.rho_l, params.mu_l
    if config.free_surface:
        f = state.f
        rho = f * rho + (1 - f) * params.rho_g
        mu = f * mu + (1 - f) * params.mu_g
    if config.solid_field and with_solid:
        a = state.a
        rho = a * params.rho_s + (1 - a) * rho
        mu = a * params.mu_s + (1 - a) * mu
    return rho, mu


def face_density(config, rho):
    """Density on the faces of each velocity component."""
    if config.constant_density or jnp.ndim(rho) == 0:
        return (rho, rho, rho)
    return cell_to_faces(rho, config.boundaries)
