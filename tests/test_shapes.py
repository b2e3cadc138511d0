"""Stone shapes: sub-cell integration of volume, centre of gravity and inertia against
analytic values, its convergence order, principal frames, the library, padding, bad input."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stonejax import stones as st


def _lens_union_volume(r1, r2, d):
    """Union of two overlapping spheres: the sum less the lens
    V = pi (r1 + r2 - d)^2 (d^2 + 2 d r2 - 3 r2^2 + 2 d r1 + 6 r1 r2 - 3 r1^2) / (12 d)."""
    lens = np.pi * (r1 + r2 - d) ** 2 * (d * d + 2 * d * r2 - 3 * r2 * r2 + 2 * d * r1 + 6 * r1 * r2
                                         - 3 * r1 * r1) / (12 * d)
    return 4.0 / 3.0 * np.pi * (r1 ** 3 + r2 ** 3) - lens


def _dumbbell_exact(r1, r2, d, rho=1.0):
    """Volume, centre (on the axis, sphere 1 at 0, sphere 2 at d) and the axial and transverse
    moments about the centre of the union of two spheres, by slices normal to the axis: the
    slice is the larger of the two discs, so each piece is a polynomial in x, integrated
    exactly by Gauss-Legendre."""
    if d >= r1 + r2:  # disjoint
        pieces = [(-r1, r1, 0.0, r1), (d - r2, d + r2, d, r2)]
    else:
        xs = (d * d + r1 * r1 - r2 * r2) / (2 * d)  # plane of the lens
        pieces = [(-r1, xs, 0.0, r1), (xs, d + r2, d, r2)]
    t, w = np.polynomial.legendre.leggauss(8)
    mom = np.zeros(5)  # V, int x, int x^2 A, int rho^4, int rho^2 (disc area / pi)
    for a, b, c, r in pieces:
        x = 0.5 * (b - a) * t + 0.5 * (a + b)
        ww = 0.5 * (b - a) * w
        s2 = r * r - (x - c) ** 2
        mom += [np.sum(ww * np.pi * s2), np.sum(ww * np.pi * s2 * x), np.sum(ww * np.pi * s2 * x * x),
                np.sum(ww * np.pi * s2 * s2), 0.0]
    v, m1, m2, m4 = mom[:4]
    g = m1 / v
    axial = rho * m4 / 2.0
    transverse = rho * (m4 / 4.0 + m2 - g * g * v)
    return v, g, axial, transverse


def _rotation(seed):
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


SPHERE = st.Shape([[0.1, 0.2, 0.3]], [0.7], "sphere")
LENSES = [(0.6, 0.5, 0.9), (1.0, 1.0, 1.2), (0.5, 0.3, 0.35)]


def test_volume_of_sphere_and_lens_at_default_subcells():
    v = float(st.rigid_properties(SPHERE).volume)
    assert abs(v / (4.0 / 3.0 * np.pi * 0.7 ** 3) - 1) <= 3e-3
    for r1, r2, d in LENSES:
        shape = st.Shape([[0.0, 0.0, 0.0], [d, 0.0, 0.0]] @ _rotation(3).T, [r1, r2])
        v = float(st.rigid_properties(shape).volume)
        assert abs(v / _lens_union_volume(r1, r2, d) - 1) <= 3e-3, (r1, r2, d)


def test_volume_converges_with_order_at_least_one():
    shapes = [SPHERE, st.Shape([[0.0, 0.0, 0.0], [0.9, 0.0, 0.0]], [0.6, 0.5])]
    exact = np.array([4.0 / 3.0 * np.pi * 0.7 ** 3, _lens_union_volume(0.6, 0.5, 0.9)])
    ns = np.array([16, 32, 64, 128, 256])
    err = np.array([np.abs(np.asarray(st.pad_shapes(shapes, n=int(n)).volume) / exact - 1) for n in ns])
    for k in range(2):
        order = -np.polyfit(np.log(ns), np.log(err[:, k]), 1)[0]  # least squares over the doublings
        assert order >= 1.0, (k, order, err[:, k])
        assert err[-1, k] < err[0, k] / 30


@pytest.mark.slow
def test_volume_criterion_holds_for_every_count_from_the_default_to_256():
    """The 0/1 indicator makes the error fluctuate with n: check every count, not one."""
    shapes = [SPHERE] + [st.Shape([[0.0, 0.0, 0.0], [d, 0.0, 0.0]] @ _rotation(3).T, [r1, r2]) for r1, r2, d in LENSES]
    exact = np.array([4.0 / 3.0 * np.pi * 0.7 ** 3] + [_lens_union_volume(*x) for x in LENSES])
    worst = max(np.max(np.abs(np.asarray(st.pad_shapes(shapes, n=n).volume) / exact - 1))
                for n in range(st.DEFAULT_SUBCELLS, 257))
    assert worst <= 1.5e-3


def test_single_sphere_centre_and_inertia():
    p = st.rigid_properties(SPHERE, rho_s=2650.0)
    np.testing.assert_allclose(p.centre, [0.1, 0.2, 0.3], rtol=0, atol=1e-12)  # symmetric lattice
    exact = 0.4 * 2650.0 * 4.0 / 3.0 * np.pi * 0.7 ** 5
    np.testing.assert_allclose(np.diag(np.asarray(p.inertia)), exact, rtol=3e-3)
    assert np.max(np.abs(np.asarray(p.inertia) - np.diag(np.diag(np.asarray(p.inertia))))) < 1e-12 * exact
    assert float(p.mass) == pytest.approx(2650.0 * float(p.volume), rel=1e-14)


@pytest.mark.parametrize("r1,r2,d", [(0.6, 0.5, 0.9), (0.5, 0.3, 1.1)])
def test_dumbbell_centre_and_inertia_tensor(r1, r2, d):
    rot = _rotation(7)  # the dumbbell axis is not a lattice axis
    origin = np.array([0.3, -0.2, 0.5])
    shape = st.Shape(origin + np.array([[0.0, 0.0, 0.0], [d, 0.0, 0.0]]) @ rot.T, [r1, r2])
    v, g, axial, transverse = _dumbbell_exact(r1, r2, d, rho=2650.0)
    if d < r1 + r2:
        assert v == pytest.approx(_lens_union_volume(r1, r2, d), rel=1e-13)
    p = st.rigid_properties(shape, rho_s=2650.0)
    assert float(p.volume) == pytest.approx(v, rel=3e-3)
    size = 2 * max(r1, r2) + d
    np.testing.assert_allclose(p.centre, origin + g * rot[:, 0], rtol=0, atol=1e-3 * size)
    exact = rot @ np.diag([axial, transverse, transverse]) @ rot.T
    err = np.linalg.norm(np.asarray(p.inertia) - exact) / np.linalg.norm(exact)
    assert err <= 3e-3
    np.testing.assert_allclose(p.moments, [axial, transverse, transverse], rtol=3e-3)
    assert abs(abs(float(np.asarray(p.axes)[:, 0] @ rot[:, 0])) - 1) < 1e-4  # the long axis is found


@pytest.mark.parametrize("name", st.LIBRARY_NAMES + ("user",))
def test_principal_axes_orthonormal_right_handed(name):
    rng = np.random.default_rng(0)
    shape = (st.library()[name] if name != "user" else
             st.Shape(rng.normal(size=(7, 3)) * 0.05, rng.uniform(0.03, 0.06, size=7), "user"))
    shape = st.Shape(shape.centres @ _rotation(11).T + 0.2, shape.radii, name)  # any frame
    p = st.rigid_properties(shape)
    a = np.asarray(p.axes)
    np.testing.assert_allclose(a.T @ a, np.eye(3), rtol=0, atol=1e-12)
    assert np.linalg.det(a) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(a @ np.diag(np.asarray(p.moments)) @ a.T, p.inertia, rtol=0,
                               atol=1e-12 * float(p.moments[-1]))
    assert np.all(np.diff(np.asarray(p.moments)) >= 0)
    body = st.principal_frame(shape, p)
    q = st.rigid_properties(body)  # the principal-frame shape: centre near 0, inertia near diagonal
    size = float(np.max(np.asarray(p.lengths)))
    assert np.max(np.abs(np.asarray(q.centre))) < 2e-3 * size
    off = np.asarray(q.inertia) - np.diag(np.diag(np.asarray(q.inertia)))
    assert np.max(np.abs(off)) < 3e-3 * float(q.moments[-1])
    np.testing.assert_allclose(q.moments, p.moments, rtol=3e-3)  # invariant under rotation


def test_library_spans_the_zingg_classes_at_nominal_diameter():
    lib = st.library(0.08)
    assert tuple(lib) == st.LIBRARY_NAMES
    for name, shape in lib.items():
        p = st.rigid_properties(shape)
        if name == "sphere":
            assert shape.n_spheres == 1 and float(shape.radii[0]) == pytest.approx(0.04, rel=1e-15)
            continue
        assert 8 <= shape.n_spheres <= 9
        assert float(p.diameter) == pytest.approx(0.08, rel=1e-12)  # D of the integrated volume
        assert st.zingg_class(p.lengths) == name
        ba, cb = st.axis_ratios(p.lengths)
        assert min(abs(ba - 2 / 3), abs(cb - 2 / 3)) > 0.05  # clearly inside its class
        lengths = np.asarray(p.lengths)
        assert lengths[0] >= lengths[1] >= lengths[2]  # body x long, z short (ascending moments)
        np.testing.assert_allclose(p.centre, 0.0, atol=2e-3 * 0.08)  # already in its principal frame
        np.testing.assert_allclose(np.asarray(p.axes), np.eye(3), atol=2e-2)


def test_scaling_is_exact_in_volume_and_inertia():
    shape = st.library()["blade"]
    p0 = st.rigid_properties(shape)
    s = 1.7
    p1 = st.rigid_properties(shape.scaled(s))
    assert float(p1.volume) == pytest.approx(s ** 3 * float(p0.volume), rel=1e-12)
    np.testing.assert_allclose(p1.moments, s ** 5 * np.asarray(p0.moments), rtol=1e-12)
    big = st.scale_to_diameter(shape, 0.25)
    assert float(st.rigid_properties(big).diameter) == pytest.approx(0.25, rel=1e-12)


@pytest.mark.parametrize("abc", [(0.3, 0.2, 0.1), (0.2, 0.18, 0.05), (0.1, 0.1, 0.1)])
def test_from_axes_fills_the_ellipsoid_with_its_lengths(abc):
    a, b, c = abc
    shape = st.from_axes(a, b, c)
    assert shape.n_spheres == 9
    lo = (shape.centres - shape.radii[:, None]).min(0)
    hi = (shape.centres + shape.radii[:, None]).max(0)
    np.testing.assert_allclose(hi - lo, abc, rtol=1e-12)
    u = np.random.default_rng(2).normal(size=(2000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    pts = shape.centres[:, None, :] + shape.radii[:, None, None] * u[None]
    assert np.max((pts ** 2 / (np.array(abc) / 2) ** 2).sum(-1)) <= 1 + 1e-9  # inside the ellipsoid
    p = st.rigid_properties(shape)
    assert float(p.volume) < np.pi / 6 * a * b * c * (1 + 3e-3)


def test_from_spheres_equals_arrays():
    spheres = [((0.0, 0.0, 0.0), 0.05), ((0.04, 0.01, 0.0), 0.03)]
    a = st.from_spheres(spheres, "pair")
    b = st.Shape([[0.0, 0.0, 0.0], [0.04, 0.01, 0.0]], [0.05, 0.03], "pair")
    np.testing.assert_array_equal(a.centres, b.centres)
    np.testing.assert_array_equal(a.radii, b.radii)


def test_padded_batch_equals_each_shape_alone():
    lib = st.library()
    batch = st.pad_shapes(lib, capacity=12)
    assert batch.centres.shape == (5, 12, 3) and batch.mask.shape == (5, 12)
    for k, shape in enumerate(lib.values()):
        one = st.make_clump(shape)  # its own sphere count, no padding
        s = shape.n_spheres
        assert one.capacity == s and bool(batch.mask[k, :s].all()) and not bool(batch.mask[k, s:].any())
        np.testing.assert_allclose(batch.centres[k, :s], one.centres, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(batch.centres[k, s:], 0.0)
        np.testing.assert_array_equal(batch.radii[k, s:], 0.0)
        for f in ("mass", "inertia", "volume"):
            np.testing.assert_allclose(getattr(batch, f)[k], getattr(one, f), rtol=1e-13)
    np.testing.assert_allclose(batch.diameter[1:], 0.1, rtol=1e-12)


def test_properties_jit_vmap_and_density_gradient():
    lib = st.library()
    c = jnp.stack([jnp.asarray(np.pad(s.centres, ((0, 9 - s.n_spheres), (0, 0)))) for s in lib.values()])
    r = jnp.stack([jnp.asarray(np.pad(s.radii, (0, 9 - s.n_spheres))) for s in lib.values()])
    m = r > 0
    f = jax.jit(jax.vmap(lambda c, r, m, rho: st.clump_properties(c, r, m, rho_s=rho).mass,
                         in_axes=(0, 0, 0, None)))
    np.testing.assert_allclose(f(c, r, m, 2650.0), st.pad_shapes(lib).mass, rtol=1e-13)
    dm = jax.grad(lambda rho: f(c, r, m, rho).sum())(2650.0)  # dM/drho_s = V
    np.testing.assert_allclose(dm, float(st.pad_shapes(lib).volume.sum()), rtol=1e-13)


def test_bad_input_names_the_field():
    with pytest.raises(ValueError, match=r"Shape\.radii\[1\] = 0\.0 .*must be > 0"):
        st.Shape([[0, 0, 0], [1, 0, 0]], [0.5, 0.0])
    with pytest.raises(ValueError, match=r"Shape\.radii\[0\] = -0\.1 .*must be > 0"):
        st.from_spheres([((0, 0, 0), -0.1)])
    with pytest.raises(ValueError, match=r"Shape\.centres: shape 'x' is empty \(0 spheres\)"):
        st.Shape(np.zeros((0, 3)), [], "x")
    with pytest.raises(ValueError, match=r"spheres: shape 'user' is empty"):
        st.from_spheres([])
    with pytest.raises(ValueError, match=r"Shape\.centres\.shape = \(2, 2\): must be \(n, 3\)"):
        st.Shape(np.zeros((2, 2)), [1.0, 1.0])
    for d in (0.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match=r"diameter = .*nominal diameter must be > 0"):
            st.scale_to_diameter(SPHERE, d)
    with pytest.raises(ValueError, match=r"diameter = 0"):
        st.library(0)
    lib = st.library()
    with pytest.raises(ValueError, match=r"capacity = 8: shape 'compact' has 9 spheres.*at least 9"):
        st.pad_shapes(lib, capacity=8)
    with pytest.raises(ValueError, match=r"capacity = 4: shape 'blade' has 8 spheres"):
        st.make_clump(lib["blade"], capacity=4)
    with pytest.raises(ValueError, match=r"capacity = 0: .*integer >= 1"):
        st.make_clump(SPHERE, capacity=0)
    with pytest.raises(ValueError, match=r"n = 0: the sub-cell count"):
        st.rigid_properties(SPHERE, n=0)
    with pytest.raises(ValueError, match=r"rho_s = -1\.0: must be > 0"):
        st.rigid_properties(SPHERE, rho_s=-1.0)
    with pytest.raises(ValueError, match=r"from_axes: c = 0: must be > 0"):
        st.from_axes(0.3, 0.2, 0)
    with pytest.raises(ValueError, match=r"must satisfy a >= b >= c"):
        st.from_axes(0.1, 0.2, 0.05)
    with pytest.raises(ValueError, match=r"Clump\.radii .*must be > 0"):
        c = st.make_clump(SPHERE)
        st.Clump(c.centres, -c.radii, c.mask, c.mass, c.inertia, c.volume)
