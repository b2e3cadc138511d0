"""Calibration of h and E: observation files, the differentiable trajectory rollout and its
gradients against finite differences, the twin experiment, the compiled optimiser step, and
gradients without NaN over many random impacts."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from stonejax import calibrate as cal
from stonejax.scenes.bounce import bouncing_stone


# ---------------------------------------------------------------- observation files

def _obs(q=False):
    rng = np.random.default_rng(3)
    n = 7
    return cal.Observations(t=np.linspace(0, 0.06, n), stone=np.r_[np.zeros(4), np.ones(3)],
                            x=rng.normal(size=(n, 3)), q=rng.normal(size=(n, 4)) if q else None)


@pytest.mark.parametrize("suffix", [".csv", ".h5"])
def test_observations_round_trip(tmp_path, suffix):
    obs = _obs(q=True)
    path = tmp_path / f"obs{suffix}"
    cal.save_observations(path, obs)
    back = cal.load_observations(path)
    np.testing.assert_array_equal(back.t, obs.t)
    np.testing.assert_array_equal(back.stone, obs.stone)
    np.testing.assert_array_equal(back.x, obs.x)
    np.testing.assert_allclose(back.q, obs.q, rtol=1e-15)
    assert back.n_stones == 2


def test_csv_units_are_converted(tmp_path):
    p = tmp_path / "mm.csv"
    p.write_text("# a stone filmed at 1 kHz\n# units: t=ms, x=mm\nstone,t,x,y,z,note\n0,0,10,20,30,a\n0,1,11,20,29,b\n")
    obs = cal.load_observations(p)
    np.testing.assert_allclose(obs.t, [0.0, 1e-3])
    np.testing.assert_allclose(obs.x, [[0.01, 0.02, 0.03], [0.011, 0.02, 0.029]])
    assert obs.q is None


@pytest.mark.parametrize("text, match", [
    ("t,stone,x,y\n0,0,1,2\n", r"lacks the columns \['z'\]"),
    ("t,stone,x,y,z\n0,0,1,2\n", "data row 2 has 4 fields"),
    ("t,stone,x,y,z\n0,0,1,2,abc\n", "data row 2: a value is not a number"),
    ("# units: t=min\nt,stone,x,y,z\n0,0,1,2,3\n", "time unit 'min'"),
    ("t,stone,x,y,z,qw,qx\n0,0,1,2,3,1,0\n", "quaternion columns must be all"),
    ("t,stone,x,y,z\n0,-1,1,2,3\n", "Observations.stone: must be integers >= 0"),
    ("t,stone,x,y,z\n0,0,1,2,nan\n", "must be finite"),
    ("t,stone,x,y,z\n", "no data rows"),
])
def test_malformed_observation_files_are_refused(tmp_path, text, match):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(ValueError, match=match):
        cal.load_observations(p)


def test_unknown_suffix_and_missing_file(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        cal.load_observations(tmp_path / "none.csv")
    (tmp_path / "x.txt").write_text("t\n")
    with pytest.raises(ValueError, match="unknown suffix"):
        cal.load_observations(tmp_path / "x.txt")


def test_interpolation_is_exact_for_uniform_motion():
    t = jnp.linspace(0.0, 1.0, 11)
    v = jnp.asarray([[0.3, -0.2, 0.1], [1.0, 0.0, 2.0]])
    x = t[:, None, None] * v[None]
    t_obs = jnp.asarray([0.05, 0.333, 0.999, 0.5])
    stone = jnp.asarray([0, 1, 0, 1])
    got = cal.interpolate(t, x, t_obs, stone)
    np.testing.assert_allclose(got, t_obs[:, None] * v[stone], rtol=1e-14, atol=1e-15)


def test_parameter_maps_are_inverse_and_bounded():
    for tr, x in ((cal.Log(), 3.7e9), (cal.Bounded(0.0, 1.0), 0.11), (cal.Bounded(0.0, 2.0), 1.5)):
        assert float(tr.forward(tr.inverse(x))) == pytest.approx(x, rel=1e-12)
    assert 0.0 < float(cal.Bounded(0.0, 1.0).forward(-50.0)) < 1e-20
    with pytest.raises(ValueError, match="must be in"):
        cal.Bounded(0.0, 1.0).inverse(1.0)
    with pytest.raises(ValueError, match="must be > 0"):
        cal.Log().inverse(0.0)


# ---------------------------------------------------------------- dry bouncing stone

N_REC = 150


@pytest.fixture(scope="module")
def dry():
    """A compact stone dropped 2 cm onto a rough bed on a 1:20 slope, h = 0.2, E = 1e7 Pa,
    recorded every ~1 ms for 0.15 s (one bounce and the start of the next)."""
    b = bouncing_stone("compact", h=0.2, E=1e7)
    every = max(1, round(1e-3 / b.dt))
    roll = cal.trajectory_rollout(b.step, N_REC, every)
    t, x, q = jax.jit(roll)(b.state, b.params)
    rng = np.random.default_rng(1)
    obs = cal.Observations(t=np.asarray(t[1:]), stone=np.zeros(N_REC),
                           x=np.asarray(x[1:, 0]) + 1e-5 * rng.standard_normal((N_REC, 3)))
    return b, roll, obs, (t, x)


def test_dry_rollout_bounces(dry):
    b, roll, obs, (t, x) = dry
    z = np.asarray(x[:, 0, 2])
    assert z.argmin() > 0 and z[-1] > z.min() + 1e-3           # it came down and rebounded
    assert float(x[-1, 0, 0] - x[0, 0, 0]) > 0.02                # and moved down the slope


def _loss(b, roll, obs):
    def L(h, E):
        t, x, q = roll(b.state, cal.with_contact(b.params, {"h": h, "E": E}))
        return cal.trajectory_loss(t, x, obs, scale=0.04)
    return L


def _gradient_and_differences(L, h0=0.3, E0=5e6, eps=1e-6):
    """(dL/dh, dL/dE) by reverse mode and by central differences of relative step eps."""
    gh, gE = jax.jit(jax.grad(L, argnums=(0, 1)))(h0, E0)
    Lj = jax.jit(L)
    fd_h = (Lj(h0 + eps, E0) - Lj(h0 - eps, E0)) / (2 * eps)
    fd_E = (Lj(h0, E0 * (1 + eps)) - Lj(h0, E0 * (1 - eps))) / (2 * eps * E0)
    return (float(gh), float(gE)), (float(fd_h), float(fd_E))


def test_dry_gradients_equal_finite_differences(dry):
    """dL/dh and dL/dE of the dry rollout (one impact on the rough bed, ~500 DEM steps) equal
    central differences within 1e-4."""
    b, roll, obs, _ = dry
    (gh, gE), (fd_h, fd_E) = _gradient_and_differences(_loss(b, roll, obs))
    assert gh == pytest.approx(fd_h, rel=1e-4)
    assert gE == pytest.approx(fd_E, rel=1e-4)


def test_twin_experiment_recovers_h_and_E(dry):
    """Synthetic observations made with h = 0.2, E = 1e7 Pa and 10 micrometre noise; from
    h x 2 and E x 0.2, 100 Adam steps (rate 0.05 in logit h, log E) find h within 2 % and E
    within 10 % (measured 1 % and 4 %). This holds for this noise draw (seed 1), not for every
    one: the loss has local minima (README)."""
    b, roll, obs, _ = dry
    r = cal.calibrate(roll, b.state, b.params, obs, {"h": 0.4, "E": 2e6}, steps=100, scale=0.04,
                      optimizer=optax.adam(0.05))
    assert r.values["h"] == pytest.approx(0.2, rel=0.02)
    assert r.values["E"] == pytest.approx(1e7, rel=0.10)
    assert r.loss.shape == (100,) and float(r.loss[-1]) < 1e-3 * float(r.loss[0])
    assert float(r.history["h"][0]) == pytest.approx(0.4) and float(r.history["E"][0]) == pytest.approx(2e6)


def test_the_calibration_step_compiles_once(dry):
    b, roll, obs, _ = dry
    short = cal.trajectory_rollout(b.step, 4, 2)
    tr = {"h": cal.TRANSFORMS["h"]}
    opt = optax.adam(0.05)
    step = cal.make_calibration_step(short, dataclasses.replace(obs, t=obs.t[:3], stone=obs.stone[:3], x=obs.x[:3]),
                                     tr, opt)
    theta = {"h": jnp.asarray(0.1, jnp.float64)}
    s = opt.init(theta)
    for _ in range(3):                                   # new values, same shapes: no retrace
        theta, s, _ = step(theta, s, b.state, b.params)
    with pytest.raises(RuntimeError, match="traced"):    # a second trace is refused
        step({"h": jnp.zeros(2)}, opt.init({"h": jnp.zeros(2)}), b.state, b.params)


def test_no_nan_in_gradients_over_random_impacts():
    """1000 spheres thrown at the rough bed from positions and velocities drawn from a seed:
    the gradient of the final position in (h, E) is finite for every one, and for the first 30
    (17 of which touch the bed) it equals central differences within 2e-5 (measured 6.5e-6)."""
    b = bouncing_stone("sphere", h=0.2, E=1e7)
    rng = np.random.default_rng(42)
    n = 1000
    x0 = np.stack([rng.uniform(0.03, 0.2, n), rng.uniform(0.02, 0.06, n), rng.uniform(0.035, 0.06, n)], axis=1)
    v0 = np.stack([rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(-1.5, 0, n)], axis=1)
    w0 = rng.uniform(-20, 20, (n, 3))
    roll = cal.trajectory_rollout(b.step, 40, 1, checkpoint="step")

    def final(h, E, x, v, w):
        body = dataclasses.replace(b.state.body, x=x[None], v=v[None], omega=w[None])
        st = dataclasses.replace(b.state, body=body)
        t, xs, q = roll(st, cal.with_contact(b.params, {"h": h, "E": E}))
        return jnp.sum(xs[-1, 0])

    g = jax.jit(jax.vmap(jax.grad(final, argnums=(0, 1)), in_axes=(None, None, 0, 0, 0)))
    gh, gE = g(0.2, 1e7, jnp.asarray(x0), jnp.asarray(v0), jnp.asarray(w0))
    assert bool(jnp.all(jnp.isfinite(gh))) and bool(jnp.all(jnp.isfinite(gE)))
    assert int(jnp.sum(gh != 0)) > n // 10                   # many of them did touch the bed
    k, eps = 30, 1e-6
    ev = jax.jit(jax.vmap(final, in_axes=(None, None, 0, 0, 0)))
    first = tuple(jnp.asarray(a[:k]) for a in (x0, v0, w0))
    assert int(jnp.sum(gh[:k] != 0)) == 17
    fd_h = (ev(0.2 + eps, 1e7, *first) - ev(0.2 - eps, 1e7, *first)) / (2 * eps)
    fd_E = (ev(0.2, 1e7 * (1 + eps), *first) - ev(0.2, 1e7 * (1 - eps), *first)) / (2 * eps * 1e7)
    np.testing.assert_allclose(gh[:k], fd_h, rtol=2e-5, atol=0)
    np.testing.assert_allclose(gE[:k], fd_E, rtol=2e-5, atol=0)


def test_vmap_over_shapes_and_h_equals_the_loop():
    """5 library shapes x 8 damping ratios in one vmapped program equal the 40 runs one by one
    (each run jitted once and reused); the throughput of each is printed."""
    import time

    from stonejax.scenes.bounce import sweep
    from stonejax.stones import LIBRARY_NAMES
    hs = np.linspace(0.05, 0.6, 8)
    b = sweep(sorted(LIBRARY_NAMES), hs)
    roll = cal.trajectory_rollout(b.step, 60, 3, checkpoint=None)
    batched = jax.jit(jax.vmap(roll))
    one = jax.jit(roll)
    take = lambda tree, i: jax.tree_util.tree_map(lambda a: a[i], tree)
    _, xb, qb = batched(b.state, b.params)
    one(take(b.state, 0), take(b.params, 0))
    t0 = time.perf_counter()
    _, xb, qb = jax.block_until_ready(batched(b.state, b.params))
    t_vmap = time.perf_counter() - t0
    t0 = time.perf_counter()
    loop = [one(take(b.state, i), take(b.params, i)) for i in range(40)]
    jax.block_until_ready(loop)
    t_loop = time.perf_counter() - t0
    for i, (_, x, q) in enumerate(loop):
        np.testing.assert_allclose(xb[i], x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(qb[i], q, rtol=0, atol=1e-12)
    z = np.asarray(xb[:, :, 0, 2])
    assert np.ptp(z[:, -1]) > 1e-3                   # the runs differ: shapes and h matter
    print(f"40 bouncing stones: vmap {t_vmap:.3f} s, loop {t_loop:.3f} s, speed-up {t_loop / t_vmap:.1f}x")


@pytest.mark.slow
def test_coupled_gradients_equal_finite_differences():
    """A compact stone bouncing down the rough bed in water, 100 fluid steps with 17 DEM
    substeps each (16 x 6 x 18 cells): dL/dh and dL/dE equal central differences within 1e-4
    (measured: 1.3e-6 and 2e-7). About 3 min on 2 cores, most of it compiling the gradient."""
    b = bouncing_stone("compact", h=0.2, E=1e7, water=True, d_over_dx=4, length=0.16, width=0.06)
    assert b.config.stones.n_sub > 1
    roll = cal.trajectory_rollout(b.step, 100, 1)
    t, x, _ = jax.jit(roll)(b.state, b.params)
    obs = cal.Observations(t=np.asarray(t[1:]), stone=np.zeros(100), x=np.asarray(x[1:, 0]))
    (gh, gE), (fd_h, fd_E) = _gradient_and_differences(_loss(b, roll, obs))
    assert abs(gh) > 0 and abs(gE) > 0
    assert gh == pytest.approx(fd_h, rel=1e-4)
    assert gE == pytest.approx(fd_E, rel=1e-4)


@pytest.mark.slow
def test_water_twin_recovers_h_and_E():
    """The twin in water (``scenes.bounce.WATER_TWIN``: 16 x 6 x 18 cells, 450 fluid steps of
    1 ms with 5 DEM substeps each, a record every step): observations made with h = 0.2 and
    E = 1e7 Pa plus 10 micrometre noise; from h x 2 and E x 0.2, Levenberg-Marquardt over the
    growing horizon finds h within 2 % and E within 10 % in at most 100 iterations, with the
    residual at the noise level. Measured for noise seeds 0 / 1 / 2: h +0.2 / +1.4 / -1.0 %,
    E +2.4 / +2.6 / -0.7 % (the test runs seed 0: 25 iterations over the three horizons, about
    4 min on one core)."""
    from stonejax.scenes.bounce import WATER_TWIN
    b = bouncing_stone("compact", h=0.2, E=1e7, **WATER_TWIN)
    assert b.config.stones.n_sub > 1
    n = 450
    roll = cal.trajectory_rollout(b.step, n, 1, checkpoint=None)
    t, x, _ = jax.jit(roll)(b.state, b.params)
    rng = np.random.default_rng(0)
    obs = cal.Observations(t=np.asarray(t[1:]), stone=np.zeros(n),
                           x=np.asarray(x[1:, 0]) + 1e-5 * rng.standard_normal((n, 3)))
    r, path = cal.fit_growing_horizon(roll, b.state, b.params, obs, {"h": 0.4, "E": 2e6}, scale=1e-5)
    print(f"\nwater twin: h = {r.values['h']:.5f} +- {r.std['h']:.5f}, E = {r.values['E']:.5g} +- {r.std['E']:.3g} Pa, "
          f"{r.iterations} iterations, cost {r.cost[-1]:.1f} against {1.5 * n:.0f} for the noise")
    assert r.values["h"] == pytest.approx(0.2, rel=0.02)
    assert r.values["E"] == pytest.approx(1e7, rel=0.10)
    assert r.iterations <= 100 and r.history["h"][0] == pytest.approx(0.4)
    assert r.cost[-1] < 1.5 * (0.5 * 3 * n)


# ---------------------------------------------------------------- least squares (Levenberg-Marquardt)

def test_least_squares_recovers_a_damped_oscillation_and_its_standard_errors():
    """A damped cosine with known parameters and Gaussian noise: the fit recovers them, and the
    standard errors from J^T J agree with the spread over 40 noise draws within 30 %."""
    t = jnp.linspace(0.0, 1.0, 60)
    truth = {"h": 0.3, "E": 12.0}
    model = lambda v: jnp.exp(-v["h"] * 6.0 * t) * jnp.cos(v["E"] * t)
    rng = np.random.default_rng(5)
    fits, stds = [], []
    for _ in range(40):
        y = model(truth) + 0.02 * rng.standard_normal(t.shape)
        r = cal.least_squares(lambda v, y=y: model(v) - y, {"h": 0.5, "E": 10.0}, steps=30)
        fits.append([r.values["h"], r.values["E"]])
        stds.append([r.std["h"], r.std["E"]])
        assert r.cost[-1] < r.cost[0]
    fits, stds = np.asarray(fits), np.asarray(stds)
    np.testing.assert_allclose(fits.mean(axis=0), [0.3, 12.0], rtol=0.02)
    np.testing.assert_allclose(stds.mean(axis=0) / fits.std(axis=0), 1.0, atol=0.3)


def test_least_squares_refuses_bad_input():
    with pytest.raises(ValueError, match="init"):
        cal.least_squares(lambda v: jnp.zeros(3), {})
    with pytest.raises(ValueError, match="no transform"):
        cal.least_squares(lambda v: jnp.zeros(3), {"speed": 1.0})
    with pytest.raises(ValueError, match="not finite"):
        cal.least_squares(lambda v: jnp.full(3, jnp.nan), {"h": 0.5})
    with pytest.raises(ValueError, match="LogBounded"):
        cal.LogBounded(1.0, 10.0).inverse(20.0)


# ---------------------------------------------------------------- a real measurement (slow)

@pytest.mark.slow
def test_gondret_bounce_fit_reproduces_apex_and_contact_times():
    """Gondret, Lance & Petit (2002), St = 152, fluid resolved at D/dx = 4: the fitted h
    reproduces the first rebound's apex within 10 % and the first three contact times within
    5 % (times counted from the first measured point, 15.6 ms before the first contact)."""
    from stonejax.scenes import wall_bounce as wb

    g = wb.fit_gondret(d_over_dx=4, E_values=(1e7, 2e7, 4e7), steps=6)
    t1 = g["t"][0]
    rel = [(b - t1) / (a - t1) - 1 for a, b in zip(g["contacts"][:3], g["contacts_fit"][:3])]
    print(f"\nGondret St 152: h = {g['h']:.4f} +- {g['h_std']:.4f}, speed {g['velocity']:.4f} +- "
          f"{g['velocity_std']:.4f} m/s, E = {g['E']:.3g} Pa; apex {g['apex_fit'] * 1e3:.3f} mm against "
          f"{g['apex'] * 1e3:.3f} ({g['apex_fit'] / g['apex'] - 1:+.1%}); contacts "
          f"{np.round(g['contacts_fit'][:3] * 1e3, 2)} ms against {np.round(g['contacts'][:3] * 1e3, 2)} "
          f"({', '.join(f'{r:+.1%}' for r in rel)}); rms {g['rms'] * 1e3:.3f} mm")
    assert len(g["contacts_fit"]) >= 3
    assert abs(g["apex_fit"] / g["apex"] - 1) <= 0.10
    assert max(abs(r) for r in rel) <= 0.05
    assert 0.0 < g["h"] < 0.2 and np.isfinite(g["h_std"])


@pytest.mark.slow              # the default run keeps the Adam twin; the water twin runs this fit too
@pytest.mark.parametrize("seed", [0, 2, 3])
def test_growing_horizon_fit_recovers_h_and_E_for_another_noise_draw(seed):
    """The dry twin from the same start with three noise draws, where plain Adam can end in a
    local minimum: Levenberg-Marquardt over a horizon grown from half the record to all of it
    finds h within 0.5 % and E within 2 % each time (measured within 0.05 % and 0.16 %), with
    the residual at the noise level."""
    b = bouncing_stone("compact", h=0.2, E=1e7)
    n, every = 150, max(1, round(1e-3 / b.dt))
    roll = cal.trajectory_rollout(b.step, n, every, checkpoint=None)
    t, x, _ = jax.jit(roll)(b.state, b.params)
    rng = np.random.default_rng(seed)
    obs = cal.Observations(t=np.asarray(t[1:]), stone=np.zeros(n),
                           x=np.asarray(x[1:, 0]) + 1e-5 * rng.standard_normal((n, 3)))
    r, path = cal.fit_growing_horizon(roll, b.state, b.params, obs, {"h": 0.4, "E": 2e6}, scale=1e-5)
    print(f"\nseed {seed}: h {r.values['h']:.5f}, E {r.values['E']:.5g} Pa, cost {r.cost[-1]:.1f} (noise {1.5 * n:.0f})")
    assert len(path) == 3
    assert r.values["h"] == pytest.approx(0.2, rel=0.005)
    assert r.values["E"] == pytest.approx(1e7, rel=0.02)
    assert r.cost[-1] < 1.5 * (0.5 * 3 * n)           # half the sum of squares of unit noise: 3n / 2
