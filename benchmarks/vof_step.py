"""Cost of one step of the free-surface transport (6) on the channel's water surface, per
flux scheme: ``fluid.vof.advect_fraction`` (three split sweeps) jitted alone on the state of
the one-stone reach (``stonejax.scenes.channel.channel_reach``, log bed) after ``--spin``
steps, float32, at one cell size.

Measures per scheme (PLIC with the mixed Youngs-centred normal, the scenes' default; THINC;
donor-acceptor) the compile time (first call less a timed one) apart from the run time (the
best of ``--repeat`` timed loops of 20 calls, alternating the sweep order), and the
throughput in Mcell-steps/s; the interface cells of the state (0 < f < 1, to 1e-6) are
printed with it. No peer: jax-cfd has no free surface.

Run:  python benchmarks/vof_step.py [--dx 0.02] [--spin 20] [--repeat 5]

Prints one JSON line per scheme and, last, one JSON object with the device and all results.
"""
import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(__file__))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from _common import device, scan_of  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dx", type=float, default=0.02, help="cell size [m]")
    ap.add_argument("--spin", type=int, default=20, help="coupled steps before the timed transport")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    from stonejax.fluid import vof
    from stonejax.scenes.channel import channel_reach
    from stonejax.step import make_step

    r = channel_reach(length=2.0, width=0.3, dx=args.dx, dtype=jnp.float32, bed_law="log")
    cfg, p = r.config, r.params
    state = scan_of(make_step(cfg), args.spin)(r.state, p)
    f, u = state.f, state.u
    interface = int(jnp.sum((f > 1e-6) & (f < 1 - 1e-6)))
    rows = []
    for name, scheme in (("plic", cfg.vof), ("thinc", vof.THINC()), ("donor_acceptor", vof.DonorAcceptor())):
        advect = jax.jit(lambda f, u, odd, s=scheme: vof.advect_fraction(s, f, u, p.dt, p.dx, cfg.boundaries,
                                                                         p.inflow_fraction, odd))
        t0 = time.perf_counter()
        jax.block_until_ready(advect(f, u, False))
        first = time.perf_counter() - t0
        best = float("inf")
        for _ in range(max(args.repeat, 1)):
            t0 = time.perf_counter()
            for i in range(20):
                out = advect(f, u, i % 2 == 1)
            jax.block_until_ready(out)
            best = min(best, (time.perf_counter() - t0) / 20)
        row = {"scheme": name, "normal": scheme.normal, "dx": args.dx, "cells": list(f.shape),
               "interface_cells": interface, "dtype": str(f.dtype), "compile_s": round(first - best, 2),
               "ms_per_step": round(best * 1e3, 3), "mcell_steps_per_s": round(f.size / best / 1e6, 2),
               "finite": bool(jnp.all(jnp.isfinite(out)))}
        rows.append(row)
        print(json.dumps(row), flush=True)
    print(json.dumps({"benchmark": "vof_step", "device": device(), "results": rows}))


if __name__ == "__main__":
    main()
