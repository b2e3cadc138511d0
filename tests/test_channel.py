"""The channel reach and the statistics of stone motion: the Manning depth against its
closed form, the scene's water and bed, saltation counting, lateral spread, the moving
viewer, and bad input."""
import math

import numpy as np
import pytest

from stonejax import stats
from stonejax.fluid.les import KARMAN
from stonejax.scenes import channel
from stonejax.scenes.channel import channel_reach, column_pressure, log_law_depth, manning_depth, spin_up


def test_manning_depth_against_the_wide_channel_closed_form():
    q, slope, ks = 0.5, 0.05, 0.04
    n = ks ** (1 / 6) / 21.1
    assert math.isclose(manning_depth(q, slope, ks), (q * n / math.sqrt(slope)) ** 0.6, rel_tol=1e-9)
    # a finite width has a smaller hydraulic radius: deeper for the same discharge
    assert manning_depth(q, slope, ks, width=1.0) > manning_depth(q, slope, ks)
    with pytest.raises(ValueError, match="q = -1"):
        manning_depth(-1, slope, ks)


def test_reach_carries_the_discharge_at_the_manning_depth():
    r = channel_reach(length=0.4, width=0.2)
    dx = float(r.params.dx)
    f = np.asarray(r.state.f)
    water = f.sum(axis=2).mean() * dx - r.bed_top          # the liquid column above the bed's base
    assert abs(water - r.depth) <= 0.5 * dx
    u = np.asarray(r.state.u[0])
    q = (u * f).sum(axis=2).mean() * dx                    # x faces and cells coincide (periodic x)
    assert abs(q / r.info["q"] - 1) < 1e-9                 # the start carries q exactly
    assert np.all(u[np.asarray(r.params.bed_fraction) >= 1.0] == 0.0)    # at rest inside the bed
    bed = np.asarray(r.params.bed_fraction)
    assert bed[:, :, 0].mean() > 0.5 and bed[:, :, -1].max() == 0.0
    with pytest.raises(ValueError, match="slope = 1.5"):
        channel_reach(length=0.4, slope=1.5)
    with pytest.raises(ValueError, match="discharge = -0.5"):
        channel_reach(length=0.4, discharge=-0.5)


def test_log_law_depth_carries_its_discharge():
    q, slope, ks = 0.5, 0.05, 0.04
    h = log_law_depth(q, slope, ks)
    u_star = math.sqrt(9.81 * h * math.sin(math.atan(slope)))
    assert math.isclose(u_star / KARMAN * h * (math.log(30 * h / ks) - 1), q, rel_tol=1e-9)
    # Keulegan's mean velocity 5.75 log10(11 h / k_s) u* (kappa 0.40) within 3 %
    assert math.isclose(q / h, 5.75 * math.log10(11.0 * h / ks) * u_star, rel_tol=0.03)
    assert log_law_depth(q, slope, 2 * ks) > h
    with pytest.raises(ValueError, match="k_s = 0"):
        log_law_depth(q, slope, 0.0)


def test_the_log_bed_law_lays_a_flat_bed_at_the_spheres_level_under_the_law():
    """``bed_law="log"``: the water's bed is flat at the mean solid level of the spheres (the
    stones still meet the spheres), its first free faces carry the law at their height over
    that level, the depth is the log law's for q over it, and the eddy viscosity takes the
    mixing length."""
    dx = 0.02
    r = channel_reach(length=0.4, width=0.2, dx=dx, bed_law="log")
    res = channel_reach(length=0.4, width=0.2, dx=dx)
    level = r.info["bed_level"]
    spheres = np.minimum(np.asarray(res.params.bed_fraction), 1.0).sum(axis=2).mean() * dx
    assert abs(level - spheres) < 1e-9 and 0.0 < level < r.bed_top
    bed = np.asarray(r.params.bed_fraction)
    np.testing.assert_allclose(bed.sum(axis=2) * dx, level, rtol=1e-6)
    assert np.all(bed == bed[:1, :1])                       # every column the same
    k1 = int(np.ceil(level / dx))                           # the first cell (and x face) clear of it
    for c in range(2):
        z1 = np.asarray(r.params.bed_wall[c])
        np.testing.assert_allclose(z1[..., k1], (k1 + 0.5) * dx - level, rtol=1e-5)
        assert np.all(np.delete(z1, k1, axis=-1) == 0)
    assert float(r.params.bed_roughness) == pytest.approx(r.info["k_s"])
    assert r.depth == pytest.approx(log_law_depth(0.5, 0.05, r.info["k_s"]) - (r.bed_top - level))
    assert r.config.mixing_length and not res.config.mixing_length
    np.testing.assert_array_equal(np.asarray(r.params.stones.bed.centres), np.asarray(res.params.stones.bed.centres))
    with pytest.raises(ValueError, match=r"bed_law = 'wall': must be one of \['resolved', 'log'\]"):
        channel_reach(length=0.4, bed_law="wall")
    with pytest.raises(ValueError, match=r"bed_roughness = 0.05: only with bed_law = 'log'"):
        channel_reach(length=0.4, bed_roughness=0.05)


def test_reach_takes_a_given_depth_and_spins_up_its_water_without_the_stones(monkeypatch):
    """``depth`` replaces the Manning depth (the start still carries q); ``spin_up`` runs the
    water with the stones masked out, so where they stand leaves no trace in it, and puts the
    stones back where they started; its chunks report progress and end bitwise where one
    chunk does."""
    r = channel_reach(length=0.4, width=0.2, dx=0.04, depth=0.15, release_x=0.1)
    dx = float(r.params.dx)
    f = np.asarray(r.state.f)
    assert r.depth == 0.15 and abs(f.sum(axis=2).mean() * dx - r.bed_top - 0.15) <= 0.5 * dx
    q = (np.asarray(r.state.u[0]) * f).sum(axis=2).mean() * dx
    assert abs(q / r.info["q"] - 1) < 1e-9
    other = channel_reach(length=0.4, width=0.2, dx=0.04, depth=0.15, release_x=0.3)
    a, b = spin_up(r, 6 * r.dt), spin_up(other, 6 * r.dt)
    assert float(a.state.t) == float(r.state.t) and int(a.state.step) == int(r.state.step)   # the clock restarts
    for c in range(3):
        np.testing.assert_array_equal(np.asarray(a.state.u[c]), np.asarray(b.state.u[c]))
    assert float(np.max(np.abs(np.asarray(a.state.u[0]) - np.asarray(r.state.u[0])))) > 1e-3
    np.testing.assert_array_equal(np.asarray(a.state.stones.body.x), np.asarray(r.state.stones.body.x))
    np.testing.assert_array_equal(np.asarray(a.state.a), np.asarray(r.state.a))
    calls = []
    monkeypatch.setattr(channel, "SPIN_CHUNK", 4)
    chunked = spin_up(r, 6 * r.dt, progress=lambda *c: calls.append(c))
    assert [c[:2] for c in calls] == [(0, 6), (4, 6), (6, 6)] and calls[-1][2] == pytest.approx(6 * r.dt, rel=1e-12)
    for c in range(3):
        np.testing.assert_array_equal(np.asarray(chunked.state.u[c]), np.asarray(a.state.u[c]))
    with pytest.raises(ValueError, match=r"channel_reach: depth = -0.1: must be None \(the Manning depth\)"):
        channel_reach(length=0.4, depth=-0.1)
    with pytest.raises(ValueError, match=r"spin_up: seconds = 0: must be a number > 0"):
        spin_up(r, 0)


def test_saltations_count_flights_that_end_on_the_bed():
    c = np.array([0, 0, 1, 1, 0, 0, 0, 1, 0, 1, 1, 0, 0, 0, 1, 0, 0], bool)
    # the fall from the release is not a saltation, a one-record flight is below min_flight,
    # the flight still under way at the end does not count
    assert stats.saltations(c).tolist() == [2]
    assert stats.saltations(c, min_flight=1).tolist() == [3]
    assert stats.saltations(np.stack([c, np.ones_like(c)], axis=1)).tolist() == [2, 0]
    # the apex of a flight over its two bounding contacts: a hop 5 mm up, one 1 mm up
    z = np.full(c.shape, 0.03)
    z[4:7] = 0.03 + np.array([0.003, 0.005, 0.002])
    z[11:14] = 0.03 + np.array([0.001, 0.0005, 0.0])
    assert [f[:2] for f in stats.flights(c)[0]] == [(4, 6), (11, 13)]
    assert np.allclose([f[2] for f in stats.flights(c, z)[0]], [0.005, 0.001])
    assert stats.saltations(c, z=z, min_height=0.003).tolist() == [1]
    assert stats.saltations(c, z=z, min_height=0.0051).tolist() == [0]
    with pytest.raises(ValueError, match="min_height = 0.003 needs the centre heights z"):
        stats.saltations(c, min_height=0.003)


def test_lateral_spread_and_the_moving_viewer():
    t = np.linspace(0.0, 1.0, 11)
    x = np.stack([2.0 * t, 0.1 + 0.01 * np.sin(7 * t), 0 * t], axis=-1)[:, None, :]
    assert np.allclose(stats.lateral_spread(x), np.std(0.01 * np.sin(7 * t)))
    rel = stats.relative_to_viewer(t, x, 2.0)
    assert np.allclose(rel[..., 0], 0.0) and np.array_equal(rel[..., 1:], x[..., 1:])


@pytest.mark.slow              # two 3 m channels of 150 steps: 40-90 s
def test_open_top_lets_the_air_in_where_a_lid_drives_a_return_jet():
    """Water entering at x = 0 drags the air over it downstream. Under a lid the air must come
    back upstream over the water: a jet against the flow. An open top (the atmosphere) lets
    air in instead, and the projection closes the volume over all open faces (continuity (1)):
    what enters upstream and through the top leaves downstream. Measured: the air's fastest
    upstream speed 0.75 m/s under the lid, 0.013 m/s under the open top, the water 2.76 m/s."""
    from stonejax.rollout import rollout
    from stonejax.step import make_step

    back = {}
    for top in ("lid", "open"):
        r = channel_reach(length=3.0, width=0.16, dx=0.04, open_ends=True, top=top, release_x=0.5)
        s = rollout(make_step(r.config), r.state, r.params, 150, chunk=150)
        u, w, f = (np.asarray(a) for a in (s.u[0], s.u[2], s.f))
        fx = np.concatenate([f[:1], 0.5 * (f[1:] + f[:-1]), f[-1:]], axis=0)   # f on the x faces
        back[top] = -u[fx < 0.01].min()             # the air's fastest upstream speed [m/s]
        print(f"top {top}: air upstream at {back[top]:.3f} m/s, water at {u[fx > 0.99].max():.3f} m/s downstream")
        if top == "lid":
            assert np.all(w[..., -1] == 0.0)
        else:
            assert w[..., -1].min() < -0.1          # air drawn in at the top
        net = (u[-1].sum() - u[0].sum() + w[..., -1].sum()) * 0.04 ** 2
        assert abs(net) < 1e-6 * float(r.info["q"]) * 0.16      # the pressure solve's rtol
        water = float(s.f.sum() / r.state.f.sum())
        assert abs(water - 1) < 0.01 and int(s.errors) == 0
    u_mean = float(r.info["u_mean"])
    assert back["lid"] > 0.2 * u_mean > 10 * back["open"]


def test_open_outlet_takes_the_water_s_own_level_and_lets_a_hump_out():
    """The outflow face (zero-gradient velocity, the projection's correction zero on it)
    imposes no level on a supercritical stream (Froude number 2.5). The water enters at
    its log-law depth and settles at the model's own depth, a few mm higher than the
    start's; the outlet takes that level instead of holding the start's: the pressure in
    its last cells rises with it and stays the hydrostatic pressure of their own water
    column. A hump 0.02 m high laid over the channel's last quarter then leaves through the
    outlet without sending anything upstream. Measured at 0.03 m cells (water only, 2.4 m),
    after 2 s: the outlet's depth 4.3 mm above the start's and 0.3 mm from the depth 0.3 m
    upstream; its bottom pressure 43.4 Pa above the start's (rho g times the rise: 42.2 Pa),
    within 0.2 % of its column's hydrostatic one; the hump's excess at the outlet 1.6 mm
    after 0.5 s and 1.0 mm after 0.6 s, 0.25 mm at most upstream of it."""
    import dataclasses

    import jax.numpy as jnp

    from stonejax.rollout import rollout
    from stonejax.step import make_step

    r = channel_reach(length=2.4, width=0.09, dx=0.03, diameters=(0.04,), open_ends=True, top="open", bed_law="log",
                      air=1.5, dtype=jnp.float32)
    dx, level = float(r.params.dx), r.info["bed_level"]
    nx, _, nz = r.config.shape
    g_z = -float(r.params.gravity[2])

    def depth(s):
        return np.asarray(s.f).mean(axis=1).sum(axis=1) * dx - level

    def hydrostatic(f):                               # of the columns of f, along the last axis
        return column_pressure(float(r.params.rho_l) * f + float(r.params.rho_g) * (1 - f), g_z, dx)

    # the start's pressure: the hydrostatic one of its own water (the scene's steps at the cells'
    # centres), so that a rise of the pressure at the outlet is a rise of its water
    r = dataclasses.replace(r, state=dataclasses.replace(
        r.state, p=jnp.asarray(hydrostatic(np.asarray(r.state.f)), r.state.p.dtype)))
    start = depth(r.state)[-1]
    s = spin_up(r, 2.0).state
    d = depth(s)
    i_up = 3 * nx // 4
    print(f"\ndepth at the start {start:.4f} m; after 2 s at x = 0.6, 1.2, 1.8, 2.1, 2.4 m: "
          + ", ".join(f"{d[i]:.4f}" for i in (nx // 4, nx // 2, i_up, nx - 11, nx - 1)))
    assert d[-1] - start > 0.003                      # the stream chose another level at the outlet
    assert abs(d[-1] - d[-11]) < 0.0005               # the one it has 0.3 m upstream
    p, hydro = np.asarray(s.p)[-1], hydrostatic(np.asarray(s.f)[-1])    # the last cells: y, z
    err = np.abs(p - hydro).max() / hydro.max()
    rise, weight = float((p - np.asarray(r.state.p)[-1])[:, 0].mean()), float(r.params.rho_l) * g_z * (d[-1] - start)
    print(f"outlet pressure against its column's hydrostatic: {err:.4f} of the bed value; its bottom's rise "
          f"since the start {rise:.1f} Pa, rho g times its depth's rise {weight:.1f} Pa")
    # measured 43.4 against 42.2 Pa (2.8 %); the depth's rise is 4.3 mm, of which 0.1 mm is 2 %
    assert err < 0.005 and abs(rise / weight - 1) < 0.1

    # the hump: 0.02 m more water over the last quarter, moving with the surface water
    zc = (np.arange(nz) + 0.5) * dx
    f, u = np.array(s.f), np.array(s.u[0])
    for i in range(i_up, nx):
        eta = level + d[i]
        f[i] = np.maximum(f[i], np.clip((eta + 0.02 - (zc - dx / 2)) / dx, 0.0, 1.0))
        k = int(eta // dx)
        u[i, :, k + 1:k + 3] = u[i, :, k - 1:k]
    hump = dataclasses.replace(s, f=jnp.asarray(f, s.f.dtype), u=(jnp.asarray(u, s.u[0].dtype),) + s.u[1:])
    clumps = r.params.stones.clumps
    water = dataclasses.replace(r.params, stones=dataclasses.replace(
        r.params.stones, clumps=dataclasses.replace(clumps, mask=jnp.zeros_like(clumps.mask))))
    excess = []
    rollout(make_step(r.config), hump, water, round(0.6 / r.dt), chunk=round(0.05 / r.dt),
            callback=lambda w: excess.append(depth(w) - d))
    outlet, upstream = excess[-1][-1], max(float(e[i_up - 5]) for e in excess)
    print(f"the hump's excess at the outlet after 0.6 s {outlet * 1e3:.2f} mm; upstream at most {upstream * 1e3:.2f} mm")
    assert outlet < 0.1 * 0.02 and upstream < 0.001


def test_channel_top_must_be_lid_or_open():
    with pytest.raises(ValueError, match="top = 'roof'"):
        channel_reach(length=0.4, top="roof")


@pytest.mark.slow              # a 2 m fed channel with 18-cell windows, 100 steps: about 2 minutes
def test_fed_channel_at_the_paper_s_feed_rate_keeps_its_water_at_the_stream_s_speed():
    """The paper's feed rate per unit width (90 kg/s per metre: 27 kg/s into 0.3 m) at 0.02 m
    cells, fed over the channel's first metre between chunks of 10 steps, as ``stonejax run``
    does (``Feed.apply_coupled``): over 100 steps at the scene's time step no error bit is
    set and the water stays below 1.25 times its fastest at the start (the 1/7-power profile's
    2.44 m/s at the surface). With the faults fixed
    in ``Feed.apply_coupled``, ``coupling.exchange_force`` and the window of
    ``channel.fed_channel`` (the window sized from the masked stones, the covered water given
    to every window that held it, the solid fraction not refreshed after a feed), this run's
    water reached 4.3 m/s by step 20 and 6.0 m/s with the CFL bit by step 100; with them,
    2.56 m/s and no bit (13 stones fed)."""
    import jax.numpy as jnp

    from stonejax.rollout import rollout
    from stonejax.scenes import files
    from stonejax.step import make_step
    overrides = ("channel.length=2.0", "channel.dx=0.02", "channel.width=0.3", "feed.mass=27.0", "feed.time=1.0",
                 "feed.x_max=1.0")
    cfg, params, state, run = files.load("stone_cloud", dtype=jnp.float32, overrides=overrides)
    feed = run["feed"]
    step = make_step(cfg)
    start = max(float(jnp.max(jnp.abs(c))) for c in state.u)
    fastest = 0.0
    for _ in range(10):
        params, state = feed.apply_coupled(cfg, params, state, float(state.t))
        state = rollout(step, state, params, 10, chunk=10)       # raises on any error bit
        fastest = max(fastest, max(float(jnp.max(jnp.abs(c))) for c in state.u))
    fed = int(np.sum(~np.isnan(feed.fed_at)))
    print(f"\n{fed} stones fed by t = {float(state.t):.3f} s; the water's largest speed {fastest:.2f} m/s "
          f"(at the start {start:.2f} m/s); error bits {int(state.errors)}")
    assert fed >= 10
    assert int(state.errors) == 0
    assert fastest < 1.25 * start                   # measured 1.05 times; 1.76 with the faults above
