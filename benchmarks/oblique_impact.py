"""Oblique impact of a sphere on a wall against the experiment of Kharaz, Gorham & Salman
(2001) and against LIGGGHTS on the same case: tangential restitution e_t, rebound angle and
spin against the impact angle, for the Hertz-Mindlin law and the paper's linear law (13)-(15).

The case: an alumina sphere (5 mm, 4000 kg/m^3, E 380 GPa, nu 0.23) at 3.9 m/s on glass
(E 70 GPa, nu 0.25), friction 0.092, restitution 0.98, no gravity, dt = t_c / 200. The
linear law takes e_n = the peak Hertz force of the normal impact. LIGGGHTS (pair gran
hertz tangential history) runs where it is installed.

Run:  python benchmarks/oblique_impact.py [--out benchmarks/results]
Prints the table, one JSON object last, and draws oblique_impact.png.
"""
import argparse
import json
import os
import sys
import time

import jax
import numpy as np

sys.path.insert(0, os.path.dirname(__file__))

from _common import device, figure, save

QUANTITIES = ("e_t", "rebound_angle_deg", "omega_rad_s")
LABELS = {"e_t": "tangential restitution e_t", "rebound_angle_deg": "rebound angle [deg]",
          "omega_rad_s": "spin after impact [rad/s]"}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    ap.add_argument("--no-peer", action="store_true")
    args = ap.parse_args()
    jax.config.update("jax_enable_x64", True)
    from stonejax.stones import impacts

    data = impacts.kharaz_data()
    angles = np.linspace(1.0, 70.0, 70)
    curves, timing = {}, {}
    for law in ("hertz", "linear"):
        t = time.perf_counter()
        curves[law] = impacts.oblique_wall_impact(angles, law=law)
        timing[law] = round(time.perf_counter() - t, 2)
    at_data = {law: {q: impacts.oblique_wall_impact(data[q][0], law=law)[q] for q in QUANTITIES}
               for law in ("hertz", "linear")}
    peer = None
    if not args.no_peer:
        from _liggghts_impact import liggghts_oblique_impact
        peer = liggghts_oblique_impact(data["e_t"][0])
        if not peer.get("available", True):
            print(f"LIGGGHTS not run: {peer.get('reason')}")
            peer = None

    print("quantity            angle   measured  hertz-mindlin  linear(13)-(15)" + ("  liggghts" if peer else ""))
    rows = []
    for q in QUANTITIES:
        a, v = data[q]
        for k in range(len(a)):
            row = {"quantity": q, "angle_deg": float(a[k]), "measured": float(v[k]),
                   "hertz": float(at_data["hertz"][q][k]), "linear": float(at_data["linear"][q][k])}
            line = f"{q:18s} {a[k]:6.2f} {v[k]:10.4f} {row['hertz']:13.4f} {row['linear']:16.4f}"
            if peer is not None and q == "e_t":
                row["liggghts"] = float(peer["e_t"][k])
                line += f" {row['liggghts']:9.4f}"
            rows.append(row)
            print(line)
    et = [r for r in rows if r["quantity"] == "e_t"]
    worst = max(abs(r["hertz"] - r["measured"]) for r in et)
    worst_big = max(abs(r["hertz"] - r["measured"]) for r in et if r["angle_deg"] > 5)
    summary = {"device": device(), "run_s": timing, "max_abs_et_error_hertz": worst,
               "max_abs_et_error_hertz_above_5deg": worst_big, "rows": rows}
    if peer is not None:
        summary["max_abs_et_hertz_minus_liggghts"] = max(abs(r["hertz"] - r["liggghts"]) for r in et)

    fig = figure()
    if fig is not None:
        import matplotlib.pyplot as plt
        plt.close(fig[0])
        f, axes = plt.subplots(1, 3, figsize=(13, 4))
        for ax, q in zip(axes, QUANTITIES):
            ax.plot(*data[q], "ko", label="Kharaz et al. 2001")
            ax.plot(angles, curves["hertz"][q], "-", label="Hertz-Mindlin")
            ax.plot(angles, curves["linear"][q], "--", label="linear (13)-(15)")
            if peer is not None and q == "e_t":
                ax.plot(peer["angle_deg"], peer["e_t"], "x", ms=8, label="LIGGGHTS 3.8")
            ax.set_xlabel("impact angle from the normal [deg]")
            ax.set_ylabel(LABELS[q])
        save(f, axes[0], args.out, "oblique_impact.png")
        print(f"chart: {os.path.join(args.out, 'oblique_impact.png')}")
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
