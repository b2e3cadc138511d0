"""The default demo: a lid-driven cavity at Re = 100, checked against Ghia et al. (1982).

Solves (1)-(2) with the SMAC projection on a 48 x 48 grid to t = 12 lid-passage times,
prints the largest deviation of the centreline velocities from Ghia, Ghia & Shin's table
and writes a PNG of the speed with the two centreline profiles marked.
"""
from __future__ import annotations

import os
import time

import numpy as np

from .io.png import colormap, write_png


def run_demo(out_dir="stonejax-demo", n=48, reynolds=100, t_end=12.0):
    import jax

    from . import scenes
    from .rollout import rollout
    from .step import make_step

    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise SystemExit(f"stonejax demo: --out {out_dir!r} is a file, not a folder")
    os.makedirs(out_dir, exist_ok=True)
    cfg, params, state = scenes.lid_driven_cavity(n, reynolds)
    steps = int(np.ceil(t_end / float(params.dt)))
    print(f"lid-driven cavity, Re = {reynolds}, {n} x {n} cells, dt = {float(params.dt):.3g} s, "
          f"{steps} steps, pressure solver {cfg.pressure_solver}, device {jax.devices()[0].platform}")
    t0 = time.perf_counter()
    state = rollout(make_step(cfg), state, params, steps, chunk=500)
    wall = time.perf_counter() - t0
    dev = scenes.cavity_deviation(cfg, params, state, reynolds)
    print(f"wall time {wall:.1f} s ({steps / wall:.0f} steps/s); max |u - Ghia| on the centrelines = "
          f"{dev:.4f} (lid speed 1); last pressure solve: {int(state.solve_iterations)} iterations")
    u = np.asarray(state.u[0])[:, :, 0]
    v = np.asarray(state.u[1])[:, :, 0]
    speed = np.hypot(0.5 * (u[1:] + u[:-1]), 0.5 * (v[:, 1:] + v[:, :-1]))
    rgb = colormap(speed.T[::-1], 0.0, 1.0)
    rgb[:, n // 2] = 255  # the vertical centreline
    rgb[n // 2, :] = 255  # the horizontal one
    path = os.path.join(out_dir, f"cavity_re{reynolds}.png")
    write_png(path, rgb, scale=max(1, 384 // n))
    print(f"wrote {path}")
    return dev


def run_one_stone(out_dir="stonejax-demo", t_end=0.8, length=2.0):
    """The default demo: the ``one_stone`` scene (a shaped stone released on the rough bed of
    the paper's 1:20 channel carrying 0.5 m3/s) on a ``length`` m reach for ``t_end`` s in
    float32; writes snapshots, ``fields.xdmf``, ``trajectory.csv`` and ``trajectory.png`` and
    prints the stone's travel."""
    from .cli import plot_run, run_scene

    print(f"one stone in the paper's channel (slope 1:20, 0.5 m3/s over an assumed 1 m width), a {length:g} m "
          f"reach, {t_end:g} s, float32")
    summary = run_scene("one_stone", out_dir, overrides=[f"channel.length={length}", f"run.t_end={t_end}"],
                        float32=True)
    rows = np.loadtxt(os.path.join(out_dir, "trajectory.csv"), delimiter=",", skiprows=2, ndmin=2)
    t, x = rows[:, 0], rows[:, 2:5]
    moved = x[-1, 0] - x[0, 0]
    print(f"{summary['steps']} steps of {summary['dt'] * 1e3:.3g} ms on {summary['cells']} cells in "
          f"{summary['wall_s']:.0f} s ({summary['steps'] / max(summary['wall_s'], 1e-9):.1f} steps/s, "
          f"{summary['platform']}); the stone travelled {moved:.3f} m (mean {moved / max(t[-1] - t[0], 1e-12):.2f} m/s), "
          f"lateral spread (std of y) {np.std(x[:, 1]) * 1e3:.1f} mm, height above its start in "
          f"[{(x[:, 2].min() - x[0, 2]) * 1e3:.1f}, {(x[:, 2].max() - x[0, 2]) * 1e3:.1f}] mm")
    if summary["stopped"]:
        print(summary["stopped"])
    if summary["error"]:
        print(f"the run stopped: {summary['error']}")
    for p in plot_run(out_dir):
        print(f"wrote {p} and {os.path.join(out_dir, 'fields.xdmf')} (open it in ParaView)")
    return summary
