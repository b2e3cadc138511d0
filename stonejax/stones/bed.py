"""A rough channel bed: one layer of fixed spheres of irregular radii.

The paper (Fukuda, Fukuoka & Uchida, section on the computational conditions) lays the bed
of its experimental channel as a layer of fixed spheres of irregular radii whose heights vary
within 0.02 m. Read here as the spread of the sphere tops, the bed's surface roughness
(``top_range``, default 0.02 m); the radii are a separate range (``radius``), which the paper
does not state, so both are arguments and either reading of its phrase can be set. The spheres
take part in the contacts (12) as fixed spheres (sphere-bed contacts) and never move.

Algorithm (``rough_bed``, host-side NumPy, float64, all lengths in [m]):

1. A hexagonal lattice of spacing s covers the rectangle [x0, x0 + length] x [y0, y0 + width]:
   rows along x (the flow direction) a distance s sqrt(3)/2 apart, alternate rows shifted by
   s/2, its origin at the corner (x0, y0). A lattice point is kept when it lies within
   s / sqrt(3) of the rectangle (the covering radius of the lattice: every point of the plane
   is that close to a lattice point).
2. From ``np.random.default_rng(seed)``, in this order: radii r_i uniform in [r_min, r_max],
   tops t_i uniform in [z_top - top_range, z_top], and a lateral jitter of each point uniform
   in a disc of radius j s (j = ``jitter``). The jittered points are then clipped into the
   rectangle, so every centre lies inside it; centre z_i = t_i - r_i.

Coverage. Clipping onto the rectangle moves a centre no farther from any point of it, so every
point p of the rectangle lies within the covering radius R_c = s (1/sqrt(3) + j) of some centre,
horizontally. A probe sphere of radius p lowered vertically there rests on that sphere at the
latest, with its centre at z_i + sqrt((r_i + p)^2 - R_c^2) or above, whenever R_c < r_min + p.
That is lowest for the lowest top and, as d/dr (sqrt((r + p)^2 - R_c^2) - r) > 0, for the
smallest radius, so the probe's lowest point never descends below

    z_floor(p) = z_top - top_range - r_min - p + sqrt((r_min + p)^2 - R_c^2)        (F)

(``probe_floor``). A probe of radius r_min falls through nowhere when R_c < 2 r_min, which
bounds the spacing: s < 2 r_min / (1/sqrt(3) + j). The default spacing is the smaller of
0.9 (r_min + r_max) (neighbours overlap: 0.9 of the mean diameter) and
sqrt(3) r_min / (1/sqrt(3) + j), at which (F) for p = r_min is z_top - top_range - r_min:
with the default spacing a sphere of radius r_min or more sinks at most r_min below the lowest
top. ``resting_height`` lowers a probe onto the bed itself, for checks.
"""
from __future__ import annotations

import dataclasses
import math
import numbers

import jax.numpy as jnp
import numpy as np

PAPER_TOP_RANGE = 0.02
"""Spread of the tops of the paper's bed spheres [m]."""

DEFAULT_JITTER = 0.1
"""Lateral jitter of the lattice points, as a fraction of the spacing."""

MAX_JITTER = 0.5

_SQRT3 = math.sqrt(3.0)


def _covering_factor(jitter: float) -> float:
    """R_c / s: covering radius of the jittered hexagonal lattice over its spacing."""
    return 1.0 / _SQRT3 + jitter


@dataclasses.dataclass(frozen=True, eq=False)
class Bed:
    """A bed of fixed spheres over a rectangle (from ``rough_bed``).

    Fields [units]:
      centres: (M, 3) sphere centres [m], read-only.
      radii: (M,) sphere radii [m], read-only.
      bounds: (x0, x1, y0, y1), the rectangle covered [m].
      radius_range: (r_min, r_max), the range the radii were drawn from [m].
      z_top: highest allowed sphere top [m].
      top_range: the tops lie in [z_top - top_range, z_top] [m].
      spacing: lattice spacing s [m].
      jitter: lateral jitter of the lattice points, a fraction of s.
      seed: the seed of ``np.random.default_rng``.
    """

    centres: np.ndarray
    radii: np.ndarray
    bounds: tuple
    radius_range: tuple
    z_top: float
    top_range: float
    spacing: float
    jitter: float
    seed: int

    def __post_init__(self):
        c = np.array(self.centres, dtype=float)
        r = np.array(self.radii, dtype=float)
        if c.ndim != 2 or c.shape[1] != 3 or c.shape[0] == 0:
            raise ValueError(f"Bed.centres.shape = {c.shape}: must be (M, 3) with M >= 1")
        if r.shape != (c.shape[0],):
            raise ValueError(f"Bed.radii.shape = {r.shape}: must be ({c.shape[0]},), one radius per centre")
        if not np.all(np.isfinite(c)):
            raise ValueError("Bed.centres: must be finite [m]")
        bad = np.flatnonzero(~(np.isfinite(r) & (r > 0)))
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"Bed.radii[{i}] = {float(r[i])!r}: must be > 0 and finite [m]")
        c.setflags(write=False)
        r.setflags(write=False)
        object.__setattr__(self, "centres", c)
        object.__setattr__(self, "radii", r)
        object.__setattr__(self, "bounds", tuple(float(v) for v in self.bounds))
        object.__setattr__(self, "radius_range", tuple(float(v) for v in self.radius_range))

    @property
    def n_spheres(self) -> int:
        return int(self.radii.shape[0])

    @property
    def tops(self) -> np.ndarray:
        """z of the top of each sphere, centres z + radii [m]."""
        return self.centres[:, 2] + self.radii

    @property
    def covering_radius(self) -> float:
        """R_c = s (1/sqrt(3) + jitter) [m]: every point of the rectangle lies within R_c of
        some centre, horizontally."""
        return self.spacing * _covering_factor(self.jitter)

    def as_jax(self, dtype=None):
        """(centres (M, 3), radii (M,)) as JAX arrays of ``dtype`` (default: JAX's float)."""
        dtype = dtype or jnp.result_type(float)
        return jnp.asarray(self.centres, dtype), jnp.asarray(self.radii, dtype)

    def __repr__(self):
        x0, x1, y0, y1 = self.bounds
        return (f"Bed({self.n_spheres} spheres over [{x0:g}, {x1:g}] x [{y0:g}, {y1:g}] m, radii "
                f"{self.radius_range[0]:g}-{self.radius_range[1]:g} m, tops within {self.top_range:g} m "
                f"below {self.z_top:g} m, seed {self.seed})")


# ----------------------------------------------------------------------------------------
# Validation
# ----------------------------------------------------------------------------------------

def _real(name, v, unit="[m]"):
    if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
        raise ValueError(f"{name} = {v!r}: must be a finite number {unit}")
    return float(v)


def _positive(name, v):
    v2 = _real(name, v)
    if not v2 > 0:
        raise ValueError(f"{name} = {v!r}: must be > 0 and finite [m]")
    return v2


def _radius_range(radius):
    msg = (f"radius = {radius!r}: must be one radius r or a pair (r_min, r_max) with "
           f"0 < r_min <= r_max, finite [m]")
    if isinstance(radius, numbers.Real) and not isinstance(radius, bool):
        pair = (radius, radius)
    else:
        try:
            pair = tuple(radius)
        except TypeError:
            raise ValueError(msg) from None
        if len(pair) != 2:
            raise ValueError(msg)
    if not all(isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v) for v in pair):
        raise ValueError(msg)
    r_min, r_max = float(pair[0]), float(pair[1])
    if not 0 < r_min <= r_max:
        raise ValueError(msg)
    return r_min, r_max


def max_spacing(radius, jitter: float = DEFAULT_JITTER) -> float:
    """The spacing below which no probe of radius r_min falls through the bed:
    2 r_min / (1/sqrt(3) + jitter) [m] (exclusive)."""
    return 2.0 * _radius_range(radius)[0] / _covering_factor(_jitter(jitter))


def default_spacing(radius, jitter: float = DEFAULT_JITTER) -> float:
    """min(0.9 (r_min + r_max), sqrt(3) r_min / (1/sqrt(3) + jitter)) [m]: neighbours overlap,
    and a probe of radius r_min sinks at most r_min below the lowest top (F)."""
    r_min, r_max = _radius_range(radius)
    return min(0.9 * (r_min + r_max), _SQRT3 * r_min / _covering_factor(_jitter(jitter)))


def _jitter(jitter):
    j = _real("jitter", jitter, "(a fraction of the spacing)")
    if not 0 <= j < MAX_JITTER:
        raise ValueError(f"jitter = {jitter!r}: must be in [0, {MAX_JITTER}) (a fraction of the spacing)")
    return j


def _seed(seed):
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise ValueError(f"seed = {seed!r}: must be an integer >= 0")
    return int(seed)


# ----------------------------------------------------------------------------------------
# The bed
# ----------------------------------------------------------------------------------------

def _lattice(x0, x1, y0, y1, s):
    """Points of the hexagonal lattice of spacing s with origin (x0, y0) (rows along x, a
    distance s sqrt(3)/2 apart, odd rows shifted by s/2) within s/sqrt(3) of the rectangle."""
    h = s * _SQRT3 / 2.0
    reach = s / _SQRT3
    j = np.arange(math.floor(-reach / h) - 1, math.ceil((y1 - y0 + reach) / h) + 2)
    i = np.arange(math.floor(-reach / s) - 2, math.ceil((x1 - x0 + reach) / s) + 2)
    jj, ii = np.meshgrid(j, i, indexing="ij")
    x = x0 + (ii + 0.5 * (jj % 2)) * s
    y = y0 + jj * h
    dx = np.maximum(np.maximum(x0 - x, x - x1), 0.0)
    dy = np.maximum(np.maximum(y0 - y, y - y1), 0.0)
    keep = dx * dx + dy * dy <= (reach * (1.0 + 1e-12)) ** 2
    return x[keep], y[keep]


def rough_bed(length: float, width: float, *, radius, top_range: float = PAPER_TOP_RANGE,
              z_top: float = 0.0, origin=(0.0, 0.0), seed: int = 0, spacing: float | None = None,
              jitter: float = DEFAULT_JITTER) -> Bed:
    """A layer of fixed spheres of irregular radii over the rectangle
    [x0, x0 + length] x [y0, y0 + width], (x0, y0) = ``origin`` [m] (module docstring).

    ``radius``: r, or (r_min, r_max), the radii are uniform in it [m]. ``top_range``: the
    tops z + r are uniform in [z_top - top_range, z_top] [m] (0.02 m in the paper).
    ``spacing``: the lattice spacing s [m], below ``max_spacing(radius, jitter)``; default
    ``default_spacing(radius, jitter)``. ``jitter``: lateral jitter, a fraction of s in
    [0, 0.5). ``seed``: an integer >= 0 for ``np.random.default_rng``; the same arguments give
    identical arrays. All centres lie inside the rectangle; a probe of radius p lowered anywhere
    over it stops with its lowest point at ``probe_floor(bed, p)`` or above.
    """
    length = _positive("length", length)
    width = _positive("width", width)
    r_min, r_max = _radius_range(radius)
    top_range = _real("top_range", top_range)
    if not top_range >= 0:
        raise ValueError(f"top_range = {top_range!r}: must be >= 0 and finite [m]")
    z_top = _real("z_top", z_top)
    try:
        ox, oy = origin
    except (TypeError, ValueError):
        raise ValueError(f"origin = {origin!r}: must be a pair (x0, y0) of finite numbers [m]") from None
    ox, oy = _real("origin[0]", ox), _real("origin[1]", oy)
    jitter = _jitter(jitter)
    seed = _seed(seed)
    s_max = max_spacing((r_min, r_max), jitter)
    if spacing is None:
        spacing = default_spacing((r_min, r_max), jitter)
    else:
        spacing = _positive("spacing", spacing)
        if not spacing < s_max:
            raise ValueError(f"spacing = {spacing!r}: must be in (0, {s_max:.6g}) [m], below "
                             f"2 r_min / (1/sqrt(3) + jitter) with r_min = {r_min!r}, jitter = {jitter!r}, "
                             f"or a sphere of radius r_min could fall through the bed")
    x0, x1, y0, y1 = ox, ox + length, oy, oy + width
    x, y = _lattice(x0, x1, y0, y1, spacing)
    m = x.size
    rng = np.random.default_rng(seed)
    radii = rng.uniform(r_min, r_max, m) if r_max > r_min else np.full(m, r_min)
    tops = rng.uniform(z_top - top_range, z_top, m) if top_range > 0 else np.full(m, z_top)
    rho = jitter * spacing * np.sqrt(rng.uniform(0.0, 1.0, m))
    theta = rng.uniform(0.0, 2.0 * np.pi, m)
    x = np.clip(x + rho * np.cos(theta), x0, x1)
    y = np.clip(y + rho * np.sin(theta), y0, y1)
    centres = np.stack([x, y, tops - radii], axis=1)
    return Bed(centres=centres, radii=radii, bounds=(x0, x1, y0, y1), radius_range=(r_min, r_max),
               z_top=z_top, top_range=top_range, spacing=spacing, jitter=jitter, seed=seed)


# ----------------------------------------------------------------------------------------
# Probing: how deep a sphere lowered onto the bed goes
# ----------------------------------------------------------------------------------------

def probe_floor(bed: Bed, probe_radius: float) -> float:
    """The guaranteed lowest point (F) of a probe sphere of radius ``probe_radius`` [m] lowered
    vertically anywhere over the bed's rectangle [m]; -inf where R_c >= r_min + p (no
    guarantee: the probe may fall through)."""
    p = _positive("probe_radius", probe_radius)
    r_min = bed.radius_range[0]
    rc = bed.covering_radius
    if rc >= r_min + p:
        return -math.inf
    return bed.z_top - bed.top_range - r_min - p + math.sqrt((r_min + p) ** 2 - rc * rc)


def resting_height(bed: Bed, xy, probe_radius: float, *, chunk: int = 4096) -> np.ndarray:
    """Height [m] of the centre of a probe sphere of radius ``probe_radius`` [m] lowered
    vertically onto the bed at each point ``xy`` (..., 2) [m]: the largest
    z_i + sqrt((r_i + p)^2 - d_i^2) over the spheres at horizontal distance d_i < r_i + p;
    -inf where no sphere is in reach (the probe falls through). NumPy, in chunks of points
    sorted by x, each against the spheres within reach in x."""
    p = _positive("probe_radius", probe_radius)
    xy = np.asarray(xy, dtype=float)
    if xy.shape[-1:] != (2,):
        raise ValueError(f"xy.shape = {xy.shape}: must be (..., 2)")
    pts = xy.reshape(-1, 2)
    out = np.full(pts.shape[0], -np.inf)
    order = np.argsort(pts[:, 0], kind="stable")
    sx = np.argsort(bed.centres[:, 0], kind="stable")
    cx = bed.centres[sx, 0]
    reach = float(bed.radii.max()) + p
    for k in range(0, order.size, chunk):
        idx = order[k:k + chunk]
        q = pts[idx]
        lo, hi = np.searchsorted(cx, [q[0, 0] - reach, q[-1, 0] + reach], side="left")
        if lo == hi:
            continue
        sel = sx[lo:hi]
        c, r = bed.centres[sel], bed.radii[sel]
        d2 = (q[:, None, 0] - c[None, :, 0]) ** 2 + (q[:, None, 1] - c[None, :, 1]) ** 2
        a2 = (r[None, :] + p) ** 2 - d2
        z = np.where(a2 > 0, c[None, :, 2] + np.sqrt(np.maximum(a2, 0.0)), -np.inf)
        out[idx] = z.max(axis=1)
    return out.reshape(xy.shape[:-1])
