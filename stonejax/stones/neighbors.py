"""Neighbour search for the contacts of (12)-(15): a cell list and fixed-capacity neighbour
lists with a skin, with the tangential-spring history carried across rebuilds.

No equation of the paper lives here; this module decides which sphere pairs the contact laws
of ``contact`` visit. The paper steps its DEM at 1e-6 s for thousands of stones; visiting all
pairs is out of the question, and rebuilding the list each substep is wasteful.

Cell list. Space is cut into cubic cells of side ``cell`` over a box [lo, hi] (``CellGrid``);
a sphere outside the box is counted in the nearest boundary cell, which keeps the search
exact (clamping moves no two points further apart in cell index), only slower there. Each
cell holds at most ``capacity`` sphere ids (``cell_table``, built by one sort); more sets the
overflow flag. The cell side must be at least the largest interaction distance
r_i + r_j + skin, so every partner of a sphere lies in its own or one of the 26 adjacent cells.

Neighbour lists. Sphere i keeps the ids of the spheres j of other stones with
|x_i - x_j| < r_i + r_j + skin, at most ``max_neighbors`` of them, in a dense (N, K) array
padded with the sentinel N. The list is full (j in i's row and i in j's): each pair is
evaluated twice, but the force on a sphere is a sum along its row with no scatter, which is
what vectorises on CPU and GPU, and the exact antisymmetry of ``contact.pair_force`` keeps
momentum conserved to round-off. The list stays valid while no sphere has moved more than
skin / 2 since it was built (two spheres approach by at most skin then); the DEM checks this
every substep and rebuilds only then. More than K partners sets the overflow flag: the host
reallocates with more capacity and reruns the chunk (``stones.dem.run``).

History. The tangential spring xi of a contact lives in the slot (i, k) of its partner. On
a rebuild a new slot takes the spring of the old slot of the same partner id (zero for a new
partner), so the history survives any reordering.

The bed. Bed spheres never move: their cell table is built once, when the scene is set up
(``bed_table``), and a rebuild only searches it for the partners of the moving spheres.

Periodic axes. Along an axis marked periodic the box [lo, hi) is one period L = hi - lo:
positions are not wrapped (a stone's x keeps growing as it travels, so trajectories stay
continuous), its cell is taken modulo L, the 27-cell stencil wraps, and every separation is
the minimum image d - L round(d / L) (``minimum_image``). The cells of a periodic axis tile
the period exactly (side L / dims, at least ``cell``), and it needs at least three of them,
or the stencil would visit one cell twice.
"""
from __future__ import annotations

import dataclasses
import functools
import itertools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np


@dataclasses.dataclass(frozen=True)
class CellGrid:
    """Static cell grid over the box [lo, hi] [m]: cells of side ``sides`` [m] per axis (one
    side ``cell`` on every bounded axis, the period over the cell count on a periodic one);
    ``period`` [m] per axis, None where bounded."""

    lo: tuple
    cell: float
    dims: tuple
    sides: tuple = None
    period: tuple = (None, None, None)

    def __post_init__(self):
        if self.sides is None:
            object.__setattr__(self, "sides", (self.cell,) * 3)

    @property
    def n_cells(self) -> int:
        return int(np.prod(self.dims))

    @property
    def periodic(self) -> bool:
        return any(p is not None for p in self.period)


def minimum_image(d, period):
    """The separations ``d`` (3-tuple of arrays, or (..., 3) array) [m] reduced to the nearest
    periodic image along the axes where ``period`` [m] is not None."""
    if all(p is None for p in period):
        return d
    fold = lambda c, p: c if p is None else c - p * jnp.round(c / p)
    if isinstance(d, tuple):
        return tuple(fold(c, p) for c, p in zip(d, period))
    return jnp.stack([fold(d[..., a], p) for a, p in enumerate(period)], axis=-1)


def cell_grid(lo, hi, cell, periodic=(False, False, False)) -> CellGrid:
    """The cell grid covering [lo, hi] with cells of side at least ``cell`` [m]; the axes
    flagged in ``periodic`` wrap with period hi - lo."""
    lo = tuple(float(v) for v in lo)
    hi = tuple(float(v) for v in hi)
    if len(lo) != 3 or len(hi) != 3:
        raise ValueError(f"cell grid box lo = {lo}, hi = {hi}: must be three coordinates each")
    if not all(math.isfinite(a) and math.isfinite(b) and b > a for a, b in zip(lo, hi)):
        raise ValueError(f"cell grid box lo = {lo}, hi = {hi}: need finite lo < hi on every axis")
    if not (math.isfinite(float(cell)) and float(cell) > 0):
        raise ValueError(f"cell = {cell!r}: the cell side must be > 0 m")
    periodic = tuple(bool(p) for p in periodic)
    dims = tuple(max(1, int((b - a) // float(cell))) for a, b in zip(lo, hi))
    bounded = [(b - a) / d for a, b, d, p in zip(lo, hi, dims, periodic) if not p]
    side = max(bounded) if bounded else float(cell)          # >= cell on every bounded axis
    for a in range(3):
        if periodic[a] and dims[a] < 3:
            raise ValueError(f"periodic axis {'xyz'[a]}: the period hi - lo = {hi[a] - lo[a]:.4g} m holds "
                             f"{dims[a]} neighbour cells of side >= {float(cell):.4g} m; it needs at least 3")
    sides = tuple((b - a) / d if p else side for a, b, d, p in zip(lo, hi, dims, periodic))
    period = tuple(b - a if p else None for a, b, p in zip(lo, hi, periodic))
    return CellGrid(lo=lo, cell=float(min(sides)), dims=dims, sides=sides, period=period)


def cell_ids(grid: CellGrid, x):
    """(..., 3) integer cell coordinates of points, clamped into the grid on bounded axes and
    taken modulo the period on periodic ones."""
    rel = x - jnp.asarray(grid.lo, x.dtype)
    if grid.periodic:
        rel = jnp.stack([rel[..., a] if p is None else jnp.mod(rel[..., a], p) for a, p in enumerate(grid.period)],
                        axis=-1)
    c = jnp.floor(rel / jnp.asarray(grid.sides, x.dtype)).astype(jnp.int32)
    return jnp.clip(c, 0, jnp.asarray(grid.dims, jnp.int32) - 1)


def _flat(grid: CellGrid, c):
    _, ny, nz = grid.dims
    return (c[..., 0] * ny + c[..., 1]) * nz + c[..., 2]


def cell_table(grid: CellGrid, x, valid, capacity: int):
    """Sphere ids per cell.

    Args: x (N, 3) positions [m]; valid (N,) bool; capacity: ids kept per cell (static).
    Returns (table, overflow): table (n_cells + 1, capacity) int32 of ids, padded with N (the
    last row, for out-of-range neighbour cells, is all N); overflow: a cell held more than
    ``capacity`` valid spheres.
    """
    n = x.shape[0]
    n_cells = grid.n_cells
    cid = jnp.where(valid, _flat(grid, cell_ids(grid, x)), n_cells)
    order = jnp.argsort(cid, stable=True).astype(jnp.int32)
    sorted_cid = cid[order]
    cells = jnp.arange(n_cells + 1, dtype=cid.dtype)
    start = jnp.searchsorted(sorted_cid, cells, side="left")
    count = jnp.searchsorted(sorted_cid, cells, side="right") - start
    count = count.at[n_cells].set(0)
    slot = jnp.arange(capacity)
    pos = jnp.minimum(start[:, None] + slot[None, :], n - 1)
    table = jnp.where(slot[None, :] < count[:, None], order[pos], n).astype(jnp.int32)
    return table, jnp.max(count) > capacity


_OFFSETS = np.array(list(itertools.product((-1, 0, 1), repeat=3)), np.int32)


def candidates(grid: CellGrid, table, x):
    """(N, 27 capacity) ids in the 27 cells around each point (sentinel where empty)."""
    c = cell_ids(grid, x)[:, None, :] + jnp.asarray(_OFFSETS)[None]
    dims = jnp.asarray(grid.dims, jnp.int32)
    wrap = jnp.asarray([p is not None for p in grid.period])
    c = jnp.where(wrap, jnp.mod(c, dims), c)
    inside = jnp.all((c >= 0) & (c < dims), axis=-1)
    flat = jnp.where(inside, _flat(grid, c), grid.n_cells)
    return table[flat].reshape(x.shape[0], -1)


def _running_count(ok, block: int):
    """The running count of ``ok`` (N, C) along each row, C a multiple of ``block``: within
    blocks and over the blocks' totals by products with triangular matrices of ones, exact
    in float32 below 2^24 and on the CPU several times faster than ``jnp.cumsum``."""
    n, c = ok.shape
    b = ok.reshape(n, c // block, block).astype(jnp.float32)
    inner = b @ jnp.triu(jnp.ones((block, block), jnp.float32))
    before = inner[:, :, -1] @ jnp.triu(jnp.ones((c // block, c // block), jnp.float32), 1)
    return (inner + before[:, :, None]).reshape(n, c).astype(jnp.int32)


def _compact(cand, ok, k: int, sentinel: int):
    """The first ``k`` accepted candidates of each row (``candidates``: 27 cells of a cell
    table's capacity each), in candidate order; overflow flag.

    The s-th accepted candidate of a row sits where the row's running count of accepted
    candidates first reaches s + 1: a binary search per slot (no sort of the rows, which
    on the CPU costs a comparator call per element)."""
    count = _running_count(ok, cand.shape[1] // len(_OFFSETS))
    slots = jnp.arange(1, k + 1, dtype=jnp.int32)
    pos = jax.vmap(lambda c: jnp.searchsorted(c, slots, side="left"))(count)
    found = pos < cand.shape[1]
    idx = jnp.take_along_axis(cand, jnp.minimum(pos, cand.shape[1] - 1), axis=1)
    return jnp.where(found, idx, sentinel).astype(jnp.int32), jnp.any(count[:, -1] > k)


def carry_history(new_idx, old_idx, old_xi, sentinel: int):
    """Tangential springs (3, N, K) for the slots of ``new_idx`` (N, K): the old slot's with
    the same partner, zero for a new partner or an empty slot (exact: at most one old slot
    matches). ``old_xi`` is (3, N, K_old), components first."""
    match = (new_idx[:, :, None] == old_idx[:, None, :]) & (new_idx[:, :, None] != sentinel)
    return jnp.sum(jnp.where(match[None], old_xi[:, :, None, :], 0.0), axis=3)


class BedTable(eqx.Module):
    """The fixed spheres of a bed with their cell table (built once)."""

    centres: jax.Array  # (M, 3) [m]
    radii: jax.Array    # (M,) [m]
    table: jax.Array    # (n_cells + 1, capacity) int32, sentinel M


@functools.partial(jax.jit, static_argnums=0)
def _cell_counts(grid: CellGrid, x):
    return jnp.bincount(_flat(grid, cell_ids(grid, x)), length=grid.n_cells)


_cell_table_jit = jax.jit(cell_table, static_argnums=(0, 3))


def bed_table(grid: CellGrid, centres, radii, capacity: int | None = None) -> BedTable:
    """Set up the bed's cell table once (host). ``capacity`` defaults to the fullest cell."""
    centres = jnp.asarray(centres)
    radii = jnp.asarray(radii, centres.dtype)
    if centres.ndim != 2 or centres.shape[1] != 3 or radii.shape != centres.shape[:1]:
        raise ValueError(f"bed centres {centres.shape}, radii {radii.shape}: must be (M, 3) and (M,)")
    if capacity is None:
        capacity = int(jnp.max(_cell_counts(grid, centres)))
    table, overflow = _cell_table_jit(grid, centres, jnp.ones(radii.shape, bool), capacity)
    if bool(overflow):
        raise ValueError(f"bed cell capacity = {capacity}: a cell holds more bed spheres; raise it")
    return BedTable(centres=centres, radii=radii, table=table)


class NeighborList(eqx.Module):
    """Neighbour lists of the N moving spheres and the springs of their contacts.

    Fields: idx (N, K) partner sphere ids (sentinel N); xi (3, N, K) their springs [m]
    (components first, the layout the force loop reads); bed_idx (N, Kb) bed sphere ids
    (sentinel M) and bed_xi (3, N, Kb); wall_xi (3, N, W) the springs against the walls; x_build (N, 3) positions at the last build [m]; overflow (bool)
    set when a capacity was too small at a build; builds (int32) the number of builds.
    """

    idx: jax.Array
    xi: jax.Array
    bed_idx: jax.Array
    bed_xi: jax.Array
    wall_xi: jax.Array
    x_build: jax.Array
    overflow: jax.Array
    builds: jax.Array


def empty_list(n: int, k: int, kb: int, n_walls: int, n_bed: int, dtype) -> NeighborList:
    """A list with no partners (to be built before use)."""
    return NeighborList(idx=jnp.full((n, k), n, jnp.int32), xi=jnp.zeros((3, n, k), dtype),
                        bed_idx=jnp.full((n, kb), n_bed, jnp.int32), bed_xi=jnp.zeros((3, n, kb), dtype),
                        wall_xi=jnp.zeros((3, n, n_walls), dtype),
                        x_build=jnp.full((n, 3), jnp.inf, dtype), overflow=jnp.asarray(False),
                        builds=jnp.zeros((), jnp.int32))


def _distance2(centres, x, cj, period):
    """Squared distances (N, C) from the points x (N, 3) to ``centres[cj]``, gathered one
    component at a time (on the CPU several times faster than gathering rows of three)."""
    d = minimum_image(tuple(centres[:, a][cj] - x[:, a][:, None] for a in range(3)), period)
    return d[0] ** 2 + d[1] ** 2 + d[2] ** 2


def build(grid: CellGrid, x, radii, stone, valid, skin, old: NeighborList, *, cell_capacity: int,
          k: int | None = None, kb: int | None = None, bed: BedTable | None = None) -> NeighborList:
    """Rebuild the lists at positions x (N, 3) [m], carrying the springs of ``old``.

    ``stone`` (N,) is each sphere's stone id (pairs within one stone are never listed);
    ``valid`` (N,) masks padding; ``k``, ``kb``: the capacities of the new lists (default:
    those of ``old``; 0 skips that search).
    """
    n = x.shape[0]
    k = old.idx.shape[1] if k is None else k
    kb = old.bed_idx.shape[1] if kb is None else kb
    overflow = jnp.asarray(False)
    idx = jnp.full((n, k), n, jnp.int32)
    if k > 0:
        table, over_cells = cell_table(grid, x, valid, cell_capacity)
        cand = candidates(grid, table, x)
        cj = jnp.minimum(cand, n - 1)
        d2 = _distance2(x, x, cj, grid.period)
        reach = radii[:, None] + radii[cj] + skin
        ok = (cand < n) & valid[:, None] & (stone[cj] != stone[:, None]) & (d2 < reach * reach)
        idx, over_k = _compact(cand, ok, k, n)
        overflow = over_cells | over_k
    xi = carry_history(idx, old.idx, old.xi, n)
    bed_idx, bed_xi = old.bed_idx, old.bed_xi
    if bed is not None and kb > 0:
        m = bed.radii.shape[0]
        cand = candidates(grid, bed.table, x)
        cj = jnp.minimum(cand, m - 1)
        d2 = _distance2(bed.centres, x, cj, grid.period)
        reach = radii[:, None] + bed.radii[cj] + skin
        ok = (cand < m) & valid[:, None] & (d2 < reach * reach)
        bed_idx, over_b = _compact(cand, ok, kb, m)
        bed_xi = carry_history(bed_idx, old.bed_idx, old.bed_xi, m)
        overflow = overflow | over_b
    return NeighborList(idx=idx, xi=xi, bed_idx=bed_idx, bed_xi=bed_xi, wall_xi=old.wall_xi,
                        x_build=jnp.where(valid[:, None], x, 0.0), overflow=old.overflow | overflow,
                        builds=old.builds + 1)


def needs_rebuild(nbr: NeighborList, x, valid, skin):
    """True when a valid sphere has moved more than skin / 2 since the last build."""
    d2 = jnp.sum((x - nbr.x_build) ** 2, axis=-1)
    return jnp.any(valid & ~(d2 <= (0.5 * skin) ** 2))
