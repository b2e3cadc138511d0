"""Dam break of Martin & Moyce (1952), column height 2a: surge front Z(T) against the data at
several resolutions, with compile and run times (speed against accuracy for the free surface
with gravity, a density ratio of 830 and the MG-PCG pressure solve).

Run:  python benchmarks/dam_break.py [--cells 8,16,32] [--out benchmarks/results]

Prints one JSON line per resolution and, last, one JSON object with the device, the best
time shift (at most 0.2) and the largest relative error in Z for T in (0.5, 3], the error at
the first point (T = 0.41, unshifted) and the wall times; draws ``dam_break.png``.
"""
import argparse
import json
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np
from _common import device, figure, save

from stonejax import scenes


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cells", default="8,16,32", help="cells per column width a")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    args = ap.parse_args()
    data = scenes.martin_moyce(2)
    data = data[(data[:, 0] > 0) & (data[:, 0] <= 3.0)]
    later = data[:, 0] > 0.5
    runs = {}
    for cells in [int(c) for c in args.cells.split(",")]:
        scenes.dam_break_front(cells, t_end=0.05)  # compiles the step for this grid
        t0 = time.perf_counter()
        ts, zs, out = scenes.dam_break_front(cells)
        wall = time.perf_counter() - t0
        shift, err = scenes.best_time_shift(ts, zs, data[later])
        first = float((np.interp(data[0, 0], ts, zs) - data[0, 1]) / data[0, 1])
        cfg = scenes.dam_break(cells)[0]
        runs[cells] = dict(cells_per_a=cells, grid=list(cfg.shape), steps=int(out.step), wall_s=wall,
                           cell_steps_per_s=float(np.prod(cfg.shape) * int(out.step) / wall), shift=shift,
                           max_rel_error_after_release=float(np.abs(err).max()), rel_error_first_point=first,
                           T=ts.tolist(), Z=zs.tolist())
        print(json.dumps({k: v for k, v in runs[cells].items() if k not in ("T", "Z")}), flush=True)
    chart = figure()
    if chart is not None:
        fig, ax = chart
        ax.plot(data[:, 0], data[:, 1], "ko", label="Martin & Moyce (1952)")
        for cells, r in runs.items():
            ax.plot(np.array(r["T"]) + r["shift"], r["Z"], "-",
                    label=f"{cells} cells/a, shifted by {r['shift']:.2f}")
        ax.set_xlabel("T = t sqrt(2g/a)")
        ax.set_ylabel("Z = x/a")
        ax.set_xlim(0, 3.2)
        ax.set_title("Dam break, column height 2a (PLIC, free-slip tank)")
        save(fig, ax, args.out, "dam_break.png")
    print(json.dumps(dict(device=device(),
                          runs={c: {k: v for k, v in r.items() if k not in ("T", "Z")} for c, r in runs.items()})))


if __name__ == "__main__":
    main()
