"""Viscous term of the one-fluid momentum equation (2).

The paper writes the term (nu + nu_t) lap u. With a viscosity that varies in space (water,
air and stone in one fluid, and the eddy viscosity of (3)) the form that conserves momentum
is the divergence of the viscous stress,

    (1/rho) d/dx_j [ mu_eff (du_i/dx_j + du_j/dx_i) ],   mu_eff = mu + rho nu_t,

which equals (nu + nu_t) lap u when mu_eff is uniform and div u = 0. Where the scene has
a uniform viscosity and no LES the cheaper 7-point form nu lap u is used instead. The
normal stress lives at cell centres. The shear stress lives on cell edges, with mu_eff the
harmonic mean of the four cells around the edge: the stress that a layered shear flow carries
across cells of different viscosities in series, so that the surface of water under air is
nearly free of stress, as it is. The arithmetic mean instead lends an air cell over the water
half the water's eddy viscosity: divided by the air's density on its face, that is a
diffusivity up to rho_l / rho_g times any cell's, and the explicit step of an impulsively
started water layer under air diverges at the first air face within five steps
(tests/test_fluid.py). Wall shear uses the second-order wall closure of
``stonejax.boundaries``.

Stability: the viscous number of the step is dt nu_face / dx^2 with nu_face = D dx^2 / 8,
D the diagonal coefficient of the operator on a face, which is 8 nu / dx^2 where mu and rho
are uniform; so it equals dt nu / dx^2 there and also sees what a face takes from its
neighbours' viscosity.
"""
from __future__ import annotations

import jax.numpy as jnp

from ..ops import diff, laplacian_padded, offset, window


def viscous_uniform(padded, width, shapes, dx, nu):
    """nu lap u for each component, uniform kinematic viscosity ``nu`` [m/s^2]."""
    return tuple(nu * laplacian_padded(padded[c], width, shapes[c], dx) for c in range(3))


def viscous_stress_divergence(padded, width, shapes, dx, mu_padded, rho_faces, cut=None):
    """(1/rho) div(mu_eff (grad u + grad u^T)) for each component [m/s^2], and the largest
    nu_face = D dx^2 / 8 over the faces [m^2/s] (module docstring).

    Args:
      padded: velocity components padded by ``width`` (>= 1) ghost layers.
      mu_padded: dynamic viscosity mu_eff (> 0) at cell centres padded by one layer [Pa s].
      rho_faces: density on the faces of each component [kg/m^3].
      cut: None, or for the x and y components, along each axis, a mask of their edges (1
        where a wall law carries the stress instead, ``les.rough_bed_acceleration``): the
        stress there is dropped.
    """
    zero = (0, 0, 0)
    out, nu_face = [], 0.0
    for c in range(3):
        U, n = padded[c], shapes[c]
        acc, coef = 0.0, 0.0
        for d in range(3):
            length = list(n)
            length[d] += 1
            if d == c:
                mu = 2.0 * window(mu_padded, 1, offset(d, -1), length)
                if cut is not None and c < 2:
                    mu = mu * (1.0 - cut[c][d])
                tau = mu * (window(U, width, zero, length) - window(U, width, offset(d, -1), length))
            else:
                A = padded[d]
                cd = offset(c, -1, offset(d, -1))
                mu = 4.0 / (1.0 / window(mu_padded, 1, cd, length) + 1.0 / window(mu_padded, 1, offset(c, -1), length)
                            + 1.0 / window(mu_padded, 1, offset(d, -1), length) + 1.0 / window(mu_padded, 1, zero, length))
                if cut is not None and c < 2:
                    mu = mu * (1.0 - cut[c][d])
                tau = mu * (window(U, width, zero, length) - window(U, width, offset(d, -1), length)
                            + window(A, width, zero, length) - window(A, width, offset(c, -1), length))
            acc = acc + diff(tau, d)
            # the coefficients of the two stresses on either side of the face along d
            coef = coef + mu.take(jnp.arange(n[d]), axis=d) + mu.take(jnp.arange(1, n[d] + 1), axis=d)
        out.append(acc / dx**2 / rho_faces[c])
        nu_face = jnp.maximum(nu_face, jnp.max(coef / rho_faces[c]) / 8.0)
    return tuple(out), nu_face
