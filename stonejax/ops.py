"""Finite-difference stencils on the MAC grid: divergence, gradient, Laplacian and
interpolation between faces and centres.

These are the discrete operators of continuity (1) and of the pressure and viscous terms
of the one-fluid momentum equation (2). All are second-order central differences on
uniform cubic cells of size ``dx``. Storage follows ``stonejax.boundaries``.

Padded arrays: stencils that need neighbours across a boundary work on an array padded by
``W`` ghost layers on every axis (``boundaries.pad_velocity_component``); ``window``
reads a block of it by its offset from the stored origin, so a stencil is written once for
all boundary kinds.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from .boundaries import PERIODIC, pad_cells, pressure_sign


def window(padded, width, start, length):
    """Block of a padded array: ``start`` and ``length`` per axis, in stored indices
    (``start`` may be negative, down to ``-width``)."""
    s = [width + st for st in start]
    return jax.lax.slice(padded, s, [a + n for a, n in zip(s, length)])


def offset(axis, k, base=(0, 0, 0)):
    s = list(base)
    s[axis] += k
    return tuple(s)


def diff(a, axis):
    """Forward difference a[i + 1] - a[i] along ``axis`` (length shrinks by one)."""
    n = a.shape[axis]
    return jax.lax.slice_in_dim(a, 1, n, axis=axis) - jax.lax.slice_in_dim(a, 0, n - 1, axis=axis)


def divergence(u, kinds, dx):
    """Cell-centred divergence of the stored face velocity ``u = (ux, uy, uz)``; (1)."""
    out = 0.0
    for d in range(3):
        if kinds[d][0] == PERIODIC:
            out = out + (jnp.roll(u[d], -1, axis=d) - u[d])
        else:
            out = out + diff(u[d], d)
    return out / dx


def gradient(p, kinds, dx):
    """Face gradient of a cell field, zero-gradient at walls and inflow, p = 0 at outflow
    faces. Returns the three stored face arrays."""
    out = []
    for d in range(3):
        if kinds[d][0] == PERIODIC:
            out.append((p - jnp.roll(p, 1, axis=d)) / dx)
        else:
            sign = pressure_sign(kinds)
            lo = sign(d, 0) * jax.lax.slice_in_dim(p, 0, 1, axis=d)
            n = p.shape[d]
            hi = sign(d, 1) * jax.lax.slice_in_dim(p, n - 1, n, axis=d)
            out.append(diff(jnp.concatenate([lo, p, hi], axis=d), d) / dx)
    return tuple(out)


def cell_to_faces(a, kinds):
    """Arithmetic mean of the two cells beside each stored face (even reflection at
    non-periodic boundaries). Returns the three face arrays."""
    padded = pad_cells(a, kinds, 1)
    out = []
    for d in range(3):
        n = a.shape
        length = list(n)
        if kinds[d][0] != PERIODIC:
            length[d] += 1
        out.append(0.5 * (window(padded, 1, offset(d, -1), length) + window(padded, 1, (0, 0, 0), length)))
    return tuple(out)


def faces_to_cells(u, kinds):
    """Velocity at cell centres: mean of the two faces of each cell, per component."""
    out = []
    for d in range(3):
        if kinds[d][0] == PERIODIC:
            out.append(0.5 * (u[d] + jnp.roll(u[d], -1, axis=d)))
        else:
            n = u[d].shape[d]
            out.append(0.5 * (jax.lax.slice_in_dim(u[d], 0, n - 1, axis=d)
                              + jax.lax.slice_in_dim(u[d], 1, n, axis=d)))
    return tuple(out)


def laplacian_padded(padded, width, shape, dx):
    """7-point Laplacian of a padded field, evaluated on the stored block of ``shape``."""
    zero = (0, 0, 0)
    c = window(padded, width, zero, shape)
    out = -6.0 * c
    for d in range(3):
        out = out + window(padded, width, offset(d, 1), shape) + window(padded, width, offset(d, -1), shape)
    return out / dx**2
