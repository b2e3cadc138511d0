"""Standard VOF advection tests with prescribed velocity: the time-reversed single vortex
(Basilisk's ``reversed.c``; Rider & Kothe 1998) and Zalesak's (1979) slotted disk. They
exercise the transport (6) alone, with face velocities from a stream function on the cell
corners so that the discrete divergence is zero to round-off.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ..config import Config
from .vof import advect_fraction

PERIODIC = ("periodic", "periodic")
WALL = ("free_slip", "free_slip")


def cell_fractions(inside, n, lo, size, samples=16):
    """Fraction of each cell of an n x n grid over [lo, lo + size]^2 where ``inside(x, y)``
    holds, by ``samples``^2 points per cell."""
    h = size / n
    s = (np.arange(samples) + 0.5) / samples
    x = lo + (np.arange(n)[:, None] + s[None, :]).reshape(-1) * h
    xx, yy = np.meshgrid(x, x, indexing="ij")
    return inside(xx, yy).reshape(n, samples, n, samples).mean(axis=(1, 3))


def _faces_from_stream(psi_corners, h):
    """x and y face velocities of a 2-D grid from psi on the (n+1)^2 corners."""
    u = (psi_corners[:, 1:] - psi_corners[:, :-1]) / h  # (n+1, n): x faces
    v = -(psi_corners[1:, :] - psi_corners[:-1, :]) / h  # (n, n+1): y faces
    return u, v


def reversed_vortex(n, scheme, period=15.0, cfl=0.5, radius=0.2, centre=(-0.2, -0.236338), max_dt=0.1):
    """Time-reversed single vortex on [-0.5, 0.5]^2, set up as Basilisk's ``reversed.c``:
    psi = -1.5 sin(2 pi t/T) sin((x + 1/2) pi) sin((y + 1/2) pi)/pi with u = -dpsi/dy,
    v = dpsi/dx, and a step of ``cfl`` cells for the fastest face at the step's start
    (at most ``max_dt``). Returns ((f(0), f(T)), steps)."""
    cfg = Config((n, n, 1), boundaries=(WALL, WALL, PERIODIC), vof=scheme, free_surface=True)
    h = 1.0 / n
    c = np.linspace(-0.5, 0.5, n + 1)
    xc, yc = np.meshgrid(c, c, indexing="ij")
    u0, v0 = _faces_from_stream(1.5 * np.sin((xc + 0.5) * np.pi) * np.sin((yc + 0.5) * np.pi) / np.pi, h)
    vmax = max(np.abs(u0).max(), np.abs(v0).max())
    f0 = cell_fractions(lambda x, y: (x - centre[0]) ** 2 + (y - centre[1]) ** 2 < radius**2, n, -0.5, 1.0)
    times = [0.0]
    while times[-1] < period * (1 - 1e-12):
        t = times[-1]
        speed = vmax * abs(np.sin(2 * np.pi * t / period))
        times.append(min(t + min(max_dt, cfl * h / max(speed, 1e-300)), period))
    times = np.asarray(times)
    factors = np.sin(2 * np.pi * times[:-1] / period)
    return _run(cfg, f0, factors, np.diff(times), (u0, v0), h), len(times) - 1


def zalesak(n, scheme, cfl=0.4):
    """Zalesak's slotted disk, one revolution in the unit box: returns ((f(0), f(T)), steps)."""
    cfg = Config((n, n, 1), boundaries=(WALL, WALL, PERIODIC), vof=scheme, free_surface=True)
    h = 1.0 / n
    c = np.linspace(0.0, 1.0, n + 1)
    xc, yc = np.meshgrid(c, c, indexing="ij")
    # u = 2 pi (0.5 - y), v = 2 pi (x - 0.5): psi = -pi ((x - .5)^2 + (y - .5)^2)
    u0, v0 = _faces_from_stream(-np.pi * ((xc - 0.5) ** 2 + (yc - 0.5) ** 2), h)

    def disk(x, y):
        circle = (x - 0.5) ** 2 + (y - 0.75) ** 2 < 0.15**2
        slot = (np.abs(x - 0.5) < 0.025) & (y < 0.85)
        return circle & ~slot

    f0 = cell_fractions(disk, n, 0.0, 1.0)
    vmax = 2 * np.pi * 0.5 * np.sqrt(2)
    steps = int(np.ceil(1.0 / (cfl * h / vmax)))
    return _run(cfg, f0, np.ones(steps), np.full(steps, 1.0 / steps), (u0, v0), h), steps


@functools.partial(jax.jit, static_argnames=("scheme", "kinds"))
def advect_many(f, uv, factors, dts, h, scheme, kinds):
    """Advect f with the face velocities ``factors[k] * uv`` over steps ``dts[k]`` (jitted;
    compiled once per scheme, boundary kinds and array shapes)."""
    w = jnp.zeros(f.shape, f.dtype)

    def body(carry, x):
        f, k = carry
        s, dt = x
        f = advect_fraction(scheme, f, (s * uv[0], s * uv[1], w), dt, h, kinds, {}, k % 2 == 1)
        return (f, k + 1), None

    return jax.lax.scan(body, (f, 0), (factors, dts))[0][0]


def _run(cfg, f0, factors, dts, uv, h):
    dtype = jnp.result_type(float)
    f0 = jnp.asarray(f0, dtype)[:, :, None]
    uv = tuple(jnp.asarray(c, dtype)[:, :, None] for c in uv)
    out = advect_many(f0, uv, jnp.asarray(factors, dtype), jnp.asarray(dts, dtype), jnp.asarray(h, dtype),
                      cfg.vof, cfg.boundaries)
    return np.asarray(f0)[:, :, 0], np.asarray(out)[:, :, 0]
