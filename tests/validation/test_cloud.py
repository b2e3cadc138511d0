"""The paper's cloud of stones on a reduced periodic reach (its Figures 14-20), under the
scene's setting (``stone_cloud_reach``: the log bed law at its normal depth, the paper's 1.5 %
concentration): the water spun up 4 s without the stones, then 2 s of records every 10 steps
from the release (slow; 2 m x 0.3 m at 0.02 m cells, float32). The time step is the reach's
at CFL 0.25 for twice the mean velocity: at 0.3 the air thrown up by a breaking crest sets the
CFL bit, and the fixed-step sampling cannot cut dt.

Asserted: the water carries the paper's q within 7 % at the release (measured 0.476 m2/s: the
model runs below the law by the layer under its first face and above it by the column's 4 %,
tests/test_rough_bed.py); the stones move at more than 1.4 m/s over their first second
(measured 1.88-1.89; from the start's 1/7-power profile over the resolved bed they moved at 0.7);
no error bit but the air's CFL bit (Known limits); every profile of the statistics module is
finite, the volume density's integral over the section is the stones' volume, and over the
second second the forces on the stones balance their weight within 10 % (``stats.force_balance``,
the stones' mean acceleration over their weight: the record's contact force is exact
bookkeeping of the DEM's momentum, tests/test_stats.py, so this asserts a statistically steady
state in which the water's force and the contacts carry the stones' weight; measured 1.1-2.3 %,
builds apart in round-off)."""
import numpy as np
import jax.numpy as jnp
import pytest

from stonejax import errors, stats
from stonejax.scenes import channel_discharge
from stonejax.scenes.channel import cloud_reach, spin_up
from stonejax.step import make_step

pytestmark = pytest.mark.slow


def test_cloud_in_the_developed_flow_profiles_are_finite_and_forces_balance_the_weight():
    r = spin_up(cloud_reach(length=2.0, width=0.3, dx=0.02, cfl=0.25, bed_law="log", dtype=jnp.float32), 4.0)
    q = float(channel_discharge(r.config, r.params, r.state))
    step = make_step(r.config)
    n = round(1.0 / r.dt / 10)
    state, first = stats.sample(step, r.config, r.params, r.state, n_records=n, every=10)
    state, rec = stats.sample(step, r.config, r.params, state, n_records=n, every=10)
    act = rec["active"]
    u_first = float(np.mean(first["v"][:, act, 0]))
    prof = stats.profiles(rec, bed_top=r.bed_top)
    bal = stats.force_balance(rec)
    u_s = float(np.mean(rec["v"][:, act, 0]))
    seen = prof["counts"] > 0
    share = stats.stress_shares(prof, height=0.06)           # the lowest 0.06 m above the bed top
    print(f"\ncloud reach, log bed law, depth {r.depth:.3f} m, 4 s of spin-up: water {q:.3f} m2/s; "
          f"{int(act.sum())} stones ({r.info['stone_mass']:.2f} kg); stones over their first second {u_first:.2f} m/s, "
          f"over t = {prof['window'][0]:.2f}-{prof['window'][1]:.2f} s {u_s:.2f} m/s (paper 2.65); peak volume density "
          f"{100 * prof['volume_density'].max():.1f} % (depth mean {100 * r.info['mass_per_area'] / 2650 / r.depth:.1f} %); "
          f"share of the shear stress in the lowest 0.06 m: contacts {100 * share['contact']:.0f} %, stone-stone "
          f"{100 * share['collision']:.0f} %, the stones' motion {100 * share['kinetic']:.0f} % (paper: contacts "
          f"and exchange about 70 %); force balance residual {100 * bal['residual']:.1f} % (fluid "
          f"{bal['fluid'].round(2)}, contact {bal['contact'].round(2)}, weight {bal['weight'].round(2)} N); fluid + "
          f"contact per height along x {np.round((prof['fluid_x'] + prof['contact_x'])[seen], 1)}, along z "
          f"{np.round((prof['fluid_z'] + prof['contact_z'])[seen], 1)} N/m3; error bits {errors.describe(int(state.errors))}")
    assert q == pytest.approx(0.5, rel=0.07)
    assert u_first > 1.4
    assert int(state.errors) & ~errors.CFL == 0
    assert seen.sum() >= 3                                    # stones found over several heights
    for k in ("stone_u", "fluid_x", "fluid_z", "contact_x", "contact_z", "collision_x", "collision_z"):
        assert np.all(np.isfinite(prof[k][seen])), k
    water = np.isfinite(prof["water_u"])
    assert water.sum() >= 0.5 * r.depth / 0.02
    for k in ("volume_density", "tau_total", "tau_contact", "sigma_contact", "tau_collision", "tau_kinetic"):
        assert np.all(np.isfinite(prof[k])), k
    dz = float(rec["z"][1] - rec["z"][0])                    # Figure 16's profile holds every stone:
    area = (rec["section"][1] - rec["section"][0]) * rec["width"]   # its integral over the depth
    assert np.sum(prof["volume_density"]) * area * dz == pytest.approx(rec["volume"][act].sum(), rel=1e-12)
    ex = prof["existence"]
    np.testing.assert_allclose(np.nansum(ex, axis=1)[np.isfinite(ex).all(axis=1)], 1.0)
    assert bal["residual"] < 0.10
