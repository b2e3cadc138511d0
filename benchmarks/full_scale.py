"""Cost of the paper's full-scale runs: the scene files ``stone_cloud`` (the 38 m channel fed
with 360 kg of stones, 0.01 m cells) and ``stone_cloud_reach`` (the 4 m periodic reach at
the paper's cells, 1 m wide) as they ship, or with ``--set`` overrides.

Per scene: the cells, stones, DEM substeps, the coupling's window groups ((stones, cells) per
group, ``coupling.window_groups_for``), time step and the steps of the file's run; XLA's
buffer assignment of one compiled step (arguments, outputs, temporaries: the device memory a
step needs, on the device the script runs on) and its count of the bytes a step reads and
writes (each loop body, such as the pressure solve's, counted once: a lower bound, from which
a memory-bandwidth bound on the step's time follows); the compile time of a jitted scan of
``--steps`` steps apart from its run time; the time per step and the projected wall time of
the file's whole run (time per step x steps, the feed's host work between chunks left out);
the error bits after the run and the last pressure solve's iterations and residual.
``--compile-only`` stops after the buffer assignment (no step is run). ``--devices N``
shares the grid out along x over N devices (``stonejax.sharding``); the memory is then that
of one device's share.

Run:  python benchmarks/full_scale.py [--scene stone_cloud_reach] [--steps 5] [--compile-only]
                                      [--devices 1] [--set channel.length=2.0 ...]

Prints one JSON line per scene and, last, one JSON object with the device and all results.
No peer runs these scenes (``channel_step.py``).
"""
import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(__file__))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from _common import device, time_scan  # noqa: E402

GIB = 2.0 ** 30


def measure(scene, steps, overrides=(), compile_only=False, devices=1):
    """The record of one scene (module docstring)."""
    from stonejax.scenes import files
    from stonejax.sharding import check_devices, shard_grid
    from stonejax.step import make_step

    check_devices(files.cells_along_x(files.read(scene, tuple(overrides))), devices)

    t0 = time.perf_counter()
    cfg, params, state, run = files.load(scene, dtype=jnp.float32, overrides=tuple(overrides))
    state, params = shard_grid(state, cfg, devices), shard_grid(params, cfg, devices)
    build_s = time.perf_counter() - t0
    step = make_step(cfg)
    t0 = time.perf_counter()
    compiled = jax.jit(step).lower(state, params).compile()
    mem = compiled.memory_analysis()
    row = {"scene": scene, "overrides": list(overrides), "cells": list(cfg.shape),
           "mcells": round(float(jnp.prod(jnp.asarray(cfg.shape))) / 1e6, 3),
           "stones": cfg.stones.n_stones, "n_sub": cfg.stones.n_sub,
           "window_groups": [list(g) for g in cfg.coupling.window_groups] or [[cfg.stones.n_stones, cfg.coupling.window]],
           "dt": run["dt"], "run_steps": run["steps"],
           "dtype": "float32", "devices": devices, "build_s": round(build_s, 1), "step_compile_s": round(time.perf_counter() - t0, 1)}
    if mem is not None:
        row.update({"argument_gib": round(mem.argument_size_in_bytes / GIB, 3),
                    "output_gib": round(mem.output_size_in_bytes / GIB, 3),
                    "temp_gib": round(mem.temp_size_in_bytes / GIB, 3),
                    "step_memory_gib": round((mem.argument_size_in_bytes + mem.output_size_in_bytes
                                              + mem.temp_size_in_bytes) / GIB, 3)})
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    if cost and "bytes accessed" in cost:        # XLA's count, each loop body once: a lower bound
        row["bytes_accessed_gib_per_step"] = round(cost["bytes accessed"] / GIB, 2)
    if compile_only:
        return row
    compile_s, wall, out = time_scan(step, state, params, steps)
    per = wall / steps
    row.update({"steps": steps, "compile_s": round(compile_s, 1), "run_s": round(wall, 2),
                "ms_per_step": round(1e3 * per, 1),
                "mcell_steps_per_s": round(row["mcells"] * steps / wall, 3),
                "projected_run_h": round(per * run["steps"] / 3600, 2), "errors": int(out.errors),
                "last_solve_iterations": int(out.solve_iterations),
                "last_solve_residual": float(out.solve_residual)})
    return row


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="stone_cloud_reach,stone_cloud", help="scene files, comma-separated")
    ap.add_argument("--steps", type=int, default=5, help="steps timed per scene")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scene overrides")
    ap.add_argument("--compile-only", action="store_true", help="only the buffer assignment, no step run")
    ap.add_argument("--devices", type=int, default=1, help="devices the grid is shared out over, along x")
    args = ap.parse_args()
    if args.steps < 1:
        ap.error(f"--steps {args.steps}: must be >= 1")
    rows = []
    for scene in args.scene.split(","):
        row = measure(scene, args.steps, args.set, args.compile_only, args.devices)
        rows.append(row)
        print(json.dumps(row), flush=True)
    print(json.dumps({"benchmark": "full_scale", "device": device(), "results": rows}))


if __name__ == "__main__":
    main()
