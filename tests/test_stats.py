"""The cloud statistics (``stats.sample``, ``profiles``, ``force_balance``, ``passage``): the
profiles of a record built by hand against their definitions, the fed stones' passage at
known speeds, the contact force of a record against the DEM's own contact force, and the
cloud scene's stones: the feed's mass per area, no overlaps at the start, bad input."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stonejax import stats


def _record(n_rec=4, seed=0):
    """A record of 3 stones of diameters 45, 75, 105 mm at heights 0.05, 0.05, 0.15 m above
    a bed top at 0.04 m, with chosen velocities and forces."""
    rng = np.random.default_rng(seed)
    z = np.array([0.09, 0.09, 0.19])
    x = np.zeros((n_rec, 3, 3))
    x[..., 0] = rng.uniform(0, 2.0, (n_rec, 3)) + 2.0 * rng.integers(0, 3, (n_rec, 3))   # unwrapped
    x[..., 1] = 0.1
    x[..., 2] = z
    v = np.zeros_like(x)
    v[..., 0] = [1.0, 2.0, 3.0]
    f = np.zeros_like(x)
    f[..., 0] = [1.0, 3.0, 5.0]
    f[..., 2] = -2.0
    d = np.array([0.045, 0.075, 0.105])
    vol = np.pi / 6 * d ** 3
    return {"t": np.arange(1, n_rec + 1) * 0.01, "x": x, "v": v, "fluid": f, "contact": -2 * f, "collision": 0 * f,
            "water_u": np.ones((n_rec, 10)) * np.linspace(0, 2, 10), "liquid": np.ones((n_rec, 10)),
            "active": np.ones(3, bool), "z": (np.arange(10) + 0.5) * 0.02, "mass": 2650 * vol, "volume": vol,
            "diameter": d, "gravity": np.array([0.5, 0.0, -9.8]), "dt": 0.01, "every": 1, "length": 2.0,
            "width": 0.3, "section": (0.0, 2.0)}


def test_profiles_of_a_hand_made_record():
    rec = _record()
    p = stats.profiles(rec, bed_top=0.04, dz=0.02)
    bin_vol = 2.0 * 0.3 * 0.02
    k1, k2 = 2, 7                                   # zeta 0.05 and 0.15 m
    np.testing.assert_allclose(p["zeta"][[k1, k2]], [0.05, 0.15])
    np.testing.assert_allclose(p["stone_u"][[k1, k2]], [1.5, 3.0])
    assert np.isnan(p["stone_u"][0])
    np.testing.assert_allclose(p["volume_density"][k1], (rec["volume"][0] + rec["volume"][1]) / bin_vol)
    np.testing.assert_allclose(p["fluid_x"][[k1, k2]], [4.0 / bin_vol, 5.0 / bin_vol])
    np.testing.assert_allclose(p["contact_z"][[k1, k2]], [8.0 / bin_vol, 4.0 / bin_vol])
    # one stone per size class: each class found in one bin only
    np.testing.assert_allclose(p["existence"][:, k1], [1.0, 1.0, 0.0])
    np.testing.assert_allclose(p["existence"][:, k2], [0.0, 0.0, 1.0])
    np.testing.assert_allclose(np.sum(p["existence"], axis=1), 1.0)
    # stresses integrated from the top: below both stones the contact passes down all of it
    np.testing.assert_allclose(p["tau_contact"][0], 2 * (1.0 + 3.0 + 5.0) / (2.0 * 0.3))
    np.testing.assert_allclose(p["sigma_contact"][0], -(8 + 4.0) / (2.0 * 0.3))
    np.testing.assert_allclose(p["tau_contact"][3:], 2 * 5.0 / (2.0 * 0.3))     # at the lower edges above the lower pair
    # the water's profile, binned: the mean of the cell values in each bin
    np.testing.assert_allclose(p["water_u"][:8], np.linspace(0, 2, 10)[2:], rtol=1e-12)
    # the balance by hand: fluid (1 + 3 + 5, 0, -2 * 3) on the three stones, contact -2 times it
    bal = stats.force_balance(rec)
    weight = np.sum(rec["mass"]) * np.array([0.5, 0.0, -9.8])
    np.testing.assert_allclose(bal["fluid"], [9.0, 0.0, -6.0], rtol=1e-14)
    np.testing.assert_allclose(bal["contact"], [-18.0, 0.0, 12.0], rtol=1e-14)
    np.testing.assert_allclose(bal["weight"], weight, rtol=1e-14)
    assert bal["residual"] == pytest.approx(np.linalg.norm([-9.0 + weight[0], 0.0, 6.0 + weight[2]])
                                            / np.linalg.norm(weight), rel=1e-14)
    half = rec | {"active": np.array([True, True, False])}           # the stones out of play do not count
    np.testing.assert_allclose(stats.force_balance(half)["fluid"], [4.0, 0.0, -4.0], rtol=1e-14)
    with pytest.raises(ValueError, match="start = 9"):
        stats.profiles(rec, bed_top=0.04, start=9)


def test_stress_shares_near_the_bed():
    """Each share is the mean over the bins below the height of its stress over tau_total."""
    prof = {"zeta": np.array([0.01, 0.03, 0.05, 0.07]), "tau_total": np.array([100.0, 80.0, 60.0, 40.0]),
            "tau_contact": np.array([70.0, 40.0, 30.0, 0.0]), "tau_collision": np.array([10.0, 8.0, 0.0, 0.0]),
            "tau_kinetic": np.array([0.0, 8.0, 12.0, 4.0])}
    s = stats.stress_shares(prof, height=0.06)
    assert s["bins"] == 3
    np.testing.assert_allclose([s["contact"], s["collision"], s["kinetic"]],
                               [(0.7 + 0.5 + 0.5) / 3, (0.1 + 0.1) / 3, (0.1 + 0.2) / 3], rtol=1e-14)
    assert stats.stress_shares(prof, height=0.02)["contact"] == pytest.approx(0.7, rel=1e-14)
    with pytest.raises(ValueError, match="height = 0.005 m holds no bin"):
        stats.stress_shares(prof, height=0.005)


def test_stone_u_by_window_of_stones_speeding_up():
    """Stones moving at u = 1 + t along x, recorded every 0.1 s from 0.1 to 1.2 s: each 0.5 s
    window's mean is 1 + the mean of its record times; a stone out of play does not count;
    a window without records is NaN, and a window of 0 s is refused."""
    rec = _record(n_rec=12)
    rec["t"] = np.arange(1, 13) * 0.1
    rec["v"][..., 0] = (1.0 + rec["t"])[:, None]
    rec["v"][:, 2, 0] = 50.0
    rec["active"] = np.array([True, True, False])
    by = stats.stone_u_by_window(rec, window=0.5)
    np.testing.assert_allclose(by["t0"], [0.0, 0.5, 1.0])
    np.testing.assert_array_equal(by["records"], [4, 5, 3])
    np.testing.assert_allclose(by["stone_u"], [1.25, 1.7, 2.1], rtol=1e-14)
    flux = (rec["volume"][0] + rec["volume"][1]) / (2.0 * 0.3)     # per m/s of the two in play
    np.testing.assert_allclose(by["q_s"], flux * np.array([1.25, 1.7, 2.1]), rtol=1e-14)
    gap = stats.stone_u_by_window(dict(rec, t=np.r_[rec["t"][:2], rec["t"][2:] + 1.0]), window=0.5)
    np.testing.assert_array_equal(gap["records"], [2, 0, 2, 5, 3])     # none in 0.5-1.0 s
    assert np.isnan(gap["stone_u"][1]) and np.all(np.isfinite(gap["stone_u"][[0, 2, 3, 4]]))
    with pytest.raises(ValueError, match="window = 0"):
        stats.stone_u_by_window(rec, window=0)


def test_transport_of_a_hand_made_record():
    """``stats.transport``: the flow depth over a bed top inside a cell (the liquid of the
    cells above it, the partial cell counted by its part), the shear velocity, the stones'
    mass-median diameter, the Shields number and the two bed-load laws by hand; a stone out
    of play does not count; below the laws' threshold the capacity is zero; bad input."""
    rec = _record()
    rec["gravity"] = np.array([1.2, 0.0, -9.7])
    rec["liquid"][:, 8:] = [0.5, 0.0]                 # the surface in the ninth cell, 0.16-0.18 m
    tr = stats.transport(rec, bed_top=0.03, start=1)
    depth = 0.01 + 6 * 0.02 + 0.5 * 0.02               # half of cell 1, cells 2-7, half of cell 8
    assert tr["depth"] == pytest.approx(depth, rel=1e-14)
    assert tr["u_star"] == pytest.approx(np.sqrt(1.2 * depth), rel=1e-14)
    assert tr["s"] == pytest.approx(2.65, rel=1e-14)
    assert tr["d50"] == 0.105      # masses as d^3: 45^3 + 75^3 < half of 45^3 + 75^3 + 105^3
    g = np.hypot(1.2, 9.7)
    theta = 1.2 * depth / (1.65 * g * 0.105)
    assert tr["theta"] == pytest.approx(theta, rel=1e-14)
    scale = np.sqrt(1.65 * g * 0.105 ** 3)
    q_s = np.sum(rec["volume"] * [1.0, 2.0, 3.0]) / (2.0 * 0.3)
    assert tr["q_s"] == pytest.approx(q_s, rel=1e-14) and tr["q_star"] == pytest.approx(q_s / scale, rel=1e-14)
    assert tr["capacity"]["wong_parker"]["q_s"] == pytest.approx(3.97 * (theta - 0.0495) ** 1.5 * scale, rel=1e-13)
    assert tr["capacity"]["meyer_peter_mueller"]["q_star"] == pytest.approx(8.0 * (theta - 0.047) ** 1.5, rel=1e-13)
    assert tr["u_s_over_u_star"] == pytest.approx(2.0 / np.sqrt(1.2 * depth), rel=1e-14)
    rec["active"] = np.array([True, True, False])    # the 105 mm stone out of play
    tr = stats.transport(rec, bed_top=0.03)
    assert tr["d50"] == 0.075 and tr["q_s"] == pytest.approx(np.sum(rec["volume"][:2] * [1.0, 2.0]) / 0.6, rel=1e-14)
    assert tr["theta"] > 0.0495 * 1.4
    rec["gravity"] = np.array([0.1, 0.0, -9.8])      # a gentle slope: below the threshold
    assert stats.transport(rec, bed_top=0.03)["capacity"]["wong_parker"]["q_s"] == 0.0
    with pytest.raises(ValueError, match="bed_top = 0.25"):
        stats.transport(rec, bed_top=0.25)
    with pytest.raises(ValueError, match="no stone in play"):
        stats.transport(dict(rec, active=np.zeros(3, bool)), bed_top=0.03)
    with pytest.raises(ValueError, match="start = 4"):
        stats.transport(rec, bed_top=0.03, start=4)


def test_stone_flux_is_the_flux_through_a_section_of_the_periodic_reach():
    """In a periodic reach, sum V u / (L W) is the time mean of the stone volume crossing a
    section per unit width: stones at 1, 2 and 3 m/s in the 2 m reach cross x = 0.7 m u T / L
    times in T = 10 s (a whole number of passes), each carrying its volume."""
    rec = _record()
    T = 10.0
    x_start, x_end = np.array([0.1, 0.3, 0.5]), np.array([0.1, 0.3, 0.5]) + np.array([1.0, 2.0, 3.0]) * T
    crossings = np.floor((x_end - 0.7) / 2.0) - np.floor((x_start - 0.7) / 2.0)
    through_section = np.sum(crossings * rec["volume"]) / (0.3 * T)
    assert stats.transport(rec, bed_top=0.04)["q_s"] == pytest.approx(through_section, rel=1e-14)


def test_plot_of_a_cloud_record_writes_its_profiles_and_summary(tmp_path):
    """``stonejax plot`` on a cloud run's folder (here a hand-made record written as the run
    writes it): ``profiles.csv`` holds ``stats.profiles`` exactly, and ``summary.json`` the
    stones' mean velocity, the peak volume density and the force balance of the record."""
    import json

    from stonejax import cli
    rec = _record()
    cli._write_stats(cli._part(tmp_path / cli.STATS, 4), [rec], {"bed_top": 0.04, "stats_start": 0.02})
    cli._write_trajectory(tmp_path / cli.TRAJECTORY, [(0.0, k, 0.0, 0.1, 0.09, 1, 0, 0, 0) for k in range(3)])
    names = [p.name for p in cli.plot_run(tmp_path)]
    assert cli.PROFILES in names and cli.SUMMARY in names
    p = stats.profiles(rec, bed_top=0.04, start=1)                 # the records from stats_start on
    table = np.genfromtxt(tmp_path / cli.PROFILES, delimiter=",", names=True)
    np.testing.assert_array_equal(table["zeta_m"], p["zeta"])
    np.testing.assert_array_equal(table["fluid_x_Nm3"], p["fluid_x"])
    np.testing.assert_array_equal(table["tau_contact_Pa"], p["tau_contact"])
    np.testing.assert_array_equal(table["existence_90_120mm"], p["existence"][2])
    summary = json.loads((tmp_path / cli.SUMMARY).read_text())
    assert summary["records"] == 3 and summary["stones"] == 3
    assert summary["mean_stone_u_ms"] == pytest.approx(2.0, rel=1e-14)       # stones at 1, 2, 3 m/s
    assert summary["stone_u_by_window"] == {"window_s": 0.5, "t0_s": [0.0], "u_ms": [pytest.approx(2.0)],
                                           "q_s_m2s": [pytest.approx(stats.transport(rec, bed_top=0.04)["q_s"])],
                                           "records": [4]}   # the whole record
    tr = stats.transport(rec, bed_top=0.04, start=1)
    assert summary["transport"]["q_s_m2s"] == tr["q_s"] and summary["transport"]["depth_m"] == pytest.approx(0.16)
    assert summary["transport"]["capacity_m2s"]["wong_parker"] == tr["capacity"]["wong_parker"]["q_s"]
    assert summary["volume_density_peak_zeta_m"] == pytest.approx(0.15)     # the 105 mm stone's bin
    assert summary["volume_density_peak"] == pytest.approx(rec["volume"][2] / (2.0 * 0.3 * 0.02), rel=1e-14)
    assert summary["force_balance"]["residual"] == stats.force_balance(rec, 1)["residual"]


def test_passage_of_stones_at_known_speeds():
    """Three stones at 1, 2 and 3 m/s along x, fed at 0, 0.25 and 0 s; the third retired at
    0.75 s. Each window's velocity is the displacement of the stones in play at both of its
    ends; the counts follow the feed record."""
    t = np.arange(0, 101) * 0.01                       # records every 0.01 s to 1 s
    speed = np.array([1.0, 2.0, 3.0])
    fed_at, retired_at = np.array([0.0, 0.25, 0.0]), np.array([np.nan, np.nan, 0.75])
    x = np.zeros((t.size, 3, 3))
    x[..., 0] = 0.5 + speed * np.clip(t[:, None] - fed_at, 0.0, None)
    p = stats.passage(t, x, fed_at, retired_at, np.array([0.045, 0.075, 0.105]), window=0.25)
    np.testing.assert_allclose(p["t0"], [0.0, 0.25, 0.5, 0.75])
    np.testing.assert_allclose(p["t1"], [0.25, 0.5, 0.75, 1.0])
    np.testing.assert_array_equal(p["fed"], [3, 3, 3, 3])
    np.testing.assert_array_equal(p["retired"], [0, 0, 1, 1])
    np.testing.assert_array_equal(p["in_play"], [3, 3, 2, 2])
    np.testing.assert_array_equal(p["moving"], [2, 3, 2, 2])   # the 2nd fed at 0.25 s, the 3rd gone at 0.75 s
    np.testing.assert_allclose(p["mean_u"], [2.0, 2.0, 1.5, 1.5], rtol=1e-12)
    np.testing.assert_allclose(p["class_u"][:, 0], [1.0, np.nan, 3.0], rtol=1e-12)
    np.testing.assert_allclose(p["class_u"][:, 1], [1.0, 2.0, 3.0], rtol=1e-12)
    np.testing.assert_allclose(p["mean_x"][0], np.mean([0.75, 0.5, 1.25]), rtol=1e-12)
    np.testing.assert_allclose(p["front_x"][3], 0.5 + 2.0 * 0.75, rtol=1e-12)
    short = stats.passage(t[:91], x[:91], fed_at, retired_at, np.ones(3), window=0.25)
    np.testing.assert_allclose(short["t1"], [0.25, 0.5, 0.75, 0.9])   # the last window ends with the record
    np.testing.assert_allclose(short["mean_u"][3], 1.5, rtol=1e-12)
    with pytest.raises(ValueError, match="window = 0"):
        stats.passage(t, x, fed_at, retired_at, np.ones(3), window=0)
    with pytest.raises(ValueError, match="must be \\(N, B, 3\\)"):
        stats.passage(t, x[:, :2], fed_at, retired_at, np.ones(3), window=0.25)


def test_passage_transport_through_sections():
    """The same three stones (1, 2, 3 m/s from x = 0.5 m, the second fed at 0.25 s, the third
    retired at 0.75 s) in a 0.3 m wide channel: each window's transport through a section is
    the volume of the stones that crossed it then; a section at the outlet sees the retired
    stone alone; the feed's transport holds all three, the first window those fed at t = 0."""
    t = np.arange(0, 101) * 0.01
    speed = np.array([1.0, 2.0, 3.0])
    fed_at, retired_at = np.array([0.0, 0.25, 0.0]), np.array([np.nan, np.nan, 0.75])
    x = np.zeros((t.size, 3, 3))
    x[..., 0] = 0.5 + speed * np.clip(t[:, None] - fed_at, 0.0, None)
    d = np.array([0.045, 0.075, 0.105])
    v = np.pi / 6 * d ** 3
    p = stats.passage(t, x, fed_at, retired_at, d, window=0.25, sections=(0.9, 1.6, 6.0), width=0.3)
    span = 0.25 * 0.3
    np.testing.assert_allclose(p["fed_q_s"], [v.sum() / span, 0, 0, 0], rtol=1e-12)
    # x = 0.9 m: the third at 0.13 s, the first at 0.4 s, the second at 0.45 s
    np.testing.assert_allclose(p["through"][0], [v[2] / span, (v[0] + v[1]) / span, 0, 0], rtol=1e-12)
    # x = 1.6 m: the third at 0.37 s, the second at 0.8 s (the first reaches it at 1.1 s)
    np.testing.assert_allclose(p["through"][1], [0, v[2] / span, 0, v[1] / span], rtol=1e-12)
    np.testing.assert_allclose(p["through"][2], [0, 0, v[2] / span, 0], rtol=1e-12)      # the outlet
    assert p["sections"] == (0.9, 1.6, 6.0)
    with pytest.raises(ValueError, match="width = None"):
        stats.passage(t, x, fed_at, retired_at, d, window=0.25, sections=(0.9,))


def test_kinetic_stress_is_the_momentum_the_stones_carry_down():
    """tau_kinetic of a stone that moves down while fast and up while slow: u' = +-a, w' =
    -+b about its bin's mean, so it carries x-momentum downwards at m a b per bin volume; the
    stones that move steadily carry none."""
    rec = _record(n_rec=6)
    a, b = 0.4, 0.25
    sign = np.array([1.0, -1.0] * 3)
    rec["v"][:, 2, 0] = 3.0 + a * sign
    rec["v"][:, 2, 2] = 0.1 - b * sign
    p = stats.profiles(rec, bed_top=0.04, dz=0.02)
    bin_vol = 2.0 * 0.3 * 0.02
    np.testing.assert_allclose(p["tau_kinetic"][7], rec["mass"][2] * a * b / bin_vol, rtol=1e-12)
    np.testing.assert_allclose(np.delete(p["tau_kinetic"], 7), 0.0, atol=1e-12)
    rec["v"][:, 2, 2] = 0.1 + b * sign                 # fast stones rising: the flux reverses
    np.testing.assert_allclose(stats.profiles(rec, bed_top=0.04, dz=0.02)["tau_kinetic"][7],
                               -rec["mass"][2] * a * b / bin_vol, rtol=1e-12)


def test_sample_contact_force_is_the_dem_contact_force():
    """With one DEM substep per fluid step, the record's contact force (from the momentum
    change) equals the trapezoid of the DEM's own contact force at the two ends of the
    step: a sphere landing on the floor of a closed box of water."""
    from stonejax.scenes.settling import settling_scene
    from stonejax.step import make_step
    cfg, params, state, info = settling_scene(10.0, d_over_dx=4, width=3.0, height=4.0)
    from stonejax.stones import contact as ct
    cfg = dataclasses.replace(cfg, stones=dataclasses.replace(cfg.stones, n_sub=1))
    soft = ct.contact_params(E=1e5, h=0.3, dtype=params.dx.dtype)        # one substep resolves it
    params = dataclasses.replace(params, stones=dataclasses.replace(params.stones, contact=soft))
    body = state.stones.body
    D = info["diameter"]
    body = dataclasses.replace(body, x=body.x.at[0, 2].set(0.5 * D + 1e-4), v=body.v.at[0, 2].set(-0.05))
    state = dataclasses.replace(state, stones=dataclasses.replace(state.stones, body=body))
    step = make_step(cfg)
    forces = []
    final, rec = stats.sample(step, cfg, params, state, n_records=12, every=1)
    # the DEM's own contact force at the end of each step, from a plain rollout
    s = state
    for _ in range(12):
        s = jax.jit(step)(s, params)
        forces.append(np.asarray(s.stones.force))
    prev = np.concatenate([np.asarray(state.stones.force)[None], np.asarray(forces[:-1])])
    trapezoid = 0.5 * (prev + np.asarray(forces))
    assert np.all(np.isfinite(trapezoid)) and np.abs(trapezoid[..., 2]).max() > 0     # it lands
    np.testing.assert_allclose(rec["contact"], trapezoid, rtol=0, atol=1e-9 * np.abs(trapezoid).max())
    np.testing.assert_allclose(rec["x"][-1], np.asarray(final.stones.body.x), rtol=0, atol=0)


def test_cloud_reach_holds_its_concentration_without_overlap():
    from stonejax.scenes.channel import cloud_reach, feed_mass_per_area
    r = cloud_reach(length=0.6, width=0.3, dx=0.03, concentration=0.03, dtype=jnp.float32)  # init_state refuses overlaps
    want = 0.03 * r.depth * 2650 * 0.6 * 0.3
    m_small = 2650 * np.pi / 6 * 0.045 ** 3
    assert abs(r.info["stone_mass"] - want) <= m_small     # within one (smallest) stone
    assert r.config.stones.periodic == (True, False, False)
    assert len(set(r.info["shapes"])) == 4
    assert feed_mass_per_area() == pytest.approx(360 / 4 / 2.65)
    with pytest.raises(ValueError, match="no free site"):
        cloud_reach(length=0.3, width=0.3, dx=0.03, mass_per_area=400.0)
    with pytest.raises(ValueError, match="concentration = 1.5"):
        cloud_reach(length=0.3, width=0.3, dx=0.03, concentration=1.5)
    with pytest.raises(ValueError, match="stone_speed = -1"):
        feed_mass_per_area(stone_speed=-1)
