"""Fluid-stone coupling: the solid fraction a of (4) from sub-cells, the rigid velocity (7),
the one-fluid velocity (5), and the fluid force and torque (10)-(11) on each stone.

Solid fraction (the paper's Figure 4). Each cell is cut into n x n x n sub-cells; a sub-cell
centre p counts by the smooth indicator

    chi(p) = S(clip(1/2 - phi(p) / h, 0, 1)),  S(t) = 3 t^2 - 2 t^3,  phi(p) = min_k (|p - c_k| - r_k),

phi the signed distance to the union of the stone's spheres and h = dx / n the sub-cell size:
a smoothstep ramp one sub-cell wide, so a is continuously differentiable in the stone's pose
and gradients flow from the pose into the flow (a 0/1 count has none). a of a cell is the mean of
chi over its sub-cells. Only cells near a stone are visited: each stone owns a cubic window
of ``Coupling.window`` cells per axis around its centre (its bounding sphere plus two cells,
room for the viscous shell below),
evaluated as one dense block and added into the grid, so a stone costs window^3 n^3 sphere
distances whatever the size of the domain. Stones of different sizes take windows of their
own sizes: ``Coupling.window_groups`` splits the stones, in their order, into runs with one
window each (``window_groups_for`` picks the runs of least total window volume; the scenes
put their stones in ``reach_order``), each run one batch of blocks (``Window``). For the
channel's grain-size mix (45-105 mm stones of four shapes, the 105 mm blade the largest) four
groups hold 1/3.9 of the cells of one window sized for the blade at 0.02 m cells and 1/4.7 at
0.01 m.

Faces. The solid fraction of a face is the mean of its two cells (per stone, inside the
window), and the solid momentum on a face is a_f u_s with u_s = v_G + omega x r (7) at the
face. The blend (5) of the predicted velocity u* on a face is

    u = { a_f rho_s u_s + (1 - a_f) rho_fl u* } / { a_f rho_s + (1 - a_f) rho_fl },

rho_fl the fluid density there (water, or the water-air mixture of (4)). Applied once per
step, as the paper does, the drag depends on dt; ``Coupling.merge_viscous`` = c > 0 relaxes
the merge over c dx^2 / nu instead (``blend``), which removes that dependence.

Force and torque (10)-(11). ``Coupling.force`` chooses how the integral of -grad P +
rho (nu + nu_t) lap u over the stone's volume is evaluated:

- "exchange" (default, ``exchange_force``): as the momentum the step moves between the water
  and the stone's region, face by face with the solid fraction a: the blend (5) and the
  projection inside the stone (a rho_s (u^{n+1} - u_s): the pressure of (10)), the
  predictor's pressure, viscous and advective fluxes into the region (a rho_fl (u* - u^n -
  dt g): without the predictor's gravity, the stone's own weight M g being in (8); the
  hydrostatic part of P gives the buoyancy), and the water on the faces the stone moves into. What the stone gains the water loses, so water
  plus stones conserve momentum to round-off (a closed periodic box: 1e-16 per step).
- "volume" (``fluid_force``): (10)-(11) literally, F = sum over faces of (a_f (-dP/dx_c) +
  s_f f_visc,c) dx^3, with P the pressure after the projection and s the fraction of the
  stone grown by ``Coupling.viscous_shell`` cells (in the sharp limit the viscous integral is
  the stress on the fluid side of the surface; an a-weighted sum sees about half of it). It
  misses the momentum that the blend gives the water of the diffuse surface and so creates
  momentum (40 % of a moving sphere's in 60 steps); kept to compare with the paper.
- "balanced" (``fluid_force`` on the stone, ``return_velocity`` to the water): the volume
  force on the stone, and the water loses exactly that. Each step the difference R = E - F of
  the exchange force E (what the step took from the water) and the volume force F (what the
  stone gets) is handed back to the water at the next step's predictor, spread over the clear
  water of the stone's window (``Coupling.return_region = "window"``: the faces of a window of
  ``Coupling.window`` cells, the largest group's, around the stone that hold no solid, neither
  stone nor bed, by density; ``return_velocity``, all stones in one batch). What the merge then takes
  back of it is in the next E, so over n steps the water plus the stones change by R_0 - R_n:
  momentum is conserved up to one step's residual. The window, not the viscous shell just
  outside the stone (``return_region = "shell"``, the first form): the shell's faces are partly
  solid and the water returned there flows straight back through the stone's diffuse surface,
  where the merge takes it again. That loop pumped the water beside a small stone into jets: at
  0.015 m cells in the cloud reach R reached 77 times a 45 mm stone's weight, against 0.9 for
  its force F, with the water 0.034 m from its centre at 5.8 m/s, and a held sphere's water
  passed it at 1.75 U (README, Known limits). Why: at a few cells per diameter the merge (5) of the
  diffuse surface takes from the water about twice the drag (a held sphere at D/dx = 3.75:
  C_D 1.11 from the water's loss against 0.49 on the stone and 0.50 from the standard curve;
  README, Known limits), and in a channel of many such stones that excess, not the stones'
  drag, holds the water back. The stone's torque is the volume torque. With
  ``Coupling.return_torque`` the difference of the exchange torque goes back with R too, as a
  rotation of the return region's water, so the water's angular momentum about the stone changes by the
  stone's torque only; off by default: with the shell return, at two cells per stone (the
  channel's small stones), the rotation of a thin shell drove water jets; with the window
  return the cloud reach ran 1 s with it and no error bit (README, The paper's channel).

Torques are the same sums of (x_f - x_G) x (the force on each face). For still water P is
hydrostatic outside the stone and both give Archimedes' rho_w g V.

Bed. The fixed spheres of a bed are solid at rest: ``bed_fraction`` computes their cell
fraction once (the same sub-cells and ramp, the union of the spheres), and it is added to the
stones' a and to the face fractions with zero velocity.
"""
from __future__ import annotations

import dataclasses
import itertools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .boundaries import PERIODIC
from .stones.rigid import quat_rotate, sphere_positions


FORCES = ("exchange", "volume", "balanced")
RETURN_REGIONS = ("shell", "window")


@dataclasses.dataclass(frozen=True)
class Coupling:
    """Static choices of the coupling: ``subcells`` n per cell edge (>= 1), the stone
    window in cells per axis (>= 2), and ``min_density_ratio``: a stone whose density is
    below this fraction of the water's sets the LIGHT_STONE error bit. ``force`` chooses the
    fluid force (module docstring); with "balanced", ``return_region`` ("window", default, or
    "shell") is where the water's excess goes back and ``return_torque`` whether its torque does.
    ``window_groups``: () for one window for all stones, or (stones, cells) pairs over
    consecutive runs of the stones, which must add up to the run's stones, with ``window`` their
    largest (``window_groups_for``).

    The limit is measured (README): the fluid force is explicit in the stone's update, so
    the first step after release has no added mass (its acceleration errs by rho_w / (2 rho_s));
    the added mass arrives over the next steps, monotonically down to rho_s / rho_w = 0.25,
    with an oscillating velocity at 0.15 and below."""

    subcells: int = 2
    window: int = 4
    min_density_ratio: float = 0.2
    viscous_shell: float = 1.0
    force: str = "exchange"
    return_torque: bool = False
    return_region: str = "window"
    merge_viscous: float = 0.0
    max_merge_cells: float = 3.0
    window_groups: tuple = ()

    def __post_init__(self):
        for name, low in (("subcells", 1), ("window", 2)):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= low):
                raise ValueError(f"Coupling.{name} = {v!r}: must be an integer >= {low}")
        for name in ("min_density_ratio", "viscous_shell", "merge_viscous", "max_merge_cells"):
            r = getattr(self, name)
            if not (isinstance(r, (int, float)) and math.isfinite(r) and r >= 0):
                raise ValueError(f"Coupling.{name} = {r!r}: must be a number >= 0")
        if not isinstance(self.return_torque, bool):
            raise ValueError(f"Coupling.return_torque = {self.return_torque!r}: must be True or False")
        if self.return_torque and self.force != "balanced":
            raise ValueError(f"Coupling.return_torque = True with force = {self.force!r}: only the balanced force "
                             f"returns a residual")
        if self.return_region not in RETURN_REGIONS:
            raise ValueError(f"Coupling.return_region = {self.return_region!r}: must be one of {RETURN_REGIONS}")
        if self.force not in FORCES:
            raise ValueError(f"Coupling.force = {self.force!r}: must be one of {FORCES}")
        groups = self.window_groups
        pair = lambda g: (isinstance(g, tuple) and len(g) == 2
                          and all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in g))
        if not (isinstance(groups, tuple) and all(pair(g) and g[0] >= 0 and g[1] >= 2 for g in groups)):
            raise ValueError(f"Coupling.window_groups = {groups!r}: must be a tuple of (stones, cells) pairs of "
                             f"integers, stones >= 0 and cells >= 2")
        if groups and max(w for _, w in groups) != self.window:
            raise ValueError(f"Coupling.window = {self.window}: with window_groups = {groups!r} it must be their "
                             f"largest window, {max(w for _, w in groups)}")
        if self.force in ("exchange", "balanced") and self.viscous_shell < 1:
            raise ValueError(f"Coupling.viscous_shell = {self.viscous_shell!r}: the {self.force} force shares the water "
                             f"a stone covers or leaves in a step among the stones by their shells, which must reach "
                             f"the faces it leaves: >= 1 cell")


def _reach(clumps) -> np.ndarray:
    """Per stone, the radius [m] of its bounding sphere about the centre of gravity (0 for a
    stone with every sphere masked out)."""
    return np.max(np.where(np.asarray(clumps.mask),
                           np.linalg.norm(np.asarray(clumps.centres, float), axis=-1) + np.asarray(clumps.radii, float),
                           0.0), axis=-1)


def window_needs(clumps, dx, margin: int = 2) -> np.ndarray:
    """Per stone, the cells per axis of a window that holds it wherever it sits: its bounding
    sphere about the centre of gravity, plus ``margin`` cells on each side (B,) [-]; a stone
    with every sphere masked out needs the margins alone. A reach within 1e-3 cells above a
    whole number of cells counts as that number, so that the float32 round-off of dx or of the
    radii does not add a cell."""
    return np.ceil(2 * _reach(clumps) / float(dx) - 1e-3).astype(int) + 1 + 2 * margin


def window_for(clumps, dx, margin: int = 2) -> int:
    """Cells per axis of one window that holds every stone of ``clumps`` (``window_needs``)."""
    return int(np.max(window_needs(clumps, dx, margin)))


def reach_order(clumps) -> np.ndarray:
    """The stones' indices by their bounding sphere, smallest first (a stable sort): stones
    in this order fall into few window groups (``window_groups_for``)."""
    return np.argsort(_reach(clumps), kind="stable")


def window_groups_for(clumps, dx, most: int = 4, margin: int = 2, gain: float = 0.05) -> tuple:
    """``Coupling.window_groups`` for ``clumps``: at most ``most`` runs of consecutive stones,
    each with the window its largest stone needs (``window_needs``), chosen to least total
    window volume sum n_g w_g^3 (a stone's cost in the coupling, module docstring); of those,
    the fewest groups within ``gain`` of the least (each group is one more batch of blocks).
    The stones should lie in ``reach_order``: a run then holds stones of like size. One group
    is returned as () (``Coupling.window`` for all)."""
    need = window_needs(clumps, dx, margin)
    # runs of equal need: a group boundary only falls between runs
    cut = np.flatnonzero(np.diff(need)) + 1
    starts = np.concatenate([[0], cut])
    counts = np.diff(np.concatenate([starts, [need.size]]))
    top = need[starts]
    r = len(starts)
    # cost[i, j]: stones of runs i..j in one group
    cost = np.full((r, r), np.inf)
    for i in range(r):
        w = np.maximum.accumulate(top[i:])
        cost[i, i:] = np.cumsum(counts[i:]) * w.astype(float) ** 3
    best, split = [cost[0]], [np.full(r, -1)]      # best[k][j]: runs 0..j in at most k + 1 groups
    for _ in range(1, max(1, most)):
        prev = best[-1]
        cur, arg = prev.copy(), np.full(r, -1)
        for j in range(1, r):
            tot = prev[:j] + cost[1:j + 1, j]          # the last group: runs i + 1 .. j
            i = int(np.argmin(tot))
            if tot[i] < cur[j]:
                cur[j], arg[j] = tot[i], i
        best.append(cur)
        split.append(arg)
    least = min(b[-1] for b in best)
    k = next(k for k, b in enumerate(best) if b[-1] <= (1 + gain) * least)
    if k == 0:
        return ()
    bounds, j = [], r - 1
    for level in range(k, 0, -1):
        i = split[level][j]
        if i < 0:                         # fewer groups suffice at this level
            continue
        bounds.append(i + 1)
        j = i
    edges = [0] + [int(starts[b]) for b in sorted(bounds)] + [need.size]
    return tuple((edges[g + 1] - edges[g], int(need[edges[g]:edges[g + 1]].max()))
                 for g in range(len(edges) - 1))


def window_spans(coupling: Coupling, n: int) -> tuple:
    """(start, stop, cells) of each window group over ``n`` stones: ``Coupling.window_groups``,
    or one group of ``Coupling.window`` (empty groups left out)."""
    if not coupling.window_groups:
        return ((0, n, coupling.window),)
    total = sum(k for k, _ in coupling.window_groups)
    if total != n:
        raise ValueError(f"Coupling.window_groups = {coupling.window_groups}: hold {total} stones; the run has {n}")
    out, start = [], 0
    for k, w in coupling.window_groups:
        if k:
            out.append((start, start + k, w))
        start += k
    return tuple(out)


def check_windows(coupling: Coupling, clumps, dx) -> str | None:
    """Why the windows cannot hold ``clumps`` at ``dx`` (a sentence naming the field and the
    cells needed), or None."""
    need = window_needs(clumps, dx)
    spans = window_spans(coupling, need.size)
    for start, stop, w in spans:
        top = int(need[start:stop].max())
        if w < top:
            k = start + int(np.argmax(need[start:stop]))
            if len(spans) == 1 and not coupling.window_groups:
                return (f"Coupling.window = {w}: the largest stone needs a window of at least {top} cells at "
                        f"dx = {float(dx):g} m (coupling.window_for)")
            return (f"Coupling.window_groups = {coupling.window_groups}: stone {k} needs a window of {top} cells "
                    f"at dx = {float(dx):g} m and its group's is {w} (coupling.window_groups_for)")
    return None


def _origin(x, dx, w):
    """Integer index of the window's first cell per axis (the window is centred on x)."""
    return jnp.floor(x / dx - 0.5 * w + 0.5).astype(jnp.int32)


def _distance(axes, centres, radii, mask):
    """Signed distance phi = min_k (|p - c_k| - r_k) [m] to the union of a stone's spheres at
    the points p of the grid ``axes`` (three coordinate vectors, (m_x, m_y, m_z) points): the
    squared offsets are formed per axis and summed by broadcasting, so a point costs two adds,
    a root and a min per sphere (no (m^3, S, 3) array of offsets). The min runs over the S
    spheres one at a time (S is static), in the loop over the points: a (m^3, S) array of the
    distances would be written and read back for a reduction."""
    sq = [(axes[a][:, None] - centres[None, :, a]) ** 2 for a in range(3)]        # (m_a, S)
    phi = None
    for k in range(radii.shape[-1]):
        d2 = sq[0][:, None, None, k] + sq[1][None, :, None, k] + sq[2][None, None, :, k]
        d = jnp.where(mask[k], jnp.sqrt(d2) - radii[k], jnp.inf)
        phi = d if phi is None else jnp.minimum(phi, d)
    return phi


def _ramp(phi, h):
    t = jnp.clip(0.5 - phi / h, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def bed_fraction(config, coupling: Coupling, centres, radii, dx, chunk: int = 4096):
    """Cell solid fraction [-] of the fixed spheres of a bed, by the same sub-cells and ramp
    as the stones' (the union of the spheres: the least signed distance per sub-cell, so
    overlapping bed spheres are not counted twice). Computed once, on the host side of a
    scene: each sphere visits only the sub-cells of its own small window."""
    n = coupling.subcells
    h = float(dx) / n
    centres = np.asarray(centres, float).reshape(-1, 3)
    radii = np.asarray(radii, float).reshape(-1)
    sub_shape = tuple(s * n for s in config.shape)
    w = math.ceil(2 * float(radii.max()) / h) + 3
    phi = jnp.full(sub_shape, jnp.inf)
    k = jnp.arange(w)

    @jax.jit
    def add(phi, c, r):
        origin = jnp.floor(c / h - 0.5 * w + 0.5).astype(jnp.int32)        # (M, 3)
        idx = []
        for a in range(3):
            i = origin[:, a][:, None] + k[None, :]
            pos = (i + 0.5) * h
            if config.boundaries[a][0] == PERIODIC:
                i = jnp.mod(i, sub_shape[a])
            else:
                i = jnp.where((i >= 0) & (i < sub_shape[a]), i, sub_shape[a])
            idx.append((i, pos))
        (ii, px), (jj, py), (kk, pz) = idx
        d = jnp.sqrt((px[:, :, None, None] - c[:, 0, None, None, None]) ** 2
                     + (py[:, None, :, None] - c[:, 1, None, None, None]) ** 2
                     + (pz[:, None, None, :] - c[:, 2, None, None, None]) ** 2) - r[:, None, None, None]
        full = d.shape
        I, J, K = (jnp.broadcast_to(v, full) for v in (ii[:, :, None, None], jj[:, None, :, None],
                                                        kk[:, None, None, :]))
        return phi.at[I, J, K].min(d, mode="drop")

    for s in range(0, len(radii), chunk):
        phi = add(phi, jnp.asarray(centres[s:s + chunk]), jnp.asarray(radii[s:s + chunk]))
    chi = _ramp(phi, h)
    nx, ny, nz = config.shape
    return chi.reshape(nx, n, ny, n, nz, n).mean(axis=(1, 3, 5))


class Window(NamedTuple):
    """One window group's blocks: its stones ``start:stop`` (static), their window origins
    (B_g, 3) int32, the cell solid fractions (B_g, w, w, w) and the fractions of each stone
    grown by ``Coupling.viscous_shell`` cells (the weight of the viscous force, module
    docstring)."""

    start: int
    stop: int
    origin: jax.Array
    cells: jax.Array
    shell: jax.Array


def _part(tree, g):
    """The stones of window group ``g`` of a per-stone pytree (``Body``, ``Clump``, (B, ...) arrays)."""
    return jax.tree_util.tree_map(lambda v: v[g.start:g.stop], tree)


def _subcell_mean(t, n):
    """The mean over each cell's n^3 sub-cells of ``t`` at the sub-cells (..., w n, w n, w n),
    as a sum of n^3 strided slices: one elementwise loop over the cells. (A reshaped reduction
    runs as a library call, XLA's YNN fusion, whose inputs, the sub-cell array and the
    constants of the ramp's clip, are first written out in full.)"""
    total = 0.0
    for q in itertools.product(range(n), repeat=3):
        total = total + t[..., q[0]::n, q[1]::n, q[2]::n]
    return total / n ** 3


def stone_windows(coupling: Coupling, body, clumps, dx) -> tuple:
    """The ``Window`` of each window group (``window_spans``), in the order of the stones."""
    n = coupling.subcells
    h = dx / n
    out = []
    for start, stop, w in window_spans(coupling, body.x.shape[0]):
        span = Window(start, stop, None, None, None)
        b, c = _part(body, span), _part(clumps, span)
        centres = sphere_positions(b, c.centres)                    # (B_g, S, 3)
        origin = _origin(b.x, dx, w)                               # (B_g, 3)
        sub = (jnp.arange(w * n) + 0.5) / n                        # sub-cell centres in cells

        def one(o, c, r, m, volume, w=w, sub=sub):
            # the smooth indicator chi = S(clip(1/2 - phi / h, 0, 1)) of the union of spheres at
            # the sub-cell centres: the smoothstep S(t) = 3 t^2 - 2 t^3 is continuous with its first
            # derivative, so a is C1 in the pose (a linear ramp has kinks wherever a sub-cell centre
            # enters or leaves it, and a finite difference across one differs from the gradient)
            phi = _distance([(o[a] + sub) * dx for a in range(3)], c, r, m)     # (wn, wn, wn)
            # phi in sub-cells, divided once: both ramps (the stone, the grown stone) read it, and
            # XLA computes a division once where it would copy cheap arithmetic (and hold the S
            # roots apart) into each reader
            phi = phi / h
            a = _subcell_mean(_ramp(phi, 1.0), n)
            # the stone's own volume exactly (the one its mass and buoyancy must share): the
            # interface cells take a + lam a (1 - a), which keeps a in [0, 1] and smooth in the pose
            edge = jnp.sum(a * (1.0 - a))
            lam = (volume / dx ** 3 - jnp.sum(a)) / jnp.where(edge > 0, edge, 1.0)
            a = a + jnp.clip(lam, -1.0, 1.0) * a * (1.0 - a)
            if coupling.viscous_shell == 0:
                return a, a
            return a, _subcell_mean(_ramp(phi - coupling.viscous_shell * n, 1.0), n)

        cells, shell = jax.vmap(one)(origin, centres, c.radii, c.mask, c.volume)
        out.append(Window(start, stop, origin, cells, shell))
    return tuple(out)


def _flat_index(field_shape, kinds, origin, shape):
    """Indices (B, *shape) into the flattened field of ``field_shape`` of the windows of
    ``shape`` at ``origin`` (B, 3): periodic axes wrap; a cell off a bounded axis gets an index
    of at least the field's size, out of range (a scatter drops it, a gather fills it). One
    index per cell, the sum of three per-axis offsets (B, w_a): three index arrays would be
    stacked into (..., 3) tuples for XLA's scatter and gather. The indices are int32, and a
    cell off all three axes sums three sizes: fields up to 715 million cells."""
    size = math.prod(field_shape)
    if 3 * size >= 2 ** 31:
        raise ValueError(f"grid of {field_shape} cells ({size} cells): the stones' windows index at most "
                         f"{(2 ** 31 - 1) // 3} cells (int32)")
    flat, stride = 0, size
    for a in range(3):
        stride //= field_shape[a]
        i = origin[:, a][:, None] + jnp.arange(shape[a])[None, :]                    # (B, w_a)
        n = field_shape[a]
        if kinds[a][0] == PERIODIC:
            off = jnp.mod(i, n) * stride
        else:
            off = jnp.where((i >= 0) & (i < n), i * stride, size)
        flat = flat + _along(off, a)
    return flat


def _along(v, a):
    """(B, w) per-stone values along window axis ``a`` as (B, w_x, w_y, w_z)-broadcastable."""
    return v.reshape(v.shape[:1] + tuple(v.shape[1] if b == a else 1 for b in range(3)))


def _scatter(field_shape, kinds, parts):
    """Add per-stone blocks into a zero array of ``field_shape``: ``parts`` a sequence of
    (origin (B, 3), block (B, wx, wy, wz)), one per window group, one scatter each into the
    same array (joining the groups' indices first costs more than the scatters); periodic
    axes wrap, bounded axes drop what falls outside."""
    out = jnp.zeros(math.prod(field_shape), parts[0][1].dtype)
    for origin, block in parts:
        idx = _flat_index(field_shape, kinds, origin, block.shape[1:]).reshape(-1)
        out = out.at[idx].add(block.reshape(-1), mode="drop")
    return out.reshape(field_shape)


def solid_fraction(config, coupling: Coupling, body, clumps, dx, bed=None):
    """The cell solid fraction a of all stones and of the bed's cell fraction ``bed`` (clipped
    to 1 where they overlap) and the ``Window`` of each window group (``stone_windows``)."""
    windows = stone_windows(coupling, body, clumps, dx)
    a = _scatter(config.shape, config.boundaries, [(g.origin, g.cells) for g in windows])
    if bed is not None:
        a = a + bed
    return jnp.minimum(a, 1.0), windows


def _face_blocks(cells, comp):
    """Per-stone face fractions along ``comp``: the mean of the two cells beside each face,
    (B, ..., w + 1 along comp, ...), zero outside the window."""
    pad = [(0, 0)] * 4
    pad[1 + comp] = (1, 1)
    c = jnp.pad(cells, pad)
    n = c.shape[1 + comp]
    lo = jax.lax.slice_in_dim(c, 0, n - 1, axis=1 + comp)
    hi = jax.lax.slice_in_dim(c, 1, n, axis=1 + comp)
    return 0.5 * (lo + hi)


def _face_positions(origin, shape, comp, dx):
    """World coordinates (B, wx, wy, wz, 3) of a stone's window faces of ``comp``."""
    axes = []
    for a in range(3):
        k = jnp.arange(shape[a])
        base = origin[:, a][:, None] + k[None, :]
        axes.append((base if a == comp else base + 0.5) * dx)
    x = axes[0][:, :, None, None]
    y = axes[1][:, None, :, None]
    z = axes[2][:, None, None, :]
    full = (origin.shape[0],) + tuple(shape)
    return jnp.stack([jnp.broadcast_to(v, full) for v in (x, y, z)], axis=-1)


def face_terms(config, body, windows, dx):
    """Per component c: the face solid fraction a_f and the solid momentum a_f u_s,c summed
    over stones on the stored faces, and per window group (``Window``) the stones' face blocks,
    their positions and the grown stones' face blocks (for the force integral): (a_f, mom,
    ((blocks, xf, shell), ...)). Face j of a window along c is the lower face of cell origin + j,
    which is the stored face index origin + j."""
    out = []
    for c in range(3):
        per, solid, moving = [], [], []
        for g in windows:
            b = _part(body, g)
            w_world = quat_rotate(b.q, b.omega)                    # (B_g, 3)
            blocks = _face_blocks(g.cells, c)                      # (B_g, ...)
            xf = _face_positions(g.origin, blocks.shape[1:], c, dx)
            r = xf - b.x[:, None, None, None, :]
            us = b.v[:, c][:, None, None, None] + jnp.cross(w_world[:, None, None, None, :], r)[..., c]
            per.append((blocks, xf, _face_blocks(g.shell, c)))
            solid.append((g.origin, blocks))
            moving.append((g.origin, blocks * us))
        shape = config.face_shape(c)
        out.append((_scatter(shape, config.boundaries, solid), _scatter(shape, config.boundaries, moving), tuple(per)))
    return out


def blend(u_star, faces, rho_s, rho_fluid_faces, relax=None):
    """(5) on every face: the predicted velocity pulled to the rigid velocity by a_f. Returns
    the blended velocity and, per face, the share q of the slip u* - u_s that the stone's part
    of the face gives up (its impulse per unit solid mass is q (u* - u_s), ``exchange_force``).

    With k = (1 - a_f) rho_fl / (a_f rho_s + (1 - a_f) rho_fl), (5) merges the face's solid
    and fluid shares into one velocity, u = (1 - k) U_s + k u*, U_s the face's rigid velocity
    (its rigid momentum over a_f): an inelastic merge, once per step (``relax`` = None, q = k).

    ``relax`` = (c, nu, dt, dx): the merge as a relaxation of the two shares towards each
    other over the time tau = c dx^2 / nu (``Coupling.merge_viscous`` = c): the step carries
    out the part theta = 1 - exp(-dt/tau) of it,

        u = u* + theta (1 - k) (U_s - u*),   q = theta k.

    Why: merged once per step, the shares exchange momentum at a rate that grows as dt falls
    (every step merges them anew), so the no-slip of a partly solid cell and the drag depend
    on the step (README, Known limits). Relaxed over a time set by the cell and the viscosity,
    the exchange per second does not depend on dt, and the water reaches into the diffuse layer a
    fixed part of a cell, about sqrt(c) dx: c places the surface where it acts (calibrated on
    the settling sphere, README). A fully solid face (k = 0) stays rigid. Where the flow
    crosses a cell faster than tau (``slip_speed`` tau / dx above ``Coupling.max_merge_cells``)
    the surface turns porous and the step sets the POROUS_STONE bit."""
    u, q = [], []
    for c in range(3):
        a_f, mom = faces[c][:2]
        a_f = jnp.minimum(a_f, 1.0)
        rf = rho_fluid_faces[c]
        den = a_f * rho_s + (1.0 - a_f) * rf
        pulled = rho_s * mom / den                   # (1 - k) U_s
        keep = (1.0 - a_f) * rf / den                # k
        if relax is None:
            u.append(pulled + keep * u_star[c])
            q.append(keep)
            continue
        number, nu, dt, dx = relax
        solid = (1.0 - keep) > 1e-9                  # elsewhere u = u*; the safe branch keeps gradients finite
        slip = u_star[c] - pulled / jnp.where(solid, 1.0 - keep, 1.0)
        theta = jnp.where(keep > 0, -jnp.expm1(-dt * nu / (number * dx * dx)), 1.0)
        u.append(u_star[c] - theta * (1.0 - keep) * jnp.where(solid, slip, 0.0))
        q.append(theta * keep)
    return tuple(u), tuple(q)


def slip_speed(u_star, faces):
    """The largest speed [m/s] of the predicted flow relative to the rigid velocity on the
    partly solid faces (0 < a_f < 1), where the relaxed merge of ``blend`` acts: sqrt of the
    sum over the axes of each component's largest |u* - U_s|, an upper bound of the slip's
    magnitude at any face. The water crosses |u* - U_s| tau / dx cells of the diffuse surface
    in the merge's time tau (the step's POROUS_STONE check). Relative to the stone, so a stone
    carried with the flow is not porous however fast both move."""
    top = []
    for c in range(3):
        a_f, mom = faces[c][:2]
        part = (a_f > 0) & (a_f < 1)
        slip = u_star[c] - mom / jnp.where(part, a_f, 1.0)
        top.append(jnp.max(jnp.where(part, jnp.abs(slip), 0.0)))
    return jnp.sqrt(sum(t * t for t in top))


def return_velocity(config, body, windows, faces, residual, rho_fluid_faces, dx, dt, ridge: float = 1e-7,
                    region: str = "window"):
    """The velocity increment per component (face arrays) that hands the residual force and
    torque ``residual`` = (R, T), (B, 3) each [N, N m], back to the fluid over one step (the
    balanced force of the module docstring): the fluid's momentum grows by R dt exactly and its
    angular momentum about each stone's centre by T dt (to the relative ``ridge``).

    Each stone's share goes to the faces of its ``region``: "window" (default), every face of
    a window of ``Coupling.window`` cells around the stone (the largest stone's, whatever the
    stone's window group) that holds no solid, by density (w = rho_fl / max rho_fl over the window
    where the face fraction of all stones and the bed is 0, else 0: the water, not the air over
    it, whose velocity a share by volume would jerk as much); "shell", the faces of its viscous
    shell outside the stone, with the weight w = max(s - a, 0) (s the grown stone's fraction, a
    the stone's). The share goes as a rigid motion of the region's water, per face of component c

        du = w (alpha_c + (beta x r')_c),   r' = x_f - x_G - (the region's centroid of c),

    alpha_c = R_c dt / m_c (m_c = sum w rho_fl dx^3) the uniform part, which carries R, and beta
    a rotation about the centroids of the region's faces, which carries no momentum: it solves
    J beta = T dt - (the uniform part's angular momentum), J = sum w rho_fl dx^3 g g^T with
    g = r' x e_c, positive definite for a region around the stone (``ridge`` times its mean
    eigenvalue is added, so a region cut to a plane by the bed stays solvable). T = None: the
    uniform part alone (``Coupling.return_torque`` off). Boundary faces, set by their condition,
    take none."""
    force, torque = residual
    vol = dx ** 3
    eye = jnp.eye(3, dtype=body.x.dtype)
    # no weight outside a bounded domain (the scatter drops those faces) nor on its boundary
    # faces, whose velocity the boundary condition sets: rf = 0 there
    rho = []
    for c in range(3):
        rf = jnp.broadcast_to(rho_fluid_faces[c], config.face_shape(c))
        if config.boundaries[c][0] != PERIODIC:
            rf = rf.at[(slice(None),) * c + (jnp.array([0, -1]),)].set(0.0)
        rho.append(rf)
    moves = [[] for _ in range(3)]                   # per component, (origin, du) of each group
    big = config.coupling.window
    if region == "window":
        # the window of the largest stone (``Coupling.window``) around each stone, whatever its
        # group's window (README: regions sized to each stone were tried): one batch of all stones
        windows = (Window(0, body.x.shape[0], None, None, None),)
    for k, win in enumerate(windows):
        x, f = _part(body.x, win), _part(force, win)
        parts, J, spin = [], 0.0, 0.0 if torque is None else -_part(torque, win) * dt
        origin = _origin(x, dx, big) if region == "window" else win.origin
        for c in range(3):
            if region == "window":
                shape = tuple(big + (a == c) for a in range(3))
                xf = _face_positions(origin, shape, c, dx) if torque is not None else None
            else:
                blocks, xf, shell = faces[c][2][k]
                shape = blocks.shape[1:]
            rf = _gather(rho[c], config.boundaries, origin, shape)
            if region == "window":   # the clear water by density: the air over a surface takes almost none
                solid = _gather(faces[c][0], config.boundaries, origin, shape)
                w = jnp.where(solid > 0, 0.0, rf / jnp.maximum(jnp.max(rf, axis=(1, 2, 3), keepdims=True), 1e-30))
            else:
                w = jnp.where(rf > 0, jnp.maximum(shell - blocks, 0.0), 0.0)
            m = w * rf * vol                                                         # (B_g, w, w, w)
            mass = jnp.sum(m, axis=(1, 2, 3))                                        # (B_g,)
            safe = jnp.where(mass > 0, mass, 1.0)
            alpha = f[:, c] * dt / safe
            if torque is None:
                parts.append((w, alpha, None))
                continue
            r = xf - x[:, None, None, None, :]
            centroid = jnp.sum(m[..., None] * r, axis=(1, 2, 3)) / safe[:, None]    # (B_g, 3)
            g = jnp.cross(r - centroid[:, None, None, None, :], eye[c])              # r' x e_c
            J = J + jnp.einsum("b...i,b...j,b...->bij", g, g, m)
            spin = spin + jnp.cross(centroid, eye[c]) * (mass * alpha)[:, None]      # uniform part's
            parts.append((w, alpha, g))
        if torque is None:
            for c, (w, alpha, _) in enumerate(parts):
                moves[c].append((origin, w * alpha[:, None, None, None]))
            continue
        scale = jnp.trace(J, axis1=1, axis2=2) / 3.0
        J = J + (ridge * scale + jnp.where(scale > 0, 0.0, 1.0))[:, None, None] * eye
        beta = jnp.linalg.solve(J, -spin[..., None])[..., 0]                         # (B_g, 3)
        for c, (w, alpha, g) in enumerate(parts):
            moves[c].append((origin, w * (alpha[:, None, None, None] + jnp.einsum("b...i,bi->b...", g, beta))))
    return tuple(_scatter(config.face_shape(c), config.boundaries, moves[c]) for c in range(3))


def _gather(field, kinds, origin, shape):
    """The per-stone windows (B, *shape) of a field at ``origin`` (periodic wrap; zero where
    a bounded axis is left)."""
    return jnp.take(field.reshape(-1), _flat_index(field.shape, kinds, origin, shape), mode="fill", fill_value=0.0)


def fluid_force(config, body, windows, faces, pressure_density, viscous_density, dx):
    """(10)-(11): force [N] and torque about the centre of gravity [N m] per stone, (B, 3)
    each, from the pressure force density -grad P (weighted by the solid fraction) and the
    viscous force density rho (nu + nu_t) lap u (weighted by the grown stone) on the faces of
    each component [N/m^3]."""
    vol = dx ** 3
    forces, torques = [], []
    for k, win in enumerate(windows):
        x = _part(body.x, win)
        F, torque = [], jnp.zeros_like(x)
        for c in range(3):
            blocks, xf, shell = faces[c][2][k]
            fp = _gather(pressure_density[c], config.boundaries, win.origin, blocks.shape[1:])
            fv = _gather(viscous_density[c], config.boundaries, win.origin, blocks.shape[1:])
            wf = (blocks * fp + shell * fv) * vol                    # force on each face's share
            F.append(jnp.sum(wf, axis=(1, 2, 3)))
            r = xf - x[:, None, None, None, :]
            # (r x e_c) f_c = r x (f_c e_c)
            e = jnp.zeros(3, r.dtype).at[c].set(1.0)
            torque = torque + jnp.sum(jnp.cross(r, e) * wf[..., None], axis=(1, 2, 3))
        forces.append(jnp.stack(F, axis=-1))
        torques.append(torque)
    return _joined(forces), _joined(torques)


def _joined(parts):
    """Per-group (B_g, ...) arrays as one (B, ...) array in the stones' order."""
    return parts[0] if len(parts) == 1 else jnp.concatenate(parts, axis=0)


def check_stones_in_domain(config, params, stones):
    """Host checks before any compute: the window holds every stone, no stone is smaller
    than a cell (D/dx >= 1), and every stone lies inside the bounded extent of the domain."""
    clumps = params.stones.clumps
    dx = float(params.dx)
    why = check_windows(config.coupling, clumps, dx)
    if why:
        raise ValueError(why)
    d = np.asarray(clumps.diameter)
    small = np.nonzero(d / dx < 1)[0]
    if small.size:
        k = int(small[0])
        raise ValueError(f"stone {k}: nominal diameter {d[k]:.4g} m is below the cell size dx = {dx:g} m "
                         f"(D/dx = {d[k] / dx:.3g}); the solid fraction needs D/dx >= 1")
    dem = config.stones
    for a in range(3):
        for side, kind in enumerate(config.boundaries[a]):
            if side == 0 or kind == PERIODIC or kind == "outflow":
                continue
            want = config.shape[a] * dx
            if abs(dem.hi[a] - want) > 1e-6 * want:       # float32 round-off
                raise ValueError(f"DEMConfig.hi[{a}] = {dem.hi[a]:.6g} m: the fluid's {'xyz'[a]}+ face ({kind}) is "
                                 f"at {want:.6g} m, and the stones' contact wall there is taken from the DEM box; "
                                 f"make them equal")
    for a in range(3):
        if dem.periodic[a]:
            want = config.shape[a] * dx
            if abs(dem.lo[a]) > 1e-6 * want or abs(dem.hi[a] - want) > 1e-6 * want:
                raise ValueError(f"DEMConfig.lo[{a}], hi[{a}] = {dem.lo[a]:.6g}, {dem.hi[a]:.6g} m: a periodic "
                                 f"axis of the stones must span the fluid's period [0, {want:.6g}] m")
    x = np.asarray(sphere_positions(stones.body, clumps.centres))
    r = np.asarray(clumps.radii)
    m = np.asarray(clumps.mask)
    for a in range(3):
        if config.boundaries[a][0] == PERIODIC:
            continue
        length = config.shape[a] * dx
        lo = np.where(m, x[..., a] - r, np.inf).min(axis=1)
        hi = np.where(m, x[..., a] + r, -np.inf).max(axis=1)
        bad = np.nonzero((lo < 0) | (hi > length))[0]
        if bad.size:
            k = int(bad[0])
            raise ValueError(f"stone {k}: reaches {'xyz'[a]} in [{lo[k]:.4g}, {hi[k]:.4g}] m, outside the domain "
                             f"[0, {length:.4g}] m along {'xyz'[a]} (body.x = {np.asarray(stones.body.x[k]).tolist()})")


def exchange_force(config, body, windows, faces, u_old, u_star, u_new, rho_s, rho_fluid_faces, gravity,
                   a_covered, dx, dt, merged=None):
    """Force [N] and torque [N m] per stone, (B, 3) each: the momentum the step moves between
    the water and each stone's region, so that water plus stones conserve momentum exactly.

    Per face of the stone's window, with a its solid fraction, rho_fl the fluid density and
    u^n, u*, u^{n+1} the velocity before, after the predictor and after the projection:

        F dt = sum a rho_s (u^{n+1} - u_s) + a rho_fl (u* - u^n - dt g) + a_covered rho_fl u^n,

    the first term the blend (5) and the projection inside the stone (its pressure: -grad P
    of (10)), the second the predictor's pressure, viscous and advective fluxes into the
    stone's region (the rest of (10)), without the weight of the water the stone displaces,
    and the third the water on the faces the stone moves into, which joins it (a_covered =
    a^n - a^{n-1}, negative where it moves out). a_covered is a global field, and a window
    may hold other stones, or their windows a stone that is out of play: each face's a_covered
    goes to the stones by their shares s / sum s of the grown stone s (``Coupling.viscous_shell``
    cells beyond the surface, which hold the faces a stone leaves in a step), so that no face is
    counted twice and a stone out of play (s = 0) takes none. Counted once per window, the
    water that a passing stone covered in a neighbour's window went to both, and the balanced
    force handed that twice-counted momentum back to the water: in a fed channel at 0.02 m cells,
    where the stones waiting for their turn sit in the insertion region, jets of 6 to 13 m/s
    formed beside stones moving with the water. With the relaxed merge (``merged`` = the blended velocity and
    the share q of ``blend``) the first term is a rho_s ((u^{n+1} - u_blend) + q (u* - u_s)):
    the projection's change plus the impulse the merge took from the stone's share."""
    vol = dx ** 3
    forces, torques = [], []
    total = []                # per component: the grown stones' fractions of all groups on the faces
    for c in range(3):
        total.append(_scatter(config.face_shape(c), config.boundaries,
                              [(win.origin, faces[c][2][k][2]) for k, win in enumerate(windows)]))
    for k, win in enumerate(windows):
        b = _part(body, win)
        w_world = quat_rotate(b.q, b.omega)
        F, torque = [], jnp.zeros_like(b.x)
        for c in range(3):
            blocks, xf, grown = faces[c][2][k]
            shape = blocks.shape[1:]
            g = lambda field: _gather(field, config.boundaries, win.origin, shape)
            held = g(total[c])
            share = jnp.where(held > 0, grown / jnp.where(held > 0, held, 1.0), 0.0)
            r = xf - b.x[:, None, None, None, :]
            us = b.v[:, c][:, None, None, None] + jnp.cross(w_world[:, None, None, None, :], r)[..., c]
            rf = rho_fluid_faces[c]
            rf = g(jnp.broadcast_to(rf, config.face_shape(c))) if jnp.ndim(rf) else rf
            uo = g(u_old[c])
            if merged is None:          # the merge (5): the solid share ends at u^{n+1}
                solid = g(u_new[c]) - us
            else:                       # the relaxed merge: the projection's change plus q (u* - u_s)
                u_b, q = merged[0][c], merged[1][c]
                solid = g(u_new[c]) - g(u_b) + g(q) * (g(u_star[c]) - us)
            dp = (blocks * (rho_s * solid + rf * (g(u_star[c]) - uo - dt * gravity[c]))
                  + share * g(a_covered[c]) * rf * uo) * (vol / dt)
            F.append(jnp.sum(dp, axis=(1, 2, 3)))
            e = jnp.zeros(3, r.dtype).at[c].set(1.0)
            torque = torque + jnp.sum(jnp.cross(r, e) * dp[..., None], axis=(1, 2, 3))
        forces.append(jnp.stack(F, axis=-1))
        torques.append(torque)
    return _joined(forces), _joined(torques)
