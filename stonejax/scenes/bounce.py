"""A stone bouncing down a short rough bed, dry or in still water: the scene of the
calibration twin experiments (``stonejax.calibrate``) and of the shape sweeps.

The bed is a layer of fixed spheres (``stones.bed.rough_bed``) on a slope (gravity tilted by
``params.gravity_for_slope``, the paper's 1:20 by default); the stone is a library shape
(``stones.library``) moved by (8)-(9) with Hertz-Mindlin or linear contacts (12)-(15). In
water the stone is coupled to the fluid by (5), (7), (10)-(11) in a closed box whose floor is
the bed's base, the bed spheres solid in the fluid.
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np


# The water twin of the calibration (``calibrate``, notebooks/calibrate_dem.ipynb): the stone
# thrown at the bed at 0.8 m/s from 4 cm above it, in 1 ms fluid steps (about six per Hertz
# contact at E = 1e7 Pa). Released from rest 2 cm above the bed it lands at about 0.25 m/s
# and stays down, and the landing alone fixes h only to about 11 % for 10 micrometre noise
# (h and E correlated at 0.99); thrown, with records every 1 ms over 0.45 s, the linearised
# standard error of h is 0.5 % and that of E 0.9 % (the curvature J^T J of the residuals at
# the truth, measured in a box 0.24 m long).
WATER_TWIN = dict(water=True, d_over_dx=4.0, length=0.16, width=0.06, dt=1e-3, height=0.04,
                  velocity=(0.4, 0.0, -0.8))


@dataclasses.dataclass(frozen=True)
class Bounce:
    """step(state, params) -> state; the initial state and params; dt [s] of one call."""

    step: object
    state: object
    params: object
    dt: float
    config: object


def bouncing_stone(shape: str = "compact", *, diameter: float = 0.04, rho_s: float = 2650.0, h: float = 0.2,
                   E: float = 1e7, mu: float = 0.4, law: str = "hertz", height: float = 0.02,
                   velocity=(0.4, 0.0, 0.0), spin=(0.0, 3.0, 0.0), slope: float = 0.05, length: float = 0.24,
                   width: float = 0.08, bed_radius: float = 0.01, seed: int = 0, water: bool = False,
                   d_over_dx: float = 4.0, dt: float | None = None, capacity: int | None = None,
                   force: str = "exchange", dtype=None) -> Bounce:
    """The stone released ``height`` [m] above the bed's top at the upstream end.

    Dry: ``dt`` is one DEM step (default a tenth of the critical step at the start's E). In
    water: ``dt`` is the fluid step (default 0.4 dx / 1 m/s), with DEM substeps for the
    stiffest contact; the box is ``length`` x ``width`` x 4 diameters, dx = diameter / d_over_dx.
    ``capacity``: sphere slots of the stone (default its sphere count; equal capacities let
    scenes of different shapes be stacked and vmapped). ``force``: the fluid force of
    ``coupling.Coupling`` in water."""
    from ..params import gravity_for_slope
    from ..stones import bed as bedmod
    from ..stones import contact as ct
    from ..stones import dem, library, neighbors, pad_shapes, rigid

    if shape not in library(1.0):
        raise ValueError(f"shape = {shape!r}: must be one of {sorted(library(1.0))}")
    dtype = dtype or jnp.result_type(float)
    bed = bedmod.rough_bed(length, width, radius=bed_radius, top_range=0.25 * bed_radius,
                           z_top=2 * bed_radius, seed=seed)
    clumps = pad_shapes([library(diameter)[shape]], capacity, rho_s=rho_s)
    reach = float(np.max(np.linalg.norm(np.asarray(clumps.centres[0]), axis=-1) + np.asarray(clumps.radii[0])))
    top = 2 * bed_radius
    r_max = float(np.max(np.asarray(clumps.radii)))
    x0 = np.array([[1.5 * diameter, width / 2, top + height + reach]])
    g = gravity_for_slope(slope)
    H = 4 * diameter + top if water else top + height + 6 * diameter
    dcfg = dem.DEMConfig(n_stones=1, capacity=clumps.capacity, lo=(0.0, 0.0, -bed_radius), hi=(length, width, H),
                         cell=1.01 * (max(2 * r_max, r_max + bed_radius) + 0.05 * bed_radius),
                         skin=0.05 * bed_radius,
                         law=law, max_neighbors=0, bed_neighbors=8, cell_capacity=8, impact_speed=1.5)
    table = neighbors.bed_table(dcfg.grid, bed.centres, bed.radii)
    contact = ct.contact_params(E=E, h=h, mu=mu, dtype=dtype)
    dp = dem.DEMParams(contact=contact, clumps=clumps, gravity=jnp.asarray(g, dtype), bed=table)
    body = rigid.init_body(x0, v=np.asarray([velocity]), omega=np.asarray([spin]), dtype=dtype)
    dcfg = dem.fit_config(dcfg, dp, body)
    if not water:
        dt = dt or 0.1 * float(dem.critical_time_step(dcfg, dp))
        st = dem.init_state(dcfg, dp, body)
        advance = dem.make_dem_step(dcfg)
        return Bounce(step=lambda s, p: advance(s, p, dt), state=st, params=dp, dt=dt, config=dcfg)

    from .. import coupling
    from ..config import Config
    from ..params import make_params
    from ..state import init_state
    from ..step import make_step
    dx = diameter / d_over_dx
    n = (round(length / dx), round(width / dx), round(H / dx))
    dcfg = dataclasses.replace(dcfg, hi=(n[0] * dx, n[1] * dx, n[2] * dx))
    wall = ("no_slip", "no_slip")
    cfg = Config(shape=n, boundaries=(wall, wall, wall), stones=dcfg,
                 coupling=coupling.Coupling(subcells=2, window=coupling.window_for(clumps, dx), force=force))
    dt = dt or 0.4 * dx / 1.0
    cfg = dataclasses.replace(cfg, stones=dataclasses.replace(cfg.stones, n_sub=dem.substeps_for(cfg.stones, dp, dt)))
    params = make_params(cfg, dx=dx, dt=dt, rho_s=rho_s, gravity=g, stones=dp, dtype=dtype)
    ds = dem.init_state(cfg.stones, dp, body)
    zc = (np.arange(n[2]) + 0.5) * dx
    xc = (np.arange(n[0]) + 0.5) * dx
    p = 1000.0 * (-g[2] * (n[2] * dx - zc)[None, None, :] + g[0] * (xc - n[0] * dx / 2)[:, None, None])
    state = init_state(cfg, params, pressure=np.broadcast_to(p, n), stones=ds)
    return Bounce(step=make_step(cfg), state=state, params=params, dt=dt, config=cfg)


def sweep(shapes, hs, **kw) -> Bounce:
    """Dry bouncing stones of every shape in ``shapes`` (library names) with every damping
    ratio in ``hs``, stacked along a leading batch axis (shape-major, B = len(shapes) x
    len(hs)) for ``jax.vmap(step)``: one config (the largest neighbour capacities of them
    all, every stone padded to the largest sphere count), one program."""
    import jax

    from ..stones import dem, library, neighbors

    if kw.get("water"):
        raise ValueError("sweep: dry scenes only (water=False)")
    capacity = max(library(1.0)[s].n_spheres for s in shapes)
    scenes = [bouncing_stone(s, h=float(h), capacity=capacity, **kw) for s in shapes for h in hs]
    base = scenes[0].config
    cfg = dataclasses.replace(base, cell=max(b.config.cell for b in scenes),
                              max_neighbors=max(b.config.max_neighbors for b in scenes),
                              cell_capacity=max(b.config.cell_capacity for b in scenes),
                              bed_neighbors=max(b.config.bed_neighbors for b in scenes))
    dt = min(b.dt for b in scenes)
    bed = scenes[0].params.bed
    table = neighbors.bed_table(cfg.grid, bed.centres, bed.radii)      # one bed table on the common grid
    params = [dataclasses.replace(b.params, bed=table) for b in scenes]
    for p, b in zip(params, scenes):
        cfg = dem.fit_config(cfg, p, b.state.body)
    states = [dem.init_state(cfg, p, b.state.body) for p, b in zip(params, scenes)]
    stack = lambda *xs: jax.numpy.stack(xs)
    state = jax.tree_util.tree_map(stack, *states)
    params = jax.tree_util.tree_map(stack, *params)
    advance = dem.make_dem_step(cfg)
    return Bounce(step=lambda s, p: advance(s, p, dt), state=state, params=params, dt=dt, config=cfg)
