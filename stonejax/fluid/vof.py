"""Free-surface transport of the liquid fraction f, equation (6) of the paper:

    df/dt + div(f u) = 0,

with the face velocities u of the projected (divergence-free) field. The update is split by
direction (x, y, z on even steps, z, y, x on odd ones) in flux form with the dilatation
term of Weymouth & Yue (2010):

    f <- f - (F_{i+1/2} - F_{i-1/2}) + c_i (C_{i+1/2} - C_{i-1/2}),   c_i = [f_i^n >= 1/2],

where C = u dt / dx is the face Courant number and F the liquid volume (in cell volumes)
that crosses the face in the sweep. The divergence that the pressure solve leaves,
(div u)_i dt, is subtracted from the dilatation term in equal parts over the sweeps, so the
dilatation terms of a cell sum to zero: fluxes telescope and the liquid volume of a closed
box is conserved to round-off. With |C| <= 1/2 per sweep f stays in [0, 1], to round-off
plus the solver's divergence residual.

Flux schemes (``Config.vof``):

``DonorAcceptor``  Hirt & Nichols (1981), the paper's scheme: the donor's fraction, or the
                   acceptor's where the interface lies across the flow, limited by what the
                   donor holds. Piecewise constant: its gradient with respect to f is zero
                   almost everywhere except through the donor value.
``PLIC``           geometric piecewise-linear interface (mixed Youngs-centred normal of
                   Aulisa et al. 2007; plane-cube volumes of Scardovelli & Zaleski 2000),
                   as Basilisk's vof.h: the sharpest.
                   Its flux is a smooth function of f and of the normal inside each region of
                   the plane-cube formula, so gradients flow; the plane constant comes from the
                   closed-form inverse of the same paper and one Newton step, whose
                   derivative is the implicit function's.
``THINC``          THINC/WLIC (Xiao, Honma & Kono 2005; Yokoi 2007): inside interface cells a
                   tanh profile of sharpness ``beta`` along the sweep, weighted by the
                   interface normal's component, integrated exactly over the swept part of
                   the donor. Smooth in f (tanh, log cosh), so gradients flow through it;
                   zero gradient only where f is within ``eps`` of 0 or 1 (there it is the
                   upwind flux) and through sign(u), sign(grad f) and |n| (undefined on
                   measure-zero sets).
"""
from __future__ import annotations

import abc
import functools
import itertools

import equinox as eqx
import jax
import jax.numpy as jnp

from ..boundaries import FACE_NAMES, INFLOW, PERIODIC, layer, pad_axes
from ..ops import diff, divergence, offset, window
from .plic import plane_alpha, plane_volume


class VOFScheme(eqx.Module):
    """Liquid volume (in cell volumes) that leaves a donor cell through one face in a sweep.
    Subclasses name the interface normal they use, ``normal``: "youngs" or "myc", and
    whether their flux receives it at unit L1 norm, ``unit_normal``."""

    unit_normal = False

    def __check_init__(self):
        if self.normal not in ("youngs", "myc"):
            raise ValueError(f"{type(self).__name__}.normal = {self.normal!r}: must be 'youngs' or 'myc'")

    @abc.abstractmethod
    def flux(self, courant, upper, f_donor, f_acceptor, grad, d):
        """Args (arrays on the faces): |C|; whether the face is the donor's upper face along
        the sweep axis ``d``; the donor's and the acceptor's fractions; the donor's
        interface gradient of f (``normal``'s, at unit L1 norm with ``unit_normal``: three
        arrays). Returns the crossing volume, in [max(0, |C| - (1 - f_donor)), min(|C|,
        f_donor)]."""


def _weight(grad, d):
    """|n_d| / |n|_1: how much the interface normal points along the sweep."""
    norm1 = sum(jnp.abs(g) for g in grad)
    return jnp.abs(grad[d]) / jnp.where(norm1 > 0, norm1, 1.0)


def _bounded(vol, courant, f_donor):
    return jnp.clip(vol, jnp.maximum(courant - (1 - f_donor), 0.0), jnp.minimum(courant, f_donor))


class DonorAcceptor(VOFScheme):
    """Hirt & Nichols (1981) donor-acceptor flux."""

    normal: str = eqx.field(default="youngs", static=True)

    def flux(self, courant, upper, f_donor, f_acceptor, grad, d):
        # interface across the flow (normal mostly along the sweep): the acceptor's value
        f_ad = jnp.where(_weight(grad, d) >= 0.5, f_acceptor, f_donor)
        extra = jnp.maximum((1 - f_ad) * courant - (1 - f_donor), 0.0)
        return jnp.minimum(f_ad * courant + extra, f_donor)


def _log_cosh(x):
    a = jnp.abs(x)
    return a + jnp.log1p(jnp.exp(-2 * a)) - jnp.log(2.0)


class THINC(VOFScheme):
    """THINC/WLIC flux with sharpness ``beta`` (3.5 by default)."""

    beta: float = 3.5
    eps: float = 1e-8
    normal: str = eqx.field(default="youngs", static=True)

    def flux(self, courant, upper, f_donor, f_acceptor, grad, d):
        b = self.beta
        toward_exit = jnp.where(upper, grad[d], -grad[d])
        g = jnp.where(toward_exit >= 0, 1.0, -1.0)  # +1: liquid towards the exit face
        active = (f_donor > self.eps) & (f_donor < 1 - self.eps) & (toward_exit != 0)
        fs = jnp.where(active, f_donor, 0.5)
        # profile H(x') = (1 + g tanh(b (x' - x0))) / 2 on the donor, x' = 1 at the exit
        # face; its mean is f: tanh(b x0) = (cosh b - e^K) / sinh b, K = 2 b (f - 1/2) g
        k = 2 * b * (fs - 0.5) * g
        # |tanh(b x0)| kept below 1 by a margin that the dtype resolves (1 - 1e-15 is 1 in
        # float32, and arctanh(1) is infinite: fractions near 0 or 1 gave NaN)
        margin = max(1e-15, 2 * float(jnp.finfo(jnp.result_type(fs)).epsneg))
        t0 = jnp.clip((jnp.cosh(b) - jnp.exp(k)) / jnp.sinh(b), -1 + margin, 1 - margin)
        x0 = jnp.arctanh(t0) / b
        c = courant
        thinc = _bounded(0.5 * c + g / (2 * b) * (_log_cosh(b * (1 - x0)) - _log_cosh(b * (1 - c - x0))), c, fs)
        upwind = f_donor * c
        w = _weight(grad, d)
        return jnp.where(active, w * thinc + (1 - w) * upwind, upwind)


class PLIC(VOFScheme):
    """Geometric flux of the piecewise-linear interface: the interface normal (``normal``:
    "myc", the mixed Youngs-centred estimate, or "youngs"), the plane through
    the donor holding its fraction (``plic.plane_alpha``), and the exact liquid volume in
    the swept part of the donor (``plic.plane_volume``).

    Only faces whose donor is mixed (eps < f < 1 - eps, with a normal; eps is ``eps`` or 16
    ulps of the dtype, the larger) need the geometry; every other face carries f_donor |C|.
    A sweep gathers its mixed donors' faces into arrays of ``gather_share`` of the faces,
    computes the geometry there and scatters it back, and computes it at every face instead
    where more are mixed (``lax.cond``: the values are the same, the cost follows the
    surface; under ``jax.vmap`` both branches run). ``gather_share`` 0 or 1: every face,
    always."""

    eps: float = 1e-10
    normal: str = eqx.field(default="myc", static=True)
    gather_share: float = eqx.field(default=0.25, static=True)
    # the geometry below reads the normal's components many times: divided by its L1 norm
    # at the cells, XLA holds them in memory, computed once per cell, where it would
    # otherwise repeat the stencil in every fused loop that reads them (on the CPU, 64^2 and
    # the channel's 100 x 15 x 15 cells: the PLIC sweep in 0.6 and 0.3-0.7 of the time)
    unit_normal = True

    def __check_init__(self):
        super().__check_init__()
        if not 0.0 <= self.gather_share <= 1.0:
            raise ValueError(f"PLIC.gather_share = {self.gather_share!r}: must be in [0, 1]")

    def flux(self, courant, upper, f_donor, f_acceptor, grad, d):
        m = tuple(-g for g in grad)  # points from liquid to gas, one array per component
        has_normal = (jnp.abs(m[0]) + jnp.abs(m[1]) + jnp.abs(m[2])) > 0
        # a donor within eps of empty or full carries f_donor |C|, which differs from its
        # geometric flux by at most min(f, 1 - f): eps at least 16 ulps of the dtype (1 - 1e-10
        # is 1 in float32, whose round-off leaves 38-40 % of the cloud reach's cells with
        # 1e-10 < f < 1 - 1e-10, and 6-9 % with 1e-6 < f < 1 - 1e-6)
        eps = max(self.eps, 16 * float(jnp.finfo(jnp.result_type(f_donor)).eps))
        active = (f_donor > eps) & (f_donor < 1 - eps) & has_normal
        fs = jnp.where(active, f_donor, 0.5)
        m = tuple(jnp.where(has_normal, g, 1.0 if k == 0 else 0.0) for k, g in enumerate(m))
        upwind = f_donor * courant
        size = active.size
        cap = int(self.gather_share * size)

        def everywhere(_):
            return jnp.where(active, _swept_volume(courant, upper, fs, m, d), upwind)

        if not 0 < cap < size:
            return everywhere(None)

        def gathered(_):
            # the mixed faces first; the slots left over read the last face and are dropped
            idx = jnp.nonzero(active.ravel(), size=cap, fill_value=size)[0]
            take = lambda a: a.ravel().at[idx].get(mode="clip")
            vol = _swept_volume(take(courant), take(upper), take(fs), tuple(take(g) for g in m), d)
            return upwind.ravel().at[idx].set(vol, mode="drop").reshape(upwind.shape)

        return jax.lax.cond(jnp.sum(active) <= cap, gathered, everywhere, None)


def _swept_volume(c, upper, fs, m, d):
    """Liquid volume (in donor volumes) in the part |C| of a donor of fraction fs that
    crosses its upper (``upper``) or lower face along d, under the plane of normal m."""
    alpha = plane_alpha(m, fs)
    md = m[d]
    # the swept slab, rescaled to a unit cube: x_d = 1 - c + c x' (upper) or c x' (lower)
    alpha_s = jnp.where(upper, alpha - md * (1 - c), alpha)
    m_s = tuple(md * c if k == d else g for k, g in enumerate(m))
    return _bounded(c * plane_volume(m_s, alpha_s), c, fs)


def _pad_fraction(f, kinds, inflow_fraction, width):
    """Ghost cells for f: wrap, even reflection at walls and outflow, the inflow's
    fraction at inflow faces."""
    def ghosts(f, axis, side, kind):
        if kind == INFLOW:
            g = jnp.expand_dims(inflow_fraction[FACE_NAMES[axis][side]], axis).astype(f.dtype)
            return [jnp.broadcast_to(g, f.shape[:axis] + (1,) + f.shape[axis + 1:])] * width
        return [layer(f, axis, k, side) for k in range(width)]

    return pad_axes(f, kinds, width, ghosts)


def _neighbours(fp, shape, kinds):
    """The active axes and ``nb(o)``: f at offset ``o`` (one of -1, 0, 1 per axis) from each
    cell of ``shape`` padded by one layer, read from f padded by two. Periodic axes of one
    cell (the third axis of a 2-D run) are inactive: their offset is always 0."""
    active = tuple(b for b in range(3) if not (kinds[b][0] == PERIODIC and shape[b] == 1))
    ext = tuple(n + 2 for n in shape)
    start = (-1, -1, -1)

    def nb(o):
        return window(fp, 2, tuple(s + k for s, k in zip(start, o)), ext)

    return active, nb


def _shift(o, axis, k):
    return tuple(k if b == axis else v for b, v in enumerate(o))


def _youngs(active, nb):
    """Youngs (1982) gradient of f: central differences smoothed by (1, 2, 1) across."""
    out = []
    for a in range(3):
        if a not in active:
            out.append(None)
            continue
        trans = [b for b in active if b != a]
        g = 0.0
        for offs in itertools.product((-1, 0, 1), repeat=len(trans)):
            wgt = 1.0
            o = (0, 0, 0)
            for b, k in zip(trans, offs):
                wgt *= 2.0 if k == 0 else 1.0
                o = _shift(o, b, k)
            g = g + wgt * (nb(_shift(o, a, 1)) - nb(_shift(o, a, -1)))
        out.append(g / (2.0 * 4.0 ** len(trans)))
    zero = jnp.zeros_like(next(g for g in out if g is not None))
    return tuple(zero if g is None else g for g in out)


def _column(nb, o, k):
    """Sum of f over the three cells along k centred on offset o: a local height."""
    return nb(_shift(o, k, -1)) + nb(o) + nb(_shift(o, k, 1))


def _cross(nb, o, trans):
    """Sum of f over offset o and its neighbours along the axes ``trans``."""
    return nb(o) + sum(nb(_shift(o, t, j)) for t in trans for j in (-1, 1))


def _mixed_youngs_centred(active, nb):
    """Mixed Youngs-centred gradient of f (Aulisa, Manservisi, Scardovelli & Zaleski 2007).

    For each active axis k the centred-column estimate sums f over the three cells of a
    column along k (a local height function H) and takes grad f ~ (dH/dt, +-1) with
    central dH/dt along the other axes and the sign of the difference of the cross-shaped
    sums of f on the two sides along k: exact for planes that cross the 3^3 block's
    columns. Of these the one with the largest normalised k component (the flattest in
    its own frame) wins; Youngs' normal replaces it where Youngs' largest normalised
    component is smaller (interfaces near a diagonal, where columns leave the block). The selection is piecewise: its
    gradient with respect to f is that of the chosen estimate."""
    youngs = _youngs(active, nb)
    l1 = sum(jnp.abs(g) for g in youngs)
    safe = jnp.where(l1 > 0, l1, 1.0)
    y_top = functools.reduce(jnp.maximum, [jnp.abs(g) for g in youngs]) / safe
    best, best_score = youngs, jnp.full_like(l1, -1.0)
    zero = (0, 0, 0)
    for k in active:
        trans = [b for b in active if b != k]
        comp = [None] * 3
        for t in trans:
            comp[t] = 0.5 * (_column(nb, _shift(zero, t, 1), k) - _column(nb, _shift(zero, t, -1), k))
        comp[k] = jnp.where(_cross(nb, _shift(zero, k, -1), trans) > _cross(nb, _shift(zero, k, 1), trans), -1.0, 1.0)
        score = 1.0 / (1.0 + sum(jnp.abs(comp[t]) for t in trans))
        take = score > best_score
        best = tuple(g if c is None else jnp.where(take, c, g) for g, c in zip(best, comp))
        best_score = jnp.where(take, score, best_score)
    use_youngs = y_top < best_score
    return tuple(jnp.where(use_youngs, y, c) for y, c in zip(youngs, best))


def _interface_gradient(normal, fp, shape, kinds, unit=False):
    """Gradient of f (pointing into the liquid) at the cells of ``shape`` padded by one
    layer, from f padded by two; ``normal`` is "youngs" or "myc"; ``unit``: scaled to unit
    L1 norm where it is not zero (its direction is unchanged)."""
    active, nb = _neighbours(fp, shape, kinds)
    grads = _youngs(active, nb) if normal == "youngs" else _mixed_youngs_centred(active, nb)
    if not unit:
        return grads
    l1 = jnp.abs(grads[0]) + jnp.abs(grads[1]) + jnp.abs(grads[2])
    l1 = jnp.where(l1 > 0, l1, 1.0)
    return tuple(g / l1 for g in grads)


def _sweep(scheme, f, courant, dilatation, d, kinds, inflow_fraction, residual):
    """One directional sweep along axis d."""
    shape = f.shape
    fp = _pad_fraction(f, kinds, inflow_fraction, 2)
    # interface normal at cell centres, on the field padded by one layer
    grads = _interface_gradient(scheme.normal, fp, shape, kinds, scheme.unit_normal)
    length = list(shape)
    if kinds[d][0] != PERIODIC:
        length[d] += 1
    w = lambda arr, pad, k: window(arr, pad, offset(d, k), length)
    pos = courant >= 0
    # donor and acceptor at face m: cells m - 1 and m
    f_m1, f_0 = w(fp, 2, -1), w(fp, 2, 0)
    # the flux laws see fractions clamped to [0, 1]: a round-off excursion outside must not
    # let a face carry more than its swept volume (it would grow from step to step)
    f_don = jnp.clip(jnp.where(pos, f_m1, f_0), 0.0, 1.0)
    f_acc = jnp.clip(jnp.where(pos, f_0, f_m1), 0.0, 1.0)
    grad = tuple(jnp.where(pos, w(g, 1, -1), w(g, 1, 0)) for g in grads)
    vol = scheme.flux(jnp.abs(courant), pos, f_don, f_acc, grad, d)
    F = jnp.where(pos, vol, -vol)
    if kinds[d][0] == PERIODIC:
        dF = jnp.roll(F, -1, axis=d) - F
        dC = jnp.roll(courant, -1, axis=d) - courant
    else:
        dF, dC = diff(F, d), diff(courant, d)
    return f - dF + dilatation * (dC - residual)


def advect_fraction(scheme, f, u, dt, dx, kinds, inflow_fraction, odd_step):
    """Advance f by one step of (6) with the face velocities u. ``odd_step`` (traced bool)
    reverses the order of the sweeps."""
    courant = tuple(c * (dt / dx) for c in u)
    dilatation = (f >= 0.5).astype(f.dtype)
    axes = tuple(d for d in range(3) if not (kinds[d][0] == PERIODIC and f.shape[d] == 1))
    # the discrete divergence left by the pressure solve, shared out over the sweeps so the
    # dilatation terms sum to zero in every cell: the liquid volume is then conserved to
    # round-off whatever the solver tolerance
    residual = divergence(u, kinds, dx) * dt / len(axes)

    if len(axes) == 1:
        return _sweep(scheme, f, courant[axes[0]], dilatation, axes[0], kinds, inflow_fraction, residual)
    # one sweep per axis in the program, chosen by the loop: the two orders share it
    def sweep(d):
        return lambda f: _sweep(scheme, f, courant[d], dilatation, d, kinds, inflow_fraction, residual)

    sweeps = [sweep(d) for d in axes]
    order = jnp.where(odd_step, jnp.arange(len(axes))[::-1], jnp.arange(len(axes)))
    return jax.lax.fori_loop(0, len(axes), lambda i, f: jax.lax.switch(order[i], sweeps, f), f)
