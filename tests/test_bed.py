"""The rough bed: tops and radii within their ranges and spread over them, centres inside the
rectangle, no hole anywhere over it (a probe lowered on a grid never sinks below the bound (F),
checked against the exact depth of a regular bed and shown to catch a missing sphere), seed
reproducibility, bad input."""
import dataclasses
import math

import jax.numpy as jnp
import numpy as np
import pytest

from stonejax import stones as st
from stonejax.stones import bed as bedmod

RANGES = [(0.01, 0.03), (0.02, 0.02), (0.005, 0.05)]


def _grid(bed, n=(241, 121)):
    """A grid over the rectangle, its edges and corners included, (ny, nx, 2)."""
    x0, x1, y0, y1 = bed.bounds
    return np.stack(np.meshgrid(np.linspace(x0, x1, n[0]), np.linspace(y0, y1, n[1])), -1)


def _lowest(bed, p):
    """Lowest point of a probe of radius p lowered onto the bed over the grid [m]."""
    return float((st.resting_height(bed, _grid(bed), p) - p).min())


@pytest.mark.parametrize("radius", RANGES)
def test_tops_and_radii_in_range_and_spread(radius):
    bed = st.rough_bed(1.2, 0.6, radius=radius, top_range=0.02, z_top=0.3, seed=3)
    tops, r = bed.tops, bed.radii
    assert bed.n_spheres > 300
    assert np.all(tops <= 0.3 + 1e-12) and np.all(tops >= 0.28 - 1e-12)
    assert np.all(r >= radius[0]) and np.all(r <= radius[1])
    # spread over the whole range: near both ends, and each quarter holds about a quarter
    assert tops.min() < 0.28 + 0.002 and tops.max() > 0.3 - 0.002
    quarters = np.histogram(tops, bins=4, range=(0.28, 0.3))[0] / bed.n_spheres
    assert np.all(np.abs(quarters - 0.25) < 0.07), quarters
    if radius[1] > radius[0]:
        span = radius[1] - radius[0]
        assert r.min() < radius[0] + 0.05 * span and r.max() > radius[1] - 0.05 * span
        assert np.all(np.abs(np.histogram(r, bins=4, range=radius)[0] / bed.n_spheres - 0.25) < 0.07)


def test_flat_top_and_single_radius():
    bed = st.rough_bed(0.4, 0.3, radius=0.02, top_range=0.0, z_top=-0.1)
    np.testing.assert_allclose(bed.tops, -0.1, atol=1e-15)
    assert np.all(bed.radii == 0.02) and bed.radius_range == (0.02, 0.02)


@pytest.mark.parametrize("radius", RANGES)
@pytest.mark.parametrize("seed", [0, 7])
def test_centres_inside_and_no_hole(radius, seed):
    """Every centre lies in the rectangle; a probe of radius r_min (and of 2 r_min) lowered
    anywhere over it stops at or above (F), which for the default spacing is at most r_min
    below the lowest top: z_top - top_range - r_min."""
    x0, y0 = -0.3, 1.5
    bed = st.rough_bed(0.8, 0.4, radius=radius, origin=(x0, y0), z_top=0.05, seed=seed)
    assert bed.bounds == (x0, x0 + 0.8, y0, y0 + 0.4)
    c = bed.centres
    assert np.all((c[:, 0] >= x0) & (c[:, 0] <= x0 + 0.8) & (c[:, 1] >= y0) & (c[:, 1] <= y0 + 0.4))
    r_min = radius[0]
    floor = st.probe_floor(bed, r_min)
    assert floor >= 0.05 - 0.02 - r_min - 1e-12
    lowest = _lowest(bed, r_min)
    assert lowest >= floor - 1e-12, (lowest, floor)
    assert _lowest(bed, 2 * r_min) >= st.probe_floor(bed, 2 * r_min) - 1e-12
    # the rectangle is covered up to its edges and corners, not beyond: outside the reach of
    # every sphere the probe falls through
    far = np.array([[x0 - 0.5, y0], [x0, y0 + 1.0]])
    assert np.all(st.resting_height(bed, far, r_min) == -np.inf)


def test_resting_height_exact_on_a_regular_bed():
    """Equal spheres (r), flat tops, no jitter: the deepest point is the hole at the centroid
    of a lattice triangle, a distance s/sqrt(3) from three centres, where the probe of radius r
    stops with its centre at z_top - r + sqrt(4 r^2 - s^2 / 3). The grid's minimum reaches it
    to within the grid's resolution, and (F) equals it."""
    r, s = 0.02, 0.036
    bed = st.rough_bed(0.5, 0.3, radius=r, top_range=0.0, jitter=0.0, spacing=s)
    exact = -r + math.sqrt(4 * r * r - s * s / 3)
    hole = np.array([3.5 * s, s * math.sqrt(3) / 6])  # centroid of (3s, 0), (4s, 0), (3.5s, h)
    assert st.resting_height(bed, hole, r) == pytest.approx(exact, abs=1e-14)
    grid = np.stack(np.meshgrid(np.linspace(0, 0.5, 501), np.linspace(0, 0.3, 301)), -1)
    lowest = float(st.resting_height(bed, grid, r).min())
    assert exact - 1e-12 <= lowest < exact + 2e-4
    assert st.probe_floor(bed, r) == pytest.approx(exact - r, abs=1e-14)


def test_probe_detects_a_missing_sphere():
    """The coverage check can fail. On the regular bed, where (F) is exact, one sphere removed
    lets the probe sink into the hexagonal hole onto the six neighbours at distance s, its
    lowest point at -2 r + sqrt(4 r^2 - s^2); on a rough bed, the seven spheres around a point
    (within 1.6 s) removed let it fall through."""
    r, s = 0.02, 0.036
    bed = st.rough_bed(0.5, 0.3, radius=r, top_range=0.0, jitter=0.0, spacing=s)
    gone = np.array([7 * s, 2 * s * math.sqrt(3)])  # the lattice point (7, 4)
    holed = _without(bed, gone, 0.1 * s)
    assert holed.n_spheres == bed.n_spheres - 1
    exact = -2 * r + math.sqrt(4 * r * r - s * s)
    assert st.resting_height(holed, gone, r) - r == pytest.approx(exact, abs=1e-14)
    assert exact - 1e-12 <= _lowest(holed, r) < exact + 1e-3
    assert _lowest(holed, r) < st.probe_floor(bed, r) - 0.01
    rough = st.rough_bed(0.5, 0.3, radius=(0.015, 0.02), seed=1)
    assert _lowest(rough, 0.015) >= st.probe_floor(rough, 0.015)
    holed = _without(rough, [0.25, 0.15], 1.6 * rough.spacing)
    assert holed.n_spheres <= rough.n_spheres - 7
    assert _lowest(holed, 0.015) == -np.inf


def _without(bed, xy, radius):
    """The bed less its spheres centred within ``radius`` of ``xy``, horizontally."""
    keep = np.sum((bed.centres[:, :2] - xy) ** 2, 1) > radius * radius
    return dataclasses.replace(bed, centres=bed.centres[keep], radii=bed.radii[keep])


def test_seed_reproducible():
    kw = {"radius": (0.01, 0.03), "top_range": 0.02, "seed": 11}
    a, b = st.rough_bed(0.6, 0.3, **kw), st.rough_bed(0.6, 0.3, **kw)
    assert np.array_equal(a.centres, b.centres) and np.array_equal(a.radii, b.radii)
    c = st.rough_bed(0.6, 0.3, **{**kw, "seed": 12})
    assert c.n_spheres == a.n_spheres  # the same lattice
    assert not np.array_equal(a.radii, c.radii) and not np.array_equal(a.centres, c.centres)
    assert a.seed == 11 and c.seed == 12


def test_immutable_and_as_jax():
    bed = st.rough_bed(0.3, 0.2, radius=(0.01, 0.02))
    with pytest.raises(ValueError):
        bed.centres[0, 0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        bed.seed = 3
    c, r = bed.as_jax()
    assert c.dtype == jnp.float64 and c.shape == (bed.n_spheres, 3) and r.shape == (bed.n_spheres,)
    assert bed.as_jax(jnp.float32)[0].dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(c), bed.centres)


def test_spacing_limits():
    r = (0.01, 0.03)
    s_max = bedmod.max_spacing(r)
    assert s_max == pytest.approx(2 * 0.01 / (1 / math.sqrt(3) + bedmod.DEFAULT_JITTER))
    assert bedmod.default_spacing(r) < s_max
    assert bedmod.default_spacing((0.02, 0.02)) == pytest.approx(0.036)  # 0.9 of the diameter
    bed = st.rough_bed(0.5, 0.3, radius=r, spacing=0.999 * s_max)  # just allowed: no fall-through
    floor = st.probe_floor(bed, 0.01)
    assert floor > -np.inf                                         # (F) still holds a guarantee
    assert _lowest(bed, 0.01) >= floor - 1e-12                      # and the probe stops above it


@pytest.mark.parametrize("kwargs, field", [
    ({"length": 0.0}, "length"),
    ({"length": float("nan")}, "length"),
    ({"width": -1.0}, "width"),
    ({"width": "1"}, "width"),
    ({"radius": (0.03, 0.01)}, "radius"),
    ({"radius": (0.0, 0.01)}, "radius"),
    ({"radius": (0.01, float("inf"))}, "radius"),
    ({"radius": (0.01, 0.02, 0.03)}, "radius"),
    ({"radius": -0.01}, "radius"),
    ({"top_range": -0.01}, "top_range"),
    ({"top_range": float("inf")}, "top_range"),
    ({"z_top": float("nan")}, "z_top"),
    ({"spacing": 0.0}, "spacing"),
    ({"spacing": 0.1}, "spacing"),
    ({"jitter": 0.5}, "jitter"),
    ({"jitter": -0.1}, "jitter"),
    ({"origin": (0.0, float("inf"))}, "origin[1]"),
    ({"origin": 0.0}, "origin"),
    ({"seed": -1}, "seed"),
    ({"seed": 1.5}, "seed"),
])
def test_bad_input(kwargs, field):
    args = {"length": 1.0, "width": 0.5, "radius": (0.01, 0.03)}
    args.update(kwargs)
    with pytest.raises(ValueError) as e:
        st.rough_bed(args.pop("length"), args.pop("width"), **args)
    msg = str(e.value)
    assert msg.startswith(f"{field} = "), msg
    assert repr(kwargs[next(iter(kwargs))]) in msg or field == "origin[1]", msg
    if field == "spacing" and kwargs["spacing"] > 0:
        assert "fall through" in msg and f"{bedmod.max_spacing((0.01, 0.03)):.6g}" in msg


def test_bad_probe_and_bed():
    bed = st.rough_bed(0.3, 0.2, radius=0.02)
    with pytest.raises(ValueError, match="probe_radius = 0"):
        st.probe_floor(bed, 0)
    with pytest.raises(ValueError, match=r"xy.shape = \(3,\)"):
        st.resting_height(bed, np.zeros(3), 0.02)
    with pytest.raises(ValueError, match=r"Bed.radii\[0\] = -1.0"):
        dataclasses.replace(bed, radii=np.r_[-1.0, bed.radii[1:]])
