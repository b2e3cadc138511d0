"""Advection of momentum, the u . grad u term of the one-fluid momentum equation (2).

The term is discretised in flux (divergence) form, d(u_d u_c)/dx_d, on the MAC grid: the
advecting velocity at each flux point is the central mean of the two neighbouring faces,
the advected component is reconstructed there by a scheme:

``Central``  second-order central mean. With a divergence-free field it conserves momentum
             and kinetic energy (Morinishi et al. 1998); it has no numerical dissipation.
``Koren``    upwind-biased third-order (kappa = 1/3) reconstruction bounded by Koren's (1993)
             limiter: TVD, second order or better where the field is smooth, no new extrema.
             Its gradient is zero where the limiter clips (at extrema and steep fronts) and
             undefined on the switch surfaces of ``min``/``max``/``sign`` (measure zero).

Schemes are small immutable modules passed in ``Config.advection``.
"""
from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp

from ..ops import diff, offset, window


class AdvectionScheme(eqx.Module):
    """Reconstruction of an advected quantity at a flux point between cells ``t-1`` and
    ``t``, from ``q[t-2], q[t-1], q[t], q[t+1]`` and the advecting velocity ``a``."""

    width: eqx.AbstractClassVar[int]

    @abc.abstractmethod
    def face_value(self, a, qm2, qm1, q0, qp1): ...

    @abc.abstractmethod
    def order(self) -> int: ...


class Central(AdvectionScheme):
    """Second-order central reconstruction (energy conserving, no dissipation)."""

    width: ClassVar[int] = 1

    def face_value(self, a, qm2, qm1, q0, qp1):
        return 0.5 * (qm1 + q0)

    def order(self):
        return 2


def _koren_slope(d1, d2):
    """Koren-limited slope: sign(d1) min(2|d2|, |d1 + 2 d2|/3, 2|d1|) where d1 d2 > 0."""
    m = jnp.minimum(jnp.minimum(2 * jnp.abs(d2), jnp.abs(d1 + 2 * d2) / 3), 2 * jnp.abs(d1))
    return jnp.where(d1 * d2 > 0, jnp.sign(d1) * m, 0.0)


class Koren(AdvectionScheme):
    """Bounded upwind-biased third-order (kappa = 1/3) scheme with Koren's limiter."""

    width: ClassVar[int] = 2

    def face_value(self, a, qm2, qm1, q0, qp1):
        pos = qm1 + 0.5 * _koren_slope(qm1 - qm2, q0 - qm1)
        neg = q0 + 0.5 * _koren_slope(q0 - qp1, qm1 - q0)
        return jnp.where(a >= 0, pos, neg)

    def order(self):
        return 3


def advection(scheme: AdvectionScheme, padded, width, shapes, dx):
    """Advective acceleration -div(u_d u_c) for each component.

    Args:
      scheme: the reconstruction.
      padded: the three velocity components, each padded by ``width`` ghost layers.
      shapes: the stored shape of each component.
    Returns:
      tuple of three arrays of the stored shapes [m/s^2].
    """
    out = []
    for c in range(3):
        U, n = padded[c], shapes[c]
        acc = 0.0
        for d in range(3):
            length = list(n)
            length[d] += 1
            if d == c:
                a = 0.5 * (window(U, width, offset(d, -1), length) + window(U, width, (0, 0, 0), length))
            else:
                A = padded[d]
                a = 0.5 * (window(A, width, offset(c, -1), length) + window(A, width, (0, 0, 0), length))
            if isinstance(scheme, Central):
                q = 0.5 * (window(U, width, offset(d, -1), length) + window(U, width, (0, 0, 0), length))
            else:
                q = scheme.face_value(a, *(window(U, width, offset(d, k), length) for k in (-2, -1, 0, 1)))
            acc = acc + diff(a * q, d)
        out.append(-acc / dx)
    return tuple(out)
