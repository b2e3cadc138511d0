"""VOF speed against accuracy: the time-reversed single vortex (Basilisk's reversed.c, T = 15)
for each scheme at several resolutions.

Run:  python benchmarks/vof_accuracy.py [--n 32,64,128] [--out benchmarks/results]

Prints one JSON line per run (steps, L1, compile and run time) and, last, one JSON object
with ``l1`` (scheme -> N -> L1 error mean |f(T) - f(0)|) and ``wall_s`` (scheme -> N -> run
time without compilation), with the device; draws ``vof_accuracy.png``: L1 against wall
time, Basilisk's published PLIC errors at the same N drawn as reference levels.
"""
import argparse
import json
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np
from _common import device, figure, save

from stonejax.fluid.vof_cases import reversed_vortex

BASILISK_PLIC = {32: 0.0609, 64: 0.0117, 128: 0.00140}
SCHEMES = ("plic", "thinc", "donor_acceptor")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", default="32,64,128")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    args = ap.parse_args()
    ns = [int(v) for v in args.n.split(",")]
    l1, wall = {s: {} for s in SCHEMES}, {s: {} for s in SCHEMES}
    for scheme in SCHEMES:
        for n in ns:
            t0 = time.perf_counter()
            (f0, f1), steps = reversed_vortex(n, scheme)  # compiles advect_many for this N
            total = time.perf_counter() - t0
            t0 = time.perf_counter()
            reversed_vortex(n, scheme)  # cached program: run time only
            run = time.perf_counter() - t0
            l1[scheme][n] = float(np.abs(f1 - f0).mean())
            wall[scheme][n] = run
            print(json.dumps(dict(scheme=scheme, n=n, steps=steps, l1=l1[scheme][n], wall_s=run,
                                  compile_s=max(total - run, 0.0), cell_steps_per_s=n * n * steps / run,
                                  basilisk_plic=BASILISK_PLIC.get(n))), flush=True)
    chart = figure()
    if chart is not None:
        fig, ax = chart
        for scheme, marker in zip(SCHEMES, "osd"):
            ax.loglog([wall[scheme][n] for n in ns], [l1[scheme][n] for n in ns], marker + "-", label=scheme)
            for n in ns:
                ax.annotate(str(n), (wall[scheme][n], l1[scheme][n]), fontsize=7)
        for n in ns:
            if n in BASILISK_PLIC:
                ax.axhline(BASILISK_PLIC[n], color="grey", lw=0.6, ls=":")
                ax.text(ax.get_xlim()[0], BASILISK_PLIC[n], f" Basilisk PLIC N={n}", fontsize=7, va="bottom")
        ax.set_xlabel("wall time [s] (%s)" % jax.devices()[0].platform)
        ax.set_ylabel("L1 error, mean |f(T) - f(0)|")
        ax.set_title("Reversed single vortex, T = 15")
        save(fig, ax, args.out, "vof_accuracy.png")
    print(json.dumps(dict(device=device(),
                          l1=l1, wall_s=wall, basilisk_plic=BASILISK_PLIC)))


if __name__ == "__main__":
    main()
