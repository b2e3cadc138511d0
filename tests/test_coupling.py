"""Fluid-stone coupling: solid fraction from sub-cells, the blend (5), the fluid force and
torque (10)-(11): Archimedes for a held sphere and clump, a neutrally buoyant sphere at rest,
bad input."""
import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stonejax as sj
from stonejax import coupling
from stonejax.state import init_state
from stonejax.step import make_step
from stonejax.stones import contact as ct
from stonejax.stones import dem, rigid, shapes

WALLS = (("no_slip", "no_slip"),) * 3
RHO, G = 1000.0, 9.81


def _scene(shape, x, *, n=24, dx=0.005, rho_s=2650.0, move=False, subcells=4, dt=1e-3):
    clumps = shapes.pad_shapes([shape], rho_s=rho_s)
    L = n * dx
    dcfg = dem.DEMConfig(n_stones=1, capacity=clumps.capacity, lo=(0, 0, 0), hi=(L, L, L), cell=L / 2, skin=0.002,
                         max_neighbors=0)
    cfg = sj.Config(shape=(n, n, n), boundaries=WALLS, stones=dcfg, move_stones=move,
                    coupling=coupling.Coupling(subcells=subcells, window=coupling.window_for(clumps, dx)))
    dp = dem.DEMParams(contact=ct.contact_params(), clumps=clumps, gravity=jnp.array([0.0, 0.0, -G]))
    params = sj.make_params(cfg, dx=dx, dt=dt, rho=RHO, rho_s=rho_s, stones=dp)
    ds = dem.init_state(dcfg, dp, rigid.init_body(np.asarray([x])))
    z = (np.arange(n) + 0.5) * dx
    hydrostatic = np.broadcast_to(RHO * G * (L - z), (n, n, n))   # the water starts at rest in balance
    return cfg, params, init_state(cfg, params, pressure=hydrostatic, stones=ds)


def _run(cfg, params, st, n_steps):
    # one chunk of the rollout, whose step count and parameters are arguments: the runs of
    # one Config share a program (an error bit raises SimulationError)
    return sj.rollout(make_step(cfg), st, params, n_steps, chunk=n_steps)


SPHERE = shapes.from_spheres([((0.0, 0.0, 0.0), 0.02)])


@pytest.mark.parametrize("name", ["sphere", pytest.param("clump", marks=pytest.mark.slow)])
def test_archimedes_for_a_held_stone(name):
    """Still water around a stone held fixed: F_z = rho_w g V within 1 %, no horizontal force."""
    shape = SPHERE if name == "sphere" else shapes.library(0.04)["compact"]
    c = 0.06
    cfg, params, st = _scene(shape, (c + 0.0013, c - 0.0007, c + 0.0004))
    s = _run(cfg, params, st, 20)
    F, N = (np.asarray(v[0]) for v in s.fluid_force)
    V = float(params.stones.clumps.volume[0])
    buoyancy = RHO * G * V
    assert int(s.errors) == 0
    # sum a dV is the stone's volume and the start is hydrostatic: exact to round-off
    assert F[2] == pytest.approx(buoyancy, rel=1e-9)
    assert np.all(np.abs(F[:2]) <= 1e-12 * buoyancy)
    # the torque is the first moment of the discrete solid about the centre of gravity
    # (measured 1.9e-4 and 1.3e-4 of buoyancy x D here), zero where the stone sits symmetrically
    assert np.all(np.abs(N) <= 5e-4 * buoyancy * 0.04)
    max_u = max(float(jnp.max(jnp.abs(u))) for u in s.u)
    assert max_u < 1e-4                                     # the water stays at rest


def test_archimedes_for_a_stone_at_an_open_outlet():
    """A held sphere in the last cells before an outflow face (x+) in still water: the force
    is the buoyancy alone. ``ops.gradient`` reads the pressure as zero on an outflow face
    (the projection's phi = 0 there), a gradient of -2 P / dx on it, 461 kPa/m at the bottom
    of this box where the water's own is zero; the stone's faces end inside the domain, so
    none of it reaches the stone."""
    n, dx = 24, 0.005
    cfg, params, st = _scene(SPHERE, (n * dx - 0.0205, 0.0593, 0.0604))
    cfg = dataclasses.replace(cfg, boundaries=(("no_slip", "outflow"),) + WALLS[1:])
    s = _run(cfg, params, st, 5)
    F = np.asarray(s.fluid_force[0][0])
    buoyancy = RHO * G * float(params.stones.clumps.volume[0])
    print(f"\nforce / buoyancy: {F / buoyancy}")
    assert int(s.errors) == 0
    assert F[2] == pytest.approx(buoyancy, rel=1e-9)
    assert np.all(np.abs(F[:2]) <= 1e-9 * buoyancy)


def test_held_sphere_at_a_symmetric_position_has_no_torque():
    cfg, params, st = _scene(SPHERE, (0.0625, 0.0625, 0.0625))
    s = _run(cfg, params, st, 10)
    F, N = (np.asarray(v[0]) for v in s.fluid_force)
    buoyancy = RHO * G * float(params.stones.clumps.volume[0])
    assert np.all(np.abs(F[:2]) <= 1e-9 * buoyancy)
    assert np.all(np.abs(N) <= 1e-9 * buoyancy * 0.04)


def test_solid_fraction_volume_and_smoothness():
    """sum a dV = the stone's volume (to round-off) and a within [0, 1]; a is continuously
    differentiable in the pose: its derivative in x equals a central difference."""
    cfg, params, st = _scene(SPHERE, (0.0613, 0.0593, 0.0604))
    V = float(params.stones.clumps.volume[0])
    assert float(jnp.sum(st.a)) * 0.005 ** 3 == pytest.approx(V, rel=1e-12)
    assert 0.0 <= float(jnp.min(st.a)) and float(jnp.max(st.a)) <= 1.0
    clumps = params.stones.clumps

    def first_moment(x0):
        body = rigid.Body(x=x0[None], v=jnp.zeros((1, 3)), q=jnp.asarray([[1.0, 0, 0, 0]]), omega=jnp.zeros((1, 3)))
        a, _ = coupling.solid_fraction(cfg, cfg.coupling, body, clumps, params.dx)
        xc = (jnp.arange(cfg.shape[0]) + 0.5) * params.dx
        return jnp.sum(a * xc[:, None, None])

    x0 = jnp.asarray([0.0613, 0.0593, 0.0604])
    g = float(jax.grad(first_moment)(x0)[0])
    e = jnp.asarray([1e-6, 0, 0])
    fd = (float(first_moment(x0 + e)) - float(first_moment(x0 - e))) / 2e-6
    assert g == pytest.approx(fd, rel=1e-4)
    # d/dx of sum a x is sum a in the continuum; sampling by 4 sub-cells a cell aliases it by
    # 1.8 % at this pose (the ramp is one sub-cell wide)
    assert g == pytest.approx(V / 0.005 ** 3, rel=2.5e-2)


def test_neutrally_buoyant_sphere_stays_put():
    x0 = np.array([0.0613, 0.0593, 0.0604])
    cfg, params, st = _scene(SPHERE, x0, rho_s=RHO, move=True, dt=0.01)
    s = _run(cfg, params, st, 100)                            # 1 s
    assert int(s.errors) == 0
    assert float(jnp.max(jnp.abs(s.stones.body.x[0] - x0))) <= 1e-3 * 0.04


@pytest.mark.parametrize("force", ["exchange", "volume"])
def test_heavy_sphere_sinks_and_light_one_rises(force):
    """Early on the drag is negligible: dv/dt = g (rho_s - rho_w) / (rho_s + C_m rho_w), with
    C_m about 0.55 for a sphere at the centre of a closed box three diameters wide. The
    volume integral (10) gives it within 8 % (measured 2.4 % and 6.2 %); the exchange force
    also moves the water of the diffuse surface with the stone, C_m = 0.5 + O(dx / D)
    (measured 0.77 at D/dx = 8, 0.72 at 16: README); here 0.778 sinking and 0.690 rising,
    held within 0.02."""
    x0 = np.array([0.06, 0.06, 0.06])
    out = {}
    for rho_s in (1500.0, 700.0):
        cfg, params, st = _scene(SPHERE, x0, rho_s=rho_s, move=True, dt=2e-3)
        cfg = dataclasses.replace(cfg, coupling=dataclasses.replace(cfg.coupling, force=force))
        s = _run(cfg, params, st, 5)
        v = float(s.stones.body.v[0, 2])
        t = 5 * 2e-3
        out[rho_s] = v
        if force == "volume":
            assert v == pytest.approx(-G * (rho_s - RHO) / (rho_s + 0.5 * RHO) * t, rel=0.08)
        else:
            c_m = (G * (rho_s - RHO) * t / -v - rho_s) / RHO
            print(f"rho_s {rho_s:.0f}: C_m {c_m:.4f}")
            assert c_m == pytest.approx({1500.0: 0.778, 700.0: 0.690}[rho_s], abs=0.02)
    assert out[1500.0] < 0 < out[700.0]


def _periodic_scene(rho_s, v0, *, n=16, dx=0.005, D=0.03, dt=2e-3, gravity=0.0, force="exchange", merge=0.0,
                    mu=1e-2, return_torque=False, x0=None, in_play=None, groups=()):
    """A sphere moving through water in a box periodic along x and y between free-slip walls
    in z (no wall can push along x or y); or several, at ``x0`` (B, 3) [m] with velocities
    ``v0`` (B, 3) and diameters ``D`` (one, or one each), those not ``in_play`` masked out,
    in the window ``groups`` (``Coupling.window_groups``)."""
    L = n * dx
    x0 = np.array([[L / 2 + 0.001, L / 2 - 0.0007, L / 2]]) if x0 is None else np.asarray(x0, float)
    b = len(x0)
    clumps = shapes.pad_shapes([shapes.from_spheres([((0.0, 0.0, 0.0), d / 2)]) for d in np.broadcast_to(D, (b,))],
                               rho_s=rho_s)
    window = max((w for _, w in groups), default=coupling.window_for(clumps, dx))
    if in_play is not None:
        clumps = dataclasses.replace(clumps, mask=clumps.mask & jnp.asarray(in_play)[:, None])
    dcfg = dem.DEMConfig(n_stones=b, capacity=1, lo=(0, 0, 0), hi=(L, L, L), cell=L / 2, skin=0.002, max_neighbors=0)
    per, fs = ("periodic",) * 2, ("free_slip",) * 2
    cfg = sj.Config(shape=(n, n, n), boundaries=(per, per, fs), stones=dcfg,
                    coupling=coupling.Coupling(subcells=2, force=force, window=window, window_groups=groups,
                                               merge_viscous=merge, return_torque=return_torque))
    g = (0.0, 0.0, -gravity)
    dp = dem.DEMParams(contact=ct.contact_params(), clumps=clumps, gravity=jnp.asarray(g))
    params = sj.make_params(cfg, dx=dx, dt=dt, rho=RHO, mu=mu, rho_s=rho_s, gravity=g, stones=dp)
    ds = dem.init_state(dcfg, dp, rigid.init_body(x0, v=np.asarray(v0, float).reshape(b, 3)))
    z = (np.arange(n) + 0.5) * dx
    return cfg, params, init_state(cfg, params, pressure=np.broadcast_to(RHO * gravity * (L - z), (n, n, n)),
                                   stones=ds)


def _momentum(params, st):
    """Water (the fluid share 1 - a of each face) plus stones, x and y [kg m/s]."""
    a_f = [0.5 * (st.a + jnp.roll(st.a, 1, c)) for c in (0, 1)]
    water = [float(jnp.sum((1 - a_f[c]) * st.u[c])) * RHO * float(params.dx) ** 3 for c in (0, 1)]
    stone = [float(jnp.sum(params.stones.clumps.mass * st.stones.body.v[:, c])) for c in (0, 1)]
    return np.asarray(water) + np.asarray(stone)


def _momentum_drift(cfg, params, st, n):
    """(jitted step, the start's momentum, the state after n steps, the largest drift of the
    momentum over them in units of the first stone's at 0.1 m/s)."""
    step = jax.jit(make_step(cfg))
    p0 = _momentum(params, st)
    scale = float(params.stones.clumps.mass[0]) * 0.1
    worst = 0.0
    for _ in range(n):
        st = step(st, params)
        worst = max(worst, float(np.max(np.abs(_momentum(params, st) - p0))) / scale)
    return step, p0, st, worst


@pytest.mark.parametrize("rho_s, merge", [(2000.0, 0.0), (1000.0, 0.0), (2000.0, 0.15)])
def test_water_plus_stone_momentum_is_conserved(rho_s, merge):
    """With the exchange force the step moves momentum between water and stone and creates
    none: along the periodic axes, with gravity along z, the momentum of water plus stone
    stays at its start to round-off every step, with the merge (5) and with the relaxed merge
    (the volume integral (10) creates 40 % in 60 steps here, README)."""
    cfg, params, st = _periodic_scene(rho_s, (0.1, 0.03, -0.02), gravity=G, merge=merge, mu=0.5 if merge else 1e-2)
    step, p0, st, worst = _momentum_drift(cfg, params, st, 40)
    scale = float(params.stones.clumps.mass[0]) * 0.1
    assert int(st.errors) == 0
    assert float(jnp.abs(st.stones.body.v[0, 0])) < 0.09             # the stone did give momentum away
    assert worst < 1e-12
    if merge:
        # in water 50 times less viscous the flow crosses 50 times more cells per merge time: POROUS_STONE
        thin = dataclasses.replace(params, mu_l=params.mu_l / 50)
        assert int(step(st, thin).errors) == sj.errors.POROUS_STONE
        return
    # the volume integral of (10) does not conserve it
    cfg, params, st = _periodic_scene(rho_s, (0.1, 0.03, -0.02), gravity=G, force="volume")
    step = jax.jit(make_step(cfg))
    for _ in range(10):
        st = step(st, params)
    assert float(np.max(np.abs(_momentum(params, st) - p0))) / scale > 1e-3


def test_momentum_is_conserved_where_windows_overlap_and_hold_a_stone_out_of_play():
    """Two spheres 7.2 cells apart, whose windows (10 cells) each hold part of the other, and
    a third out of play (masked, as a fed run's stones waiting for their turn) whose window
    both pass: the water each covers or leaves in a step goes to it alone (``exchange_force``),
    so water plus stones still conserve momentum to round-off and the stone out of play gets
    no force. Counted once per window, the water a stone covered in another's window went to
    both: this scene then made 2 % of the moving stones' momentum in 30 steps, and gave the
    stone out of play a force."""
    L = 16 * 0.005
    x0 = [[L / 2 - 0.018, L / 2, L / 2], [L / 2 + 0.018, L / 2 + 0.003, L / 2], [L / 2, L / 2 + 0.04, L / 2]]
    v0 = [[0.1, 0.03, 0.0], [0.1, -0.03, 0.0], [0.0, 0.0, 0.0]]
    cfg, params, st = _periodic_scene(2000.0, v0, x0=x0, in_play=[True, True, False], gravity=G)
    _, _, st, worst = _momentum_drift(cfg, params, st, 30)
    assert int(st.errors) == 0
    assert float(st.stones.body.v[0, 0]) < 0.099                    # the moving stones gave momentum away
    assert float(jnp.max(jnp.abs(st.fluid_force[0][2]))) == 0.0     # and the one out of play got none
    assert worst < 1e-12


@pytest.mark.parametrize("force", ["exchange", "balanced"])
def test_window_groups_give_the_run_of_one_window(force):
    """Stones in window groups of their own sizes (``Coupling.window_groups``: a 15 mm sphere
    in play and one out of play in windows of 8 cells, a 30 mm sphere in one of 11) move as
    they do in one window of 11 cells for all: the exchange and volume forces sum over each
    stone and its shell, which both windows hold, and the balanced force returns the water's
    excess over the window of the largest stone around each stone either way; so the two runs
    agree to round-off over 8 steps."""
    L = 16 * 0.005
    x0 = [[L / 2 - 0.02, L / 2, L / 2], [L / 2 - 0.01, L / 2 + 0.03, L / 2], [L / 2 + 0.018, L / 2 + 0.003, L / 2]]
    v0 = [[0.1, 0.03, 0.0], [0.0, 0.0, 0.0], [0.1, -0.03, 0.0]]
    kw = dict(x0=x0, D=(0.015, 0.015, 0.03), in_play=[True, False, True], gravity=G, force=force)
    runs = {}
    for groups in ((), ((2, 8), (1, 11))):
        cfg, params, st = _periodic_scene(2000.0, v0, groups=groups, **kw)
        assert cfg.coupling.window == 11
        step = jax.jit(make_step(cfg))
        for _ in range(8):
            st = step(st, params)
        runs[groups] = st
    one, grouped = runs.values()
    assert int(grouped.errors) == 0
    for a, b in zip(grouped.fluid_force, one.fluid_force):
        scale = float(jnp.max(jnp.abs(b)))
        assert scale > 0
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * scale)
    assert float(jnp.max(jnp.abs(grouped.fluid_force[0][1]))) == 0.0          # the stone out of play
    if force == "balanced":
        np.testing.assert_allclose(grouped.force_return[0], one.force_return[0], rtol=0,
                                   atol=1e-12 * float(jnp.max(jnp.abs(one.force_return[0]))))
    for u, v in zip(grouped.u, one.u):
        np.testing.assert_allclose(u, v, rtol=0, atol=1e-12)
    np.testing.assert_allclose(grouped.stones.body.v, one.stones.body.v, rtol=0, atol=1e-13)


def test_window_scatter_and_gather_wrap_the_periodic_axis_and_drop_the_bounded_ones():
    """The windows' flat indices: blocks added at origins across the periodic x boundary and
    off both ends of the bounded y and z axes land where a loop over the cells puts them
    (wrapped in x, dropped outside y and z, overlaps summed), a gather reads the same cells
    back (zero outside), and a grid too large for int32 indices is refused before any compute."""
    from stonejax.boundaries import NO_SLIP, PERIODIC
    kinds = ((PERIODIC, PERIODIC), (NO_SLIP, NO_SLIP), (NO_SLIP, NO_SLIP))
    shape, w = (7, 5, 4), (3, 4, 2)
    origin = jnp.asarray([[-2, -1, 3], [5, 3, -1], [6, 2, 1], [0, 0, 0]], jnp.int32)
    rng = np.random.default_rng(3)
    blocks = jnp.asarray(rng.standard_normal((4,) + w))
    field = jnp.asarray(rng.standard_normal(shape))
    want, read = np.zeros(shape), np.zeros((4,) + w)
    for b in range(4):
        for i, j, k in np.ndindex(*w):
            x, y, z = int(origin[b, 0]) + i, int(origin[b, 1]) + j, int(origin[b, 2]) + k
            if 0 <= y < shape[1] and 0 <= z < shape[2]:
                want[x % shape[0], y, z] += float(blocks[b, i, j, k])
                read[b, i, j, k] = float(field[x % shape[0], y, z])
    got = coupling._scatter(shape, kinds, [(origin[:2], blocks[:2]), (origin[2:], blocks[2:])])
    assert np.allclose(np.asarray(got), want, rtol=0, atol=1e-14)
    assert np.array_equal(np.asarray(coupling._gather(field, kinds, origin, w)), read)
    with pytest.raises(ValueError, match="int32"):
        coupling._flat_index((1000, 1000, 800), kinds, origin, w)


def test_window_groups_for_the_stones_in_their_order():
    """Sized per stone (masked: the margins alone), sorted, and refused when a group is too small."""
    spheres = [shapes.from_spheres([((0.0, 0.0, 0.0), d / 2)]) for d in (0.015, 0.015, 0.03)]
    clumps = shapes.pad_shapes(spheres)
    assert coupling.window_groups_for(clumps, 0.005) == ((2, 8), (1, 11))
    masked = dataclasses.replace(clumps, mask=clumps.mask.at[1].set(False))
    assert coupling.window_groups_for(masked, 0.005) == ((1, 8), (1, 5), (1, 11))
    np.testing.assert_array_equal(coupling.reach_order(shapes.pad_shapes(spheres[::-1])), [1, 2, 0])
    assert "stone 2 needs a window of 11 cells at dx = 0.005 m and its group's is 8" in coupling.check_windows(
        coupling.Coupling(window=8, window_groups=((1, 8), (2, 8))), clumps, 0.005)
    assert coupling.check_windows(coupling.Coupling(window=11, window_groups=((2, 8), (1, 11))), clumps, 0.005) is None
    with pytest.raises(ValueError, match=r"Coupling.window = 12: with window_groups = \(\(2, 8\), \(1, 11\)\) it must "
                                         r"be their largest window, 11"):
        coupling.Coupling(window=12, window_groups=((2, 8), (1, 11)))
    with pytest.raises(ValueError, match=r"Coupling.window_groups = \(\(2, 1\),\): must be a tuple of \(stones, cells\)"):
        coupling.Coupling(window=2, window_groups=((2, 1),))
    with pytest.raises(ValueError, match=r"Coupling.window_groups = \(\(2, 8\),\): hold 2 stones; the run has 3"):
        coupling.check_windows(coupling.Coupling(window=8, window_groups=((2, 8),)), clumps, 0.005)


def test_window_groups_for_least_volume_among_contiguous_groups():
    """``window_groups_for`` finds the partition of the stones, in their order, into at most
    ``most`` runs of least total window volume sum n w^3 (checked against every partition),
    and takes fewer groups where they cost within ``gain`` of it."""
    import itertools
    from types import SimpleNamespace

    rng = np.random.default_rng(3)
    dx = 0.01
    for trial in range(20):
        radius = np.sort(rng.choice([0.01, 0.015, 0.02, 0.03, 0.045, 0.06], size=rng.integers(1, 12)))
        if trial % 3 == 0:
            rng.shuffle(radius)                          # any order: groups are contiguous runs
        fake = SimpleNamespace(centres=np.zeros((len(radius), 1, 3)), radii=radius[:, None],
                               mask=np.ones((len(radius), 1), bool))
        need = coupling.window_needs(fake, dx)
        np.testing.assert_array_equal(need, np.ceil(2 * radius / dx).astype(int) + 5)
        for most in (1, 2, 3, 4):
            best = min(sum(len(p) * int(p.max()) ** 3 for p in np.split(need, list(cut)))
                       for k in range(most) for cut in itertools.combinations(range(1, len(need)), k))
            groups = coupling.window_groups_for(fake, dx, most=most, gain=0.0)
            got = sum(n * w ** 3 for n, w in groups) if groups else len(need) * int(need.max()) ** 3
            assert got == best
            assert len(groups) <= most and sum(n for n, _ in groups) in (0, len(need))
            edges = np.cumsum([0] + [n for n, _ in groups])
            assert all(w == need[a:b].max() for (_, w), a, b in zip(groups, edges[:-1], edges[1:]))
            loose = coupling.window_groups_for(fake, dx, most=most, gain=0.5)
            cost = sum(n * w ** 3 for n, w in loose) if loose else len(need) * int(need.max()) ** 3
            assert cost <= 1.5 * best and len(loose) <= max(len(groups), 1)


def _faces(a, us):
    """One component's face terms (a_f, a_f U_s) and two zero components."""
    a = jnp.asarray(a)
    zero = (jnp.zeros_like(a), jnp.zeros_like(a))
    return [(a, a * us), zero, zero]


def test_relaxed_merge_limits_and_rate():
    """The relaxed merge of ``coupling.blend``: the part theta = 1 - exp(-dt/tau) of (5),
    tau = c dx^2 / nu; as dt/tau grows it is (5); a solid face is rigid and a
    fluid face untouched at any rate; the stone's impulse share q = theta k; gradients finite
    at a_f = 0 and 1."""
    rho_s, rho_fl, us = 2000.0, 1000.0, 0.3
    a = jnp.asarray([0.0, 0.2, 0.5, 0.9, 1.0])
    u_star = (jnp.asarray([0.1, -0.2, 0.05, 0.4, 0.7]), jnp.zeros(5), jnp.zeros(5))
    rf = (jnp.full(5, rho_fl),) * 3
    paper, q5 = coupling.blend(u_star, _faces(a, us), rho_s, rf)
    k = (1 - a) * rho_fl / (a * rho_s + (1 - a) * rho_fl)
    np.testing.assert_allclose(paper[0], (1 - k) * us + k * u_star[0], rtol=1e-14)
    np.testing.assert_allclose(q5[0], k, rtol=1e-14)
    nu, dx, dt, cv = 2e-3, 0.005, 1e-3, 0.15
    u, q = coupling.blend(u_star, _faces(a, us), rho_s, rf, (cv, nu, dt, dx))
    theta = 1 - np.exp(-dt * nu / (cv * dx * dx))
    want = u_star[0] + theta * (1 - k) * (us - u_star[0])
    np.testing.assert_allclose(u[0], np.where(a == 1, us, np.where(a == 0, u_star[0], want)), rtol=1e-13)
    np.testing.assert_allclose(q[0][1:4], (theta * k)[1:4], rtol=1e-13)
    assert float(u[0][0]) == float(u_star[0][0]) and float(u[0][4]) == us
    # a step much longer than tau is the merge (5)
    long, _ = coupling.blend(u_star, _faces(a, us), rho_s, rf, (cv, nu, 1e3, dx))
    np.testing.assert_allclose(long[0], paper[0], rtol=1e-12)
    assert 0.2 < float(theta) < 0.8                     # a step of the order of tau: a partial merge

    def total(a_, us_):
        out, share = coupling.blend(u_star, _faces(a_, us_), rho_s, rf, (cv, nu, dt, dx))
        return jnp.sum(out[0] ** 2) + jnp.sum(share[0])

    ga, gu = jax.grad(total, argnums=(0, 1))(a, jnp.asarray(us))
    assert np.all(np.isfinite(ga)) and np.isfinite(float(gu))
    eps = 1e-6
    e = jnp.zeros(5).at[2].set(eps)
    fd = (float(total(a + e, us)) - float(total(a - e, us))) / (2 * eps)
    assert float(ga[2]) == pytest.approx(fd, rel=1e-6)


def test_slip_speed_is_relative_to_the_stone_on_partly_solid_faces():
    """``coupling.slip_speed``, the speed of the POROUS_STONE check: the largest |u* - U_s|
    over the faces with 0 < a_f < 1 only, combined over the axes as sqrt of the sum of
    squares, and unchanged when the flow and the stone gain the same velocity (a stone
    carried by a fast stream is not porous)."""
    a = jnp.asarray([0.0, 0.2, 0.5, 0.9, 1.0])
    us = 0.3
    u0 = jnp.asarray([2.0, -0.2, 0.05, 0.4, 0.7])           # |u* - U_s| = 0.5 / 0.25 / 0.1 inside
    faces = _faces(a, us)
    zero = jnp.zeros(5)
    assert float(coupling.slip_speed((u0, zero, zero), faces)) == pytest.approx(0.5, rel=1e-14)
    faces2 = [faces[0], (a, a * -0.1), faces[2]]             # y: |0.02 - (-0.1)| = 0.12 at most
    u1 = jnp.asarray([5.0, 0.02, -0.05, -0.1, 3.0])
    assert float(coupling.slip_speed((u0, u1, zero), faces2)) == pytest.approx(np.hypot(0.5, 0.12), rel=1e-14)
    shift = 4.0                                              # flow and stone 4 m/s faster along x
    moved = [(a, a * (us + shift)), faces[1], faces[2]]
    assert float(coupling.slip_speed((u0 + shift, zero, zero), moved)) == pytest.approx(0.5, rel=1e-12)
    # the speed of the flow itself is 4.4 m/s there
    assert float(jnp.max(jnp.abs((u0 + shift)[1:4]))) > 8 * 0.5


def test_bad_stone_input_is_refused():
    with pytest.raises(ValueError, match=r"stone 0: reaches x"):
        _scene(SPHERE, (0.005, 0.06, 0.06))
    with pytest.raises(ValueError, match=r"Coupling.subcells = 0"):
        coupling.Coupling(subcells=0)
    with pytest.raises(ValueError, match=r"Coupling.force = 'drag'"):
        coupling.Coupling(force="drag")
    with pytest.raises(ValueError, match=r"Coupling.viscous_shell = 0: the balanced force shares .* >= 1 cell"):
        coupling.Coupling(force="balanced", viscous_shell=0, return_region="shell")
    with pytest.raises(ValueError, match=r"Coupling.viscous_shell = 0.5: the exchange force shares .* >= 1 cell"):
        coupling.Coupling(force="exchange", viscous_shell=0.5)
    assert coupling.Coupling(force="volume", viscous_shell=0).viscous_shell == 0
    with pytest.raises(ValueError, match=r"Coupling.return_torque = True with force = 'volume'"):
        coupling.Coupling(force="volume", return_torque=True)
    with pytest.raises(ValueError, match=r"Coupling.return_torque = 'yes': must be True or False"):
        coupling.Coupling(force="balanced", return_torque="yes")
    with pytest.raises(ValueError, match=r"Coupling.return_region = 'shelf': must be one of \('shell', 'window'\)"):
        coupling.Coupling(force="balanced", return_region="shelf")
    tiny = shapes.from_spheres([((0.0, 0.0, 0.0), 0.001)])
    with pytest.raises(ValueError, match=r"stone 0: nominal diameter .* below the cell size"):
        _scene(tiny, (0.06, 0.06, 0.06))
    clumps = shapes.pad_shapes([SPHERE])
    dcfg = dem.DEMConfig(n_stones=1, capacity=1, lo=(0, 0, 0), hi=(0.12, 0.12, 0.12), cell=0.06, skin=0.002,
                         max_neighbors=0)
    cfg = sj.Config(shape=(24, 24, 24), boundaries=WALLS, stones=dcfg, coupling=coupling.Coupling(window=4))
    dp = dem.DEMParams(contact=ct.contact_params(), clumps=clumps, gravity=jnp.array([0.0, 0.0, -G]))
    params = sj.make_params(cfg, dx=0.005, dt=1e-3, stones=dp)
    ds = dem.init_state(dcfg, dp, rigid.init_body(np.array([[0.06, 0.06, 0.06]])))
    with pytest.raises(ValueError, match=r"Coupling.window = 4"):
        init_state(cfg, params, stones=ds)


def test_settling_velocity_gradient_in_stone_density_equals_finite_differences():
    """d v_z / d rho_s after 50 coupled steps, through the blend, the projection (its adjoint
    solve) and the fluid force: equal to a central difference within 1e-4."""
    from stonejax.fluid.pressure import MGPCG
    n, dx, dt = 16, 0.005, 1e-3
    unit = shapes.pad_shapes([SPHERE], rho_s=1.0)
    L = n * dx
    dcfg = dem.DEMConfig(n_stones=1, capacity=1, lo=(0, 0, 0), hi=(L, L, L), cell=L / 2, skin=0.002,
                         max_neighbors=0)
    cfg = sj.Config(shape=(n, n, n), boundaries=WALLS, stones=dcfg, pressure_solver=MGPCG(rtol=1e-13, max_iter=400),
                    coupling=coupling.Coupling(subcells=2, window=coupling.window_for(unit, dx)))
    z = (np.arange(n) + 0.5) * dx
    hydrostatic = np.broadcast_to(RHO * G * (L - z), (n, n, n))

    dp0 = dem.DEMParams(contact=ct.contact_params(), clumps=unit, gravity=jnp.array([0.0, 0.0, -G]))
    base = sj.make_params(cfg, dx=dx, dt=dt, rho=RHO, rho_s=2000.0, stones=dp0)
    ds = dem.init_state(dcfg, dp0, rigid.init_body(np.array([[0.0401, 0.0397, 0.0412]])))
    st0 = init_state(cfg, base, pressure=hydrostatic, stones=ds)
    step = make_step(cfg)

    def vz(rho_s):
        clumps = dataclasses.replace(unit, mass=rho_s * unit.mass, inertia=rho_s * unit.inertia)
        p = dataclasses.replace(base, rho_s=rho_s, stones=dataclasses.replace(dp0, clumps=clumps))
        s = jax.lax.scan(lambda c, _: (step(c, p), None), st0, None, length=50)[0]
        return s.stones.body.v[0, 2]

    f = jax.jit(vz)
    rho = 2000.0
    g = float(jax.jit(jax.grad(vz))(jnp.asarray(rho)))
    eps = 1e-3
    fd = (float(f(jnp.asarray(rho + eps))) - float(f(jnp.asarray(rho - eps)))) / (2 * eps)
    assert float(f(jnp.asarray(rho))) < 0
    assert g == pytest.approx(fd, rel=1e-4)


def test_neutrally_buoyant_sphere_in_shear_turns_at_half_the_shear_rate():
    """Plane Couette flow (periodic in x and y, walls at z moving at -U and +U), shear rate
    2 s^-1, particle Reynolds number gamma D^2 / nu = 1.6, channel height 4 D: after 0.5 s
    (6 viscous times D^2/nu) the sphere at mid-height turns at gamma / 2 within 5 % (measured
    0.993) and stays where it is."""
    n, dx, D, gam, nu = 32, 0.005, 0.04, 2.0, 2e-3
    H = n * dx
    U = gam * H / 2
    clumps = shapes.pad_shapes([SPHERE], rho_s=RHO)
    dcfg = dem.DEMConfig(n_stones=1, capacity=1, lo=(0, 0, 0), hi=(H, H, H), cell=H / 2, skin=0.002,
                         max_neighbors=0)
    per = ("periodic", "periodic")
    cfg = sj.Config(shape=(n, n, n), boundaries=(per, per, ("no_slip", "no_slip")), stones=dcfg,
                    coupling=coupling.Coupling(subcells=2, window=coupling.window_for(clumps, dx)))
    dp = dem.DEMParams(contact=ct.contact_params(), clumps=clumps, gravity=jnp.zeros(3))
    params = sj.make_params(cfg, dx=dx, dt=0.05 * dx ** 2 / nu, rho=RHO, mu=RHO * nu, rho_s=RHO, gravity=(0, 0, 0),
                            stones=dp, wall_velocity={"z+": (U, 0, 0), "z-": (-U, 0, 0)})
    x0 = np.array([[H / 2, H / 2, H / 2]])
    ds = dem.init_state(dcfg, dp, rigid.init_body(x0))
    st = init_state(cfg, params, velocity=lambda x, y, z: (gam * (z - H / 2), 0 * x, 0 * x), stones=ds)
    s = _run(cfg, params, st, 800)
    w = np.asarray(rigid.quat_rotate(s.stones.body.q, s.stones.body.omega)[0])
    assert int(s.errors) == 0
    assert w[1] / (gam / 2) == pytest.approx(1.0, rel=5e-2)
    assert abs(w[0]) + abs(w[2]) <= 1e-6 * gam
    assert float(jnp.max(jnp.abs(s.stones.body.x - x0))) <= 1e-3 * D


@pytest.mark.slow              # 75 s (compiling the gradient); the default run keeps the settling gradient
def test_position_gradient_in_h_after_an_impact_on_the_bed_in_water():
    """A stone dropped in water onto fixed bed spheres (contacts in DEM substeps inside the
    coupled step): d z / d h after the impact equals a central difference within 1e-4."""
    from stonejax.fluid.pressure import MGPCG
    from stonejax.stones import neighbors
    n, dx, dt = 16, 0.005, 5e-4
    L = n * dx
    stone = shapes.from_spheres([((0.0, 0.0, 0.0), 0.012)])
    clumps = shapes.pad_shapes([stone], rho_s=2650.0)
    bed_c = jnp.asarray([[0.04, 0.04, 0.0], [0.052, 0.04, 0.002], [0.046, 0.05, 0.001]])
    bed_r = jnp.asarray([0.01, 0.01, 0.01])
    dcfg = dem.DEMConfig(n_stones=1, capacity=1, lo=(0, 0, -0.02), hi=(L, L, L), cell=0.04, skin=0.002,
                         law="linear", max_neighbors=0, bed_neighbors=3, cell_capacity=4, impact_speed=1.0)
    bed = neighbors.bed_table(dcfg.grid, bed_c, bed_r)
    dp = dem.DEMParams(contact=ct.contact_params(E=1e7, h=0.3, mu=0.4, e_n=1.0), clumps=clumps,
                       gravity=jnp.array([0.0, 0.0, -G]), bed=bed)
    cfg = sj.Config(shape=(n, n, n), boundaries=WALLS, stones=dcfg, pressure_solver=MGPCG(rtol=1e-13, max_iter=400),
                    coupling=coupling.Coupling(subcells=2, window=coupling.window_for(clumps, dx)))
    # the substeps for the stiffest contact, the box's walls included (Config adds them)
    cfg = dataclasses.replace(cfg, stones=dataclasses.replace(cfg.stones, n_sub=dem.substeps_for(cfg.stones, dp, dt)))
    params = sj.make_params(cfg, dx=dx, dt=dt, rho=RHO, rho_s=2650.0, stones=dp)
    ds = dem.init_state(dcfg, dp, rigid.init_body(np.array([[0.045, 0.043, 0.0235]]), v=np.array([[0.0, 0.0, -0.3]])))
    z = (np.arange(n) + 0.5) * dx
    st0 = init_state(cfg, params, pressure=np.broadcast_to(RHO * G * (L - z), (n, n, n)), stones=ds)
    step = make_step(cfg)

    def final(h):
        c = dataclasses.replace(dp.contact, h=h)
        p = dataclasses.replace(params, stones=dataclasses.replace(dp, contact=c))
        s = jax.lax.scan(lambda c_, _: (step(c_, p), None), st0, None, length=30)[0]
        return s.stones.body.x[0], s.errors

    f = jax.jit(final)
    x, err = f(jnp.asarray(0.3))
    assert int(err) == 0
    assert float(x[2]) > 0.0205                                  # it hit the bed and stays above it
    g = float(jax.jit(jax.grad(lambda h: final(h)[0][2]))(jnp.asarray(0.3)))
    eps = 1e-5
    fd = (float(f(jnp.asarray(0.3 + eps))[0][2]) - float(f(jnp.asarray(0.3 - eps))[0][2])) / (2 * eps)
    assert abs(g) > 0
    assert g == pytest.approx(fd, rel=1e-4)


def test_light_stone_limit_sets_its_error_bit():
    """Released light spheres: the first step has no added mass (error rho_w / (2 rho_s)),
    the velocity then approaches the physical one monotonically at rho_s / rho_w = 0.5 and
    oscillates at 0.1, below the limit, where the step sets LIGHT_STONE."""
    from stonejax import errors
    from stonejax.step import make_step as mk
    out = {}
    for ratio in (0.5, 0.1):
        cfg, params, st = _scene(SPHERE, (0.06, 0.06, 0.05), rho_s=RHO * ratio, move=True, dt=5e-4)
        step = jax.jit(mk(cfg))
        vs = []
        for _ in range(10):
            st = step(st, params)
            vs.append(float(st.stones.body.v[0, 2]))
        first = -G * (ratio - 1) / (ratio + 0.5) * 5e-4
        assert vs[0] / first - 1 == pytest.approx(0.5 / ratio, rel=0.02)
        turns = int(np.sum(np.diff(np.sign(np.diff(vs))) != 0))
        out[ratio] = (turns, int(st.errors))
    assert out[0.5] == (0, 0)
    assert out[0.1][0] >= 2 and out[0.1][1] & errors.LIGHT_STONE


def test_the_fluid_walls_stop_a_stone():
    """No DEM wall is given: the Config makes the box's no-slip faces contact walls, and a
    sphere thrown at the floor bounces off it instead of leaving the water."""
    cfg, params, st = _scene(SPHERE, (0.06, 0.06, 0.0215), rho_s=2650.0, move=True, dt=5e-4)
    assert len(cfg.stones.walls) == 6
    dp = dataclasses.replace(params.stones, contact=ct.contact_params(E=1e7, h=0.2))
    params = dataclasses.replace(params, stones=dp)
    cfg = dataclasses.replace(cfg, stones=dataclasses.replace(cfg.stones, n_sub=dem.substeps_for(cfg.stones, dp, 5e-4)))
    assert len(cfg.stones.walls) == 6                                   # not doubled
    body = dataclasses.replace(st.stones.body, v=jnp.asarray([[0.0, 0.0, -0.3]]))
    st = init_state(cfg, params, pressure=st.p, stones=dem.init_state(cfg.stones, dp, body))
    step = jax.jit(make_step(cfg))
    low = 1.0
    for _ in range(40):
        st = step(st, params)
        low = min(low, float(st.stones.body.x[0, 2]))
    assert int(st.errors) == 0
    assert 0.019 < low < 0.02                         # in contact (overlap below 5 % of the radius)
    assert float(st.stones.body.v[0, 2]) > 0          # and on its way back up


def test_stone_box_must_end_at_the_fluid_walls():
    clumps = shapes.pad_shapes([SPHERE], rho_s=2650.0)
    dcfg = dem.DEMConfig(n_stones=1, capacity=1, lo=(0, 0, 0), hi=(0.12, 0.12, 0.2), cell=0.06, skin=0.002,
                         max_neighbors=0)
    cfg = sj.Config(shape=(24, 24, 24), boundaries=WALLS, stones=dcfg,
                    coupling=coupling.Coupling(window=coupling.window_for(clumps, 0.005)))
    dp = dem.DEMParams(contact=ct.contact_params(), clumps=clumps, gravity=jnp.array([0.0, 0.0, -G]))
    params = sj.make_params(cfg, dx=0.005, dt=1e-3, stones=dp)
    with pytest.raises(ValueError, match=r"DEMConfig.hi\[2\] = 0.2 m: the fluid's z\+ face \(no_slip\) is at 0.12 m"):
        init_state(cfg, params, stones=dem.init_state(dcfg, dp, rigid.init_body(np.array([[0.06, 0.06, 0.06]]))))


def test_bed_spheres_are_solid_in_the_fluid():
    """The bed's fixed spheres enter a (their union, once): its volume is that of the parts
    of the spheres inside the box, and the water does not flow through them."""
    from stonejax.stones import neighbors
    n, dx, r = 24, 0.005, 0.01
    L = n * dx
    xs = np.arange(0.015, L - 0.01, 0.025)
    bed_c = np.asarray([[x, y, 0.0] for x in xs for y in xs])              # half of each inside
    pair = np.asarray([[0.06, 0.06, 0.06], [0.072, 0.06, 0.06]])           # two that overlap
    dcfg = dem.DEMConfig(n_stones=1, capacity=1, lo=(0, 0, -0.02), hi=(L, L, L), cell=0.03, skin=0.002,
                         max_neighbors=0, bed_neighbors=4, cell_capacity=4)
    clumps = shapes.pad_shapes([shapes.from_spheres([((0.0, 0.0, 0.0), 0.008)])], rho_s=2650.0)
    centres = np.concatenate([bed_c, pair])
    bed = neighbors.bed_table(dcfg.grid, centres, np.full(len(centres), r))
    dp = dem.DEMParams(contact=ct.contact_params(), clumps=clumps, gravity=jnp.array([0.0, 0.0, -G]), bed=bed)
    per = ("periodic", "periodic")
    cfg = sj.Config(shape=(n, n, n), boundaries=(per, per, ("no_slip", "no_slip")), stones=dcfg, move_stones=False,
                    coupling=coupling.Coupling(subcells=4, window=coupling.window_for(clumps, dx)))
    params = sj.make_params(cfg, dx=dx, dt=1e-3, stones=dp)
    a_bed = np.asarray(params.bed_fraction)
    assert a_bed.min() >= 0 and a_bed.max() <= 1
    d = 0.012
    lens = np.pi * (2 * r - d) ** 2 * (d ** 2 + 4 * d * r) / (12 * d)
    exact = len(bed_c) * 2 / 3 * np.pi * r ** 3 + 2 * 4 / 3 * np.pi * r ** 3 - lens
    assert a_bed.sum() * dx ** 3 == pytest.approx(exact, rel=5e-3)
    # a stone far from the bed in a uniform stream: the bed spheres' cells stay near rest
    ds = dem.init_state(dcfg, dp, rigid.init_body(np.array([[0.03, 0.03, 0.1]])))
    st = init_state(cfg, params, velocity=lambda x, y, z: (0.1 + 0 * x, 0 * x, 0 * x), stones=ds)
    st = _run(cfg, params, st, 3)
    u_cells = 0.5 * (np.asarray(st.u[0]) + np.roll(np.asarray(st.u[0]), -1, 0))
    assert int(st.errors) == 0
    # inside, the projection's correction with rho_s leaves a little after the impulsive
    # start (measured 4.3 % of the stream); without the bed in a it would be the stream
    assert np.abs(u_cells[a_bed > 0.999]).max() < 0.1 * 0.1
    assert np.abs(u_cells[a_bed == 0]).max() > 0.05


@functools.partial(jax.jit, static_argnums=(0, 7))
def _returned(cfg, body, clumps, dx, dt, R, T, region):
    """The velocities that ``return_velocity`` hands back for the residual (R, T) and for R
    alone, for the stones at ``body``, and the face solid fractions (one program: eager, these
    take three times as long)."""
    _, windows = coupling.solid_fraction(cfg, cfg.coupling, body, clumps, dx)
    faces = coupling.face_terms(cfg, body, windows, dx)
    rho = tuple(jnp.full(cfg.face_shape(c), RHO, body.x.dtype) for c in range(3))
    return (tuple(coupling.return_velocity(cfg, body, windows, faces, res, rho, dx, dt, region=region)
                  for res in ((R, T), (R, None))), tuple(f[0] for f in faces))


@pytest.mark.parametrize("height, region", [(0.5, "window"), (0.22, "window"), (0.22, "shell")])
def test_returned_velocity_carries_the_residual_force_and_torque(height, region):
    """``return_velocity`` hands back R dt as momentum exactly and T dt as angular momentum
    about the stone's centre (to the ridge of its solve, 1e-7), for a stone in open water and
    for one whose region is cut by the box's floor (z = height x box; the floor's faces take
    nothing), where the uniform part alone has a moment about the centre. The window's
    return puts nothing on a face that holds any solid."""
    cfg, params, st = _periodic_scene(2000.0, (0.0, 0.0, 0.0))
    body = dataclasses.replace(st.stones.body, x=st.stones.body.x.at[0, 2].set(height * 16 * 0.005))
    dx, dt = float(params.dx), float(params.dt)
    R = jnp.asarray([[0.3, -0.2, 0.5]])
    T = jnp.asarray([[2e-3, 1e-3, -3e-3]])
    (du, du0), solid = _returned(cfg, body, params.stones.clumps, params.dx, params.dt, R, T, region)
    if region == "window":
        for c in range(3):
            assert float(jnp.max(jnp.abs(jnp.where(solid[c] > 0, du0[c], 0.0)))) == 0.0
            assert float(jnp.sum(solid[c] > 0)) > 0
    p = np.asarray([float(jnp.sum(du[c])) * RHO * dx ** 3 for c in range(3)])
    np.testing.assert_allclose(p, np.asarray(R[0]) * dt, rtol=1e-12)
    L = np.zeros(3)
    for c in range(3):
        x = np.stack(np.meshgrid(*[(np.arange(cfg.face_shape(c)[a]) + (0.0 if a == c else 0.5)) * dx
                                   for a in range(3)], indexing="ij"), -1) - np.asarray(body.x[0])
        L += np.cross(x, np.eye(3)[c]).reshape(-1, 3).T @ (np.asarray(du[c]).ravel() * RHO * dx ** 3)
    np.testing.assert_allclose(L, np.asarray(T[0]) * dt, rtol=1e-6)
    if height < 0.3:   # the floor's faces (z = 0) are set by their condition and take none
        assert float(jnp.max(jnp.abs(du[2][:, :, 0]))) == 0.0
    # without the torque (``Coupling.return_torque`` off) the uniform part alone: the same
    # momentum, one velocity per stone and component on the shell's faces
    p0 = np.asarray([float(jnp.sum(du0[c])) * RHO * dx ** 3 for c in range(3)])
    np.testing.assert_allclose(p0, np.asarray(R[0]) * dt, rtol=1e-12)
    assert float(jnp.max(jnp.abs(du0[0] - du[0]))) > 1e-3 * float(jnp.max(jnp.abs(du0[0])))


def _spin_budget(force, steps=30, return_torque=False):
    """A sphere spinning at 20 rad/s about y in still water (``_periodic_scene``): the change
    over ``steps`` of the water's angular momentum about its centre, of the stone's, and the
    torque still owed times dt [kg m^2/s], y components."""
    cfg, params, st = _periodic_scene(2000.0, (0.0, 0.0, 0.0), force=force, return_torque=return_torque)
    body = dataclasses.replace(st.stones.body, omega=jnp.asarray([[0.0, 20.0, 0.0]]))
    st = dataclasses.replace(st, stones=dataclasses.replace(st.stones, body=body))
    step = jax.jit(make_step(cfg))
    dx = float(params.dx)

    def water(s):
        x0, a, total = np.asarray(s.stones.body.x[0]), np.asarray(s.a), 0.0
        for c in (0, 2):                                   # L_y = z u - x w
            a_f = 0.5 * (a + np.roll(a, 1, c))
            if c == 2:
                a_f = np.concatenate([a_f, a_f[:, :, :1]], axis=2)
            pos = (np.arange(cfg.face_shape(c)[2 - c]) + (0.0 if c == 2 else 0.5)) * dx - x0[2 - c]
            arm = pos[None, None, :] if c == 0 else -pos[:, None, None]
            total += float(np.sum(arm * (1 - a_f) * np.asarray(s.u[c]))) * RHO * dx ** 3
        return total

    inertia = float(params.stones.clumps.inertia[0, 1])      # principal moments: a sphere's are equal
    w0 = float(st.stones.body.omega[0, 1])
    for _ in range(steps):
        st = step(st, params)
    assert int(st.errors) == 0
    owed = 0.0 if st.force_return is None else float(st.force_return[1][0, 1]) * float(params.dt)
    return water(st), inertia * (float(st.stones.body.omega[0, 1]) - w0), owed


@pytest.mark.slow              # a minute: two programs to compile
def test_balanced_force_returns_the_angular_momentum_the_volume_torque_misses():
    """With the volume torque the water near a spinning sphere gains many times the angular
    momentum the sphere loses (the merge (5) spins the diffuse surface); the balanced force with
    ``Coupling.return_torque`` returns the difference, and water plus stone plus the torque owed
    change by under a tenth of what the volume force creates (the walls' pressure and the grid
    keep some: with the exchange force, which conserves by construction, about 1e-6 of 2.3e-5
    exchanged)."""
    water_v, stone_v, _ = _spin_budget("volume")
    water_b, stone_b, owed_b = _spin_budget("balanced", return_torque=True)
    created_v = water_v + stone_v
    created_b = water_b + stone_b + owed_b
    print(f"volume: water {water_v:.3e}, stone {stone_v:.3e}; balanced: water {water_b:.3e}, stone {stone_b:.3e}, "
          f"owed {owed_b:.3e}")
    assert stone_v < 0 and stone_b < 0
    assert created_v > 10 * abs(stone_v)               # the volume force's water spins up 26 times more
    assert abs(created_b) < 0.1 * created_v


def test_balanced_force_conserves_momentum_to_one_step_residual():
    """The balanced force (``Coupling(force="balanced")``): the stone gets the volume integral
    (10), and what the water lost beyond it, R, goes back to the water at the next step. So
    water plus stone plus the residual still owed, R dt, stay at their start to round-off,
    while the residual is not small (the volume force alone creates momentum, above)."""
    cfg, params, st = _periodic_scene(2000.0, (0.1, 0.03, -0.02), gravity=G, force="balanced")
    step = jax.jit(make_step(cfg))
    p0 = _momentum(params, st)
    scale = float(params.stones.clumps.mass[0]) * 0.1
    dt = float(params.dt)
    worst, owed = 0.0, 0.0
    v_old = np.asarray(st.stones.body.v[0])
    for _ in range(40):
        new = step(st, params)
        held = new.fluid_force[0][0]
        # the stone's momentum changes by the volume force (there is no gravity along x, y)
        dv = (np.asarray(new.stones.body.v[0]) - v_old) * float(params.stones.clumps.mass[0])
        np.testing.assert_allclose(dv[:2], np.asarray(held)[:2] * dt, rtol=1e-9, atol=1e-14)
        st, v_old = new, np.asarray(new.stones.body.v[0])
        total = _momentum(params, st) + np.asarray(st.force_return[0][0, :2]) * dt
        worst = max(worst, float(np.max(np.abs(total - p0))) / scale)
        owed = max(owed, float(np.max(np.abs(st.force_return[0][0, :2]))) * dt / scale)
    assert int(st.errors) == 0
    assert worst < 1e-12
    assert owed > 1e-3
