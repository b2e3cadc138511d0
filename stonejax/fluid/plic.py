"""Geometry of piecewise-linear interfaces (PLIC) in a unit cube, for the VOF scheme of (6).

A plane m . x = alpha cuts the unit cube; ``plane_volume`` is the volume on the side
m . x <= alpha (the liquid), after Scardovelli & Zaleski (2000, J. Comput. Phys. 164,
228-237): reflect to m >= 0, normalise to m1 + m2 + m3 = 1, use V(alpha) = 1 - V(1 - alpha)
above one half, and take the closed form of the region that alpha lies in. Degenerate
normals (one or two components zero, the 2-D and 1-D cases) are the limits of the same
formulas, selected so that no branch divides by zero.

``plane_alpha`` inverts it in closed form, region by region (the same paper's inverse: a cube
root, a square root and two cubics solved by the trigonometric root), then takes one Newton
step from that value held constant, which removes its round-off (near region borders the
arccos loses about half the digits) and makes the derivative the implicit-function one,
d alpha / d f = 1 / (dV / d alpha).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp


def _safe(x):
    return jnp.where(x > 0, x, 1.0)


def _volume_sorted(m1, m2, m3, a):
    """Volume below the plane for 0 <= m1 <= m2 <= m3, m1 + m2 + m3 = 1, 0 <= a <= 1/2: the
    region's numerator and denominator are chosen first, then divided once."""
    m12 = m1 + m2
    p123 = 6 * m1 * m2 * m3
    r1, r2, r3 = a < m1, a < m2, a < jnp.minimum(m12, m3)
    cube = m1**2 * (m1 - 3 * a) + m2**2 * (m2 - 3 * a)
    num = jnp.where(r1, a**3, jnp.where(r2, 3 * a * (a - m1) + m1**2, jnp.where(
        r3, a**2 * (3 * m12 - a) + cube, jnp.where(
            m3 < m12, a**2 * (3 - 2 * a) + cube + m3**2 * (m3 - 3 * a), 2 * a - m12))))
    den = jnp.where(r1, p123, jnp.where(r2, 6 * m2 * m3, jnp.where(r3 | (m3 < m12), p123, 2 * m3)))
    return num / _safe(den)


def _comps(m):
    """The normal as three arrays: a 3-tuple as given, an (..., 3) array split along its last
    axis. The geometry runs on the three components apart: XLA's CPU loops then stay
    vectorised over the cells, where an (..., 3) layout makes every fused loop step through
    the components one element at a time."""
    if isinstance(m, (tuple, list)):
        return tuple(m)
    return (m[..., 0], m[..., 1], m[..., 2])


def _sorted3(m):
    """The components of m ((..., 3) or a 3-tuple) in ascending order, as three arrays: a
    min/max network, the same values as ``jnp.sort`` (each output is one of the inputs) at a
    small fraction of its cost on the CPU, where XLA's sort calls a comparator per element."""
    a, b, c = _comps(m)
    lo_ab, hi_ab = jnp.minimum(a, b), jnp.maximum(a, b)
    return (jnp.minimum(lo_ab, c), jnp.maximum(lo_ab, jnp.minimum(hi_ab, c)), jnp.maximum(hi_ab, c))


def _normalise(m, alpha):
    """Reflect to m >= 0 (shifting alpha) and scale to sum 1. m: a 3-tuple of arrays."""
    alpha = alpha - (jnp.minimum(m[0], 0.0) + jnp.minimum(m[1], 0.0) + jnp.minimum(m[2], 0.0))
    m = tuple(jnp.abs(c) for c in m)
    s = m[0] + m[1] + m[2]
    s = jnp.where(s > 0, s, 1.0)
    return tuple(c / s for c in m), alpha / s


def plane_volume(m, alpha):
    """Fraction of the unit cube where m . x <= alpha. m: (..., 3) or a 3-tuple of (...)
    arrays, alpha: (...)."""
    m, a = _normalise(_comps(m), alpha)
    a = jnp.clip(a, 0.0, 1.0)
    upper = a > 0.5
    ah = jnp.where(upper, 1.0 - a, a)
    v = _volume_sorted(*_sorted3(m), ah)
    return jnp.clip(jnp.where(upper, 1.0 - v, v), 0.0, 1.0)


def _alpha_sorted(m1, m2, m3, v):
    """The plane constant a of ``_volume_sorted`` for volume 0 <= v <= 1/2 (0 <= m1 <= m2 <= m3,
    m1 + m2 + m3 = 1): the inverse of its region in closed form (Scardovelli & Zaleski 2000),
    the two cubic regions by the trigonometric root."""
    m12 = m1 + m2
    v1 = m1**2 / _safe(6 * m2 * m3)
    v2 = v1 + (m2 - m1) / _safe(2 * m3)
    v3 = jnp.where(m3 < m12, (m3**2 * (3 * m12 - m3) + m1**2 * (m1 - 3 * m3) + m2**2 * (m2 - 3 * m3))
                   / _safe(6 * m1 * m2 * m3), m12 / _safe(2 * m3))
    a1 = jnp.cbrt(6 * m1 * m2 * m3 * v)
    a2 = 0.5 * (m1 + jnp.sqrt(jnp.maximum(m1**2 + 8 * m2 * m3 * (v - v1), 0.0)))

    def cubic(p, q, shift):                      # the root of a^3 - 3 p a + 2 q = 0 in range
        p = _safe(p)
        sp = jnp.sqrt(p)
        theta = jnp.arccos(jnp.clip(q / (p * sp), -1.0, 1.0)) / 3
        c = jnp.cos(theta)
        return sp * (jnp.sqrt(3 * (1 - c * c)) - c) + shift

    # one cubic per cell: the region's coefficients are chosen before the (costly) root
    third = v < v3
    a34 = cubic(jnp.where(third, 2 * m1 * m2, m1 * (m2 + m3) + m2 * m3 - 0.25),
                jnp.where(third, 1.5 * m1 * m2 * (m12 - 2 * m3 * v), 1.5 * m1 * m2 * m3 * (0.5 - v)),
                jnp.where(third, m12, 0.5))
    a4b = m3 * v + 0.5 * m12
    return jnp.where(v < v1, a1, jnp.where(v < v2, a2, jnp.where(third | (m3 < m12), a34, a4b)))


def plane_alpha(m, f):
    """alpha such that plane_volume(m, alpha) = f, for 0 < f < 1 (m as in ``plane_volume``):
    the closed-form inverse (``_alpha_sorted``), then one Newton step from it held constant,
    so the value is exact to round-off and the derivative is the implicit-function one,
    d alpha / d f = 1 / (dV / d alpha)."""
    m = _comps(m)
    lo = jnp.minimum(m[0], 0.0) + jnp.minimum(m[1], 0.0) + jnp.minimum(m[2], 0.0)
    hi = jnp.maximum(m[0], 0.0) + jnp.maximum(m[1], 0.0) + jnp.maximum(m[2], 0.0)
    m_c, f_c = jax.lax.stop_gradient(m), jax.lax.stop_gradient(f)
    s = jnp.abs(m_c[0]) + jnp.abs(m_c[1]) + jnp.abs(m_c[2])
    upper = f_c > 0.5
    a = _alpha_sorted(*_sorted3(_normalise(m_c, f_c)[0]), jnp.where(upper, 1.0 - f_c, f_c))
    a = jnp.where(upper, 1.0 - a, a)
    a0 = jax.lax.stop_gradient(jnp.clip(a * s + lo, lo, hi))      # undo the normalisation of m
    vol, slope = jax.jvp(lambda a: plane_volume(m, a), (a0,), (jnp.ones_like(a0),))
    slope = jnp.where(slope > 0, slope, 1.0)
    return jnp.clip(a0 - (vol - f) / slope, jax.lax.stop_gradient(lo), jax.lax.stop_gradient(hi))
