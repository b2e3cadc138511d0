"""Compile time against run time under XLA's default CPU code generator and under the older
one that the command line and the tests select (``stonejax.xla_flags``).

Each setting runs in its own child process (XLA reads its flags once, when JAX starts its
backend), on the building of a scene and two programs:

  scene_build     building the demo's scene (``channel.channel_reach(length=2.0)``, float32)
                  in a fresh process: about 230 small programs (array operations run one by
                  one, and the jitted shape and contact set-up) compiled on first use;

  channel_step    the demo's scene (one compact stone on a 2 m reach of the paper's channel,
                  float32): a jitted scan of ``--steps`` coupled steps; compile time (first
                  call less second) apart from the time per step;
  settling_grad   d v_z / d rho_s of a sphere settling in a 16 x 16 x 32 box of water over 20
                  coupled steps, float64 (reverse mode through the projection's adjoint
                  solve): the compile of the gradient program (``lower().compile()``) apart
                  from one evaluation.

Each child also prints its results' values (the largest water speed after the scan, the
gradient), so the two settings can be compared: they differ at round-off.

Run:  python benchmarks/compile_time.py [--steps 100]   (about 2.5 minutes on 2 CPU cores)
Prints one JSON line per child and, last, one JSON object with the device, both children's
results and the ``ratios``: the default's time over the older generator's (> 1: the older
one is faster).
"""
import argparse
import json
import os
import subprocess
import sys
import time

FLAG = "--xla_cpu_use_fusion_emitters=false"


def run_child(steps):
    import dataclasses

    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    sys.path.insert(0, os.path.dirname(__file__))
    from _common import device, time_scan

    from stonejax.scenes.channel import channel_reach
    from stonejax.scenes.settling import settling_scene
    from stonejax.step import make_step

    out = {"device": device(), "xla_flags": os.environ.get("XLA_FLAGS", "")}
    t0 = time.perf_counter()
    r = channel_reach(length=2.0, dtype=jnp.float32)
    out["scene_build_s"] = time.perf_counter() - t0
    compile_s, run_s, final = time_scan(make_step(r.config), r.state, r.params, steps)
    out["channel_step"] = {"cells": list(r.config.shape), "steps": steps, "compile_s": compile_s,
                           "ms_per_step": 1e3 * run_s / steps, "errors": int(final.errors),
                           "max_u": float(max(jnp.abs(c).max() for c in final.u))}

    cfg, params, state, info = settling_scene(10.0, d_over_dx=4.0, width=4.0, height=8.0)
    step, rho0, clumps0 = make_step(cfg), params.rho_s, params.stones.clumps

    def vz(rho_s):
        s = rho_s / rho0
        clumps = dataclasses.replace(clumps0, mass=s * clumps0.mass, inertia=s * clumps0.inertia)
        p = dataclasses.replace(params, rho_s=rho_s, stones=dataclasses.replace(params.stones, clumps=clumps))
        end = jax.lax.scan(lambda c, _: (step(c, p), None), state, None, length=20)[0]
        return end.stones.body.v[0, 2]

    rho = jnp.asarray(float(rho0))
    t0 = time.perf_counter()
    grad = jax.jit(jax.grad(vz)).lower(rho).compile()
    c_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    g = float(grad(rho))
    out["settling_grad"] = {"cells": list(cfg.shape), "steps": 20, "compile_s": c_s,
                            "run_s": time.perf_counter() - t0, "dvz_drho_s": g}
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(run_child(args.steps)))
        return
    results = {}
    for name, flags in (("default", ""), ("older_generator", FLAG)):
        env = dict(os.environ, XLA_FLAGS=flags, STONEJAX_XLA_DEFAULT="1", JAX_ENABLE_COMPILATION_CACHE="false")  # compiles, not cache reads
        done = subprocess.run([sys.executable, __file__, "--child", "--steps", str(args.steps)], env=env,
                              capture_output=True, text=True)
        if done.returncode != 0:
            results[name] = {"error": done.stderr.strip().splitlines()[-1:]}
        else:
            results[name] = json.loads(done.stdout.strip().splitlines()[-1])
        print(json.dumps({"setting": name, **results[name]}), flush=True)
    a, b = results["default"], results["older_generator"]
    ratios = {}
    if "error" not in a and "error" not in b:
        ratios = {"scene_build": a["scene_build_s"] / b["scene_build_s"],
                  "channel_compile": a["channel_step"]["compile_s"] / b["channel_step"]["compile_s"],
                  "channel_step": a["channel_step"]["ms_per_step"] / b["channel_step"]["ms_per_step"],
                  "grad_compile": a["settling_grad"]["compile_s"] / b["settling_grad"]["compile_s"],
                  "grad_run": a["settling_grad"]["run_s"] / b["settling_grad"]["run_s"]}
    print(json.dumps({"device": a.get("device"), "results": results, "ratios": ratios,
                      "note": "ratios are the default's time over the older generator's"}))


if __name__ == "__main__":
    main()
