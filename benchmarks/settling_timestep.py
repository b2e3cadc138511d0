"""How the settling sphere's terminal velocity depends on the fluid step: U / U_SN in a closed
box 6 D wide at D/dx = 4 (two sub-cells, float32) for dt = s x min(0.07 dx^2 / nu, 0.2 dx / U)
with s in {1, 1/2, 1/4}, at Re 1, 10 and 100, and the order p of the change,
(U(s) - U(s/2)) / (U(s/2) - U(s/4)) = 2^p; with the merge (5) once per step and with the
relaxed merge of the settling scenes (``coupling.blend``; not at Re 100, where at D/dx = 4 it
is outside its range and sets POROUS_STONE).

Why: the blend (5) pulls the stone's cells to the rigid velocity once per step; between two
blends the viscous term of the predictor carries the water's momentum into the stone's
region over a length of order sqrt(nu dt). That makes the no-slip surface leak by an amount
that falls like dt^(1/2), and the terminal velocity depends on the step (p near 0.5 at
Re 1). At the step the scenes use the leak makes a sphere fall faster, which offsets the
opposite error of the diffuse surface (a sphere that looks a fraction of a cell larger than
it is); the two balance near Re 10 (README, Known limits).

The relaxed merge exchanges momentum at a rate set by the cell and the viscosity, not by the
step, and removes most of that dependence.

Run:  python benchmarks/settling_timestep.py [--re 1 10 100] [--merge 0 C] [--out benchmarks/results]
The last line printed is one JSON object with ``rows`` (re, merge, dt_scale, u_over_usn, steps,
wall_s) and ``order`` ("merge/re" -> p).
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

from stonejax.scenes.settling import HEIGHT, MERGE, settling  # noqa: E402

SCALES = (1.0, 0.5, 0.25)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--re", type=float, nargs="+", default=[1.0, 10.0, 100.0])
    ap.add_argument("--merge", type=float, nargs="+", default=[0.0, MERGE])
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    args = ap.parse_args()
    rows, order = [], {}
    for merge in args.merge:
        for re in args.re:
            if merge and re > 50:
                print(f"merge {merge:g}, Re {re:g}: skipped (outside the relaxed merge's range at D/dx = 4)")
                continue
            u = []
            for s in SCALES:
                r = settling(re, d_over_dx=4, width=6.0, height=HEIGHT.get(re, 12.0), dt_scale=s, merge=merge,
                             dtype=jnp.float32, max_steps=100000)
                if r["errors"]:
                    raise RuntimeError(f"Re {re:g}, merge {merge:g}, dt_scale {s}: error bits {r['errors']}")
                row = {"re": re, "merge": merge, "dt_scale": s, "u_over_usn": r["u_over_usn"], "steps": r["steps"],
                       "wall_s": r["wall_s"], "compile_s": r["compile_s"]}
                rows.append(row)
                u.append(r["u_over_usn"])
                print(json.dumps(row), flush=True)
            ratio = (u[0] - u[1]) / (u[1] - u[2]) if u[1] != u[2] else math.inf
            order[f"{merge:g}/{re:g}"] = math.log2(ratio) if ratio > 0 else None
    print(json.dumps({"device": device(), "d_over_dx": 4, "box": [6.0, 6.0, "10-24"], "dtype": "float32",
                      "order": order, "rows": rows}))


if __name__ == "__main__":
    main()
