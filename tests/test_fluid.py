"""Momentum equation (2) and Smagorinsky model (3) against analytic solutions."""
import dataclasses

import jax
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
    For u = gamma (y - H/2) + y (H - y), du/dy = G(y) = gamma + H - 2 y > 0 is exact on every
    edge and nu_t = (Cs dx)^2 G(y_j) in cell j. The shear stress on an edge is G there times
    the harmonic mean of the four cells' mu_eff around it (``fluid.diffusion``), so the
    first-step velocity change is the difference of those stresses over nu (G_hi - G_lo)
    times the laminar one (exact for these fluxes)."""
    n, dx, gamma, cs, nu = 8, 0.05, 3.0, 0.173, 1e-4
    height = n * dx
    walls = {"y-": (-gamma * height / 2, 0, 0), "y+": (gamma * height / 2, 0, 0)}
    change = {}
    for les in (False, True):
        cfg = sj.Config((4, n, 4), boundaries=(scenes.PERIODIC, scenes.WALL, scenes.PERIODIC), les=les)
        p = sj.make_params(cfg, dx=dx, dt=1e-3, rho=1.0, mu=nu, cs=cs, gravity=(0, 0, 0), wall_velocity=walls)
        s = sj.init_state(cfg, p, lambda x, y, z: (gamma * (y - height / 2) + y * (height - y), 0 * x, 0 * x))
        change[les] = np.asarray(jax.jit(sj.make_step(cfg))(s, p).u[0] - s.u[0])[0, :, 0]
    G = lambda y: gamma + height - 2 * y
    mu = nu + (cs * dx) ** 2 * G((np.arange(n) + 0.5) * dx)
    # edges j = 0..n at y = j dx; at a wall the even reflection of mu_eff gives the wall cell's
    mu_edge = np.concatenate([mu[:1], 2 * mu[:-1] * mu[1:] / (mu[:-1] + mu[1:]), mu[-1:]])
    tau = mu_edge * G(np.arange(n + 1) * dx)
    expect = np.diff(tau) / (nu * np.diff(G(np.arange(n + 1) * dx)))
    np.testing.assert_allclose(change[True] / change[False], expect, rtol=1e-9)


def _water_under_air(u_water, les=True, depth_cells=10):
    """8 x 2 x 16 cells of 0.01 m, periodic in x and y, a no-slip bed: water ``depth_cells``
    cells deep moving at ``u_water`` [m/s] along x under air at rest."""
    cfg = sj.Config((8, 2, 16), boundaries=(scenes.PERIODIC, scenes.PERIODIC, (scenes.WALL[0], "free_slip")),
                    free_surface=True, les=les)
    p = sj.make_params(cfg, dx=0.01, dt=1e-3, rho=1000.0, mu=1e-3, rho_g=1.2, mu_g=1.8e-5, gravity=(0, 0, -9.81))
    water = (np.arange(16) < depth_cells)[None, None, :] * np.ones(cfg.shape)
    s = sj.init_state(cfg, p, liquid=jnp.asarray(water))
    return cfg, p, dataclasses.replace(s, u=(jnp.asarray(u_water * water),) + tuple(s.u[1:]))


def test_water_under_air_started_impulsively_stays_within_its_velocity_bounds():
    """Water at 2.5 m/s under air at rest, uniform along the flow: u evolves by diffusion
    alone, so it must stay within [0, 2.5]. The eddy viscosity of the sheared surface,
    (Cs dx)^2 250/s = 7.5e-4 m^2/s, on the edges over the water is the harmonic mean of the
    four cells (``fluid.diffusion``); their arithmetic mean, divided by the air's density,
    made the first air face overshoot to 3.9 m/s at the first step and diverge by the fifth."""
    cfg, p, s = _water_under_air(2.5)
    s = sj.rollout(sj.make_step(cfg), s, p, 200, chunk=200)
    u = np.asarray(s.u[0])
    print(f"u in [{u.min():.3e}, {u.max():.6f}] m/s, first air face {u[0, 0, 10]:.3f} m/s")
    assert int(s.errors) == 0
    assert u.min() > -1e-9 and u.max() < 2.5 + 1e-9
    assert 0.1 < u[0, 0, 10] < 2.5                # the water drags the air over it


def test_viscous_number_is_the_faces_and_sees_no_water_viscosity_in_the_air():
    """The step's viscous number dt nu_face / dx^2 (``fluid.diffusion``): nu_face equals nu in
    a uniform fluid, and over a water surface the largest is an air face's in the first air
    cell, by hand: the sum of its six stresses' coefficients over 8 rho_g, of them 2 mu_g for
    each of the two normal stresses, mu_g for the three edges in the air and the harmonic mean
    4 / (2 / mu_l + 2 / mu_g) for the edge on the surface, 1.68e-5 m^2/s, 1.12 times the air's
    nu (the arithmetic mean of the edges lent them 6.6e-5)."""
    from stonejax.fluid import mixture, momentum
    mu_l, mu_g, rho_g = 1e-3, 1.8e-5, 1.2
    surface_edge = 4.0 / (2.0 / mu_l + 2.0 / mu_g)
    air_face = (2 * 2 * mu_g + 3 * mu_g + surface_edge) / (8 * rho_g)
    for depth, expect in ((16, mu_l / 1000.0), (10, air_face)):
        cfg, p, s = _water_under_air(0.0, les=False, depth_cells=depth)
        rho, mu = mixture.properties(cfg, p, s)
        _, nu_max = momentum.explicit_acceleration(cfg, p, s.u, rho, mu, mixture.face_density(cfg, rho))
        print(f"water to cell {depth}: nu_face {float(nu_max):.4e} m^2/s, by hand {expect:.4e}")
        assert float(nu_max) == pytest.approx(expect, rel=1e-12)


def _pad_by_concatenation(a, kinds, width, ghosts):
    """The ghost layers by definition: each axis in turn concatenated onto the array already
    padded along the axes before it (so edges and corners follow from the faces)."""
    from stonejax.boundaries import PERIODIC
    for axis in range(3):
        lo, hi = kinds[axis]
        if lo == PERIODIC:
            n = a.shape[axis]
            a = jnp.take(a, jnp.arange(-width, n + width) % n, axis=axis)
            continue
        below, above = (ghosts(a, axis, side, kind) for side, kind in ((0, lo), (1, hi)))
        a = jnp.concatenate(below[::-1] + [a] + above, axis=axis)
    return a


@pytest.mark.parametrize("kinds", [
    (("periodic", "periodic"), ("no_slip", "free_slip"), ("inflow", "outflow")),
    (("inflow", "outflow"), ("periodic", "periodic"), ("no_slip", "no_slip")),
    (("no_slip", "inflow"), ("outflow", "free_slip"), ("periodic", "periodic")),
    (("outflow", "no_slip"), ("inflow", "no_slip"), ("free_slip", "outflow")),
])
@pytest.mark.parametrize("width", [1, 2])
def test_ghost_layers_equal_their_definition_to_the_bit(kinds, width, monkeypatch):
    """``boundaries.pad_axes`` writes the ghost slabs of one padded array in place; it equals
    the axis-by-axis concatenation bitwise for every kind on either side of every axis, edges
    and corners included, for the velocity's components, the cell fields (with the pressure's
    signs) and the VOF fraction, also on a periodic axis thinner than the ghost band; jitted,
    each against the jitted concatenation (XLA's fused arithmetic rounds the wall's quadratic
    ghosts otherwise than op by op, 1 ulp)."""
    from stonejax import boundaries as bc
    from stonejax.fluid import vof
    rng = np.random.default_rng(7)
    wall = jnp.asarray(rng.normal(size=(3, 2, 3)))
    inflow_f = {name: jnp.asarray(rng.uniform(size=(4, 3))) for name in ("x-", "x+")}
    # the fraction enters at x faces only (its inflow layer has the unpadded face's shape)
    with_fraction = all("inflow" not in kinds[a] for a in (1, 2))

    def all_pads(shape):
        u = tuple(jnp.asarray(rng.normal(size=bc.face_shape(shape, kinds, c))) for c in range(3))
        cells = jnp.asarray(rng.normal(size=shape))
        return lambda: ([bc.pad_velocity_component(u[c], c, kinds, wall, width) for c in range(3)]
                        + [bc.pad_cells(cells, kinds, width), bc.pad_cells(cells, kinds, width, bc.pressure_sign(kinds))]
                        + ([vof._pad_fraction(cells, kinds, inflow_f, width)] if with_fraction and shape == (5, 4, 3)
                           else []))

    for shape in [(5, 4, 3)] + [tuple(1 if kinds[a][0] == "periodic" else n for a, n in enumerate((5, 4, 3)))]:
        pads = all_pads(shape)
        got = pads()
        jitted = jax.jit(pads)()
        monkeypatch.setattr(bc, "pad_axes", _pad_by_concatenation)
        monkeypatch.setattr(vof, "pad_axes", _pad_by_concatenation)
        want, want_jitted = pads(), jax.jit(pads)()
        monkeypatch.undo()
        assert len(got) == len(want) >= 5
        for g, j, w, wj in zip(got, jitted, want, want_jitted):
            assert g.shape == w.shape
            np.testing.assert_array_equal(g, w)
            np.testing.assert_array_equal(j, wj)
