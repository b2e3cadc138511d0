"""The step, as a named pipeline of pure stages: ``make_step(config) -> step(state, params)``.

Stages, in order, each under ``jax.named_scope``:

0. ``solid_fraction`` (with stones) the solid fraction a of the cells and faces and the
                   solid momentum a u_s of (7) from the stones' poses (``coupling``), plus
                   the bed's fixed fraction (``Params.bed_fraction``).
1. ``properties``  rho and mu of the mixture, (4).
2. ``predict``     advection, viscosity (nu + nu_t of (3)), gravity and the old pressure
                   gradient of (2) -> u*, second-order Adams-Bashforth.
   ``impose_solid`` (with stones) the blend (5) of the rigid velocity into u*; for the
                   balanced force, first the last step's residual handed back to the
                   water (``coupling.return_velocity``).
3. ``project``     SMAC correction: solve div((1/rho) grad phi) = div u*/dt, u = u* -
                   (dt/rho) grad phi, P += phi; continuity (1).
   ``fluid_force`` (with stones) (10)-(11) per stone: the momentum the step moved
                   between the water and the stone's region (``coupling.exchange_force``,
                   the default), or the volume integral of the new pressure gradient and
                   viscous force density (``Coupling(force="volume")``), or that volume
                   integral with the exchange's excess kept for the water ("balanced").
4. ``advect_vof``  transport of the liquid fraction by (6) with the projected velocity
                   (only with ``Config.free_surface``).
5. ``dem``         (with moving stones) contacts and (8)-(9) in DEM substeps, the fluid force
                   held (``stones.dem``).
6. ``diagnostics`` CFL and viscous numbers, NaN check, solver convergence, water in the top
                   cells under an open top (``outflow`` at z+) -> error bits.

Stages that a scene does not need are absent from its program: no LES without
``Config.les``, uniform-viscosity stencils where rho and mu are uniform, the FFT solve
where the density is constant and the box periodic.
"""
from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from . import coupling, errors
from .boundaries import OUTFLOW, apply_velocity_bc
from .fluid import mixture, momentum
from .fluid.pressure import project
from .fluid.vof import advect_fraction
from .ops import cell_to_faces, gradient
from .state import State
from .stones.dem import make_dem_step


@functools.lru_cache(maxsize=None)
def make_step(config):
    """The jit-able step function of ``config`` (the same object for equal configs, so
    programs are compiled once)."""
    kinds = config.boundaries
    stones = config.stones is not None
    advance = make_dem_step(config.stones) if stones and config.move_stones else None

    def step(state: State, params) -> State:
        a, a_prev, stone_state, fluid_force = state.a, state.a, state.stones, state.fluid_force
        force_return = state.force_return
        mode = config.coupling.force if stones else None
        if stones:
            with jax.named_scope("solid_fraction"):
                body, clumps = state.stones.body, params.stones.clumps
                a, windows = coupling.solid_fraction(config, config.coupling, body, clumps, params.dx,
                                                     params.bed_fraction)
                faces = coupling.face_terms(config, body, windows, params.dx)
                if params.bed_fraction is not None:       # the bed: solid at rest
                    bed = cell_to_faces(params.bed_fraction, kinds)
                    faces = [(f[0] + b,) + tuple(f[1:]) for f, b in zip(faces, bed)]
                state = dataclasses.replace(state, a=a)
        with jax.named_scope("properties"):
            rho, mu = mixture.properties(config, params, state)
            rho_f = mixture.face_density(config, rho)
            # with stones the predictor advances the fluid's own momentum (u_l of (5)): its
            # density and viscosity, no solid; the stones enter through the blend (5)
            rho_p, mu_p = mixture.properties(config, params, state, with_solid=not stones)
            rho_pf = mixture.face_density(config, rho_p) if stones else rho_f
        with jax.named_scope("predict"):
            share = None
            if stones and params.bed_roughness is not None:   # the bed's log law acts on the water's share
                share = tuple(1.0 - jnp.minimum(f[0] - b, 1.0) for f, b in zip(faces[:2], bed[:2]))
            h, nu_max, visc = momentum.explicit_acceleration(config, params, state.u, rho_p, mu_p, rho_pf,
                                                             viscous=True, fluid_share=share)
            u_star = momentum.predict(config, params, state, h, rho_pf)
        u_pred = u_star
        if stones:
            with jax.named_scope("impose_solid"):
                rho_fl_f = tuple(jnp.broadcast_to(r, s) for r, s in zip(rho_pf, config.face_shapes))
                if mode == "balanced":
                    owed = force_return if config.coupling.return_torque else (force_return[0], None)
                    back = coupling.return_velocity(config, body, windows, faces, owed, rho_fl_f,
                                                    params.dx, params.dt,
                                                    region=config.coupling.return_region)
                    u_star = apply_velocity_bc(tuple(v + d for v, d in zip(u_star, back)), kinds, params.inflow)
                    u_pred = u_star
                c = config.coupling.merge_viscous
                relax = (c, params.mu_l / params.rho_l, params.dt, params.dx) if c else None
                u_blend, share = coupling.blend(u_star, faces, params.rho_s, rho_fl_f, relax)
                u_star = apply_velocity_bc(u_blend, kinds, params.inflow)
                merged = None if relax is None else (u_star, share)
                slip = None if relax is None else coupling.slip_speed(u_pred, faces)
        with jax.named_scope("project"):
            beta = tuple(1.0 / r for r in rho_f)
            u, phi, stats = project(config.pressure_solver, u_star, beta, kinds, params.dx, params.dt)
        if stones:
            with jax.named_scope("fluid_force"):
                if mode in ("exchange", "balanced"):
                    covered = tuple(n - p for p, n in zip(cell_to_faces(a_prev, kinds), cell_to_faces(a, kinds)))
                    exchange = coupling.exchange_force(config, body, windows, faces, state.u, u_pred, u,
                                                       params.rho_s, rho_pf, params.gravity, covered, params.dx,
                                                       params.dt, merged)
                    fluid_force = exchange
                if mode in ("volume", "balanced"):
                    gp = gradient(state.p + phi, kinds, params.dx)
                    pressure = tuple(-gp[c] - params.pressure_gradient[c] for c in range(3))
                    viscous = tuple(rho_pf[c] * visc[c] for c in range(3))
                    fluid_force = coupling.fluid_force(config, body, windows, faces, pressure, viscous, params.dx)
                if mode == "balanced":       # what the water lost beyond the stone's gain, for the next step
                    spin = exchange[1] - fluid_force[1]
                    force_return = (exchange[0] - fluid_force[0],
                                    spin if config.coupling.return_torque else jnp.zeros_like(spin))
            if advance is not None:
                stone_state = advance(state.stones, params.stones, params.dt, *fluid_force)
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
            if advance is not None:
                bits = bits | stone_state.errors.astype(jnp.int32)
                density = params.stones.clumps.mass / params.stones.clumps.volume
                light = jnp.any(density < config.coupling.min_density_ratio * params.rho_l)
                bits = bits | jnp.where(light, errors.LIGHT_STONE, 0).astype(jnp.int32)
            if stones and config.coupling.merge_viscous:   # the slip crosses more cells than merge in tau
                cells = slip * config.coupling.merge_viscous * params.dx * params.rho_l / params.mu_l
                bits = bits | jnp.where(cells > config.coupling.max_merge_cells, errors.POROUS_STONE,
                                        0).astype(jnp.int32)
            if config.free_surface and kinds[2][1] == OUTFLOW:     # water at the open top
                bits = bits | jnp.where(jnp.max(f[:, :, -1]) > 0.5, errors.SURFACE_AT_TOP, 0).astype(jnp.int32)
            first = (state.errors == 0) & (bits != 0)
        return State(
            u=u, p=state.p + phi, h_prev=h, a=a, f=f, t=state.t + params.dt, step=state.step + 1,
            errors=state.errors | bits,
            error_step=jnp.where(first, state.step, state.error_step),
            dt_stable=jnp.where(first, dt_stable.astype(state.dt_stable.dtype), state.dt_stable),
            cfl=cfl.astype(state.cfl.dtype), solve_iterations=stats.iterations.astype(jnp.int32),
            solve_residual=stats.residual.astype(state.solve_residual.dtype), stones=stone_state,
            fluid_force=fluid_force, force_return=force_return)

    return step
