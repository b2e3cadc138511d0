"""Contact forces between spheres: the spring-dashpot laws (13)-(15) with Coulomb friction,
summed per stone by (12).

Each stone is a clump of spheres, and contacts act between spheres: a sphere of one stone
against a sphere of another stone, a fixed sphere of the bed, or a planar wall. The force on
a stone and its torque about the centre of gravity are the sums (12)

    F_c = sum_k f_k,        N_c = sum_k (c_k - x_G) x f_k,

over the contacts k of its spheres, f_k acting at the contact point c_k. A contact of spheres
of radii r1, r2 at overlap delta > 0 with unit normal n (from sphere 1 to sphere 2) and
relative velocity v of the contact points has the force on sphere 1

    f = -(k_n delta + c_n v.n) n  +  f_t,        f_t = -(k_s xi + c_s v_t),

xi the tangential spring: the tangential displacement accumulated since the contact began
(its history), turned into the current tangent plane each step, and v_t = v - (v.n) n. A
Coulomb slider caps |f_t| at mu max(F_n, 0), and xi is reset to the stretch that gives the
capped force (the slider of Cundall & Strack 1979, as in LIGGGHTS and Yade).

Laws. A law is a small module (``LinearSpringDashpot``, ``HertzMindlin``) that maps the
overlap, the effective radius and mass and the materials to the four coefficients
(k_n, c_n, k_s, c_s); the rest above is shared. Both laws read one damping ratio h (the
paper's dashpot coefficient), so a calibration of h works for either law.

1. The paper's linear law, (13)-(15). With R* = r1 r2 / (r1 + r2) and the effective modulus
   E* = 1 / ((1 - nu1^2)/E1 + (1 - nu2^2)/E2) (E* = E / (2 (1 - nu^2)) for one material),

       k_n = ( (16/9) R* E*^2 e_n )^(1/3),                                  (13)
       k_s = s0 k_n,   s0 = 1 / (2 (1 + nu)),                               (14)
       c_n = 2 h sqrt(m* k_n),   c_s = c_n sqrt(s0) = 2 h sqrt(m* k_s).     (15)

   The paper does not define e_n. (13) is the secant stiffness F / delta of a Hertz contact
   F = (4/3) E* sqrt(R*) delta^(3/2) at the normal force F = e_n: e_n [N] is the normal force
   at which the linear spring and Hertz agree (``ContactParams.e_n``). A fixed e_n gives the
   paper's linear spring; the closer e_n is to the typical impact force, the closer the
   contact duration is to Hertz's. With c_n of (15), h is the damping ratio of the contact
   oscillator: the restitution is e = exp(-pi h / sqrt(1 - h^2)) (0.7063 for the paper's
   h = 0.11) and the contact lasts pi / sqrt(k_n / m* (1 - h^2)), for every impact speed.

2. Hertz-Mindlin (LIGGGHTS ``hertz tangential history``, Yade ``HertzMindlin``; Tsuji et al.
   1992 damping): k_n = (4/3) E* sqrt(R* delta) (so k_n delta is Hertz's force),
   k_s = 8 G* sqrt(R* delta), 1/G* = 2 (2 - nu1)(1 + nu1)/E1 + 2 (2 - nu2)(1 + nu2)/E2, and
   c_n = 2 sqrt(5/6) h sqrt(m* S_n), S_n = 2 E* sqrt(R* delta), c_s likewise with
   S_t = 8 G* sqrt(R* delta). LIGGGHTS writes the damping as beta = ln e / sqrt(ln^2 e + pi^2)
   from a restitution e; that beta is exactly -h for e = exp(-pi h / sqrt(1 - h^2)), so h is
   the same damping ratio as in the linear law (``h_from_restitution``).

Which mass enters m*. A sphere is part of a rigid stone: what resists its contact is the
whole stone, so m* = M1 M2 / (M1 + M2) with the stones' masses M (m* = M against the bed or
a wall, which do not move). This is the choice of clump DEM codes (LIGGGHTS multisphere,
Yade clumps); the sphere's own mass would make a stone of nine spheres nine times less
damped at its contacts. The rotational inertia of the stone is left out of m*, as in those
codes.

The force is smooth in h and E for a contact that exists, and finite with finite gradients
at its onset (delta -> 0+): square roots and norms only see positive arguments.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np



class ContactParams(eqx.Module):
    """Contact parameters (arrays only: differentiate, vmap or sweep them freely).

    Fields [units]:
      E: Young's modulus of the stones and the bed spheres [Pa] (the paper: 5.0e10).
      nu: their Poisson's ratio, in (-1, 0.5) [-] (the paper: 0.33).
      h: damping ratio of the dashpot (15), in [0, 1) [-] (the paper: 0.11).
      mu: Coulomb friction coefficient between stones and with the bed, >= 0 [-].
      e_n: normal-force scale of the linear law (13) [N]: the force at which its spring
        equals Hertz's secant stiffness. Unused by Hertz-Mindlin.
      E_wall, nu_wall, mu_wall: the same for the planar walls [Pa], [-], [-].
    """

    E: jax.Array
    nu: jax.Array
    h: jax.Array
    mu: jax.Array
    e_n: jax.Array
    E_wall: jax.Array
    nu_wall: jax.Array
    mu_wall: jax.Array


def _finite_scalar(name, value):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"ContactParams.{name} = {value!r}: must be a real number") from None
    if not math.isfinite(v):
        raise ValueError(f"ContactParams.{name} = {v!r}: must be finite")
    return v


def check_contact_params(p: ContactParams) -> None:
    """Raise ValueError naming the field, its value and the valid range (concrete values only;
    traced values are not checked)."""
    if any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(p)):
        return
    checks = (("E", lambda v: v > 0, "> 0 Pa"), ("E_wall", lambda v: v > 0, "> 0 Pa"),
              ("nu", lambda v: -1 < v < 0.5, "in (-1, 0.5)"), ("nu_wall", lambda v: -1 < v < 0.5, "in (-1, 0.5)"),
              ("h", lambda v: 0 <= v < 1, "in [0, 1)"), ("mu", lambda v: v >= 0, ">= 0"),
              ("mu_wall", lambda v: v >= 0, ">= 0"), ("e_n", lambda v: v > 0, "> 0 N"))
    for name, ok, valid in checks:
        values = np.ravel(np.asarray(getattr(p, name), float))
        for v in values:
            v = _finite_scalar(name, v)
            if not ok(v):
                raise ValueError(f"ContactParams.{name} = {v!r}: must be {valid}")


def contact_params(*, E=5.0e10, nu=0.33, h=0.11, mu=0.5, e_n=100.0, E_wall=None, nu_wall=None,
                   mu_wall=None, dtype=None) -> ContactParams:
    """Checked ``ContactParams``. Defaults: the paper's Table 1 (E 5.0e10 Pa, nu 0.33, h 0.11);
    mu 0.5 and e_n 100 N are this module's choices (the paper gives neither). The wall material
    defaults to the stones'."""
    dtype = dtype or jnp.result_type(float)
    E_wall = E if E_wall is None else E_wall
    nu_wall = nu if nu_wall is None else nu_wall
    mu_wall = mu if mu_wall is None else mu_wall
    p = ContactParams(*(jnp.asarray(v, dtype) for v in (E, nu, h, mu, e_n, E_wall, nu_wall, mu_wall)))
    check_contact_params(p)
    return p


def restitution(h):
    """Restitution exp(-pi h / sqrt(1 - h^2)) of a damping ratio h [-]."""
    return jnp.exp(-jnp.pi * h / jnp.sqrt(1.0 - h * h))


def h_from_restitution(e):
    """The damping ratio h with restitution(h) = e, for e in (0, 1]: h = -ln e / sqrt(ln^2 e + pi^2)."""
    if not isinstance(e, jax.core.Tracer):
        ev = np.asarray(e, float)
        if not np.all((ev > 0) & (ev <= 1)):
            raise ValueError(f"restitution e = {ev.tolist()}: must be in (0, 1]")
    le = jnp.log(e)
    return -le / jnp.sqrt(le * le + jnp.pi ** 2)


# ----------------------------------------------------------------------------------------
# Materials of a contact
# ----------------------------------------------------------------------------------------

class Material(NamedTuple):
    """Effective material numbers of one kind of contact (stone-stone or stone-bed: the
    stones' material on both sides; stone-wall: the stones' against the walls')."""

    E_star: jax.Array  # 1 / ((1 - nu1^2)/E1 + (1 - nu2^2)/E2) [Pa]
    G_star: jax.Array  # 1 / (2 (2 - nu1)(1 + nu1)/E1 + 2 (2 - nu2)(1 + nu2)/E2) [Pa]
    s0: jax.Array      # k_s / k_n of the linear law (14), the stones' 1 / (2 (1 + nu)) [-]
    h: jax.Array
    mu: jax.Array
    e_n: jax.Array


def _material(E1, nu1, E2, nu2, nu_s, h, mu, e_n) -> Material:
    e_star = 1.0 / ((1.0 - nu1 ** 2) / E1 + (1.0 - nu2 ** 2) / E2)
    g_star = 1.0 / (2.0 * (2.0 - nu1) * (1.0 + nu1) / E1 + 2.0 * (2.0 - nu2) * (1.0 + nu2) / E2)
    return Material(e_star, g_star, 1.0 / (2.0 * (1.0 + nu_s)), h, mu, e_n)


def stone_material(p: ContactParams) -> Material:
    """Stone against stone, and stone against a bed sphere."""
    return _material(p.E, p.nu, p.E, p.nu, p.nu, p.h, p.mu, p.e_n)


def wall_material(p: ContactParams) -> Material:
    """Stone against a planar wall."""
    return _material(p.E, p.nu, p.E_wall, p.nu_wall, p.nu, p.h, p.mu_wall, p.e_n)


# ----------------------------------------------------------------------------------------
# The laws: coefficients (k_n, c_n, k_s, c_s) of a contact
# ----------------------------------------------------------------------------------------

def _safe_sqrt(x):
    """sqrt(max(x, 0)) with a finite gradient at 0 (0 there)."""
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


class LinearSpringDashpot(eqx.Module):
    """The paper's law (13)-(15): constant k_n, k_s, c_n, c_s of a contact."""

    name = "linear"

    def coefficients(self, delta, r_eff, m_eff, mat: Material):
        k_n = jnp.cbrt((16.0 / 9.0) * r_eff * mat.E_star ** 2 * mat.e_n)
        k_s = mat.s0 * k_n
        c_n = 2.0 * mat.h * jnp.sqrt(m_eff * k_n)
        return k_n, c_n, k_s, c_n * jnp.sqrt(mat.s0)

    def stiffest_frequency(self, r_eff, m_eff, mat: Material, impact_speed):
        """Undamped angular frequency sqrt(k_n / m*) of the stiffest contact [1/s]."""
        k_n, _, _, _ = self.coefficients(0.0, r_eff, m_eff, mat)
        return jnp.sqrt(k_n / m_eff)


class HertzMindlin(eqx.Module):
    """Hertz normal spring, Mindlin tangential spring (no-slip form), Tsuji damping."""

    name = "hertz"

    def coefficients(self, delta, r_eff, m_eff, mat: Material):
        root = _safe_sqrt(r_eff * delta)
        k_n = (4.0 / 3.0) * mat.E_star * root
        k_s = 8.0 * mat.G_star * root
        damp = 2.0 * math.sqrt(5.0 / 6.0) * mat.h
        c_n = damp * _safe_sqrt(m_eff * 2.0 * mat.E_star * root)
        c_s = damp * _safe_sqrt(m_eff * k_s)
        return k_n, c_n, k_s, c_s

    def stiffest_frequency(self, r_eff, m_eff, mat: Material, impact_speed):
        """Angular frequency pi / t_c of a Hertz impact at ``impact_speed`` (t_c the Hertz
        contact duration 2.868 (m*^2 / (R* E*^2 v))^(1/5)) [1/s]."""
        t_c = hertz_contact_time(r_eff, m_eff, mat.E_star, impact_speed)
        return jnp.pi / t_c


LAWS = {"linear": LinearSpringDashpot, "hertz": HertzMindlin}


def get_law(law):
    """A law module from its name ('linear', 'hertz') or the module itself."""
    if isinstance(law, (LinearSpringDashpot, HertzMindlin)):
        return law
    if law in LAWS:
        return LAWS[law]()
    raise ValueError(f"contact law = {law!r}: must be one of {sorted(LAWS)} or a law module")


# ----------------------------------------------------------------------------------------
# Reference formulas (Hertz; linear spring-dashpot)
# ----------------------------------------------------------------------------------------

def hertz_contact_time(r_eff, m_eff, e_star, v0):
    """Duration of an undamped Hertz impact at speed v0: 2.868266 (m*^2 / (R* E*^2 v0))^(1/5) [s]."""
    return 2.868266 * (m_eff ** 2 / (r_eff * e_star ** 2 * v0)) ** 0.2


def hertz_max_overlap(r_eff, m_eff, e_star, v0):
    """Largest overlap of an undamped Hertz impact: (15 m* v0^2 / (16 E* sqrt(R*)))^(2/5) [m]."""
    return (15.0 * m_eff * v0 ** 2 / (16.0 * e_star * jnp.sqrt(r_eff))) ** 0.4


def linear_contact_time(k_n, m_eff, h):
    """Duration pi / sqrt(k_n / m* (1 - h^2)) of a damped linear contact [s]."""
    return jnp.pi / jnp.sqrt(k_n / m_eff * (1.0 - h * h))


# ----------------------------------------------------------------------------------------
# The shared force with the Coulomb slider
# ----------------------------------------------------------------------------------------

def dot(a, b):
    """a . b of two vectors given as 3-tuples of arrays."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a, b):
    """a x b of two vectors given as 3-tuples of arrays."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def pair_force_soa(law, mat: Material, delta, n, v_rel, xi, r_eff, m_eff, dt, active):
    """``pair_force`` with every vector a 3-tuple of arrays (the layout the DEM runs in:
    XLA fuses it into one loop over the contacts, where stacked (..., 3) arrays would make it
    recompute the shared terms once per component)."""
    d = jnp.where(active, delta, 0.0)
    k_n, c_n, k_s, c_s = law.coefficients(d, r_eff, m_eff, mat)
    vn = dot(v_rel, n)
    vt = tuple(v_rel[a] - vn * n[a] for a in range(3))
    f_n = k_n * d + c_n * vn                                  # normal force, repulsive > 0
    xn = dot(xi, n)
    xi = tuple(xi[a] - xn * n[a] + vt[a] * dt for a in range(3))   # into the tangent plane, then stretch
    ft = tuple(-(k_s * xi[a] + c_s * vt[a]) for a in range(3))
    ft2 = dot(ft, ft)
    cap = mat.mu * jnp.maximum(f_n, 0.0)
    slide = ft2 > cap * cap
    scale = jnp.where(slide, cap / jnp.sqrt(jnp.where(slide, ft2, 1.0)), 1.0)
    ft = tuple(f * scale for f in ft)
    reset = slide & (k_s > 0)
    k_safe = jnp.where(k_s > 0, k_s, 1.0)
    xi = tuple(jnp.where(active, jnp.where(reset, -(ft[a] + c_s * vt[a]) / k_safe, xi[a]), 0.0) for a in range(3))
    f = tuple(jnp.where(active, ft[a] - f_n * n[a], 0.0) for a in range(3))
    return f, xi


def pair_force(law, mat: Material, delta, n, v_rel, xi, r_eff, m_eff, dt, active):
    """Force on sphere 1 of contacts, and their new tangential springs.

    Args [units] (leading axes broadcast):
      law: a law module.  mat: the ``Material`` of these contacts.
      delta: (...) overlap r1 + r2 - |x2 - x1| [m];  n: (..., 3) unit normal from 1 to 2.
      v_rel: (..., 3) velocity of sphere 1's contact point minus sphere 2's [m/s].
      xi: (..., 3) tangential spring at the start of the step [m].
      r_eff, m_eff: (...) R* [m] and m* [kg].  dt: the step [s].
      active: (...) bool, the contact exists (overlap > 0 and a real pair).

    Returns (f, xi_new): f (..., 3) [N], zero where not active; xi_new zero where not active.
    The formula is antisymmetric: swapping 1 and 2 (n -> -n, v_rel -> -v_rel, xi -> -xi)
    returns exactly -f and -xi_new, so stone-stone contacts conserve momentum to round-off.
    """
    comps = lambda a: tuple(a[..., i] for i in range(3))
    f, xi = pair_force_soa(law, mat, delta, comps(n), comps(v_rel), comps(xi), r_eff, m_eff, dt, active)
    return jnp.stack(f, axis=-1), jnp.stack(xi, axis=-1)
