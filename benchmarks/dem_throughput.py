"""DEM throughput: the LIGGGHTS peer scene reproduced in stonejax, and the same with 9-sphere
clumps.

Scene (../shared/peers/liggghts_box_settle.in): 11,913 spheres of 10 mm, density 2650, on a
simple-cubic lattice of 10.5 mm in x, y in [-0.095, 0.095], z in [0.005, 0.35] of a
0.2 x 0.2 x 0.4 m box with floor and four side walls, gravity, all starting at 0.1 m/s down;
Hertz-Mindlin with tangential history, E 5e7 Pa, Poisson 0.33, restitution 0.5, friction 0.5,
dt 1e-5 s; skin 2 mm (LIGGGHTS's `neighbor 0.002 bin`). Throughput = spheres x timed substeps /
run time, compile time apart (the first chunk is compiled and run, the next chunks timed).
Where LIGGGHTS is installed (Debian package `liggghts`), it runs the same scene on one and on
two processes in the same run and the ratios ours / peer are printed.

The clump variant packs 1,324 stones of the library's 9-sphere "compact" shape (11,916
spheres) into the same box, taller, with the same law and numbers.

Also printed: where the time of one substep goes (sphere-sphere forces, walls, the rigid-body
update, the list rebuild amortised over the substeps between rebuilds).

Run:  python benchmarks/dem_throughput.py [--steps 2000] [--no-peer] [--x64]
The last line printed is one JSON object with a top-level "ratios" mapping.
"""
import argparse
import json
import os
import sys
import time

import jax

sys.path.insert(0, os.path.dirname(__file__))

from _common import device


def _scene(clumps: bool, dtype):
    import jax.numpy as jnp
    import numpy as np

    from stonejax.stones import contact as ct
    from stonejax.stones import dem, rigid, shapes

    r = 0.005
    if not clumps:
        g = np.arange(-0.095, 0.095 + 1e-9, 0.0105)
        gz = np.arange(0.005, 0.35 + 1e-9, 0.0105)
        x = np.stack(np.meshgrid(g, g, gz, indexing="ij"), -1).reshape(-1, 3)
        stone = shapes.from_spheres([((0.0, 0.0, 0.0), r)])
        hi = (0.1, 0.1, 0.4)
    else:
        stone = shapes.library(0.025)["compact"]
        g = np.arange(-0.085, 0.085 + 1e-9, 0.0283)
        gz = np.arange(0.02, 2.0, 0.0283)
        x = np.stack(np.meshgrid(g, g, gz, indexing="ij"), -1).reshape(-1, 3)[:1324]
        hi = (0.1, 0.1, float(x[:, 2].max() + 0.05))
    n = len(x)
    one = shapes.make_clump(stone, rho_s=2650.0)
    clump = jax.tree_util.tree_map(lambda a: jnp.asarray(np.broadcast_to(a, (n,) + a.shape), a.dtype if a.dtype ==
                                                         bool else dtype), one)
    lo = (-0.1, -0.1, 0.0)
    r_max = float(jnp.max(one.radii))
    cfg = dem.DEMConfig(n_stones=n, capacity=one.capacity, lo=lo, hi=hi, cell=2 * r_max + 0.002, skin=0.002,
                        law="hertz", walls=dem.box_walls(lo, hi), n_sub=1, max_neighbors=8 if not clumps else 12,
                        cell_capacity=8 if not clumps else 16, impact_speed=1.0)
    p = dem.DEMParams(contact=ct.contact_params(E=5e7, nu=0.33, h=float(ct.h_from_restitution(0.5)), mu=0.5,
                                                dtype=dtype),
                      clumps=clump, gravity=jnp.asarray([0.0, 0.0, -9.81], dtype))
    body = rigid.init_body(x, v=np.tile([0.0, 0.0, -0.1], (n, 1)), dtype=dtype)
    cfg = dem.fit_config(cfg, p, body)
    return cfg, p, dem.init_state(cfg, p, body)


def _time(f, *args, reps=10):
    out = f(*args)
    jax.block_until_ready(out)
    t = time.perf_counter()
    for _ in range(reps):
        out = f(*args)
    jax.block_until_ready(out)
    return (time.perf_counter() - t) / reps


def breakdown(cfg, p, st, dtype):
    """Seconds per substep of its parts (each jitted alone)."""
    import dataclasses

    import jax.numpy as jnp

    from stonejax.stones import dem, rigid
    c = p.clumps
    sp = dem.spheres_of(st.body, c)
    h = jnp.asarray(1e-5, dtype)
    no_walls = dataclasses.replace(cfg, walls=())
    walls_only = dataclasses.replace(cfg, max_neighbors=0)
    drift = rigid.drift_isotropic if cfg.capacity == 1 else (lambda b, hh: rigid.drift(b, c.inertia, hh))
    parts = {
        "pair_forces": jax.jit(lambda s, n: dem.sphere_forces(no_walls, p, s, n, h)),
        "wall_forces": jax.jit(lambda s, n: dem.sphere_forces(walls_only, p, s, n, h)),
        "rigid_update": jax.jit(lambda b: drift(rigid.kick(b, st.force, st.torque, c.inertia, c.mass, h, p.gravity), h)),
        "spheres_of": jax.jit(lambda b: dem.spheres_of(b, c)),
        "rebuild": jax.jit(lambda s, n: dem._relist(cfg, p, s, n)),
    }
    out = {}
    out["pair_forces"] = _time(parts["pair_forces"], sp, st.nbr)
    out["wall_forces"] = _time(parts["wall_forces"], sp, st.nbr)
    out["rigid_update"] = _time(parts["rigid_update"], st.body)
    out["spheres_of"] = _time(parts["spheres_of"], st.body)
    out["rebuild_each"] = _time(parts["rebuild"], sp, st.nbr, reps=3)
    return {k: round(v * 1e3, 4) for k, v in out.items()}


def run_ours(clumps: bool, steps: int, chunk: int, dtype):
    import jax.numpy as jnp

    from stonejax.stones import dem
    cfg, p, st = _scene(clumps, dtype)
    dt = jnp.asarray(1e-5, dtype)
    t0 = time.perf_counter()
    s = dem._chunk(cfg, st, p, dt, chunk)
    jax.block_until_ready(s.body.x)
    first = time.perf_counter() - t0
    t1 = time.perf_counter()
    run_steps = 0
    while run_steps < steps:
        s = dem._chunk(cfg, s, p, dt, chunk)
        run_steps += chunk
    jax.block_until_ready(s.body.x)
    run_s = time.perf_counter() - t1
    compile_s = max(first - run_s * chunk / run_steps, 0.0)
    assert int(s.errors) == 0, f"error bits {int(s.errors)}"
    n_spheres = int(jnp.sum(p.clumps.mask))
    builds = int(s.nbr.builds)
    rec = {"scene": "clumps9" if clumps else "spheres", "stones": cfg.n_stones, "spheres": n_spheres,
           "max_neighbors": cfg.max_neighbors, "cell_capacity": cfg.cell_capacity,
           "compile_s": round(compile_s, 2), "timed_substeps": run_steps, "run_s": round(run_s, 3),
           "sphere_steps_per_s": n_spheres * run_steps / run_s, "list_builds": builds,
           "substeps_total": int(s.step), "ms_per_substep": round(run_s / run_steps * 1e3, 3)}
    rec["breakdown_ms"] = breakdown(cfg, p, s, dtype)
    rec["breakdown_ms"]["rebuild_amortised"] = round(rec["breakdown_ms"]["rebuild_each"] * builds / int(s.step), 4)
    return rec


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000, help="timed substeps per scene")
    ap.add_argument("--chunk", type=int, default=500)
    ap.add_argument("--x64", action="store_true", help="float64 (default float32, as LIGGGHTS's speed is compared)")
    ap.add_argument("--no-peer", action="store_true")
    args = ap.parse_args()
    if args.x64:
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    dtype = jnp.float64 if args.x64 else jnp.float32
    results = {"device": device(), "dtype": str(jnp.dtype(dtype)), "jax": jax.__version__}
    for clumps in (False, True):
        rec = run_ours(clumps, args.steps, args.chunk, dtype)
        print(json.dumps(rec), flush=True)
        results[rec["scene"]] = rec
    ratios = {}
    if not args.no_peer:
        from _liggghts import run_liggghts
        for n in (1, 2):
            peer = run_liggghts(n)
            print(json.dumps({"peer": "liggghts", **{k: v for k, v in peer.items() if k != "output_tail"}}), flush=True)
            results[f"liggghts_{n}proc"] = peer
            if peer.get("available"):
                ratios[f"vs_liggghts_{n}proc"] = results["spheres"]["sphere_steps_per_s"] / peer["sphere_steps_per_s"]
            else:
                print(f"LIGGGHTS {n} proc not run: {peer.get('reason')}")
    results["ratios"] = ratios
    print(json.dumps(results))


if __name__ == "__main__":
    main()
