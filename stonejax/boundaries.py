"""Boundary kinds of the staggered grid and the ghost values they imply.

The momentum equation (2) and continuity (1) are solved on a MAC grid whose six faces each
carry one kind:

``periodic``   both faces of an axis, or neither.
``no_slip``    wall; normal velocity 0, tangential velocity equal to the wall's
               (``Params.wall_velocity``, which makes a lid). Tangential ghosts are the
               quadratic extrapolation through the wall value, so the wall shear stress is
               second-order accurate and a Poiseuille profile is exact.
``free_slip``  wall; normal velocity 0, zero tangential stress (even reflection).
``inflow``     prescribed normal velocity (``Params.inflow``), tangential velocity 0.
``outflow``    zero-gradient velocity (the face takes the velocity of the face inside it)
               and the projection's correction zero on the face; no level is held: the
               pressure of the last cells follows their own water (tests/test_channel.py).

Storage convention (shared by every module): the face-normal component along axis ``d``
has ``n_d + 1`` entries on a non-periodic axis (both boundary faces are stored) and
``n_d`` on a periodic one. Entry ``m`` sits at ``x_d = m dx``, between cells ``m - 1`` and
``m``. Tangential components and cell fields are stored at cell centres
``(i + 1/2) dx``.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

PERIODIC = "periodic"
NO_SLIP = "no_slip"
FREE_SLIP = "free_slip"
INFLOW = "inflow"
OUTFLOW = "outflow"
KINDS = (PERIODIC, NO_SLIP, FREE_SLIP, INFLOW, OUTFLOW)
WALLS = (NO_SLIP, FREE_SLIP)
FACE_NAMES = (("x-", "x+"), ("y-", "y+"), ("z-", "z+"))


def face_index(name: str) -> tuple[int, int]:
    """``'x-'`` -> (axis 0, side 0) and so on."""
    for axis, pair in enumerate(FACE_NAMES):
        if name in pair:
            return axis, pair.index(name)
    raise ValueError(f"face name {name!r} is not one of x-, x+, y-, y+, z-, z+")


def layer(a, axis, k, side):
    """Entry ``k`` counted inward from the boundary of ``side`` (keeps the axis)."""
    n = a.shape[axis]
    i = k if side == 0 else n - 1 - k
    idx = [slice(None)] * a.ndim
    idx[axis] = slice(i, i + 1)
    return a[tuple(idx)]


def _periodic_ghosts(a, axis, width):
    """Periodic ghost blocks (below, above): the ``width`` entries from the far side of each
    end, indexed modulo n where the axis is thinner than the band."""
    n = a.shape[axis]
    if n < width:
        return tuple(jnp.take(a, jnp.arange(lo, lo + width) % n, axis=axis) for lo in (-width, n))
    return jax.lax.slice_in_dim(a, n - width, n, axis=axis), jax.lax.slice_in_dim(a, 0, width, axis=axis)


def pad_axes(a, kinds, width, ghosts):
    """Pad every axis of ``a`` by ``width`` layers: wrapped on a periodic axis, elsewhere the
    layers ``ghosts(a, axis, side, kind)`` lists, nearest the boundary first.

    The axes are padded in turn, each axis's ghosts computed from the array already padded
    along the axes before it (so edges and corners follow from the faces). The result is one
    padded array whose ghost slabs are written in place: padded by concatenation instead,
    XLA rewrote every slice of it that a stencil reads into a concatenation of its own, a copy
    of the whole array per slice (the fed channel's step needed 7.8 against 4.8 GiB;
    benchmarks/results/benchmark_record.md, Ghost layers)."""
    shape = a.shape
    out = jax.lax.pad(a, jnp.zeros((), a.dtype), [(width, width, 0)] * a.ndim)
    for axis in range(3):
        n = shape[axis]
        # axes before ``axis`` already padded (whole), those after still interior only
        box = lambda span: tuple(slice(None) if ax < axis else span if ax == axis else slice(width, width + shape[ax])
                                 for ax in range(3))
        view = out[box(slice(width, width + n))]
        lo, hi = kinds[axis]
        if lo == PERIODIC:
            below, above = _periodic_ghosts(view, axis, width)
        else:
            below, above = (jnp.concatenate(g, axis=axis) for g in
                            (ghosts(view, axis, 0, lo)[::-1], ghosts(view, axis, 1, hi)))
        out = out.at[box(slice(0, width))].set(below)
        out = out.at[box(slice(width + n, 2 * width + n))].set(above)
    return out


def pad_velocity_component(u, comp, kinds, wall_velocity, width):
    """Pad one stored velocity component with ``width`` ghost layers on every axis.

    Args:
      u: stored face array of component ``comp``.
      kinds: per axis, the (lower, upper) boundary kinds.
      wall_velocity: array (3, 2, 3): axis, side, velocity component of each wall [m/s].
      width: number of ghost layers (1 or 2).
    """
    def ghosts(u, axis, side, kind):
        if comp == axis:  # boundary face is stored: reflect about it or hold it
            b = layer(u, axis, 0, side)
            return [2 * b - layer(u, axis, k, side) if kind in WALLS else b for k in range(1, width + 1)]
        if kind == NO_SLIP:
            w = wall_velocity[axis, side, comp]
            u0, u1 = layer(u, axis, 0, side), layer(u, axis, 1, side)
            return [(8 * w - 6 * u0 + u1) / 3] + [2 * w - layer(u, axis, k - 1, side) for k in range(2, width + 1)]
        if kind == FREE_SLIP:
            return [layer(u, axis, k, side) for k in range(width)]
        if kind == INFLOW:
            return [-layer(u, axis, k, side) for k in range(width)]
        return [layer(u, axis, 0, side)] * width  # outflow

    return pad_axes(u, kinds, width, ghosts)


def pad_cells(a, kinds, width=1, sign=None):
    """Pad a cell-centred field: wrap on periodic axes, even reflection elsewhere.

    ``sign`` optionally maps (axis, side) -> -1 for an odd reflection (Dirichlet zero at the
    face), used for the pressure at outflow faces.
    """
    def ghosts(a, axis, side, kind):
        s = 1.0 if sign is None else sign(axis, side)
        return [s * layer(a, axis, k, side) for k in range(width)]

    return pad_axes(a, kinds, width, ghosts)


def pressure_sign(kinds):
    """Ghost sign for the pressure: odd (-1) at outflow faces, even (+1) elsewhere."""
    return lambda axis, side: -1.0 if kinds[axis][side] == OUTFLOW else 1.0


def apply_velocity_bc(u, kinds, inflow):
    """Set the stored boundary faces of the normal components: 0 at walls, the inflow
    profile at inflow faces, zero-gradient at outflow faces. Returns a new tuple."""
    out = []
    for comp in range(3):
        a = u[comp]
        lo, hi = kinds[comp]
        if lo != PERIODIC:
            n = a.shape[comp]
            for side, kind in ((0, lo), (1, hi)):
                idx = [slice(None)] * 3
                idx[comp] = 0 if side == 0 else n - 1
                if kind in WALLS:
                    val = 0.0
                elif kind == INFLOW:
                    val = inflow[FACE_NAMES[comp][side]].astype(a.dtype)
                else:
                    inner = list(idx)
                    inner[comp] = 1 if side == 0 else n - 2
                    val = a[tuple(inner)]
                a = a.at[tuple(idx)].set(val)
        out.append(a)
    return tuple(out)


def face_shape(shape, kinds, comp):
    """Stored shape of the face-normal component ``comp``."""
    s = list(shape)
    if kinds[comp][0] != PERIODIC:
        s[comp] += 1
    return tuple(s)
