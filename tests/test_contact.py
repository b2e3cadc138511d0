"""Contact laws (13)-(15) and Hertz-Mindlin: binary impacts against their closed forms,
energy and momentum of a gas of spheres and of colliding clumps, friction on an incline,
gradients in h and E, and bad input."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stonejax.stones import contact as ct
from stonejax.stones import dem, rigid, shapes

R = 0.05  # sphere radius [m]


def _spheres(n, r=R, rho=2650.0):
    return shapes.pad_shapes([shapes.from_spheres([((0, 0, 0), r)])] * n, rho_s=rho)


def _pair(law, v0, *, h=0.11, mu=0.0, E=5.0e10, frac=0.02, e_n=100.0, gap=1e-6):
    """Two equal spheres approaching head-on along x at relative speed v0."""
    clumps = _spheres(2)
    cfg = dem.DEMConfig(n_stones=2, capacity=1, lo=(-1, -1, -1), hi=(1, 1, 1), cell=0.12, skin=0.01, law=law,
                        max_neighbors=2, dt_fraction=1.0, impact_speed=v0)
    p = dem.DEMParams(contact=ct.contact_params(E=E, h=h, mu=mu, e_n=e_n), clumps=clumps, gravity=jnp.zeros(3))
    body = rigid.init_body(np.array([[-R - gap, 0, 0], [R + gap, 0, 0]]),
                           v=np.array([[v0 / 2, 0, 0], [-v0 / 2, 0, 0]]))
    st = dem.init_state(cfg, p, body)
    return cfg, p, st, float(st.dt_crit) * frac


def _impact(cfg, p, st, dt, n_steps):
    """Run n_steps substeps; return the gap history and the final relative velocity."""
    adv = make_adv(cfg)

    def body(s, _):
        s = adv(s, p, dt)
        return s, (s.body.x[1, 0] - s.body.x[0, 0] - 2 * R, s.body.v[1, 0] - s.body.v[0, 0])

    s, (gap, vrel) = jax.lax.scan(body, st, None, length=n_steps)
    return gap, vrel, s


_ADV = {}


def make_adv(cfg):
    if cfg not in _ADV:
        _ADV[cfg] = dem.make_dem_step(cfg)
    return _ADV[cfg]


_scan_impact = jax.jit(_impact, static_argnums=(0, 4))


def _impact_jit(cfg, p, st, dt, n_steps):
    gap, vrel, s = _scan_impact(cfg, p, st, dt, n_steps)
    gap0 = float(st.body.x[1, 0] - st.body.x[0, 0] - 2 * R)
    return np.concatenate([[gap0], np.asarray(gap)]), np.asarray(vrel), s


def _contact_time(gap, dt):
    """Duration of the overlap gap < 0, with the crossings interpolated linearly."""
    neg = np.nonzero(gap < 0)[0]
    i0, i1 = neg[0], neg[-1]
    t0 = (i0 - 1) + gap[i0 - 1] / (gap[i0 - 1] - gap[i0])
    t1 = i1 + gap[i1] / (gap[i1] - gap[i1 + 1])
    return (t1 - t0) * dt


@pytest.mark.parametrize("v0", [0.1, 1.0, 3.0])
def test_linear_law_restitution_and_duration(v0):
    cfg, p, st, dt = _pair("linear", v0)
    gap, vrel, _ = _impact_jit(cfg, p, st, dt, 160)
    m_eff = float(p.clumps.mass[0]) / 2
    e_star = 5.0e10 / (2 * (1 - 0.33 ** 2))
    k_n = ((16 / 9) * (R / 2) * e_star ** 2 * 100.0) ** (1 / 3)
    assert gap[-1] > 0
    assert vrel[-1] / v0 == pytest.approx(0.7063, rel=5e-3)
    assert vrel[-1] / v0 == pytest.approx(float(ct.restitution(0.11)), rel=5e-3)
    assert _contact_time(gap, dt) == pytest.approx(float(ct.linear_contact_time(k_n, m_eff, 0.11)), rel=1e-2)


@pytest.mark.parametrize("v0", [0.3, 2.0])
def test_hertz_duration_and_overlap(v0):
    cfg, p, st, dt = _pair("hertz", v0, h=0.0)
    gap, vrel, _ = _impact_jit(cfg, p, st, dt, 160)
    m_eff = float(p.clumps.mass[0]) / 2
    e_star = 5.0e10 / (2 * (1 - 0.33 ** 2))
    assert _contact_time(gap, dt) == pytest.approx(float(ct.hertz_contact_time(R / 2, m_eff, e_star, v0)), rel=1e-2)
    assert -gap.min() == pytest.approx(float(ct.hertz_max_overlap(R / 2, m_eff, e_star, v0)), rel=1e-2)
    assert vrel[-1] / v0 == pytest.approx(1.0, abs=1e-4)


@pytest.mark.parametrize("e", [0.3, 0.6, 0.9])
def test_hertz_restitution_equals_input(e):
    cfg, p, st, dt = _pair("hertz", 1.0, h=float(ct.h_from_restitution(e)))
    gap, vrel, _ = _impact_jit(cfg, p, st, dt, 160)
    assert gap[-1] > 0
    assert vrel[-1] == pytest.approx(e, rel=1e-2)


def test_h_is_the_damping_ratio_of_both_laws():
    for e in (0.2, 0.7063, 0.95):
        assert float(ct.restitution(ct.h_from_restitution(e))) == pytest.approx(e, rel=1e-12)
    assert float(ct.restitution(0.11)) == pytest.approx(0.7063, abs=1e-4)


def _all_close_momentum(p0, p1, scale):
    return np.max(np.abs(np.asarray(p1) - np.asarray(p0))) <= 1e-13 * scale


@pytest.mark.slow
def test_gas_energy_conserved_over_1000_collisions():
    """h = 0, mu = 0: a dilute gas of 27 spheres in a closed box without gravity. At the
    instants when no contact is active the energy is all kinetic; over more than 1000
    sphere-sphere collisions it stays within 1e-6 of its start. The step is 1/400 of the
    critical one: a Hertz collision at 1/50 of it errs by up to 1e-5 of its energy, at the
    contact onset where the force delta^(3/2) is not smooth, with a random sign."""
    rng = np.random.default_rng(3)
    n, r, L = 27, 0.01, 0.15
    lo, hi = (0.0, 0.0, 0.0), (L, L, L)
    g = (np.arange(3) + 0.5) * L / 3
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    v = rng.normal(size=(n, 3))
    v -= v.mean(0)
    clumps = _spheres(n, r)
    cfg = dem.DEMConfig(n_stones=n, capacity=1, lo=lo, hi=hi, cell=0.025, skin=0.004, law="hertz",
                        walls=dem.box_walls(lo, hi, top=True), max_neighbors=8, cell_capacity=8, n_sub=800,
                        impact_speed=5.0)
    p = dem.DEMParams(contact=ct.contact_params(E=1e6, h=0.0, mu=0.0), clumps=clumps, gravity=jnp.zeros(3))
    st = dem.init_state(cfg, p, rigid.init_body(x, v=v))
    dt = cfg.n_sub * 0.0025 * float(st.dt_crit)
    adv = dem.make_dem_step(cfg)
    walls = np.array([w.normal for w in cfg.walls]), np.array([w.offset for w in cfg.walls])

    @jax.jit
    def run(s):
        def body(carry, _):
            s, before = carry
            s = adv(s, p, dt)
            d = jnp.linalg.norm(s.body.x[:, None] - s.body.x[None], axis=-1) + 10 * jnp.eye(n)
            now = d < 2 * r
            touching = jnp.sum(now) + jnp.sum(s.body.x @ walls[0].T - walls[1] < r)
            energy = rigid.kinetic_energy(s.body, p.clumps.inertia, p.clumps.mass).sum()
            return (s, now), (energy, touching, jnp.sum(now & ~before) // 2)
        return jax.lax.scan(body, (s, jnp.zeros((n, n), bool)), None, length=2000)

    (s, _), (energy, touching, onsets) = run(st)
    assert int(s.errors) == 0
    assert int(np.sum(onsets)) >= 1000
    e0 = float(rigid.kinetic_energy(st.body, p.clumps.inertia, p.clumps.mass).sum())
    free = np.asarray(energy)[np.asarray(touching) == 0]
    print("collisions", int(np.sum(onsets)), "free instants", free.size, "max dev", np.max(np.abs(free - e0)) / e0,
          "last", (free[-1] - e0) / e0)
    assert free.size >= 10
    assert np.max(np.abs(free - e0)) / e0 <= 1e-6


def test_clump_collisions_conserve_momentum_to_round_off():
    """Library clumps thrown at each other with spin, no gravity, no walls, h > 0 and
    friction: linear and angular momentum of the stones are unchanged to round-off."""
    lib = shapes.library(0.1)
    names = ["compact", "disc", "blade", "rod", "compact", "disc"]
    clumps = shapes.pad_shapes([lib[k] for k in names])
    rng = np.random.default_rng(1)
    x = np.array([[-0.12, 0, 0], [0.12, 0.01, 0], [0, 0.2, 0.02], [0.01, -0.2, 0], [0, 0, 0.2], [0.02, 0, -0.2]])
    v = -x / np.linalg.norm(x, axis=1, keepdims=True) * 1.5
    q = rng.normal(size=(6, 4))
    omega = rng.normal(size=(6, 3)) * 20
    n = len(names)
    cfg = dem.DEMConfig(n_stones=n, capacity=clumps.capacity, lo=(-0.5, -0.5, -0.5), hi=(0.5, 0.5, 0.5), cell=0.1,
                        skin=0.005, law="hertz", max_neighbors=16, cell_capacity=16, n_sub=100, impact_speed=5.0)
    p = dem.DEMParams(contact=ct.contact_params(E=1e8, h=0.2, mu=0.4), clumps=clumps, gravity=jnp.zeros(3))
    st = dem.init_state(cfg, p, rigid.init_body(x, v=v, q=q, omega=omega))
    dt = cfg.n_sub * 0.02 * float(st.dt_crit)

    def momenta(b):
        lin = jnp.sum(clumps.mass[:, None] * b.v, axis=0)
        ang = jnp.sum(jnp.cross(b.x, clumps.mass[:, None] * b.v) + rigid.angular_momentum(b, clumps.inertia), axis=0)
        return lin, ang

    s = dem._chunk(cfg, st, p, jnp.asarray(dt), 20)
    assert int(s.errors) == 0
    assert int(s.nbr.builds) > 1
    touched = np.linalg.norm(np.asarray(s.body.v) - v, axis=1) > 0.1
    assert touched.sum() >= 4                                   # the collisions happened
    (l0, a0), (l1, a1) = momenta(st.body), momenta(s.body)
    p_scale = float(jnp.sum(clumps.mass * jnp.linalg.norm(st.body.v, axis=1)))
    assert np.max(np.abs(np.asarray(l1 - l0))) <= 1e-13 * p_scale
    l_scale = p_scale * 0.3 + float(jnp.sum(jnp.linalg.norm(rigid.angular_momentum(st.body, clumps.inertia), axis=1)))
    assert np.max(np.abs(np.asarray(a1 - a0))) <= 1e-12 * l_scale


def _triangle(r=0.02):
    """Three equal spheres in an equilateral triangle: a stone that cannot roll on a floor."""
    a = 1.6 * r
    pts = [(a * np.cos(t), a * np.sin(t), 0.0) for t in (0, 2 * np.pi / 3, 4 * np.pi / 3)]
    return shapes.from_spheres([(p, r) for p in pts])


@pytest.mark.parametrize("law", ["linear", "hertz"])
def test_friction_on_incline_holds_below_and_slides_above(law):
    """A clump on a floor tilted by theta (gravity tilted): at rest for tan(theta) < mu,
    sliding with acceleration g (sin theta - mu cos theta) above."""
    r, mu, g = 0.02, 0.5, 9.81
    clumps = shapes.pad_shapes([_triangle(r)])
    lo, hi = (-1.0, -1.0, -0.1), (1.0, 1.0, 0.5)
    cfg = dem.DEMConfig(n_stones=1, capacity=3, lo=lo, hi=hi, cell=0.1, skin=0.005, law=law,
                        walls=(dem.Wall((0, 0, 1), 0.0),), n_sub=50)
    results = {}
    for tan in (0.4, 0.6):
        th = np.arctan(tan)
        grav = jnp.asarray([g * np.sin(th), 0.0, -g * np.cos(th)])
        p = dem.DEMParams(contact=ct.contact_params(E=1e8, h=0.5, mu=mu, e_n=10.0), clumps=clumps, gravity=grav)
        body = rigid.init_body(np.array([[0.0, 0.0, r]]))
        st = dem.init_state(cfg, p, body)
        dt = cfg.n_sub * 0.05 * float(st.dt_crit)
        # settle 0.1 s, then measure over 0.2 s
        n1, n2 = int(0.1 / dt), int(0.2 / dt)
        s1 = dem._chunk(cfg, st, p, jnp.asarray(dt), n1)
        s2 = dem._chunk(cfg, s1, p, jnp.asarray(dt), n2)
        assert int(s2.errors) == 0
        T = n2 * dt
        results[tan] = (float(s2.body.x[0, 0] - s1.body.x[0, 0]), float(s1.body.v[0, 0]), T, th)
    d, _, T, th = results[0.4]
    assert abs(d) < 1e-5                        # held by the tangential springs (elastic creep only)
    d, v1, T, th = results[0.6]
    a = g * (np.sin(th) - mu * np.cos(th))
    assert d == pytest.approx(v1 * T + 0.5 * a * T * T, rel=2e-2)


def _drop(law, n_steps=300):
    """A library stone dropped on the floor; returns f(h, E, x0, v0) -> final velocity."""
    clumps = shapes.pad_shapes([shapes.library(0.05)["compact"]])
    cfg = dem.DEMConfig(n_stones=1, capacity=clumps.capacity, lo=(-1, -1, -1), hi=(1, 1, 1), cell=0.2, skin=0.01,
                        law=law, walls=(dem.Wall((0, 0, 1), 0.0),), n_sub=1, dt_fraction=1.0, impact_speed=2.0)
    adv = dem.make_dem_step(cfg)
    base = ct.contact_params(E=1e7, h=0.2, mu=0.3)
    p0 = dem.DEMParams(contact=base, clumps=clumps, gravity=jnp.asarray([0.0, 0.0, -9.81]))
    st0 = dem.init_state(cfg, p0, rigid.init_body(np.array([[0.0, 0.0, 0.1]])))
    dt = 0.03 * float(st0.dt_crit)

    def final_velocity(h, E, x0, v0, q0):
        c = ct.ContactParams(E=E, nu=base.nu, h=h, mu=base.mu, e_n=base.e_n, E_wall=E, nu_wall=base.nu_wall,
                             mu_wall=base.mu_wall)
        p = dem.DEMParams(contact=c, clumps=clumps, gravity=p0.gravity)
        body = rigid.Body(x=x0[None], v=v0[None], q=q0[None], omega=jnp.zeros((1, 3)))
        st = dem.DEMState(body=body, force=jnp.zeros((1, 3)), torque=jnp.zeros((1, 3)), nbr=st0.nbr, t=st0.t,
                          step=st0.step, errors=st0.errors, error_step=st0.error_step, dt_crit=st0.dt_crit)
        st = jax.lax.scan(lambda s, _: (adv(s, p, dt), None), st, None, length=n_steps)[0]
        return st.body.v[0], st.errors

    lowest = float(jnp.max(jnp.where(clumps.mask, clumps.radii + jnp.linalg.norm(clumps.centres, axis=-1), 0)))
    return final_velocity, dt, lowest


@pytest.mark.parametrize("law", ["linear", "hertz"])
def test_rebound_gradients_in_h_and_E_equal_finite_differences(law):
    f, dt, reach = _drop(law, n_steps=400)
    x0 = jnp.asarray([0.0, 0.0, reach + 0.4 * 1.5 * 200 * dt])
    v0 = jnp.asarray([0.3, 0.0, -1.5])
    q0 = jnp.asarray([0.9, 0.1, 0.3, 0.2]) / jnp.linalg.norm(jnp.asarray([0.9, 0.1, 0.3, 0.2]))

    def vz(h, E):
        v, err = f(h, E, x0, v0, q0)
        return v[2]

    g = jax.jit(jax.grad(vz, argnums=(0, 1)))
    h, E = 0.2, 1e7
    assert float(jax.jit(vz)(h, E)) > 0.1                            # it bounced
    gh, gE = (float(a) for a in g(h, E))
    ev = jax.jit(vz)
    fd_h = (float(ev(h + 1e-6, E)) - float(ev(h - 1e-6, E))) / 2e-6
    fd_E = (float(ev(h, E * (1 + 1e-6))) - float(ev(h, E * (1 - 1e-6)))) / (2e-6 * E)
    assert gh == pytest.approx(fd_h, rel=1e-5)
    assert gE == pytest.approx(fd_E, rel=1e-5)


def test_no_nan_gradients_over_1000_random_impacts():
    """Positions, orientations and speeds from a seed, some starting exactly at contact: every
    gradient is finite, and for the first 50 impacts (7 of them starting in contact) the
    gradients in h and E equal central differences within 1e-5 (measured 3.5e-6 and 1.0e-6)."""
    f, dt, reach = _drop("hertz", n_steps=200)
    rng = np.random.default_rng(11)
    n = 1000
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    v = np.c_[rng.normal(size=(n, 2)), -rng.uniform(0.1, 3.0, n)]
    z = reach + rng.uniform(-0.002, 0.01, n)
    x = np.c_[np.zeros((n, 2)), z]
    loss = lambda h, E, x0, v0, q0: jnp.sum(f(h, E, x0, v0, q0)[0] ** 2)
    grads = jax.jit(jax.vmap(jax.grad(loss, argnums=(0, 1, 2, 3)), in_axes=(None, None, 0, 0, 0)))
    gh, gE, gx, gv = grads(0.2, 1e7, jnp.asarray(x), jnp.asarray(v), jnp.asarray(q))
    for a in (gh, gE, gx, gv):
        assert np.all(np.isfinite(np.asarray(a)))
    assert np.count_nonzero(np.asarray(gh)) > 0.5 * n               # most impacts touched the floor
    k, eps = 50, 1e-6
    ev = jax.jit(jax.vmap(loss, in_axes=(None, None, 0, 0, 0)))
    first = tuple(jnp.asarray(a[:k]) for a in (x, v, q))
    assert np.sum(z[:k] < reach) == 7
    fd_h = (ev(0.2 + eps, 1e7, *first) - ev(0.2 - eps, 1e7, *first)) / (2 * eps)
    fd_E = (ev(0.2, 1e7 * (1 + eps), *first) - ev(0.2, 1e7 * (1 - eps), *first)) / (2 * eps * 1e7)
    np.testing.assert_allclose(gh[:k], fd_h, rtol=1e-5)
    np.testing.assert_allclose(gE[:k], fd_E, rtol=1e-5)


def test_bad_contact_input_is_refused():
    for kw, field in ((dict(h=1.0), "h"), (dict(h=-0.1), "h"), (dict(E=0.0), "E"), (dict(nu=0.5), "nu"),
                      (dict(nu=-1.0), "nu"), (dict(mu=-0.1), "mu"), (dict(e_n=0.0), "e_n"),
                      (dict(E_wall=-1.0), "E_wall")):
        with pytest.raises(ValueError, match=f"ContactParams.{field} = "):
            ct.contact_params(**kw)
    with pytest.raises(ValueError, match="contact law"):
        dem.DEMConfig(n_stones=1, capacity=1, lo=(0, 0, 0), hi=(1, 1, 1), cell=0.5, skin=0.01, law="hooke")
    with pytest.raises(ValueError, match="DEMConfig.n_sub"):
        dem.DEMConfig(n_stones=1, capacity=1, lo=(0, 0, 0), hi=(1, 1, 1), cell=0.5, skin=0.01, n_sub=0)


def test_dem_step_above_critical_is_refused_and_flagged():
    cfg, p, st, dt = _pair("hertz", 1.0)
    crit = float(dem.critical_time_step(cfg, p))
    cfg, p, st, dt = _pair("hertz", 1.0, gap=2.0 * crit)      # about 10 steps of 0.2 crit apart
    cfg = dem.DEMConfig(**{**{f: getattr(cfg, f) for f in ("n_stones", "capacity", "lo", "hi", "cell", "skin",
                                                                "law", "max_neighbors")}, "dt_fraction": 0.1})
    with pytest.raises(ValueError, match=r"DEM substep dt / n_sub = .* above DEMConfig.dt_fraction"):
        dem.run(cfg, st, p, 0.2 * crit, 1)
    from stonejax import errors
    advance = dem.make_dem_step(cfg)
    s = jax.jit(lambda s: jax.lax.scan(lambda c, _: (advance(c, p, 0.2 * crit), None), s, None, length=400)[0])(st)
    # flagged at the first substep in contact, not during the approach
    assert int(s.errors) & errors.DEM_DT
    n_free = int(s.error_step) - 1          # error_step counts the substeps done
    free = jax.jit(lambda x: jax.lax.scan(lambda c, _: (advance(c, p, 0.2 * crit), None), x, None,
                                          length=n_free)[0])(st)
    assert int(free.errors) == 0 and n_free > 0
    assert bool(jnp.all(free.force == 0))
    assert dem.substeps_for(cfg, p, 0.2 * crit) == 2


def test_overlapping_stones_at_start_are_refused():
    clumps = _spheres(2)
    cfg = dem.DEMConfig(n_stones=2, capacity=1, lo=(-1, -1, -1), hi=(1, 1, 1), cell=0.12, skin=0.01, max_neighbors=2)
    p = dem.DEMParams(contact=ct.contact_params(), clumps=clumps, gravity=jnp.zeros(3))
    body = rigid.init_body(np.array([[0.0, 0, 0], [2 * R - 0.003, 0, 0]]))
    with pytest.raises(ValueError, match=r"stones 0 and 1 overlap at the start by 0.003"):
        dem.init_state(cfg, p, body)


@pytest.mark.parametrize("gap", [0.01, 1e-7 * R, -0.5e-9 * R])
def test_initial_force_is_the_contact_force(gap):
    """init_state skips the force program where nothing touches: its force and torque equal
    those of dem.stone_forces at the start, exactly zero for stones apart and the springs'
    force within the round-off overlap the start allows."""
    clumps = _spheres(2)
    wall = dem.Wall(normal=(0.0, 0.0, 1.0), offset=-R - max(gap, 0.0))
    cfg = dem.DEMConfig(n_stones=2, capacity=1, lo=(-1, -1, -1), hi=(1, 1, 1), cell=0.12, skin=0.02, max_neighbors=2,
                        walls=(wall,))
    p = dem.DEMParams(contact=ct.contact_params(), clumps=clumps, gravity=jnp.zeros(3))
    body = rigid.init_body(np.array([[0.0, 0, 0], [2 * R + gap, 0, 0]]), v=np.array([[0.5, 0, 0], [-0.5, 0, 0]]))
    st = dem.init_state(cfg, p, body)
    f, t, _ = dem._stone_forces_jit(cfg, p, body, st.nbr, 0.0)
    np.testing.assert_array_equal(np.asarray(st.force), np.asarray(f))
    np.testing.assert_array_equal(np.asarray(st.torque), np.asarray(t))
    assert (np.abs(np.asarray(f)).max() == 0.0) == (gap > 0)


def test_jit_equals_eager_and_vmap_over_h_equals_loop():
    cfg, p, st, dt = _pair("linear", 1.0)
    adv = dem.make_dem_step(cfg)
    eager = adv(st, p, dt)
    jitted = jax.jit(adv)(st, p, dt)
    np.testing.assert_allclose(np.asarray(eager.body.v), np.asarray(jitted.body.v), rtol=1e-13, atol=1e-15)
    hs = jnp.asarray([0.0, 0.1, 0.3])

    def final(h):
        c = ct.ContactParams(**{**{k: getattr(p.contact, k) for k in ("E", "nu", "mu", "e_n", "E_wall", "nu_wall",
                                                                        "mu_wall")}, "h": h})
        q = dem.DEMParams(contact=c, clumps=p.clumps, gravity=p.gravity)
        return jax.lax.scan(lambda s, _: (adv(s, q, dt), None), st, None, length=120)[0].body.v[1, 0]

    batched = jax.jit(jax.vmap(final))(hs)
    looped = [float(jax.jit(final)(h)) for h in hs]
    np.testing.assert_allclose(np.asarray(batched), looped, rtol=1e-12)
    assert looped[0] > looped[1] > looped[2]


# LIGGGHTS 3.8.0 (pair gran hertz tangential history, dt = t_c / 200) on the same case, from
# benchmarks/_liggghts_impact.py: e_t at the measured angles of Kharaz et al.
_LIGGGHTS_ET = {2.0275: 0.9835, 3.9282: 0.9837, 9.6304: 0.7047, 20.0845: 0.6197, 30.2218: 0.6873,
                39.3031: 0.7775, 49.5459: 0.8447, 59.8416: 0.8941}


@pytest.fixture(scope="module")
def kharaz_hertz():
    from stonejax.stones import impacts
    angles, measured = impacts.kharaz_data()["e_t"]
    return angles, measured, impacts.oblique_wall_impact(angles, law="hertz")


def test_oblique_impact_hertz_mindlin_equals_liggghts(kharaz_hertz):
    angles, _, sim = kharaz_hertz
    peer = np.array([_LIGGGHTS_ET[a] for a in angles])
    np.testing.assert_allclose(sim["e_t"], peer, atol=3e-3)
    np.testing.assert_allclose(sim["e_n"], 0.98, rtol=1e-3)


def test_oblique_impact_hertz_mindlin_against_kharaz_above_5_degrees(kharaz_hertz):
    angles, measured, sim = kharaz_hertz
    big = angles > 5
    assert np.all(np.abs(sim["e_t"][big] - measured[big]) <= 0.1)
    # the sliding branch e_t = 1 - mu (1 + e_n) / tan(theta) at the largest angles
    slide = angles > 35
    np.testing.assert_allclose(sim["e_t"][slide], 1 - 0.092 * 1.98 / np.tan(np.radians(angles[slide])), atol=2e-3)


@pytest.mark.xfail(strict=True, reason="Hertz-Mindlin with a no-slip tangential spring returns e_t = 0.98 "
                   "at 2 and 4 degrees (so does LIGGGHTS); the experiment has 0.79 and 0.75")
def test_oblique_impact_hertz_mindlin_against_kharaz_below_5_degrees(kharaz_hertz):
    angles, measured, sim = kharaz_hertz
    small = angles < 5
    assert np.all(np.abs(sim["e_t"][small] - measured[small]) <= 0.1)
