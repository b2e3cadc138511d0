"""Throughput of the coupled channel step: the one-stone reach of the paper's channel
(``stonejax.scenes.channel``: rough bed, VOF free surface, Smagorinsky LES, one stone with
DEM substeps and the balanced fluid force, the channel's) at one or more cell sizes.

Measures, per cell size, the compile time (first call of a jitted scan of ``--steps`` steps,
compilation included) apart from the run time (second call, timed with
``block_until_ready``; the best of ``--repeat`` such calls), the time per step and the
throughput in Mcell-steps/s, for the coupled step, for the same step with the stone held (no
DEM substeps: the fluid's share), and for the coupled step with the volume force alone (the
balanced force evaluates the exchange force too: its cost), and for the coupled step under
the log bed law (``bed_law = "log"``: the wall law and the mixing length's eddy viscosity;
its own reach, at that law's shallower depth, so compare the throughput).
No peer runs this scene: jax-cfd has no
free surface or stones, LIGGGHTS no fluid (``fluid_step.py`` and ``dem_throughput.py`` time
the two halves against them).

Run:  python benchmarks/channel_step.py [--dx 0.02] [--length 2.0] [--steps 50] [--repeat 1]
                                        [--float64]

Prints one JSON line per measurement and, last, one JSON object with the device and all
results.
"""
import argparse
import dataclasses
import json
import os
import sys

sys.path.insert(0, os.path.dirname(__file__))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from _common import device, time_scan  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dx", default="0.02", help="cell sizes [m], comma-separated")
    ap.add_argument("--length", type=float, default=2.0, help="reach length [m]")
    ap.add_argument("--width", type=float, default=0.3, help="reach width [m]")
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--repeat", type=int, default=1, help="timed scans per case; the best is reported")
    ap.add_argument("--float64", action="store_true")
    args = ap.parse_args()
    if args.float64:
        jax.config.update("jax_enable_x64", True)
    from stonejax.scenes.channel import channel_reach
    from stonejax.step import make_step

    dtype = jnp.float64 if args.float64 else jnp.float32
    rows = []
    for dx in (float(v) for v in args.dx.split(",")):
        r = channel_reach(length=args.length, width=args.width, dx=dx, dtype=dtype)
        volume = dataclasses.replace(r.config.coupling, force="volume")
        log = channel_reach(length=args.length, width=args.width, dx=dx, bed_law="log", dtype=dtype)
        variants = {"coupled": (r, r.config),
                    "stone_held": (r, dataclasses.replace(r.config, move_stones=False)),
                    "coupled_volume_force": (r, dataclasses.replace(r.config, coupling=volume)),
                    "coupled_log_bed": (log, log.config)}
        for name, (reach, cfg) in variants.items():
            cells = int(jnp.prod(jnp.asarray(cfg.shape)))
            compile_s, wall, out = time_scan(make_step(cfg), reach.state, reach.params, args.steps,
                                             args.repeat)
            row = {"case": name, "dx": dx, "cells": list(cfg.shape), "n_sub": cfg.stones.n_sub,
                   "dtype": str(jnp.dtype(dtype)), "steps": args.steps, "repeats": args.repeat,
                   "compile_s": round(compile_s, 2),
                   "run_s": round(wall, 3), "ms_per_step": round(1e3 * wall / args.steps, 2),
                   "mcell_steps_per_s": round(cells * args.steps / wall / 1e6, 3),
                   "errors": int(out.errors)}
            rows.append(row)
            print(json.dumps(row), flush=True)
    print(json.dumps({"benchmark": "channel_step", "device": device(), "results": rows}))


if __name__ == "__main__":
    main()
