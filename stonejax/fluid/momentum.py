"""Momentum predictor of the one-fluid equation (2):

    du/dt = -u . grad u + F - (1/rho) grad P + (1/rho) div(mu_eff (grad u + grad u^T)),

with F the gravity vector (plus -G/rho for an imposed mean pressure gradient G,
``Params.pressure_gradient``) and mu_eff = mu + rho nu_t, nu_t from (3). The explicit part H
(advection, viscosity, gravity) is advanced by the second-order Adams-Bashforth scheme,
the old pressure gradient is added at the new time level (SMAC predictor):

    u* = u^n + dt (3/2 H^n - 1/2 H^{n-1}) - (dt/rho) grad P^n.

The first step uses H^{-1} = H^0 (forward Euler). Stability of the explicit scheme is
measured every step by the advective CFL number dt sum_c max|u_c| / dx and the viscous
number dt max(nu + nu_t) / dx^2, where mu_eff varies the largest over the faces of the
stencil's own diffusivity (``stonejax.fluid.diffusion``).
"""
from __future__ import annotations

import jax.numpy as jnp

from ..boundaries import apply_velocity_bc, pad_cells, pad_velocity_component
from ..ops import cell_to_faces, faces_to_cells, gradient
from .advection import advection
from .diffusion import viscous_stress_divergence, viscous_uniform
from .les import friction_velocity, mixing_length_viscosity, rough_bed_acceleration, smagorinsky, van_driest_damping


def explicit_acceleration(config, params, u, rho, mu, rho_f, viscous: bool = False, fluid_share=None):
    """H of the predictor for each component [m/s^2], and the largest kinematic viscosity
    nu + nu_t in the domain [m^2/s]; with ``viscous``, also the viscous part of H alone.
    With ``Params.bed_roughness`` the rough bed's log law (``les``) replaces the stress on the
    bed's top edges, weighted on each face by ``fluid_share`` (1 - the stones' face fraction,
    or None for 1); it is part of the viscous term."""
    kinds, w, dx = config.boundaries, config.width, params.dx
    shapes = config.face_shapes
    padded = tuple(pad_velocity_component(u[c], c, kinds, params.wall_velocity, w) for c in range(3))
    adv = advection(config.advection, padded, w, shapes, dx)
    if config.uniform_viscosity and params.bed_roughness is None:
        nu = mu / rho
        visc = viscous_uniform(padded, w, shapes, dx, nu)
        nu_max = nu
    else:
        mu_eff = jnp.broadcast_to(mu, config.shape)
        wall, cut = None, None
        if params.bed_roughness is not None:
            wall, cut = rough_bed_acceleration(u, kinds, params.bed_wall, params.bed_roughness,
                                               _bed_faces(params, kinds), dx, fluid_share)
        if config.les:
            damping = None
            if config.van_driest:
                damping = van_driest_damping(faces_to_cells(u, kinds), kinds, params.wall_velocity,
                                             params.mu_l / params.rho_l, dx, params.a_plus)
            floor = None
            if config.mixing_length:
                if params.bed_fraction is None or wall is None:
                    raise ValueError("Config.mixing_length = True: needs a bed (Params.bed_fraction) under the rough "
                                     "bed's wall law (Params.bed_roughness); this scene lacks "
                                     + ("both" if params.bed_fraction is None and wall is None else
                                        "the bed" if wall is not None else "the wall law"))
                water = (rho - params.rho_g) / (params.rho_l - params.rho_g)
                floor = mixing_length_viscosity(params.bed_fraction, water, dx, friction_velocity(wall, dx, kinds))
            nu_t = smagorinsky(padded, w, config.shape, dx, params.cs, damping, floor, cut, kinds)
            mu_eff = mu_eff + rho * nu_t
        visc, nu_max = viscous_stress_divergence(padded, w, shapes, dx, pad_cells(mu_eff, kinds, 1), rho_f, cut)
        if wall is not None:
            visc = (visc[0] + wall[0], visc[1] + wall[1], visc[2])
    h = tuple(a + v + params.gravity[c] - params.pressure_gradient[c] / rho_f[c]
              for c, (a, v) in enumerate(zip(adv, visc)))
    return (h, nu_max, visc) if viscous else (h, nu_max)


def _bed_faces(params, kinds):
    """The bed's solid fraction on the faces; none where the law's wall is the domain's floor
    (``bed_wall`` alone marks its first faces)."""
    if params.bed_fraction is not None:
        return cell_to_faces(params.bed_fraction, kinds)
    return tuple(jnp.zeros_like(h) for h in params.bed_wall)


def predict(config, params, state, h, rho_f):
    """u* of the SMAC predictor with its boundary faces set."""
    dt = params.dt
    first = state.step == 0
    gp = gradient(state.p, config.boundaries, params.dx)
    u_star = tuple(
        state.u[c] + dt * (1.5 * h[c] - 0.5 * jnp.where(first, h[c], state.h_prev[c])) - dt * gp[c] / rho_f[c]
        for c in range(3))
    return apply_velocity_bc(u_star, config.boundaries, params.inflow)


def stability_numbers(params, u, nu_max):
    """(CFL, viscous number, largest stable dt) for the limits of the scheme."""
    dt, dx = params.dt, params.dx
    speed = sum(jnp.max(jnp.abs(c)) for c in u)
    cfl = dt * speed / dx
    visc = dt * nu_max / dx**2
    return cfl, visc, speed
