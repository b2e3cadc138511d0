"""The paper's cloud of stones on a reduced periodic reach (its Figures 14-20): the statistics
module yields every profile with finite values, and the forces on the stones balance their
weight on average within 10 % (slow; 2 m x 0.3 m at 0.02 m cells, float32, the paper's 1.5 %
concentration: 1 s of spin-up, then 1 s of records every 10 steps). The time step is the
reach's at CFL 0.25 for twice the Manning velocity: at 0.3 the air thrown up by a breaking
crest at t = 0.17 s (|w| = 4.0 m/s) sets the CFL bit, and the fixed-step sampling cannot cut dt.

The balance is the stones' mean acceleration over their weight (``stats.force_balance``): the
record's contact force is exact bookkeeping of the DEM's momentum (tests/test_stats.py), so
this asserts that the run has reached a statistically steady state in which the water's force
and the contacts carry the stones' weight."""
import numpy as np
import jax.numpy as jnp
import pytest

from stonejax import errors, stats
from stonejax.scenes import channel_discharge
from stonejax.scenes.channel import cloud_reach, spin_up
from stonejax.step import make_step

pytestmark = pytest.mark.slow


def test_cloud_profiles_are_finite_and_forces_balance_the_weight():
    r = cloud_reach(length=2.0, width=0.3, dx=0.02, cfl=0.25, dtype=jnp.float32)
    step = make_step(r.config)
    spin = round(1.0 / r.dt / 10)
    state, _ = stats.sample(step, r.config, r.params, r.state, n_records=spin, every=10)
    state, rec = stats.sample(step, r.config, r.params, state, n_records=spin, every=10)
    assert int(state.errors) == 0
    prof = stats.profiles(rec, bed_top=r.bed_top)
    seen = prof["counts"] > 0
    assert seen.sum() >= 3                                    # stones found over several heights
    for k in ("stone_u", "fluid_x", "fluid_z", "contact_x", "contact_z", "collision_x", "collision_z"):
        assert np.all(np.isfinite(prof[k][seen])), k
    water = np.isfinite(prof["water_u"])
    assert water.sum() >= 0.5 * r.depth / 0.02
    for k in ("volume_density", "tau_total", "tau_contact", "sigma_contact", "tau_collision"):
        assert np.all(np.isfinite(prof[k])), k
    ex = prof["existence"]
    np.testing.assert_allclose(np.nansum(ex, axis=1)[np.isfinite(ex).all(axis=1)], 1.0)
    bal = stats.force_balance(rec)
    act = rec["active"]
    u_s = float(np.mean(rec["v"][:, act, 0]))
    near = slice(0, 3)                                        # the lowest 0.06 m above the bed top
    share = float(np.mean(prof["tau_contact"][near] / prof["tau_total"][near]))
    fx = prof["fluid_x"] + prof["contact_x"]
    print(f"\ncloud reach, {int(act.sum())} stones ({r.info['stone_mass']:.2f} kg), t = {prof['window'][0]:.2f}-"
          f"{prof['window'][1]:.2f} s: mean stone velocity {u_s:.2f} m/s (paper 2.65); peak volume density "
          f"{100 * prof['volume_density'].max():.1f} % (depth mean {100 * r.info['mass_per_area'] / 2650 / r.depth:.1f} %);"
          f" stone contacts carry {100 * share:.0f} % of the shear stress in the lowest 0.06 m (paper: contacts and "
          f"exchange about 70 %); force balance residual {100 * bal['residual']:.1f} % "
          f"(fluid {bal['fluid'].round(2)}, contact {bal['contact'].round(2)}, weight {bal['weight'].round(2)} N); "
          f"fluid + contact along x per height [N/m3] {np.round(fx[seen], 1)}")
    assert bal["residual"] < 0.10


def test_stones_released_into_the_developed_flow_of_the_log_bed_law_move_faster():
    """The same reach under the log bed law (``bed_law = "log"``, the scene's: the water over a
    flat bed at the spheres' mean level, the rough log law and the mixing-length eddy
    viscosity) at that law's normal depth for the paper's q (0.160 m over the bed's base): the
    water spun up 4 s without the stones carries 0.5 m2/s within 7 % (measured 0.476; the
    model runs below the law by the layer under its first face and above it by the column's 4
    %, tests/test_rough_bed.py), and the stones released into it move at more than 1.4 m/s
    over their first second, twice the 0.7 m/s of the first second from the start's profile
    over the resolved bed (measured 1.96 after a 6 s spin-up at 0.482 m2/s). No error bit but the air's CFL bit (Known
    limits): the bed's eddy viscosity on the local strain beside the stones broke the viscous
    limit within 20 steps, its parabolic profile does not."""
    r = spin_up(cloud_reach(length=2.0, width=0.3, dx=0.02, cfl=0.25, bed_law="log", dtype=jnp.float32), 4.0)
    q = float(channel_discharge(r.config, r.params, r.state))
    step = make_step(r.config)
    state, rec = stats.sample(step, r.config, r.params, r.state, n_records=round(1.0 / r.dt / 10), every=10)
    u_s = float(np.mean(rec["v"][:, rec["active"], 0]))
    print(f"\nlog bed law, depth {r.depth:.3f} m, 4 s of spin-up: water {q:.3f} m2/s; stones over their first "
          f"second {u_s:.2f} m/s; error bits {errors.describe(int(state.errors))}")
    assert q == pytest.approx(0.5, rel=0.07)
    assert int(state.errors) & ~errors.CFL == 0
    assert u_s > 1.4
