"""Momentum equation (2) and Smagorinsky model (3) against analytic solutions."""
import jax.numpy as jnp
import numpy as np
import pytest

import stonejax as sj
from stonejax import scenes
from stonejax.boundaries import pad_velocity_component
from stonejax.fluid.les import smagorinsky, strain_rate_magnitude, van_driest_damping
from stonejax.ops import faces_to_cells


def _tg_error(n, advection, nu=0.05, t_end=0.5):
    cfg, p, s = scenes.taylor_green(n, nu=nu, advection=advection)
    steps = int(np.ceil(t_end / float(p.dt)))
    p = sj.make_params(cfg, dx=float(p.dx), dt=t_end / steps, rho=1.0, mu=nu, gravity=(0, 0, 0))
    s = sj.rollout(sj.make_step(cfg), s, p, steps, chunk=steps)
    exact = scenes.taylor_green_exact(cfg, p, t_end, nu)
    return float(jnp.sqrt(jnp.mean((s.u[0] - exact) ** 2)))


@pytest.mark.parametrize("advection", ["central", "koren"])
def test_taylor_green_second_order_in_space(advection):
    ns = np.array([8, 16, 32])
    errs = np.array([_tg_error(n, advection) for n in ns])
    order = -np.polyfit(np.log(ns), np.log(errs), 1)[0]
    print(f"Taylor-Green {advection}: L2 errors {errs}, observed order {order:.3f}")
    assert order >= 1.9


def test_plane_poiseuille_exact_at_16_cells():
    n, height, nu, g = 16, 1.0, 0.1, 1.0
    cfg = sj.Config((2, n, 2), boundaries=(scenes.PERIODIC, scenes.WALL, scenes.PERIODIC),
                    pressure_solver=sj.MGPCG(rtol=1e-12))
    dx = height / n
    p = sj.make_params(cfg, dx=dx, dt=0.07 * dx**2 / nu, rho=1.0, mu=nu, gravity=(g, 0, 0))
    s = sj.rollout(sj.make_step(cfg), sj.init_state(cfg, p), p, 20000, chunk=5000)
    _, y, _ = sj.grid.face_coordinates(cfg, dx, 0)
    exact = g / (2 * nu) * y * (height - y)
    rel = float(jnp.max(jnp.abs(s.u[0] - exact)) / exact.max())
    print(f"Poiseuille: max relative deviation {rel:.2e} after t nu / H^2 = {float(s.t) * nu:.2f}")
    assert rel <= 1e-6


def _padded_analytic(fn, n, dx, width):
    """Velocity evaluated directly on the ghost-extended faces (no boundary closure)."""
    out = []
    for c in range(3):
        axes = [(np.arange(-width, n + width) + (0.0 if a == c else 0.5)) * dx for a in range(3)]
        x, y, z = np.meshgrid(*axes, indexing="ij")
        out.append(jnp.asarray(fn(x, y, z)[c]))
    return tuple(out)


@pytest.mark.parametrize("flow", ["rotation", "uniform"])
def test_smagorinsky_zero_without_strain(flow):
    n, dx, omega = 8, 0.1, 2.0
    if flow == "rotation":  # solid-body rotation about an oblique axis through (0.4, 0.4, 0.4)
        w = np.array([0.3, -0.5, 0.8]) * omega
        fn = lambda x, y, z: tuple(np.cross(w, np.stack([x - .4, y - .4, z - .4], -1))[..., c] for c in range(3))
    else:
        fn = lambda x, y, z: (0 * x + 1.5, 0 * x - 0.5, 0 * x + 2.0)
    padded = _padded_analytic(fn, n, dx, 1)
    nu_t = smagorinsky(padded, 1, (n, n, n), dx, 0.173)
    assert float(jnp.max(jnp.abs(nu_t))) <= 1e-12


def test_smagorinsky_linear_shear_next_to_walls():
    """Couette flow u = gamma (y - H/2) between walls moving at -+gamma H/2: nu_t =
    (Cs dx)^2 gamma in every cell, wall-adjacent cells included (the wall closure is exact
    for a linear profile)."""
    n, dx, gamma, cs = 8, 0.05, 3.0, 0.173
    height = n * dx
    cfg = sj.Config((4, n, 4), boundaries=(scenes.PERIODIC, scenes.WALL, scenes.PERIODIC))
    p = sj.make_params(cfg, dx=dx, dt=1e-3, wall_velocity={"y-": (-gamma * height / 2, 0, 0),
                                                          "y+": (gamma * height / 2, 0, 0)})
    s = sj.init_state(cfg, p, lambda x, y, z: (gamma * (y - height / 2), 0 * x, 0 * x))
    padded = tuple(pad_velocity_component(s.u[c], c, cfg.boundaries, p.wall_velocity, 1) for c in range(3))
    nu_t = smagorinsky(padded, 1, cfg.shape, dx, cs)
    np.testing.assert_allclose(nu_t, (cs * dx) ** 2 * gamma, rtol=1e-12)
    np.testing.assert_allclose(strain_rate_magnitude(padded, 1, cfg.shape, dx), gamma, rtol=1e-12)
    # van Driest: u_tau^2 = nu |slip| / (dx/2) from the wall cell, y+ = y u_tau / nu
    nu = 1e-6
    damp = van_driest_damping(faces_to_cells(s.u, cfg.boundaries), cfg.boundaries, p.wall_velocity, nu, dx, 26.0)
    u_tau = np.sqrt(nu * gamma * dx / 2 / (dx / 2))
    yc = (np.arange(n) + 0.5) * dx
    y_wall = np.minimum(yc, height - yc)
    expect = (1 - np.exp(-y_wall * u_tau / nu / 26.0)) ** 2
    np.testing.assert_allclose(damp[0, :, 0], expect, rtol=1e-12)


def test_les_stress_divergence_in_a_sheared_layer():
    """With LES on, the eddy viscosity enters the stress divergence d/dy((nu + nu_t) du/dy).
    For u = gamma (y - H/2) + y (H - y), du/dy = G(y) = gamma + H - 2 y > 0 and
    nu_t = (Cs dx)^2 G, so the stress divergence is -2 nu - 4 (Cs dx)^2 G: the first-step
    velocity change is (nu + 2 (Cs dx)^2 G) / nu times the laminar one (exact for these
    quadratic fluxes)."""
    n, dx, gamma, cs, nu = 8, 0.05, 3.0, 0.173, 1e-4
    height = n * dx
    walls = {"y-": (-gamma * height / 2, 0, 0), "y+": (gamma * height / 2, 0, 0)}
    change = {}
    for les in (False, True):
        cfg = sj.Config((4, n, 4), boundaries=(scenes.PERIODIC, scenes.WALL, scenes.PERIODIC), les=les)
        p = sj.make_params(cfg, dx=dx, dt=1e-3, rho=1.0, mu=nu, cs=cs, gravity=(0, 0, 0), wall_velocity=walls)
        s = sj.init_state(cfg, p, lambda x, y, z: (gamma * (y - height / 2) + y * (height - y), 0 * x, 0 * x))
        change[les] = np.asarray(sj.make_step(cfg)(s, p).u[0] - s.u[0])[0, :, 0]
    y = (np.arange(n) + 0.5) * dx
    c = (cs * dx) ** 2
    G = lambda y: gamma + height - 2 * y
    expect = (nu + 2 * c * G(y)) / nu
    # on the wall edge nu_t is the wall-adjacent cell's (even reflection of mu_eff), the
    # shear there is exact (quadratic wall closure): the wall cells follow that closure
    for j, (y_in, y_wall) in ((0, (dx, 0.0)), (n - 1, (height - dx, height))):
        tau_in, tau_wall = (nu + c * G(y_in)) * G(y_in), (nu + c * G(y[j])) * G(y_wall)
        expect[j] = (tau_in - tau_wall) / (nu * (G(y_in) - G(y_wall)))
    np.testing.assert_allclose(change[True] / change[False], expect, rtol=1e-9)
