"""Viscous term of the one-fluid momentum equation (2).

The paper writes the term (nu + nu_t) lap u. With a viscosity that varies in space (water,
air and stone in one fluid, and the eddy viscosity of (3)) the form that conserves momentum
is the divergence of the viscous stress,

    (1/rho) d/dx_j [ mu_eff (du_i/dx_j + du_j/dx_i) ],   mu_eff = mu + rho nu_t,

which equals (nu + nu_t) lap u when mu_eff is uniform and div u = 0. Where the scene has
a uniform viscosity and no LES the cheaper 7-point form nu lap u is used instead. The
shear stress lives on cell edges with mu_eff averaged from the four cells around the edge;
the normal stress lives at cell centres. Wall shear uses the second-order wall closure of
``stonejax.boundaries``.
"""
from __future__ import annotations

from ..ops import diff, laplacian_padded, offset, window


def viscous_uniform(padded, width, shapes, dx, nu):
    """nu lap u for each component, uniform kinematic viscosity ``nu`` [m/s^2]."""
    return tuple(nu * laplacian_padded(padded[c], width, shapes[c], dx) for c in range(3))


def viscous_stress_divergence(padded, width, shapes, dx, mu_padded, rho_faces):
    """(1/rho) div(mu_eff (grad u + grad u^T)) for each component [m/s^2].

    Args:
      padded: velocity components padded by ``width`` (>= 1) ghost layers.
      mu_padded: dynamic viscosity mu_eff at cell centres padded by one layer [Pa s].
      rho_faces: density on the faces of each component [kg/m^3].
    """
    zero = (0, 0, 0)
    out = []
    for c in range(3):
        U, n = padded[c], shapes[c]
        acc = 0.0
        for d in range(3):
            length = list(n)
            length[d] += 1
            if d == c:
                mu = window(mu_padded, 1, offset(d, -1), length)
                tau = 2.0 * mu * (window(U, width, zero, length) - window(U, width, offset(d, -1), length))
            else:
                A = padded[d]
                cd = offset(c, -1, offset(d, -1))
                mu = 0.25 * (window(mu_padded, 1, cd, length) + window(mu_padded, 1, offset(c, -1), length)
                             + window(mu_padded, 1, offset(d, -1), length) + window(mu_padded, 1, zero, length))
                tau = mu * (window(U, width, zero, length) - window(U, width, offset(d, -1), length)
                            + window(A, width, zero, length) - window(A, width, offset(c, -1), length))
            acc = acc + diff(tau, d)
        out.append(acc / dx**2 / rho_faces[c])
    return tuple(out)
