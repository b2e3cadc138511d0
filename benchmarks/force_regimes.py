"""Which fluid force for which flow: the drag a sphere feels with each of the three forces of
``coupling.Coupling`` (exchange, volume, balanced) from Re 1 to the channel's Re 1.5e5, at the
channel's resolution of four cells per diameter, against the standard drag curve.

- Re 1, 10, 100: a sphere of twice the water's density settling in a closed box 8 D wide
  (``scenes.settling``, D/dx = 4, the merge (5) once per step as in the channel, float32).
  At its terminal velocity U the drag equals the buoyant weight, which is the Schiller-Naumann
  drag at U_SN; so the model's drag at U against the curve's is F_SN(U_SN) / F_SN(U),
  F_SN(U) = 3 pi mu D U (1 + 0.15 Re(U)^0.687). The box slows the sphere by the factor
  f = U(8 D) / U(24 D) of ``benchmarks/settling_walls.py`` (D/dx = 4, the merge (5)):
  0.922, 0.983 and 0.991 at Re 1, 10 and 100, and U / f is taken for the unbounded velocity.
  At Re 100 the step is halved (``dt_scale`` 0.5) for all three: the volume force's sphere
  falls fast enough to trip the CFL bit at the scene's step. A run that sets an error bit is
  printed with its bits and left out of the chart.
- Re 1.5e5: the sphere held in a stream of ``benchmarks/stream_drag.py`` at D/dx = 3.75
  (``scenes.stream``, CFL 0.15), C_D on the stone against the standard curve.

Run:  python benchmarks/force_regimes.py [--forces balanced] [--out benchmarks/results]   (25 minutes on the 2-core CPU beside other work)
Prints one JSON row per run and, last, one JSON object with ``rows``; the chart is
force_regimes.png.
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

from stonejax.scenes.settling import HEIGHT, settling  # noqa: E402
from stonejax.scenes.stream import held_drag  # noqa: E402

FORCES = ("exchange", "volume", "balanced")
WIDTH = 8.0
BOX_FACTOR = {1.0: 0.922, 10.0: 0.983, 100.0: 0.991}   # U(8 D) / U(24 D), settling_walls_cpu1.txt
DT_SCALE = {1.0: 1.0, 10.0: 1.0, 100.0: 0.5}


def drag_ratio_settling(re, u_over_usn):
    """F_SN(U_SN) / F_SN(U): the model's drag at its terminal velocity U over the curve's."""
    law = lambda r: r * (1.0 + 0.15 * r ** 0.687)         # F_SN / (3 pi mu D U_SN) x (U / U_SN) Re_SN
    return law(re) / law(re * u_over_usn)


def chart(rows, out):
    fa = figure()
    if fa is None:
        return
    fig, ax = fa
    for force, mark in zip(FORCES, "os^"):
        sel = [r for r in rows if r["force"] == force and not r["errors"]]
        ax.semilogx([r["re"] for r in sel], [r["drag_ratio"] for r in sel], mark + "-", label=f"{force} force")
    ax.axhline(1.0, color="k", lw=0.8, ls="--", label="standard curve")
    ax.set_xlabel("sphere Reynolds number")
    ax.set_ylabel("drag on the stone / standard curve")
    ax.set_ylim(0.0, None)
    ax.set_title("D/dx = 4: settling (Re 1-100), held in a stream (Re 1.5e5)", fontsize=10)
    save(fig, ax, out, "force_regimes.png")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    ap.add_argument("--forces", nargs="+", choices=FORCES, default=list(FORCES), help="the forces to run (default all)")
    args = ap.parse_args()
    rows = []
    for re in (1.0, 10.0, 100.0):
        for force in args.forces:
            r = settling(re, d_over_dx=4.0, width=WIDTH, height=HEIGHT[re], merge=0.0, force=force,
                         dt_scale=DT_SCALE[re], dtype=jnp.float32)
            u = r["u_over_usn"] / BOX_FACTOR[re]
            rows.append({"scene": "settling", "re": re, "force": force, "d_over_dx": 4.0, "dt_scale": DT_SCALE[re],
                         "u_over_usn": u, "drag_ratio": drag_ratio_settling(re, u), "errors": r["errors"],
                         "steps": r["steps"],
                         "compile_s": r["compile_s"], "wall_s": r["wall_s"]})
            print(json.dumps(rows[-1]), flush=True)
    for force in args.forces:
        r = held_drag(3.75, cfl=0.15, force=force, dtype=jnp.float32)
        rows.append({"scene": "held in a stream", "re": r["re"], "force": force, "d_over_dx": 3.75,
                     "cd_stone": r["cd_stone"], "cd_water": r["cd_water"], "cd_standard": r["cd_standard"],
                     "drag_ratio": r["cd_stone"] / r["cd_standard"], "errors": r["errors"], "steps": r["steps"],
                     "compile_s": r["compile_s"], "wall_s": r["wall_s"]})
        print(json.dumps(rows[-1]), flush=True)
    chart(rows, args.out)
    print(json.dumps({"device": device(), "dtype": "float32", "rows": rows}))


if __name__ == "__main__":
    main()
