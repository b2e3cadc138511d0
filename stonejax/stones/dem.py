"""The DEM of the stones: contacts (12)-(15) and the motion (8)-(9), advanced in substeps of
the fluid step.

A DEM call advances the stones over one fluid step dt in ``n_sub`` substeps of
dt_dem = dt / n_sub (static, inside ``lax.scan``), each the velocity-Verlet splitting of
``rigid``:

    kick(dt_dem/2, F_old) . drift(dt_dem) . [rebuild lists if needed] . contacts . kick(dt_dem/2, F_new)

with F = F_c + F_ext, F_c the contact force (12) of ``contact`` at the drifted positions and
half-step velocities (as LAMMPS and LIGGGHTS do), F_ext a force held over the call (the fluid
force (10)-(11) of a coupled step; zero for a dry run). The contact force is evaluated once
per substep and kept in the state for the next first kick.

Contacts: sphere-sphere between different stones (neighbour lists of ``neighbors``), stone
spheres against the fixed spheres of a bed (``bed``) and against planar walls (``Wall``).
A scene pays only for what it has: one stone has no sphere-sphere search, no bed no bed
search, no wall no wall loop.

Time step. The stiffest contact and the lightest stone set the undamped contact frequency
omega (``contact.*.stiffest_frequency``: sqrt(k_n / m*) for the linear law, pi / t_c of a Hertz
impact at ``DEMConfig.impact_speed`` for Hertz-Mindlin), and the critical step of velocity
Verlet for a damped oscillator of damping ratio h is

    dt_crit = 2 (sqrt(1 + h^2) - h) / omega.

``critical_time_step`` computes it once per call; a substep above ``dt_fraction`` dt_crit sets
the DEM_DT error bit as soon as a stone is in contact (a free flight is exact at any step, so
a coupled stone far from everything keeps the fluid's step), and ``check_time_step`` refuses
it on the host before any compute of a dry run (``run``).
``substeps_for`` gives the substep count for a fluid step. The default fraction 0.1 gives about
16 substeps per contact; the paper's 1e-6 s is far below it for most of its contacts.
"""
from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import errors
from . import contact as ct
from . import neighbors as nb
from .rigid import Body, drift, drift_isotropic, kick, quat_rotate, sphere_positions
from .shapes import Clump


@dataclasses.dataclass(frozen=True)
class Wall:
    """A fixed plane {x : n.x = offset}; spheres live on the side n.x > offset.

    normal: unit normal into the domain (normalised here); offset [m]."""

    normal: tuple
    offset: float

    def __post_init__(self):
        n = np.asarray(self.normal, float)
        if n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) == 0:
            raise ValueError(f"Wall.normal = {self.normal!r}: must be a nonzero finite 3-vector")
        if not math.isfinite(float(self.offset)):
            raise ValueError(f"Wall.offset = {self.offset!r}: must be finite")
        object.__setattr__(self, "normal", tuple(float(v) for v in n / np.linalg.norm(n)))
        object.__setattr__(self, "offset", float(self.offset))


def box_walls(lo, hi, top: bool = False) -> tuple:
    """Floor and four side walls of the box [lo, hi] (and a lid when ``top``)."""
    walls = [Wall((0, 0, 1), lo[2]), Wall((1, 0, 0), lo[0]), Wall((-1, 0, 0), -hi[0]),
             Wall((0, 1, 0), lo[1]), Wall((0, -1, 0), -hi[1])]
    if top:
        walls.append(Wall((0, 0, -1), -hi[2]))
    return tuple(walls)


def _positive_int(name, v, low=1):
    if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= low):
        raise ValueError(f"DEMConfig.{name} = {v!r}: must be an integer >= {low}")


@dataclasses.dataclass(frozen=True)
class DEMConfig:
    """Static choices of the DEM (hashable; changing one recompiles).

    Fields [units]:
      n_stones, capacity: stones and sphere slots per stone (the shape of the padded arrays).
      law: 'linear' (the paper's (13)-(15)) or 'hertz' (Hertz-Mindlin), or a law module.
      walls: planar walls (``Wall``).  n_sub: substeps per call (per fluid step).
      dt_fraction: the largest allowed dt_dem / dt_crit [-].
      impact_speed: the largest relative impact speed expected, which sets the Hertz
        stiffness of the critical step [m/s].
      lo, hi, cell: the neighbour-search box [m] and the least cell side [m] (at least the
        largest r_i + r_j + skin); ``skin`` [m].
      max_neighbors, cell_capacity: partners per sphere and spheres per cell.
      bed_neighbors: bed partners per sphere (0: no bed).
      periodic: per axis, whether the box [lo, hi) is one period of a periodic domain there
        (contacts across it by the minimum image; positions are not wrapped, see
        ``stones.neighbors``).
    """

    n_stones: int
    capacity: int
    lo: tuple
    hi: tuple
    cell: float
    skin: float
    law: object = "hertz"
    walls: tuple = ()
    n_sub: int = 1
    dt_fraction: float = 0.1
    impact_speed: float = 1.0
    max_neighbors: int = 12
    cell_capacity: int = 8
    bed_neighbors: int = 0
    periodic: tuple = (False, False, False)

    def __post_init__(self):
        _positive_int("n_stones", self.n_stones)
        _positive_int("capacity", self.capacity)
        _positive_int("n_sub", self.n_sub)
        _positive_int("max_neighbors", self.max_neighbors, 0)
        _positive_int("cell_capacity", self.cell_capacity)
        _positive_int("bed_neighbors", self.bed_neighbors, 0)
        object.__setattr__(self, "law", ct.get_law(self.law))
        for name in ("dt_fraction", "impact_speed", "skin"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"DEMConfig.{name} = {v!r}: must be > 0")
        walls = tuple(self.walls)
        if not all(isinstance(w, Wall) for w in walls):
            raise ValueError(f"DEMConfig.walls = {walls!r}: must be a sequence of Wall")
        object.__setattr__(self, "walls", walls)
        per = tuple(self.periodic)
        if len(per) != 3 or not all(isinstance(p, (bool, np.bool_)) for p in per):
            raise ValueError(f"DEMConfig.periodic = {self.periodic!r}: must be three booleans (x, y, z)")
        object.__setattr__(self, "periodic", tuple(bool(p) for p in per))
        object.__setattr__(self, "grid", nb.cell_grid(self.lo, self.hi, self.cell, self.periodic))

    @property
    def n_spheres(self) -> int:
        return self.n_stones * self.capacity

    @property
    def pairs(self) -> bool:
        """Whether sphere-sphere contacts between stones are searched (more than one stone)."""
        return self.n_stones > 1 and self.max_neighbors > 0

    def grown(self, factor: float = 1.5) -> DEMConfig:
        """The same config with every list capacity raised by ``factor`` (after an overflow)."""
        g = lambda k: max(k + 1, math.ceil(k * factor))
        return dataclasses.replace(self, max_neighbors=g(self.max_neighbors), cell_capacity=g(self.cell_capacity),
                                   bed_neighbors=g(self.bed_neighbors) if self.bed_neighbors else 0)


class DEMParams(eqx.Module):
    """Dynamic DEM data (arrays): contact parameters, the stones' shapes and masses, gravity
    [m/s^2] and the bed (``neighbors.BedTable`` or None)."""

    contact: ct.ContactParams
    clumps: Clump
    gravity: jax.Array
    bed: nb.BedTable | None = None


class DEMState(eqx.Module):
    """body: the stones (``rigid.Body``, leading axis n_stones); force, torque: the contact
    force (12) and torque about the centre of gravity at the current configuration [N],
    [N m]; nbr: the neighbour lists and springs; t [s]; step: DEM substeps taken; errors: the
    bitmask of ``stonejax.errors``; error_step: the first substep with an error (-1: none);
    dt_crit: the critical step of the last call [s]."""

    body: Body
    force: jax.Array
    torque: jax.Array
    nbr: nb.NeighborList
    t: jax.Array
    step: jax.Array
    errors: jax.Array
    error_step: jax.Array
    dt_crit: jax.Array


# ----------------------------------------------------------------------------------------
# Spheres of the stones
# ----------------------------------------------------------------------------------------

class Spheres(eqx.Module):
    """The stones' spheres, flattened to N = n_stones * capacity rows."""

    x: jax.Array      # (N, 3) positions [m]
    v: jax.Array      # (N, 3) velocities of the centres [m/s]
    w: jax.Array      # (N, 3) the stone's angular velocity, world frame [rad/s]
    r: jax.Array      # (N,) radii [m]
    m: jax.Array      # (N,) the stone's mass [kg]
    stone: jax.Array  # (N,) stone id
    valid: jax.Array  # (N,) bool


def spheres_of(body: Body, clumps: Clump) -> Spheres:
    n, s = clumps.radii.shape
    x = sphere_positions(body, clumps.centres)
    w = quat_rotate(body.q, body.omega)
    v = body.v[:, None, :] + jnp.cross(w[:, None, :], x - body.x[:, None, :])
    flat = lambda a: a.reshape((n * s,) + a.shape[2:])
    return Spheres(x=flat(x), v=flat(v), w=flat(jnp.broadcast_to(w[:, None, :], (n, s, 3))), r=flat(clumps.radii),
                   m=flat(jnp.broadcast_to(clumps.mass[:, None], (n, s))),
                   stone=jnp.repeat(jnp.arange(n, dtype=jnp.int32), s), valid=flat(clumps.mask))


# ----------------------------------------------------------------------------------------
# Contact forces
# ----------------------------------------------------------------------------------------

def _comps(a):
    """(N, 3) -> a 3-tuple of (N,) arrays."""
    return tuple(a[:, i] for i in range(3))


def _contacts(law, mat, sp, xj, vj, wj, rj, mj, valid_j, xi, dt, period=(None, None, None)):
    """Forces of the contacts in the slots (N, K) of each sphere; partner data given per
    slot (vectors as 3-tuples of (N, K) arrays; ``vj``/``wj`` None for fixed partners);
    ``period``: the periodic axes' periods [m] (separations by the minimum image).

    Returns (force, torque about the sphere centre) as 3-tuples of (N,) arrays, and the new
    springs (3, N, K)."""
    col = lambda t: tuple(c[:, None] for c in t)
    x_i, v_i, w_i = col(sp["x"]), col(sp["v"]), col(sp["w"])
    r_i, m_i = sp["r"][:, None], sp["m"][:, None]
    d = nb.minimum_image(tuple(xj[a] - x_i[a] for a in range(3)), period)
    d2 = ct.dot(d, d)
    good = valid_j & (d2 > 0)
    dist = jnp.sqrt(jnp.where(good, d2, 1.0))
    n = tuple(c / dist for c in d)
    delta = r_i + rj - dist
    active = good & (delta > 0)
    a_i = r_i - 0.5 * delta
    arm = tuple(a_i * c for c in n)
    spin = ct.cross(w_i, arm)
    v = tuple(v_i[a] + spin[a] for a in range(3))
    if vj is not None:  # a moving partner: its contact point at -a_j n from its centre
        a_j = rj - 0.5 * delta
        spin_j = ct.cross(wj, tuple(-a_j * c for c in n))
        v = tuple(v[a] - (vj[a] + spin_j[a]) for a in range(3))
    r_eff = r_i * rj / (r_i + rj)
    m_eff = m_i * mj / (m_i + mj) if mj is not None else jnp.broadcast_to(m_i, delta.shape)
    f, xi = ct.pair_force_soa(law, mat, delta, n, v, tuple(xi), r_eff, m_eff, dt, active)
    torque = ct.cross(arm, f)
    return tuple(jnp.sum(c, axis=1) for c in f), tuple(jnp.sum(c, axis=1) for c in torque), jnp.stack(xi)


def sphere_forces(config: DEMConfig, params: DEMParams, sp: Spheres, nbr: nb.NeighborList, dt):
    """Contact force and torque (about its centre) on every sphere, (N, 3) each, and the new
    springs (each advanced by the tangential motion over ``dt``; dt = 0 leaves them)."""
    law = config.law
    p = params.contact
    n = sp.x.shape[0]
    soa = {"x": _comps(sp.x), "v": _comps(sp.v), "w": _comps(sp.w), "r": sp.r, "m": sp.m}
    zero = jnp.zeros(n, sp.x.dtype)
    f, t = (zero, zero, zero), (zero, zero, zero)
    add = lambda a, b: tuple(a[i] + b[i] for i in range(3))
    xi, bed_xi, wall_xi = nbr.xi, nbr.bed_xi, nbr.wall_xi
    if config.pairs:
        j = nbr.idx
        ok = j < n
        jj = jnp.where(ok, j, 0)
        gather = lambda t: tuple(c[jj] for c in t)
        fi, ti, xi = _contacts(law, ct.stone_material(p), soa, gather(soa["x"]), gather(soa["v"]), gather(soa["w"]),
                               sp.r[jj], sp.m[jj], ok, nbr.xi, dt, config.grid.period)
        f, t = add(f, fi), add(t, ti)
    if params.bed is not None and config.bed_neighbors > 0:
        bed = params.bed
        j = nbr.bed_idx
        ok = j < bed.radii.shape[0]
        jj = jnp.where(ok, j, 0)
        xb = tuple(bed.centres[:, a][jj] for a in range(3))
        fi, ti, bed_xi = _contacts(law, ct.stone_material(p), soa, xb, None, None, bed.radii[jj], None, ok,
                                   nbr.bed_xi, dt, config.grid.period)
        f, t = add(f, fi), add(t, ti)
    if config.walls:
        # one pass per wall over all spheres (W is small and static): (N,) arrays only, sums
        # without reductions; the wall touches a sphere along n = -normal
        mat = ct.wall_material(p)
        r_i, m_i = sp.r, sp.m
        new_xi = []
        for k, wall in enumerate(config.walls):
            nw = tuple(-c for c in wall.normal)
            dist = -ct.dot(soa["x"], nw) - wall.offset
            delta = r_i - dist
            active = sp.valid & (delta > 0)
            a_i = r_i - 0.5 * delta
            arm = tuple(a_i * c for c in nw)
            spin = ct.cross(soa["w"], arm)
            v = tuple(soa["v"][a] + spin[a] for a in range(3))
            n_w = tuple(jnp.full_like(delta, c) for c in nw)
            fw, wxi = ct.pair_force_soa(law, mat, delta, n_w, v, tuple(nbr.wall_xi[:, :, k]), r_i, m_i, dt, active)
            f, t = add(f, fw), add(t, ct.cross(arm, fw))
            new_xi.append(jnp.stack(wxi))
        # stacked wall by wall, then moved to the stored (3, N, W): stacked along W directly, the
        # loop that wrote the springs took a fifth of the sphere box's substep under XLA's older
        # CPU emitters (4.0 against 3.1 ms a substep; README, Benchmarks)
        wall_xi = jnp.moveaxis(jnp.stack(new_xi), 0, -1)
    mask = sp.valid[:, None]
    nbr = dataclasses.replace(nbr, xi=xi, bed_xi=bed_xi, wall_xi=wall_xi)
    return jnp.where(mask, jnp.stack(f, -1), 0.0), jnp.where(mask, jnp.stack(t, -1), 0.0), nbr


def _per_stone(body: Body, sp: Spheres, f, t):
    """(12): the sphere forces f and torques t (about the sphere centres), (N, 3), summed per
    stone into its force and its torque about the centre of gravity."""
    n = body.x.shape[0]
    fs = f.reshape(n, -1, 3)
    arm = sp.x.reshape(n, -1, 3) - body.x[:, None, :]
    return jnp.sum(fs, axis=1), jnp.sum(jnp.cross(arm, fs) + t.reshape(n, -1, 3), axis=1)


def stone_forces(config: DEMConfig, params: DEMParams, body: Body, nbr: nb.NeighborList, dt):
    """(12): contact force and torque about the centre of gravity per stone, new lists."""
    sp = spheres_of(body, params.clumps)
    f, t, nbr = sphere_forces(config, params, sp, nbr, dt)
    return (*_per_stone(body, sp, f, t), nbr)


# ----------------------------------------------------------------------------------------
# Time step
# ----------------------------------------------------------------------------------------

def critical_time_step(config: DEMConfig, params: DEMParams):
    """dt_crit = 2 (sqrt(1 + h^2) - h) / omega_max of the stiffest contact and lightest stone
    [s] (module docstring): stone-stone with R* = r_max / 2 and m* = M_min / 2, stone-bed and
    stone-wall with m* = M_min, whichever are present."""
    law, p, c = config.law, params.contact, params.clumps
    r_max = jnp.max(jnp.where(c.mask, c.radii, 0.0))
    m_min = jnp.min(c.mass)
    omegas = []
    if config.pairs:
        omegas.append(law.stiffest_frequency(0.5 * r_max, 0.5 * m_min, ct.stone_material(p), config.impact_speed))
    if params.bed is not None and config.bed_neighbors > 0:
        rb = jnp.max(params.bed.radii)
        omegas.append(law.stiffest_frequency(r_max * rb / (r_max + rb), m_min, ct.stone_material(p),
                                             config.impact_speed))
    if config.walls:
        omegas.append(law.stiffest_frequency(r_max, m_min, ct.wall_material(p), config.impact_speed))
    if not omegas:
        return jnp.asarray(jnp.inf, c.radii.dtype)
    omega = jnp.max(jnp.stack(omegas))
    return 2.0 * (jnp.sqrt(1.0 + p.h ** 2) - p.h) / omega


def substeps_for(config: DEMConfig, params: DEMParams, dt: float) -> int:
    """The least n_sub with dt / n_sub <= dt_fraction dt_crit (host)."""
    crit = float(critical_time_step(config, params))
    return max(1, math.ceil(float(dt) / (config.dt_fraction * crit) * (1 - 1e-12)))


def check_time_step(config: DEMConfig, params: DEMParams, dt) -> None:
    """Refuse (ValueError) a DEM substep dt / n_sub above dt_fraction dt_crit."""
    crit = float(critical_time_step(config, params))
    sub = float(dt) / config.n_sub
    if not (math.isfinite(sub) and sub > 0):
        raise ValueError(f"dt = {dt!r}: the step must be > 0 s")
    if sub > config.dt_fraction * crit:
        need = substeps_for(config, params, dt)
        raise ValueError(f"DEM substep dt / n_sub = {sub:.4g} s is above DEMConfig.dt_fraction x dt_crit = "
                         f"{config.dt_fraction:g} x {crit:.4g} s = {config.dt_fraction * crit:.4g} s (stiffest "
                         f"contact, lightest stone); set DEMConfig.n_sub >= {need} or lower E")


# ----------------------------------------------------------------------------------------
# State and step
# ----------------------------------------------------------------------------------------

def _relist(config, params, sp, nbr):
    return nb.build(config.grid, sp.x, sp.r, sp.stone, sp.valid, config.skin, nbr,
                    cell_capacity=config.cell_capacity, k=config.max_neighbors if config.pairs else 0,
                    kb=config.bed_neighbors if params.bed is not None else 0, bed=params.bed)


def fresh_list(config: DEMConfig, params: DEMParams, body: Body, old: nb.NeighborList | None = None):
    """Neighbour lists built at the stones' configuration; the springs of ``old`` (of any
    capacity) are carried over by partner id."""
    sp = spheres_of(body, params.clumps)
    if old is None:
        n_bed = 0 if params.bed is None else params.bed.radii.shape[0]
        old = nb.empty_list(config.n_spheres, 0, 0, len(config.walls), n_bed, sp.x.dtype)
    return _relist(config, params, sp, dataclasses.replace(old, overflow=jnp.asarray(False)))


_fresh_list_jit = jax.jit(fresh_list, static_argnums=0)
_stone_forces_jit = jax.jit(stone_forces, static_argnums=0)


def fit_config(config: DEMConfig, params: DEMParams, body: Body, factor: float = 1.5, max_tries: int = 12):
    """``config`` with its list capacities grown (by ``factor`` each try) until the lists of
    this configuration fit; returned unchanged when they already do."""
    build = _fresh_list_jit
    for _ in range(max_tries):
        if not bool(build(config, params, body).overflow):
            return config
        config = config.grown(factor)
    raise ValueError(f"neighbour lists still overflow at max_neighbors = {config.max_neighbors}, cell_capacity = "
                     f"{config.cell_capacity}: stones pile into one cell? check positions and DEMConfig.cell")


def init_state(config: DEMConfig, params: DEMParams, body: Body, *, check_overlap: bool = True,
               tolerance: float | None = None) -> DEMState:
    """The DEM state at rest of its springs: lists built, contact force evaluated.

    Refuses (ValueError) stones that overlap each other, the bed or a wall by more than
    ``tolerance`` [m] at the start (default 1e-9 of the smallest sphere radius: round-off),
    naming the pair and the overlap. A settled pile restarts with ``check_overlap=False``."""
    ct.check_contact_params(params.contact)
    n, s = params.clumps.radii.shape
    if (n, s) != (config.n_stones, config.capacity):
        raise ValueError(f"params.clumps has {n} stones of {s} sphere slots; DEMConfig says n_stones = "
                         f"{config.n_stones}, capacity = {config.capacity}")
    if body.x.shape != (n, 3):
        raise ValueError(f"body.x.shape = {body.x.shape}: must be ({n}, 3), one row per stone")
    reach = 2 * float(jnp.max(params.clumps.radii)) + config.skin
    if params.bed is not None:
        reach = max(reach, float(jnp.max(params.clumps.radii) + jnp.max(params.bed.radii)) + config.skin)
    if (config.pairs or params.bed is not None) and config.grid.cell < reach * (1 - 1e-12):
        raise ValueError(f"DEMConfig.cell = {config.cell!r} m: must be at least the largest interaction distance "
                         f"r_i + r_j + skin = {reach:.4g} m")
    if (params.bed is None) != (config.bed_neighbors == 0):
        raise ValueError(f"DEMConfig.bed_neighbors = {config.bed_neighbors} but params.bed is "
                         f"{'absent' if params.bed is None else 'given'}: set both or neither")
    nbr = _fresh_list_jit(config, params, body)
    if bool(nbr.overflow):
        raise ValueError(f"neighbour capacity too small at the start (DEMConfig.max_neighbors = "
                         f"{config.max_neighbors}, cell_capacity = {config.cell_capacity}, bed_neighbors = "
                         f"{config.bed_neighbors}); raise them, or size them with dem.fit_config")
    touching = True
    if check_overlap:
        r_min = float(jnp.min(jnp.where(params.clumps.mask, params.clumps.radii, jnp.inf)))
        tolerance = 1e-9 * r_min if tolerance is None else tolerance
        # no sphere within 1e-5 r_min of another, the bed or a wall (far above the round-off
        # of the overlap in float32): every contact force is exactly zero, and the force
        # program need not be compiled for the scene
        touching = _check_overlaps(config, params, body, nbr, tolerance) > -1e-5 * r_min
    if touching:
        f, t, _ = _stone_forces_jit(config, params, body, nbr, 0.0)  # springs stay at rest
    else:
        f, t = jnp.zeros_like(body.x), jnp.zeros_like(body.x)
    dtype = body.x.dtype
    return DEMState(body=body, force=f, torque=t, nbr=nbr, t=jnp.zeros((), dtype), step=jnp.zeros((), jnp.int32),
                    errors=jnp.zeros((), jnp.int32), error_step=jnp.int32(-1),
                    dt_crit=critical_time_step(config, params))


def _check_overlaps(config, params, body, nbr, tolerance) -> float:
    """Refuse overlaps above ``tolerance`` [m]; return the largest overlap of the listed
    contacts [m] (negative: the smallest gap; -inf when nothing is listed)."""
    largest = -np.inf
    sp = spheres_of(body, params.clumps)
    x, r, stone, valid = (np.asarray(a) for a in (sp.x, sp.r, sp.stone, sp.valid))
    s = config.capacity
    if config.pairs:
        i, j, ov = _listed_overlaps(np.asarray(nbr.idx), x, r, x, r, config.grid.period)
        largest = max(largest, ov.max(initial=-np.inf))
        if ov.size and ov.max() > tolerance:
            a = int(np.argmax(ov))
            raise ValueError(f"stones {stone[i[a]]} and {stone[j[a]]} overlap at the start by {ov[a]:.4g} m "
                             f"(spheres {i[a] % s} and {j[a] % s}); move them apart")
    if params.bed is not None and config.bed_neighbors:
        bc, br = np.asarray(params.bed.centres), np.asarray(params.bed.radii)
        i, j, ov = _listed_overlaps(np.asarray(nbr.bed_idx), x, r, bc, br, config.grid.period)
        largest = max(largest, ov.max(initial=-np.inf))
        if ov.size and ov.max() > tolerance:
            a = int(np.argmax(ov))
            raise ValueError(f"stone {stone[i[a]]} overlaps bed sphere {j[a]} at the start by {ov[a]:.4g} m; "
                             f"raise it above the bed")
    for w_id, w in enumerate(config.walls):
        ov = np.where(valid, r - (x @ np.asarray(w.normal) - w.offset), -np.inf)
        largest = max(largest, ov.max())
        if ov.max() > tolerance:
            a = int(np.argmax(ov))
            raise ValueError(f"stone {stone[a]} overlaps wall {w_id} (normal {w.normal}, offset {w.offset}) at the "
                             f"start by {ov[a]:.4g} m; move it inside the domain")
    return float(largest)


def _listed_overlaps(idx, x, r, xo, ro, period):
    """The overlaps [m] of the spheres (x, r) with the listed others (xo, ro): the rows i and
    entries j of the list ``idx`` below its padding value ``len(ro)``, and r_i + r_j - |x_j - x_i|."""
    i, k = np.nonzero(idx < ro.shape[0])
    j = idx[i, k]
    return i, j, r[i] + ro[j] - np.linalg.norm(_folded(xo[j] - x[i], period), axis=1)


def _folded(d, period):
    """Host ``neighbors.minimum_image`` of (..., 3) separations."""
    d = np.array(d, float)
    for a, p in enumerate(period):
        if p is not None:
            d[..., a] -= p * np.round(d[..., a] / p)
    return d


def _set_error(state: DEMState, bits) -> DEMState:
    """``state`` with ``bits`` added, and its step recorded where they are the first."""
    first = (state.errors == 0) & (bits != 0)
    return dataclasses.replace(state, errors=state.errors | bits,
                               error_step=jnp.where(first, state.step, state.error_step))


def make_dem_step(config: DEMConfig):
    """``advance(state, params, dt, force=None, torque=None) -> state``: ``n_sub`` substeps of
    dt / n_sub with an external force and torque per stone (world frame, [N], [N m]) held."""
    skin = config.skin

    def substep(params, h, ext_f, ext_t, state: DEMState) -> DEMState:
        c = params.clumps
        body = kick(state.body, state.force + ext_f, state.torque + ext_t, c.inertia, c.mass, 0.5 * h,
                    params.gravity)
        # a stone of one sphere has equal moments: its free rotation is one exact turn
        body = drift_isotropic(body, h) if config.capacity == 1 else drift(body, c.inertia, h)
        sp = spheres_of(body, c)
        nbr = jax.lax.cond(nb.needs_rebuild(state.nbr, sp.x, sp.valid, skin),
                           lambda lst: _relist(config, params, sp, lst), lambda lst: lst, state.nbr)
        f, t, nbr = sphere_forces(config, params, sp, nbr, h)
        force, torque = _per_stone(body, sp, f, t)
        body = kick(body, force + ext_f, torque + ext_t, c.inertia, c.mass, 0.5 * h, params.gravity)
        bits = jnp.where(nbr.overflow, errors.NEIGHBOR_OVERFLOW, 0)
        # the step limit is the contact spring's: a free flight is exact at any step
        touching = jnp.any(force != 0)
        bits = bits | jnp.where(touching & (h > config.dt_fraction * state.dt_crit), errors.DEM_DT, 0)
        bits = bits | jnp.where(jnp.all(jnp.isfinite(body.x)) & jnp.all(jnp.isfinite(body.v)), 0, errors.NAN)
        state = dataclasses.replace(state, body=body, force=force, torque=torque, nbr=nbr, t=state.t + h,
                                    step=state.step + 1)
        return _set_error(state, bits)

    def advance(state: DEMState, params: DEMParams, dt, force=None, torque=None) -> DEMState:
        n = config.n_stones
        dtype = state.body.x.dtype
        ext_f = jnp.zeros((n, 3), dtype) if force is None else force
        ext_t = jnp.zeros((n, 3), dtype) if torque is None else torque
        h = jnp.asarray(dt, dtype) / config.n_sub
        state = dataclasses.replace(state, dt_crit=critical_time_step(config, params))
        with jax.named_scope("dem"):
            state, _ = jax.lax.scan(lambda s, _: (substep(params, h, ext_f, ext_t, s), None), state, None,
                                    length=config.n_sub)
        return state

    return advance


# ----------------------------------------------------------------------------------------
# Host driver: chunks, error checks, reallocation on overflow
# ----------------------------------------------------------------------------------------

@eqx.filter_jit
def _chunk(config, state, params, dt, n_calls):
    advance = make_dem_step(config)

    def body(s, _):
        return advance(s, params, dt), None

    return jax.lax.scan(body, state, None, length=n_calls)[0]


MAX_REGROW = 8          # enlargements of the lists a run may make after overflows


def regrow(config: DEMConfig, params: DEMParams, state: DEMState, factor: float = 1.5):
    """A larger config and the state re-listed in it (springs carried by partner id)."""
    new = config.grown(factor)
    nbr = _fresh_list_jit(new, params, state.body, state.nbr)
    return new, dataclasses.replace(state, nbr=nbr)


def run(config: DEMConfig, state: DEMState, params: DEMParams, dt, n_calls: int, *, chunk: int = 100,
        callback=None, max_regrow: int = MAX_REGROW):
    """Advance ``n_calls`` calls of ``n_sub`` substeps each in jitted chunks, checking the
    error bits after every chunk. On a neighbour overflow the capacities grow, the chunk's
    starting state is re-listed and the chunk is rerun. Returns (config, state): the config
    that was last used (larger after a reallocation). Raises ``SimulationError`` on any other
    error bit."""
    check_time_step(config, params, dt)
    if n_calls < 0 or chunk < 1:
        raise ValueError(f"n_calls = {n_calls}, chunk = {chunk}: need n_calls >= 0 and chunk >= 1")
    done, grown = 0, 0
    while done < n_calls:
        k = min(chunk, n_calls - done)
        new = _chunk(config, state, params, jnp.asarray(dt, state.body.x.dtype), k)
        bits = int(new.errors)
        if bits & errors.NEIGHBOR_OVERFLOW and not (bits & ~errors.NEIGHBOR_OVERFLOW):
            if grown >= max_regrow:
                raise errors.SimulationError(bits, int(new.error_step), float(dt), last_good_state=state)
            config, state = regrow(config, params, state)
            grown += 1
            continue
        if bits:
            raise errors.SimulationError(bits, int(new.error_step), float(dt) / config.n_sub, last_good_state=state)
        state, done = new, done + k
        if callback is not None:
            callback(config, state)
    return config, state
