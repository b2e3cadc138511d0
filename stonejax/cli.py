"""The ``stonejax`` command line.

  stonejax run SCENE [--out DIR] [--set table.key=value ...] [--steps N | --t-end T]
               [--every K] [--restart [SNAPSHOT]] [--float32]
  stonejax plot DIR [--window S]
  stonejax demo [--out DIR] [--n N]

``run`` advances a scene file (a built-in name or a .toml path; ``stonejax.scenes.files``)
and writes into DIR: HDF5 snapshots every K steps with the XDMF index ``fields.xdmf``
(``stonejax.io``), the stones' trajectory ``trajectory.csv`` (``calibrate.load_observations``
reads it back) and ``run.json`` (steps, wall time, error bits); a cloud adds its statistics
records, one part file per snapshot interval (``stats/part_<step>.h5``, joined by
``read_stats``), a fed channel ``feed.csv``. ``--restart`` continues from the newest snapshot
in DIR (or the one named) and reproduces the uninterrupted run bitwise on the same device,
dtype and XLA flags, a fed channel included (the feed's host record is stored in each snapshot); a snapshot
of another scene (or other overrides) is refused. A neighbour-list overflow enlarges the
DEM's lists and a CFL or viscous error cuts dt (``MAX_DT_CUTS``, ``DT_CUT``, ``MIN_DT``),
each rerunning the chunk from its start; ``run.json`` and every snapshot record both.
On the CPU, ``run`` and ``demo``, once their input is checked, ask XLA for its faster-compiling CPU code generator
where the installed XLA has it, and keep what they compile in JAX's persistent compilation
cache for the next run (``stonejax.xla_flags``).
Bad input (an unknown key, a value of the wrong type or out of range, an output path that is
a file) is refused with one line naming it, before anything is computed or written.
"""
from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import time

from .xla_flags import use_compilation_cache, use_fast_cpu_compile

TRAJECTORY = "trajectory.csv"
FEED = "feed.csv"        # a fed channel's record of its stones
PASSAGE = "passage.csv"  # ``plot``'s table of a fed run's passage (``stats.passage``)
PASSAGE_WINDOW = 0.1     # [s] per row of it
PASSAGE_SECTIONS = (0.5, 1.0)   # its sections, as fractions of the channel's length: the middle, the outlet
PROFILES = "profiles.csv"  # ``plot``'s table of a cloud run's profiles (``stats.profiles``)
SUMMARY = "summary.json"   # ``plot``'s numbers of a cloud run (``stats.cloud_summary``)
STATS = "stats"          # the statistics folder of a cloud run: one HDF5 part per snapshot interval
RECORD_EVERY = 10       # steps between trajectory records (or the snapshot interval, if it does not divide it)
MAX_DT_CUTS = 8         # time-step cuts a run may make after CFL or viscous errors
DT_CUT = 0.8            # a cut sets dt to this fraction of the stable step the error reported
MIN_DT = 1 / 16         # ... and never below this fraction of the scene's dt


class _Progress:
    """Physical time, steps per second and ETA on stderr: one updating line on a terminal,
    a line per tenth of the run otherwise."""

    def __init__(self, total_steps, t_total, start_step=0, stream=None):
        self.total, self.t_total, self.start = total_steps, t_total, start_step
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.t0 = time.perf_counter()
        self.next_tenth = 1

    def __call__(self, step, t):
        done = step - self.start
        todo = self.total - self.start
        wall = time.perf_counter() - self.t0
        rate = done / wall if wall > 0 else 0.0
        eta = (self.total - step) / rate if rate > 0 else float("nan")
        line = (f"t = {t:.4g} s / {self.t_total:.4g} s  step {step}/{self.total}  "
                f"{rate:.1f} steps/s  ETA {eta:.0f} s")
        if self.tty:
            self.stream.write("\r" + line.ljust(78))
            if step >= self.total:
                self.stream.write("\n")
        elif todo > 0 and (done * 10 >= self.next_tenth * todo or step >= self.total):
            self.stream.write(line + "\n")
            self.next_tenth = done * 10 // todo + 1
        self.stream.flush()


def _trajectory_rows(state):
    body = state.stones.body if getattr(state, "stones", None) is not None else None
    if body is None:
        return []
    import numpy as np
    t = float(state.t)
    x, q = np.asarray(body.x, float), np.asarray(body.q, float)
    return [(t, k, *x[k], *q[k]) for k in range(x.shape[0])]


def _write_trajectory(path, rows):
    from .io.hdf5 import atomic_path
    with atomic_path(path) as tmp, open(tmp, "w") as fh:
        fh.write("# units: t=s, x=m\nt,stone,x,y,z,qw,qx,qy,qz\n")
        for r in rows:
            fh.write(f"{r[0]!r},{int(r[1])}," + ",".join(repr(float(v)) for v in r[2:]) + "\n")


def _read_trajectory(path, t_max):
    """Rows of an earlier run's trajectory up to time ``t_max`` (the restart's)."""
    rows = []
    if not path.exists():
        return rows
    for line in path.read_text().splitlines():
        if not line or line.startswith("#") or line.startswith("t,"):
            continue
        v = line.split(",")
        if float(v[0]) <= t_max * (1 + 1e-12):
            rows.append((float(v[0]), int(v[1]), *map(float, v[2:])))
    return rows


def _write_stats(path, records, meta):
    """The statistics records of a cloud run (``stats.sample``) taken since the last part was
    written, as one part file (``_part(folder, step)``; crash-safe: written, then renamed), so
    that each snapshot interval writes its own records only; ``read_stats`` joins the parts."""
    import h5py
    import numpy as np

    from . import stats
    from .io.hdf5 import atomic_path
    rec = stats.join(records)
    path.parent.mkdir(exist_ok=True)
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        for k, v in rec.items():               # arrays as datasets, scalars and the section as attributes
            if k != "section" and np.ndim(v) > 0:
                f.create_dataset(k, data=np.asarray(v))
            else:
                f.attrs[k] = v
        for k, v in meta.items():
            f.attrs[k] = v


def _part(folder, step):
    return pathlib.Path(folder) / f"part_{step:08d}.h5"


def _read_part(path):
    import h5py
    import numpy as np
    with h5py.File(path, "r") as f:
        rec = {k: np.asarray(f[k]) for k in f}
        rec.update({k: (tuple(v) if k == "section" else v.item() if hasattr(v, "item") else v)
                    for k, v in f.attrs.items()})
    return rec


def _stats_parts(folder):
    return sorted(pathlib.Path(folder).glob("part_*.h5"))


def _truncate_stats(folder, t_max):
    """Before a restart at ``t_max``: drop the records after it (those of the abandoned run),
    part by part (a part that straddles it is rewritten, crash-safe)."""
    from .stats import SERIES
    parts = [(p, _read_part(p)) for p in _stats_parts(folder)]
    last = max((float(rec["t"][-1]) for _, rec in parts), default=None)
    if last is not None and last < t_max * (1 - 1e-7):
        raise ValueError(f"--restart: the statistics records in {folder} end at t = {last:.6g} s, before the "
                         f"snapshot's t = {t_max:.6g} s; restart from a snapshot at or before {last:.6g} s")
    for part, rec in parts:
        keep = rec["t"] <= t_max * (1 + 1e-12)
        if keep.all():
            continue
        if keep.any():
            meta = {k: rec.pop(k) for k in ("bed_top", "stats_start")}
            _write_stats(part, [{k: (v[keep] if k in SERIES else v) for k, v in rec.items()}], meta)
        else:
            part.unlink()


def _write_feed(path, feed, clumps):
    """One row per stone of a fed run, in the run's order of the stones (by size,
    ``coupling.reach_order``): id, diameter [m], mass [kg], due (its insertion time in the
    feed's schedule), fed_at and retired_at [s] (empty while not yet)."""
    import numpy as np

    from .io.hdf5 import atomic_path
    d, m = np.asarray(clumps.diameter, float), np.asarray(clumps.mass, float)
    fmt = lambda v: "" if np.isnan(v) else repr(float(v))         # the times exactly: the run's record times
    lines = ["stone,diameter_m,mass_kg,due_s,fed_at_s,retired_at_s"]
    lines += [f"{k},{d[k]:.6g},{m[k]:.6g},{fmt(feed.times[k])},{fmt(feed.fed_at[k])},{fmt(feed.retired_at[k])}"
              for k in range(d.size)]
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")


def _channel_extent(folder):
    """(length, width) [m] of the channel of a run's folder, from its first snapshot's grid."""
    import h5py

    snaps = sorted(pathlib.Path(folder).glob("snap_*.h5"))
    if not snaps:
        raise ValueError(f"{folder}: no snapshot (snap_*.h5) to read the channel's grid from")
    with h5py.File(snaps[0], "r") as f:
        _, ny, nx = f["fields/p"].shape              # (nz, ny, nx), x fastest (``io.hdf5``)
        dx = float(f.attrs["dx"])
    return nx * dx, ny * dx


def _read_feed(path):
    """(fed_at, retired_at, diameter) per stone from a fed run's ``feed.csv`` (NaN where not yet)."""
    import numpy as np

    rows = np.atleast_1d(np.genfromtxt(path, delimiter=",", names=True))
    return rows["fed_at_s"], rows["retired_at_s"], rows["diameter_m"]


_PASSAGE_COLUMNS = (("t0", "t0_s"), ("t1", "t1_s"), ("fed", "fed"), ("retired", "retired"), ("in_play", "in_play"),
                    ("mean_x", "mean_x_m"), ("front_x", "front_x_m"), ("moving", "moving"),
                    ("mean_u", "mean_u_ms"), ("median_u", "median_u_ms"))


def _write_passage(path, p):
    """``stats.passage``'s table as CSV, a row per window, the mean velocity per size class,
    then the transport per unit width fed and through each section."""
    from .io.hdf5 import atomic_path
    head = [name for _, name in _PASSAGE_COLUMNS] + [f"u_{lo * 1e3:.0f}_{hi * 1e3:.0f}mm_ms" for lo, hi in p["classes"]]
    flows = [p["fed_q_s"], *p["through"]] if "sections" in p else []
    if flows:
        head += ["fed_q_s_m2s"] + [f"q_s_x{a * 1e3:.0f}mm_m2s" for a in p["sections"]]
    lines = [",".join(head)]
    for k in range(p["t0"].size):
        vals = ([p[key][k].item() for key, _ in _PASSAGE_COLUMNS] + [float(c) for c in p["class_u"][:, k]]
                + [float(q[k]) for q in flows])
        lines.append(",".join(f"{v:.6g}" if isinstance(v, float) else str(v) for v in vals))
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")


_PROFILE_COLUMNS = (("zeta", "zeta_m"), ("counts", "samples"), ("stone_u", "stone_u_ms"), ("water_u", "water_u_ms"),
                    ("volume_density", "volume_density"), ("fluid_x", "fluid_x_Nm3"), ("fluid_z", "fluid_z_Nm3"),
                    ("contact_x", "contact_x_Nm3"), ("contact_z", "contact_z_Nm3"), ("collision_x", "collision_x_Nm3"),
                    ("collision_z", "collision_z_Nm3"), ("tau_total", "tau_total_Pa"), ("tau_contact", "tau_contact_Pa"),
                    ("sigma_contact", "sigma_contact_Pa"), ("tau_collision", "tau_collision_Pa"),
                    ("tau_kinetic", "tau_kinetic_Pa"))


def _write_profiles(path, prof):
    """``stats.profiles`` as CSV, a row per height bin, the existence probability per size
    class last; the values exact (``repr``)."""
    from .io.hdf5 import atomic_path
    head = [name for _, name in _PROFILE_COLUMNS] + [f"existence_{lo * 1e3:.0f}_{hi * 1e3:.0f}mm"
                                                      for lo, hi in prof["classes"]]
    cols = [prof[key] for key, _ in _PROFILE_COLUMNS] + list(prof["existence"])
    lines = [",".join(head)] + [",".join(repr(float(c[k])) for c in cols) for k in range(prof["zeta"].size)]
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")


def read_stats(path, t_max=float("inf")) -> dict:
    """A cloud run's statistics record (the part files in ``path``, a run's ``stats`` folder,
    or the run folder itself) up to ``t_max`` [s], as ``stats.sample`` returns it, with the
    run's ``bed_top`` and ``stats_start``."""
    from . import stats
    path = pathlib.Path(path)
    if (path / STATS).is_dir():
        path = path / STATS
    parts = _stats_parts(path)
    if not parts:
        raise ValueError(f"{path}: no statistics records (part_*.h5)")
    rec = stats.join(_read_part(p) for p in parts)
    keep = rec["t"] <= t_max * (1 + 1e-12)
    for k in stats.SERIES:
        rec[k] = rec[k][keep]
    return rec


def _regrow(cfg, params, state, times=1):
    """The config with the DEM's list capacities enlarged ``times`` times and the state
    re-listed once in them (``stones.dem.regrow``), after a neighbour-list overflow."""
    import dataclasses

    from .stones import dem
    dcfg = cfg.stones
    for _ in range(times - 1):
        dcfg = dcfg.grown()
    dcfg, ds = dem.regrow(dcfg, params.stones, state.stones)
    return dataclasses.replace(cfg, stones=dcfg), dataclasses.replace(state, stones=ds)


def _snapshot_grown(snapshot) -> int:
    """How many times the run had enlarged its neighbour lists when it wrote ``snapshot``."""
    import h5py
    with h5py.File(snapshot, "r") as f:
        return int(f.attrs.get("dem_grown", 0))


def _snapshot_cuts(snapshot) -> list:
    """The time-step cuts the run had made when it wrote ``snapshot`` (``run_scene``)."""
    import h5py
    with h5py.File(snapshot, "r") as f:
        return json.loads(f.attrs.get("dt_cuts", "[]"))


def _cut_dt(e, dt, dt0, cuts):
    """The time step after a CFL or viscous error ``e`` (a ``SimulationError``) at ``dt``:
    ``DT_CUT`` times the stable step it reports; None where no cut is allowed (another bit
    set, ``MAX_DT_CUTS`` made, or the step would fall below ``MIN_DT`` of the scene's ``dt0``)."""
    from .errors import CFL, VISCOUS
    if e.bits & ~(CFL | VISCOUS) or len(cuts) >= MAX_DT_CUTS:
        return None
    new = DT_CUT * min(e.dt_stable, dt)
    return new if new >= MIN_DT * dt0 else None


def _feed_record(snapshot) -> str:
    """The feed's host record stored with a fed run's snapshot (``Feed.record``)."""
    import h5py
    with h5py.File(snapshot, "r") as f:
        text = f.attrs.get("feed")
    if text is None:
        raise ValueError(f"--restart {snapshot}: the snapshot holds no feed record (written by an older stonejax); "
                         "run the fed channel whole")
    return text if isinstance(text, str) else text.decode()


def _same_scene(snapshot, spec):
    """Refuse a snapshot written by another scene (or other overrides), naming the first key
    that differs."""
    import h5py
    try:
        with h5py.File(snapshot, "r") as f:
            saved = json.loads(f.attrs.get("scene", "null"))
    except (OSError, ValueError):
        raise ValueError(f"--restart {snapshot}: not a stonejax snapshot") from None
    if not isinstance(saved, dict):
        raise ValueError(f"--restart {snapshot}: the snapshot names no scene")
    for table in sorted(set(spec) | set(saved)):
        for key in sorted(set(spec.get(table, {})) | set(saved.get(table, {}))):
            a, b = saved.get(table, {}).get(key), spec.get(table, {}).get(key)
            if a != b:
                raise ValueError(f"--restart {snapshot}: snapshot from another scene: [{table}] {key} is "
                                 f"{a!r} there, {b!r} here")


def run_scene(scene, out, *, overrides=(), steps=None, t_end=None, every=None, restart=None, float32=False,
              progress=True, devices=1):
    """The ``run`` command as a function; returns the summary it writes to ``run.json``.
    float64 (the default) switches on ``jax_enable_x64`` for the process; ``float32=True``
    builds the scene in single precision and leaves the setting as it is. ``devices``: the
    grid in slabs along x over that many devices (``stonejax.sharding``; a spin-up too),
    checked before any compute."""
    import dataclasses

    import jax

    if not float32:
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    from .errors import NEIGHBOR_OVERFLOW, SimulationError
    from .io import Output, read_snapshot
    from .rollout import rollout
    from .sharding import check_devices, shard_grid
    from .stones.dem import MAX_REGROW
    from .scenes import files
    from .step import make_step

    out = pathlib.Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a folder")
    spec = files.read(scene, overrides)                         # every check before any compute
    try:
        check_devices(files.cells_along_x(spec), devices)
    except ValueError as e:
        raise ValueError(f"--{e}") from None
    use_fast_cpu_compile()
    use_compilation_cache()
    dtype = jnp.float32 if float32 else jnp.float64
    load = tuple(overrides)
    spin = spec.get("run", {}).get("spin_up", 0)
    bars = []

    def spin_progress(done, total, t):           # the spin-up's own progress line
        if not bars:
            bars.append(_Progress(total, spin))
        bars[0](done, t)

    if spin > 0:
        if restart is None:
            print(f"stonejax: the water runs {spin:g} s alone (run.spin_up) before the stones "
                  f"are released", file=sys.stderr)
        else:                                    # the snapshot holds the state: no spin-up to redo
            load += ("run.spin_up=0",)
    cfg, params, state, run = files.load(scene, dtype=dtype, overrides=load,
                                         progress=spin_progress if progress else None, devices=devices)
    check_devices(cfg.shape[0], devices)         # as cells_along_x foresaw
    dt = float(params.dt)
    if steps is not None and t_end is not None:
        raise ValueError("give --steps or --t-end, not both")
    if steps is not None and not (isinstance(steps, int) and steps >= 0):
        raise ValueError(f"--steps {steps!r}: must be an integer >= 0")
    if t_end is not None and not (math.isfinite(t_end) and t_end >= 0):
        raise ValueError(f"--t-end {t_end!r}: must be a time >= 0 [s]")
    total = steps if steps is not None else (math.ceil(t_end / dt - 1e-9) if t_end is not None else run["steps"])
    t_goal = None if steps is not None else (t_end if t_end is not None else run["steps"] * dt)
    every = every or RECORD_EVERY * max(1, round(total / 10 / RECORD_EVERY))
    if not (isinstance(every, int) and every >= 1):
        raise ValueError(f"--every {every!r}: must be an integer >= 1 (steps between snapshots)")
    scene_id = json.dumps(spec, sort_keys=True)
    attrs = {"scene": scene_id, "scene_name": spec["scene"]["name"] or str(scene), "dtype": str(jnp.dtype(dtype)),
             "platform": jax.devices()[0].platform}
    output = Output(out, every=every, attrs=attrs, dx=float(params.dx))
    traj = out / TRAJECTORY
    rows = []
    feed = run.get("feed")
    grown = 0                                   # times the DEM's neighbour lists were enlarged
    cuts = []                                   # the time-step cuts: step, t, dt and why
    dt0 = dt

    def steps_to_goal():                        # total steps, counted from the last cut
        if t_goal is None or not cuts:
            return total
        return cuts[-1]["step"] + math.ceil((t_goal - cuts[-1]["t"]) / cuts[-1]["dt"] - 1e-9)
    if restart is not None:
        snap = output.latest() if restart is True else pathlib.Path(restart)
        if snap is None:
            raise ValueError(f"--restart: no snapshot in {out}")
        _same_scene(snap, spec)
        grown = _snapshot_grown(snap)
        if grown:                                # the snapshot's lists have the enlarged shapes
            cfg, state = _regrow(cfg, params, state, grown)
        state = read_snapshot(snap, state, expect={"scene": scene_id, "dtype": attrs["dtype"]})
        cuts = _snapshot_cuts(snap)
        if cuts:                                 # go on at the snapshot's time step
            params = dataclasses.replace(params, dt=jnp.asarray(cuts[-1]["dt"], params.dt.dtype))
            dt, total = cuts[-1]["dt"], steps_to_goal()
        rows = _read_trajectory(traj, float(state.t))
    step = make_step(cfg)
    if feed is not None:
        def fed(params, state):
            return feed.apply_coupled(cfg, params, state, float(state.t))

        if restart is None:
            params, state = fed(params, state)
        else:                          # the snapshot was written after that step's feeding: take its record back
            params = dataclasses.replace(params, stones=dataclasses.replace(
                params.stones, clumps=feed.restore(_feed_record(snap), params.stones.clumps)))
    def snap_attrs():
        return {"dem_grown": grown, "dt_cuts": json.dumps(cuts), **({"feed": feed.record()} if feed is not None else {})}
    if restart is None:
        rows = _trajectory_rows(state)
        output.maybe_write(state, snap_attrs)
    bar = _Progress(total, t_goal if t_goal is not None else total * dt, int(state.step)) if progress else None
    record = math.gcd(every, RECORD_EVERY)          # steps per compiled chunk: a record each
    stop_x = run.get("stop_x")
    cloud = run.get("stats")
    records = []
    if cloud is not None:
        from . import stats
        if restart is not None:
            _truncate_stats(out / STATS, float(state.t))
        meta = {"bed_top": cloud["bed_top"], "stats_start": cloud["start"]}
    t0 = time.perf_counter()
    error = stopped = None
    while int(state.step) < total:
        if devices > 1:                              # slabs along x; a no-op where they are already
            state, params = shard_grid(state, cfg, devices), shard_grid(params, cfg, devices)
        # chunks end on multiples of ``record`` (a restart from a run's last snapshot, between
        # two of them, goes on to the next), so the snapshots keep their steps
        k = min(record - int(state.step) % record, total - int(state.step))
        try:
            if cloud is None:
                state = rollout(step, state, params, k, chunk=k)
            else:                                   # one statistics record per chunk
                new, rec = stats.sample(step, cfg, params, state, n_records=1, every=k)
                if int(new.errors):
                    raise SimulationError.from_state(new, state, params.dx)
                state = new
                records.append(rec)
        except SimulationError as e:
            if e.bits == NEIGHBOR_OVERFLOW and grown < MAX_REGROW:   # enlarge the lists, rerun the chunk
                cfg, state = _regrow(cfg, params, state)
                step = make_step(cfg)
                grown += 1
                continue
            new_dt = _cut_dt(e, dt, dt0, cuts)
            if new_dt is not None:             # a smaller time step from the chunk's start
                params = dataclasses.replace(params, dt=jnp.asarray(new_dt, params.dt.dtype))
                dt = float(params.dt)                # as the state's dtype rounds it
                cuts.append({"step": int(state.step), "t": float(state.t), "dt": dt, "after": str(e)})
                total = steps_to_goal()
                if bar:
                    bar.total = total
                print(f"stonejax: dt cut to {dt:.4g} s at t = {float(state.t):.4g} s ({e})", file=sys.stderr)
                continue
            error = str(e)
            break
        if feed is not None:
            params, state = fed(params, state)
        if records and int(state.step) % every == 0:
            _write_stats(_part(out / STATS, int(state.step)), records, meta)
            records = []
        rows += _trajectory_rows(state)
        output.maybe_write(state, snap_attrs)
        if bar:
            bar(int(state.step), float(state.t))
        if stop_x is not None and float(jnp.max(state.stones.body.x[:, 0])) > stop_x:
            stopped = f"a stone reached x = {stop_x:.3g} m, the downstream end of the reach, at t = {float(state.t):.4g} s"
            break
    wall = time.perf_counter() - t0
    if int(state.step) % every and error is None and int(state.step) > 0:
        output.write(state, snap_attrs)
    if rows:
        _write_trajectory(traj, rows)
    if records:
        _write_stats(_part(out / STATS, int(state.step)), records, meta)
    summary = {"scene": attrs["scene_name"], "steps": int(state.step), "t": float(state.t), "dt": dt, "dt_cuts": cuts,
               "stopped": stopped,
               "wall_s": wall, "errors": int(state.errors), "error": error, "platform": attrs["platform"],
               "dtype": attrs["dtype"], "cells": list(cfg.shape), "devices": devices}
    if cfg.stones is not None:
        d = cfg.stones
        summary["dem_lists"] = {"grown": grown, "max_neighbors": d.max_neighbors, "bed_neighbors": d.bed_neighbors,
                                "cell_capacity": d.cell_capacity}
    if feed is not None:
        _write_feed(out / FEED, feed, params.stones.clumps)
        m = np.asarray(params.stones.clumps.mass, float)
        fed_ = ~np.isnan(feed.fed_at)
        summary["feed"] = {"stones": int(m.size), "fed": int(fed_.sum()), "fed_mass": float(m[fed_].sum()),
                           "retired": int((~np.isnan(feed.retired_at)).sum()), "delayed": int(feed.delayed),
                           "last_retired_at": (float(np.nanmax(feed.retired_at))
                                               if np.any(~np.isnan(feed.retired_at)) else None)}
    from .io.hdf5 import atomic_path
    with atomic_path(out / "run.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=1) + "\n")
    return summary


def plot_run(folder, window=PASSAGE_WINDOW):
    """The ``plot`` command: ``trajectory.png`` (x-z and x-y of every stone) from a run's
    ``trajectory.csv``; for a fed run ``passage.csv`` (``stats.passage`` in windows of
    ``window`` [s], with the transport through ``PASSAGE_SECTIONS``) and ``passage.png``;
    for a cloud run ``profiles.png``, the profiles as ``profiles.csv`` and the run's numbers
    beside the paper's as ``summary.json`` (``stats.cloud_summary``), both over the records
    from ``run.stats_start`` on. Returns the paths written."""
    import numpy as np

    from . import stats
    from .io.plot import trajectory_png

    if isinstance(window, bool) or not (isinstance(window, (int, float)) and math.isfinite(window) and window > 0):
        raise ValueError(f"--window {window!r}: must be a duration > 0 [s], the passage's window")
    folder = pathlib.Path(folder)
    path = folder / TRAJECTORY
    if not path.is_file():
        raise ValueError(f"{folder}: no {TRAJECTORY} (the output folder of `stonejax run`)")
    rows = np.asarray(_read_trajectory(path, math.inf), float)
    if rows.size == 0:
        raise ValueError(f"{path}: no rows")
    png = folder / "trajectory.png"
    trajectory_png(png, rows[:, 0], rows[:, 1].astype(int), rows[:, 2:5])
    written = [png]
    if (folder / FEED).is_file():                   # a fed run: the stones' passage down the channel
        from .io.plot import passage_png
        fed, ret, d = _read_feed(folder / FEED)
        t, k = rows[:, 0], rows[:, 1].astype(int)
        times = np.unique(t)
        x = np.full((times.size, d.size, 3), np.nan)
        x[np.searchsorted(times, t), k] = rows[:, 2:5]
        length, width = _channel_extent(folder)
        p = stats.passage(times, x, fed, ret, d, window=window,
                          sections=[length * a for a in PASSAGE_SECTIONS], width=width)
        _write_passage(folder / PASSAGE, p)
        written.append(folder / PASSAGE)
        if passage_png(folder / "passage.png", p):
            written.append(folder / "passage.png")
        else:
            print("stonejax plot: passage.png needs matplotlib (pip install matplotlib)", file=sys.stderr)
    if _stats_parts(folder / STATS):                # a cloud run: the profiles of Figures 14-20
        from .io.hdf5 import atomic_path
        from .io.plot import profiles_png
        rec = read_stats(folder / STATS)
        start = int(np.searchsorted(rec["t"], rec["stats_start"]))
        if start >= rec["t"].size:
            raise ValueError(f"{folder / STATS}: no record after the spin-up (stats_start = {rec['stats_start']:g} s, "
                             f"last record at t = {rec['t'][-1]:.4g} s); run longer")
        prof = stats.profiles(rec, bed_top=rec["bed_top"], start=start)
        _write_profiles(folder / PROFILES, prof)
        with atomic_path(folder / SUMMARY) as tmp:
            summary = stats.cloud_summary(rec, prof, bed_top=rec["bed_top"], start=start)
            tmp.write_text(json.dumps(summary, indent=1) + "\n")
        written += [folder / PROFILES, folder / SUMMARY]
        if profiles_png(folder / "profiles.png", prof):
            written.append(folder / "profiles.png")
        else:
            print("stonejax plot: profiles.png needs matplotlib (pip install matplotlib)", file=sys.stderr)
    return written


def main(argv=None):
    parser = argparse.ArgumentParser(prog="stonejax", description="stones moving in rivers, in JAX")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="one stone in the paper's channel on a short reach (or: demo cavity)")
    demo.add_argument("which", nargs="?", default="one_stone", choices=("one_stone", "cavity"),
                      help="one_stone (default): a shaped stone on a 2 m reach, 1 s, float32; cavity: the "
                           "lid-driven cavity at Re 100 against Ghia et al. (1982)")
    demo.add_argument("--out", default="stonejax-demo", help="output folder (default: stonejax-demo)")
    demo.add_argument("--n", type=int, default=48, help="cavity: cells across (default 48)")
    demo.add_argument("--t-end", type=float, default=0.8, help="one_stone: physical time [s] (default 0.8)")
    run = sub.add_parser("run", help="run a scene file and write snapshots, the trajectory and a summary")
    run.add_argument("scene", help="a built-in scene name or a .toml file")
    run.add_argument("--out", default=None, help="output folder (default: the scene's name)")
    run.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE",
                     help="override a scene value (repeatable), e.g. --set run.dt=5e-4")
    length = run.add_mutually_exclusive_group()
    length.add_argument("--steps", type=int, default=None, help="steps to run (default: the scene's run.steps)")
    length.add_argument("--t-end", type=float, default=None, help="physical end time [s]")
    run.add_argument("--every", type=int, default=None, help="steps between snapshots (default: a tenth of the run)")
    run.add_argument("--restart", nargs="?", const=True, default=None, metavar="SNAPSHOT",
                     help="continue from the newest snapshot in --out, or from SNAPSHOT")
    run.add_argument("--float32", action="store_true", help="single precision (default float64)")
    run.add_argument("--devices", type=int, default=1, metavar="N",
                     help="share the grid out along x over N devices (GPUs; default 1)")
    plot = sub.add_parser("plot", help="trajectory.png (a fed run's passage, a cloud's profiles too) from the "
                                       "output folder of `stonejax run`")
    plot.add_argument("folder")
    plot.add_argument("--window", type=float, default=PASSAGE_WINDOW, metavar="SECONDS",
                      help=f"a fed run's passage.csv: the window of a row [s] (default {PASSAGE_WINDOW:g})")
    args = parser.parse_args(argv)
    try:
        if args.command == "demo":
            if args.n < 8:
                parser.error(f"--n {args.n}: must be >= 8")
            use_fast_cpu_compile()
            use_compilation_cache()
            if args.which == "cavity":
                from .demo import run_demo
                run_demo(args.out, n=args.n)
            else:
                from .demo import run_one_stone
                run_one_stone(args.out, t_end=args.t_end)
        elif args.command == "run":
            out = args.out or pathlib.Path(str(args.scene)).stem
            summary = run_scene(args.scene, out, overrides=args.set, steps=args.steps, t_end=args.t_end,
                                every=args.every, restart=args.restart, float32=args.float32,
                                devices=args.devices)
            print(json.dumps(summary))
            if summary["error"]:
                print(f"stonejax: the run stopped: {summary['error']}", file=sys.stderr)
                return 1
        elif args.command == "plot":
            for p in plot_run(args.folder, window=args.window):
                print(f"wrote {p}")
    except (ValueError, FileNotFoundError) as e:
        print(f"stonejax {args.command}: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
