"""SMAC projection (P) with variable density: divergence, solver agreement, multigrid
convergence independent of the grid and of the channel's length, the coarse operators
against P^T A P, and implicit gradients."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stonejax as sj
from stonejax.boundaries import apply_velocity_bc
from stonejax.fluid.pressure import (PoissonOperator, _prolong_cells, _restrict_cells,
                                     _restrict_faces, coarsen_shape, level_shapes, pcg, project)
from stonejax.ops import cell_to_faces, divergence, gradient

P, W = ("periodic", "periodic"), ("no_slip", "no_slip")
KINDS = {
    "periodic": (P, P, P),
    "walls": (W, W, W),
    "channel": (("inflow", "outflow"), ("free_slip", "free_slip"), ("no_slip", "no_slip")),
}


def _density(cfg, dx, jump=1000.0, stone=2.65):
    x, y, z = sj.grid.cell_coordinates(cfg, dx)
    L = cfg.shape[0] * dx
    rho = jnp.where(x + 0.3 * y + 0.2 * z > 0.75 * L, jump, 1.0)  # tilted plane
    inside = (x - 0.4 * L) ** 2 + (y - 0.5 * L) ** 2 + (z - 0.5 * L) ** 2 < (0.15 * L) ** 2
    return jnp.where(inside, stone * rho, rho)


def _problem(n, kinds, solver):
    cfg = sj.Config((n, n, n), boundaries=kinds, pressure_solver=solver, solid_field=True)
    dx = 1.0 / n
    inflow = {"x-": jnp.ones((n, n))} if kinds[0][0] == "inflow" else {}
    u = tuple(jax.random.normal(jax.random.PRNGKey(c), cfg.face_shape(c)) for c in range(3))
    u = apply_velocity_bc(u, kinds, inflow)
    beta = tuple(1.0 / r for r in cell_to_faces(_density(cfg, dx), kinds))
    return cfg, dx, u, beta


@pytest.mark.parametrize("case", sorted(KINDS))
def test_projection_divergence_free_with_density_jumps(case):
    cfg, dx, u, beta = _problem(32, KINDS[case], sj.MGPCG(rtol=1e-13))
    un, phi, st = jax.jit(lambda u, b: project(cfg.pressure_solver, u, b, cfg.boundaries, dx, 0.01))(u, beta)
    div = float(jnp.max(jnp.abs(divergence(un, cfg.boundaries, dx)))) * dx
    print(f"{case}: max|div u| dx = {div:.2e} after {int(st.iterations)} MG-PCG iterations")
    assert bool(st.converged) and div <= 1e-10
    if case == "channel":  # all that comes in leaves through the outflow face
        assert float(jnp.sum(un[0][-1])) == pytest.approx(float(jnp.sum(un[0][0])), rel=1e-10)


@pytest.mark.parametrize("case", ["channel", pytest.param("walls", marks=pytest.mark.slow)])
def test_multigrid_iterations_grow_at_most_two_from_32_to_64(case):
    its = {}
    for n in (32, 64):
        cfg, dx, u, beta = _problem(n, KINDS[case], sj.MGPCG(rtol=1e-8))
        _, _, st = jax.jit(lambda u, b: project(cfg.pressure_solver, u, b, cfg.boundaries, dx, 0.01))(u, beta)
        assert bool(st.converged)
        its[n] = int(st.iterations)
    print(f"{case}: MG-PCG iterations to 1e-8: 32^3 {its[32]}, 64^3 {its[64]}")
    assert its[64] - its[32] <= 2


def _dense(apply, shape):
    """The matrix of a linear map on cell fields of ``shape``, column by column."""
    n = int(np.prod(shape))
    cols = jax.vmap(lambda e: apply(e.reshape(shape)).ravel())(jnp.eye(n))
    return np.asarray(cols).T


@pytest.mark.parametrize("kinds", [
    (P, P, P),
    (("inflow", "outflow"), ("free_slip", "no_slip"), ("no_slip", "free_slip")),
    (("outflow", "outflow"), P, ("no_slip", "outflow")),
])
def test_operator_is_minus_the_divergence_of_beta_times_the_face_gradient(kinds):
    """A x = -div(beta grad x) with the projection's own face gradient and divergence, on
    every boundary kind: Neumann at walls and inflow, phi = 0 on outflow faces, wrapped
    on periodic axes (the operator's neighbours and the gradient's ghosts agree)."""
    shape, dx = (6, 5, 4), 0.1
    rng = np.random.default_rng(4)
    beta = tuple(jnp.asarray(rng.uniform(0.5, 2.0, s)) for s in
                 (tuple(n + (a == d and kinds[d][0] != "periodic") for a, n in enumerate(shape))
                  for d in range(3)))
    x = jnp.asarray(rng.normal(size=shape))
    op = PoissonOperator.from_faces(beta, dx, kinds, shape)
    g = gradient(x, kinds, dx)
    want = -divergence(tuple(b * gi for b, gi in zip(beta, g)), kinds, dx)
    np.testing.assert_allclose(op(x), want, rtol=1e-12, atol=1e-10)


@pytest.mark.parametrize("case", sorted(KINDS))
def test_coarse_operator_is_the_halved_galerkin_product_on_odd_grids(case):
    """On an odd grid (5, 3, 7) the coarse operator of each axis's faces equals P^T A_d P,
    halved where that axis coarsens, for piecewise-constant P with an unpaired end cell."""
    kinds, fine = KINDS[case], (5, 3, 7)
    coarse = coarsen_shape(fine)
    assert coarse == (3, 2, 4)
    rho = jnp.exp(jax.random.normal(jax.random.PRNGKey(3), fine))
    beta = tuple(1.0 / r for r in cell_to_faces(rho, kinds))
    P = _dense(lambda e: _prolong_cells(e, fine, coarse), coarse)
    R = _dense(lambda r: _restrict_cells(r, fine, coarse), fine)
    np.testing.assert_array_equal(R, P.T)  # restriction is the transpose of prolongation
    assert np.all(P.sum(axis=1) == 1.0)  # every fine cell lies in one aggregate
    for d in range(3):
        only = tuple(beta[a] if a == d else 0.0 * beta[a] for a in range(3))
        A = _dense(PoissonOperator.from_faces(only, 0.1, kinds, fine), fine)
        cb = tuple(_restrict_faces(only[a], fine, coarse, kinds, a) for a in range(3))
        Ac = _dense(PoissonOperator.from_faces(cb, 0.1, kinds, coarse), coarse)
        np.testing.assert_allclose(Ac, 0.5 * P.T @ A @ P, rtol=1e-13, atol=1e-12)
        assert np.abs(Ac).max() > 0


def test_level_shapes_keep_coarse_cells_within_aspect_two():
    # the paper's channel at 0.01 m cells: odd axes coarsen, and the long axis goes on alone
    # once the others are one cell thick
    shapes = level_shapes((3800, 100, 38))
    assert shapes[:4] == [(3800, 100, 38), (1900, 50, 19), (950, 25, 10), (475, 13, 5)]
    assert shapes[-1] == (8, 1, 1)
    for s in shapes:
        widths = [f / n for f, n in zip(shapes[0], s) if n > 1]
        assert max(widths) <= 2.2 * min(widths), s
    assert level_shapes((8, 8, 8), levels=5) == [(8, 8, 8), (4, 4, 4), (2, 2, 2)]


@pytest.mark.slow              # three channels up to 475 cells long: 30-60 s
def test_multigrid_iterations_do_not_grow_with_an_odd_channel_length():
    """A water layer under air (density ratio 830) in channels of 120 to 475 cells, 10 x 10
    across: the iterations to 1e-8 stay within 2 of each other (10, 11, 11). Coarsening only
    the even axes stopped at 15 x 5 x 5, 237 x 5 x 5 and 475 x 5 x 5 and took 21, 66 and
    118."""
    kinds = KINDS["channel"]
    its = {}
    for nx in (120, 237, 475):
        shape = (nx, 10, 10)
        cfg = sj.Config(shape, boundaries=kinds, pressure_solver=sj.MGPCG(rtol=1e-8), solid_field=True)
        u = tuple(jax.random.normal(jax.random.PRNGKey(c), cfg.face_shape(c)) for c in range(3))
        u = apply_velocity_bc(u, kinds, {"x-": jnp.ones(shape[1:])})
        z = (jnp.arange(shape[2]) + 0.5) / shape[2]
        rho = jnp.broadcast_to(jnp.where(z < 0.6, 1000.0, 1.2), shape)
        beta = tuple(1.0 / r for r in cell_to_faces(rho, kinds))
        _, _, st = jax.jit(lambda u, b: project(cfg.pressure_solver, u, b, kinds, 0.01, 0.001))(u, beta)
        assert bool(st.converged)
        its[nx] = int(st.iterations)
    print("MG-PCG iterations to 1e-8 against the channel's length in cells:", its)
    assert max(its.values()) - min(its.values()) <= 2 and max(its.values()) <= 20


def test_solvers_agree():
    n = 16
    cfg = sj.Config((n, n, n))
    dx = 1.0 / n
    u = tuple(jax.random.normal(jax.random.PRNGKey(c + 7), (n, n, n)) for c in range(3))
    beta = (1e-3,) * 3
    sols = {}
    for solver in (sj.FFTSolve(), sj.MGPCG(rtol=1e-12), sj.JacobiPCG(rtol=1e-12)):
        un, phi, st = project(solver, u, beta, cfg.boundaries, dx, 0.01)
        sols[type(solver).__name__] = phi
        assert float(jnp.max(jnp.abs(divergence(un, cfg.boundaries, dx)))) * dx < 1e-10
    scale = float(jnp.max(jnp.abs(sols["FFTSolve"])))
    for name in ("MGPCG", "JacobiPCG"):
        assert float(jnp.max(jnp.abs(sols[name] - sols["FFTSolve"]))) <= 1e-9 * scale


def test_a_singular_solve_converges_when_round_off_leaves_a_constant_in_A_p():
    """The recurrence r <- r - alpha A p of CG carries whatever constant round-off leaves in
    A p; on a singular (all-periodic) problem no iteration can remove it, so pcg keeps r at
    zero mean. Here the operator adds a constant of 1e-6 of |A p| on purpose: without the
    projection the residual stalls near 1e-3 (400 iterations); with it the solve converges,
    in the operator without the constant too."""
    n = 16
    exact = PoissonOperator.from_faces((1.0, 1.0, 1.0), 1.0 / n, (P, P, P), (n, n, n))

    class Drifting:
        singular = True

        def __call__(self, v):
            y = exact(v)
            return y + 1e-6 * jnp.sqrt(jnp.mean(y * y))

    b = jax.random.normal(jax.random.PRNGKey(0), (n, n, n))
    inv = 1.0 / exact.diagonal()
    x, stats = pcg(Drifting(), b, lambda r: inv * r, 1e-10, 0.0, 400)
    assert bool(stats.converged) and int(stats.iterations) < 100
    b0 = b - jnp.mean(b)
    assert float(jnp.linalg.norm(b0 - exact(x)) / jnp.linalg.norm(b0)) < 1e-9


def richardson_fd(f, x0, h):
    """Central difference extrapolated to O(h^4): with a density ratio of 1000 the solve's
    round-off limits how small h can be, so a larger h with extrapolation is used."""
    d = lambda h: (f(x0 + h) - f(x0 - h)) / (2 * h)
    return (4 * d(h / 2) - d(h)) / 3


@pytest.mark.parametrize("case", [pytest.param("walls", marks=pytest.mark.slow), "channel"])   # walls: 39 s
def test_gradient_wrt_density_matches_finite_difference(case):
    n = 16
    kinds = KINDS[case]
    cfg = sj.Config((n, n, n), boundaries=kinds, pressure_solver=sj.MGPCG(rtol=1e-13), solid_field=True)
    dx = 1.0 / n
    _, _, u, _ = _problem(n, kinds, cfg.pressure_solver)
    weight = jax.random.normal(jax.random.PRNGKey(9), cfg.face_shape(2))

    def loss(stone_density):
        rho = _density(cfg, dx, jump=1000.0, stone=stone_density)
        beta = tuple(1.0 / r for r in cell_to_faces(rho, kinds))
        un, phi, _ = project(cfg.pressure_solver, u, beta, kinds, dx, 0.01)
        return jnp.sum(weight * un[2]) + 1e-6 * jnp.sum(phi * jnp.sin(jnp.arange(n)))

    x0 = 2.65
    g = jax.jit(jax.grad(loss))(x0)
    fd = richardson_fd(jax.jit(loss), x0, 0.04)
    print(f"{case}: dL/drho_s = {float(g):.10e}, central FD {float(fd):.10e}")
    assert float(g) == pytest.approx(float(fd), rel=1e-6)
    assert float(jax.jit(loss)(x0)) == pytest.approx(float(loss(x0)), rel=1e-12)  # jit equals eager


def test_gradient_through_fluid_step_wrt_viscosity():
    """Reverse mode through several steps (checkpointed scan, implicit solves) equals FD."""
    from stonejax import scenes
    cfg, p, s = scenes.lid_driven_cavity(8, 100.0, pressure_solver=sj.MGPCG(rtol=1e-13))
    step = sj.make_step(cfg)

    def loss(mu):
        import equinox as eqx
        q = eqx.tree_at(lambda q: q.mu_l, p, mu)
        out = sj.scan_steps(step, s, q, 10)
        return jnp.sum(out.u[0] ** 2) + jnp.sum(out.u[1] * out.u[1] ** 2)

    mu0, h = float(p.mu_l), 1e-6 * float(p.mu_l)
    g = jax.jit(jax.grad(loss))(mu0)
    fd = (loss(mu0 + h) - loss(mu0 - h)) / (2 * h)
    assert float(g) == pytest.approx(float(fd), rel=1e-6)


@pytest.mark.parametrize("tiny", [1e-12, 1e-18])
def test_a_float32_solve_of_a_nearly_divergence_free_field_converges_as_the_unscaled_one(tiny):
    """CG's scalars (r.z, p.Ap) scale with the square of the right-hand side: for a nearly
    divergence-free float32 field they would fall into float32's subnormals (a channel's
    spin-up reached 1e-36 at ||b|| = 1.5e-10 and diverged there). pcg iterates on b / ||b||,
    so the solve of a field scaled by ``tiny`` takes the unscaled one's iterations and gives
    its correction times ``tiny``."""
    cfg, dx, u, beta = _problem(16, KINDS["walls"], sj.MGPCG())
    u32 = tuple(c.astype(jnp.float32) for c in u)
    beta32 = tuple(c.astype(jnp.float32) for c in beta)
    _, phi, st = project(sj.MGPCG(), u32, beta32, cfg.boundaries, jnp.float32(dx), jnp.float32(0.01))
    small = tuple(c * jnp.float32(tiny) for c in u32)
    _, phi_s, st_s = project(sj.MGPCG(), small, beta32, cfg.boundaries, jnp.float32(dx), jnp.float32(0.01))
    print(f"\niterations {int(st.iterations)} / {int(st_s.iterations)}, residuals {float(st.residual):.2e} / "
          f"{float(st_s.residual):.2e}")
    assert phi_s.dtype == jnp.float32 and bool(st.converged) and bool(st_s.converged)
    assert int(st_s.iterations) == int(st.iterations)
    np.testing.assert_allclose(np.asarray(phi_s, float) / tiny, np.asarray(phi, float),
                               atol=1e-5 * float(jnp.max(jnp.abs(phi))))
