"""The box's effect on the settling sphere: U / U_SN at D/dx = 4 (two sub-cells, float32) in
closed boxes 6, 8, 12, 16 and 24 D wide at Re 1, 10 and 100, the heights of
``scenes.settling.HEIGHT``, and the wall factor f(W) = U(W) / U(24 D).

Why: the settling validation divides a run in a box W wide by f(W) (``wall_factor``). The
walls' effect falls off much faster than D / W here, so the linear extrapolation in D / W
from two narrow boxes, which assumes the Stokes far field, overshoots U_inf; this run
measures the decay (the local exponent p of U_inf - U ~ (D/W)^p is printed).

Run:  python benchmarks/settling_walls.py [--re 1 10 100] [--merge C] > results/settling_walls_cpu1.txt
(--merge: ``Coupling.merge_viscous``, default 0, the merge (5) once per step, as ``wall_factor``
uses: at D/dx = 4 the settling scenes' relaxed merge is outside its range at Re 100).
The last line printed is one JSON object with ``rows`` (re, width, u_over_usn, wall_factor, steps, wall_s).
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
from _common import device  # noqa: E402

from stonejax.scenes.settling import HEIGHT, settling  # noqa: E402

WIDTHS = (6.0, 8.0, 12.0, 16.0, 24.0)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--re", type=float, nargs="+", default=[1.0, 10.0, 100.0])
    ap.add_argument("--merge", type=float, default=0.0)
    args = ap.parse_args()
    rows = []
    for re in args.re:
        u = {}
        for w in WIDTHS:
            r = settling(re, d_over_dx=4, width=w, height=HEIGHT[re], merge=args.merge, dtype=jnp.float32,
                         max_steps=100000)
            if r["errors"]:
                raise RuntimeError(f"Re {re:g}, {w:g} D: error bits {r['errors']}")
            u[w] = r["u_over_usn"]
            row = {"re": re, "width": w, "u_over_usn": u[w], "steps": r["steps"], "wall_s": r["wall_s"]}
            print(json.dumps(row), flush=True)
            rows.append(row)
        far = u[WIDTHS[-1]]
        for row in rows[-len(WIDTHS):]:
            row["wall_factor"] = row["u_over_usn"] / far
        gaps = [far - u[w] for w in WIDTHS[:-1]]
        exps = [math.log(g0 / g1) / math.log(w1 / w0) if g0 > 0 and g1 > 0 else None
                for g0, g1, w0, w1 in zip(gaps, gaps[1:], WIDTHS, WIDTHS[1:])]
        print(f"Re {re:g}: local exponents of U(24 D) - U(W) between the widths: {exps}", flush=True)
    print(json.dumps({"device": device(), "d_over_dx": 4, "merge_viscous": args.merge, "dtype": "float32",
                      "widths": list(WIDTHS), "rows": rows}))


if __name__ == "__main__":
    main()
