"""State: the PyTree that evolves, and its construction.

Fields of the fluid: face velocities u of (1)-(2), pressure P, the explicit acceleration
of the previous step (for the second-order Adams-Bashforth predictor), and the solid
fraction a of (4) where the scene has one. Bookkeeping: time, step count, the error
bitmask with the first failing step and the stable time step there, the last CFL number
and the last pressure-solve statistics. With stones: their DEM state, the fluid force and
torque of the last step, and for the balanced force (``coupling``) the force and torque
[N, N m] still to be handed back to the water.
"""
from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .boundaries import apply_velocity_bc
from .grid import face_coordinates


class State(eqx.Module):
    u: tuple
    p: jax.Array
    h_prev: tuple
    a: jax.Array | None
    f: jax.Array | None
    t: jax.Array
    step: jax.Array
    errors: jax.Array
    error_step: jax.Array
    dt_stable: jax.Array
    cfl: jax.Array
    solve_iterations: jax.Array
    solve_residual: jax.Array
    stones: object = None
    fluid_force: object = None
    force_return: object = None


def _fraction_field(name, value, config, dtype, enabled, flag):
    if not enabled:
        if value is not None:
            raise ValueError(f"{name}: given, but Config.{flag} is False")
        return None
    a = jnp.zeros(config.shape, dtype) if value is None else jnp.asarray(value, dtype)
    if a.shape != config.shape:
        raise ValueError(f"{name}: must be a cell array of shape {config.shape}; got shape {a.shape}")
    an = np.asarray(a)
    if not (np.isfinite(an).all() and an.min() >= 0 and an.max() <= 1):
        raise ValueError(f"{name}: values must be in [0, 1]; got range [{an.min():.3g}, {an.max():.3g}]")
    return a


@functools.partial(jax.jit, static_argnums=0)
def stone_solid(config, body, clumps, dx, bed):
    """The solid fraction (4) of the stones and the bed as one program (run op by op, it
    compiled about 75 small ones)."""
    from .coupling import solid_fraction
    return solid_fraction(config, config.coupling, body, clumps, dx, bed)[0]


def init_state(config, params, velocity=None, pressure=None, solid=None, liquid=None, stones=None) -> State:
    """Initial State.

    Args:
      velocity: None (rest), a tuple of three stored face arrays, or a function
        ``f(x, y, z) -> (u, v, w)`` evaluated at each component's own faces [m/s].
      pressure: None or a cell array [Pa].
      solid: solid fraction a on cells, values in [0, 1] (needs ``config.solid_field``).
      liquid: liquid fraction f on cells, values in [0, 1] (needs ``config.free_surface``).
      stones: the ``stones.dem.DEMState`` of the stones (needs ``config.stones``); the solid
        fraction then comes from them.
    """
    dtype = params.dx.dtype
    shapes = config.face_shapes
    if velocity is None:
        u = tuple(jnp.zeros(s, dtype) for s in shapes)
    elif callable(velocity):
        u = tuple(jnp.asarray(velocity(*face_coordinates(config, params.dx, c))[c], dtype)
                  * jnp.ones(shapes[c], dtype) for c in range(3))
    else:
        u = tuple(jnp.asarray(v, dtype) for v in velocity)
        for c in range(3):
            if u[c].shape != shapes[c]:
                raise ValueError(f"velocity[{c}].shape = {u[c].shape}: must be {shapes[c]} for this Config")
    u = apply_velocity_bc(u, config.boundaries, params.inflow)
    p = jnp.zeros(config.shape, dtype) if pressure is None else jnp.asarray(pressure, dtype)
    if p.shape != config.shape:
        raise ValueError(f"pressure.shape = {p.shape}: must be {config.shape}")
    fluid_force = force_return = None
    if config.stones is not None:
        if stones is None or solid is not None:
            raise ValueError("stones: Config.stones needs the stones' DEMState (stones=...), and the solid "
                             "fraction then comes from them (solid=None)")
        from .coupling import check_stones_in_domain
        check_stones_in_domain(config, params, stones)
        if stones.nbr.wall_xi.shape[-1] != len(config.stones.walls):
            # built for a DEM config without the fluid's walls: rebuild (and check) with them
            from .stones.dem import init_state as dem_init
            stones = dem_init(config.stones, params.stones, stones.body)
        solid = stone_solid(config, stones.body, params.stones.clumps, params.dx, params.bed_fraction)
        fluid_force = (jnp.zeros_like(stones.body.x), jnp.zeros_like(stones.body.x))
        if config.coupling.force == "balanced":
            force_return = (jnp.zeros_like(stones.body.x), jnp.zeros_like(stones.body.x))
    elif stones is not None:
        raise ValueError("stones: given, but Config.stones is None")
    a = _fraction_field("solid", solid, config, dtype, config.solid_field, "solid_field")
    f = _fraction_field("liquid", liquid, config, dtype, config.free_surface, "free_surface")
    z = lambda dt: jnp.zeros((), dt)
    return State(u=u, p=p, h_prev=tuple(jnp.zeros_like(c) for c in u), a=a, f=f, t=z(dtype),
                 step=z(jnp.int32), errors=z(jnp.int32), error_step=jnp.int32(-1),
                 dt_stable=jnp.asarray(jnp.inf, dtype), cfl=z(dtype),
                 solve_iterations=z(jnp.int32), solve_residual=z(dtype), stones=stones, fluid_force=fluid_force,
                 force_return=force_return)
