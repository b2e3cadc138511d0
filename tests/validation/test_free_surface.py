"""Free-surface flows against experiment and theory (slow): the dam break of Martin & Moyce
(1952) and uniform flow down a periodic reach of an open channel on the paper's slope 1:20."""
import numpy as np
import pytest

import stonejax as sj
from stonejax import scenes


@pytest.mark.slow
def test_dam_break_front_against_martin_moyce():
    data = scenes.martin_moyce(2)
    data = data[(data[:, 0] > 0) & (data[:, 0] <= 3.0)]
    ts, zs, out = scenes.dam_break_front(16)
    volume0 = float(scenes.dam_break(16)[2].f.sum())
    assert abs(float(out.f.sum()) - volume0) <= 1e-12 * volume0
    shift0 = (np.interp(data[:, 0], ts, zs) - data[:, 1]) / data[:, 1]
    # after the release: the first point (T = 0.41, Z = 1.11) is the column's first 0.11 a of
    # motion, where the gate's opening in the experiment dominates
    later = data[:, 0] > 0.5
    shift, err = scenes.best_time_shift(ts, zs, data[later])
    print("\ndam break n2 = 2, 16 cells per a (80 x 40), PLIC, free-slip tank")
    print("T      Z data   Z sim(T)  Z sim(T - shift)")
    for (t, z), e0 in zip(data, shift0):
        print(f"{t:4.2f}  {z:6.3f}  {np.interp(t, ts, zs):8.3f}  {np.interp(t - shift, ts, zs):8.3f}")
    print(f"shift {shift:.2f}: max relative error {np.abs(err).max():.3f} for T > 0.5; "
          f"no shift: {np.abs(shift0).max():.3f}")
    assert np.abs(err).max() <= 0.05
    # the release itself, unshifted: the front has moved as much as in the experiment
    assert abs(shift0[0]) <= 0.05


@pytest.mark.slow
def test_uniform_open_channel_flow_on_slope_1_20():
    """A periodic reach, 0.1 m of water on a no-slip bed, free-slip side walls, air above
    at rest far away, Smagorinsky LES, cells of 0.02 m (the paper's grid for one stone)."""
    cfg, p, s = scenes.open_channel(depth=0.1, cells_per_depth=5, length=0.16, width_cells=2, side="free_slip",
                                    velocity=3.0)
    step = sj.make_step(cfg)
    s = sj.rollout(step, s, p, int(40.0 / float(p.dt)), chunk=5000)  # spin-up from rest
    q0 = float(scenes.channel_discharge(cfg, p, s))
    depths, qs = [], []

    def record(st):
        depths.append(np.asarray(scenes.channel_depths(cfg, p, st)))
        qs.append(float(scenes.channel_discharge(cfg, p, st)))

    sj.rollout(step, s, p, int(10.0 / float(p.dt)), chunk=500, callback=record)
    depths, qs = np.array(depths), np.array(qs)
    h = 0.1
    u_star = np.sqrt(-p.gravity[2] * h * 1 / 20)
    # mixing-length solution of the Smagorinsky model with l = Cs dx, viscosity neglected:
    # du/dz = u* sqrt(1 - z/h) / l, depth-averaged U = 0.4 u* h / l
    u_ml = 0.4 * float(u_star) * h / (float(p.cs) * float(p.dx))
    u_mean = qs[-1] / h
    print(f"\nuniform flow: q = {qs[-1]:.4f} m^2/s per unit width (U = {u_mean:.3f} m/s, U/u* = "
          f"{u_mean / float(u_star):.2f}, Froude {u_mean / np.sqrt(9.81 * h):.2f}); mixing length "
          f"l = Cs dx gives U = {u_ml:.3f}; depth in [{depths.min():.5f}, {depths.max():.5f}] m over the "
          f"last 10 s; q drift {abs(qs[-1] - q0) / q0:.1e}")
    assert np.abs(depths - h).max() <= 0.01 * h
    assert abs(qs[-1] - q0) <= 1e-3 * q0  # steady
    assert abs(u_mean / u_ml - 1) <= 0.05
