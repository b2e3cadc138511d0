"""Feeding stones at the upstream section at a mass rate, and retiring them at the outlet.

The paper feeds 360 kg of stones in 4 s from a grain-size distribution of four shapes. Here
the stones live in fixed-capacity arrays (one compiled program for the whole run): a stone
not yet fed, or retired, has every sphere masked out (``Clump.mask`` in the parameters, an
array, so switching it never recompiles), which makes it invisible to the contacts (12)-(15)
and to the water (its solid fraction is zero, hence so is its fluid force (10)-(11)). Between
chunks of steps the host

- feeds each stone whose time has come (the cumulative mass over the rate), placing it at its
  drawn insertion pose, provided none of its spheres touches an active stone, the bed or a
  wall there; an occupied site is redrawn in the insertion region a few times, and if none
  is free the stone waits for the next chunk (``Feed.delayed`` counts the waits);
- retires each active stone whose centre has passed the outlet, recording when.

Pieces: ``stones_from_distribution`` (diameters and shapes drawn from a grain-size table of
equal-volume diameter and mass fraction, to a total mass, with a seed), ``feed_schedule``
(insertion times and poses in a region), and ``Feed.apply`` (the host update of the stones;
``Feed.apply_coupled`` of a run with water, which also makes the solid fraction (4) that of
the stones in play).
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from .shapes import library, pad_shapes


def stones_from_distribution(table, total_mass: float, *, shapes=("compact",), rho_s: float = 2650.0,
                             capacity: int | None = None, seed: int = 0):
    """(diameters (B,), shape names (B,)) of stones whose masses add up to ``total_mass`` [kg]
    within one stone: ``table`` rows (diameter [m], mass fraction) of size classes, the
    fractions summing to 1; each class gets the whole stones of its diameter nearest its share
    of the mass; shapes cycle through ``shapes`` in a seeded random order. ``capacity``: the
    most stones the run holds; a distribution that needs more is refused."""
    table = np.asarray(table, float)
    if table.ndim != 2 or table.shape[1] != 2 or table.shape[0] < 1:
        raise ValueError(f"grain-size table: must be rows of (diameter [m], mass fraction); got shape {table.shape}")
    d, frac = table[:, 0], table[:, 1]
    if not np.all(np.isfinite(table)) or np.any(d <= 0) or np.any(frac < 0):
        raise ValueError(f"grain-size table: diameters must be > 0 and fractions >= 0; got {table.tolist()}")
    if abs(frac.sum() - 1.0) > 1e-6:
        raise ValueError(f"grain-size table: mass fractions sum to {frac.sum():.6g}; they must sum to 1")
    if not total_mass > 0:
        raise ValueError(f"total_mass = {total_mass!r}: must be > 0 [kg]")
    unknown = [s for s in shapes if s not in library(1.0)]
    if unknown or not shapes:
        raise ValueError(f"shapes {list(shapes)}: must be library shapes, one of {sorted(library(1.0))}")
    mass = rho_s * np.pi / 6 * d ** 3
    counts = np.rint(frac * total_mass / mass).astype(int)
    # the rounding of each class can leave the total off by more than a stone: mend it with
    # the smallest class
    small = int(np.argmin(d))
    counts[small] = max(0, counts[small] + int(np.rint((total_mass - counts @ mass) / mass[small])))
    n = int(counts.sum())
    if capacity is not None and n > capacity:
        raise ValueError(f"the grain-size distribution needs {n} stones for {total_mass:g} kg; the run holds "
                         f"capacity = {capacity}: raise the capacity or coarsen the distribution")
    rng = np.random.default_rng(seed)
    diam = rng.permutation(np.repeat(d, counts))
    names = np.asarray([shapes[k % len(shapes)] for k in rng.permutation(n)])
    return diam, names


@dataclasses.dataclass
class Feed:
    """The insertion schedule and the host's record of it.

    times (B,) [s]; x (B, 3), v (B, 3), q (B, 4): insertion poses; masks (B, S): each stone's
    own sphere mask; outlet_x [m] or None; fed_at, retired_at (B,) [s] (nan while not yet);
    delayed: insertions put off because the site was occupied; region ((x0, x1), (y0, y1),
    (z0, z1)) [m]: where an occupied site is redrawn, up to ``attempts`` times a call."""

    times: np.ndarray
    x: np.ndarray
    v: np.ndarray
    q: np.ndarray
    masks: np.ndarray
    outlet_x: float | None = None
    fed_at: np.ndarray | None = None
    retired_at: np.ndarray | None = None
    delayed: int = 0
    region: np.ndarray | None = None
    attempts: int = 10
    seed: int = 0

    def __post_init__(self):
        self._rng = np.random.default_rng(self.seed + 1)
        n = self.times.shape[0]
        self.fed_at = np.full(n, np.nan) if self.fed_at is None else self.fed_at
        self.retired_at = np.full(n, np.nan) if self.retired_at is None else self.retired_at

    def reordered(self, clumps, order):
        """(clumps, feed) with the stones taken in ``order`` (indices into the arrays): the same
        stones, each with its own insertion time and pose, so the run feeds them as before. The
        scenes put the stones in ``coupling.reach_order``, which the window groups need."""
        import jax
        order = np.asarray(order)
        if sorted(order.tolist()) != list(range(self.times.shape[0])):
            raise ValueError(f"order: must be a permutation of the {self.times.shape[0]} stones")
        take = lambda a: None if a is None else np.asarray(a)[order]
        clumps = jax.tree_util.tree_map(lambda a: a[jnp.asarray(order)], clumps)
        return clumps, dataclasses.replace(self, times=take(self.times), x=take(self.x), v=take(self.v),
                                           q=take(self.q), masks=take(self.masks), fed_at=take(self.fed_at),
                                           retired_at=take(self.retired_at))

    def hidden(self, clumps):
        """``clumps`` with every stone masked out (the start of a fed run)."""
        return dataclasses.replace(clumps, mask=jnp.zeros_like(clumps.mask))

    def fed_mass(self, clumps) -> float:
        """Mass [kg] of the stones fed so far."""
        return float(np.sum(np.asarray(clumps.mass)[~np.isnan(self.fed_at)]))

    def record(self) -> str:
        """The host's record of the feed (insertion sites, when each stone was fed and
        retired, the insertions delayed, the site generator's state) as JSON, for a snapshot:
        with ``restore`` a fed run restarts bitwise."""
        import json
        return json.dumps({"x": self.x.tolist(), "fed_at": self.fed_at.tolist(), "retired_at": self.retired_at.tolist(),
                           "delayed": int(self.delayed), "rng": self._rng.bit_generator.state})

    def restore(self, text: str, clumps):
        """Take back a ``record`` (of this schedule); returns ``clumps`` with the stones in
        play at that moment unmasked (the fed ones not yet retired)."""
        import json
        r = json.loads(text)
        x = np.asarray(r["x"], float)
        if x.shape != self.x.shape:
            raise ValueError(f"feed record: {x.shape[0]} stones, this schedule has {self.x.shape[0]}")
        self.x, self.delayed = x, int(r["delayed"])
        self.fed_at, self.retired_at = np.asarray(r["fed_at"], float), np.asarray(r["retired_at"], float)
        self._rng.bit_generator.state = r["rng"]
        play = ~np.isnan(self.fed_at) & np.isnan(self.retired_at)
        return dataclasses.replace(clumps, mask=jnp.asarray(self.masks & play[:, None], clumps.mask.dtype))

    def apply(self, config, params, state, t: float):
        """(params, state) with the stones due by ``t`` fed where their site is free and those
        past the outlet retired (host; ``params``/``state`` a ``DEMParams``/``DEMState``).
        The DEM substeps must be chosen with every stone's mask on (``dem.substeps_for`` of
        the unmasked clumps): masked stones do not count in the critical step. A run with
        water takes ``apply_coupled``."""
        c = params.clumps
        mask = np.array(c.mask)
        body = state.body
        x, v, q, w = (np.array(a) for a in (body.x, body.v, body.q, body.omega))
        changed = False
        if self.outlet_x is not None:
            out = (~np.isnan(self.fed_at)) & np.isnan(self.retired_at) & (x[:, 0] > self.outlet_x)
            if out.any():
                mask[out] = False
                self.retired_at[out] = t
                changed = True
        due = np.nonzero(np.isnan(self.fed_at) & (self.times <= t))[0]
        due = due[np.argsort(self.times[due], kind="stable")]               # in the order of their times
        others = _sphere_positions(q, x, np.asarray(c.centres)) if due.size else None   # updated as stones enter
        for k in due:
            free = self._site_free(config, params, mask, others, k)
            for _ in range(self.attempts if self.region is not None else 0):
                if free:
                    break
                lo, hi = self.region[:, 0], self.region[:, 1]          # another site of the region
                self.x[k] = lo + self._rng.random(3) * (hi - lo)
                free = self._site_free(config, params, mask, others, k)
            if not free:
                self.delayed += 1
                continue
            mask[k] = self.masks[k]
            x[k], v[k], q[k], w[k] = self.x[k], self.v[k], self.q[k], 0.0
            others[k] = _sphere_positions(q[k:k + 1], x[k:k + 1], np.asarray(c.centres)[k:k + 1])[0]
            self.fed_at[k] = t
            changed = True
        # stones not in play wait, at rest, at their insertion pose (invisible there)
        idle = np.isnan(self.fed_at) | ~np.isnan(self.retired_at)
        changed = changed or bool(np.any(idle & np.any(x != self.x, axis=1)))
        if not changed:
            return params, state
        x[idle], v[idle], q[idle], w[idle] = self.x[idle], 0.0, self.q[idle], 0.0
        dtype = body.x.dtype
        body = dataclasses.replace(body, x=jnp.asarray(x, dtype), v=jnp.asarray(v, dtype), q=jnp.asarray(q, dtype),
                                   omega=jnp.asarray(w, dtype))
        # the lists were built without the new stones: force a rebuild at the next substep
        nbr = dataclasses.replace(state.nbr, x_build=jnp.full_like(state.nbr.x_build, jnp.inf))
        params = dataclasses.replace(params, clumps=dataclasses.replace(c, mask=jnp.asarray(mask)))
        return params, dataclasses.replace(state, body=body, nbr=nbr)

    def apply_coupled(self, config, params, state, t: float):
        """``apply`` on a coupled run (``Config``, ``Params``, ``State``): with any stone fed or
        retired, the state's solid fraction is made that of the stones now in play, and the
        force owed to the water by the balanced force (``State.force_return``) is dropped for
        the stones that came or went. Without it the step after a feed takes the water inside
        a new stone for water that the stone covered in one step (the exchange force's a^n -
        a^{n-1}, ``coupling.exchange_force``), rho V u / dt, and hands that momentum back to
        the water around it: in the fed channel at 0.02 m cells the water beside a 75 mm stone
        fed at 2.3 m/s ran at 6.5 m/s two steps later."""
        saved = self.record()
        dem_params, dem_state = self.apply(config.stones, params.stones, state.stones, t)
        if dem_state is state.stones:
            return params, state
        before, after = (np.asarray(p.clumps.mask).any(axis=1) for p in (params.stones, dem_params))
        from ..coupling import check_windows
        why = check_windows(config.coupling, dem_params.clumps, float(params.dx))
        if why:
            self.restore(saved, params.stones.clumps)            # the record as it was: nothing fed
            raise ValueError(f"the stones fed by t = {t:.4g} s: {why}")
        from ..state import stone_solid
        a = stone_solid(config, dem_state.body, dem_params.clumps, params.dx, params.bed_fraction)
        came_or_went = jnp.asarray((before != after)[:, None])
        owed = (None if state.force_return is None else
                tuple(jnp.where(came_or_went, 0.0, r).astype(r.dtype) for r in state.force_return))
        return (dataclasses.replace(params, stones=dem_params),
                dataclasses.replace(state, stones=dem_state, a=a.astype(state.a.dtype), force_return=owed))

    def _site_free(self, config, params, mask, others, k) -> bool:
        """Whether stone k at its insertion pose clears every sphere in play (``others``
        (B, S, 3), the stones' sphere positions), the bed and the walls."""
        from .dem import _folded
        c = params.clumps
        centres, radii = np.asarray(c.centres), np.asarray(c.radii)
        mine = _sphere_positions(self.q[k:k + 1], self.x[k:k + 1], centres[k:k + 1])[0]
        mine, rk = mine[self.masks[k]], radii[k][self.masks[k]]
        sel = mask.copy()
        sel[k] = False
        if sel.any():
            d = np.linalg.norm(_folded(mine[:, None] - others[sel][None], config.grid.period), axis=-1)
            if np.any(d < rk[:, None] + radii[sel][None] + config.skin):
                return False
        if params.bed is not None:
            bc, br = np.asarray(params.bed.centres), np.asarray(params.bed.radii)
            d = np.linalg.norm(_folded(mine[:, None] - bc[None], config.grid.period), axis=-1)
            if np.any(d < rk[:, None] + br[None]):
                return False
        for wall in config.walls:
            if np.any(mine @ np.asarray(wall.normal) - wall.offset < rk):
                return False
        return True


def _sphere_positions(q, x, centres):
    """(B, S, 3) world positions of the spheres of stones at poses (q (B, 4), x (B, 3)), their
    centres (B, S, 3) in the body frame (host, numpy: q = (w, x, y, z) rotates r to
    r + 2 w (u x r) + 2 u x (u x r))."""
    q = np.asarray(q, float)
    w, u = q[:, None, :1], np.broadcast_to(q[:, None, 1:], centres.shape)
    t = 2.0 * np.cross(u, centres)
    return centres + w * t + np.cross(u, t) + np.asarray(x, float)[:, None, :]


def feed_schedule(diameters, names, *, rate: float, region, velocity=(0.0, 0.0, 0.0), t0: float = 0.0,
                  outlet_x: float | None = None, rho_s: float = 2650.0, seed: int = 0, capacity: int | None = None,
                  dtype=None):
    """(clumps, Feed): the stones of ``diameters`` / ``names`` padded to one sphere capacity,
    fed at ``rate`` [kg/s] from ``t0`` [s] (stone k when the mass before it has been fed), each
    at a random point of ``region`` ((x0, x1), (y0, y1), (z0, z1)) [m] with a random
    orientation and ``velocity`` [m/s]; retired past ``outlet_x`` [m] (None: never); the
    clumps' arrays in ``dtype``."""
    if not rate > 0:
        raise ValueError(f"rate = {rate!r}: must be > 0 [kg/s]")
    region = np.asarray(region, float)
    if region.shape != (3, 2) or np.any(region[:, 1] < region[:, 0]):
        raise ValueError(f"region = {region.tolist()}: must be ((x0, x1), (y0, y1), (z0, z1)) with lo <= hi")
    lib_cache = {}
    shapes = []
    for d, s in zip(diameters, names):
        key = float(d)
        if key not in lib_cache:
            lib_cache[key] = library(key)
        shapes.append(lib_cache[key][str(s)])
    clumps = pad_shapes(shapes, capacity, rho_s=rho_s, dtype=dtype)
    mass = np.asarray(clumps.mass, float)
    times = t0 + (np.cumsum(mass) - mass) / rate
    rng = np.random.default_rng(seed)
    n = len(shapes)
    x = region[:, 0] + rng.random((n, 3)) * (region[:, 1] - region[:, 0])
    q = rng.standard_normal((n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    v = np.broadcast_to(np.asarray(velocity, float), (n, 3)).copy()
    return clumps, Feed(times=times, x=x, v=v, q=q, masks=np.asarray(clumps.mask), outlet_x=outlet_x,
                        region=region, seed=seed)
