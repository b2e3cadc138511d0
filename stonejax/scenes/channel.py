"""A reach of the paper's experimental channel (Fukuoka et al. 2005): slope 1:20, water over
a bed of fixed spheres of irregular radii whose tops vary within 0.02 m, air above, and
stones released near the upstream end (the paper's one-stone experiment, its Figures 11-12).

The reach is periodic along the flow (x) for the water, with free-slip side walls and a
free-slip lid over the air: uniform flow down a long channel, seen over a few metres. The
stones do not wrap around: the run ends when the first stone reaches the downstream end
(the DEM has no periodic images yet). Physics: (1)-(4) with the Smagorinsky model (3) and
van Driest damping, the VOF free surface (6), the bed and stones as solid fraction (5), (7),
the fluid force (10)-(11) and DEM contacts (12)-(15) with the bed, the walls and each other.

Depth. A periodic reach cannot be fed a discharge, so the scene takes the depth of uniform
flow for its discharge per unit width q = Q / W from the Manning-Strickler law,
U = k_St R^(2/3) S^(1/2) with k_St = 21.1 / k_s^(1/6) (k_s the bed spheres' mean diameter;
hydraulic radius R = h W / (W + 2 h)); the flow then develops under gravity from a velocity
profile of that mean. Assumptions (the paper gives neither number; they are scene inputs):
the channel width W = 1.0 m, hence q = 0.5 m^2/s, and the stone shape "No. 1" taken as the
library's "compact".
"""
from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np


def manning_depth(q: float, slope: float, k_s: float, width: float = math.inf, g: float = 9.81) -> float:
    """Depth [m] of uniform flow carrying ``q`` [m^2/s] down ``slope`` over roughness ``k_s``
    [m] (Manning-Strickler, k_St = 21.1 / k_s^(1/6) in m^(1/3)/s), solved for h by bisection."""
    for name, v in (("q", q), ("slope", slope), ("k_s", k_s), ("width", width)):
        if not (v > 0):
            raise ValueError(f"manning_depth: {name} = {v!r}: must be > 0")
    k_st = 21.1 / k_s ** (1 / 6)
    lo, hi = 1e-6, 100.0
    for _ in range(200):
        h = 0.5 * (lo + hi)
        r = h if math.isinf(width) else h * width / (width + 2 * h)
        if k_st * r ** (2 / 3) * math.sqrt(slope) * h < q:
            lo = h
        else:
            hi = h
    return 0.5 * (lo + hi)


@dataclasses.dataclass(frozen=True)
class Reach:
    """The scene: config, params, state, the fluid step dt [s], and what it was built from."""

    config: object
    params: object
    state: object
    dt: float
    depth: float
    bed_top: float
    info: dict


def channel_reach(*, length: float = 2.0, width: float = 0.3, dx: float = 0.02, slope: float = 1 / 20,
                  discharge: float = 0.5, channel_width: float = 1.0, bed_radius=(0.015, 0.025),
                  top_range: float = 0.02, air: float = 0.5, shapes=("compact",), diameters=(0.06,),
                  rho_s: float = 2650.0, release_x: float = 0.3, E: float = 5e7, h: float = 0.11,
                  mu: float = 0.5, law: str = "linear", subcells: int = 2, cfl: float = 0.3,
                  velocity: float | None = None, force: str = "volume", seed: int = 0, dtype=None) -> Reach:
    """The periodic reach (module docstring): ``length`` x ``width`` [m] of bed, water to the
    Manning depth of ``discharge`` / ``channel_width`` over it, ``air`` x depth of air above.
    One stone per entry of ``shapes`` / ``diameters`` (library names, nominal diameters [m]),
    released at rest just above the bed at ``release_x`` [m], spread across the width. E, h
    and mu: the contact law ``law`` (the paper's linear spring-dashpot by default, its Table
    1 h = 0.11). ``velocity``: the speed [m/s] that sizes dt = cfl dx / velocity (default twice
    the Manning mean velocity). ``force``: the fluid force of ``coupling.Coupling``; the
    volume integral (10)-(11) by default, since with the exchange force the stones hover over
    the bed on an excess squeeze (README, the paper's channel)."""
    from .. import coupling
    from ..config import Config
    from ..params import gravity_for_slope, make_params
    from ..state import init_state
    from ..stones import bed as bedmod
    from ..stones import contact as ct
    from ..stones import dem, library, neighbors, pad_shapes, rigid

    for name, v in (("length", length), ("width", width), ("dx", dx), ("discharge", discharge),
                    ("channel_width", channel_width), ("air", air), ("rho_s", rho_s), ("cfl", cfl)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"channel_reach: {name} = {v!r}: must be a number > 0")
    if not 0 < slope <= 1:
        raise ValueError(f"channel_reach: slope = {slope!r}: must be in (0, 1] (rise over run)")
    if len(shapes) != len(diameters) or not shapes:
        raise ValueError(f"channel_reach: shapes {list(shapes)} and diameters {list(diameters)} must pair up")
    dtype = dtype or jnp.result_type(float)
    r_lo, r_hi = (bed_radius, bed_radius) if np.isscalar(bed_radius) else bed_radius
    bed_base = r_hi + top_range                      # bed tops at most here
    k_s = r_lo + r_hi
    q = discharge / channel_width
    depth = manning_depth(q, slope, k_s, channel_width)
    u_mean = q / depth
    nx, ny = round(length / dx), round(width / dx)
    nz = math.ceil((bed_base + (1 + air) * depth) / dx)
    L, W, H = nx * dx, ny * dx, nz * dx
    bed = bedmod.rough_bed(L, W, radius=(r_lo, r_hi), top_range=top_range, z_top=bed_base, seed=seed)
    lib = library(1.0)
    for s in shapes:
        if s not in lib:
            raise ValueError(f"channel_reach: shape {s!r}: must be one of {sorted(lib)}")
    clumps = pad_shapes([library(float(d))[s] for s, d in zip(shapes, diameters)], rho_s=rho_s, dtype=dtype)
    n = len(shapes)
    reach = np.max(np.linalg.norm(np.asarray(clumps.centres), axis=-1) + np.asarray(clumps.radii), axis=-1)
    ys = (np.arange(n) + 0.5) * W / n
    x0 = np.stack([np.full(n, release_x), ys, bed_base + reach + 0.25 * dx], axis=-1)
    r_max = float(np.max(np.asarray(clumps.radii)))
    dcfg = dem.DEMConfig(n_stones=n, capacity=clumps.capacity, lo=(0.0, 0.0, 0.0), hi=(L, W, H),
                         cell=1.01 * (max(2 * r_max, r_max + r_hi) + 0.1 * dx), skin=0.1 * dx, law=law,
                         max_neighbors=8 if n > 1 else 0, bed_neighbors=8, cell_capacity=8,
                         impact_speed=2 * u_mean)
    table = neighbors.bed_table(dcfg.grid, jnp.asarray(bed.centres, dtype), jnp.asarray(bed.radii, dtype))
    g = gravity_for_slope(slope)
    dp = dem.DEMParams(contact=ct.contact_params(E=E, h=h, mu=mu, dtype=dtype), clumps=clumps,
                       gravity=jnp.asarray(g, dtype), bed=table)
    body = rigid.init_body(x0, dtype=dtype)
    dcfg = dem.fit_config(dcfg, dp, body)
    side = ("free_slip", "free_slip")
    cfg = Config(shape=(nx, ny, nz), boundaries=(("periodic", "periodic"), side, ("no_slip", "free_slip")),
                 free_surface=True, les=True, van_driest=True, stones=dcfg,
                 coupling=coupling.Coupling(subcells=subcells, window=coupling.window_for(clumps, dx), force=force))
    dt = cfl * dx / (velocity or 2.0 * u_mean)
    cfg = dataclasses.replace(cfg, stones=dataclasses.replace(cfg.stones, n_sub=dem.substeps_for(cfg.stones, dp, dt)))
    params = make_params(cfg, dx=dx, dt=dt, rho=1000.0, mu=1e-3, rho_g=1.2, mu_g=1.8e-5, rho_s=rho_s, gravity=g,
                         pressure_gradient=(1.2 * g[0], 0.0, 0.0), stones=dp, dtype=dtype)
    zc = (np.arange(nz) + 0.5) * dx
    surface = bed_base + depth
    f0 = np.broadcast_to(np.clip((surface - (zc - dx / 2)) / dx, 0.0, 1.0), cfg.shape)
    # a 1/7-power profile over the water from the lowest bed top, zero in the bed's solid
    # (x faces: the mean of the two cells' bed fraction) and in the air, scaled to carry q
    zeta = np.clip((zc - bed_base + top_range) / depth, 0.0, 1.0)
    prof = np.where(zc < surface, zeta ** (1 / 7), 0.0)
    a_bed = np.asarray(params.bed_fraction, float)
    u0 = prof[None, None, :] * (1.0 - 0.5 * (a_bed + np.roll(a_bed, 1, axis=0)))
    u0 = u0 * q / (np.sum(u0 * f0, axis=2).mean() * dx)
    rho_col = np.where(zc < surface, 1000.0, 1.2)
    p_col = np.cumsum((rho_col * -g[2] * dx)[::-1])[::-1] - 0.5 * rho_col * -g[2] * dx
    ds = dem.init_state(cfg.stones, dp, body)
    state = init_state(cfg, params, velocity=(u0, np.zeros(cfg.face_shape(1)), np.zeros(cfg.face_shape(2))),
                       pressure=np.broadcast_to(p_col, cfg.shape), liquid=f0, stones=ds)
    info = {"q": q, "u_mean": u_mean, "k_s": k_s, "froude": u_mean / math.sqrt(9.81 * depth), "cells": cfg.shape,
            "bed_spheres": int(bed.radii.shape[0])}
    return Reach(config=cfg, params=params, state=state, dt=dt, depth=depth, bed_top=bed_base, info=info)


def from_spec(spec: dict, dtype=None):
    """(config, params, state, run) of a checked channel scene file (``scenes.files.read``):
    ``run`` holds dt [s], steps (to ``[run] t_end``) and stop_x [m], the downstream position at
    which a stone ends the run."""
    c, b, s, k, r = spec["channel"], spec["bed"], spec["stones"], spec["contact"], spec["run"]
    if len(s["shapes"]) != len(s["diameters"]):
        raise ValueError(f"[stones] diameters = {s['diameters']}: must have one entry per shape "
                         f"({len(s['shapes'])} shapes)")
    if not b["radius_min"] <= b["radius_max"]:
        raise ValueError(f"[bed] radius_min = {b['radius_min']}: must be <= radius_max = {b['radius_max']}")
    if not s["release_x"] < c["length"]:
        raise ValueError(f"[stones] release_x = {s['release_x']}: must be < [channel] length = {c['length']}")
    reach = channel_reach(length=c["length"], width=c["width"], dx=c["dx"], slope=c["slope"],
                          discharge=c["discharge"], channel_width=c["channel_width"], air=c["air"],
                          bed_radius=(b["radius_min"], b["radius_max"]), top_range=b["top_range"], seed=b["seed"],
                          shapes=tuple(s["shapes"]), diameters=tuple(s["diameters"]), rho_s=s["density"],
                          release_x=s["release_x"], subcells=s["subcells"], law=k["law"], E=k["E"], h=k["h"],
                          mu=k["mu"], cfl=r["cfl"], dtype=dtype)
    run = {"dt": reach.dt, "steps": math.ceil(r["t_end"] / reach.dt - 1e-9),
           "stop_x": reach.config.shape[0] * float(reach.params.dx) - max(s["diameters"])}
    return reach.config, reach.params, reach.state, run
