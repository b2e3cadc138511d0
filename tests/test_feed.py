"""Feeding stones at a mass rate from a grain-size table, never overlapping anything at
insertion, and retiring them at the outlet; masked stones are invisible to contacts and water."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stonejax.stones import contact as ct
from stonejax.stones import dem, rigid
from stonejax.stones.feed import feed_schedule, stones_from_distribution

TABLE = [(0.03, 0.5), (0.05, 0.5)]


def _overlaps(params, state, active, new):
    """Largest overlap [m] of a sphere of a ``new`` stone with a sphere of another active
    stone or with a wall (the config's walls: floor, sides, upstream end)."""
    c = params.clumps
    x = np.asarray(dem.sphere_positions(state.body, c.centres))
    r = np.asarray(c.radii)
    m = np.asarray(c.mask) & active[:, None]
    pts, rad, who = x[m], r[m], np.nonzero(m)[0]
    mine = new[who]
    d = np.linalg.norm(pts[mine][:, None] - pts[None], axis=-1)
    ov = rad[mine][:, None] + rad[None] - d
    ov[who[mine][:, None] == who[None]] = -np.inf
    walls = np.array([pts[mine, 2], pts[mine, 1], 0.3 - pts[mine, 1], pts[mine, 0]]) - rad[mine]
    return max(float(ov.max()), float(-walls.min()))


def test_distribution_mass_within_one_stone_and_bad_tables():
    d, names = stones_from_distribution(TABLE, 20.0, shapes=("compact", "sphere"), seed=1)
    mass = 2650 * np.pi / 6 * d ** 3
    assert abs(mass.sum() - 20.0) <= mass.max()
    assert set(names) == {"compact", "sphere"}
    for dk in (0.03, 0.05):                   # each class its share, within the largest stone's mass
        assert abs(mass[d == dk].sum() - 10.0) <= mass.max()
    with pytest.raises(ValueError, match="sum to 0.9"):
        stones_from_distribution([(0.03, 0.4), (0.05, 0.5)], 20.0)
    with pytest.raises(ValueError, match="capacity = 10"):
        stones_from_distribution(TABLE, 20.0, capacity=10)
    with pytest.raises(ValueError, match="diameters must be > 0"):
        stones_from_distribution([(-0.03, 1.0)], 20.0)


def _fed_box():
    """1.2 kg of stones fed at 10 kg/s into a box with an outlet at x = 0.3 m: the clumps, a
    fresh feed, the config, the params with every stone hidden, the first state, a jitted
    advance of 50 substeps and its duration [s]."""
    d, names = stones_from_distribution(TABLE, 1.2, shapes=("compact", "sphere"), seed=0)
    clumps, feed = feed_schedule(d, names, rate=10.0, region=((0.04, 0.2), (0.04, 0.26), (0.22, 0.34)),
                                 velocity=(1.5, 0.0, 0.0), outlet_x=0.3, seed=0)
    r_max = float(np.max(np.asarray(clumps.radii)))
    cfg = dem.DEMConfig(n_stones=len(d), capacity=clumps.capacity, lo=(0.0, 0.0, 0.0), hi=(0.6, 0.3, 0.4),
                        cell=2.2 * r_max, skin=0.002, max_neighbors=32, cell_capacity=48,
                        walls=tuple(dem.Wall(nrm, off) for nrm, off in (((0, 0, 1), 0.0), ((0, 1, 0), 0.0),
                                                                      ((0, -1, 0), -0.3), ((1, 0, 0), 0.0))))
    p_full = dem.DEMParams(contact=ct.contact_params(E=1e6, h=0.3, mu=0.3), clumps=clumps,
                           gravity=jnp.asarray([0.0, 0.0, -9.81]))
    dt = 0.1 * float(dem.critical_time_step(cfg, p_full))          # one substep: DEMConfig.dt_fraction
    cfg = dataclasses.replace(cfg, n_sub=50)
    params = dataclasses.replace(p_full, clumps=feed.hidden(clumps))
    state = dem.init_state(cfg, params, rigid.init_body(feed.x, q=feed.q))
    advance = jax.jit(lambda s, p: dem.make_dem_step(cfg)(s, p, 50 * dt))     # 50 substeps of dt
    return clumps, feed, cfg, params, state, advance, 50 * dt


def test_fed_mass_follows_the_rate_without_overlaps_and_stones_retire_at_the_outlet():
    clumps, feed, cfg, params, state, advance, dt = _fed_box()
    n = np.asarray(clumps.mass).shape[0]
    t, active = 0.0, np.zeros(n, bool)
    masses = np.asarray(clumps.mass)
    while t < 0.25:
        before = ~np.isnan(feed.fed_at)
        params, state = feed.apply(cfg, params, state, t)
        new = ~np.isnan(feed.fed_at) & ~before
        active = ~np.isnan(feed.fed_at) & np.isnan(feed.retired_at)
        if new.any():
            assert _overlaps(params, state, active, new) <= 0.0, "a stone was fed onto another"
        # the fed mass never runs ahead of the rate, and lags it by at most the stones kept waiting
        assert feed.fed_mass(clumps) <= 10.0 * t + masses.max() + 1e-12
        state = advance(state, params)
        t += dt
    assert int(state.errors) == 0
    assert feed.fed_mass(clumps) == pytest.approx(1.2, abs=masses.max())
    assert np.isnan(feed.fed_at).sum() == 0                       # every stone went in
    assert (~np.isnan(feed.retired_at)).sum() >= 1                # and some have left
    gone = ~np.isnan(feed.retired_at)
    assert not np.asarray(params.clumps.mask)[gone].any()        # retired: masked out


def test_a_feed_restored_from_its_record_goes_on_bitwise():
    """The feed's host record (``Feed.record``, stored in a snapshot) taken mid-run and restored
    into a fresh feed of the same schedule: the stones in play come back unmasked, and the run
    from there (more stones fed, sites redrawn, some retired) is bitwise the uninterrupted one."""
    clumps, feed, cfg, params, state, advance, dt = _fed_box()

    def run(feed, params, state, k0, k1):
        for k in range(k0, k1):
            params, state = feed.apply(cfg, params, state, k * dt)
            state = advance(state, params)
        return params, state

    half = round(0.08 / dt)
    params, state = run(feed, params, state, 0, half)
    record, mid = feed.record(), state
    assert 0 < np.sum(~np.isnan(feed.fed_at)) < len(feed.fed_at)   # stones left to feed
    p1, s1 = run(feed, params, state, half, 2 * half)
    _, fresh, _, p0, _, _, _ = _fed_box()          # a fresh feed and params of the same schedule
    p2 = dataclasses.replace(p0, clumps=fresh.restore(record, p0.clumps))
    assert np.array_equal(np.asarray(p2.clumps.mask), np.asarray(params.clumps.mask))
    p2, s2 = run(fresh, p2, mid, half, 2 * half)
    assert (~np.isnan(feed.retired_at)).any() and fresh.record() == feed.record()
    for a, b in zip(jax.tree_util.tree_leaves(s1), jax.tree_util.tree_leaves(s2)):
        assert np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)
    assert np.array_equal(np.asarray(p1.clumps.mask), np.asarray(p2.clumps.mask))


def test_a_stone_out_of_play_is_invisible_to_the_water():
    """The solid fraction of a fully masked stone is zero everywhere, and the other stones'
    fraction is unchanged by it."""
    from stonejax import coupling
    from stonejax.config import Config
    from stonejax.stones import library, pad_shapes

    clumps = pad_shapes([library(0.03)["compact"], library(0.03)["sphere"]])
    dx = 0.005
    dcfg = dem.DEMConfig(n_stones=2, capacity=clumps.capacity, lo=(0.0, 0.0, 0.0), hi=(0.1, 0.1, 0.1), cell=0.05,
                         skin=0.001, max_neighbors=4)
    wall = ("no_slip", "no_slip")
    cfg = Config(shape=(20, 20, 20), boundaries=(wall, wall, wall), stones=dcfg,
                 coupling=coupling.Coupling(window=coupling.window_for(clumps, dx)))
    body = rigid.init_body(np.array([[0.03, 0.05, 0.05], [0.07, 0.05, 0.05]]))
    a_both, _ = coupling.solid_fraction(cfg, cfg.coupling, body, clumps, dx)
    hidden = dataclasses.replace(clumps, mask=clumps.mask.at[0].set(False))
    a_one, windows = coupling.solid_fraction(cfg, cfg.coupling, body, hidden, dx)
    assert float(jnp.max(jnp.abs(windows[0].cells[0]))) == 0.0
    V = float(clumps.volume[1])
    assert float(jnp.sum(a_one)) * dx ** 3 == pytest.approx(V, rel=1e-12)
    assert float(jnp.sum(a_both)) * dx ** 3 == pytest.approx(V + float(clumps.volume[0]), rel=1e-12)


def test_host_sphere_positions_equal_the_rigid_body_rotation():
    """The feed's numpy sphere positions (its overlap checks) equal ``rigid.quat_rotate``."""
    import jax.numpy as jnp

    from stonejax.stones.feed import _sphere_positions
    from stonejax.stones.rigid import quat_rotate
    rng = np.random.default_rng(0)
    q = rng.normal(size=(5, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    c, x = rng.normal(size=(5, 9, 3)), rng.normal(size=(5, 3))
    ref = np.asarray(quat_rotate(jnp.asarray(np.broadcast_to(q[:, None], (5, 9, 4))), jnp.asarray(c))) + x[:, None]
    np.testing.assert_allclose(_sphere_positions(q, x, c), ref, rtol=0, atol=1e-14)


def _fed_water(force, U=0.5, n=16, dx=0.005, dt=2e-3):
    """A 30 mm sphere waiting (masked) in water moving uniformly at U along x, periodic in x
    and y between free-slip walls in z, no gravity; its feed puts it in play at the box's
    centre moving at U. Returns (config, params, state, feed)."""
    import stonejax as sj
    from stonejax import coupling
    from stonejax.state import init_state
    L = n * dx
    clumps, feed = feed_schedule([0.03], ["sphere"], rate=1.0, region=((L / 2, L / 2),) * 3, velocity=(U, 0.0, 0.0))
    dcfg = dem.DEMConfig(n_stones=1, capacity=clumps.capacity, lo=(0, 0, 0), hi=(L, L, L), cell=L / 2, skin=0.002,
                         max_neighbors=0)
    per, fs = ("periodic",) * 2, ("free_slip",) * 2
    cfg = sj.Config(shape=(n, n, n), boundaries=(per, per, fs), stones=dcfg,
                    coupling=coupling.Coupling(subcells=2, force=force, window=coupling.window_for(clumps, dx)))
    dp = dem.DEMParams(contact=ct.contact_params(), clumps=feed.hidden(clumps), gravity=jnp.zeros(3))
    params = sj.make_params(cfg, dx=dx, dt=dt, rho=1000.0, mu=1e-3, rho_s=2650.0, gravity=(0.0, 0.0, 0.0), stones=dp)
    ds = dem.init_state(dcfg, dp, rigid.init_body(feed.x, q=feed.q))
    state = init_state(cfg, params, velocity=lambda x, y, z: (U + 0 * x, 0 * y, 0 * z), stones=ds)
    return cfg, params, state, feed


@pytest.mark.parametrize("force", ["exchange", "balanced"])
def test_a_stone_fed_into_water_at_its_velocity_feels_no_force(force):
    """A sphere fed at U into water moving uniformly at U feels nothing: ``Feed.apply_coupled``
    makes the state's solid fraction that of the stones in play, so the exchange force's
    covered water (a^n - a^{n-1}) is the stone's motion alone, and drops what the balanced
    force owed the water for it. Fed in the stones' state alone (``Feed.apply``), the first
    step took the water inside the stone for water it covered in one step: rho V U / dt on
    the stone, which the balanced force then handed back to the water around it (the jets of
    the fed channel, ``Feed.apply_coupled``)."""
    from stonejax.step import make_step
    U, rho, dt = 0.5, 1000.0, 2e-3
    cfg, params, state, feed = _fed_water(force, U=U, dt=dt)
    V = float(params.stones.clumps.volume[0])
    scale = rho * V * U / dt                         # [N], 3.5 N here
    step = jax.jit(make_step(cfg))
    assert float(jnp.sum(state.a)) == 0.0
    if force == "balanced":                          # left over from before, for a stone that comes
        state = dataclasses.replace(state, force_return=tuple(jnp.ones_like(r) for r in state.force_return))
    p, s = feed.apply_coupled(cfg, params, state, 0.0)
    assert float(jnp.sum(s.a)) * float(params.dx) ** 3 == pytest.approx(V, rel=1e-12)
    if force == "balanced":
        assert float(jnp.max(jnp.abs(s.force_return[0]))) == 0.0
    for _ in range(3):
        s = step(s, p)
        exchange = s.fluid_force[0][0] + (s.force_return[0][0] if force == "balanced" else 0.0)
        assert float(jnp.max(jnp.abs(exchange))) < 1e-9 * scale
    assert float(jnp.max(jnp.abs(s.u[0] - U))) < 1e-9 * U
    # the stones' state fed alone: the water inside the stone counts as covered at once
    cfg, params, state, feed = _fed_water(force, U=U, dt=dt)
    dp, ds = feed.apply(cfg.stones, params.stones, state.stones, 0.0)
    s = step(dataclasses.replace(state, stones=ds), dataclasses.replace(params, stones=dp))
    exchange = s.fluid_force[0][0] + (s.force_return[0][0] if force == "balanced" else 0.0)
    assert float(exchange[0]) == pytest.approx(scale, rel=0.05)


def test_fed_channel_window_holds_its_largest_stone():
    """The fed channel's stones start masked out, and the window is sized from the stones it
    will feed, not the masked ones (which hold no sphere: a window of 5 cells, the margins
    alone, against the 11 that the two 105 mm stones here need at 0.03 m cells, and the 18 of
    the channel's 105 mm blades at 0.02 m); a window, or a window group, too small for the
    stones being fed is refused before any step, and the refusal feeds nothing."""
    from stonejax import coupling
    from stonejax.scenes import files
    overrides = ("channel.length=1.5", "channel.dx=0.03", "channel.width=0.3", "feed.mass=3.0", "feed.time=0.1",
                 "feed.x_max=0.6", "feed.grain_sizes=[[0.105, 1.0]]")
    cfg, params, state, run = files.load("stone_cloud", dtype=jnp.float32, overrides=overrides)
    feed, clumps = run["feed"], params.stones.clumps
    every = dataclasses.replace(clumps, mask=jnp.asarray(feed.masks))
    assert coupling.window_for(clumps, 0.03) == 5                          # all masked at the start
    assert cfg.coupling.window == coupling.window_for(every, 0.03) == 11
    small = dataclasses.replace(cfg, coupling=dataclasses.replace(cfg.coupling, window=5, window_groups=()))
    with pytest.raises(ValueError, match=r"^the stones fed by t = 0 s: Coupling.window = 5: the largest stone needs a "
                                         r"window of at least 10 cells at dx = 0.03 m"):     # the first stone's
        feed.apply_coupled(small, params, state, 0.0)
    assert np.isnan(feed.fed_at).all() and feed.delayed == 0           # the refusal fed nothing
    grouped = dataclasses.replace(cfg, coupling=dataclasses.replace(cfg.coupling, window=9, window_groups=((2, 9),)))
    with pytest.raises(ValueError, match=r"^the stones fed by t = 0 s: Coupling.window_groups = \(\(2, 9\),\): stone "
                                         r"\d needs a window of 10 cells at dx = 0.03 m and its group's is 9"):
        feed.apply_coupled(grouped, params, state, 0.0)
