"""Smagorinsky eddy viscosity, equation (3) of the paper:

    nu_t = (Cs Delta)^2 sqrt(2 S_ij S_ij),   S_ij = (du_i/dx_j + du_j/dx_i) / 2,

with Cs = 0.173 in the paper and the filter width Delta equal to the cell size dx. The
strain rate is evaluated at cell centres: diagonal terms directly from the two faces of
the cell, off-diagonal terms on the cell edges and averaged from the four edges around the
cell. Ghost values come from the boundary kinds (``stonejax.boundaries``), so the wall
shear enters through the same second-order wall closure as the viscous stress and nu_t is
valid in wall-adjacent cells.

Optional van Driest (1956) damping multiplies nu_t by (1 - exp(-y+/A+))^2, with y+ the
distance to the nearest no-slip wall in wall units; the friction velocity of each wall
is taken locally from the slip of the wall-adjacent cell, u_tau^2 = nu |u_t| / (dx/2).

Gradient note: sqrt is made safe at zero strain (value 0, gradient 0 there).

Rough bed (not in the paper). A bed of fixed spheres two to five cells across is a rough wall
whose roughness the grid does not resolve: the faces that hold any of the bed's solid are
merged to rest every step (5), so the bed acts as a nearly flat no-slip block, and the stress
it takes from the water is only what the viscous and eddy stresses carry across its top edge.
In the channel reach that is a small part of the water's weight along the slope
(README, The paper's channel), and the water accelerates. ``Params.bed_roughness`` = k_s (the
equivalent sand roughness [m]) replaces the stress on that edge by the fully rough log law
(Nikuradse; Schlichting, Boundary-Layer Theory, ch. 17),

    tau_c / rho = C |U_h| u_c,   C = (kappa / ln(z1 / z0))^2,   z0 = k_s / 30,  kappa = 0.41,

on the first x and y faces above the bed in each column, z1 their height over the column's
mean solid surface (the sum of the bed's face fractions times dx, so the log law's origin sits
at the bed's mean level), U_h the horizontal velocity there: the standard wall model of
large-eddy simulation over unresolved roughness (Piomelli & Balaras, Annu. Rev. Fluid Mech.
34, 2002). The law is all the stress the bed takes: the viscous and eddy stress of the x and
y momentum on every edge that touches a face of the bed (its top and the sides of its bumps)
is dropped, and the bed's resolved relief acts through the pressure alone.
``bed_wall_heights`` finds those faces once from the bed's fraction; ``rough_bed_acceleration``
is the model's -tau / (rho dx) on them. Over the resolved spheres the law adds to the form drag
of the bed's one-cell staircase, which falls with the cell (README, Known limits); the channel
scenes' ``bed_law = "log"`` lays the water's bed flat at the spheres' mean solid level instead,
so that the law carries the bed's whole stress: 0.5 m^2/s within 4 % at 0.02 m cells and 2 %
at 0.015 m, where the resolved bed's water differs by a quarter between those grids.

Mixing length (not in the paper; ``Config.mixing_length``). The stress of a developed open
channel flow is carried by eddies of the size of the mixing length l_m = kappa d sqrt(1 - d /
h) (d the height over the bed, h the depth; Nezu & Nakagawa, Turbulence in Open-Channel
Flows, 1993, ch. 4), 0.02-0.03 m in a 0.2 m deep channel, where the Smagorinsky length of
(3) at a 0.01-0.02 m cell is Cs dx = 0.0017-0.0035 m. A grid of 7-15 cells over the depth
does not resolve those eddies, and the resolved stress plus (3) carry a part of the weight of
the water only (README, The paper's channel). In the developed flow, where tau = rho u*^2 (1 -
d / h) and dU/dz = u* / (kappa d), the mixing length's eddy viscosity l_m^2 dU/dz is the
parabolic profile

    nu_m = kappa u* d (1 - d / h),

and ``mixing_length_viscosity`` gives it, d measured from the bed's mean solid level of each
column (the log law's origin), h from the column's water, and u* the column's friction
velocity from the wall law above, u*^2 = |tau_b| / rho (``rough_bed_acceleration``): its
largest value, kappa u* h / 4, is 0.002 m^2/s in the paper's channel. The eddy viscosity is the
larger of (3) and nu_m: Smagorinsky's where the resolved strain calls for more (beside the
stones, in their wakes) or the grid resolves the eddies, and over the bed the mean flow follows
the log law of the wall model. The profile, rather than
l_m^2 times the local strain: the local strain beside a stone or across the free surface is a
jump of one cell (from a stone's velocity to the water's, from the water's to the air's, or in
a stone's wake, 40-80 1/s against a mean shear of 2-5 1/s at 0.02 m cells), and l_m^2 on it gave
20 times the profile's eddy viscosity and broke the explicit viscous limit within 20 steps of a
cloud of stones.

Van Driest damping is for the viscous sublayer of a smooth wall. It measures y+ from the
domain's no-slip walls, with u_tau from the slip of the wall-adjacent cells; over a bed of
spheres that layer lies inside the bed, at rest, so u_tau ~ 0 and the damping switches nu_t
off over the whole depth. A bed of spheres is fully rough (k_s u_tau / nu ~ 1e4 >> 70): it has
no viscous sublayer, and the channel scenes run without the damping.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..boundaries import NO_SLIP, PERIODIC
from ..ops import cell_to_faces, diff, faces_to_cells, offset, window


def _safe_sqrt(x):
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def strain_rate_magnitude(padded, width, shape, dx, cut=None, kinds=None):
    """sqrt(2 S_ij S_ij) at cell centres from the padded face velocities [1/s]. With ``cut``
    (the rough bed's edge masks, ``rough_bed_acceleration``; ``kinds`` then too), the shear
    strain of a cell is the mean over its edges that do not touch the bed: the strain across
    the bed's edges, where the wall law carries the stress, is the merge's, not the flow's."""
    zero = (0, 0, 0)
    s2 = 0.0
    for c in range(3):
        # S_cc at cell i from faces i and i+1
        length = list(shape)
        length[c] += 1
        s_cc = diff(window(padded[c], width, zero, length), c) / dx
        s2 = s2 + 2.0 * s_cc**2
    for c, d in ((0, 1), (0, 2), (1, 2)):
        length = list(shape)
        length[c] += 1
        length[d] += 1
        Uc, Ud = padded[c], padded[d]
        # edge (face m along c, face t along d)
        duc_dd = window(Uc, width, zero, length) - window(Uc, width, offset(d, -1), length)
        dud_dc = window(Ud, width, zero, length) - window(Ud, width, offset(c, -1), length)
        e = 0.5 * (duc_dd + dud_dc) / dx
        keep = None if cut is None else 1.0 - _edge_mask(cut, c, d, length, kinds)
        # mean of the four edges around each cell
        n_c, n_d = shape[c], shape[d]
        if keep is not None:
            e = e * keep
        for axis, n in ((c, n_c), (d, n_d)):
            e = e.take(jnp.arange(n), axis=axis) + e.take(jnp.arange(1, n + 1), axis=axis)
            if keep is not None:
                keep = keep.take(jnp.arange(n), axis=axis) + keep.take(jnp.arange(1, n + 1), axis=axis)
        e = 0.25 * e if keep is None else jnp.where(keep > 0, e / jnp.maximum(keep, 1.0), 0.0)
        s2 = s2 + 4.0 * e**2
    return _safe_sqrt(s2)


def _edge_mask(cut, c, d, length, kinds):
    """The bed's edge mask of the (c, d) shear edges on the strain's edge grid ``length``
    (faces along c, ghost face included; edges along d): from the x or y component's mask."""
    masks = []
    for m, other in ((c, d), (d, c)):
        if m > 1:
            continue
        mask = cut[m][other]
        if mask.shape[m] < length[m]:                       # periodic along m: face n is face 0
            mask = jnp.concatenate([mask, jax.lax.slice_in_dim(mask, 0, 1, axis=m)], axis=m)
        masks.append(mask)
    return masks[0] if len(masks) == 1 else jnp.maximum(masks[0], masks[1])


def van_driest_damping(u_cells, kinds, wall_velocity, nu, dx, a_plus):
    """(1 - exp(-y+/A+))^2 with y+ to the nearest no-slip wall; 1 where there is none."""
    shape = u_cells[0].shape
    yplus = jnp.full(shape, jnp.inf, dtype=u_cells[0].dtype)
    for axis in range(3):
        for side in (0, 1):
            if kinds[axis][side] != NO_SLIP:
                continue
            n = shape[axis]
            first = 0 if side == 0 else n - 1
            slip2 = 0.0
            for comp in range(3):
                if comp != axis:
                    layer = jnp.take(u_cells[comp], jnp.array([first]), axis=axis)
                    slip2 = slip2 + (layer - wall_velocity[axis, side, comp]) ** 2
            u_tau = _safe_sqrt(nu * _safe_sqrt(slip2) / (0.5 * dx))
            y = (jnp.arange(n) + 0.5) * dx
            if side == 1:
                y = y[::-1]
            y = y.reshape([-1 if a == axis else 1 for a in range(3)])
            yplus = jnp.minimum(yplus, y * u_tau / nu)
    return jnp.where(jnp.isfinite(yplus), (1.0 - jnp.exp(-yplus / a_plus)) ** 2, 1.0)


KARMAN = 0.41


def bed_wall_heights(bed_faces, dx):
    """For the x and y faces (``bed_faces[0]``, ``bed_faces[1]``: the bed's solid fraction on
    them, z the last axis): z1 [m], the height of the lowest face of each column above the
    bed's last solid face over the column's mean solid surface, and 0 on every other face
    and in columns without bed. Host side (numpy), once per bed."""
    out = []
    for a in bed_faces[:2]:
        a = np.minimum(np.asarray(a, float), 1.0)
        nz = a.shape[-1]
        k = np.arange(nz)
        top = np.max(np.where(a > 0, k, -1), axis=-1)             # last face holding bed, -1 if none
        first = top + 1
        surface = np.sum(a, axis=-1) * dx                           # mean solid level of the column
        z1 = np.where((top >= 0) & (first < nz), (first + 0.5) * dx - surface, 0.0)
        out.append(np.where(k == first[..., None], z1[..., None], 0.0))
    return tuple(out)


def rough_bed_acceleration(u, kinds, heights, roughness, bed_faces, dx, weight=None):
    """-tau_c / (rho dx) of the rough-bed log law (module docstring) on the x and y faces
    [m/s^2], zero elsewhere, and for those components, along each axis, the masks of the edges
    (one more than the faces along the axis) that touch a face of the bed (``bed_faces``: its
    solid fraction on the faces of each component): the law carries all the stress that the
    bed takes, so the viscous and eddy stress on those edges is dropped. ``weight``: the share
    of each face's volume that is fluid (1 - the stones' face fraction), or None."""
    z0 = roughness / 30.0
    cells = faces_to_cells(u, kinds)
    # the other horizontal component on each face: the mean of the four faces around it
    other = (cell_to_faces(cells[1], kinds)[0], cell_to_faces(cells[0], kinds)[1])
    acc, cut = [], []
    for c in range(2):
        z1 = heights[c]
        wall = z1 > 0
        coef = jnp.where(wall, (KARMAN / jnp.log(jnp.where(wall, z1, 1.0) / z0)) ** 2, 0.0)
        speed = _safe_sqrt(u[c] ** 2 + other[c] ** 2)
        a = -coef * speed * u[c] / dx
        acc.append(a if weight is None else a * weight[c])
        solid = (bed_faces[c] > 0).astype(u[c].dtype)
        edges = []
        for d in range(3):
            mode = "wrap" if kinds[d][0] == PERIODIC else "edge"
            pad = [(0, 0)] * 3
            pad[d] = (1, 1)
            b = jnp.pad(solid, pad, mode=mode)
            n = solid.shape[d]
            edges.append(jnp.maximum(jax.lax.slice_in_dim(b, 0, n + 1, axis=d), jax.lax.slice_in_dim(b, 1, n + 2, axis=d)))
        under = jnp.concatenate([wall, jnp.zeros_like(wall[..., :1])], axis=-1)   # a floor's edge too
        edges[2] = jnp.maximum(edges[2], under.astype(edges[2].dtype))
        cut.append(tuple(edges))
    return tuple(acc), tuple(cut)


def mixing_length_viscosity(bed_fraction, water, dx, u_star):
    """nu_m = kappa u* d (1 - d / h) at cell centres [m^2/s] (module docstring), 0 in the bed
    and over the water: d = z - (the column's bed solid height), h = (the column's water height
    over the bed), from the bed's cell fraction and the cells' water fraction ``water``;
    ``u_star``: the columns' friction velocity [m/s] (``friction_velocity``)."""
    nz = bed_fraction.shape[-1]
    z = (jnp.arange(nz) + 0.5) * dx
    bed = jnp.minimum(bed_fraction, 1.0)
    level = jnp.sum(bed, axis=-1, keepdims=True) * dx
    depth = jnp.sum(jnp.clip(water, 0.0, 1.0) * (1.0 - bed), axis=-1, keepdims=True) * dx
    d = jnp.maximum(z - level, 0.0)
    return KARMAN * u_star * d * jnp.clip(1.0 - d / jnp.maximum(depth, dx), 0.0, 1.0)


def friction_velocity(wall, dx, kinds):
    """The friction velocity u* = (|tau_b| / rho)^(1/2) of each column [m/s], shape (nx, ny,
    1), from the wall law's acceleration ``wall`` on the x and y faces
    (``rough_bed_acceleration``): tau_c / rho = -wall_c dx, summed over the column and
    averaged from the two faces of each cell to its centre."""
    tau = tuple(jnp.sum(-w * dx, axis=-1, keepdims=True) for w in wall[:2])
    tx, ty = faces_to_cells(tau + (jnp.zeros_like(tau[0][:1, :1]),), kinds)[:2]
    return _safe_sqrt(_safe_sqrt(tx**2 + ty**2))


def smagorinsky(padded, width, shape, dx, cs, damping=None, floor=None, cut=None, kinds=None):
    """Eddy viscosity nu_t of (3) at cell centres [m^2/s]; with ``floor`` (a viscosity at cell
    centres [m^2/s], ``mixing_length_viscosity``) the larger of (3) and it; ``cut``: the rough
    bed's edges, left out of the strain (``strain_rate_magnitude``)."""
    rate = strain_rate_magnitude(padded, width, shape, dx, cut, kinds)
    length2 = (cs * dx) ** 2 if damping is None else (cs * dx) ** 2 * damping
    return length2 * rate if floor is None else jnp.maximum(length2 * rate, floor)
