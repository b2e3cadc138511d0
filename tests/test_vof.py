"""Free surface: VOF transport (6) and the one-fluid water-air mixture (4)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stonejax as sj
from stonejax.fluid.plic import _sorted3, plane_alpha, plane_volume
from stonejax.fluid.vof_cases import reversed_vortex

SCHEMES = ["plic", "thinc", "donor_acceptor"]
WALL, P = ("no_slip", "no_slip"), ("periodic", "periodic")


def test_sorting_network_gives_the_sorted_components_exactly():
    rng = np.random.default_rng(2)
    m = rng.normal(size=(500, 3))
    m[:100, 1] = m[:100, 0]                     # ties
    m[100:150] = 0.0
    m[150:200, 2] = -0.0
    got = np.stack([np.asarray(c) for c in _sorted3(jnp.asarray(m))], axis=-1)
    np.testing.assert_array_equal(got, np.sort(m, axis=-1))


def test_plane_volume_against_sampling():
    rng = np.random.default_rng(1)
    pts = rng.random((400_000, 3))
    for k in range(40):
        m = rng.normal(size=3)
        if k % 3 == 0:
            m[k % 3] = 0.0  # 2-D interfaces
        if k % 5 == 0:
            m[:2] = 0.0  # 1-D
        alpha = rng.uniform(np.minimum(m, 0).sum(), np.maximum(m, 0).sum())
        v = float(plane_volume(jnp.asarray(m), jnp.asarray(alpha)))
        assert abs(v - float((pts @ m <= alpha).mean())) < 5e-3  # 3 sigma of the sampling
        assert float(plane_volume(jnp.asarray(m), plane_alpha(jnp.asarray(m), jnp.asarray(v)))) == pytest.approx(v, abs=1e-12)


def test_plane_alpha_inverts_the_volume_in_every_region_and_at_its_borders():
    """``plane_alpha``'s closed form and Newton step: V(alpha(f)) = f to 1e-13 (all but 1 in 1000,
    those to 1e-11) for random normals
    (with one or two components zero, equal components, either sign) at random f, at f just
    either side of each region border of the sorted normal (m1^2 / 6 m2 m3, ... where the
    closed form changes branch) and of 1/2; d alpha / d f = 1 / (dV / d alpha)."""
    rng = np.random.default_rng(3)
    m = rng.normal(size=(3000, 3))
    m[::3, 0] = 0.0
    m[::5, :2] = 0.0
    m[::7, 1] = m[::7, 2]
    f = rng.uniform(0.0, 1.0, 3000)
    ms = np.sort(np.abs(m) / np.abs(m).sum(1, keepdims=True), axis=1)
    m1, m2, m3 = ms.T
    with np.errstate(divide="ignore", invalid="ignore"):
        v1 = np.where(m1 > 0, m1 ** 2 / (6 * m2 * m3), 0.0)
        v2 = v1 + (m2 - m1) / (2 * m3)
        v3 = np.where(m3 < m1 + m2, (m3 ** 2 * (3 * (m1 + m2) - m3) + m1 ** 2 * (m1 - 3 * m3)
                                     + m2 ** 2 * (m2 - 3 * m3)) / (6 * m1 * m2 * m3), (m1 + m2) / (2 * m3))
    borders = np.concatenate([v1, v2, v3, np.full(3000, 0.5)])
    mb = np.concatenate([m] * 4)
    fs = [f, 1 - f]
    for sign in (-1, 1):
        fb = borders + sign * 1e-9
        keep = (fb > 1e-12) & (fb < 1 - 1e-12)
        fs.append(fb)
    mm = np.concatenate([m, m, mb[keep], mb])
    ff = np.concatenate([f, 1 - f, fs[2][keep], fs[3]])
    keep = (ff > 1e-12) & (ff < 1 - 1e-12)
    mm, ff = jnp.asarray(mm[keep]), jnp.asarray(ff[keep])
    alpha = jax.jit(plane_alpha)(mm, ff)
    err = np.asarray(jnp.abs(plane_volume(mm, alpha) - ff))
    # the volume's own round-off: with m1 ~ 1e-5 its formulas divide by m1 m2 m3 (2e-12 here)
    assert err.max() < 1e-11 and np.mean(err > 1e-13) < 1e-3
    dadf = jax.vmap(jax.grad(plane_alpha, argnums=1))(mm[:500], ff[:500])
    dvda = jax.vmap(jax.grad(plane_volume, argnums=1))(mm[:500], alpha[:500])
    np.testing.assert_allclose(np.asarray(dadf) * np.asarray(dvda), 1.0, rtol=1e-10)


def _slosh(scheme, n=(16, 1, 8), steps=10_000, advection="auto"):
    cfg = sj.Config(n, boundaries=(WALL, P, WALL), free_surface=True, vof=scheme, advection=advection,
                    pressure_solver=sj.MGPCG(rtol=1e-8))
    dx = 0.02
    x, _, z = sj.grid.cell_coordinates(cfg, dx)
    surface = 0.08 + 0.3 * (x - 0.16)  # tilted, cutting cells at all fractions
    f0 = jnp.clip((surface - (z - dx / 2)) / dx, 0.0, 1.0)
    p = sj.make_params(cfg, dx=dx, dt=2e-4, rho=1000.0, mu=1e-3, rho_g=1.2, mu_g=1.8e-5)
    s = sj.init_state(cfg, p, liquid=f0)
    return f0, sj.rollout(sj.make_step(cfg), s, p, steps, chunk=2500)


@pytest.mark.parametrize("scheme", ["plic", "thinc", pytest.param("donor_acceptor", marks=pytest.mark.xfail(
    strict=True, reason="split donor-acceptor overshoots [0, 1] by about 1e-7 (volume is still conserved "
                        "to 1e-14): its downwind acceptor value is not consistent with the dilatation term"))])
def test_sloshing_tank_conserves_liquid_and_stays_bounded(scheme):
    f0, out = _slosh(scheme)
    drift = abs(float(jnp.sum(out.f)) - float(jnp.sum(f0))) / float(jnp.sum(f0))
    lo, hi = float(jnp.min(out.f)), float(jnp.max(out.f))
    speed = max(float(jnp.max(jnp.abs(c))) for c in out.u)
    print(f"{scheme}: 10^4 steps, relative volume drift {drift:.2e}, f in [{lo:.2e}, 1 + {hi - 1:.2e}], "
          f"max |u| {speed:.3f} m/s")
    assert drift <= 1e-12 and lo >= -1e-12 and hi <= 1 + 1e-12
    assert speed > 0.05  # the surface did slosh


def test_central_advection_fails_at_the_water_air_jump():
    """Where the method fails: non-dissipative central advection of momentum across a
    density jump of 830 lets the air velocity grow; the run stops itself with the error bits
    (hence Config(advection="auto") takes the bounded Koren scheme with a free surface)."""
    assert isinstance(sj.Config((8, 1, 8), free_surface=True).advection, sj.Koren)
    with pytest.raises(sj.SimulationError, match="advective CFL") as e:
        _slosh("plic", advection="central", steps=8000)
    print(f"central advection, sloshing tank: stopped at step {e.value.step}; peaks {e.value.where}")
    assert 1000 < e.value.step < 8000
    assert "in air" in e.value.where            # the error says where: the light phase ran away


def test_hydrostatic_water_under_air():
    n_z, dx, depth = 16, 0.01, 0.10
    cfg = sj.Config((4, 4, n_z), boundaries=(WALL, WALL, WALL), free_surface=True)
    _, _, z = sj.grid.cell_coordinates(cfg, dx)
    f0 = (z < depth).astype(float)
    p = sj.make_params(cfg, dx=dx, dt=1e-3, rho=1000.0, mu=8.9e-4, rho_g=1.2, mu_g=1.8e-5)
    out = sj.rollout(sj.make_step(cfg), sj.init_state(cfg, p, liquid=f0), p, 1000)
    speed = max(float(jnp.max(jnp.abs(c))) for c in out.u)
    g = 9.81
    dp = float(out.p[2, 2, 0] - out.p[2, 2, -1])  # bottom cell centre minus top cell centre
    height = n_z * dx
    expect = 1000.0 * g * (depth - dx / 2) + 1.2 * g * (height - depth - dx / 2)
    print(f"hydrostatic: max |u| = {speed:.2e} m/s, bottom-top pressure {dp:.4f} Pa (analytic {expect:.4f})")
    assert float(out.t) == pytest.approx(1.0)
    assert speed <= 1e-6
    assert dp == pytest.approx(expect, rel=1e-3)
    # f moves only by the divergence the pressure solve leaves (velocities of 1e-8 m/s)
    assert float(jnp.max(jnp.abs(out.f - f0))) <= 1e-9


REVERSED_32 = {"plic": 0.060158, "thinc": 0.059541, "donor_acceptor": 0.068825}   # measured L1, float64


@pytest.mark.parametrize("scheme", SCHEMES)
def test_reversed_vortex_coarse(scheme):
    """Time-reversed single vortex at N = 32 (the slow test runs 64 and 128): each scheme's L1
    error as measured (``benchmarks/results/vof_accuracy_cpu2.txt``) within 1 %, its volume
    kept to round-off and its fraction in [0, 1]; Basilisk's PLIC gives 0.0609."""
    (f0, f1), _ = reversed_vortex(32, scheme)
    l1 = float(np.abs(f1 - f0).mean())
    print(f"reversed vortex N=32 {scheme}: L1 = {l1:.6f} (Basilisk PLIC 0.0609)")
    assert l1 == pytest.approx(REVERSED_32[scheme], rel=0.01)
    assert f1.min() >= -1e-12 and f1.max() <= 1 + 1e-12
    assert abs(f1.sum() - f0.sum()) <= 1e-12 * f0.sum()


def test_bad_free_surface_input():
    cfg = sj.Config((8, 4, 8), boundaries=(("inflow", "outflow"), WALL, ("no_slip", "outflow")), free_surface=True)
    p = sj.make_params(cfg, dx=0.1, dt=1e-3, inflow={"x-": 1.0})
    with pytest.raises(ValueError, match=r"liquid: values must be in \[0, 1\]; got range \[-0.5"):
        sj.init_state(cfg, p, liquid=np.full((8, 4, 8), -0.5))
    with pytest.raises(ValueError, match=r"inflow_fraction\['x-'\]: values in \[2, 2\]; must be in \[0, 1\]"):
        sj.make_params(cfg, dx=0.1, dt=1e-3, inflow={"x-": 1.0}, inflow_fraction={"x-": 2.0})
    with pytest.raises(ValueError, match=r"depth = 1.5: must be in \(0, 0.8"):
        sj.inflow_fraction_for_depth(cfg, 0.1, "x-", 1.5)
    with pytest.raises(ValueError, match="liquid: given, but Config.free_surface is False"):
        sj.init_state(sj.Config((8, 8, 8)), sj.make_params(sj.Config((8, 8, 8)), dx=0.1, dt=1e-3), liquid=np.ones((8, 8, 8)))
    with pytest.raises(ValueError, match="Config.vof = 'youngs'"):
        sj.Config((8, 8, 8), free_surface=True, vof="youngs")


def test_full_of_water_pays_nothing_for_vof():
    full = sj.Config((8, 8, 8))
    assert full.constant_density and isinstance(full.pressure_solver, sj.FFTSolve)
    p = sj.make_params(full, dx=0.1, dt=1e-3)
    assert sj.init_state(full, p).f is None
    free = sj.Config((8, 8, 8), free_surface=True)
    assert not free.constant_density and isinstance(free.pressure_solver, sj.MGPCG)


def _plane_fractions(shape, m, c0):
    """Exact cell fractions of the half-space m . x <= c0 (x in cell units)."""
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), axis=-1)
    alpha = c0 - idx @ np.asarray(m, float)
    return np.asarray(plane_volume(jnp.broadcast_to(jnp.asarray(m, float), shape + (3,)), jnp.asarray(alpha)))


@pytest.mark.parametrize("m", [(0.25, 0.1, 1.0), (0.35, 0.0, 1.0), (1.0, 0.3, -0.2), (0.2, -1.0, 0.25)])
def test_mixed_youngs_centred_normal_is_exact_for_planes(m):
    """The centred-column estimate recovers a plane's normal to round-off where the plane
    crosses the block's columns; Youngs' smoothed differences do not."""
    from stonejax.fluid.vof import _interface_gradient, _pad_fraction

    shape = (12, 12, 12)
    kinds = (("free_slip",) * 2,) * 3
    m = np.asarray(m) / np.linalg.norm(m)
    f = _plane_fractions(shape, m, float(m @ np.full(3, 6.0)))
    fp = _pad_fraction(jnp.asarray(f), kinds, {}, 2)
    inner = tuple(slice(3, n - 3) for n in shape)
    cut = (f[inner] > 1e-9) & (f[inner] < 1 - 1e-9)
    errors = {}
    for normal in ("youngs", "myc"):
        g = np.stack([np.asarray(c)[1:-1, 1:-1, 1:-1][inner] for c in _interface_gradient(normal, fp, shape, kinds)], -1)
        n = -g[cut] / np.linalg.norm(g[cut], axis=-1, keepdims=True)
        errors[normal] = float(np.abs(n - m).max())
    print(f"normal {np.round(m, 3)}: max error Youngs {errors['youngs']:.1e}, mixed {errors['myc']:.1e}")
    assert errors["myc"] <= 1e-10 and errors["youngs"] > 1e-3


def test_plic_translates_a_plane_exactly():
    """Split PLIC transport of a plane by a uniform oblique velocity: with an exact normal
    every sweep moves the exact plane, so the fractions stay exact (compared where the
    walls' influence, at most 4 cells a step, has not reached)."""
    n, steps, u = 64, 4, (0.3, 0.2)
    m = np.array([0.3, 1.0, 0.0]) / np.hypot(0.3, 1.0)
    shape = (n, n, 1)
    kinds = (("free_slip",) * 2, ("free_slip",) * 2, ("periodic",) * 2)
    c0 = float(m @ np.array([n / 2, n / 2, 0.0]))
    f = jnp.asarray(_plane_fractions(shape, m, c0))
    vel = (jnp.full((n + 1, n, 1), u[0]), jnp.full((n, n + 1, 1), u[1]), jnp.zeros(shape))
    advect = jax.jit(sj.fluid.vof.advect_fraction, static_argnums=(0, 5))
    for k in range(steps):
        f = advect(sj.fluid.vof.PLIC(), f, vel, 1.0, 1.0, kinds, {}, k % 2 == 1)
    exact = _plane_fractions(shape, m, c0 + steps * (m[0] * u[0] + m[1] * u[1]))
    inner = (slice(18, n - 18), slice(18, n - 18))
    assert float(np.abs(np.asarray(f)[inner] - exact[inner]).max()) <= 1e-9


@pytest.mark.parametrize("scheme", SCHEMES)
def test_a_float32_sweep_follows_the_float64_one(scheme):
    """A ball (fractions by 8^3 sub-samples, down to 2e-3 at its rim; ten empty and ten full
    cells set to 3e-8 and 1 - 3e-8) carried 4 steps by a uniform oblique velocity in a
    periodic box, in float32 and in float64: the float32 fractions are finite and within 1e-5
    of the float64 ones (THINC gave NaN in float32 before its tanh was clipped by a margin
    the dtype resolves)."""
    n = 16
    f0 = _ball(n)
    rng = np.random.default_rng(0)
    f0.flat[rng.choice(np.flatnonzero(f0 == 1), 10, replace=False)] = 1 - 3e-8
    f0.flat[rng.choice(np.flatnonzero(f0 == 0), 10, replace=False)] = 3e-8
    flux = {"plic": sj.fluid.vof.PLIC(), "thinc": sj.fluid.vof.THINC(),
            "donor_acceptor": sj.fluid.vof.DonorAcceptor()}[scheme]
    kinds = (P, P, P)
    advect = jax.jit(sj.fluid.vof.advect_fraction, static_argnums=(0, 5))
    out = {}
    for dtype in (jnp.float64, jnp.float32):
        vel = tuple(jnp.full((n, n, n), c, dtype) for c in (0.21, 0.13, -0.17))
        f = jnp.asarray(f0, dtype)
        for k in range(4):
            f = advect(flux, f, vel, 1.0, 1.0, kinds, {}, k % 2 == 1)
        assert f.dtype == dtype
        out[dtype] = np.asarray(f, np.float64)
    err = float(np.abs(out[jnp.float32] - out[jnp.float64]).max())
    print(f"{scheme}: float32 against float64 after 4 steps, max |df| = {err:.1e}")
    assert np.isfinite(out[jnp.float32]).all() and err <= 1e-5


def _ball(n=16, centre=(7.6, 8.3, 8.1), radius=5.2, s=8):
    """Liquid fractions of a ball (in cell units) on n^3 cells, from s^3 sub-samples a cell."""
    x = (np.arange(n * s) + 0.5) / s
    X, Y, Z = np.meshgrid(x, x, x, indexing="ij")
    inside = (X - centre[0]) ** 2 + (Y - centre[1]) ** 2 + (Z - centre[2]) ** 2 < radius**2
    return inside.reshape(n, s, n, s, n, s).mean(axis=(1, 3, 5))


def test_plic_gathers_its_mixed_faces_with_the_values_gradient_and_vmap_of_every_face():
    """PLIC computes the geometry on the mixed donors' faces gathered (when they are at most
    ``gather_share`` of the faces) or at every face: the same fractions after a step, the
    same gradient of a sweep with respect to f, and under vmap (where ``lax.cond`` computes
    both) the same as one at a time; a field with more mixed cells than the share takes the
    every-face branch."""
    ball = jnp.asarray(_ball())                          # 450 of 4096 cells mixed: 11 %
    noisy = jnp.asarray(np.random.default_rng(1).uniform(0.0, 1.0, ball.shape))   # all mixed
    vel = tuple(jnp.full(ball.shape, c) for c in (0.21, 0.13, -0.17))
    kinds = (P, P, P)
    gather, every = sj.fluid.vof.PLIC(), sj.fluid.vof.PLIC(gather_share=0.0)
    assert gather.gather_share == 0.25 and float(jnp.mean((ball > 0) & (ball < 1))) < 0.25
    step = {s: jax.jit(lambda f, s=s: sj.fluid.vof.advect_fraction(s, f, vel, 1.0, 1.0, kinds, {}, False))
            for s in (gather, every)}
    for f0 in (ball, noisy):
        assert float(jnp.max(jnp.abs(step[gather](f0) - step[every](f0)))) <= 1e-15
    batched = jax.jit(jax.vmap(step[gather]))(jnp.stack([ball, noisy]))
    assert float(jnp.max(jnp.abs(batched[0] - step[every](ball)))) <= 1e-15
    assert float(jnp.max(jnp.abs(batched[1] - step[every](noisy)))) <= 1e-15
    weight = jnp.asarray(np.random.default_rng(2).normal(size=ball.shape))
    dil, res = (ball >= 0.5).astype(ball.dtype), jnp.zeros_like(ball)
    sweep = lambda s: lambda f: jnp.sum(weight * sj.fluid.vof._sweep(s, f, vel[0], dil, 0, kinds, {}, res))
    grads = [jax.jit(jax.grad(sweep(s)))(ball) for s in (gather, every)]
    assert float(jnp.max(jnp.abs(grads[0]))) > 0.1
    assert float(jnp.max(jnp.abs(grads[0] - grads[1]))) <= 1e-12
    with pytest.raises(ValueError, match=r"PLIC.gather_share = 1.5: must be in \[0, 1\]"):
        sj.fluid.vof.PLIC(gather_share=1.5)
