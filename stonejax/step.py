"""The step, as a named pipeline of pure stages: ``make_step(config) -> step(state, params)``.

Stages, in order, each under ``jax.named_scope``:

1. ``properties``  rho and mu of the mixture, (4).
2. ``predict``     advection, viscosity (nu + nu_t of (3)), gravity and the old pressure
                   gradient of (2) -> u*, second-order Adams-Bashforth.
3. ``project``     SMAC correction: solve div((1/rho) grad phi) = div u*/dt, u = u* -
                   (dt/rho) grad phi, P += phi; continuity (1).
4. ``advect_vof``  transport of the liquid fraction by (6) with the projected velocity
                   (only with ``Config.free_surface``).
5. ``diagnostics`` CFL and viscous numbers, NaN check, solver convergence -> error bits.

Stages that a scene does not need are absent from its program: no LES without
``Config.les``, uniform-viscosity stencils where rho and mu are uniform, the FFT solve
where the density is constant and the box periodic.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from . import errors
from .fluid import mixture, momentum
from .fluid.pressure import project
from .fluid.vof import advect_fraction
from .state import State


@functools.lru_cache(maxsize=None)
def make_step(config):
    """The jit-able step function of ``config`` (the same object for equal configs, so
    programs are compiled once)."""
    kinds = config.boundaries

    def step(state: State, params) -> State:
        with jax.named_scope("properties"):
            rho, mu = mixture.properties(config, params, state)
            rho_f = mixture.face_density(config, rho)
        with jax.named_scope("predict"):
            h, nu_max = momentum.explicit_acceleration(config, params, state.u, rho, mu, rho_f)
            u_star = momentum.predict(config, params, state, h, rho_f)
        with jax.named_scope("project"):
            beta = tuple(1.0 / r for r in rho_f)
            u, phi, stats = project(config.pressure_solver, u_star, beta, kinds, params.dx, params.dt)
        f = state.f
        if config.free_surface:
            with jax.named_scope("advect_vof"):
                f = advect_fraction(config.vof, f, u, params.dt, params.dx, kinds,
                                    params.inflow_fraction, state.step % 2 == 1)
        with jax.named_scope("diagnostics"):
            cfl, visc, speed = momentum.stability_numbers(params, state.u, nu_max)
            dt_stable = jnp.minimum(config.cfl_max * params.dx / jnp.maximum(speed, 1e-30),
                                    config.viscous_max * params.dx**2 / jnp.maximum(nu_max, 1e-30))
            finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(c)) for c in u]))
            bits = (jnp.where(cfl > config.cfl_max, errors.CFL, 0)
                    | jnp.where(visc > config.viscous_max, errors.VISCOUS, 0)
                    | jnp.where(stats.converged, 0, errors.PRESSURE_NOT_CONVERGED)
                    | jnp.where(finite, 0, errors.NAN)).astype(jnp.int32)
            first = (state.errors == 0) & (bits != 0)
        return State(
            u=u, p=state.p + phi, h_prev=h, a=state.a, f=f, t=state.t + params.dt, step=state.step + 1,
            errors=state.errors | bits,
            error_step=jnp.where(first, state.step, state.error_step),
            dt_stable=jnp.where(first, dt_stable.astype(state.dt_stable.dtype), state.dt_stable),
            cfl=cfl.astype(state.cfl.dtype), solve_iterations=stats.iterations.astype(jnp.int32),
            solve_residual=stats.residual.astype(state.solve_residual.dtype))

    return step
