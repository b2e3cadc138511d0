"""Params: every number of a scene that a user may differentiate, vmap or sweep.

Only JAX arrays, so changing a value never recompiles. Units are SI. The fluid numbers
enter the one-fluid equations (2)-(4) of the paper: densities and dynamic viscosities of
liquid, gas and stone (4), the Smagorinsky constant Cs of (3) (0.173 in the paper), the
gravity vector of the body force F in (2) (a channel slope is a tilted gravity, see
``gravity_for_slope``), the cell size and the time step.
"""
from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .boundaries import face_index

_POSITIVE = ("dx", "dt", "rho_l", "rho_g", "rho_s", "mu_l", "mu_g", "mu_s", "a_plus")


def _concrete(x):
    return not isinstance(x, jax.core.Tracer)


class Params(eqx.Module):
    """Dynamic scene parameters (arrays only).

    Fields [units]:
      dx: cell size [m];  dt: fluid time step [s].
      rho_l, rho_g, rho_s: densities of liquid (water), gas (air), stone [kg/m^3].
      mu_l, mu_g, mu_s: dynamic viscosities [Pa s].
      cs: Smagorinsky constant of (3) [-];  a_plus: van Driest constant A+ [-].
      gravity: body force per unit mass, shape (3,) [m/s^2].
      pressure_gradient: a uniform mean pressure gradient imposed on top of the solved
        pressure, shape (3,) [Pa/m]: it enters (2) as -G / rho. Periodic axes cannot carry
        a mean gradient in P itself; a periodic reach of a channel under an atmosphere at
        rest has G = rho_g g along the reach (``open_channel``), so the air is not driven
        down the slope.
      wall_velocity: velocity of each wall, shape (3 axes, 2 sides, 3 components) [m/s];
        only the tangential components act (a moving lid).
      inflow: face name -> normal velocity on that face, one value per boundary cell
        (positive into the domain at a lower face) [m/s].
      inflow_fraction: face name -> liquid fraction f of what enters there [-].
      stones: the ``stones.dem.DEMParams`` of a scene with stones (contact parameters,
        shapes and masses, the bed), or None.
      bed_fraction: the cell solid fraction of the bed's fixed spheres [-] (computed by
        ``make_params`` from ``stones.bed``; ``coupling.bed_fraction``), or None.
      bed_roughness: the bed's equivalent sand roughness k_s [m] of the rough-bed log law
        (``fluid.les``: it carries the stress on the bed's top edges), or None for none.
      bed_wall: for the x and y faces, the height z1 [m] of the first face above the bed
        over its column's mean solid level, 0 elsewhere (``les.bed_wall_heights``; built
        with ``bed_roughness`` by ``make_params``).
    """

    dx: jax.Array
    dt: jax.Array
    rho_l: jax.Array
    rho_g: jax.Array
    rho_s: jax.Array
    mu_l: jax.Array
    mu_g: jax.Array
    mu_s: jax.Array
    cs: jax.Array
    a_plus: jax.Array
    gravity: jax.Array
    pressure_gradient: jax.Array
    wall_velocity: jax.Array
    inflow: dict
    inflow_fraction: dict
    stones: object = None
    bed_fraction: jax.Array | None = None
    bed_roughness: jax.Array | None = None
    bed_wall: tuple | None = None

    def __check_init__(self):
        for name in _POSITIVE:
            v = getattr(self, name)
            if _concrete(v) and not np.all(np.asarray(v) > 0):
                raise ValueError(f"Params.{name} = {np.asarray(v).tolist()}: must be > 0")
        if _concrete(self.cs) and not np.all(np.asarray(self.cs) >= 0):
            raise ValueError(f"Params.cs = {np.asarray(self.cs).tolist()}: must be >= 0")
        if self.bed_roughness is not None:
            if self.bed_wall is None:
                raise ValueError("Params.bed_roughness: needs Params.bed_wall, the bed's wall faces "
                                 "(make_params builds both from stones.bed)")
            if _concrete(self.bed_roughness) and not np.all(np.asarray(self.bed_roughness) > 0):
                raise ValueError(f"Params.bed_roughness = {np.asarray(self.bed_roughness).tolist()}: must be > 0 [m]")
        for name in ("gravity", "pressure_gradient", "wall_velocity"):
            v = getattr(self, name)
            if _concrete(v) and not np.all(np.isfinite(np.asarray(v))):
                raise ValueError(f"Params.{name} = {np.asarray(v).tolist()}: must be finite")


def make_params(config, *, dx, dt, rho=1000.0, mu=8.9e-4, rho_g=1.2, mu_g=1.8e-5, rho_s=2650.0,
                mu_s=None, cs=0.173, a_plus=26.0, gravity=(0.0, 0.0, -9.81), pressure_gradient=(0.0, 0.0, 0.0),
                wall_velocity=None,
                inflow=None, inflow_fraction=None, stones=None, bed_roughness=None, dtype=None) -> Params:
    """Build and check Params for ``config``.

    ``wall_velocity`` maps a face name (``'y+'``) to its velocity vector; ``inflow`` maps an
    inflow face name to a scalar or a per-cell array of the normal velocity into the domain
    (see ``inflow_from_discharge``), ``inflow_fraction`` the liquid fraction entering
    there (default 1, all water; see ``inflow_fraction_for_depth``). ``bed_roughness``: k_s
    [m] of the rough-bed log law over ``stones.bed`` (``fluid.les``), or None for the bed's
    resolved stress alone. Values are in SI units.
    """
    dtype = dtype or jnp.result_type(float)
    f = lambda v: jnp.asarray(v, dtype)
    wv = np.zeros((3, 2, 3))
    for name, vec in (wall_velocity or {}).items():
        a, s = face_index(name)
        if (a, s) not in config.wall_faces:
            raise ValueError(f"wall_velocity[{name!r}]: face {name} is not a wall in this Config")
        wv[a, s] = np.asarray(vec, float)
    flows = {}
    given = dict(inflow or {})
    for name in config.inflow_faces:
        if name not in given:
            raise ValueError(f"inflow[{name!r}]: Config has an inflow on face {name} but no velocity was given")
        a, s = face_index(name)
        fshape = tuple(n for i, n in enumerate(config.shape) if i != a)
        v = np.broadcast_to(np.asarray(given.pop(name), float), fshape)
        flows[name] = f(v if s == 0 else -v)  # stored as the normal component (sign by side)
    if given:
        raise ValueError(f"inflow: faces {sorted(given)} are not inflow faces in this Config")
    fractions = {}
    given = dict(inflow_fraction or {})
    for name in config.inflow_faces:
        a, _ = face_index(name)
        fshape = tuple(n for i, n in enumerate(config.shape) if i != a)
        v = np.broadcast_to(np.asarray(given.pop(name, 1.0), float), fshape)
        if v.min() < 0 or v.max() > 1:
            raise ValueError(f"inflow_fraction[{name!r}]: values in [{v.min():.3g}, {v.max():.3g}]; "
                             f"must be in [0, 1]")
        fractions[name] = f(v)
    if given:
        raise ValueError(f"inflow_fraction: faces {sorted(given)} are not inflow faces in this Config")
    g = np.asarray(gravity, float)
    if g.shape != (3,):
        raise ValueError(f"gravity = {gravity!r}: must be a 3-vector [m/s^2]")
    gp = np.asarray(pressure_gradient, float)
    if gp.shape != (3,):
        raise ValueError(f"pressure_gradient = {pressure_gradient!r}: must be a 3-vector [Pa/m]")
    bed = _bed_fraction(config, stones, dx, dtype)
    wall = None if bed_roughness is None else bed_wall_faces(config, bed, bed_roughness, dx, dtype)
    return Params(dx=f(dx), dt=f(dt), rho_l=f(rho), rho_g=f(rho_g), rho_s=f(rho_s), mu_l=f(mu),
                  mu_g=f(mu_g), mu_s=f(mu if mu_s is None else mu_s), cs=f(cs), a_plus=f(a_plus),
                  gravity=f(g), pressure_gradient=f(gp), wall_velocity=f(wv), inflow=flows,
                  inflow_fraction=fractions, stones=_check_stones(config, stones, g),
                  bed_fraction=bed, bed_roughness=None if wall is None else f(bed_roughness), bed_wall=wall)


def _bed_fraction(config, stones, dx, dtype):
    if stones is None or stones.bed is None:
        return None
    from .coupling import bed_fraction
    return jnp.asarray(bed_fraction(config, config.coupling, stones.bed.centres, stones.bed.radii, dx), dtype)


def bed_wall_faces(config, bed, roughness, dx, dtype=None):
    """``Params.bed_wall`` of the bed's cell fraction ``bed`` for the rough-bed log law of
    roughness k_s = ``roughness`` [m], checked: the law needs its first face in the log layer,
    z1 > e z0 (ln(z1 / z0) > 1), z0 = k_s / 30."""
    dtype = dtype or jnp.result_type(float)
    from .fluid.les import bed_wall_heights
    from .ops import cell_to_faces
    if bed is None:
        raise ValueError(f"bed_roughness = {roughness!r}: needs a bed (stones.bed); this scene has none")
    if not (isinstance(roughness, (int, float)) and math.isfinite(roughness) and roughness > 0):
        raise ValueError(f"bed_roughness = {roughness!r}: must be a number > 0 [m] (k_s)")
    heights = bed_wall_heights(cell_to_faces(jnp.asarray(bed), config.boundaries), float(dx))
    z1 = min(float(np.min(h[h > 0])) for h in heights if np.any(h > 0))
    limit = 30.0 * z1 / math.e
    if not roughness < limit:
        raise ValueError(f"bed_roughness = {roughness!r}: must be < {limit:.4g} m at dx = {float(dx):g} m: the "
                         f"log law needs its first face, {z1:.4g} m over the bed, above e k_s / 30")
    return tuple(jnp.asarray(h, dtype) for h in heights)


def _check_stones(config, stones, gravity):
    if (config.stones is None) != (stones is None):
        raise ValueError("stones: Config.stones and the stones' DEMParams go together; give both or neither")
    if stones is not None and not np.allclose(np.asarray(stones.gravity), gravity):
        raise ValueError(f"stones.gravity = {np.asarray(stones.gravity).tolist()}: must equal gravity = "
                         f"{gravity.tolist()} (the stones fall in the same field as the water)")
    return stones


def gravity_for_slope(slope: float, g: float = 9.81):
    """Gravity vector for a channel whose bed falls ``slope`` (rise over run, 1/20 in the
    paper) along +x, in coordinates aligned with the bed: (g sin t, 0, -g cos t)."""
    if not 0 <= slope <= 1:
        raise ValueError(f"slope = {slope}: must be in [0, 1] (rise over run)")
    t = math.atan(slope)
    return (g * math.sin(t), 0.0, -g * math.cos(t))


def _wet_cells(config, dx, face, depth):
    a, _ = face_index(face)
    fshape = tuple(config.shape[i] for i in range(3) if i != a)
    wet = np.ones(fshape, bool)
    if depth is not None and a != 2:
        height = config.shape[2] * dx
        if not 0 < depth <= height:
            raise ValueError(f"depth = {depth}: must be in (0, {height}] m (the domain height)")
        zc = (np.arange(config.shape[2]) + 0.5) * dx
        wet &= (zc < depth)[None, :]
    return wet


def inflow_fraction_for_depth(config, dx, face: str, depth: float):
    """Liquid fraction entering through ``face``: water below ``depth`` [m], air above."""
    return _wet_cells(config, dx, face, depth).astype(float)


def inflow_from_discharge(config, dx, face: str, discharge: float, depth: float | None = None):
    """Normal inflow velocity on ``face`` that carries ``discharge`` [m^3/s] uniformly over
    the wetted part of the face: the cells whose centre lies below ``depth`` [m] along z
    (the whole face when ``depth`` is None; for a z face the whole face)."""
    if discharge < 0:
        raise ValueError(f"discharge = {discharge}: must be >= 0 [m^3/s]")
    wet = _wet_cells(config, dx, face, depth)
    area = wet.sum() * dx * dx
    return np.where(wet, discharge / area, 0.0)
