"""Stone shapes as rigid clumps of overlapping spheres, and their rigid-body properties.

The paper (Fukuda, Fukuoka & Uchida) represents a stone of any shape by overlapping spheres
(its Figure 1), because a contact between two spheres is cheap. Overlapping spheres have no
closed-form volume or inertia, so the mass M of (8), the centre of gravity G and the
principal moments of inertia I_r of (9) are integrated over small cells (its Figure 5).
Here the stone's bounding box is split into n x n x n sub-cells; a sub-cell belongs to the
stone when its centre lies inside any sphere (indicator chi_c), and

    V = sum_c chi_c dV,                      M = rho_s V,
    x_G = (1 / V) sum_c chi_c x_c dV,
    J = sum_c chi_c [ r_c r_c^T + diag(h^2) / 12 ] dV,     r_c = x_c - x_G,
    I = rho_s ( tr(J) 1 - J ),                                              (I)

where diag(h^2)/12 is the second moment of one cuboid sub-cell about its own centre (so
(I) is exact on the sub-cells that lie wholly inside). The error comes from the boundary
sub-cells only; it falls as the sub-cells shrink (tests/test_shapes.py measures the order,
about 2). The eigenvectors of I are the principal axes; the shape is then expressed in its
principal frame (centres relative to G, along right-handed principal axes with the moments
in ascending order), the body frame in which (9) is written.

The nominal diameter of a stone is, as in the paper, the diameter D = (6 V / pi)^(1/3) of
the sphere of equal volume.

The library (``library``) holds a single sphere and four stones of 8-9 spheres in the spirit
of the paper's Figure 10 (which is not digitised), designed to span the four Zingg classes
of the axis ratios b/a and c/b (a >= b >= c the lengths along the principal axes):

    compact (equant)   b/a > 2/3, c/b > 2/3
    disc    (oblate)   b/a > 2/3, c/b < 2/3
    blade   (bladed)   b/a < 2/3, c/b < 2/3
    rod     (prolate)  b/a < 2/3, c/b > 2/3

Stones of different sphere counts are padded to a common capacity with a mask
(``pad_shapes``), so a batch of shapes is one ``vmap`` axis of one compiled program.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

RHO_S = 2650.0
"""Stone density of the paper's Table 1 [kg/m^3]."""

DEFAULT_SUBCELLS = 96
"""Sub-cells per axis of the bounding box. The 0/1 indicator on a lattice makes the error
fluctuate with n; over every count from 96 to 256 the volume of a sphere and of two
overlapping spheres stays within 0.12 % of the analytic value (0.03-0.05 % at 96 itself),
against a criterion of 0.3 %; from 64 up the worst is 0.26 %."""

ZINGG_LIMIT = 2.0 / 3.0


def _concrete(x):
    return not isinstance(x, jax.core.Tracer)


# ----------------------------------------------------------------------------------------
# Shapes: host-side descriptions (NumPy, float64)
# ----------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True, eq=False)
class Shape:
    """A stone as a set of spheres in a body frame.

    Fields [units]:
      centres: (n, 3) sphere centres [m].
      radii: (n,) sphere radii [m], each > 0.
      name: a label used in messages and plots.
    """

    centres: np.ndarray
    radii: np.ndarray
    name: str = "shape"

    def __post_init__(self):
        c = np.array(self.centres, dtype=float)
        r = np.array(self.radii, dtype=float).reshape(-1) if np.ndim(self.radii) else np.array([float(self.radii)])
        if c.size == 0 or r.size == 0:
            raise ValueError(f"Shape.centres: shape {self.name!r} is empty (0 spheres); a shape needs at "
                             f"least one sphere")
        if c.ndim == 1 and c.shape == (3,):
            c = c[None, :]
        if c.ndim != 2 or c.shape[1] != 3:
            raise ValueError(f"Shape.centres.shape = {c.shape}: must be (n, 3) for shape {self.name!r}")
        if r.shape != (c.shape[0],):
            raise ValueError(f"Shape.radii.shape = {r.shape}: must be ({c.shape[0]},), one radius per centre, "
                             f"for shape {self.name!r}")
        if not np.all(np.isfinite(c)):
            raise ValueError(f"Shape.centres of shape {self.name!r}: must be finite")
        bad = np.flatnonzero(~(np.isfinite(r) & (r > 0)))
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"Shape.radii[{i}] = {float(r[i])!r} in shape {self.name!r}: must be > 0 and "
                             f"finite [m]")
        c.setflags(write=False)
        r.setflags(write=False)
        object.__setattr__(self, "centres", c)
        object.__setattr__(self, "radii", r)

    @property
    def n_spheres(self) -> int:
        return int(self.radii.shape[0])

    def scaled(self, factor: float) -> Shape:
        """The shape with centres and radii multiplied by ``factor`` (> 0)."""
        if not (np.isfinite(factor) and factor > 0):
            raise ValueError(f"factor = {factor!r}: must be > 0 and finite")
        return Shape(self.centres * factor, self.radii * factor, self.name)

    def __repr__(self):
        return f"Shape({self.name!r}, {self.n_spheres} spheres)"


def from_spheres(spheres, name: str = "user") -> Shape:
    """A shape from a list of ``(centre, radius)`` pairs, centre a 3-vector [m]."""
    spheres = list(spheres)
    if not spheres:
        raise ValueError(f"spheres: shape {name!r} is empty (0 spheres); a shape needs at least one sphere")
    try:
        centres = np.array([np.asarray(c, float).reshape(3) for c, _ in spheres])
        radii = np.array([float(r) for _, r in spheres])
    except (TypeError, ValueError) as e:
        raise ValueError(f"spheres: each item must be a (centre 3-vector, radius) pair ({e})") from None
    return Shape(centres, radii, name)


def _ellipsoid_distance(p, semi, samples=(361, 720)):
    """Distance from the interior point ``p`` to the surface of the ellipsoid with semi-axes
    ``semi``, by the minimum over a dense parametric sampling of the surface (an upper bound,
    within about 1e-4 of the semi-axes)."""
    th = np.linspace(0.0, np.pi, samples[0])[:, None]
    ph = np.linspace(0.0, 2 * np.pi, samples[1], endpoint=False)[None, :]
    s = np.stack([semi[0] * np.sin(th) * np.cos(ph), semi[1] * np.sin(th) * np.sin(ph),
                  semi[2] * np.cos(th) * np.ones_like(ph)], -1)
    return float(np.sqrt(((s - p) ** 2).sum(-1)).min())


def from_axes(a: float, b: float, c: float, name: str = "ellipsoid") -> Shape:
    """Nine spheres inside the ellipsoid of axis lengths a >= b >= c [m] along x, y, z, whose
    union has exactly these lengths along the three axes.

    A sphere of radius c/2 at the centre touches the two z poles; two spheres of radius
    C^2/A (A, B, C the semi-axes) touch the x poles and two of radius C^2/B the y poles
    (each is the osculating sphere of smallest curvature radius at its pole, hence inside);
    four spheres centred at (+-A/2, +-B/2, 0) fill the gaps, with radii 0.999 of their
    distance to the surface. For a = b = c use a single sphere instead.
    """
    for field, v in (("a", a), ("b", b), ("c", c)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"from_axes: {field} = {v!r}: must be > 0 and finite [m]")
    if not a >= b >= c:
        raise ValueError(f"from_axes: axis lengths a = {a}, b = {b}, c = {c}: must satisfy a >= b >= c "
                         f"(long, intermediate, short)")
    A, B, C = a / 2.0, b / 2.0, c / 2.0
    semi = np.array([A, B, C])
    spheres = [((0.0, 0.0, 0.0), C)]
    for s in (1.0, -1.0):
        spheres.append(((s * (A - C * C / A), 0.0, 0.0), C * C / A))
    for s in (1.0, -1.0):
        spheres.append(((0.0, s * (B - C * C / B), 0.0), C * C / B))
    rf = 0.999 * _ellipsoid_distance(np.array([A / 2, B / 2, 0.0]), semi)
    for sx in (1.0, -1.0):
        for sy in (1.0, -1.0):
            spheres.append(((sx * A / 2, sy * B / 2, 0.0), rf))
    return from_spheres(spheres, name)


# ----------------------------------------------------------------------------------------
# Rigid-body properties by sub-cell integration (JAX: jit- and vmap-able)
# ----------------------------------------------------------------------------------------

class RigidProperties(NamedTuple):
    """Rigid-body properties of a clump, in the frame of its input centres.

    volume [m^3], mass [kg], centre (3,) of gravity [m], inertia (3, 3) tensor about the
    centre of gravity [kg m^2], moments (3,) principal moments in ascending order [kg m^2],
    axes (3, 3) whose columns are the principal axes (orthonormal, right-handed), lengths
    (3,) extents of the clump along the principal axes [m], diameter: nominal diameter
    (6 V / pi)^(1/3) [m].
    """

    volume: jax.Array
    mass: jax.Array
    centre: jax.Array
    inertia: jax.Array
    moments: jax.Array
    axes: jax.Array
    lengths: jax.Array
    diameter: jax.Array


def _subcell_sums(centres, radii, mask, n):
    """Sub-cell sums of (I) over the bounding box of the masked spheres, by a scan over
    x-slabs of n x n sub-cells. Returns (count, first moments (3,), second moments (3, 3)
    about the box centre, cell sizes h (3,), box centre (3,))."""
    dtype = centres.dtype
    big = jnp.asarray(jnp.inf, dtype)
    lo = jnp.min(jnp.where(mask[:, None], centres - radii[:, None], big), axis=0)
    hi = jnp.max(jnp.where(mask[:, None], centres + radii[:, None], -big), axis=0)
    mid = 0.5 * (lo + hi)
    h = (hi - lo) / n
    c = centres - mid
    r2 = jnp.where(mask, radii * radii, -1.0)  # padded spheres contain no point
    u = jnp.arange(n, dtype=dtype) + 0.5 - 0.5 * n
    xs, ys, zs = u * h[0], u * h[1], u * h[2]
    dy2 = (ys[:, None] - c[None, :, 1]) ** 2  # (n, S)
    dz2 = (zs[:, None] - c[None, :, 2]) ** 2

    def slab(acc, x):
        d2 = ((x - c[:, 0]) ** 2)[None, None, :] + dy2[:, None, :] + dz2[None, :, :]
        inside = jnp.any(d2 < r2, axis=-1).astype(dtype)  # (n_y, n_z)
        wy, wz = inside.sum(1), inside.sum(0)
        cnt = wy.sum()
        sy, sz = wy @ ys, wz @ zs
        syy, szz, syz = wy @ (ys * ys), wz @ (zs * zs), ys @ inside @ zs
        row = jnp.stack([cnt, x * cnt, sy, sz, x * x * cnt, syy, szz, x * sy, x * sz, syz])
        return acc + row, None

    acc, _ = jax.lax.scan(slab, jnp.zeros(10, dtype), xs)
    cnt, m1 = acc[0], acc[1:4]
    sxx, syy, szz, sxy, sxz, syz = acc[4:]
    m2 = jnp.array([[sxx, sxy, sxz], [sxy, syy, syz], [sxz, syz, szz]])
    return cnt, m1, m2, h, mid


def _principal_axes(inertia):
    """Eigen-decomposition with ascending moments and a deterministic, right-handed basis:
    each axis has its largest component positive, the third is flipped if the determinant
    is negative."""
    moments, axes = jnp.linalg.eigh(inertia)
    k = jnp.argmax(jnp.abs(axes), axis=0)
    s = jnp.sign(axes[k, jnp.arange(3)])
    axes = axes * jnp.where(s == 0, 1.0, s)[None, :]
    flip = jnp.where(jnp.linalg.det(axes) < 0, -1.0, 1.0)
    axes = axes.at[:, 2].multiply(flip)
    return moments, axes


def clump_properties(centres, radii, mask=None, *, rho_s=RHO_S, n: int = DEFAULT_SUBCELLS) -> RigidProperties:
    """Volume, mass, centre of gravity, inertia tensor, principal moments and axes of the
    union of the masked spheres, by sub-cell integration (I) with ``n`` sub-cells per axis.

    Pure JAX: callable under ``jit`` (``n`` static) and ``vmap`` over a padded batch.
    ``centres`` (S, 3), ``radii`` (S,), ``mask`` (S,) bool (default all True) [m];
    ``rho_s`` stone density [kg/m^3]. The mask is the only thing that differs between the
    stones of a padded batch; the integration ignores padded entries.
    """
    centres = jnp.asarray(centres)
    dtype = jnp.result_type(centres.dtype, float)
    centres = centres.astype(dtype)
    radii = jnp.asarray(radii, dtype)
    mask = jnp.ones(radii.shape, bool) if mask is None else jnp.asarray(mask, bool)
    cnt, m1, m2, h, mid = _subcell_sums(centres, radii, mask, n)
    dv = h[0] * h[1] * h[2]
    volume = cnt * dv
    g = m1 / cnt
    j = (m2 / cnt - jnp.outer(g, g) + jnp.diag(h * h) / 12.0) * volume
    rho_s = jnp.asarray(rho_s, dtype)
    inertia = rho_s * (jnp.trace(j) * jnp.eye(3, dtype=dtype) - j)
    moments, axes = _principal_axes(inertia)
    centre = mid + g
    body = (centres - centre) @ axes
    lengths = (jnp.max(jnp.where(mask[:, None], body + radii[:, None], -jnp.inf), axis=0)
               - jnp.min(jnp.where(mask[:, None], body - radii[:, None], jnp.inf), axis=0))
    diameter = jnp.cbrt(6.0 * volume / jnp.pi)
    return RigidProperties(volume, rho_s * volume, centre, inertia, moments, axes, lengths, diameter)


def _check_subcells(n):
    if not (isinstance(n, (int, np.integer)) and not isinstance(n, bool) and n >= 1):
        raise ValueError(f"n = {n!r}: the sub-cell count per axis must be an integer >= 1")
    return int(n)


def _check_density(rho_s):
    if _concrete(rho_s) and not np.all(np.asarray(rho_s) > 0):
        raise ValueError(f"rho_s = {np.asarray(rho_s).tolist()}: must be > 0 [kg/m^3]")


@functools.partial(jax.jit, static_argnames=("n",))
def _properties_jit(centres, radii, mask, rho_s, n):
    return clump_properties(centres, radii, mask, rho_s=rho_s, n=n)


def rigid_properties(shape: Shape, *, rho_s=RHO_S, n: int = DEFAULT_SUBCELLS) -> RigidProperties:
    """``clump_properties`` of one ``Shape`` (computed once per shape; jitted per n)."""
    n = _check_subcells(n)
    _check_density(rho_s)
    c, r, m = _padded(shape, -(-shape.n_spheres // 16) * 16)  # capacities in steps of 16: one program for the library
    return _properties_jit(c, r, m, jnp.asarray(rho_s, c.dtype), n)


def principal_frame(shape: Shape, props: RigidProperties | None = None, *, n: int = DEFAULT_SUBCELLS) -> Shape:
    """The shape with its centres relative to the centre of gravity, along the principal
    axes (ascending moments, right-handed): the body frame of (9)."""
    props = rigid_properties(shape, n=n) if props is None else props
    c = (shape.centres - np.asarray(props.centre)) @ np.asarray(props.axes)
    return Shape(c, shape.radii, shape.name)


def nominal_diameter(volume):
    """Diameter of the sphere of equal volume, (6 V / pi)^(1/3) [m]."""
    return (6.0 * volume / math.pi) ** (1.0 / 3.0)


def scale_to_diameter(shape: Shape, diameter: float, *, n: int = DEFAULT_SUBCELLS) -> Shape:
    """The shape scaled (centres and radii by one factor) to nominal diameter ``diameter``.

    The volume is the sub-cell integral at ``n``, which is scale invariant, so the scaled
    shape's integrated volume (and hence its mass) is exactly pi D^3 / 6 to round-off; a
    single sphere is scaled analytically to radius D / 2.
    """
    number = isinstance(diameter, (int, float, np.floating, np.integer)) and not isinstance(diameter, bool)
    if not (number and np.isfinite(diameter) and diameter > 0):
        raise ValueError(f"diameter = {diameter!r}: the nominal diameter must be > 0 and finite [m]")
    if shape.n_spheres == 1:
        return shape.scaled(0.5 * diameter / float(shape.radii[0]))
    d0 = float(rigid_properties(shape, n=n).diameter)
    return shape.scaled(diameter / d0)


def axis_ratios(lengths):
    """(b/a, c/b) of the lengths sorted as a >= b >= c."""
    a, b, c = sorted((float(x) for x in np.asarray(lengths)), reverse=True)
    return b / a, c / b


def zingg_class(lengths) -> str:
    """Zingg class of the principal lengths: 'compact', 'disc', 'blade' or 'rod'."""
    ba, cb = axis_ratios(lengths)
    if ba > ZINGG_LIMIT:
        return "compact" if cb > ZINGG_LIMIT else "disc"
    return "rod" if cb > ZINGG_LIMIT else "blade"


# ----------------------------------------------------------------------------------------
# The library (reference units; scaled to a nominal diameter by ``library``)
# ----------------------------------------------------------------------------------------

def _reference_shapes():
    s = np.array([0.40, 0.34, 0.30])
    signs = np.array([[1, 1, 1], [1, 1, -1], [1, -1, 1], [1, -1, -1],
                      [-1, 1, 1], [-1, 1, -1], [-1, -1, 1], [-1, -1, -1]], float)
    jitter = np.array([[0.03, -0.02, 0.01], [-0.02, 0.03, 0.0], [0.01, 0.0, -0.03], [0.0, -0.03, 0.02],
                       [-0.03, 0.01, 0.0], [0.02, 0.0, 0.03], [0.0, 0.02, -0.01], [0.02, -0.01, 0.0]])
    compact = Shape(np.vstack([[0.0, 0.0, 0.0], signs * s + jitter]),
                    [0.58, 0.42, 0.38, 0.40, 0.36, 0.41, 0.37, 0.39, 0.35], "compact")
    ang = np.arange(8) * np.pi / 4
    ring = np.stack([0.66 * np.cos(ang), 0.56 * np.sin(ang), 0.04 * np.array([1, -1, 0, 1, -1, 0, 1, -1])], 1)
    disc = Shape(np.vstack([[0.0, 0.0, 0.0], ring]),
                 [0.40, 0.33, 0.30, 0.32, 0.29, 0.34, 0.31, 0.30, 0.33], "disc")
    xs = np.array([-0.95, -0.32, 0.32, 0.95])
    bc = np.array([[x, y, 0.02 * (((i + j) % 2) * 2 - 1)] for j, y in enumerate((-0.30, 0.30))
                   for i, x in enumerate(xs)])
    bc[:, 1] += np.array([0.03, 0.0, -0.02, 0.04, 0.02, 0.0, 0.02, -0.04])
    blade = Shape(bc, [0.22, 0.29, 0.30, 0.24, 0.23, 0.30, 0.28, 0.21], "blade")
    xr = np.linspace(-0.84, 0.84, 9)
    rc = np.stack([xr, 0.05 * np.array([0, 1, -1, 1, 0, -1, 1, -1, 0]),
                   0.02 * np.array([0, -1, 0, 1, 0, -1, 0, 1, 0])], 1)
    rod = Shape(rc, [0.25, 0.31, 0.35, 0.37, 0.38, 0.37, 0.34, 0.30, 0.24], "rod")
    sphere = Shape(np.zeros((1, 3)), [0.5], "sphere")
    return {"sphere": sphere, "compact": compact, "disc": disc, "blade": blade, "rod": rod}


LIBRARY_NAMES = ("sphere", "compact", "disc", "blade", "rod")


def library(diameter: float = 0.1, *, n: int = DEFAULT_SUBCELLS) -> dict:
    """The five library shapes, name -> Shape, each scaled to nominal diameter ``diameter``
    [m] and expressed in its principal frame (ascending moments: the body x axis is the
    long axis a, z the short axis c). Names: 'sphere', 'compact', 'disc', 'blade', 'rod'."""
    return dict(_library(diameter, _check_subcells(n), jnp.result_type(float)))


@functools.lru_cache(maxsize=32)
def _library(diameter, n, dtype):
    out = {}
    for name, shape in _reference_shapes().items():
        shape = principal_frame(shape, n=n)
        out[name] = scale_to_diameter(shape, diameter, n=n)
    return out


# ----------------------------------------------------------------------------------------
# Padded clumps: fixed-shape arrays for jit and vmap
# ----------------------------------------------------------------------------------------

class Clump(eqx.Module):
    """A stone (or, with leading axes, a batch of stones) as padded JAX arrays in its
    principal frame, ready for (8) and (9).

    Fields [units] (leading batch axes ``...`` allowed; S the sphere capacity):
      centres: (..., S, 3) sphere centres relative to the centre of gravity, along the
        principal axes [m]; padded entries are 0.
      radii: (..., S) [m]; padded entries are 0.
      mask: (..., S) bool, True for the spheres of the stone.
      mass: (...) M of (8) [kg].
      inertia: (..., 3) principal moments I_r of (9), ascending [kg m^2].
      volume: (...) [m^3].
    """

    centres: jax.Array
    radii: jax.Array
    mask: jax.Array
    mass: jax.Array
    inertia: jax.Array
    volume: jax.Array

    def __check_init__(self):
        leaves = (self.centres, self.radii, self.mask, self.mass, self.inertia, self.volume)
        if not all(_concrete(x) for x in leaves):
            return
        c, r, m = np.asarray(self.centres), np.asarray(self.radii), np.asarray(self.mask)
        if c.shape[-1:] != (3,) or c.shape[:-1] != r.shape or m.shape != r.shape:
            raise ValueError(f"Clump: centres {c.shape}, radii {r.shape}, mask {m.shape}: must be "
                             f"(..., S, 3), (..., S), (..., S)")
        # a stone with every sphere masked out is out of play (not yet fed, or retired:
        # ``stones.feed``); its mass and inertia stay those of its shape
        if not np.all(np.where(m, r > 0, True)):
            raise ValueError(f"Clump.radii = {r[m].min()!r} (smallest): must be > 0 for every masked sphere")
        for name in ("mass", "volume", "inertia"):
            v = np.asarray(getattr(self, name))
            if not np.all(v > 0):
                raise ValueError(f"Clump.{name} = {v.tolist()}: must be > 0")

    @property
    def capacity(self) -> int:
        return int(self.radii.shape[-1])

    @property
    def diameter(self):
        """Nominal diameter (6 V / pi)^(1/3) [m]."""
        return jnp.cbrt(6.0 * self.volume / jnp.pi)


def _check_capacity(shape: Shape, capacity):
    if not (isinstance(capacity, (int, np.integer)) and not isinstance(capacity, bool) and capacity >= 1):
        raise ValueError(f"capacity = {capacity!r}: the sphere capacity per stone must be an integer >= 1")
    if shape.n_spheres > capacity:
        raise ValueError(f"capacity = {capacity}: shape {shape.name!r} has {shape.n_spheres} spheres, more "
                         f"than the sphere capacity per stone; raise capacity to at least {shape.n_spheres}")


def _padded(shape: Shape, capacity: int, dtype=None):
    dtype = dtype or jnp.result_type(float)
    k = shape.n_spheres
    c = np.zeros((capacity, 3))
    r = np.zeros(capacity)
    c[:k], r[:k] = shape.centres, shape.radii
    mask = np.arange(capacity) < k
    return jnp.asarray(c, dtype), jnp.asarray(r, dtype), jnp.asarray(mask)


def _clump_from_arrays(centres, radii, mask, rho_s, n):
    p = clump_properties(centres, radii, mask, rho_s=rho_s, n=n)
    body = jnp.where(mask[:, None], (centres - p.centre) @ p.axes, 0.0)
    return Clump(centres=body, radii=jnp.where(mask, radii, 0.0), mask=mask, mass=p.mass,
                 inertia=p.moments, volume=p.volume)


@functools.partial(jax.jit, static_argnames=("n",))
def _clumps_jit(centres, radii, mask, rho_s, n):
    return jax.vmap(_clump_from_arrays, in_axes=(0, 0, 0, None, None))(centres, radii, mask, rho_s, n)


def pad_shapes(shapes, capacity: int | None = None, *, rho_s=RHO_S, n: int = DEFAULT_SUBCELLS, dtype=None) -> Clump:
    """Stack shapes into one batched ``Clump`` with arrays (B, S, ...), S = ``capacity``
    (default: the largest sphere count), each stone in its principal frame with its mass and
    principal moments from the sub-cell integral (``vmap`` of ``clump_properties``).

    ``shapes``: a sequence of ``Shape`` or a dict name -> Shape. Raises ValueError naming
    ``capacity`` when a shape has more spheres than the capacity. ``dtype``: the floating
    arrays' dtype (default: that of the integration, float64 under x64).
    """
    shapes = list(shapes.values()) if isinstance(shapes, dict) else list(shapes)
    if not shapes:
        raise ValueError("shapes: empty sequence; pad_shapes needs at least one Shape")
    for s in shapes:
        if not isinstance(s, Shape):
            raise TypeError(f"shapes: {s!r} is not a Shape (build one with Shape, from_spheres or from_axes)")
    n = _check_subcells(n)
    _check_density(rho_s)
    capacity = max(s.n_spheres for s in shapes) if capacity is None else capacity
    for s in shapes:
        _check_capacity(s, capacity)
    parts = [_padded(s, capacity) for s in shapes]
    c, r, m = (jnp.stack(x) for x in zip(*parts))
    clumps = _clumps_jit(c, r, m, jnp.asarray(rho_s, c.dtype), n)
    if dtype is not None:
        clumps = jax.tree_util.tree_map(lambda a: a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a,
                                        clumps)
    clumps.__check_init__()
    return clumps


def make_clump(shape: Shape, capacity: int | None = None, *, rho_s=RHO_S, n: int = DEFAULT_SUBCELLS) -> Clump:
    """One stone as a ``Clump`` (no batch axis), padded to ``capacity`` spheres (default: its
    own sphere count)."""
    return jax.tree_util.tree_map(lambda x: x[0], pad_shapes([shape], capacity, rho_s=rho_s, n=n))


# ----------------------------------------------------------------------------------------
# Drawing
# ----------------------------------------------------------------------------------------

def describe(shapes: dict | None = None, *, rho_s=RHO_S, n: int = DEFAULT_SUBCELLS) -> list[dict]:
    """One row per shape: name, sphere count, a:b:c (principal lengths relative to a),
    Zingg class, nominal diameter [m], volume [m^3], mass [kg], principal moments [kg m^2]."""
    shapes = library(n=n) if shapes is None else shapes
    rows = []
    for name, s in shapes.items():
        p = rigid_properties(s, rho_s=rho_s, n=n)
        lengths = np.sort(np.asarray(p.lengths))[::-1]
        rows.append(dict(name=name, spheres=s.n_spheres, abc=tuple(lengths / lengths[0]),
                         zingg=zingg_class(lengths), diameter=float(p.diameter), volume=float(p.volume),
                         mass=float(p.mass), moments=tuple(np.asarray(p.moments).tolist())))
    return rows


def plot_shapes(ax_or_fig=None, shapes: dict | None = None, *, resolution: int = 24):
    """Draw the shapes (default: the five library shapes at D = 0.1 m) with matplotlib 3-D,
    one panel each, titled with a:b:c, volume and principal moments.

    ``ax_or_fig``: None (a new figure), a matplotlib Figure (panels are added to it), or a
    sequence of 3-D axes, one per shape. Returns the figure.
    """
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    shapes = library() if shapes is None else shapes
    rows = {r["name"]: r for r in describe(shapes)}
    if ax_or_fig is None or hasattr(ax_or_fig, "add_subplot"):
        fig = ax_or_fig or plt.figure(figsize=(3.2 * len(shapes), 4.2))
        axes = [fig.add_subplot(1, len(shapes), i + 1, projection="3d") for i in range(len(shapes))]
    else:
        axes = list(ax_or_fig)
        fig = axes[0].figure
    u = np.linspace(0, 2 * np.pi, resolution)
    v = np.linspace(0, np.pi, resolution // 2 + 1)
    ux, uy = np.outer(np.cos(u), np.sin(v)), np.outer(np.sin(u), np.sin(v))
    uz = np.outer(np.ones_like(u), np.cos(v))
    colours = plt.get_cmap("tab10")
    lim = max(float(np.max(np.abs(s.centres) + s.radii[:, None])) for s in shapes.values())  # one scale
    for k, (ax, (name, s)) in enumerate(zip(axes, shapes.items())):
        for c, r in zip(s.centres, s.radii):
            ax.plot_surface(c[0] + r * ux, c[1] + r * uy, c[2] + r * uz, color=colours(k), alpha=0.55,
                            linewidth=0, shade=True)
        ax.set_xlim(-lim, lim), ax.set_ylim(-lim, lim), ax.set_zlim(-lim, lim)
        ax.set_box_aspect((1, 1, 1))
        for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
            axis.set_major_locator(MaxNLocator(3, symmetric=True))
        ax.tick_params(labelsize=6)
        ax.set_xlabel("x [m]", fontsize=7), ax.set_ylabel("y [m]", fontsize=7), ax.set_zlabel("z [m]", fontsize=7)
        row = rows[name]
        m = row["moments"]
        count = f"{row['spheres']} sphere" + ("s" if row["spheres"] > 1 else "")
        ax.set_title(f"{name} ({count}, {row['zingg']})\n"
                     f"a:b:c = 1:{row['abc'][1]:.2f}:{row['abc'][2]:.2f}\n"
                     f"V = {row['volume'] * 1e6:.1f} cm$^3$, D = {row['diameter'] * 100:.1f} cm\n"
                     f"I = {m[0] * 1e4:.2f}, {m[1] * 1e4:.2f}, {m[2] * 1e4:.2f} $10^{{-4}}$ kg m$^2$",
                     fontsize=8)
    return fig
