"""A sphere held in a uniform stream: the drag that the coupling (5), (7), (10)-(11) gives a
stone at the Reynolds numbers and resolutions of the paper's channel, against the standard
drag curve of a sphere.

The box is periodic along the flow, ``length`` diameters long, with free-slip side walls
``width`` diameters apart, water only (no free surface), Smagorinsky LES (3). The water starts
at ``speed`` everywhere and the sphere is held (``Config.move_stones = False``), so nothing
drives the stream: it slows down, and the only sink of its momentum is the sphere (the walls are
free-slip, the box periodic). Two forces are recorded each step:

- on the stone, the fluid force of ``Coupling.force`` (the volume integral (10)-(11) by default,
  as in the channel): C_D = F_x / (1/2 rho U^2 A);
- on the water, the momentum it loses: in a periodic box the volume flux through every section
  is the same, so the water's momentum is rho L W^2 U with U the mean of the x-velocity over the
  box (the bulk velocity), and the force the sphere exerts on the water is -rho L W^2 dU/dt.

Both are averaged from ``settle`` diameters of travel (the start is impulsive) to ``0.9``
lengths (before the wake comes round the periodic box). The two agree for the exchange force,
which is written so that what the stone gains the water loses; the volume force leaves out the
momentum that the merge (5) takes from the water of the diffuse surface (README, Known limits).

Standard curve (``standard_drag``): Clift, Grace & Weber (1978), Table 5.2, for
260 < Re <= 3.38e5 (0.50 at Re = 1.5e5, against Schiller-Naumann's 0.44 above Re = 1000).
"""
from __future__ import annotations

import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from . import check_above

# log10 C_D as a polynomial in w = log10 Re over each range: Clift, Grace & Weber (1978), Table 5.2
_CGW = ((260.0, 1.5e3, (1.6435, -1.1242, 0.1558)),
        (1.5e3, 1.2e4, (-2.4571, 2.5558, -0.9295, 0.1049)),
        (1.2e4, 4.4e4, (-1.9181, 0.6370, -0.0636)),
        (4.4e4, 3.38e5, (-4.3390, 1.5809, -0.1546)))


def standard_drag(re: float) -> float:
    """C_D of a smooth sphere at Reynolds number ``re`` (260 < Re <= 3.38e5, below the drag crisis)."""
    for lo, hi, c in _CGW:
        if lo < re <= hi:
            w = math.log10(re)
            return 10.0 ** sum(ck * w ** k for k, ck in enumerate(c))
    raise ValueError(f"standard_drag: Re = {re!r}: must be in (260, 3.38e5]")


def stream_scene(d_over_dx: float = 5.0, *, speed: float = 2.0, diameter: float = 0.075, nu: float = 1e-6,
                 length: float = 10.0, width: float = 6.0, subcells: int = 2, cfl: float = 0.25,
                 force: str = "volume", rho: float = 1000.0, dtype=None):
    """(config, params, state, info) of the held sphere (module docstring): ``diameter`` [m] at
    ``d_over_dx`` cells across, in a box ``length`` x ``width`` x ``width`` diameters, water of
    kinematic viscosity ``nu`` [m^2/s] moving at ``speed`` [m/s]; dt = cfl dx / (1.5 speed) (the
    flow past the sphere is faster than the stream). ``info``: Re, dt, dx, the box [m]."""
    from .. import coupling
    from ..config import Config
    from ..params import make_params
    from ..state import init_state
    from ..stones import contact as ct
    from ..stones import dem, rigid, shapes

    check_above("stream_scene", (("d_over_dx", d_over_dx, 1.0), ("speed", speed, 0.0), ("diameter", diameter, 0.0),
                ("nu", nu, 0.0), ("length", length, 3.0), ("width", width, 1.0), ("cfl", cfl, 0.0)))
    dtype = dtype or jnp.result_type(float)
    D = diameter
    dx = D / d_over_dx
    nx, ny = round(length * d_over_dx), round(width * d_over_dx)
    L, W = nx * dx, ny * dx
    rho_s = 2650.0                  # a river stone's; held, it only weights the merge (5)
    clumps = shapes.pad_shapes([shapes.from_spheres([((0.0, 0.0, 0.0), D / 2)])], rho_s=rho_s, dtype=dtype)
    dcfg = dem.DEMConfig(n_stones=1, capacity=1, lo=(0.0, 0.0, 0.0), hi=(L, W, W), cell=L / 4, skin=0.1 * dx,
                         max_neighbors=0, periodic=(True, False, False))
    side = ("free_slip", "free_slip")
    cfg = Config(shape=(nx, ny, ny), boundaries=(("periodic", "periodic"), side, side), les=True, stones=dcfg,
                 move_stones=False,
                 coupling=coupling.Coupling(subcells=subcells, window=coupling.window_for(clumps, dx), force=force))
    dt = cfl * dx / (1.5 * speed)
    dp = dem.DEMParams(contact=ct.contact_params(dtype=dtype), clumps=clumps, gravity=jnp.zeros(3, dtype))
    params = make_params(cfg, dx=dx, dt=dt, rho=rho, mu=rho * nu, rho_s=rho_s, stones=dp, gravity=(0.0, 0.0, 0.0),
                         dtype=dtype)
    # off the cells' symmetry planes by a fraction of a cell, as a stone in a stream would be
    x0 = np.array([[0.3 * L, 0.5 * W + 0.1 * dx, 0.5 * W + 0.07 * dx]])
    ds = dem.init_state(dcfg, dp, rigid.init_body(x0, dtype=dtype))
    state = init_state(cfg, params, velocity=lambda x, y, z: (speed, 0.0, 0.0), stones=ds)
    return cfg, params, state, {"re": speed * D / nu, "dt": dt, "dx": dx, "box": (L, W, W), "diameter": D,
                                "speed": speed, "rho": rho}


def held_drag(d_over_dx: float = 5.0, *, settle: float = 3.0, **kw) -> dict:
    """Run ``stream_scene(d_over_dx, **kw)`` for 0.9 box lengths of travel and return the drag
    coefficients of the stone (its fluid force) and of the water (its loss of momentum), each
    the mean from ``settle`` diameters of travel on, with their histories by tenths of the run,
    the bulk velocity at the end [m/s], the error bits, and compile and run times [s]."""
    from ..step import make_step

    cfg, params, state, info = stream_scene(d_over_dx, **kw)
    L, W, _ = info["box"]
    D, U0, rho = info["diameter"], info["speed"], info["rho"]
    n = int(0.9 * L / U0 / info["dt"])
    step = make_step(cfg)

    def one(s, _):
        s = step(s, params)
        return s, (s.fluid_force[0][0, 0], jnp.mean(s.u[0]))

    run = jax.jit(lambda s: jax.lax.scan(one, s, None, length=n))
    t0 = time.perf_counter()
    compiled = run.lower(state).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    state, (fx, ub) = compiled(state)
    fx, ub = np.asarray(fx, float), np.asarray(ub, float)
    wall_s = time.perf_counter() - t0
    t = (np.arange(n) + 1) * info["dt"]
    area = math.pi * D * D / 4
    q = 0.5 * rho * area
    sel = t > settle * D / U0
    cd = fx / (q * ub ** 2)
    slope = np.polyfit(t[sel], ub[sel], 1)[0]
    u_mean = float(np.mean(ub[sel]))
    tenths = [float(np.mean(c)) for c in np.array_split(cd, 10)]
    return {"d_over_dx": d_over_dx, "re": info["re"], "cd_stone": float(np.mean(cd[sel])),
            "cd_water": float(-rho * L * W * W * slope / (q * u_mean ** 2)), "cd_standard": standard_drag(info["re"]),
            "cd_stone_by_tenth": tenths, "u_end": float(ub[-1]), "errors": int(state.errors), "steps": n,
            "cells": list(cfg.shape), "compile_s": compile_s, "wall_s": wall_s, "dt": info["dt"]}
