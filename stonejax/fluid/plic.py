"""Geometry of piecewise-linear interfaces (PLIC) in a unit cube, for the VOF scheme of (6).

A plane m . x = alpha cuts the unit cube; ``plane_volume`` is the volume on the side
m . x <= alpha (the liquid), after Scardovelli & Zaleski (2000, J. Comput. Phys. 164,
228-237): reflect to m >= 0, normalise to m1 + m2 + m3 = 1, use V(alpha) = 1 - V(1 - alpha)
above one half, and take the closed form of the region that alpha lies in. Degenerate
normals (one or two components zero, the 2-D and 1-D cases) are the limits of the same
formulas, selected so that no branch divides by zero.

``plane_alpha`` inverts it: 24 bisection steps, then one Newton step from their midpoint
held constant, so the value converges quadratically (to about 1e-14) and the derivative is
the implicit-function one, d alpha / d f = 1 / (dV / d alpha).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp


def _safe(x):
    return jnp.where(x > 0, x, 1.0)


def _volume_sorted(m1, m2, m3, a):
    """Volume below the plane for 0 <= m1 <= m2 <= m3, m1 + m2 + m3 = 1, 0 <= a <= 1/2."""
    m12 = m1 + m2
    v1 = a**3 / _safe(6 * m1 * m2 * m3)
    v2 = a * (a - m1) / _safe(2 * m2 * m3) + m1**2 / _safe(6 * m2 * m3)
    v3 = (a**2 * (3 * m12 - a) + m1**2 * (m1 - 3 * a) + m2**2 * (m2 - 3 * a)) / _safe(6 * m1 * m2 * m3)
    v4a = (a**2 * (3 - 2 * a) + m1**2 * (m1 - 3 * a) + m2**2 * (m2 - 3 * a) + m3**2 * (m3 - 3 * a)) \
        / _safe(6 * m1 * m2 * m3)
    v4b = (2 * a - m12) / _safe(2 * m3)
    return jnp.where(a < m1, v1, jnp.where(a < m2, v2, jnp.where(a < jnp.minimum(m12, m3), v3,
                                                                  jnp.where(m3 < m12, v4a, v4b))))


def _normalise(m, alpha):
    """Reflect to m >= 0 (shifting alpha) and scale to sum 1. m: (..., 3)."""
    alpha = alpha - jnp.sum(jnp.minimum(m, 0.0), axis=-1)
    m = jnp.abs(m)
    s = jnp.sum(m, axis=-1)
    s = jnp.where(s > 0, s, 1.0)
    return m / s[..., None], alpha / s


def plane_volume(m, alpha):
    """Fraction of the unit cube where m . x <= alpha. m: (..., 3), alpha: (...)."""
    m, a = _normalise(m, alpha)
    a = jnp.clip(a, 0.0, 1.0)
    ms = jnp.sort(m, axis=-1)
    upper = a > 0.5
    ah = jnp.where(upper, 1.0 - a, a)
    v = _volume_sorted(ms[..., 0], ms[..., 1], ms[..., 2], ah)
    return jnp.clip(jnp.where(upper, 1.0 - v, v), 0.0, 1.0)


def plane_alpha(m, f, iterations=24):
    """alpha such that plane_volume(m, alpha) = f, for 0 < f < 1."""
    lo = jnp.sum(jnp.minimum(m, 0.0), axis=-1)
    hi = jnp.sum(jnp.maximum(m, 0.0), axis=-1)
    m_c, f_c = jax.lax.stop_gradient(m), jax.lax.stop_gradient(f)

    def body(_, bracket):
        lo, hi = bracket
        mid = 0.5 * (lo + hi)
        below = plane_volume(m_c, mid) < f_c
        return jnp.where(below, mid, lo), jnp.where(below, hi, mid)

    lo, hi = jax.lax.fori_loop(0, iterations, body, (jax.lax.stop_gradient(lo), jax.lax.stop_gradient(hi)))
    a0 = jax.lax.stop_gradient(0.5 * (lo + hi))
    # one Newton step from the bracket's midpoint (V is C1 with a positive slope inside):
    # the value converges quadratically, the derivative is the implicit function's
    vol, slope = jax.jvp(lambda a: plane_volume(m, a), (a0,), (jnp.ones_like(a0),))
    slope = jnp.where(slope > 0, slope, 1.0)
    return jnp.clip(a0 - (vol - f) / slope, jax.lax.stop_gradient(lo), jax.lax.stop_gradient(hi))
