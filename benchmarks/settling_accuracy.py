"""Settling-sphere accuracy against cost: the terminal velocity error against Schiller-Naumann
for D/dx in {3, 4, 6, 8, 12, 16} and sub-cells n in {1, 2, 4}, one chart of error against
wall time (where accuracy is bought cheapest). D/dx = 3 is the paper's small stones (30 mm
at 10 mm cells).

Scene (``stonejax.scenes.settling``): a sphere of twice the water's density released from rest
in a closed box 4 D wide and 12 D tall, Re = 10 (the viscosity set from the Schiller-Naumann
velocity), float32, the relaxed merge of the settling scene (``--merge``; 0 is the paper's
merge (5) once per step), followed until its velocity changes by less than 0.2 % in 0.1 s.
The box slows the sphere: its factor f = U(4 D) / U(16 D) is measured at D/dx = 4, n = 2
(``scenes.settling.wall_factor``, with the merge (5)), and each point's error is U / (f U_SN) - 1.

Run:  python benchmarks/settling_accuracy.py [--quick] [--merge C] [--subcells 1 2 4] [--out benchmarks/results]
(--quick: D/dx up to 8 only; --replot FILE: the chart from the rows printed in FILE).
The last line printed is one JSON object with ``rows``.
"""
import argparse
import json
import os
import sys

import jax

jax.config.update("jax_enable_x64", False)
import jax.numpy as jnp  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
from _common import device, figure, save  # noqa: E402

from stonejax.scenes.settling import MERGE, settling, wall_factor  # noqa: E402

RE = 10.0
WIDTH, HEIGHT = 4.0, 12.0


def run(d_over_dx, subcells, merge, width=WIDTH):
    r = settling(RE, d_over_dx=d_over_dx, subcells=subcells, width=width, height=HEIGHT, merge=merge,
                 dtype=jnp.float32, plateau=2e-3)
    if r["errors"]:
        raise RuntimeError(f"D/dx = {d_over_dx}, n = {subcells}, width {width} D: error bits {r['errors']}")
    return r


def chart(rows, out):
    """Error against wall time, one line per sub-cell count, to ``out``/settling_accuracy.png."""
    fa = figure()
    if fa is not None:
        fig, ax = fa
        for n in sorted({r["subcells"] for r in rows}):
            pts = [r for r in rows if r["subcells"] == n]
            ax.plot([r["wall_s"] for r in pts], [abs(r["rel_error"]) * 100 for r in pts], "o-", label=f"n = {n}")
            for r in pts:
                ax.annotate(f"{r['d_over_dx']}", (r["wall_s"], abs(r["rel_error"]) * 100), fontsize=7,
                            textcoords="offset points", xytext=(3, 3))
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("wall time of the run [s]")
        ax.set_ylabel("|U / (f U_SN) - 1| [%]")
        ax.set_title(f"Settling sphere, Re {RE:g}: error against cost (labels: D/dx)")
        save(fig, ax, out, "settling_accuracy.png")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="D/dx up to 8 only")
    ap.add_argument("--merge", type=float, default=MERGE, help="Coupling.merge_viscous (0: the merge (5))")
    ap.add_argument("--subcells", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--sizes", type=int, nargs="+", help="the D/dx values (default 3 4 6 8 12 16)")
    ap.add_argument("--replot", metavar="FILE", help="draw the chart from the rows printed in FILE, run nothing")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    args = ap.parse_args()
    if args.replot:
        with open(args.replot) as f:
            rows = [json.loads(line) for line in f if line.startswith('{"d_over_dx"')]
        chart(rows, args.out)
        return
    sizes = args.sizes or ([3, 4, 6, 8] if args.quick else [3, 4, 6, 8, 12, 16])

    # the box's factor, at D/dx = 4, n = 2
    factor = wall_factor(RE, WIDTH, height=HEIGHT, dtype=jnp.float32, plateau=2e-3)
    print(f"box factor f = U(4 D) / U(16 D) = {factor:.4f} (D/dx = 4)", flush=True)

    rows = []
    for n in args.subcells:
        for d in sizes:
            r = run(d, n, args.merge)
            row = {"d_over_dx": d, "subcells": n, "re": RE, "rel_error": r["u_over_usn"] / factor - 1.0,
                   "wall_s": r["wall_s"], "compile_s": r["compile_s"], "steps": r["steps"],
                   "u_over_usn": r["u_over_usn"]}
            rows.append(row)
            print(json.dumps(row), flush=True)

    chart(rows, args.out)
    print(json.dumps({"device": device(), "re": RE, "box": [WIDTH, WIDTH, HEIGHT], "dtype": "float32",
                      "merge_viscous": args.merge, "box_factor": factor, "rows": rows}))


if __name__ == "__main__":
    main()
