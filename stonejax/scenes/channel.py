"""A reach of the paper's experimental channel (Fukuoka et al. 2005): slope 1:20, water over
a bed of fixed spheres of irregular radii whose tops vary within 0.02 m, air above, and
stones released near the upstream end (the paper's one-stone experiment, its Figures 11-12).

The reach is periodic along the flow (x), for the water and for the stones (a stone that
leaves downstream comes back upstream, with contacts across the seam), with free-slip side
walls and a free-slip lid over the air: uniform flow down a long channel, seen over a few
metres. The one-stone scene ends its run when the stone nears the downstream end, so that
its trajectory is one pass over the reach; ``cloud_reach`` keeps the stones circulating
at the paper's concentration; ``fed_channel`` is the whole channel instead, fed with water
through its upstream face and with stones at its upstream section, open downstream.
Physics: (1)-(4) with the Smagorinsky model (3) (no van Driest damping: a bed of spheres is
fully rough, ``fluid.les``), the VOF free surface (6), the bed and stones as solid fraction
(5), (7), the fluid force (10)-(11) and DEM contacts (12)-(15) with the bed, the walls and
each other.

Bed law. How the water meets the bed (``bed_law``): ``"resolved"``, the paper's, the bed's
spheres as solid fraction (5) that the merge holds at rest; its friction is the merge's at the
spheres' diffuse, one-cell surface and falls with the cell (README, Known limits). ``"log"``
(not in the paper): the water's bed is flat at the spheres' mean solid level (their solid
volume per unit floor area, ``bed_level``), its stress the fully rough log law of roughness
k_s on the first faces above it with the mixing-length eddy viscosity above
(``fluid.les``, Rough bed, Mixing length); the stones still meet the spheres themselves in
the DEM. Its default depth is the log law's normal depth (``log_law_depth``).

Depth. A periodic reach cannot be fed a discharge, so the scene takes the depth of uniform
flow for its discharge per unit width q = Q / W from the Manning-Strickler law,
U = k_St R^(2/3) S^(1/2) with k_St = 21.1 / k_s^(1/6) (k_s the bed spheres' mean diameter;
hydraulic radius R = h W / (W + 2 h)); the flow then develops under gravity from a velocity
profile of that mean. The resolved bed resists less than that law assumes, and its friction
falls with the cell (README, Known limits): ``depth`` takes the grid's own normal depth
instead, and ``spin_up`` develops the water before the stones are released. Under the log bed
law the depth is the log law's own. Assumptions (the paper gives neither number; they are scene inputs):
the channel width W = 1.0 m, hence q = 0.5 m^2/s, and the stone shape "No. 1" taken as the
library's "compact".
"""
from __future__ import annotations

import dataclasses
import math

import jax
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


BED_LAWS = ("resolved", "log")


def log_law_depth(q: float, slope: float, k_s: float, g: float = 9.81) -> float:
    """Depth h [m] over the log law's origin of uniform flow carrying ``q`` [m^2/s] down
    ``slope`` over a fully rough bed of roughness ``k_s`` [m]: q = (u* / kappa) h (ln(h /
    z0) - 1), u* = sqrt(g h sin t), z0 = k_s / 30 (the log law over the whole depth, Keulegan's
    ln(11 h / k_s)), solved by bisection."""
    from ..fluid.les import KARMAN
    for name, v in (("q", q), ("slope", slope), ("k_s", k_s)):
        if not (v > 0):
            raise ValueError(f"log_law_depth: {name} = {v!r}: must be > 0")
    s = math.sin(math.atan(slope))
    z0 = k_s / 30
    lo, hi = math.e * z0, 100.0
    for _ in range(200):
        h = 0.5 * (lo + hi)
        if math.sqrt(g * h * s) / KARMAN * h * (math.log(h / z0) - 1) < q:
            lo = h
        else:
            hi = h
    return 0.5 * (lo + hi)


def bed_level(bed, cells, dx: float, subcells: int = 2) -> float:
    """The bed's mean solid level [m]: the solid volume of its spheres (their union, by the
    solid fraction's sub-cells) per unit area of the floor, on a grid of ``cells`` (nx, ny)."""
    from .. import coupling
    from ..config import Config
    nz = math.ceil(float(np.max(np.asarray(bed.centres)[:, 2] + np.asarray(bed.radii))) / dx) + 1
    cfg = Config(shape=(cells[0], cells[1], nz), boundaries=(("periodic", "periodic"), ("free_slip", "free_slip"),
                                                              ("no_slip", "free_slip")))
    a = coupling.bed_fraction(cfg, coupling.Coupling(subcells=subcells), bed.centres, bed.radii, dx)
    return float(np.sum(np.minimum(np.asarray(a, float), 1.0), axis=2).mean() * dx)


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


def cells_along(extent: float, dx: float) -> int:
    """The cells of size ``dx`` [m] across ``extent`` [m] of a reach (the nearest count)."""
    return round(extent / dx)


def column_pressure(rho, g_z: float, dx: float) -> np.ndarray:
    """The hydrostatic pressure [Pa] at the cell centres of columns of density ``rho``
    [kg/m^3] along the last axis (z up, cells of ``dx`` [m]), zero at the top face, under
    gravity ``g_z`` [m/s^2] (> 0, downward)."""
    w = np.asarray(rho, float) * g_z * dx
    return np.cumsum(w[..., ::-1], axis=-1)[..., ::-1] - 0.5 * w


def channel_reach(*, length: float = 2.0, width: float = 0.3, dx: float = 0.02, slope: float = 1 / 20,
                  discharge: float = 0.5, channel_width: float = 1.0, bed_radius=(0.015, 0.025),
                  top_range: float = 0.02, air: float = 0.5, shapes=("compact",), diameters=(0.06,),
                  rho_s: float = 2650.0, release_x: float = 0.3, E: float = 5e7, h: float = 0.11,
                  mu: float = 0.5, law: str = "linear", subcells: int = 2, cfl: float = 0.3,
                  velocity: float | None = None, force: str = "balanced", seed: int = 0, stones=None,
                  capacities=(16, 12, 16), open_ends: bool = False, top: str = "lid", depth: float | None = None,
                  bed_law: str = "resolved", bed_roughness: float | None = None, dtype=None) -> Reach:
    """The periodic reach (module docstring): ``length`` x ``width`` [m] of bed, water to the
    Manning depth of ``discharge`` / ``channel_width`` over it, ``air`` x depth of air above.
    One stone per entry of ``shapes`` / ``diameters`` (library names, nominal diameters [m]),
    released at rest just above the bed at ``release_x`` [m] (one for all, or one per stone),
    spread across the width. E, h
    and mu: the contact law ``law`` (the paper's linear spring-dashpot by default, its Table
    1 h = 0.11). ``velocity``: the speed [m/s] that sizes dt = cfl dx / velocity (default twice
    the Manning mean velocity). ``force``: the fluid force of ``coupling.Coupling``; by
    default "balanced": the stones get the volume integral (10)-(11) (with the exchange force
    they hover over the bed on an excess squeeze) and the water loses only that (with the
    volume force alone it loses about twice as much at these cells and holds the stones back:
    README, the paper's channel). ``stones``: a callable
    ``(length, width, bed_top, depth, dtype) -> (clumps, x, q[, clumps_unmasked])`` placing other stones, at
    rest (``cloud_reach``); ``shapes``, ``diameters`` and ``release_x`` are then unused.
    ``capacities``: the DEM's list capacities (partners per sphere, bed partners per sphere,
    spheres per cell; ``dem.DEMConfig``), which a run cannot grow: a cloud that packs on the
    bed needs more than one stone. ``open_ends``: instead of a periodic reach, a channel fed
    through its upstream face x = 0 (the 1/7-power profile carrying q over the Manning depth,
    water below the surface and air above) and open at its downstream face (the outflow of
    ``boundaries``: zero-gradient velocity, the pressure following the water there); the
    stones meet a wall at x = 0 and leave downstream (``stone_cloud``, with ``stones.feed``).
    ``top``: the face
    over the air, ``"lid"`` (a free-slip wall) or ``"open"`` (the atmosphere: air free to enter
    and leave; the outflow of ``boundaries``).
    ``depth``: the water's depth over the bed's base [m] instead of the Manning depth (the
    model's own normal depth, where its bed resists the flow otherwise than the Manning
    estimate: README, the paper's channel). ``bed_law``: how the water meets the bed (module
    docstring, Bed law): ``"resolved"``, the bed's spheres as solid fraction (5), the paper's;
    or ``"log"``, the water over a flat bed at the spheres' mean solid level under the rough
    log law of roughness ``bed_roughness`` [m] (default k_s, the spheres' mean diameter) with
    the mixing-length eddy viscosity, and ``depth`` by default the log law's normal depth
    (``log_law_depth``); the stones meet the spheres either way."""
    from .. import coupling
    from ..config import Config
    from ..params import bed_wall_faces, gravity_for_slope, make_params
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
    if depth is not None and not (isinstance(depth, (int, float)) and math.isfinite(depth) and depth > 0):
        raise ValueError(f"channel_reach: depth = {depth!r}: must be None (the Manning depth) or a number > 0 [m]")
    if top not in ("lid", "open"):
        raise ValueError(f"channel_reach: top = {top!r}: must be 'lid' (a free-slip wall) or 'open' (the atmosphere)")
    if bed_law not in BED_LAWS:
        raise ValueError(f"channel_reach: bed_law = {bed_law!r}: must be one of {list(BED_LAWS)}")
    if bed_roughness is not None and bed_law != "log":
        raise ValueError(f"channel_reach: bed_roughness = {bed_roughness!r}: only with bed_law = 'log'")
    if bed_roughness is not None and not (isinstance(bed_roughness, (int, float)) and math.isfinite(bed_roughness)
                                          and bed_roughness > 0):
        raise ValueError(f"channel_reach: bed_roughness = {bed_roughness!r}: must be a number > 0 [m] (k_s)")
    if len(shapes) != len(diameters) or not shapes:
        raise ValueError(f"channel_reach: shapes {list(shapes)} and diameters {list(diameters)} must pair up")
    dtype = dtype or jnp.result_type(float)
    r_lo, r_hi = (bed_radius, bed_radius) if np.isscalar(bed_radius) else bed_radius
    bed_base = r_hi + top_range                      # bed tops at most here
    k_s = r_lo + r_hi
    q = discharge / channel_width
    nx, ny = cells_along(length, dx), cells_along(width, dx)
    L, W = nx * dx, ny * dx
    bed = bedmod.rough_bed(L, W, radius=(r_lo, r_hi), top_range=top_range, z_top=bed_base, seed=seed)
    level = None
    if bed_law == "log":
        roughness = k_s if bed_roughness is None else float(bed_roughness)
        level = bed_level(bed, (nx, ny), dx, subcells)
        if depth is None:
            depth = log_law_depth(q, slope, roughness) - (bed_base - level)
    depth = manning_depth(q, slope, k_s, channel_width) if depth is None else float(depth)
    u_mean = q / depth
    nz = math.ceil((bed_base + (1 + air) * depth) / dx)
    H = nz * dx
    if stones is None:
        lib = library(1.0)
        for s in shapes:
            if s not in lib:
                raise ValueError(f"channel_reach: shape {s!r}: must be one of {sorted(lib)}")
        clumps = pad_shapes([library(float(d))[s] for s, d in zip(shapes, diameters)], rho_s=rho_s, dtype=dtype)
        n = len(shapes)
        reach = np.max(np.linalg.norm(np.asarray(clumps.centres), axis=-1) + np.asarray(clumps.radii), axis=-1)
        ys = (np.arange(n) + 0.5) * W / n
        rx = np.broadcast_to(np.asarray(release_x, float), (n,))
        x0 = np.stack([rx, ys, bed_base + reach + 0.25 * dx], axis=-1)
        q0 = None
    else:
        placed = stones(L, W, bed_base, depth, dtype)
        clumps, x0, q0 = placed[:3]
        n = clumps.radii.shape[0]
    r_max = float(np.max(np.asarray(clumps.radii)))
    dcfg = dem.DEMConfig(n_stones=n, capacity=clumps.capacity, lo=(0.0, 0.0, 0.0), hi=(L, W, H),
                         cell=1.01 * (max(2 * r_max, r_max + r_hi) + 0.1 * dx), skin=0.1 * dx, law=law,
                         max_neighbors=capacities[0] if n > 1 else 0, bed_neighbors=capacities[1],
                         cell_capacity=capacities[2],
                         impact_speed=2 * u_mean, periodic=(not open_ends, False, False))
    table = neighbors.bed_table(dcfg.grid, jnp.asarray(bed.centres, dtype), jnp.asarray(bed.radii, dtype))
    g = gravity_for_slope(slope)
    dp = dem.DEMParams(contact=ct.contact_params(E=E, h=h, mu=mu, dtype=dtype), clumps=clumps,
                       gravity=jnp.asarray(g, dtype), bed=table)
    body = rigid.init_body(x0, q=q0, dtype=dtype)
    # fed stones start masked out: ``stones`` then returns the unmasked clumps fourth, which
    # set the window (the masked ones hold no sphere) and the substeps
    every = clumps if stones is None or len(placed) < 4 else placed[3]
    side = ("free_slip", "free_slip")
    along = ("inflow", "outflow") if open_ends else ("periodic", "periodic")
    up = "free_slip" if top == "lid" else "outflow"
    cfg = Config(shape=(nx, ny, nz), boundaries=(along, side, ("no_slip", up)),
                 free_surface=True, les=True, mixing_length=bed_law == "log", stones=dcfg,
                 coupling=coupling.Coupling(subcells=subcells, window=coupling.window_for(every, dx), force=force,
                                            window_groups=coupling.window_groups_for(every, dx)))
    dt = cfl * dx / (velocity or 2.0 * u_mean)
    # the substeps for every stone in play at once
    dp_all = dataclasses.replace(dp, clumps=every)
    cfg = dataclasses.replace(cfg, stones=dataclasses.replace(cfg.stones, n_sub=dem.substeps_for(cfg.stones, dp_all, dt)))
    # the list capacities fitted on the final DEM config (the fluid's walls, n_sub): the
    # start's lists below then reuse the fitting's compiled program
    cfg = dataclasses.replace(cfg, stones=dem.fit_config(cfg.stones, dp, body))
    zc = (np.arange(nz) + 0.5) * dx
    surface = bed_base + depth
    wet = np.clip((surface - (zc - dx / 2)) / dx, 0.0, 1.0)
    inlet = {"inflow": {"x-": 0.0}, "inflow_fraction": {"x-": np.broadcast_to(wet, (ny, nz))}} if open_ends else {}
    params = make_params(cfg, dx=dx, dt=dt, rho=1000.0, mu=1e-3, rho_g=1.2, mu_g=1.8e-5, rho_s=rho_s, gravity=g,
                         pressure_gradient=(1.2 * g[0], 0.0, 0.0), stones=dp, dtype=dtype, **inlet)
    if bed_law == "log":                 # the water's bed: flat at the spheres' mean solid level
        zlo = np.arange(nz) * dx
        flat = jnp.asarray(np.broadcast_to(np.clip((level - zlo) / dx, 0.0, 1.0), cfg.shape), params.dx.dtype)
        params = dataclasses.replace(params, bed_fraction=flat, bed_roughness=jnp.asarray(roughness, params.dx.dtype),
                                     bed_wall=bed_wall_faces(cfg, flat, roughness, dx, params.dx.dtype))
    f0 = np.broadcast_to(np.clip((surface - (zc - dx / 2)) / dx, 0.0, 1.0), cfg.shape)
    # a 1/7-power profile over the water from the lowest bed top, zero in the bed's solid
    # (x faces: the mean of the two cells' bed fraction) and in the air, scaled to carry q
    zeta = np.clip((zc - bed_base + top_range) / depth, 0.0, 1.0)
    prof = np.where(zc < surface, zeta ** (1 / 7), 0.0)
    a_bed = np.asarray(params.bed_fraction, float)
    if open_ends:                      # x faces 0..nx: the boundary faces take their one cell
        padded = np.concatenate([a_bed[:1], a_bed, a_bed[-1:]])
        u0 = prof[None, None, :] * (1.0 - 0.5 * (padded[1:] + padded[:-1]))
        u0 = u0 * q / (np.sum(u0[1:] * f0, axis=2).mean() * dx)
        params = dataclasses.replace(params, inflow={"x-": jnp.asarray(u0[0], params.dx.dtype)})
    else:
        u0 = prof[None, None, :] * (1.0 - 0.5 * (a_bed + np.roll(a_bed, 1, axis=0)))
        u0 = u0 * q / (np.sum(u0 * f0, axis=2).mean() * dx)
    rho_col = np.where(zc < surface, 1000.0, 1.2)
    p_col = column_pressure(rho_col, -g[2], dx)
    ds = dem.init_state(cfg.stones, dp, body)
    state = init_state(cfg, params, velocity=(u0, np.zeros(cfg.face_shape(1)), np.zeros(cfg.face_shape(2))),
                       pressure=np.broadcast_to(p_col, cfg.shape), liquid=f0, stones=ds)
    info = {"q": q, "u_mean": u_mean, "k_s": k_s, "froude": u_mean / math.sqrt(9.81 * depth), "cells": cfg.shape,
            "bed_spheres": int(bed.radii.shape[0]), "bed_law": bed_law}
    if level is not None:
        info.update(bed_level=level, bed_roughness=roughness)
    return Reach(config=cfg, params=params, state=state, dt=dt, depth=depth, bed_top=bed_base, info=info)


# The paper's cloud: 360 kg fed in 4 s, found at 1-2 % volume density in the flow; its
# grain-size distribution (30-120 mm, its Figure 9) is not given numerically: three classes
# of equal-volume diameter and mass fraction, an ASSUMPTION of this scene; four shapes of
# 8-9 spheres.
GRAIN_SIZES = ((0.045, 0.25), (0.075, 0.40), (0.105, 0.35))
CLOUD_SHAPES = ("compact", "disc", "blade", "rod")
CONCENTRATION = 0.015


SPIN_CHUNK = 100      # steps of the spin-up between host checks (error bits, progress)


def spin_up(reach: Reach, seconds: float, *, progress=None, devices: int = 1) -> Reach:
    """``reach`` with its water run for ``seconds`` [s] with every stone masked out (no solid
    fraction, no contacts), then the stones put back at rest at their initial poses: the
    stones released into a developed flow instead of the start's 1/7-power profile, which at
    the Manning depth takes several seconds to gather its speed (README, the paper's channel).
    The clock restarts at the release (the state's t and step are the start's), so that a
    scene's times count from it. ``progress(steps_done, steps_total, t)``, if given, is called
    on the host before the first step and after every ``SPIN_CHUNK`` steps (t [s] the water's
    time). ``devices``: the water's run with the grid in that many slabs along x
    (``stonejax.sharding``). Raises ValueError, naming the error bits, if the water's run sets
    any."""
    from ..errors import SimulationError
    from ..rollout import rollout
    from ..sharding import shard_grid
    from ..step import make_step

    if not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"spin_up: seconds = {seconds!r}: must be a number > 0 [s]")
    clumps = reach.params.stones.clumps
    hidden = dataclasses.replace(reach.params, stones=dataclasses.replace(
        reach.params.stones, clumps=dataclasses.replace(clumps, mask=jnp.zeros_like(clumps.mask))))
    n = math.ceil(seconds / reach.dt - 1e-9)
    start = reach.state
    bed = reach.params.bed_fraction
    bare = dataclasses.replace(start, a=jnp.zeros_like(start.a) if bed is None else jnp.minimum(bed, 1.0).astype(start.a.dtype))
    bare, hidden = shard_grid(bare, reach.config, devices), shard_grid(hidden, reach.config, devices)
    report = None if progress is None else (
        lambda w: progress(int(w.step) - int(start.step), n, float(w.t) - float(start.t)))
    if report is not None:
        report(start)
    try:                                         # one program for every chunk
        water = rollout(make_step(reach.config), bare, hidden, n, chunk=SPIN_CHUNK, callback=report)
    except SimulationError as e:
        raise ValueError(f"spin_up: the water's run of {seconds:g} s stopped: {e}") from None
    state = dataclasses.replace(water, stones=start.stones, force_return=start.force_return, a=start.a,
                                t=start.t, step=start.step)
    return dataclasses.replace(reach, state=state)


def feed_mass_per_area(feed_mass: float = 360.0, feed_time: float = 4.0, channel_width: float = 1.0,
                       stone_speed: float = 2.65) -> float:
    """Stone mass per bed area [kg/m^2] of a reach through which the paper's feed rate passed
    steadily at the stones' mean speed (2.65 m/s measured): 34 kg/m^2, 5.8 % of a 0.22 m
    depth (Manning's), 8.0 % of the log bed law's 0.160 m. The paper's feed is a 4 s pulse that
    spreads out as it travels, which is why it reports 1-2 % (``cloud_reach`` uses its
    concentration); this is the steady upper bound."""
    for name, v in (("feed_mass", feed_mass), ("feed_time", feed_time), ("channel_width", channel_width),
                    ("stone_speed", stone_speed)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"cloud: {name} = {v!r}: must be a number > 0")
    return feed_mass / feed_time / (channel_width * stone_speed)


def place_cloud(diameters, names, *, length: float, width: float, z_range, rho_s: float = 2650.0, seed: int = 0,
                gap: float = 0.0, attempts: int = 500, dtype=None):
    """(clumps, x, q): the stones of ``diameters`` / ``names`` at random non-overlapping poses
    (random orientations), largest first: every sphere at least ``gap`` [m] from every sphere
    of another stone (along x periodic over ``length``: the minimum image), from the side
    walls y = 0 and ``width``, and inside ``z_range`` (lo, hi) [m]. A stone that finds no free
    site in ``attempts`` draws is refused with the concentration that was asked for."""
    from ..stones import library, pad_shapes
    from ..stones.rigid import quat_rotate

    diameters = np.asarray(diameters, float)
    lib = {}
    shapes = []
    for d, s in zip(diameters, names):
        lib.setdefault(float(d), library(float(d)))
        shapes.append(lib[float(d)][str(s)])
    clumps = pad_shapes(shapes, rho_s=rho_s, dtype=dtype)
    centres, radii, mask = (np.asarray(a) for a in (clumps.centres, clumps.radii, clumps.mask))
    centres = centres.astype(float)
    rng = np.random.default_rng(seed)
    n = len(shapes)
    x, q = np.zeros((n, 3)), np.zeros((n, 4))
    placed_x, placed_r = np.zeros((0, 3)), np.zeros(0)
    lo, hi = z_range
    for k in np.argsort(-diameters, kind="stable"):
        c, r = centres[k][mask[k]], radii[k][mask[k]].astype(float)
        for _ in range(attempts):
            qk = rng.standard_normal(4)
            qk /= np.linalg.norm(qk)
            arm = np.asarray(quat_rotate(jnp.broadcast_to(jnp.asarray(qk), c.shape[:-1] + (4,)), jnp.asarray(c)))
            span_lo, span_hi = np.min(arm - r[:, None], axis=0), np.max(arm + r[:, None], axis=0)
            if np.any(span_hi[1:] - span_lo[1:] > np.array([width - 2 * gap, hi - lo])):
                continue
            p = np.array([rng.uniform(0.0, length), rng.uniform(gap - span_lo[1], width - gap - span_hi[1]),
                          rng.uniform(lo - span_lo[2], hi - span_hi[2])])
            sph = arm + p
            d = sph[:, None] - placed_x[None]
            d[..., 0] -= length * np.round(d[..., 0] / length)
            if not np.any(np.linalg.norm(d, axis=-1) < r[:, None] + placed_r[None] + gap):
                break
        else:
            vol = float(np.sum(np.asarray(clumps.volume)))
            raise ValueError(f"cloud: no free site for stone {k} (diameter {diameters[k]:.3g} m) after {attempts} "
                             f"draws: {n} stones of {vol:.3g} m^3 in {length * width * (hi - lo):.3g} m^3 of water; "
                             f"lower the stone mass or widen the reach")
        x[k], q[k] = p, qk
        placed_x, placed_r = np.concatenate([placed_x, sph]), np.concatenate([placed_r, r])
    return clumps, x, q


def cloud_reach(*, grain_sizes=GRAIN_SIZES, shapes=CLOUD_SHAPES, concentration: float = CONCENTRATION,
                mass_per_area: float | None = None, **reach) -> Reach:
    """The paper's cloud of stones on a periodic reach (``stone_cloud_reach``): stones of
    ``concentration`` (the volume of stones over the volume of water, averaged over the
    depth; the paper's 1-2 %), or ``mass_per_area`` [kg/m^2] when given, drawn from
    ``grain_sizes`` (rows of equal-volume diameter [m] and mass fraction) and ``shapes`` with
    the reach's seed, placed at rest at random in the water (``place_cloud``). ``reach``: the
    keywords of ``channel_reach``. ``info`` gains the stones' diameters, shape names and total
    mass."""
    from .. import coupling
    from ..stones.feed import stones_from_distribution

    if not (isinstance(concentration, (int, float)) and 0 < concentration < 1):
        raise ValueError(f"cloud: concentration = {concentration!r}: must be in (0, 1) (stone over water volume)")
    rho_s = reach.get("rho_s", 2650.0)
    seed = reach.get("seed", 0)
    drawn = {}

    def stones(L, W, bed_top, depth, dtype):
        per_area = mass_per_area or concentration * depth * rho_s
        d, names = stones_from_distribution(grain_sizes, per_area * L * W, shapes=shapes, rho_s=rho_s, seed=seed)
        drawn.update(diameters=d, names=names, per_area=per_area)
        dx = reach.get("dx", 0.02)
        clumps, x, q = place_cloud(d, names, length=L, width=W, z_range=(bed_top + 0.25 * dx, bed_top + depth),
                                   rho_s=rho_s, seed=seed, gap=0.1 * dx, dtype=dtype)
        order = coupling.reach_order(clumps)            # like stones side by side: the window groups
        drawn.update(diameters=d[order], names=names[order])
        return jax.tree_util.tree_map(lambda a: a[jnp.asarray(order)], clumps), x[order], q[order]

    reach.setdefault("capacities", (16, 12, 24))
    out = channel_reach(stones=stones, **reach)
    mass = float(np.sum(np.asarray(out.params.stones.clumps.mass)))
    info = {**out.info, "diameters": drawn["diameters"].tolist(), "shapes": drawn["names"].tolist(),
            "stone_mass": mass, "mass_per_area": drawn["per_area"]}
    return dataclasses.replace(out, info=info)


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
                          discharge=c["discharge"], channel_width=c["channel_width"], air=c["air"], top=c["top"],
                          depth=c["depth"] or None, bed_radius=(b["radius_min"], b["radius_max"]),
                          top_range=b["top_range"], bed_law=b["law"], bed_roughness=b["roughness"] or None, seed=b["seed"],
                          shapes=tuple(s["shapes"]), diameters=tuple(s["diameters"]), rho_s=s["density"],
                          release_x=s["release_x"], subcells=s["subcells"], force=s["force"], law=k["law"], E=k["E"], h=k["h"],
                          mu=k["mu"], cfl=r["cfl"], dtype=dtype)
    run = {"dt": reach.dt, "steps": math.ceil(r["t_end"] / reach.dt - 1e-9),
           "stop_x": reach.config.shape[0] * float(reach.params.dx) - max(s["diameters"])}
    return reach.config, reach.params, reach.state, run


def fed_channel(*, feed_mass: float = 360.0, feed_time: float = 4.0, feed_start: float = 0.0,
                grain_sizes=GRAIN_SIZES, shapes=CLOUD_SHAPES, feed_x=(0.1, 2.0), outlet_margin: float = 0.3,
                **reach):
    """The paper's channel with its feed (``stone_cloud``): water enters at x = 0 and leaves
    at the downstream end (``channel_reach(open_ends=True)``); ``feed_mass`` [kg] of stones
    drawn from ``grain_sizes`` and ``shapes`` enter in ``feed_time`` [s] from ``feed_start``
    at the upstream section, each at a random pose of the insertion region (x in ``feed_x``
    [m], across the width, in the water) moving at the water's mean velocity, where nothing
    is in the way (``stones.feed``); stones retire ``outlet_margin`` [m] before the end.
    The top is open by default (``top``): under a lid the air that the water drags
    downstream would have to return upstream over it, a jet over the whole channel that
    outruns the water (README, the paper's channel).
    Returns (reach, feed); every stone starts masked out, and ``feed.apply_coupled`` between
    chunks of steps puts them in play (``stonejax run`` does)."""
    from .. import coupling
    from ..stones.feed import feed_schedule, stones_from_distribution

    rho_s = reach.get("rho_s", 2650.0)
    seed = reach.get("seed", 0)
    for name, v in (("feed_mass", feed_mass), ("feed_time", feed_time), ("outlet_margin", outlet_margin)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"fed_channel: {name} = {v!r}: must be a number > 0")
    made = {}

    def stones(L, W, bed_top, depth, dtype):
        if not 0 <= feed_x[0] < feed_x[1] < L - outlet_margin:
            raise ValueError(f"fed_channel: feed_x = {list(feed_x)}: must be an interval in [0, {L - outlet_margin:.3g}) m "
                             f"(upstream of the outlet)")
        d, names = stones_from_distribution(grain_sizes, feed_mass, shapes=shapes, rho_s=rho_s, seed=seed)
        u_mean = reach.get("discharge", 0.5) / reach.get("channel_width", 1.0) / depth
        dx = reach.get("dx", 0.02)
        m = 0.5 * float(np.max(d))               # the full width, a stone's radius off the walls
        region = ((feed_x[0], feed_x[1]), (m, W - m), (bed_top + 0.1 * depth, bed_top + 0.7 * depth))
        clumps, feed = feed_schedule(d, names, rate=feed_mass / feed_time, region=region, velocity=(u_mean, 0.0, 0.0),
                                     t0=feed_start, outlet_x=L - outlet_margin, rho_s=rho_s, seed=seed, dtype=dtype)
        order = coupling.reach_order(clumps)            # like stones side by side: the window groups
        clumps, feed = feed.reordered(clumps, order)
        d, names = d[order], names[order]
        made.update(feed=feed, diameters=d, names=names, dx=dx)
        return feed.hidden(clumps), feed.x, feed.q, clumps

    out = channel_reach(stones=stones, open_ends=True, **{"capacities": (16, 12, 24), "top": "open", **reach})
    feed = made["feed"]
    info = {**out.info, "diameters": made["diameters"].tolist(), "shapes": made["names"].tolist(),
            "feed_mass": float(np.sum(np.asarray(feed.masks.any(axis=1)) * np.asarray(out.params.stones.clumps.mass)))}
    return dataclasses.replace(out, info=info), feed


def cloud_from_spec(spec: dict, dtype=None, progress=None, devices=1):
    """(config, params, state, run) of a checked cloud scene file (``scenes.files.read``):
    ``run`` holds dt [s], steps (to ``[run] t_end``), no stop_x (the stones circulate), and
    ``stats``: the time from which statistics records count
    (``[run] stats_start``, after the spin-up) and the bed top [m] that heights start from.
    ``[run] spin_up`` > 0: the water first runs that long without the stones (``spin_up``),
    and the run's times count from the stones' release; ``progress`` and ``devices`` are
    ``spin_up``'s."""
    c, b, s, k, cl, r = (spec[t] for t in ("channel", "bed", "stones", "contact", "cloud", "run"))
    if not b["radius_min"] <= b["radius_max"]:
        raise ValueError(f"[bed] radius_min = {b['radius_min']}: must be <= radius_max = {b['radius_max']}")
    if not r["stats_start"] < r["t_end"]:
        raise ValueError(f"[run] stats_start = {r['stats_start']}: must be < t_end = {r['t_end']} [s]")
    reach = cloud_reach(grain_sizes=[tuple(g) for g in cl["grain_sizes"]], shapes=tuple(s["shapes"]),
                        concentration=cl["concentration"], mass_per_area=cl["mass_per_area"] or None, length=c["length"], width=c["width"],
                        dx=c["dx"], slope=c["slope"], discharge=c["discharge"], channel_width=c["channel_width"],
                        air=c["air"], top=c["top"], depth=c["depth"] or None, bed_radius=(b["radius_min"], b["radius_max"]),
                        top_range=b["top_range"], bed_law=b["law"], bed_roughness=b["roughness"] or None,
                        seed=b["seed"], rho_s=s["density"], subcells=s["subcells"], force=s["force"], law=k["law"], E=k["E"],
                        h=k["h"], mu=k["mu"], cfl=r["cfl"], dtype=dtype)
    if r["spin_up"] > 0:
        reach = spin_up(reach, r["spin_up"], progress=progress, devices=devices)
    run = {"dt": reach.dt, "steps": math.ceil(r["t_end"] / reach.dt - 1e-9), "stop_x": None,
           "stats": {"start": r["stats_start"], "bed_top": reach.bed_top}}
    return reach.config, reach.params, reach.state, run


def fed_from_spec(spec: dict, dtype=None):
    """(config, params, state, run) of a checked fed-channel scene file (``stone_cloud``):
    ``run`` holds dt [s], steps (to ``[run] t_end``) and ``feed``, the ``stones.feed.Feed``
    that ``stonejax run`` applies between chunks of steps."""
    c, b, s, k, fd, r = (spec[t] for t in ("channel", "bed", "stones", "contact", "feed", "run"))
    if not b["radius_min"] <= b["radius_max"]:
        raise ValueError(f"[bed] radius_min = {b['radius_min']}: must be <= radius_max = {b['radius_max']}")
    if not fd["x_min"] < fd["x_max"]:
        raise ValueError(f"[feed] x_min = {fd['x_min']}: must be < x_max = {fd['x_max']} [m]")
    if not fd["x_max"] < c["length"] - fd["outlet_margin"]:
        raise ValueError(f"[feed] x_max = {fd['x_max']}: must be < [channel] length - outlet_margin = "
                         f"{c['length'] - fd['outlet_margin']:g} m")
    reach, feed = fed_channel(feed_mass=fd["mass"], feed_time=fd["time"], feed_start=fd["start"],
                              grain_sizes=[tuple(g) for g in fd["grain_sizes"]], shapes=tuple(s["shapes"]),
                              feed_x=(fd["x_min"], fd["x_max"]), outlet_margin=fd["outlet_margin"],
                              length=c["length"], width=c["width"], dx=c["dx"], slope=c["slope"],
                              discharge=c["discharge"], channel_width=c["channel_width"], air=c["air"], top=c["top"],
                              depth=c["depth"] or None, bed_radius=(b["radius_min"], b["radius_max"]),
                              top_range=b["top_range"], bed_law=b["law"], bed_roughness=b["roughness"] or None,
                              seed=b["seed"], rho_s=s["density"], subcells=s["subcells"], force=s["force"], law=k["law"], E=k["E"],
                              h=k["h"], mu=k["mu"], cfl=r["cfl"], dtype=dtype)
    run = {"dt": reach.dt, "steps": math.ceil(r["t_end"] / reach.dt - 1e-9), "stop_x": None, "feed": feed}
    return reach.config, reach.params, reach.state, run
