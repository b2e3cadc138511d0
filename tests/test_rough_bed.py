"""The rough-bed log law (``stonejax.fluid.les``): its wall faces, its exact steady state
under a body force, its gradient in k_s, and its refusals."""
import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stonejax as sj
from stonejax import scenes
from stonejax.fluid import momentum
from stonejax.fluid.les import KARMAN, bed_wall_heights


def test_wall_faces_sit_on_the_last_face_of_bed_and_measure_from_the_mean_solid_level():
    dx = 0.1
    a = np.zeros((3, 1, 6))
    a[0, 0, :2] = [1.0, 0.4]          # bed up to face 1: first face above is 2
    a[1, 0, :4] = [1.0, 1.0, 1.0, 0.01]
    # column 2: no bed
    h = bed_wall_heights((a, a), dx)[0]
    np.testing.assert_allclose(h[0, 0], [0, 0, 2.5 * dx - 1.4 * dx, 0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(h[1, 0], [0, 0, 0, 0, 4.5 * dx - 3.01 * dx, 0], atol=1e-15)
    np.testing.assert_array_equal(h[2, 0], 0.0)


def _rough_floor(n=12, depth=0.3, nu=1e-3, g=2.0, k_s=0.002):
    """A layer of one fluid of viscosity nu driven by g along x over a rough floor (the log
    law on its first faces, z1 = dx/2) under a free-slip lid."""
    cfg = sj.Config((2, 2, n), boundaries=(scenes.PERIODIC, scenes.PERIODIC, ("no_slip", "free_slip")))
    dx = depth / n
    p = sj.make_params(cfg, dx=dx, dt=0.1 * dx**2 / nu, rho=1.0, mu=nu, gravity=(g, 0.0, 0.0))
    heights = tuple(np.where(np.arange(cfg.face_shape(c)[2]) == 0, dx / 2, 0.0) * np.ones(cfg.face_shape(c))
                    for c in range(2))
    p = dataclasses.replace(p, bed_roughness=jnp.asarray(k_s), bed_wall=tuple(jnp.asarray(h) for h in heights))
    return cfg, p


def test_steady_flow_over_a_rough_floor_is_the_log_law_at_its_first_face_and_a_parabola_above():
    """Steady state: the law takes the whole weight, C u0^2 = g H with C = (kappa / ln(z1 /
    z0))^2, and the viscous stress above is the parabola u0 + (g / nu) (H (z - z1) - (z^2 -
    z1^2) / 2); the explicit acceleration vanishes there to round-off (the edge under the first
    face carries no viscous stress), and not where u0 is off by 1 %."""
    n, depth, nu, g, k_s = 12, 0.3, 1e-3, 2.0, 0.002
    cfg, p = _rough_floor(n, depth, nu, g, k_s)
    dx = depth / n
    z = (np.arange(n) + 0.5) * dx
    c = (KARMAN / math.log((dx / 2) / (k_s / 30))) ** 2
    u0 = math.sqrt(g * depth / c)

    def h_of(u0):
        prof = u0 + (g / nu) * (depth * (z - z[0]) - (z**2 - z[0] ** 2) / 2)
        u = (jnp.asarray(np.broadcast_to(prof, cfg.face_shape(0))), jnp.zeros(cfg.face_shape(1)),
             jnp.zeros(cfg.face_shape(2)))
        one = jnp.ones(cfg.shape)
        return momentum.explicit_acceleration(cfg, p, u, one, p.mu_l, (1.0, 1.0, 1.0))[0]

    h = h_of(u0)
    print(f"u0 {u0:.4f} m/s, largest |H| {max(float(jnp.max(jnp.abs(x))) for x in h):.3e} m/s^2")
    for x in h:
        np.testing.assert_allclose(np.asarray(x), 0.0, atol=1e-9 * g)
    off = h_of(1.01 * u0)[0]
    np.testing.assert_allclose(np.asarray(off[..., 0]), -(1.01**2 - 1) * c * u0**2 / dx, rtol=1e-9)


def test_the_flow_over_a_rough_floor_differentiates_in_k_s():
    """d/dk_s of the mean velocity after 50 steps from rest equals central differences."""
    cfg, p = _rough_floor(n=8)
    step = sj.make_step(cfg)
    s0 = sj.init_state(cfg, p, lambda x, y, z: (0.2 + 0 * x, 0 * x, 0 * x))

    def mean_u(k_s):
        q = dataclasses.replace(p, bed_roughness=k_s)
        s = jax.lax.fori_loop(0, 50, lambda i, s: step(s, q), s0)
        return jnp.mean(s.u[0])

    k = 0.002
    grad = float(jax.grad(mean_u)(jnp.asarray(k)))
    eps = 1e-6
    fd = (float(mean_u(k + eps)) - float(mean_u(k - eps))) / (2 * eps)
    print(f"d<u>/dk_s: autodiff {grad:.6e}, central differences {fd:.6e}")
    assert grad < 0
    np.testing.assert_allclose(grad, fd, rtol=1e-6)


def test_a_roughness_the_first_face_cannot_carry_is_refused_before_any_compute():
    from stonejax.scenes.channel import channel_reach
    with pytest.raises(ValueError, match=r"bed_roughness = 0.5: must be < .* at dx = 0.02 m"):
        channel_reach(dx=0.02, bed_law="log", bed_roughness=0.5)
    with pytest.raises(ValueError, match=r"bed_roughness = -0.01: must be a number > 0"):
        channel_reach(dx=0.02, bed_law="log", bed_roughness=-0.01)
    cfg = sj.Config((4, 4, 4))
    with pytest.raises(ValueError, match=r"bed_roughness = 0.01: needs a bed"):
        sj.make_params(cfg, dx=0.1, dt=0.01, bed_roughness=0.01)
    cfg = sj.Config((4, 4, 4), les=True, mixing_length=True)
    p = sj.make_params(cfg, dx=0.1, dt=0.01)
    with pytest.raises(ValueError, match=r"Config.mixing_length = True: needs a bed .* this scene lacks both"):
        jax.eval_shape(sj.make_step(cfg), sj.init_state(cfg, p), p)


def test_mixing_length_viscosity_is_the_open_channels_parabola_over_the_bed_level():
    """nu_m = kappa u* d (1 - d / h) from the bed's mean level to the surface, zero in the bed
    and the air, with u* the column's from the wall law's stress on its faces."""
    from stonejax.fluid.les import friction_velocity, mixing_length_viscosity
    dx, nz = 0.01, 30
    kinds = (scenes.PERIODIC, ("free_slip", "free_slip"), ("no_slip", "free_slip"))
    bed = np.zeros((2, 1, nz))
    bed[:, 0, :3] = [1.0, 1.0, 0.5]                    # level 0.025 m
    water = np.zeros((2, 1, nz))
    water[:, 0, :20] = 1.0
    water[:, 0, 20] = 0.4                               # surface 0.204 m: depth 0.179 m
    wall_x = np.zeros((2, 1, nz))                       # the wall law's -tau / (rho dx) on the first faces
    wall_x[:, 0, 3] = -0.04 / dx                        # tau_x / rho = 0.04 m^2/s^2 in both columns
    wall_y = np.zeros((2, 2, nz))
    wall_y[0, :, 3] = -0.03 / dx                        # tau_y / rho = 0.03 in the first only
    u_star = friction_velocity((jnp.asarray(wall_x), jnp.asarray(wall_y)), dx, kinds)
    np.testing.assert_allclose(np.asarray(u_star)[:, 0, 0], np.sqrt([0.05, 0.04]), rtol=1e-12)
    u_star = jnp.asarray([[[0.2]], [[0.3]]])
    nu = np.asarray(mixing_length_viscosity(jnp.asarray(bed), jnp.asarray(water), dx, u_star))
    z = (np.arange(nz) + 0.5) * dx
    d = np.maximum(z - 0.025, 0.0)
    expect = KARMAN * d * np.clip(1 - d / 0.179, 0, 1)
    np.testing.assert_allclose(nu[:, 0], np.array([0.2, 0.3])[:, None] * expect, rtol=1e-12, atol=1e-16)
    assert np.all(nu[:, 0, 0] == 0) and np.all(nu[:, 0, 21:] == 0)


def _log_layer(n, depth=0.2, g=0.49, k_s=0.01):
    """The steady flow of a column of water under a lid over a rough floor with the
    mixing-length eddy viscosity: its u on the faces, and the log law there."""
    cfg = sj.Config((2, 2, n), boundaries=(scenes.PERIODIC, scenes.PERIODIC, ("no_slip", "free_slip")),
                    les=True, mixing_length=True)
    dx = depth / n
    u_star = math.sqrt(g * depth)
    top = u_star / KARMAN * math.log(depth / (k_s / 30))
    nu_t = KARMAN * u_star * depth / 4
    p = sj.make_params(cfg, dx=dx, dt=min(0.05 * dx**2 / nu_t, 0.2 * dx / (2 * top)), rho=1000.0, mu=1e-3,
                       gravity=(g, 0.0, 0.0))
    heights = tuple(np.where(np.arange(cfg.face_shape(c)[2]) == 0, dx / 2, 0.0) * np.ones(cfg.face_shape(c))
                    for c in range(2))
    p = dataclasses.replace(p, bed_roughness=jnp.asarray(k_s), bed_wall=tuple(jnp.asarray(h) for h in heights),
                            bed_fraction=jnp.zeros(cfg.shape))
    z = (np.arange(n) + 0.5) * dx
    log_law = u_star / KARMAN * np.log(z / (k_s / 30))
    s0 = sj.init_state(cfg, p, lambda x, y, zz: (u_star / KARMAN * jnp.log(zz / (k_s / 30)), 0 * x, 0 * x))
    steps = int(8 * depth**2 / nu_t / float(p.dt))
    step = sj.make_step(cfg)
    s = sj.rollout(step, s0, p, steps, chunk=steps)
    drift = float(jnp.max(jnp.abs(step(s, p).u[0] - s.u[0]))) / float(p.dt)
    return np.asarray(s.u[0][0, 0]), log_law, drift


@pytest.mark.slow              # about 40 s: two grids run to a steady state
def test_the_mixing_length_over_a_rough_floor_holds_the_log_law_at_every_grid():
    """Under a lid, tau = g (H - z) and nu_m = kappa u* z (1 - z / H) give dU/dz = u* / (kappa
    z) over the whole depth: the steady flow is the log law u* / kappa ln(z / z0), u* =
    sqrt(g H), the wall law's at the first face. Run to a steady state from it at 12 and 16
    cells, the first face keeps the law exactly and the flow above runs faster by the same
    part at both (about 4 % of the mean: 3.5, 3.9, 4.1, 4.4 and 4.5 % at 8, 12, 16, 24 and 32
    cells): the eddy viscosity of the cells beside the first face reaches its edges as the
    harmonic mean of the two cells' (``fluid.diffusion``), 0.75 kappa u* dx on the first edge
    against the law's kappa u* dx, a departure fixed in the log layer's own units."""
    means = []
    for n in (12, 16):
        u, law, drift = _log_layer(n)
        means.append(u.mean() / law.mean() - 1)
        print(f"{n} cells: mean velocity {u.mean():.4f} m/s against the log law's {law.mean():.4f} "
              f"({100 * means[-1]:+.2f} %), first face {u[0] / law[0] - 1:+.1e}, |du/dt| {drift:.1e} m/s^2")
        assert drift < 1e-4 * 0.49
        np.testing.assert_allclose(u[0], law[0], rtol=1e-5)
    assert 0 < means[0] < 0.05 and 0 < means[1] < 0.05
    assert abs(means[1] - means[0]) < 0.005
