"""A sphere settling in a closed box of still water: the test of the drag that the coupling
(5), (7), (10)-(11) gives without any drag law, against the Schiller-Naumann correlation

    C_D = 24 / Re (1 + 0.15 Re^0.687),   U = sqrt(4 (s - 1) g D / (3 C_D)),   Re = U D / nu,

s = rho_s / rho_w. For a chosen particle Reynolds number Re the viscosity is set to
nu = U D / Re with U the correlation's terminal velocity, so the simulated sphere should fall
at U in an unbounded fluid.

A box slows a sphere down, and the walls' effect does not fall off like D / W at these
Reynolds numbers: measured at D/dx = 4 over boxes 6 to 24 D wide (``benchmarks/settling_walls.py``)
U(W) approaches U_inf like (D/W)^2.5 to (D/W)^6 (the far field of a settling sphere decays faster
than the Stokeslet's 1/r once the Oseen length nu/U is shorter than the distance to the walls),
so a linear extrapolation in D / W from 6 and 8 D overshoots U_inf by 3 to 17 %. ``wall_factor``
measures f(W) = U(W) / U(16 D) at D/dx = 4 instead, and a run in a box W wide at any resolution
is divided by it; f agrees between D/dx = 4 and 8 within 0.4 % (6 D against 8 D boxes), and a
16 D box is within 0.3 % of 24 D.
"""
from __future__ import annotations

import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from . import check_above


MERGE = 0.15     # Coupling.merge_viscous of the settling scenes, calibrated here (README)


def schiller_naumann_velocity(re: float, diameter: float, ratio: float, g: float = 9.81) -> float:
    """Terminal velocity [m/s] of the Schiller-Naumann drag at particle Reynolds number ``re``."""
    cd = 24.0 / re * (1.0 + 0.15 * re ** 0.687)
    return math.sqrt(4.0 / 3.0 * (ratio - 1.0) * g * diameter / cd)


def settling_scene(re, *, d_over_dx=8.0, width=6.0, height=12.0, subcells=2, ratio=2.0, diameter=0.04,
                   rho=1000.0, force="exchange", dt_scale=1.0, merge=None, dtype=None):
    """(config, params, state, info) of a sphere at rest near the top of a closed box
    ``width`` x ``width`` x ``height`` diameters; ``info`` holds U_SN, nu and dt. ``force``:
    the fluid force of ``coupling.Coupling``; ``merge``: its ``merge_viscous`` (default ``MERGE``,
    0 for the merge (5) once per step). The step is dt_scale x min(0.07 dx^2 / nu, 0.2 dx / U_SN);
    with the relaxed merge the terminal velocity hardly depends on it, with (5) it does
    (README, Known limits)."""
    from .. import coupling
    from ..config import Config
    from ..params import make_params
    from ..state import init_state
    from ..stones import contact as ct
    from ..stones import dem, rigid, shapes

    check_above("settling_scene", (("re", re, 0.0), ("d_over_dx", d_over_dx, 1.0), ("width", width, 1.0),
                ("height", height, 3.0), ("ratio", ratio, 1.0), ("dt_scale", dt_scale, 0.0)))
    dtype = dtype or jnp.result_type(float)
    D = diameter
    dx = D / d_over_dx
    nw, nh = round(width * d_over_dx), round(height * d_over_dx)
    U = schiller_naumann_velocity(re, D, ratio)
    nu = U * D / re
    dt = dt_scale * min(0.07 * dx ** 2 / nu, 0.2 * dx / U)     # the wake is faster than U: CFL 0.5 needs 0.2
    clumps = shapes.pad_shapes([shapes.from_spheres([((0.0, 0.0, 0.0), D / 2)])], rho_s=rho * ratio, dtype=dtype)
    Lx, Lz = nw * dx, nh * dx
    dcfg = dem.DEMConfig(n_stones=1, capacity=1, lo=(0.0, 0.0, 0.0), hi=(Lx, Lx, Lz), cell=Lx / 2,
                         skin=0.1 * dx, max_neighbors=0)
    wall = ("no_slip", "no_slip")
    cfg = Config(shape=(nw, nw, nh), boundaries=(wall, wall, wall), stones=dcfg,
                 coupling=coupling.Coupling(subcells=subcells, window=coupling.window_for(clumps, dx), force=force,
                                               merge_viscous=MERGE if merge is None else merge))
    dp = dem.DEMParams(contact=ct.contact_params(dtype=dtype), clumps=clumps,
                       gravity=jnp.asarray([0.0, 0.0, -9.81], dtype))
    params = make_params(cfg, dx=dx, dt=dt, rho=rho, mu=rho * nu, rho_s=rho * ratio, stones=dp, dtype=dtype)
    x0 = np.array([[Lx / 2, Lx / 2, Lz - 1.5 * D]])
    ds = dem.init_state(dcfg, dp, rigid.init_body(x0, dtype=dtype))
    z = (np.arange(nh) + 0.5) * dx
    state = init_state(cfg, params, pressure=np.broadcast_to(rho * 9.81 * (Lz - z), (nw, nw, nh)), stones=ds)
    return cfg, params, state, {"u_sn": U, "nu": nu, "dt": dt, "diameter": D}


def settling(re, *, chunk=None, max_steps=20000, floor=2.0, plateau=None, **kw) -> dict:
    """Release the sphere of ``settling_scene(re, **kw)`` and follow it until its centre is
    ``floor`` diameters above the bottom (or, with ``plateau`` = tol, until its velocity
    changed by less than tol relative over the last 0.1 s). Returns the terminal velocity
    (the fastest fall: the sphere speeds up monotonically and slows only near the floor)
    over U_SN, with the velocity history, compile and run wall times [s] and the step count.
    ``chunk``: steps between records (default: 50, or fewer to record every 0.02 s)."""
    from ..step import make_step

    cfg, params, state, info = settling_scene(re, **kw)
    step = make_step(cfg)
    chunk = chunk or max(1, min(50, round(0.02 / info["dt"])))      # a record every 0.02 s at most
    run = jax.jit(lambda s: jax.lax.scan(lambda c, _: (step(c, params), None), s, None, length=chunk)[0])
    D = info["diameter"]
    t0 = time.perf_counter()
    run.lower(state).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    ts, vs = [], []
    steps = 0
    while steps < max_steps:
        state = run(state)
        steps += chunk
        ts.append(float(state.t))
        vs.append(-float(state.stones.body.v[0, 2]))
        if int(state.errors) or float(state.stones.body.x[0, 2]) < floor * D:
            break
        if plateau is not None and ts[-1] - ts[0] > 0.3:
            k = int(np.searchsorted(ts, ts[-1] - 0.1))
            if abs(vs[-1] - vs[k]) < plateau * vs[-1]:
                break
    wall_s = time.perf_counter() - t0
    return {"re": re, "u_over_usn": max(vs) / info["u_sn"], "t": ts, "v_over_usn": [v / info["u_sn"] for v in vs],
            "errors": int(state.errors), "compile_s": compile_s, "wall_s": wall_s, "steps": steps, **info}


HEIGHT = {1.0: 10.0, 10.0: 12.0, 100.0: 24.0}     # box heights [D] long enough to reach U (0.3 % at Re 10)


def wall_factor(re, width, *, far=16.0, d_over_dx=4.0, merge=0.0, **kw) -> float:
    """f(W) = U(W) / U(far) [-]: the box's effect on the terminal velocity, from two runs at
    ``d_over_dx`` (default 4) in boxes ``width`` and ``far`` diameters wide, with the merge (5)
    once per step (``merge`` = 0: at D/dx = 4 the relaxed merge of ``MERGE`` is outside its range
    at Re 100) (``kw`` as for ``settling``: height, dtype...)."""
    u = [settling(re, d_over_dx=d_over_dx, width=w, merge=merge, **kw) for w in (width, far)]
    for w, r in zip((width, far), u):
        if r["errors"]:
            raise RuntimeError(f"wall_factor: Re {re:g}, {w:g} D box: error bits {r['errors']}")
    return u[0]["u_over_usn"] / u[1]["u_over_usn"]
