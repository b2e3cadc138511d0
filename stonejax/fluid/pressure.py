"""SMAC pressure projection with a variable-density pressure equation.

The SMAC step of the paper's scheme for (1)-(2): after the predictor gives u*, the
pressure correction phi solves

    div( (1/rho) grad phi ) = div u* / dt,                                   (P)

then u = u* - (dt/rho) grad phi is divergence free (1) and P <- P + phi. rho is the cell
density of the one-fluid mixture (4), averaged to faces. Boundary conditions: Neumann at
walls and inflow (their face velocity is fixed), phi = 0 on outflow faces, periodic
otherwise. Without an outflow face the operator is singular (constants); the solve then
works on zero-mean fields and returns the zero-mean solution.

Solvers are small immutable modules with one interface,
``solver.solve(op, b) -> (x, SolveStats)``, for ``A x = b`` with the symmetric positive
(semi-)definite A = -div(beta grad):

``MGPCG``       conjugate gradient preconditioned by one multigrid V-cycle (cell-centred
                pairwise aggregation, odd axes included, of the axes whose cells are not
                already twice as wide as the narrowest; Galerkin face sums on the coarse
                faces; damped-Jacobi smoothing; piecewise-constant transfer). The
                default; grid-independent iteration counts for density ratios of 1000 and
                more, and for long channels of odd cell counts.
``JacobiPCG``   conjugate gradient preconditioned by the diagonal.
``FFTSolve``    exact solve by discrete Fourier transform; constant density, periodic box.

``project`` wraps the solve in ``jax.lax.custom_linear_solve``, so the reverse-mode
gradient through (P) is one more solve with the same (symmetric) operator, and the
iterations are never differentiated.
"""
from __future__ import annotations

import abc
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..boundaries import OUTFLOW, PERIODIC, pressure_sign
from ..ops import divergence, gradient


class SolveStats(NamedTuple):
    iterations: jax.Array  # int32
    residual: jax.Array  # final ||b - A x|| / ||b||
    converged: jax.Array  # bool


class PoissonOperator(eqx.Module):
    """A x = -div(beta grad x) on one grid level, matrix free, as a 7-point stencil.

    Fields:
      beta: per axis, the face coefficient array (stored face shape) or a scalar [m^3/kg].
      lo, hi: per axis, the coefficient of the lower and upper face of every cell (cell
        shape or scalar), precomputed once so an application reads each array once.
    """

    beta: tuple
    lo: tuple
    hi: tuple
    dx: jax.Array
    kinds: tuple = eqx.field(static=True)
    shape: tuple = eqx.field(static=True)

    @classmethod
    def from_faces(cls, beta, dx, kinds, shape):
        lo, hi = [], []
        for d in range(3):
            b = beta[d]
            if jnp.ndim(b) == 0:
                lo.append(b)
                hi.append(b)
            elif kinds[d][0] == PERIODIC:
                lo.append(b)
                hi.append(jnp.roll(b, -1, axis=d))
            else:
                n = shape[d]
                lo.append(jax.lax.slice_in_dim(b, 0, n, axis=d))
                hi.append(jax.lax.slice_in_dim(b, 1, n + 1, axis=d))
        return cls(tuple(beta), tuple(lo), tuple(hi), jnp.asarray(dx), tuple(kinds), tuple(shape))

    @property
    def singular(self) -> bool:
        return not any(OUTFLOW in k for k in self.kinds)

    @property
    def active_axes(self):
        """Axes that couple cells (a periodic axis one cell thick couples nothing)."""
        return tuple(d for d in range(3) if not (self.kinds[d][0] == PERIODIC and self.shape[d] == 1))

    def __call__(self, x):
        out = 0.0
        for d in self.active_axes:
            dn, up = _neighbours(x, d, self.kinds)
            out = out + self.hi[d] * (x - up) + self.lo[d] * (x - dn)
        return out / self.dx**2

    def diagonal(self):
        """Diagonal of A (the Jacobi weights)."""
        dtype = jnp.result_type(self.dx)
        diag = jnp.zeros(self.shape, dtype)
        for d in self.active_axes:
            lo = jnp.broadcast_to(self.lo[d], self.shape).astype(dtype)
            hi = jnp.broadcast_to(self.hi[d], self.shape).astype(dtype)
            if self.kinds[d][0] != PERIODIC:
                # boundary faces weigh 2 at outflow (phi = 0 on the face) and 0 at walls and
                # inflow (Neumann), 1 inside
                n = self.shape[d]
                wl, wh = np.ones(n), np.ones(n)
                wl[0] = 2.0 if self.kinds[d][0] == OUTFLOW else 0.0
                wh[-1] = 2.0 if self.kinds[d][1] == OUTFLOW else 0.0
                r = [-1 if a == d else 1 for a in range(3)]
                lo, hi = lo * wl.reshape(r), hi * wh.reshape(r)
            diag = diag + lo + hi
        return diag / self.dx**2


def _neighbours(x, d, kinds):
    """x[i - 1] and x[i + 1] along axis d: wrapped on a periodic axis; beyond the boundary
    the boundary cell times ``pressure_sign`` (the ghosts of ``ops.gradient``: itself at
    walls and inflow, Neumann; its negative at an outflow, phi = 0 on the face). Each is one
    concatenation of x with a layer, which XLA fuses into the stencil that reads it, where a
    ghost-padded copy of x was written out at every application of the operator."""
    n = x.shape[d]
    first, last = (jax.lax.slice_in_dim(x, i, i + 1, axis=d) for i in (0, n - 1))
    if kinds[d][0] == PERIODIC:
        lo, hi = last, first
    else:
        sign = pressure_sign(kinds)
        lo, hi = sign(d, 0) * first, sign(d, 1) * last
    dn = jnp.concatenate([lo, jax.lax.slice_in_dim(x, 0, n - 1, axis=d)], axis=d)
    up = jnp.concatenate([jax.lax.slice_in_dim(x, 1, n, axis=d), hi], axis=d)
    return dn, up


def _face_shape(shape, kinds, d):
    s = list(shape)
    if kinds[d][0] != PERIODIC:
        s[d] += 1
    return tuple(s)


def _zero_mean(x, singular):
    return x - jnp.mean(x) if singular else x


def _dot(a, b):
    return jnp.sum(a * b)


class PressureSolver(eqx.Module):
    """Solver of A x = b for the pressure operator; returns (x, SolveStats)."""

    @abc.abstractmethod
    def solve(self, op: PoissonOperator, b): ...

    def check_grid(self, shape, kinds) -> None:
        """Raise ValueError if the solver cannot work on this grid."""


def pcg(op, b, precond, rtol, atol, max_iter):
    """Preconditioned conjugate gradient from x = 0; stops at ||r|| <= max(rtol ||b||, atol).
    The iteration keeps the dtype of b (a float32 solve stays float32 with x64 enabled).

    Where the operator is singular (no outflow face: the constants are its null space) the
    residual is kept at zero mean after every update. The sum of A p is zero only to
    round-off, and the recurrence would pile that error up as a constant that no iteration
    can remove: in float32, with the sums taken in another order (the grid in two slabs,
    ``stonejax.sharding``), that alone held the residual at 1e-5 relative, above rtol = 1e-6.
    The iteration solves for b / ||b||, so that its scalars stay far from float32's
    underflow whatever the size of b."""
    singular = op.singular
    b = _zero_mean(b, singular)
    apply_op, apply_pc = op, precond
    op = lambda v: apply_op(v).astype(v.dtype)
    precond = lambda v: apply_pc(v).astype(v.dtype)
    bnorm = jnp.sqrt(_dot(b, b))
    # the iteration runs on b / ||b||: its scalars (r.z, p.Ap) scale with ||b||^2, and in a
    # nearly divergence-free float32 step (||b|| ~ 1e-10) they fell to 1e-36, into the
    # subnormals, where the iteration diverged instead of converging
    scale = jnp.where(bnorm > 0, bnorm, 1.0).astype(b.dtype)
    b = b / scale
    tol = jnp.maximum(rtol * bnorm, atol) / scale
    x = jnp.zeros_like(b)
    r = b
    z = _zero_mean(precond(r), singular)
    p = z
    rz = _dot(r, z)

    def cond(c):
        k, x, r, p, rz = c
        return (k < max_iter) & (jnp.sqrt(_dot(r, r)) > tol)

    def body(c):
        k, x, r, p, rz = c
        q = op(p)
        pq = _dot(p, q)
        alpha = rz / jnp.where(pq == 0, 1.0, pq)
        x = x + alpha * p
        r = _zero_mean(r - alpha * q, singular)
        z = _zero_mean(precond(r), singular)
        rz_new = _dot(r, z)
        p = z + (rz_new / jnp.where(rz == 0, 1.0, rz)) * p
        return k + 1, x, r, p, rz_new

    k, x, r, _, _ = jax.lax.while_loop(cond, body, (jnp.int32(0), x, r, p, rz))
    rel = jnp.sqrt(_dot(r, r))                   # ||r|| / ||b||, the system being scaled
    return _zero_mean(x * scale, singular), SolveStats(k, rel, rel <= tol)


class JacobiPCG(PressureSolver):
    """Conjugate gradient with diagonal (Jacobi) preconditioning."""

    rtol: float = 1e-6
    atol: float = 0.0
    max_iter: int = 2000

    def solve(self, op, b):
        inv = 1.0 / op.diagonal()
        return pcg(op, b, lambda r: inv * r, self.rtol, self.atol, self.max_iter)


def coarsen_shape(shape, fine=None):
    """The next coarser grid of the hierarchy, or None when none is worth building.

    An axis of n >= 2 cells coarsens to ceil(n/2): cells pair up, and an odd axis ends in one
    unpaired cell. An axis coarsens only while its mean cell width (``fine[a] / shape[a]``
    fine cells) is under twice that of the narrowest axis of two or more cells, so coarse
    cells keep an aspect ratio of about 2 at most: point-Jacobi smoothing fails on long thin
    cells. An axis of one cell couples nothing and leaves the comparison. No level has a
    single cell.
    """
    shape = tuple(shape)
    fine = shape if fine is None else tuple(fine)
    width = [f / n for f, n in zip(fine, shape)]
    live = [a for a in range(3) if shape[a] >= 2]
    if not live:
        return None
    hmin = min(width[a] for a in live)
    new = tuple(-(-n // 2) if (a in live and width[a] < 2 * hmin) else n for a, n in enumerate(shape))
    return None if int(np.prod(new)) < 2 else new


def level_shapes(shape, levels=None, coarsest=8):
    """Grid shapes of the multigrid hierarchy, fine to coarse: ``levels`` of them, or with
    None as many as it takes to reach ``coarsest`` cells or fewer."""
    def wanted():
        if levels is not None:
            return len(shapes) < levels
        return int(np.prod(shapes[-1])) > coarsest

    shapes = [tuple(shape)]
    while wanted():
        nxt = coarsen_shape(shapes[-1], shape)
        if nxt is None:
            break
        shapes.append(nxt)
    return shapes


def _pair_sum(x, n, axis):
    """Sum neighbouring pairs along ``axis`` (length n; an odd end cell is its own pair).
    Even and odd strided slices added, not a reshaped sum: XLA's CPU backend hands a
    reduction to a library call that writes out its input (the residual and its six
    neighbours in the V-cycle), where the slices fuse into the residual's loop."""
    if n % 2:
        pad = [(0, 0)] * x.ndim
        pad[axis] = (0, 1)
        x = jnp.pad(x, pad)
    m = x.shape[axis]
    return (jax.lax.slice_in_dim(x, 0, m, stride=2, axis=axis)
            + jax.lax.slice_in_dim(x, 1, m, stride=2, axis=axis))


def _restrict_faces(beta, fine, coarse, kinds, d):
    """Coarse face coefficients of axis d, the Galerkin sums of the fine ones.

    P^T A P for piecewise-constant P couples two coarse cells by the sum of the fine face
    coefficients between them; faces normal to a coarsened axis are then halved. For a
    uniform hierarchy this is exactly the classical cell-centred geometric operator (face
    coefficients averaged, spacing doubled) up to the aggregate volume, which cancels in
    the V-cycle, and it extends to odd axes and unequal aggregates unchanged.
    """
    b = jnp.broadcast_to(beta, _face_shape(fine, kinds, d))
    for a in range(3):
        n = fine[a]
        if coarse[a] == n:
            continue
        if a == d:  # coarse face M is fine face 2M; a non-periodic odd axis adds its last face
            last = jax.lax.slice_in_dim(b, n, n + 1, axis=a) if kinds[a][0] != PERIODIC and n % 2 else None
            b = jax.lax.slice_in_dim(b, 0, b.shape[a], stride=2, axis=a)
            if last is not None:
                b = jnp.concatenate([b, last], axis=a)
        else:
            b = _pair_sum(b, n, a)
    return 0.5 * b if coarse[d] != fine[d] else b


def _restrict_cells(r, fine, coarse):
    """P^T r: the residual summed over each aggregate."""
    for a in range(3):
        if coarse[a] != fine[a]:
            r = _pair_sum(r, fine[a], a)
    return r


def _prolong_cells(e, fine, coarse):
    """P e: each coarse value copied to the fine cells of its aggregate."""
    for a in range(3):
        if coarse[a] != fine[a]:
            e = jax.lax.slice_in_dim(jnp.repeat(e, 2, axis=a), 0, fine[a], axis=a)
    return e


class MGPCG(PressureSolver):
    """Conjugate gradient preconditioned by one multigrid V-cycle.

    Fields:
      rtol, atol: stop at ||r|| <= max(rtol ||b||, atol).
      max_iter: most CG iterations.
      levels: number of grid levels; None coarsens until the coarsest has 8 cells or fewer.
      n_smooth: damped-Jacobi sweeps before and after the coarse correction.
      n_coarse: sweeps on the coarsest level.
      omega: Jacobi damping.
    """

    rtol: float = 1e-6
    atol: float = 0.0
    max_iter: int = 200
    levels: int | None = None
    n_smooth: int = 3
    n_coarse: int = 16
    omega: float = 6.0 / 7.0

    def __check_init__(self):
        if self.levels is not None and self.levels < 1:
            raise ValueError(f"MGPCG.levels = {self.levels}: must be >= 1 (or None for automatic)")
        if not 0 < self.omega <= 1:
            raise ValueError(f"MGPCG.omega = {self.omega}: must be in (0, 1]")

    def check_grid(self, shape, kinds):
        if self.levels is None:
            return
        got = len(level_shapes(shape, self.levels))
        if got < self.levels:
            raise ValueError(
                f"MGPCG.levels = {self.levels} is too deep for the grid {tuple(shape)}: it can "
                f"be coarsened to at most {got} levels (down to 2 cells); valid range 1..{got}, "
                f"or None")

    def hierarchy(self, op):
        """The operator on every level. All levels keep the fine spacing and carry the
        Galerkin face sums in beta, so restriction is a plain sum over each aggregate."""
        ops = [op]
        for coarse in level_shapes(op.shape, self.levels)[1:]:
            f = ops[-1]
            beta = tuple(_restrict_faces(f.beta[d], f.shape, coarse, f.kinds, d) for d in range(3))
            ops.append(PoissonOperator.from_faces(beta, f.dx, f.kinds, coarse))
        return ops

    def solve(self, op, b):
        ops = self.hierarchy(op)
        diags = [o.diagonal() for o in ops]
        omega, ns, nc = self.omega, self.n_smooth, self.n_coarse

        def smooth(o, dinv, x, rhs, sweeps):
            # a loop, not unrolled: XLA would fuse unrolled sweeps and recompute them
            if sweeps <= 0:
                return x
            return jax.lax.fori_loop(0, sweeps, lambda i, x: x + omega * dinv * (rhs - o(x)), x)

        def vcycle(level, rhs):
            o, dinv = ops[level], 1.0 / diags[level]
            if level == len(ops) - 1:
                return smooth(o, dinv, omega * dinv * rhs, rhs, nc - 1)
            x = smooth(o, dinv, omega * dinv * rhs, rhs, ns - 1)
            r = rhs - o(x)
            coarse = ops[level + 1].shape
            ec = vcycle(level + 1, _restrict_cells(r, o.shape, coarse))
            x = x + _prolong_cells(ec, o.shape, coarse)
            return smooth(o, dinv, x, rhs, ns)

        return pcg(op, b, lambda r: vcycle(0, r), self.rtol, self.atol, self.max_iter)


class FFTSolve(PressureSolver):
    """Exact solve by FFT: constant density on a periodic box (the 7-point operator is
    diagonal in Fourier space)."""

    def check_grid(self, shape, kinds):
        if any(k != (PERIODIC, PERIODIC) for k in kinds):
            raise ValueError(f"FFTSolve needs a periodic box; boundary kinds are {kinds}")

    def solve(self, op, b):
        beta = op.beta[0]
        if jnp.ndim(beta) != 0:
            raise ValueError("FFTSolve needs a constant density (scalar face coefficient)")
        lam = 0.0
        for d, n in enumerate(op.shape):
            k = np.fft.fftfreq(n) if d < 2 else np.fft.rfftfreq(n)
            shape = [1, 1, 1]
            shape[d] = k.size
            lam = lam + (2.0 - 2.0 * np.cos(2 * np.pi * k)).reshape(shape)
        lam = jnp.asarray(lam, b.dtype) * beta / op.dx**2
        bh = jnp.fft.rfftn(b)
        xh = jnp.where(lam == 0, 0.0, bh / jnp.where(lam == 0, 1.0, lam))
        x = jnp.fft.irfftn(xh, s=op.shape).astype(b.dtype)
        r = b - jnp.mean(b) - op(x)
        bn = jnp.sqrt(_dot(b, b))
        rel = jnp.sqrt(_dot(r, r)) / jnp.where(bn == 0, 1.0, bn)
        return x, SolveStats(jnp.int32(1), rel, jnp.bool_(True))


def linear_solve(solver: PressureSolver, op: PoissonOperator, b):
    """x = A^-1 b (A^+ b when singular) with an implicit, solve-based gradient."""

    def solve(matvec, rhs):
        return solver.solve(op, rhs)

    return jax.lax.custom_linear_solve(op, b, solve, symmetric=True, has_aux=True)


def project(solver, u_star, beta, kinds, dx, dt):
    """SMAC correction: solve (P) for phi and return (u, phi, stats).

    Args:
      u_star: predicted face velocities (boundary faces already set) [m/s].
      beta: per axis, 1/rho on the faces (array or scalar) [m^3/kg].
    """
    shape = tuple(u_star[d].shape[d] - (0 if kinds[d][0] == PERIODIC else 1) for d in range(3))
    op = PoissonOperator.from_faces(tuple(beta), dx, tuple(kinds), shape)
    b = -divergence(u_star, kinds, dx) / dt
    phi, stats = linear_solve(solver, op, b)
    g = gradient(phi, kinds, dx)
    u = tuple(us - dt * bt * gi for us, bt, gi in zip(u_star, beta, g))
    return u, phi, stats
