"""Rigid-body motion (8) (9) with quaternions: free fall with spin, torque-free invariants over
10^5 steps, the Dzhanibekov flip period, symmetric-top precession, convergence order, vmap
over the library shapes, gradients against finite differences, NaN safety, bad input."""
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stonejax import stones as st

ZERO = jnp.zeros(3)


@functools.cache
def _blade():
    """The library blade at D = 0.1 m: an asymmetric stone (I1 < I2 < I3)."""
    c = st.make_clump(st.library(0.1)["blade"])
    return jnp.asarray(c.inertia), jnp.asarray(c.mass)


N_STEPS = 100_000


@jax.jit
def _run(body, inertia, mass, dt, force=ZERO, torque=ZERO, gravity=ZERO):
    """10^5 steps with a force and torque held constant, recording per step (x, v, omega,
    world angular momentum, kinetic energy, R(q)). One compiled program for all the tests
    that use it."""
    def f(b, _):
        b = st.step(b, force, torque, inertia, mass, dt, gravity)
        return b, (b.x, b.v, b.omega, st.angular_momentum(b, inertia), st.kinetic_energy(b, inertia, mass),
                   st.rotation_matrix(b.q))
    return jax.lax.scan(f, body, None, length=N_STEPS)


@jax.jit
def _final(body, inertia, mass, dt, n, torque=ZERO):
    """The body after ``n`` (traced) steps with a constant torque."""
    return jax.lax.fori_loop(0, n, lambda i, b: st.step(b, ZERO, torque, inertia, mass, dt, ZERO), body)


def _ellipk(m):
    """Complete elliptic integral of the first kind K(m), m = k^2, by the arithmetic-geometric
    mean: K = pi / (2 agm(1, sqrt(1 - m)))."""
    a, b = 1.0, math.sqrt(1.0 - m)
    while abs(a - b) > 1e-15 * a:
        a, b = 0.5 * (a + b), math.sqrt(a * b)
    return math.pi / (2.0 * a)


def _euler_period(inertia, omega):
    """Period of omega_r(t) of the torque-free asymmetric body, I1 < I2 < I3 (Landau & Lifshitz,
    Mechanics, section 37): T = 4 K(k) / lambda; the intermediate component is lambda-periodic
    like sn, with zeros every half period."""
    i1, i2, i3 = (float(x) for x in inertia)
    l2 = sum((i * w) ** 2 for i, w in zip((i1, i2, i3), omega))
    e2 = sum(i * w * w for i, w in zip((i1, i2, i3), omega))
    if l2 > e2 * i2:
        m = (i2 - i1) * (e2 * i3 - l2) / ((i3 - i2) * (l2 - e2 * i1))
        lam = math.sqrt((i3 - i2) * (l2 - e2 * i1) / (i1 * i2 * i3))
    else:
        m = (i3 - i2) * (l2 - e2 * i1) / ((i2 - i1) * (e2 * i3 - l2))
        lam = math.sqrt((i2 - i1) * (e2 * i3 - l2) / (i1 * i2 * i3))
    return 4.0 * _ellipk(m) / lam, m


def test_elliptic_integral_by_agm():
    assert _ellipk(0.0) == pytest.approx(math.pi / 2, rel=1e-15)
    assert _ellipk(0.5) == pytest.approx(1.8540746773013719, rel=1e-14)  # K(1/2) = Gamma(1/4)^2 / (4 sqrt(pi))
    scipy_special = pytest.importorskip("scipy.special")
    for m in (0.1, 0.9, 0.999999):
        assert _ellipk(m) == pytest.approx(float(scipy_special.ellipk(m)), rel=1e-13)


def test_free_fall_with_spin_is_an_exact_parabola():
    inertia, mass = _blade()
    x0, v0, g = np.array([0.1, 0.2, 0.3]), np.array([1.0, 0.5, 2.0]), jnp.array([0.49, 0.0, -9.79])
    dt = 2e-5
    for w0 in ([0.0, 0.0, 7.0], [3.0, 11.0, -2.0]):  # about a principal axis; general
        body = st.init_body(x0, v0, q=[0.9, 0.1, -0.3, 0.2], omega=w0)
        _, (x, v, w, L, _, _) = _run(body, inertia, mass, dt, gravity=g)
        t = dt * np.arange(1, N_STEPS + 1)[:, None]
        exact = x0 + v0 * t + 0.5 * np.asarray(g) * t * t
        # exact but for round-off, at most one unit of it per step (a first-order scheme
        # would be off by g dt t / 2, about 1e-5 of the path here)
        roundoff = N_STEPS * np.finfo(float).eps
        assert np.max(np.abs(np.asarray(x) - exact)) <= roundoff * np.max(np.abs(exact))
        np.testing.assert_allclose(v, v0 + np.asarray(g) * t, rtol=0, atol=roundoff * np.max(np.abs(v)))
        L0 = np.asarray(st.angular_momentum(body, inertia))
        np.testing.assert_allclose(L, np.broadcast_to(L0, L.shape), rtol=0, atol=roundoff * np.linalg.norm(L0))
        w_free = _run(body, inertia, mass, dt)[1][2]  # without gravity: the same spin, bit for bit
        np.testing.assert_array_equal(w, w_free)
        if w0[0] == w0[1] == 0.0:  # spin about a principal axis stays as it is
            np.testing.assert_allclose(w, np.broadcast_to(w0, w.shape), rtol=1e-14, atol=0)


def test_torque_free_energy_and_angular_momentum_over_1e5_steps():
    """The blade spinning at 10 rad/s close to its intermediate axis (the hardest case: it
    flips), 10^5 steps of the fluid step dt = 1e-4 s of the paper's Table 1."""
    inertia, mass = _blade()
    body = st.init_body(np.zeros(3), q=[0.8, 0.2, 0.4, -0.4], omega=[0.3, 10.0, 0.2])
    e0 = float(st.kinetic_energy(body, inertia, mass))
    l0 = float(jnp.linalg.norm(st.angular_momentum(body, inertia)))
    final, (_, _, w, L, e, _) = _run(body, inertia, mass, 1e-4)
    e, l = np.asarray(e) / e0 - 1, np.linalg.norm(np.asarray(L), axis=1) / l0 - 1
    assert np.max(np.abs(e)) <= 1e-8  # the largest excursion over the run, not just the end
    assert np.max(np.abs(l)) <= 1e-12  # rotations only: |L| is exact but for round-off
    assert abs(e[-1]) <= 1e-10  # no secular drift
    assert float(jnp.abs(jnp.linalg.norm(final.q) - 1)) < 1e-14
    w2 = np.asarray(w[:, 1])
    assert np.sum(np.sign(w2[1:]) != np.sign(w2[:-1])) >= 4  # it did tumble over the run


def test_dzhanibekov_flip_period():
    inertia, mass = _blade()
    w0 = (0.05, 10.0, 0.05)  # about the intermediate axis, slightly off
    period, m = _euler_period(inertia, w0)
    assert m > 0.99  # close to the separatrix: long stays, sudden flips
    dt = 3.2 * period / N_STEPS
    w2 = np.asarray(_run(st.init_body(np.zeros(3), omega=w0), inertia, mass, dt)[1][2][:, 1])
    t = dt * np.arange(1, N_STEPS + 1)
    i = np.flatnonzero(np.sign(w2[1:]) != np.sign(w2[:-1]))
    crossings = t[i] - w2[i] * dt / (w2[i + 1] - w2[i])
    assert len(crossings) >= 6
    half = np.polyfit(np.arange(len(crossings)), crossings, 1)[0]  # zeros of sn every half period
    assert abs(2 * half / period - 1) <= 1e-2
    assert abs(2 * half / period - 1) <= 1e-6  # what second order gives at this dt


@pytest.mark.parametrize("moments", [(2.0e-3, 2.0e-3, 3.5e-3), (1.0e-3, 3.0e-3, 3.0e-3)])
def test_symmetric_top_precesses_at_the_analytic_rate(moments):
    inertia = jnp.asarray(moments)
    axis = 2 if moments[0] == moments[1] else 0  # the symmetry axis
    i_perp, i_sym = moments[(axis + 1) % 3], moments[axis]
    w0 = np.full(3, 0.0)
    w0[axis], w0[(axis + 1) % 3] = 9.0, 4.0
    body = st.init_body(np.zeros(3), q=[0.7, 0.1, 0.5, 0.3], omega=w0)
    dt = 5e-5
    _, (_, _, w, _, _, rot) = _run(body, inertia, 1.0, dt)
    e = np.asarray(rot)[:, :, axis]
    t = dt * np.arange(1, N_STEPS + 1)
    L = np.asarray(st.angular_momentum(body, inertia))
    # world frame: the symmetry axis turns about L at |L| / I_perp
    u = np.cross(L, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(L / np.linalg.norm(L), u)
    phi = np.unwrap(np.arctan2(np.asarray(e) @ v, np.asarray(e) @ u))
    rate = np.polyfit(t, phi, 1)[0]
    assert rate == pytest.approx(np.linalg.norm(L) / i_perp, rel=1e-10)
    # body frame: omega_perp turns about the symmetry axis at (I_sym - I_perp) / I_perp omega_sym
    big = (i_sym - i_perp) / i_perp * w0[axis]
    j, k = (axis + 1) % 3, (axis + 2) % 3
    exact = w0[j] * np.stack([np.cos(big * t), np.sin(big * t)], 1)
    np.testing.assert_allclose(np.asarray(w)[:, [j, k]], exact, rtol=0, atol=1e-11 * w0[j])
    np.testing.assert_allclose(np.asarray(w)[:, axis], w0[axis], rtol=1e-13)


def test_rotation_is_second_order():
    inertia, mass = _blade()
    body = st.init_body(np.zeros(3), omega=[4.0, 3.0, -5.0])
    torque = jnp.array([1e-3, -2e-3, 5e-4])
    final = lambda n: _final(body, inertia, mass, 1.0 / n, n, torque)
    ref = final(8192)
    ns = np.array([64, 128, 256, 512])
    err = [float(jnp.linalg.norm(final(int(k)).q - ref.q) + jnp.linalg.norm(final(int(k)).omega - ref.omega)
                 / jnp.linalg.norm(ref.omega)) for k in ns]
    order = -np.polyfit(np.log(ns), np.log(err), 1)[0]
    assert abs(order - st.ORDER) < 0.1, (order, err)


def test_translation_velocity_verlet_is_second_order():
    """kick . drift . kick with the force re-evaluated after the drift (a spring)."""
    k, m = 40.0, 2.0

    @jax.jit
    def final(n):
        dt = 1.0 / n

        def f(i, b):
            b = st.kick(b, -k * b.x, ZERO, jnp.ones(3), m, 0.5 * dt, ZERO)
            b = st.drift(b, jnp.ones(3), dt)
            return st.kick(b, -k * b.x, ZERO, jnp.ones(3), m, 0.5 * dt, ZERO)
        return jax.lax.fori_loop(0, n, f, st.init_body([0.1, 0.0, 0.0])).x[0]

    w = math.sqrt(k / m)
    ns = np.array([50, 100, 200, 400])
    err = [abs(float(final(int(n))) - 0.1 * math.cos(w)) for n in ns]
    assert abs(-np.polyfit(np.log(ns), np.log(err), 1)[0] - 2) < 0.1


def _bed_forces(body, clump, k=2e4, c=20.0):
    """A toy bed z = 0 under the stone's spheres (a spring and dashpot per masked sphere),
    enough to couple translation and rotation through the sphere positions."""
    p = st.sphere_positions(body, clump.centres)
    u = st.point_velocity(body, p - body.x[..., None, :])
    depth = clump.radii - p[..., 2]
    on = (depth > 0) & clump.mask
    fz = jnp.where(on, k * depth - c * u[..., 2], 0.0)
    f = jnp.stack([jnp.zeros_like(fz), jnp.zeros_like(fz), fz], -1)
    return f.sum(-2), jnp.cross(p - body.x[..., None, :], f).sum(-2)


def _drop(clump, body, n=400, dt=1e-4, traces=None):
    if traces is not None:
        traces.append(1)

    def f(b, _):
        force, torque = _bed_forces(b, clump)
        return st.step(b, force, torque, clump.inertia, clump.mass, dt, jnp.array([0.0, 0.0, -9.81])), None
    return jax.lax.scan(f, body, None, length=n)[0]


def test_vmap_over_library_shapes_equals_loop_with_one_trace():
    lib = st.library(0.1)
    batch = st.pad_shapes(lib)
    bodies = st.init_body(np.array([[0.0, 0.0, 0.045]] * 5), v=np.array([[0.2, 0.0, -0.5]] * 5),
                          q=np.array([[0.9, 0.3, 0.2, 0.1]] * 5), omega=np.array([[3.0, -2.0, 5.0]] * 5))
    traces = []
    vmapped = jax.jit(jax.vmap(lambda c, b: _drop(c, b, traces=traces)))
    out = vmapped(batch, bodies)
    out2 = vmapped(batch, jax.tree_util.tree_map(lambda x: 1.01 * x, bodies))  # new values, same program
    assert len(traces) == 1
    assert not np.allclose(out.x, out2.x)
    loop_traces = []
    padded_loop = jax.jit(lambda c, b: _drop(c, b, traces=loop_traces))
    alone = jax.jit(_drop)
    one = lambda tree, k: jax.tree_util.tree_map(lambda x: x[k], tree)
    for k, shape in enumerate(lib.values()):
        refs = [padded_loop(one(batch, k), one(bodies, k))]
        if shape.name in ("sphere", "blade"):  # 1 and 8 spheres: unpadded, their own programs
            s = shape.n_spheres
            c = one(batch, k)
            c = st.Clump(c.centres[:s], c.radii[:s], c.mask[:s], c.mass, c.inertia, c.volume)
            refs.append(alone(c, one(bodies, k)))
        for ref in refs:
            for f in ("x", "v", "q", "omega"):
                np.testing.assert_allclose(getattr(out, f)[k], getattr(ref, f), rtol=1e-12, atol=1e-14)
    assert len(loop_traces) == 1  # five shapes of 1, 8 and 9 spheres, one compiled program
    assert float(jnp.min(out.v[:, 2])) > -0.5  # the bed acted on every stone
    assert len({round(float(w), 6) for w in out.omega[:, 0]}) == 5  # and the shapes differ


def test_gradient_of_orientation_wrt_angular_velocity_matches_finite_differences():
    inertia, mass = _blade()
    body = st.init_body(np.zeros(3), q=[0.8, 0.2, 0.4, -0.4])
    torque = jnp.array([2e-3, -1e-3, 4e-3])

    @jax.jit
    def final_q(w0):
        b = st.Body(body.x, body.v, body.q, w0)
        step = lambda b, _: (st.step(b, ZERO, torque, inertia, mass, 1e-3, ZERO), None)
        return jax.lax.scan(step, b, None, length=500)[0].q  # 0.5 s of motion

    w0 = jnp.array([2.0, 6.0, -1.5])
    jac = np.asarray(jax.jit(jax.jacrev(final_q))(w0))  # reverse mode, as a loss gradient
    eps = 1e-5
    fd = np.stack([(final_q(w0.at[i].add(eps)) - final_q(w0.at[i].add(-eps))) / (2 * eps) for i in range(3)], 1)
    assert np.linalg.norm(jac - fd) / np.linalg.norm(fd) <= 1e-6
    assert np.abs(jac).max() > 0.1  # a genuine sensitivity


def test_quaternion_helpers():
    q = jnp.asarray(np.array([0.3, -0.5, 0.7, 0.2]) / np.linalg.norm([0.3, -0.5, 0.7, 0.2]))
    r = np.asarray(st.rotation_matrix(q))
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-15)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-14)
    v = jnp.array([0.3, 1.2, -0.4])
    np.testing.assert_allclose(st.quat_rotate(q, v), r @ np.asarray(v), atol=1e-15)
    np.testing.assert_allclose(st.quat_rotate_inverse(q, st.quat_rotate(q, v)), v, atol=1e-15)
    p = jnp.asarray([0.5, 0.5, -0.5, 0.5])
    np.testing.assert_allclose(st.rotation_matrix(st.quat_multiply(p, q)),
                               np.asarray(st.rotation_matrix(p)) @ r, atol=1e-15)
    phi = jnp.array([0.0, 0.0, 0.4])
    np.testing.assert_allclose(st.quat_from_rotation_vector(phi), [math.cos(0.2), 0, 0, math.sin(0.2)], atol=1e-16)
    g = jax.jacfwd(st.quat_from_rotation_vector)(jnp.zeros(3))  # finite at the identity
    np.testing.assert_allclose(g, np.vstack([np.zeros(3), 0.5 * np.eye(3)]), atol=1e-16)


def test_torque_kick_changes_world_angular_momentum_by_impulse():
    inertia, mass = _blade()
    body = st.init_body(np.zeros(3), q=[0.6, 0.0, 0.8, 0.0], omega=[1.0, 2.0, 3.0])
    torque, h = jnp.array([0.01, -0.02, 0.005]), 0.3
    after = st.kick(body, ZERO, torque, inertia, mass, h, ZERO)
    np.testing.assert_allclose(st.angular_momentum(after, inertia) - st.angular_momentum(body, inertia),
                               h * torque, rtol=1e-13)


def test_quaternion_normalisation_is_nan_safe():
    prev = jnp.array([1.0, 0.0, 0.0, 0.0])
    for bad in (jnp.zeros(4), jnp.full(4, jnp.nan), jnp.array([jnp.inf, 0.0, 0.0, 0.0])):
        np.testing.assert_array_equal(st.normalize_quaternion(bad, prev), prev)
        g = jax.jacfwd(lambda q: st.normalize_quaternion(q, prev))(bad)
        assert np.all(np.isfinite(np.asarray(g)))
    q = jnp.array([2.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(st.normalize_quaternion(q, prev), prev)
    inertia, mass = _blade()
    body = st.init_body(np.zeros(3), omega=[1.0, 2.0, 3.0])
    step = jax.jit(lambda b, torque: st.step(b, ZERO, torque, inertia, mass, 1e-3, ZERO))
    out = step(body, jnp.array([jnp.nan, 0.0, 0.0]))
    np.testing.assert_array_equal(out.q, body.q)  # the orientation survives a bad torque
    grad = jax.jit(jax.grad(lambda w: step(st.Body(body.x, body.v, body.q, w), ZERO).q.sum()))(jnp.zeros(3))
    assert np.all(np.isfinite(np.asarray(grad)))  # at rest: rotation angle 0


def test_batched_bodies_step_without_vmap():
    lib = st.pad_shapes(st.library())
    bodies = st.init_body(np.zeros((5, 3)), omega=np.tile([1.0, 2.0, 3.0], (5, 1)))
    step = jax.jit(lambda b, torque, inertia, mass: st.step(b, jnp.zeros_like(torque), torque, inertia, mass,
                                                            1e-3, ZERO))
    out = step(bodies, jnp.ones((5, 3)) * 1e-3, lib.inertia, lib.mass)
    for k in range(5):
        body = jax.tree_util.tree_map(lambda x, k=k: x[k], bodies)
        one = step(body, jnp.ones(3) * 1e-3, lib.inertia[k], lib.mass[k])
        np.testing.assert_allclose(out.q[k], one.q, rtol=0, atol=1e-15)
        np.testing.assert_allclose(out.omega[k], one.omega, rtol=1e-14)


def test_bad_body_input_names_the_field():
    with pytest.raises(ValueError, match=r"Body\.q = \[0\.0, 0\.0, 0\.0, 0\.0\]: a quaternion of norm 0"):
        st.init_body(np.zeros(3), q=[0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"Body\.omega\.shape = \(2,\): must be \(3,\)"):
        st.init_body(np.zeros(3), omega=[1.0, 2.0])
    with pytest.raises(ValueError, match=r"Body\.v = .*must be finite"):
        st.init_body(np.zeros(3), v=[np.nan, 0.0, 0.0])
    np.testing.assert_allclose(st.init_body(np.zeros(3), q=[2.0, 0.0, 0.0, 0.0]).q, [1.0, 0.0, 0.0, 0.0])
