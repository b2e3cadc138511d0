"""The composed fluid step: transforms (jit, vmap, no retracing), conservation, and the
error bits of the explicit scheme."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stonejax as sj
from stonejax import errors, scenes


def _cavity(n=8, re=100.0):
    return scenes.lid_driven_cavity(n, re)


def test_jit_equals_eager():
    cfg, p, s = _cavity()
    step = sj.make_step(cfg)
    eager = s
    for _ in range(3):
        eager = step(eager, p)
    jitted = sj.rollout(step, s, p, 3)
    for a, b in zip(eager.u, jitted.u):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    np.testing.assert_allclose(eager.p, jitted.p, rtol=0, atol=1e-9)


def test_chunks_of_every_length_run_one_program_and_equal_one_chunk_bitwise():
    """7 steps in chunks of 3 (3, 3, 1) and in one chunk of 7: the same state bit for bit,
    and one compiled program for the three lengths (a run's remainder recompiles nothing)."""
    import importlib
    ro = importlib.import_module("stonejax.rollout")     # the module (the package exports its function)
    cfg, p, s = _cavity()
    step = sj.make_step(cfg)
    before = ro._chunk._cache_size()
    chunked = sj.rollout(step, s, p, 7, chunk=3)
    after = ro._chunk._cache_size()
    whole = sj.rollout(step, s, p, 7, chunk=7)
    sj.rollout(step, s, p, 5, chunk=5)
    assert after <= before + 1 and ro._chunk._cache_size() == after     # (another test may have compiled it)
    for a, b in zip(jax.tree_util.tree_leaves(chunked), jax.tree_util.tree_leaves(whole)):
        np.testing.assert_array_equal(a, b)
    assert int(whole.step) == 7


def test_params_change_never_recompiles():
    cfg, p, s = _cavity()
    step = sj.make_step(cfg)
    traces = []

    @jax.jit
    def counted(state, params):
        traces.append(1)
        return step(state, params)

    counted(s, p)
    p2 = eqx_set(p, lambda q: (q.mu_l, q.wall_velocity), (p.mu_l * 1.3, p.wall_velocity * 0.7))
    p3 = sj.make_params(cfg, dx=0.2, dt=1e-4, rho=2.0, mu=0.3, gravity=(1.0, 2.0, 3.0),
                        wall_velocity={"y+": (0.5, 0.0, 0.0)})
    out2 = counted(s, p2)
    counted(s, p3)
    assert len(traces) == 1
    assert not np.allclose(out2.u[0], counted(s, p).u[0])  # the values did change the result
    assert sj.make_step(cfg) is step  # equal configs share one step, hence one program


def test_vmap_over_params_equals_loop():
    cfg, p, s = _cavity()
    step = sj.make_step(cfg)
    lids = jnp.array([0.5, 1.0, 2.0])
    batch = jax.tree.map(lambda x: jnp.stack([x] * 3), p)
    batch = eqx_set(batch, lambda q: q.wall_velocity, batch.wall_velocity.at[:, 1, 1, 0].set(lids))
    run = jax.jit(lambda pp: sj.scan_steps(step, s, pp, 5))
    vm = jax.vmap(run)(batch)
    for i, lid in enumerate(lids):
        pi = eqx_set(p, lambda q: q.wall_velocity, p.wall_velocity.at[1, 1, 0].set(lid))
        single = run(pi)
        np.testing.assert_allclose(vm.u[0][i], single.u[0], rtol=0, atol=1e-12)


def eqx_set(tree, where, value):
    import equinox as eqx
    return eqx.tree_at(where, tree, value)


def test_periodic_momentum_conserved_and_inviscid_energy_central():
    """Flux-form central advection conserves momentum to round-off and, inviscid, kinetic
    energy up to the time-integration error (O(dt^2) per unit time)."""
    cfg, p, s = scenes.taylor_green(16, nu=1e-12, cfl=0.1)
    # a non-symmetric divergence-free perturbation so momentum fluxes do not cancel by symmetry
    x, y, z = sj.grid.face_coordinates(cfg, p.dx, 0)
    u0 = s.u[0] + 0.3 + 0.2 * jnp.sin(2 * z + 0.4)
    s = eqx_set(s, lambda q: q.u, (u0, s.u[1], s.u[2]))
    e0 = sum(float(jnp.sum(c**2)) for c in s.u)
    m0 = [float(jnp.sum(c)) for c in s.u]
    out = sj.rollout(sj.make_step(cfg), s, p, 60)
    e1 = sum(float(jnp.sum(c**2)) for c in out.u)
    for c in range(3):
        assert abs(float(jnp.sum(out.u[c])) - m0[c]) <= 1e-10 * max(1.0, abs(m0[c]))
    assert abs(e1 - e0) / e0 < 2e-4


def test_cfl_violation_reports_step_and_stable_dt():
    cfg, p, s = scenes.taylor_green(8)
    p = eqx_set(p, lambda q: q.dt, p.dt * 10)  # CFL 2.0 against a limit of 0.5
    with pytest.raises(sj.SimulationError, match=r"stopped at step 0: advective CFL.*reduce dt to at most") as e:
        sj.rollout(sj.make_step(cfg), s, p, 10)
    err = e.value
    assert err.bits & errors.CFL and err.step == 0
    speed = sum(float(jnp.max(jnp.abs(c))) for c in s.u)
    assert err.dt_stable == pytest.approx(cfg.cfl_max * float(p.dx) / speed, rel=1e-9)
    assert int(err.last_good_state.step) == 0
    with pytest.raises(sj.SimulationError) as e:         # one-step chunks: the peaks one step on
        sj.rollout(sj.make_step(cfg), s, p, 10, chunk=1)
    after = jax.jit(sj.make_step(cfg))(s, p)
    for c, name in enumerate("uvw"):
        peak = float(jnp.max(jnp.abs(after.u[c])))
        assert f"|{name}| {peak:.3g} m/s at (" in e.value.where and "water" not in e.value.where
    assert "velocity peaks at step 1: |u|" in str(e.value)


def test_unconverged_pressure_solve_sets_bit():
    cfg = sj.Config((8, 8, 2), boundaries=(scenes.WALL, scenes.WALL, scenes.PERIODIC),
                    pressure_solver=sj.JacobiPCG(rtol=1e-14, max_iter=2))
    p = sj.make_params(cfg, dx=0.1, dt=1e-3, rho=1.0, mu=1e-2, gravity=(0, 0, 0),
                       wall_velocity={"y+": (1.0, 0, 0)})
    s = sj.init_state(cfg, p)
    with pytest.raises(sj.SimulationError, match="pressure solve did not reach its tolerance") as e:
        sj.rollout(sj.make_step(cfg), s, p, 3)
    assert e.value.bits == errors.PRESSURE_NOT_CONVERGED and e.value.step == 0


@pytest.mark.parametrize("number,stable", [(0.078, True), (0.090, False)])
def test_viscous_limit_is_where_the_scheme_fails(number, stable):
    """Adams-Bashforth 2 with the 7-point Laplacian is stable for nu dt/dx^2 < 1/12 on a
    periodic grid: below it a checkerboard decays, above it it grows. The default limit
    Config.viscous_max = 0.075 sits just below; here the limit is raised so the scheme
    itself is tested, not the bit."""
    n = 8
    cfg = sj.Config((n, n, n), viscous_max=0.2)
    dx = 1.0 / n
    p = sj.make_params(cfg, dx=dx, dt=number * dx**2 / 1.0, rho=1.0, mu=1.0, gravity=(0, 0, 0))
    i = np.arange(n)
    # the 3-D checkerboard (u, v, w) = (1, -1, 0) (-1)^(i + j + k): divergence free and the
    # mode of the largest Laplacian eigenvalue, 12 / dx^2
    c = 1e-3 * (-1.0) ** (i[:, None, None] + i[None, :, None] + i[None, None, :])
    s = sj.init_state(cfg, p, velocity=(c, -c, np.zeros((n, n, n))))
    if stable:
        out = sj.rollout(sj.make_step(cfg), s, p, 200)
        assert float(jnp.max(jnp.abs(out.u[0]))) / 1e-3 < 1e-6
    else:  # the mode grows by 1.1 a step until the run stops itself, before any NaN
        with pytest.raises(sj.SimulationError, match="advective CFL") as e:
            sj.rollout(sj.make_step(cfg), s, p, 400)
        assert 50 < e.value.step < 400


def test_default_viscous_limit_sets_bit():
    n = 8
    cfg = sj.Config((n, n, n))
    p = sj.make_params(cfg, dx=1.0 / n, dt=0.09 / n**2, rho=1.0, mu=1.0, gravity=(0, 0, 0))
    s = sj.init_state(cfg, p, velocity=lambda x, y, z: (jnp.sin(2 * np.pi * y), 0 * x, 0 * x))
    with pytest.raises(sj.SimulationError, match="viscous stability number") as e:
        sj.rollout(sj.make_step(cfg), s, p, 2)
    assert e.value.dt_stable == pytest.approx(0.075 / n**2, rel=1e-9)


def test_duct_inflow_discharge_leaves_through_outflow():
    """Inflow of a discharge Q over the lower part of the x- face, zero pressure at x+:
    every step the outflow face carries Q exactly (continuity (1)), and the flow develops."""
    cfg = sj.Config((16, 6, 8), boundaries=(("inflow", "outflow"), ("free_slip", "free_slip"), ("no_slip", "no_slip")),
                    advection="koren")
    dx, q = 0.05, 0.012
    profile = sj.inflow_from_discharge(cfg, dx, "x-", q, depth=0.25)
    assert profile.sum() * dx * dx == pytest.approx(q, rel=1e-12)
    p = sj.make_params(cfg, dx=dx, dt=2e-3, rho=1000.0, mu=1e-3, gravity=(0, 0, -9.81), inflow={"x-": profile})
    out = sj.rollout(sj.make_step(cfg), sj.init_state(cfg, p), p, 40)
    outflow = float(jnp.sum(out.u[0][-1])) * dx * dx
    inflow = float(jnp.sum(out.u[0][0])) * dx * dx
    assert inflow == pytest.approx(q, rel=1e-12) and outflow == pytest.approx(q, rel=1e-8)
    # hydrostatic pressure builds up against gravity: the bottom is higher than the top
    assert float(out.p[8, 3, 0] - out.p[8, 3, -1]) == pytest.approx(1000 * 9.81 * 7 * dx, rel=0.05)


def test_gravity_for_slope():
    g = np.array(sj.gravity_for_slope(1 / 20))
    assert np.linalg.norm(g) == pytest.approx(9.81) and g[0] / -g[2] == pytest.approx(1 / 20)
    with pytest.raises(ValueError, match="slope = 1.5: must be in"):
        sj.gravity_for_slope(1.5)


@pytest.mark.parametrize("top,fill,bit", [("outflow", 0.55, False), ("outflow", 0.95, True),
                                          ("free_slip", 0.95, False)])
def test_water_at_an_open_top_stops_the_run(top, fill, bit):
    """Water at rest filling ``fill`` of a box's height: in its top layer of cells (more than
    half water) under an open top (the atmosphere, ``outflow`` at z+) the step sets
    SURFACE_AT_TOP and the rollout stops naming the remedy; under a lid it is a closed tank."""
    cfg = sj.Config((4, 4, 6), boundaries=(scenes.WALL, scenes.WALL, ("no_slip", top)), free_surface=True)
    p = sj.make_params(cfg, dx=0.1, dt=1e-3)
    z = (np.arange(6) + 0.5) / 6
    s = sj.init_state(cfg, p, liquid=np.broadcast_to(np.clip((fill - z) * 6 + 0.5, 0, 1), (4, 4, 6)))
    after = jax.jit(sj.make_step(cfg))(s, p)
    assert int(after.errors) == (errors.SURFACE_AT_TOP if bit else 0)
    if bit:
        with pytest.raises(sj.SimulationError, match=r"stopped at step 0: the free surface reached the open top"
                                                     r".*\[channel\] air.*\(at step 4: 16 of 16 top cells more than "
                                                     r"half water, the fullest \(0\.7\d\) at x = 0\.[0-3]5 m, y = 0\.[0-3]5 m\)$"):
            sj.rollout(sj.make_step(cfg), s, p, 4)
