"""Where a coupled step's time goes: the XLA operations of a scene's step, profiled with
``jax.profiler`` and summed per stage of ``stonejax.step`` (its ``jax.named_scope`` names:
solid_fraction, properties, predict, impose_solid, project, fluid_force, dem, advect_vof,
diagnostics; "other" for the scan's own copies).

A jitted scan of ``--steps`` steps of the scene file (``stonejax.scenes.files``, float32,
``--set`` overrides) is compiled and run twice, then run once under the profiler; each leaf
operation of the trace (a fused loop, a library call; not the loops and conditionals that
hold them) is assigned to the stage its HLO metadata names. The sums are thread time: XLA's
CPU backend runs some loops on several threads and independent operations side by side, so
they add up to more than the wall time of the step, which is printed beside them.

Run:  python benchmarks/step_stages.py [--scene stone_cloud_reach] [--steps 3]
                                       [--set channel.dx=0.02 ...]

Prints one JSON object: the device, the scene, the cells, the wall time a step and the
milliseconds a step per stage, largest first.
"""
import argparse
import collections
import glob
import gzip
import json
import os
import re
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(__file__))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from _common import device, scan_of  # noqa: E402

STAGES = ("solid_fraction", "properties", "predict", "impose_solid", "project", "fluid_force", "dem",
          "advect_vof", "diagnostics")
CONTAINERS = re.compile(r"(while|cond|conditional|call|ThunkExecutor|\$|Slinky|Pjit|Common|Parse)")


def stage_times(trace_file, hlo_text, steps):
    """Milliseconds a step per stage from a profiler trace and the compiled HLO's metadata."""
    scope = {m.group(1): m.group(2) for m in
             re.finditer(r"%([\w.\-]+) = .*?metadata=\{op_name=\"([^\"]*)\"", hlo_text)}
    events = json.load(gzip.open(trace_file))["traceEvents"]
    out = collections.Counter()
    for e in events:
        name = e.get("name", "")
        if e.get("ph") != "X" or CONTAINERS.match(name):
            continue
        parts = [p for p in scope.get(name, "").split("/") if p in STAGES]
        out[parts[0] if parts else "other"] += e["dur"] / 1e3 / steps
    return {k: round(v, 2) for k, v in out.most_common()}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="stone_cloud_reach")
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scene overrides")
    args = ap.parse_args()
    if args.steps < 1:
        ap.error(f"--steps {args.steps}: must be >= 1")
    from stonejax.scenes import files
    from stonejax.step import make_step

    cfg, params, state, _ = files.load(args.scene, dtype=jnp.float32, overrides=tuple(args.set))
    run = scan_of(make_step(cfg), args.steps)
    state = jax.block_until_ready(run(state, params))
    t0 = time.perf_counter()
    state = jax.block_until_ready(run(state, params))
    wall = (time.perf_counter() - t0) / args.steps
    with tempfile.TemporaryDirectory() as folder:
        with jax.profiler.trace(folder):
            state = jax.block_until_ready(run(state, params))
        traces = glob.glob(os.path.join(folder, "**", "*.trace.json.gz"), recursive=True)
        if not traces:
            sys.exit("step_stages: the profiler wrote no trace (jax.profiler needs its trace plugin)")
        stages = stage_times(traces[0], run.lower(state, params).compile().as_text(), args.steps)
    print(json.dumps({"benchmark": "step_stages", "device": device(), "scene": args.scene, "overrides": args.set,
                      "cells": list(cfg.shape), "steps": args.steps, "wall_ms_per_step": round(wall * 1e3, 1),
                      "errors": int(state.errors), "thread_ms_per_step": stages}))


if __name__ == "__main__":
    main()
