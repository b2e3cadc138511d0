"""Fluid-stone coupling: the solid fraction a of (4) from sub-cells, the rigid velocity (7),
the one-fluid velocity (5), and the fluid force and torque (10)-(11) on each stone.

Solid fraction (the paper's Figure 4). Each cell is cut into n x n x n sub-cells; a sub-cell
centre p counts by the smooth indicator

    chi(p) = S(clip(1/2 - phi(p) / h, 0, 1)),  S(t) = 3 t^2 - 2 t^3,  phi(p) = min_k (|p - c_k| - r_k),

phi the signed distance to the union of the stone's spheres and h = dx / n the sub-cell size:
a smoothstep ramp one sub-cell wide, so a is continuously differentiable in the stone's pose
and gradients flow from the pose into the flow (a 0/1 count has none). a of a cell is the mean of
chi over its sub-cells. Only cells near a stone are visited: each stone owns a cubic window
of ``Coupling.window`` cells per axis around its centre (its bounding sphere plus two cells,
room for the viscous shell below),
evaluated as one dense block and added into the grid, so a stone costs window^3 n^3 sphere
distances whatever the size of the domain.

Faces. The solid fraction of a face is the mean of its two cells (per stone, inside the
window), and the solid momentum on a face is a_f u_s with u_s = v_G + omega x r (7) at the
face. The blend (5) of the predicted velocity u* on a face is

    u = { a_f rho_s u_s + (1 - a_f) rho_fl u* } / { a_f rho_s + (1 - a_f) rho_fl },

rho_fl the fluid density there (water, or the water-air mixture of (4)). Applied once per
step, as the paper does, the drag depends on dt; ``Coupling.merge_viscous`` = c > 0 relaxes
the merge over c dx^2 / nu instead (``blend``), which removes that dependence.

Force and torque (10)-(11). ``Coupling.force`` chooses how the integral of -grad P +
rho (nu + nu_t) lap u over the stone's volume is evaluated:

- "exchange" (default, ``exchange_force``): as the momentum the step moves between the water
  and the stone's region, face by face with the solid fraction a: the blend (5) and the
  projection inside the stone (a rho_s (u^{n+1} - u_s): the pressure of (10)), the
  predictor's pressure, viscous and advective fluxes into the region (a rho_fl (u* - u^n -
  dt g): without the predictor's gravity, the stone's own weight M g being in (8); the
  hydrostatic part of P gives the buoyancy), and the water on the faces the stone moves into. What the stone gains the water loses, so water
  plus stones conserve momentum to round-off (a closed periodic box: 1e-16 per step).
- "volume" (``fluid_force``): (10)-(11) literally, F = sum over faces of (a_f (-dP/dx_c) +
  s_f f_visc,c) dx^3, with P the pressure after the projection and s the fraction of the
  stone grown by ``Coupling.viscous_shell`` cells (in the sharp limit the viscous integral is
  the stress on the fluid side of the surface; an a-weighted sum sees about half of it). It
  misses the momentum that the blend gives the water of the diffuse surface and so creates
  momentum (40 % of a moving sphere's in 60 steps); kept to compare with the paper.
- "balanced" (``fluid_force`` on the stone, ``return_velocity`` to the water): the volume
  force on the stone, and the water loses exactly that. Each step the difference R = E - F of
  the exchange force E (what the step took from the water) and the volume force F (what the
  stone gets) is handed back to the water at the next step's predictor, spread over the clear
  water of the stone's window (``Coupling.return_region = "window"``: the faces of its window
  that hold no solid, neither stone nor bed, by density; ``return_velocity``). What the merge then takes
  back of it is in the next E, so over n steps the water plus the stones change by R_0 - R_n:
  momentum is conserved up to one step's residual. The window, not the viscous shell just
  outside the stone (``return_region = "shell"``, the first form): the shell's faces are partly
  solid and the water returned there flows straight back through the stone's diffuse surface,
  where the merge takes it again. That loop pumped the water beside a small stone into jets: at
  0.015 m cells in the cloud reach R reached 77 times a 45 mm stone's weight, against 0.9 for
  its force F, with the water 0.034 m from its centre at 5.8 m/s, and a held sphere's water
  passed it at 1.75 U (README, Known limits). Why: at a few cells per diameter the merge (5) of the
  diffuse surface takes from the water about twice the drag (a held sphere at D/dx = 3.75:
  C_D 1.11 from the water's loss against 0.49 on the stone and 0.50 from the standard curve;
  README, Known limits), and in a channel of many such stones that excess, not the stones'
  drag, holds the water back. The stone's torque is the volume torque. With
  ``Coupling.return_torque`` the difference of the exchange torque goes back with R too, as a
  rotation of the return region's water, so the water's angular momentum about the stone changes by the
  stone's torque only; off by default: with the shell return, at two cells per stone (the
  channel's small stones), the rotation of a thin shell drove water jets; with the window
  return the cloud reach ran 1 s with it and no error bit (README, The paper's channel).

Torques are the same sums of (x_f - x_G) x (the force on each face). For still water P is
hydrostatic outside the stone and both give Archimedes' rho_w g V.

Bed. The fixed spheres of a bed are solid at rest: ``bed_fraction`` computes their cell
fraction once (the same sub-cells and ramp, the union of the spheres), and it is added to the
stones' a and to the face fractions with zero velocity.
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from .boundaries import PERIODIC
from .stones.rigid import quat_rotate, sphere_positions


FORCES = ("exchange", "volume", "balanced")
RETURN_REGIONS = ("shell", "window")


@dataclasses.dataclass(frozen=True)
class Coupling:
    """Static choices of the coupling: ``subcells`` n per cell edge (>= 1), the stone
    window in cells per axis (>= 2), and ``min_density_ratio``: a stone whose density is
    below this fraction of the water's sets the LIGHT_STONE error bit. ``force`` chooses the
    fluid force (module docstring); with "balanced", ``return_region`` ("window", default, or
    "shell") is where the water's excess goes back and ``return_torque`` whether its torque does.

    The limit is measured (README): the fluid force is explicit in the stone's update, so
    the first step after release has no added mass (its acceleration errs by rho_w / (2 rho_s));
    the added mass arrives over the next steps, monotonically down to rho_s / rho_w = 0.25,
    with an oscillating velocity at 0.15 and below."""

    subcells: int = 2
    window: int = 4
    min_density_ratio: float = 0.2
    viscous_shell: float = 1.0
    force: str = "exchange"
    return_torque: bool = False
    return_region: str = "window"
    merge_viscous: float = 0.0
    max_merge_cells: float = 3.0

    def __post_init__(self):
        for name, low in (("subcells", 1), ("window", 2)):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= low):
                raise ValueError(f"Coupling.{name} = {v!r}: must be an integer >= {low}")
        for name in ("min_density_ratio", "viscous_shell", "merge_viscous", "max_merge_cells"):
            r = getattr(self, name)
            if not (isinstance(r, (int, float)) and math.isfinite(r) and r >= 0):
                raise ValueError(f"Coupling.{name} = {r!r}: must be a number >= 0")
        if not isinstance(self.return_torque, bool):
            raise ValueError(f"Coupling.return_torque = {self.return_torque!r}: must be True or False")
        if self.return_torque and self.force != "balanced":
            raise ValueError(f"Coupling.return_torque = True with force = {self.force!r}: only the balanced force "
                             f"returns a residual")
        if self.return_region not in RETURN_REGIONS:
            raise ValueError(f"Coupling.return_region = {self.return_region!r}: must be one of {RETURN_REGIONS}")
        if self.force not in FORCES:
            raise ValueError(f"Coupling.force = {self.force!r}: must be one of {FORCES}")
        if self.force in ("exchange", "balanced") and self.viscous_shell < 1:
            raise ValueError(f"Coupling.viscous_shell = {self.viscous_shell!r}: the {self.force} force shares the water "
                             f"a stone covers or leaves in a step among the stones by their shells, which must reach "
                             f"the faces it leaves: >= 1 cell")


def window_for(clumps, dx, margin: int = 2) -> int:
    """Cells per axis of a window that holds every stone of ``clumps`` wherever it sits: its
    bounding sphere about the centre of gravity, plus ``margin`` cells on each side [-]."""
    reach = float(jnp.max(jnp.where(clumps.mask, jnp.linalg.norm(clumps.centres, axis=-1) + clumps.radii, 0.0)))
    return math.ceil(2 * reach / float(dx)) + 1 + 2 * margin


def _origin(x, dx, w):
    """Integer index of the window's first cell per axis (the window is centred on x)."""
    return jnp.floor(x / dx - 0.5 * w + 0.5).astype(jnp.int32)


def _distance(axes, centres, radii, mask):
    """Signed distance phi = min_k (|p - c_k| - r_k) [m] to the union of a stone's spheres at
    the points p of the grid ``axes`` (three coordinate vectors, (m_x, m_y, m_z) points): the
    squared offsets are formed per axis and summed by broadcasting, so a point costs two adds,
    a root and a min per sphere (no (m^3, S, 3) array of offsets)."""
    sq = [(axes[a][:, None] - centres[None, :, a]) ** 2 for a in range(3)]        # (m_a, S)
    d2 = sq[0][:, None, None, :] + sq[1][None, :, None, :] + sq[2][None, None, :, :]
    d = jnp.sqrt(d2) - radii
    return jnp.min(jnp.where(mask, d, jnp.inf), axis=-1)


def _ramp(phi, h):
    t = jnp.clip(0.5 - phi / h, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def bed_fraction(config, coupling: Coupling, centres, radii, dx, chunk: int = 4096):
    """Cell solid fraction [-] of the fixed spheres of a bed, by the same sub-cells and ramp
    as the stones' (the union of the spheres: the least signed distance per sub-cell, so
    overlapping bed spheres are not counted twice). Computed once, on the host side of a
    scene: each sphere visits only the sub-cells of its own small window."""
    n = coupling.subcells
    h = float(dx) / n
    centres = np.asarray(centres, float).reshape(-1, 3)
    radii = np.asarray(radii, float).reshape(-1)
    sub_shape = tuple(s * n for s in config.shape)
    w = math.ceil(2 * float(radii.max()) / h) + 3
    phi = jnp.full(sub_shape, jnp.inf)
    k = jnp.arange(w)

    @jax.jit
    def add(phi, c, r):
        origin = jnp.floor(c / h - 0.5 * w + 0.5).astype(jnp.int32)        # (M, 3)
        idx = []
        for a in range(3):
            i = origin[:, a][:, None] + k[None, :]
            pos = (i + 0.5) * h
            if config.boundaries[a][0] == PERIODIC:
                i = jnp.mod(i, sub_shape[a])
            else:
                i = jnp.where((i >= 0) & (i < sub_shape[a]), i, sub_shape[a])
            idx.append((i, pos))
        (ii, px), (jj, py), (kk, pz) = idx
        d = jnp.sqrt((px[:, :, None, None] - c[:, 0, None, None, None]) ** 2
                     + (py[:, None, :, None] - c[:, 1, None, None, None]) ** 2
                     + (pz[:, None, None, :] - c[:, 2, None, None, None]) ** 2) - r[:, None, None, None]
        full = d.shape
        I, J, K = (jnp.broadcast_to(v, full) for v in (ii[:, :, None, None], jj[:, None, :, None],
                                                        kk[:, None, None, :]))
        return phi.at[I, J, K].min(d, mode="drop")

    for s in range(0, len(radii), chunk):
        phi = add(phi, jnp.asarray(centres[s:s + chunk]), jnp.asarray(radii[s:s + chunk]))
    chi = _ramp(phi, h)
    nx, ny, nz = config.shape
    return chi.reshape(nx, n, ny, n, nz, n).mean(axis=(1, 3, 5))


def stone_windows(coupling: Coupling, body, clumps, dx):
    """Per stone: window origins (B, 3) int32, the cell solid fractions (B, w, w, w), and
    the fractions of the stone grown by ``Coupling.viscous_shell`` cells (the weight of the
    viscous force, module docstring)."""
    w, n = coupling.window, coupling.subcells
    centres = sphere_positions(body, clumps.centres)           # (B, S, 3)
    origin = _origin(body.x, dx, w)                            # (B, 3)
    sub = (jnp.arange(w * n) + 0.5) / n                        # sub-cell centres in cells
    h = dx / n

    def one(o, c, r, m, volume):
        # the smooth indicator chi = S(clip(1/2 - phi / h, 0, 1)) of the union of spheres at
        # the sub-cell centres: the smoothstep S(t) = 3 t^2 - 2 t^3 is continuous with its first
        # derivative, so a is C1 in the pose (a linear ramp has kinks wherever a sub-cell centre
        # enters or leaves it, and a finite difference across one differs from the gradient)
        phi = _distance([(o[a] + sub) * dx for a in range(3)], c, r, m)     # (wn, wn, wn)
        a = _ramp(phi, h).reshape(w, n, w, n, w, n).mean(axis=(1, 3, 5))
        # the stone's own volume exactly (the one its mass and buoyancy must share): the
        # interface cells take a + lam a (1 - a), which keeps a in [0, 1] and smooth in the pose
        edge = jnp.sum(a * (1.0 - a))
        lam = (volume / dx ** 3 - jnp.sum(a)) / jnp.where(edge > 0, edge, 1.0)
        a = a + jnp.clip(lam, -1.0, 1.0) * a * (1.0 - a)
        if coupling.viscous_shell == 0:
            return a, a
        grown = _ramp(phi - coupling.viscous_shell * dx, h)
        return a, grown.reshape(w, n, w, n, w, n).mean(axis=(1, 3, 5))

    cells, shell = jax.vmap(one)(origin, centres, clumps.radii, clumps.mask, clumps.volume)
    return origin, cells, shell


def _scatter(field_shape, kinds, origin, block):
    """Add per-stone blocks (B, wx, wy, wz) at ``origin`` (B, 3) into a zero array of
    ``field_shape``: periodic axes wrap, bounded axes drop what falls outside."""
    b = block.shape[0]
    idx = []
    for a in range(3):
        i = origin[:, a][:, None] + jnp.arange(block.shape[1 + a])[None, :]      # (B, wa)
        n = field_shape[a]
        if kinds[a][0] == PERIODIC:
            i = jnp.mod(i, n)
        else:
            i = jnp.where((i >= 0) & (i < n), i, n)                              # n: dropped
        idx.append(i)
    ii = idx[0][:, :, None, None]
    jj = idx[1][:, None, :, None]
    kk = idx[2][:, None, None, :]
    full = jnp.broadcast_shapes(ii.shape, jj.shape, kk.shape)
    ii, jj, kk = (jnp.broadcast_to(v, full) for v in (ii, jj, kk))
    out = jnp.zeros(field_shape, block.dtype)
    return out.at[ii.reshape(b, -1), jj.reshape(b, -1), kk.reshape(b, -1)].add(block.reshape(b, -1), mode="drop")


def solid_fraction(config, coupling: Coupling, body, clumps, dx, bed=None):
    """The cell solid fraction a of all stones and of the bed's cell fraction ``bed`` (clipped
    to 1 where they overlap) and the per-stone windows (origin, cell fractions, grown-stone
    fractions) of ``stone_windows``."""
    origin, cells, shell = stone_windows(coupling, body, clumps, dx)
    a = _scatter(config.shape, config.boundaries, origin, cells)
    if bed is not None:
        a = a + bed
    return jnp.minimum(a, 1.0), (origin, cells, shell)


def _face_blocks(cells, comp):
    """Per-stone face fractions along ``comp``: the mean of the two cells beside each face,
    (B, ..., w + 1 along comp, ...), zero outside the window."""
    pad = [(0, 0)] * 4
    pad[1 + comp] = (1, 1)
    c = jnp.pad(cells, pad)
    n = c.shape[1 + comp]
    lo = jax.lax.slice_in_dim(c, 0, n - 1, axis=1 + comp)
    hi = jax.lax.slice_in_dim(c, 1, n, axis=1 + comp)
    return 0.5 * (lo + hi)


def _face_positions(origin, shape, comp, dx):
    """World coordinates (B, wx, wy, wz, 3) of a stone's window faces of ``comp``."""
    axes = []
    for a in range(3):
        k = jnp.arange(shape[a])
        base = origin[:, a][:, None] + k[None, :]
        axes.append((base if a == comp else base + 0.5) * dx)
    x = axes[0][:, :, None, None]
    y = axes[1][:, None, :, None]
    z = axes[2][:, None, None, :]
    full = (origin.shape[0],) + tuple(shape)
    return jnp.stack([jnp.broadcast_to(v, full) for v in (x, y, z)], axis=-1)


def face_terms(config, body, windows, dx):
    """Per component c: the face solid fraction a_f and the solid momentum a_f u_s,c summed
    over stones on the stored faces, and the per-stone face blocks with their positions (for
    the force integral). Face j of a window along c is the lower face of cell origin + j,
    which is the stored face index origin + j."""
    origin, cells, shell = windows
    w_world = quat_rotate(body.q, body.omega)                  # (B, 3)
    out = []
    for c in range(3):
        blocks = _face_blocks(cells, c)                        # (B, ...)
        xf = _face_positions(origin, blocks.shape[1:], c, dx)
        r = xf - body.x[:, None, None, None, :]
        us = body.v[:, c][:, None, None, None] + jnp.cross(w_world[:, None, None, None, :], r)[..., c]
        shape = config.face_shape(c)
        a_f = _scatter(shape, config.boundaries, origin, blocks)
        mom = _scatter(shape, config.boundaries, origin, blocks * us)
        out.append((a_f, mom, blocks, xf, _face_blocks(shell, c)))
    return out


def blend(u_star, faces, rho_s, rho_fluid_faces, relax=None):
    """(5) on every face: the predicted velocity pulled to the rigid velocity by a_f. Returns
    the blended velocity and, per face, the share q of the slip u* - u_s that the stone's part
    of the face gives up (its impulse per unit solid mass is q (u* - u_s), ``exchange_force``).

    With k = (1 - a_f) rho_fl / (a_f rho_s + (1 - a_f) rho_fl), (5) merges the face's solid
    and fluid shares into one velocity, u = (1 - k) U_s + k u*, U_s the face's rigid velocity
    (its rigid momentum over a_f): an inelastic merge, once per step (``relax`` = None, q = k).

    ``relax`` = (c, nu, dt, dx): the merge as a relaxation of the two shares towards each
    other over the time tau = c dx^2 / nu (``Coupling.merge_viscous`` = c): the step carries
    out the part theta = 1 - exp(-dt/tau) of it,

        u = u* + theta (1 - k) (U_s - u*),   q = theta k.

    Why: merged once per step, the shares exchange momentum at a rate that grows as dt falls
    (every step merges them anew), so the no-slip of a partly solid cell and the drag depend
    on the step (README, Known limits). Relaxed over a time set by the cell and the viscosity,
    the exchange per second does not depend on dt, and the water reaches into the diffuse layer a
    fixed part of a cell, about sqrt(c) dx: c places the surface where it acts (calibrated on
    the settling sphere, README). A fully solid face (k = 0) stays rigid. Where the flow
    crosses a cell faster than tau (``slip_speed`` tau / dx above ``Coupling.max_merge_cells``)
    the surface turns porous and the step sets the POROUS_STONE bit."""
    u, q = [], []
    for c in range(3):
        a_f, mom = faces[c][:2]
        a_f = jnp.minimum(a_f, 1.0)
        rf = rho_fluid_faces[c]
        den = a_f * rho_s + (1.0 - a_f) * rf
        pulled = rho_s * mom / den                   # (1 - k) U_s
        keep = (1.0 - a_f) * rf / den                # k
        if relax is None:
            u.append(pulled + keep * u_star[c])
            q.append(keep)
            continue
        number, nu, dt, dx = relax
        solid = (1.0 - keep) > 1e-9                  # elsewhere u = u*; the safe branch keeps gradients finite
        slip = u_star[c] - pulled / jnp.where(solid, 1.0 - keep, 1.0)
        theta = jnp.where(keep > 0, -jnp.expm1(-dt * nu / (number * dx * dx)), 1.0)
        u.append(u_star[c] - theta * (1.0 - keep) * jnp.where(solid, slip, 0.0))
        q.append(theta * keep)
    return tuple(u), tuple(q)


def slip_speed(u_star, faces):
    """The largest speed [m/s] of the predicted flow relative to the rigid velocity on the
    partly solid faces (0 < a_f < 1), where the relaxed merge of ``blend`` acts: sqrt of the
    sum over the axes of each component's largest |u* - U_s|, an upper bound of the slip's
    magnitude at any face. The water crosses |u* - U_s| tau / dx cells of the diffuse surface
    in the merge's time tau (the step's POROUS_STONE check). Relative to the stone, so a stone
    carried with the flow is not porous however fast both move."""
    top = []
    for c in range(3):
        a_f, mom = faces[c][:2]
        part = (a_f > 0) & (a_f < 1)
        slip = u_star[c] - mom / jnp.where(part, a_f, 1.0)
        top.append(jnp.max(jnp.where(part, jnp.abs(slip), 0.0)))
    return jnp.sqrt(sum(t * t for t in top))


def return_velocity(config, body, windows, faces, residual, rho_fluid_faces, dx, dt, ridge: float = 1e-7,
                    region: str = "window"):
    """The velocity increment per component (face arrays) that hands the residual force and
    torque ``residual`` = (R, T), (B, 3) each [N, N m], back to the fluid over one step (the
    balanced force of the module docstring): the fluid's momentum grows by R dt exactly and its
    angular momentum about each stone's centre by T dt (to the relative ``ridge``).

    Each stone's share goes to the faces of its ``region``: "window" (default), every face of
    the stone's window that holds no solid, by density (w = rho_fl / max rho_fl over the window
    where the face fraction of all stones and the bed is 0, else 0: the water, not the air over
    it, whose velocity a share by volume would jerk as much); "shell", the faces of its viscous
    shell outside the stone, with the weight w = max(s - a, 0) (s the grown stone's fraction, a
    the stone's). The share goes as a rigid motion of the region's water, per face of component c

        du = w (alpha_c + (beta x r')_c),   r' = x_f - x_G - (the region's centroid of c),

    alpha_c = R_c dt / m_c (m_c = sum w rho_fl dx^3) the uniform part, which carries R, and beta
    a rotation about the centroids of the region's faces, which carries no momentum: it solves
    J beta = T dt - (the uniform part's angular momentum), J = sum w rho_fl dx^3 g g^T with
    g = r' x e_c, positive definite for a region around the stone (``ridge`` times its mean
    eigenvalue is added, so a region cut to a plane by the bed stays solvable). T = None: the
    uniform part alone (``Coupling.return_torque`` off). Boundary faces, set by their condition,
    take none."""
    origin = windows[0]
    force, torque = residual
    vol = dx ** 3
    eye = jnp.eye(3, dtype=body.x.dtype)
    parts, J, spin = [], 0.0, 0.0 if torque is None else -torque * dt
    for c in range(3):
        blocks, xf, shell = faces[c][2], faces[c][3], faces[c][4]
        # no weight outside a bounded domain (the scatter drops those faces) nor on its boundary
        # faces, whose velocity the boundary condition sets: rf = 0 there
        rf = jnp.broadcast_to(rho_fluid_faces[c], config.face_shape(c))
        if config.boundaries[c][0] != PERIODIC:
            rf = rf.at[(slice(None),) * c + (jnp.array([0, -1]),)].set(0.0)
        rf = _gather(rf, config.boundaries, origin, blocks.shape[1:])
        if region == "window":       # the clear water by density: the air over a surface takes almost none
            solid = _gather(faces[c][0], config.boundaries, origin, blocks.shape[1:])
            w = jnp.where(solid > 0, 0.0, rf / jnp.maximum(jnp.max(rf, axis=(1, 2, 3), keepdims=True), 1e-30))
        else:
            w = jnp.where(rf > 0, jnp.maximum(shell - blocks, 0.0), 0.0)
        m = w * rf * vol                                                             # (B, w, w, w)
        mass = jnp.sum(m, axis=(1, 2, 3))                                            # (B,)
        safe = jnp.where(mass > 0, mass, 1.0)
        alpha = force[:, c] * dt / safe
        if torque is None:
            parts.append((w, alpha, None))
            continue
        r = xf - body.x[:, None, None, None, :]
        centroid = jnp.sum(m[..., None] * r, axis=(1, 2, 3)) / safe[:, None]        # (B, 3)
        g = jnp.cross(r - centroid[:, None, None, None, :], eye[c])                  # r' x e_c
        J = J + jnp.einsum("b...i,b...j,b...->bij", g, g, m)
        spin = spin + jnp.cross(centroid, eye[c]) * (mass * alpha)[:, None]          # uniform part's
        parts.append((w, alpha, g))
    if torque is None:
        return tuple(_scatter(config.face_shape(c), config.boundaries, origin, w * alpha[:, None, None, None])
                     for c, (w, alpha, _) in enumerate(parts))
    scale = jnp.trace(J, axis1=1, axis2=2) / 3.0
    J = J + (ridge * scale + jnp.where(scale > 0, 0.0, 1.0))[:, None, None] * eye
    beta = jnp.linalg.solve(J, -spin[..., None])[..., 0]                             # (B, 3)
    return tuple(_scatter(config.face_shape(c), config.boundaries, origin,
                          w * (alpha[:, None, None, None] + jnp.einsum("b...i,bi->b...", g, beta)))
                 for c, (w, alpha, g) in enumerate(parts))


def _gather(field, kinds, origin, shape):
    """The per-stone windows (B, *shape) of a field at ``origin`` (periodic wrap; zero where
    a bounded axis is left)."""
    idx, ok = [], []
    for a in range(3):
        i = origin[:, a][:, None] + jnp.arange(shape[a])[None, :]
        n = field.shape[a]
        if kinds[a][0] == PERIODIC:
            i, inside = jnp.mod(i, n), jnp.ones(i.shape, bool)
        else:
            inside = (i >= 0) & (i < n)
            i = jnp.clip(i, 0, n - 1)
        idx.append(i)
        ok.append(inside)
    ii, jj, kk = idx[0][:, :, None, None], idx[1][:, None, :, None], idx[2][:, None, None, :]
    inside = ok[0][:, :, None, None] & ok[1][:, None, :, None] & ok[2][:, None, None, :]
    return jnp.where(inside, field[ii, jj, kk], 0.0)


def fluid_force(config, body, windows, faces, pressure_density, viscous_density, dx):
    """(10)-(11): force [N] and torque about the centre of gravity [N m] per stone, (B, 3)
    each, from the pressure force density -grad P (weighted by the solid fraction) and the
    viscous force density rho (nu + nu_t) lap u (weighted by the grown stone) on the faces of
    each component [N/m^3]."""
    origin = windows[0]
    vol = dx ** 3
    F = []
    torque = jnp.zeros_like(body.x)
    for c in range(3):
        _, _, blocks, xf, shell = faces[c]
        fp = _gather(pressure_density[c], config.boundaries, origin, blocks.shape[1:])
        fv = _gather(viscous_density[c], config.boundaries, origin, blocks.shape[1:])
        wf = (blocks * fp + shell * fv) * vol                    # force on each face's share
        F.append(jnp.sum(wf, axis=(1, 2, 3)))
        r = xf - body.x[:, None, None, None, :]
        # (r x e_c) f_c = r x (f_c e_c)
        e = jnp.zeros(3, r.dtype).at[c].set(1.0)
        torque = torque + jnp.sum(jnp.cross(r, e) * wf[..., None], axis=(1, 2, 3))
    return jnp.stack(F, axis=-1), torque


def check_stones_in_domain(config, params, stones):
    """Host checks before any compute: the window holds every stone, no stone is smaller
    than a cell (D/dx >= 1), and every stone lies inside the bounded extent of the domain."""
    clumps = params.stones.clumps
    dx = float(params.dx)
    need = window_for(clumps, dx)
    if config.coupling.window < need:
        raise ValueError(f"Coupling.window = {config.coupling.window}: the largest stone needs a window of at "
                         f"least {need} cells at dx = {dx:g} m (coupling.window_for)")
    d = np.asarray(clumps.diameter)
    small = np.nonzero(d / dx < 1)[0]
    if small.size:
        k = int(small[0])
        raise ValueError(f"stone {k}: nominal diameter {d[k]:.4g} m is below the cell size dx = {dx:g} m "
                         f"(D/dx = {d[k] / dx:.3g}); the solid fraction needs D/dx >= 1")
    dem = config.stones
    for a in range(3):
        for side, kind in enumerate(config.boundaries[a]):
            if side == 0 or kind == PERIODIC or kind == "outflow":
                continue
            want = config.shape[a] * dx
            if abs(dem.hi[a] - want) > 1e-6 * want:       # float32 round-off
                raise ValueError(f"DEMConfig.hi[{a}] = {dem.hi[a]:.6g} m: the fluid's {'xyz'[a]}+ face ({kind}) is "
                                 f"at {want:.6g} m, and the stones' contact wall there is taken from the DEM box; "
                                 f"make them equal")
    for a in range(3):
        if dem.periodic[a]:
            want = config.shape[a] * dx
            if abs(dem.lo[a]) > 1e-6 * want or abs(dem.hi[a] - want) > 1e-6 * want:
                raise ValueError(f"DEMConfig.lo[{a}], hi[{a}] = {dem.lo[a]:.6g}, {dem.hi[a]:.6g} m: a periodic "
                                 f"axis of the stones must span the fluid's period [0, {want:.6g}] m")
    x = np.asarray(sphere_positions(stones.body, clumps.centres))
    r = np.asarray(clumps.radii)
    m = np.asarray(clumps.mask)
    for a in range(3):
        if config.boundaries[a][0] == PERIODIC:
            continue
        length = config.shape[a] * dx
        lo = np.where(m, x[..., a] - r, np.inf).min(axis=1)
        hi = np.where(m, x[..., a] + r, -np.inf).max(axis=1)
        bad = np.nonzero((lo < 0) | (hi > length))[0]
        if bad.size:
            k = int(bad[0])
            raise ValueError(f"stone {k}: reaches {'xyz'[a]} in [{lo[k]:.4g}, {hi[k]:.4g}] m, outside the domain "
                             f"[0, {length:.4g}] m along {'xyz'[a]} (body.x = {np.asarray(stones.body.x[k]).tolist()})")


def exchange_force(config, body, windows, faces, u_old, u_star, u_new, rho_s, rho_fluid_faces, gravity,
                   a_covered, dx, dt, merged=None):
    """Force [N] and torque [N m] per stone, (B, 3) each: the momentum the step moves between
    the water and each stone's region, so that water plus stones conserve momentum exactly.

    Per face of the stone's window, with a its solid fraction, rho_fl the fluid density and
    u^n, u*, u^{n+1} the velocity before, after the predictor and after the projection:

        F dt = sum a rho_s (u^{n+1} - u_s) + a rho_fl (u* - u^n - dt g) + a_covered rho_fl u^n,

    the first term the blend (5) and the projection inside the stone (its pressure: -grad P
    of (10)), the second the predictor's pressure, viscous and advective fluxes into the
    stone's region (the rest of (10)), without the weight of the water the stone displaces,
    and the third the water on the faces the stone moves into, which joins it (a_covered =
    a^n - a^{n-1}, negative where it moves out). a_covered is a global field, and a window
    may hold other stones, or their windows a stone that is out of play: each face's a_covered
    goes to the stones by their shares s / sum s of the grown stone s (``Coupling.viscous_shell``
    cells beyond the surface, which hold the faces a stone leaves in a step), so that no face is
    counted twice and a stone out of play (s = 0) takes none. Counted once per window, the
    water that a passing stone covered in a neighbour's window went to both, and the balanced
    force handed that twice-counted momentum back to the water: in a fed channel at 0.02 m cells,
    where the stones waiting for their turn sit in the insertion region, jets of 6 to 13 m/s
    formed beside stones moving with the water. With the relaxed merge (``merged`` = the blended velocity and
    the share q of ``blend``) the first term is a rho_s ((u^{n+1} - u_blend) + q (u* - u_s)):
    the projection's change plus the impulse the merge took from the stone's share."""
    origin = windows[0]
    vol = dx ** 3
    w_world = quat_rotate(body.q, body.omega)
    F = []
    torque = jnp.zeros_like(body.x)
    for c in range(3):
        blocks, xf, grown = faces[c][2], faces[c][3], faces[c][4]
        shape = blocks.shape[1:]
        g = lambda field: _gather(field, config.boundaries, origin, shape)
        total = g(_scatter(config.face_shape(c), config.boundaries, origin, grown))
        share = jnp.where(total > 0, grown / jnp.where(total > 0, total, 1.0), 0.0)
        r = xf - body.x[:, None, None, None, :]
        us = body.v[:, c][:, None, None, None] + jnp.cross(w_world[:, None, None, None, :], r)[..., c]
        rf = rho_fluid_faces[c]
        rf = g(jnp.broadcast_to(rf, config.face_shape(c))) if jnp.ndim(rf) else rf
        uo = g(u_old[c])
        if merged is None:          # the merge (5): the solid share ends at u^{n+1}
            solid = g(u_new[c]) - us
        else:                       # the relaxed merge: the projection's change plus q (u* - u_s)
            u_b, q = merged[0][c], merged[1][c]
            solid = g(u_new[c]) - g(u_b) + g(q) * (g(u_star[c]) - us)
        dp = (blocks * (rho_s * solid + rf * (g(u_star[c]) - uo - dt * gravity[c]))
              + share * g(a_covered[c]) * rf * uo) * (vol / dt)
        F.append(jnp.sum(dp, axis=(1, 2, 3)))
        e = jnp.zeros(3, r.dtype).at[c].set(1.0)
        torque = torque + jnp.sum(jnp.cross(r, e) * dp[..., None], axis=(1, 2, 3))
    return jnp.stack(F, axis=-1), torque
