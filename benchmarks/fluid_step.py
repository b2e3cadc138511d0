"""Fluid-step throughput: stonejax against jax-cfd on an n^3 periodic box (default 64^3).

Measures, per dtype (float32 and float64 by default), the compile time (first call,
compilation included) apart from the run time (second call, timed with
``block_until_ready``) of ``--steps`` steps under one jitted scan, the time per step and the
throughput in Mcell-steps/s = n^3 steps / seconds / 1e6, for

  stonejax_fft    the Taylor-Green vortex (nu = 1e-3) with its fastest solver, the FFT solve;
  stonejax_mgpcg  the same box made variable-density by a heavy sphere (radius 0.15 L at
                  the centre, density ratio 2.65), solved by MG-PCG (rtol 1e-5 in float32,
                  1e-6 in float64); ``iterations`` is the last step's CG count;
  jaxcfd_fft/cg   jax-cfd's ``semi_implicit_navier_stokes`` with ``pressure.solve_fast_diag``
                  and ``pressure.solve_cg`` (its default tolerances) on the same grid, from
                  its filtered random initial field, viscosity 1e-3, density 1, stonejax's dt,
                  float32 only.

Run:  python benchmarks/fluid_step.py [--n 64] [--steps 20] [--dtypes float32,float64]

Prints one JSON line per measurement and, last, one JSON object with the device, all
results and the ``ratios``: our throughput over the peer's (> 1 means stonejax is faster);
``vs_jaxcfd_fft`` is stonejax_fft/float32 over jaxcfd_fft, ``vs_jaxcfd_cg`` stonejax_mgpcg/
float32 over jaxcfd_cg, and the ``_float64`` ratios put our float64 runs over the same
float32 peer runs.
"""
import argparse
import json
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp

import stonejax
from stonejax.grid import cell_coordinates
from stonejax.rollout import _chunk
from stonejax.scenes import taylor_green

NU = 1e-3
RTOL = {"float32": 1e-5, "float64": 1e-6}


def measure(name, f, x, n, steps, dtype="float32", **extra):
    """Time ``f(x)`` (compile + run) and then ``f`` on its own output (run only), the way
    the jax-cfd peer script does; print and return the measurement with the second output."""
    t0 = time.perf_counter()
    out = jax.block_until_ready(f(x))
    t1 = time.perf_counter()
    out = jax.block_until_ready(f(out))
    run = time.perf_counter() - t1
    extra = {k: (v(out) if callable(v) else v) for k, v in extra.items()}
    r = dict(name=name, dtype=dtype, compile_s=t1 - t0, run_s=run, ms_per_step=1e3 * run / steps,
             mcell_steps_per_s=n**3 * steps / run / 1e6, **extra)
    print(json.dumps(r), flush=True)
    return r, out


def stonejax_runs(n, steps, dtype):
    dt = jnp.dtype(dtype)
    cfg, params, state = taylor_green(n, nu=NU, dtype=dt)
    x, y, z = cell_coordinates(cfg, params.dx)
    c, radius = jnp.pi, 0.15 * 2 * jnp.pi  # box centre and sphere radius, L = 2 pi
    sphere = (((x - c)**2 + (y - c)**2 + (z - c)**2) <= radius**2).astype(dt)
    cases = [("stonejax_fft", (cfg, params, state)),
             ("stonejax_mgpcg", taylor_green(n, nu=NU, solid=sphere, dtype=dt,
                                            pressure_solver=stonejax.MGPCG(rtol=RTOL[dtype])))]
    results = []
    for name, (cfg, params, state) in cases:
        if state.u[0].dtype != dt or params.dx.dtype != dt:
            raise RuntimeError(f"{name}: asked for {dt}, got state {state.u[0].dtype}, params {params.dx.dtype}")
        step = stonejax.make_step(cfg)
        extra = dict(solver=type(cfg.pressure_solver).__name__, errors=lambda s: int(s.errors))
        if name == "stonejax_mgpcg":
            extra["iterations"] = lambda s: int(s.solve_iterations)
        r, out = measure(name, lambda s: _chunk(step, s, params, steps), state, n, steps, dtype, **extra)
        if r["errors"]:
            print(f"{name}/{dtype}: error bits {r['errors']} set "
                  f"({stonejax.SimulationError(r['errors'], int(out.error_step), float(out.dt_stable))})",
                  file=sys.stderr)
        results.append(r)
    return results, float(params.dt)


def jaxcfd_runs(n, steps, dt):
    """The peer script's setup, in float32 (x64 off for tracing and running alike)."""
    try:
        import jax_cfd.base as cfd
        from jax_cfd.base import pressure
    except ImportError as e:
        print(f"jax_cfd not importable ({e}); skipping the peer", file=sys.stderr)
        return [], {}
    with jax.enable_x64(False):
        grid = cfd.grids.Grid((n, n, n), domain=((0, 2 * jnp.pi),) * 3)
        v0 = cfd.initial_conditions.filtered_velocity_field(
            jax.random.PRNGKey(0), grid, maximum_velocity=1.0, peak_wavenumber=4)
        info = dict(jaxcfd_dtype="float32 (x64 off for jax-cfd)", jaxcfd_dt=dt,
                    jaxcfd_dt_source="stonejax taylor_green params.dt (cfl 0.2)",
                    jaxcfd_stable_time_step=cfd.equations.stable_time_step(1.0, 0.5, NU, grid),
                    jaxcfd_initial_field="filtered_velocity_field(PRNGKey(0), max 1, peak wavenumber 4)")
        results = []
        for name, ps in (("jaxcfd_fft", pressure.solve_fast_diag), ("jaxcfd_cg", pressure.solve_cg)):
            step = cfd.equations.semi_implicit_navier_stokes(
                density=1.0, viscosity=NU, dt=dt, grid=grid, pressure_solve=ps)
            r, out = measure(name, jax.jit(cfd.funcutils.repeated(step, steps)), v0, n, steps)
            if out[0].dtype != jnp.float32:
                raise RuntimeError(f"{name}: ran in {out[0].dtype}, not float32")
            results.append(r)
    return results, info


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=64)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--dtypes", default="float32,float64")
    args = ap.parse_args()
    results = []
    for dtype in args.dtypes.split(","):
        rs, dt = stonejax_runs(args.n, args.steps, dtype.strip())
        results += rs
    peer, info = jaxcfd_runs(args.n, args.steps, dt)
    results += peer
    tput = {(r["name"], r["dtype"]): r["mcell_steps_per_s"] for r in results}

    def ratio(ours, dtype, theirs):
        a, b = tput.get((ours, dtype)), tput.get((theirs, "float32"))
        return a / b if a is not None and b is not None else None

    ratios = {f"vs_jaxcfd_{peer_solver}{suffix}": ratio(ours, dtype, f"jaxcfd_{peer_solver}")
              for dtype, suffix in (("float32", ""), ("float64", "_float64"))
              for ours, peer_solver in (("stonejax_fft", "fft"), ("stonejax_mgpcg", "cg"))}
    dev = jax.devices()[0]
    print(json.dumps(dict(device=dict(device_kind=dev.device_kind, platform=dev.platform,
                                      cpu_count=os.cpu_count()),
                          n=args.n, steps=args.steps, results=results, ratios=ratios,
                          note="ratios are stonejax throughput / jax-cfd throughput", **info)))


if __name__ == "__main__":
    main()
