"""Cost of the reverse-mode gradient against the forward rollout, for 100, 1000 and 10000
fluid steps of a coupled one-stone scene (a compact stone bouncing down a rough bed in water,
``scenes.bounce.bouncing_stone(water=True)``, D/dx = 4, 16 x 6 x 18 cells, 17 DEM substeps per
fluid step, float64): wall time of the forward run of the loss and of its gradient in (h, E),
and the peak temporary memory XLA plans for each (``memory_analysis`` of the compiled
program), with the checkpointing used (``calibrate.trajectory_rollout``: two-level, about
sqrt(N) segments of sqrt(N) steps, so memory should grow like sqrt(N)).

jax-cfd's checkpointed gradient (its peer script, 32^3 x 50 steps) runs in the same process
where jax-cfd is installed.

Run:  python benchmarks/gradient_cost.py [--steps 100 1000 10000] [--no-peer]
The last line printed is one JSON object with ``ratios``.
"""
import argparse
import json
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
from _common import device  # noqa: E402

from stonejax import calibrate as cal  # noqa: E402
from stonejax.scenes.bounce import bouncing_stone  # noqa: E402


def _timed(f, *args):
    c0 = time.perf_counter()
    compiled = jax.jit(f).lower(*args).compile()
    compile_s = time.perf_counter() - c0
    mem = compiled.memory_analysis()
    temp = int(getattr(mem, "temp_size_in_bytes", 0)) if mem is not None else None
    jax.block_until_ready(compiled(*args))
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(*args))
    return time.perf_counter() - t0, compile_s, temp


def stonejax_case(n_steps):
    b = bouncing_stone("compact", h=0.2, E=1e7, water=True, d_over_dx=4, length=0.16, width=0.06)
    roll = cal.trajectory_rollout(b.step, n_steps, 1, checkpoint="sqrt")

    def loss(h, E):
        t, x, q = roll(b.state, cal.with_contact(b.params, {"h": h, "E": E}))
        return jnp.sum(x[-1, 0]) + jnp.mean(x[:, 0, 2])

    h, E = jnp.asarray(0.3), jnp.asarray(5e6)
    fwd, fwd_c, fwd_mem = _timed(loss, h, E)
    grad, grad_c, grad_mem = _timed(jax.grad(loss, argnums=(0, 1)), h, E)
    return {"steps": n_steps, "cells": list(b.config.shape), "n_sub": b.config.stones.n_sub,
            "forward_s": fwd, "grad_s": grad, "grad_over_forward": grad / fwd,
            "forward_compile_s": fwd_c, "grad_compile_s": grad_c,
            "forward_temp_bytes": fwd_mem, "grad_temp_bytes": grad_mem, "checkpoint": "sqrt"}


def jaxcfd_peer():
    try:
        import jax_cfd.base as cfd
        from jax_cfd.base import pressure
    except ImportError:
        print("jax-cfd not installed: no peer (pip install '.[bench]')")
        return None
    n, steps = 32, 50
    grid = cfd.grids.Grid((n, n, n), domain=((0, 2 * jnp.pi),) * 3)
    v0 = cfd.initial_conditions.filtered_velocity_field(jax.random.PRNGKey(0), grid, maximum_velocity=1.0,
                                                         peak_wavenumber=4)
    dt = cfd.equations.stable_time_step(1.0, 0.5, 1e-3, grid)
    out = {}
    for name, ps in (("fft", pressure.solve_fast_diag), ("cg", pressure.solve_cg)):
        def loss(visc, ps=ps):
            step = cfd.equations.semi_implicit_navier_stokes(density=1.0, viscosity=visc, dt=dt, grid=grid,
                                                              pressure_solve=ps)
            v = cfd.funcutils.repeated(jax.checkpoint(step), steps)(v0)
            return sum(jnp.sum(c.data ** 2) for c in v)
        tf, _, _ = _timed(loss, jnp.asarray(1e-3))
        tg, _, _ = _timed(jax.grad(loss), jnp.asarray(1e-3))
        out[name] = {"forward_s": tf, "grad_s": tg, "grad_over_forward": tg / tf}
        print(f"jax-cfd {name} {n}^3 x {steps} steps: forward {tf:.3f} s, grad {tg:.3f} s, ratio {tg / tf:.2f}",
              flush=True)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, nargs="+", default=[100, 1000, 10000])
    ap.add_argument("--no-peer", action="store_true")
    args = ap.parse_args()
    rows = []
    for n in args.steps:
        r = stonejax_case(n)
        rows.append(r)
        print(json.dumps(r), flush=True)
    if len(rows) > 1 and all(r["grad_temp_bytes"] for r in rows):
        n = np.log([r["steps"] for r in rows])
        m = np.log([r["grad_temp_bytes"] for r in rows])
        slope = float(np.polyfit(n, m, 1)[0])
    else:
        slope = None
    peer = None if args.no_peer else jaxcfd_peer()
    print(json.dumps({"device": device(), "rows": rows, "memory_growth_exponent": slope, "peer_jaxcfd": peer,
                      "ratios": {f"grad_over_forward_{r['steps']}": r["grad_over_forward"] for r in rows}}))


if __name__ == "__main__":
    main()
