"""Smagorinsky eddy viscosity, equation (3) of the paper:

    nu_t = (Cs Delta)^2 sqrt(2 S_ij S_ij),   S_ij = (du_i/dx_j + du_j/dx_i) / 2,

with Cs = 0.173 in the paper and the filter width Delta equal to the cell size dx. The
strain rate is evaluated at cell centres: diagonal terms directly from the two faces of
the cell, off-diagonal terms on the cell edges and averaged from the four edges around the
cell. Ghost values come from the boundary kinds (``stonejax.boundaries``), so the wall
shear enters through the same second-order wall closure as the viscous stress and nu_t is
valid in wall-adjacent cells.

Optional van Driest (1956) damping multiplies nu_t by (1 - exp(-y+/A+))^2, with y+ the
distance to the nearest no-slip wall in wall units; the friction velocity of each wall
is taken locally from the slip of the wall-adjacent cell, u_tau^2 = nu |u_t| / (dx/2).

Gradient note: sqrt is made safe at zero strain (value 0, gradient 0 there).
"""
from __future__ import annotations

import jax.numpy as jnp

from ..boundaries import NO_SLIP
from ..ops import diff, offset, window


def _safe_sqrt(x):
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def strain_rate_magnitude(padded, width, shape, dx):
    """sqrt(2 S_ij S_ij) at cell centres from the padded face velocities [1/s]."""
    zero = (0, 0, 0)
    s2 = 0.0
    for c in range(3):
        # S_cc at cell i from faces i and i+1
        length = list(shape)
        length[c] += 1
        s_cc = diff(window(padded[c], width, zero, length), c) / dx
        s2 = s2 + 2.0 * s_cc**2
    for c, d in ((0, 1), (0, 2), (1, 2)):
        length = list(shape)
        length[c] += 1
        length[d] += 1
        Uc, Ud = padded[c], padded[d]
        # edge (face m along c, face t along d)
        duc_dd = window(Uc, width, zero, length) - window(Uc, width, offset(d, -1), length)
        dud_dc = window(Ud, width, zero, length) - window(Ud, width, offset(c, -1), length)
        e = 0.5 * (duc_dd + dud_dc) / dx
        # mean of the four edges around each cell
        n_c, n_d = shape[c], shape[d]
        e = 0.5 * (e.take(jnp.arange(n_c), axis=c) + e.take(jnp.arange(1, n_c + 1), axis=c))
        e = 0.5 * (e.take(jnp.arange(n_d), axis=d) + e.take(jnp.arange(1, n_d + 1), axis=d))
        s2 = s2 + 4.0 * e**2
    return _safe_sqrt(s2)


def van_driest_damping(u_cells, kinds, wall_velocity, nu, dx, a_plus):
    """(1 - exp(-y+/A+))^2 with y+ to the nearest no-slip wall; 1 where there is none."""
    shape = u_cells[0].shape
    yplus = jnp.full(shape, jnp.inf, dtype=u_cells[0].dtype)
    for axis in range(3):
        for side in (0, 1):
            if kinds[axis][side] != NO_SLIP:
                continue
            n = shape[axis]
            first = 0 if side == 0 else n - 1
            slip2 = 0.0
            for comp in range(3):
                if comp != axis:
                    layer = jnp.take(u_cells[comp], jnp.array([first]), axis=axis)
                    slip2 = slip2 + (layer - wall_velocity[axis, side, comp]) ** 2
            u_tau = _safe_sqrt(nu * _safe_sqrt(slip2) / (0.5 * dx))
            y = (jnp.arange(n) + 0.5) * dx
            if side == 1:
                y = y[::-1]
            y = y.reshape([-1 if a == axis else 1 for a in range(3)])
            yplus = jnp.minimum(yplus, y * u_tau / nu)
    return jnp.where(jnp.isfinite(yplus), (1.0 - jnp.exp(-yplus / a_plus)) ** 2, 1.0)


def smagorinsky(padded, width, shape, dx, cs, damping=None):
    """Eddy viscosity nu_t of (3) at cell centres [m^2/s]."""
    nu_t = (cs * dx) ** 2 * strain_rate_magnitude(padded, width, shape, dx)
    return nu_t if damping is None else nu_t * damping
