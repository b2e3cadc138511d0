"""Drag of a sphere held in a stream at the channel's Reynolds number, against cost: the drag
coefficient that the stone feels (its fluid force, the volume integral (10)-(11) as in the
channel, the exchange force, or the balanced force: the volume integral with the water's excess
loss handed back to it) and the one the water feels (its loss of momentum), against
the standard drag curve, for D/dx from 2.25 (the 45 mm stones at 0.02 m cells) to 10.5 (the
105 mm stones at the paper's 0.01 m cells).

Scene (``stonejax.scenes.stream``): a 75 mm sphere held in water moving at 2 m/s (Re 1.5e5),
a periodic box 10 D long with free-slip side walls 6 D apart (2.2 % blockage), LES, float32,
dt = cfl dx / (1.5 U); the means run from 3 D of travel to 0.9 box lengths.

Run:  python benchmarks/stream_drag.py [--quick] [--cfl 0.25] [--force volume] [--out benchmarks/results]
(--quick: D/dx up to 5.25; the chart is stream_drag.png, stream_drag_<force>.png for the other forces).
The balanced force runs at the default --cfl 0.25 with its window return (the default
``Coupling.return_region``); with ``return_region = "shell"`` it needed 0.15: the water returned
to the shell sped the flow past the sphere to 1.75 U in the impulsive start
(results/stream_drag_balanced_shell_cpu1.txt). The last line printed is one JSON object with
``rows``.
"""
import argparse
import json
import math
import os
import sys

import jax

jax.config.update("jax_enable_x64", False)
import jax.numpy as jnp  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
from _common import device, figure, save  # noqa: E402

from stonejax.scenes.stream import held_drag  # noqa: E402


def chart(rows, out, force):
    """C_D of the stone and of the water against D/dx, the standard curve as a line."""
    fa = figure()
    if fa is None:
        return
    fig, ax = fa
    d = [r["d_over_dx"] for r in rows]
    ax.plot(d, [r["cd_stone"] for r in rows], "o-", label=f"on the stone ({force} force)")
    ax.plot(d, [r["cd_water"] for r in rows], "s-", label="on the water (its momentum loss)")
    ax.axhline(rows[0]["cd_standard"], color="k", lw=0.8, ls="--", label="standard curve (Clift et al.)")
    for r in rows:
        ax.annotate(f"{r['wall_s']:.0f} s", (r["d_over_dx"], r["cd_water"]), fontsize=7, textcoords="offset points",
                    xytext=(3, 3))
    ax.set_xlabel("D / dx")
    ax.set_ylabel("C_D")
    ax.set_ylim(0.0, None)
    ax.set_title(f"Sphere held in a stream, Re {rows[0]['re']:.3g} (labels: run time)")
    save(fig, ax, out, "stream_drag.png" if force == "volume" else f"stream_drag_{force}.png")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="D/dx up to 5.25 only")
    ap.add_argument("--sizes", type=float, nargs="+", help="the D/dx values (default 2.25 3.75 5.25 7.5 10.5)")
    ap.add_argument("--cfl", type=float, default=0.25)
    ap.add_argument("--force", default="volume", choices=["volume", "exchange", "balanced"])
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    args = ap.parse_args()
    sizes = args.sizes or ([2.25, 3.75, 5.25] if args.quick else [2.25, 3.75, 5.25, 7.5, 10.5])
    rows = []
    for d in sizes:
        r = held_drag(d, cfl=args.cfl, force=args.force, dtype=jnp.float32)
        if r["errors"]:
            raise RuntimeError(f"D/dx = {d}: error bits {r['errors']}")
        row = {k: r[k] for k in ("d_over_dx", "re", "cd_stone", "cd_water", "cd_standard", "cells", "steps",
                                 "compile_s", "wall_s")}
        row["cell_steps_per_s"] = math.prod(r["cells"]) * r["steps"] / r["wall_s"]
        rows.append(row)
        print(json.dumps(row), flush=True)
    chart(rows, args.out, args.force)
    print(json.dumps({"device": device(), "dtype": "float32", "cfl": args.cfl, "force": args.force, "rows": rows}))


if __name__ == "__main__":
    main()
