"""The depth at which the periodic cloud reach carries the paper's discharge with its stones in it.

A periodic reach holds the slope and the water's volume, not the discharge: its depth is the
normal depth of q = Q / W for clear water (the log bed law's, 0.160 m over the bed's base), and
the stones, which take momentum from the water and hand it to the bed through their contacts,
slow the water below q. The channel of the paper, fed 0.5 m3/s, would be deeper instead. This
script runs the reach at several depths with the same stones and finds the depth whose water,
once the stones have slowed it, carries q.

Scene: ``scenes.channel.cloud_reach``, 2 m x 0.3 m, 0.02 m cells, the log bed law, CFL 0.25
(as tests/validation/test_cloud.py), float32, seed 0, the stones' mass per area of the default
depth's 1.5 % concentration held at every depth (the same 8 stones); the water spun up 4 s
alone, then ``--seconds`` with the stones, a record every 10 steps. Per depth and second after
the release: the discharge per unit width at the end of the second (``channel_discharge``)
and the stones' mean velocity along x over it. ``q_developed``: the mean over the last two
seconds; the depth for q is interpolated as a power law q ~ d^n between the bracketing depths.

Run:  python benchmarks/reach_discharge.py [--depths 0 0.175 0.18 0.185] [--seconds 6]
(0 is the log law's depth; about 4-5 minutes a depth on the 2-core CPU). Prints one JSON row a
depth and, last, one JSON object with ``rows`` and ``depth_for_q``.
"""
import argparse
import json
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", False)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
from _common import device  # noqa: E402

from stonejax import errors, stats  # noqa: E402
from stonejax.scenes import channel_discharge  # noqa: E402
from stonejax.scenes.channel import cloud_reach, spin_up  # noqa: E402
from stonejax.step import make_step  # noqa: E402

REACH = dict(length=2.0, width=0.3, dx=0.02, cfl=0.25, bed_law="log", dtype=jnp.float32)
Q = 0.5          # the paper's 0.5 m3/s over the scene's 1 m channel width [m2/s]


def run(reach, seconds):
    t0 = time.perf_counter()
    r = spin_up(reach, 4.0)
    q0 = float(channel_discharge(r.config, r.params, r.state))
    step, state = make_step(r.config), r.state
    n = round(1.0 / r.dt / 10)
    q, u = [], []
    for _ in range(seconds):
        state, rec = stats.sample(step, r.config, r.params, state, n_records=n, every=10)
        q.append(float(channel_discharge(r.config, r.params, state)))
        u.append(float(np.mean(rec["v"][:, rec["active"], 0])))
    return {"depth_m": r.depth, "stones": int(rec["active"].sum()), "stone_mass_kg": r.info["stone_mass"],
            "dt_s": r.dt, "q_release_m2s": q0, "q_m2s": [round(a, 4) for a in q], "u_stones_ms": [round(a, 3) for a in u],
            "q_developed_m2s": float(np.mean(q[-2:])), "u_stones_developed_ms": float(np.mean(u[-2:])),
            "errors": errors.describe(int(state.errors)), "wall_s": round(time.perf_counter() - t0, 1)}


def depth_for(rows, q=Q):
    """The depth [m] at which q_developed is ``q``, by q ~ d^n between the bracketing rows."""
    pts = sorted((r["depth_m"], r["q_developed_m2s"]) for r in rows)
    for (d0, q0), (d1, q1) in zip(pts, pts[1:]):
        if q0 <= q <= q1:
            n = np.log(q1 / q0) / np.log(d1 / d0)
            return {"depth_m": float(d0 * (q / q0) ** (1 / n)), "exponent": float(n)}
    return None


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--depths", type=float, nargs="+", default=[0.0, 0.175, 0.18, 0.185],
                    help="water depths over the bed's base [m]; 0: the log law's normal depth")
    ap.add_argument("--seconds", type=int, default=6, help="seconds after the release (>= 2)")
    args = ap.parse_args()
    if args.seconds < 2:
        raise SystemExit(f"--seconds = {args.seconds}: must be at least 2 (the developed q is the last two's mean)")
    if any(d < 0 for d in args.depths):
        raise SystemExit(f"--depths = {args.depths}: each must be 0 (the law's depth) or a depth > 0 [m]")
    law = cloud_reach(**REACH)                     # at the log law's depth: its stones for every depth
    mass_per_area = law.info["mass_per_area"]
    rows = []
    for d in args.depths:
        rows.append(run(law if d == 0 else cloud_reach(**REACH, depth=d, mass_per_area=mass_per_area), args.seconds))
        print(json.dumps(rows[-1]), flush=True)
    print(json.dumps({"benchmark": "reach_discharge", "device": device(), "reach": {k: str(v) for k, v in REACH.items()},
                      "mass_per_area_kg_m2": mass_per_area, "seconds": args.seconds, "q_target_m2s": Q,
                      "rows": rows, "depth_for_q": depth_for(rows)}))


if __name__ == "__main__":
    main()
