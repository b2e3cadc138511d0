"""Rigid-body motion of a stone: translation (8) and rotation (9) with a unit quaternion.

The paper moves each stone's centre of gravity by

    M dv_G/dt = M g + F,                                                    (8)

F the sum of the fluid force (10) and the contact forces (12), and its angular velocity
omega_r in the body (principal) frame by Euler's equations

    d omega_r/dt = I_r^-1 ( R^-1 N - omega_r x I_r omega_r ),               (9)

N the world-frame torque about the centre of gravity, I_r = diag(I_1, I_2, I_3) the
principal moments and R = R(q) the rotation body -> world of the unit quaternion
q = (w, x, y, z). Forces and torques are arguments, so the contact and fluid modules plug in.

Integrator (second order, symplectic and time-reversible for conservative forces): one
step of length h is the Strang splitting

    kick(h/2) . drift(h) . kick(h/2)

kick: v += (h/2)(F/M + g); the body angular momentum L = I_r omega_r receives the torque
  at fixed orientation, L += (h/2) R^T N (exact for a force and torque held over the step).
drift: x += h v, and the free rotation by the splitting of the kinetic energy
  T = |L|^2 / (2 I_ref) + sum_i (1/I_i - 1/I_ref) L_i^2 / 2, I_ref the median moment
  (Fasso, J. Comput. Phys. 189, 2003; the axis-by-axis splitting of Reich 1994 and
  Dullweber, Leimkuhler & McLachlan 1997 with the Casimir part taken out). Every part is
  an exact rotation: the first turns q about the body vector L by h |L| / I_ref and leaves
  L alone (it commutes with the others, |L|^2 being a Casimir); each remaining part turns q
  about body axis i by theta = tau (1/I_i - 1/I_ref) L_i and L about the same axis by
  -theta. They are composed symmetrically, i_a(h/2) i_b(h/2) i_c(h) i_b(h/2) i_a(h/2).

Hence: the free-fall parabola is exact to round-off for a constant force; |L| is conserved
exactly (rotations only) and the kinetic energy without secular drift (error O(h^2),
bounded); a symmetric top (two equal moments) rotates exactly, the part about its repeated
moment vanishing. For forces that depend on the configuration call ``kick``, ``drift`` and
``kick`` with the force re-evaluated after the drift (velocity Verlet). ORDER = 2.

q is renormalised once per step, NaN-safe: a quaternion of zero or non-finite norm is
replaced by the previous one, with gradients kept finite (the square root only sees a
positive argument).
"""
from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

ORDER = 2
"""Order of accuracy of ``step`` (Strang splitting)."""

_SMALL = 1e-12  # squared rotation angle below which the Taylor series is used


class Body(eqx.Module):
    """State of a rigid stone (leading batch axes allowed).

    Fields [units]:
      x: (..., 3) position of the centre of gravity, world frame [m].
      v: (..., 3) velocity of the centre of gravity, world frame [m/s].
      q: (..., 4) unit quaternion (w, x, y, z) of the rotation body -> world [-].
      omega: (..., 3) angular velocity omega_r in the body (principal) frame [rad/s].
    """

    x: jax.Array
    v: jax.Array
    q: jax.Array
    omega: jax.Array


def init_body(x, v=None, q=None, omega=None, dtype=None) -> Body:
    """A checked ``Body``; ``v`` and ``omega`` default to 0, ``q`` to the identity (the body
    axes along the world axes). ``q`` is normalised."""
    dtype = dtype or jnp.result_type(float)
    x = np.asarray(x, float)
    batch = x.shape[:-1]
    fields = dict(x=x, v=np.zeros(x.shape) if v is None else np.asarray(v, float),
                  q=np.broadcast_to([1.0, 0.0, 0.0, 0.0], batch + (4,)) if q is None else np.asarray(q, float),
                  omega=np.zeros(x.shape) if omega is None else np.asarray(omega, float))
    for name, val in fields.items():
        k = 4 if name == "q" else 3
        if val.shape != batch + (k,):
            raise ValueError(f"Body.{name}.shape = {val.shape}: must be {batch + (k,)}")
        if not np.all(np.isfinite(val)):
            raise ValueError(f"Body.{name} = {val.tolist()}: must be finite")
    norm = np.linalg.norm(fields["q"], axis=-1)
    if not np.all(norm > 0):
        raise ValueError(f"Body.q = {fields['q'].tolist()}: a quaternion of norm 0 is no rotation")
    fields["q"] = fields["q"] / norm[..., None]
    return Body(**{k: jnp.asarray(v, dtype) for k, v in fields.items()})


# ----------------------------------------------------------------------------------------
# Quaternions (w, x, y, z), last axis
# ----------------------------------------------------------------------------------------

def quat_multiply(p, q):
    """Hamilton product p q."""
    pw, pv = p[..., :1], p[..., 1:]
    qw, qv = q[..., :1], q[..., 1:]
    w = pw * qw - jnp.sum(pv * qv, axis=-1, keepdims=True)
    v = pw * qv + qw * pv + jnp.cross(pv, qv)
    return jnp.concatenate([w, v], axis=-1)


def quat_conjugate(q):
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], q.dtype)


def quat_rotate(q, v):
    """R(q) v for a unit quaternion q: body -> world."""
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * jnp.cross(u, v)
    return v + w * t + jnp.cross(u, t)


def quat_rotate_inverse(q, v):
    """R(q)^T v: world -> body."""
    return quat_rotate(quat_conjugate(q), v)


def rotation_matrix(q):
    """R(q), (..., 3, 3), columns the body axes in the world frame."""
    eye = jnp.eye(3, dtype=q.dtype)
    return jnp.stack([quat_rotate(q, eye[i]) for i in range(3)], axis=-1)


def quat_from_rotation_vector(phi):
    """exp(phi / 2): the rotation by |phi| about phi / |phi| (identity at phi = 0, with
    finite gradients there)."""
    n2 = jnp.sum(phi * phi, axis=-1, keepdims=True)
    big = n2 > _SMALL
    a = jnp.sqrt(jnp.where(big, n2, 1.0))
    s = jnp.where(big, jnp.sin(0.5 * a) / a, 0.5 - n2 / 48.0)
    c = jnp.where(big, jnp.cos(0.5 * a), 1.0 - n2 / 8.0)
    return jnp.concatenate([c, s * phi], axis=-1)


def normalize_quaternion(q, fallback):
    """q / |q|, or ``fallback`` where |q| is zero or not finite. NaN-safe in value and
    gradient (the square root and the division only see safe arguments)."""
    n2 = jnp.sum(q * q, axis=-1, keepdims=True)
    ok = jnp.isfinite(n2) & (n2 > 0)
    qs = jnp.where(ok, q, fallback)
    n = jnp.sqrt(jnp.where(ok, n2, 1.0))
    return jnp.where(ok, qs / n, fallback)


# ----------------------------------------------------------------------------------------
# Observables and kinematics
# ----------------------------------------------------------------------------------------

def angular_momentum(body: Body, inertia):
    """World-frame angular momentum R I_r omega_r about the centre of gravity [kg m^2/s]."""
    return quat_rotate(body.q, inertia * body.omega)


def kinetic_energy(body: Body, inertia, mass):
    """(1/2) M |v|^2 + (1/2) omega_r . I_r omega_r [J]."""
    return 0.5 * mass * jnp.sum(body.v ** 2, axis=-1) + 0.5 * jnp.sum(inertia * body.omega ** 2, axis=-1)


def sphere_positions(body: Body, centres):
    """World positions x_G + R r_i of body-frame sphere centres (..., S, 3) [m]."""
    return body.x[..., None, :] + quat_rotate(body.q[..., None, :], centres)


def point_velocity(body: Body, r_world):
    """Rigid velocity (7) u_s = v_G + omega x r at offsets ``r_world`` (..., S, 3) from the
    centre of gravity [m/s] (omega in the world frame)."""
    w = quat_rotate(body.q, body.omega)
    return body.v[..., None, :] + jnp.cross(w[..., None, :], r_world)


# ----------------------------------------------------------------------------------------
# The integrator
# ----------------------------------------------------------------------------------------

def kick(body: Body, force_world, torque_world, inertia, mass, h, gravity) -> Body:
    """Velocity and angular velocity after a force F and torque N (world frame) held over
    time ``h`` at fixed position and orientation: the exact flow of (8) and of the torque
    term of (9)."""
    mass = jnp.asarray(mass)[..., None]
    v = body.v + h * (force_world / mass + gravity)
    omega = body.omega + h * quat_rotate_inverse(body.q, torque_world) / inertia
    return Body(body.x, v, body.q, omega)


def _median(a, b, c):
    """The median of three, as exactly one of them."""
    return jnp.where((a <= b) == (b <= c), b, jnp.where((b <= a) == (a <= c), a, c))


def _axis_flow(q, L, i, theta):
    """Turn q about body axis i by theta and L about the same axis by -theta. Components
    are handled as lists of arrays (a short program that compiles fast)."""
    j, k = (i + 1) % 3, (i + 2) % 3
    c2, s2 = jnp.cos(0.5 * theta), jnp.sin(0.5 * theta)
    c, s = 1.0 - 2.0 * s2 * s2, 2.0 * s2 * c2
    w, v = q[0], list(q[1:])
    q = [None] * 4
    q[0] = w * c2 - v[i] * s2
    q[1 + i] = v[i] * c2 + w * s2
    q[1 + j] = v[j] * c2 + v[k] * s2
    q[1 + k] = v[k] * c2 - v[j] * s2
    L = list(L)
    L[j], L[k] = c * L[j] + s * L[k], c * L[k] - s * L[j]
    return q, L


def free_rotation(q, omega, inertia, h):
    """Orientation and body angular velocity after the torque-free motion of (9) over time
    ``h`` (second-order splitting of the module docstring); q is not renormalised here."""
    inertia = jnp.broadcast_to(inertia, omega.shape)
    i_ref = _median(inertia[..., 0], inertia[..., 1], inertia[..., 2])
    L = [inertia[..., a] * omega[..., a] for a in range(3)]
    coef = [1.0 / inertia[..., a] - 1.0 / i_ref for a in range(3)]  # one entry is exactly zero
    # the Casimir part: q turns about the body vector L by h |L| / I_ref
    phi = jnp.stack([h * la / i_ref for la in L], axis=-1)
    e = quat_from_rotation_vector(phi)
    w, v = q[..., 0], [q[..., a] for a in range(1, 4)]
    ew, ev = e[..., 0], [e[..., a] for a in range(1, 4)]
    cross = [v[1] * ev[2] - v[2] * ev[1], v[2] * ev[0] - v[0] * ev[2], v[0] * ev[1] - v[1] * ev[0]]
    qs = [w * ew - (v[0] * ev[0] + v[1] * ev[1] + v[2] * ev[2])]
    qs += [w * ev[a] + ew * v[a] + cross[a] for a in range(3)]
    for i, tau in ((0, 0.5), (1, 0.5), (2, 1.0), (1, 0.5), (0, 0.5)):
        qs, L = _axis_flow(qs, L, i, tau * h * coef[i] * L[i])
    omega = jnp.stack([L[a] / inertia[..., a] for a in range(3)], axis=-1)
    return jnp.stack(qs, axis=-1), omega


def drift(body: Body, inertia, h) -> Body:
    """Free flight over time ``h``: x += h v and the torque-free rotation; q renormalised
    (NaN-safe: the old q is kept where the new one has no finite, nonzero norm)."""
    q, omega = free_rotation(body.q, body.omega, inertia, h)
    return Body(body.x + h * body.v, body.v, normalize_quaternion(q, body.q), omega)


def drift_isotropic(body: Body, h) -> Body:
    """``drift`` for a body with three equal principal moments (a single sphere): omega_r is
    constant and the free rotation is the one exact turn q <- q exp(h omega_r / 2)."""
    q = quat_multiply(body.q, quat_from_rotation_vector(h * body.omega))
    return Body(body.x + h * body.v, body.v, normalize_quaternion(q, body.q), body.omega)


def step(body: Body, force_world, torque_world, inertia_principal, mass, dt, gravity) -> Body:
    """One step of (8) and (9), kick(dt/2) . drift(dt) . kick(dt/2), second order.

    Args [units]:
      body: the ``Body`` (leading batch axes allowed; every argument broadcasts to it).
      force_world: (..., 3) force F on the stone, held over the step [N].
      torque_world: (..., 3) torque N about the centre of gravity, held over the step [N m].
      inertia_principal: (..., 3) principal moments I_r [kg m^2].
      mass: (...) M [kg].
      dt: time step [s].
      gravity: (3,) g [m/s^2].
    """
    h = 0.5 * dt
    body = kick(body, force_world, torque_world, inertia_principal, mass, h, gravity)
    body = drift(body, inertia_principal, dt)
    return kick(body, force_world, torque_world, inertia_principal, mass, h, gravity)
