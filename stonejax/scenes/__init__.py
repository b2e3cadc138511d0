"""Built-in scenes of the fluid core: the lid-driven cavity, the Taylor-Green vortex, the
dam break of Martin & Moyce (1952) and uniform flow down a periodic open-channel reach.

Each builder returns ``(config, params, state)`` ready for ``make_step`` and ``rollout``.
The first two exercise the SMAC solution of (1)-(2) with and without walls; the last two
the one-fluid water-air flow with the VOF free surface, (4) and (6), and the channel the
Smagorinsky model (3).
"""
from __future__ import annotations

import csv
import importlib.resources
import math

import jax.numpy as jnp
import numpy as np

from ..config import Config
from ..grid import cell_coordinates, face_coordinates
from ..params import gravity_for_slope, make_params
from ..state import init_state

WALL = ("no_slip", "no_slip")
PERIODIC = ("periodic", "periodic")


def check_above(where: str, checks) -> None:
    """Raise a ValueError naming the first of ``checks``, (name, value, low) triples, whose value
    is not a finite number above ``low``; ``where``: the function checked."""
    for name, v, low in checks:
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > low):
            raise ValueError(f"{where}: {name} = {v!r}: must be a number > {low}")


def lid_driven_cavity(n: int, reynolds: float, lid_speed: float = 1.0, size: float = 1.0,
                      cfl: float = 0.4, advection="central", pressure_solver="auto", dtype=None):
    """Square cavity of side ``size`` [m], lid y+ moving at ``lid_speed`` [m/s] along +x,
    one periodic cell thick in z (a 2-D flow). nu = lid_speed size / reynolds."""
    if n < 4:
        raise ValueError(f"n = {n}: must be >= 4 cells across the cavity")
    if reynolds <= 0:
        raise ValueError(f"reynolds = {reynolds}: must be > 0")
    cfg = Config((n, n, 1), boundaries=(WALL, WALL, PERIODIC), advection=advection,
                 pressure_solver=pressure_solver)
    dx = size / n
    nu = lid_speed * size / reynolds
    dt = min(cfl * dx / (1.5 * lid_speed), 0.9 * cfg.viscous_max * dx**2 / nu)
    params = make_params(cfg, dx=dx, dt=dt, rho=1.0, mu=nu, gravity=(0.0, 0.0, 0.0),
                         wall_velocity={"y+": (lid_speed, 0.0, 0.0)}, dtype=dtype)
    return cfg, params, init_state(cfg, params)


def taylor_green(n: int, nu: float = 0.05, amplitude: float = 1.0, cfl: float = 0.2,
                 advection="central", pressure_solver="auto", solid=None, dtype=None):
    """Periodic box [0, 2 pi]^3 with the 2-D Taylor-Green vortex extended along z:
    u = U sin x cos y, v = -U cos x sin y, w = 0, decaying as exp(-2 nu t)."""
    cfg = Config((n, n, n), advection=advection, pressure_solver=pressure_solver,
                 solid_field=solid is not None)
    dx = 2 * np.pi / n
    params = make_params(cfg, dx=dx, dt=cfl * dx / amplitude, rho=1.0, mu=nu, rho_s=2.65,
                         gravity=(0.0, 0.0, 0.0), dtype=dtype)
    vel = lambda x, y, z: (amplitude * jnp.sin(x) * jnp.cos(y), -amplitude * jnp.cos(x) * jnp.sin(y), 0 * x)
    return cfg, params, init_state(cfg, params, vel, solid=solid)


def taylor_green_exact(cfg, params, t, nu, amplitude=1.0):
    """The analytic x-velocity of ``taylor_green`` on its faces at time ``t``."""
    x, y, _ = face_coordinates(cfg, params.dx, 0)
    return amplitude * jnp.sin(x) * jnp.cos(y) * np.exp(-2 * nu * t)


def ghia_profiles(reynolds: int):
    """Ghia, Ghia & Shin (1982) centreline data: (y, u(0.5, y)), (x, v(x, 0.5))."""
    col = {100: "Re100", 400: "Re400", 1000: "Re1000"}[int(reynolds)]
    text = importlib.resources.files("stonejax").joinpath("data/ghia1982_cavity.csv").read_text()
    rows = [r for r in csv.DictReader(line for line in text.splitlines() if not line.startswith("#"))]
    u = np.array([(float(r["coord"]), float(r[col])) for r in rows if r["profile"] == "u"])
    v = np.array([(float(r["coord"]), float(r[col])) for r in rows if r["profile"] == "v"])
    return u, v


def cavity_centrelines(cfg, params, state):
    """u on the vertical centreline x = L/2 and v on the horizontal one, each as
    (coordinate, value), including the wall values."""
    n = cfg.shape[0]
    dx = float(params.dx)
    u = np.asarray(state.u[0])[:, :, 0]  # x faces (n+1, n)
    v = np.asarray(state.u[1])[:, :, 0]  # y faces (n, n+1)
    lid = float(params.wall_velocity[1, 1, 0])
    if n % 2 == 0:
        uc = u[n // 2, :]
        vc = v[:, n // 2]
    else:
        uc = 0.5 * (u[n // 2, :] + u[n // 2 + 1, :])
        vc = 0.5 * (v[:, n // 2] + v[:, n // 2 + 1])
    yc = (np.arange(n) + 0.5) * dx
    uy = np.concatenate([[0.0], yc, [n * dx]]), np.concatenate([[0.0], uc, [lid]])
    vx = np.concatenate([[0.0], yc, [n * dx]]), np.concatenate([[0.0], vc, [0.0]])
    return uy, vx


def cavity_deviation(cfg, params, state, reynolds):
    """Largest |simulated - Ghia| over both centreline profiles (linear interpolation)."""
    (yu, uu), (xv, vv) = cavity_centrelines(cfg, params, state)
    size = cfg.shape[0] * float(params.dx)
    lid = float(params.wall_velocity[1, 1, 0])
    gu, gv = ghia_profiles(reynolds)
    du = np.abs(np.interp(gu[:, 0] * size, yu, uu) / lid - gu[:, 1])
    dv = np.abs(np.interp(gv[:, 0] * size, xv, vv) / lid - gv[:, 1])
    return float(max(du.max(), dv.max()))


FREE_SLIP = ("free_slip", "free_slip")


def _read_csv(name):
    text = importlib.resources.files("stonejax").joinpath(f"data/{name}").read_text()
    return list(csv.DictReader(line for line in text.splitlines() if not line.startswith("#")))


def martin_moyce(n2: int = 2):
    """Martin & Moyce (1952) surge front of a collapsing column of height ``n2`` a:
    rows (T, Z) with Z = x/a from the back wall and T = t sqrt(2 g / a) (their scale for n2 = 2)."""
    rows = [(float(r["T"]), float(r["Z"])) for r in _read_csv("martin_moyce1952_dambreak.csv") if int(r["n2"]) == n2]
    if not rows:
        raise ValueError(f"n2 = {n2}: Martin & Moyce data exist for n2 = 1 and 2")
    return np.array(rows)


def dam_break(cells_per_a: int = 16, a: float = 0.05715, n2: float = 2.0, length: float = 5.0,
              height: float = 2.5, cfl: float = 0.25, bed: str = "free_slip", vof="plic",
              pressure_solver="auto", dtype=None):
    """Collapse of a water column of width ``a`` [m] and height ``n2 a`` against the back
    wall x = 0 of a closed tank ``length`` a long and ``height`` a high (free-slip walls,
    the floor ``bed``: "free_slip" or "no_slip"; air above; one periodic cell thick in y:
    a 2-D flow). Water 1000 kg/m^3, 1e-3 Pa s;
    air 1.2 kg/m^3, 1.8e-5 Pa s; g = 9.81 m/s^2. Martin & Moyce's column: a = 2.25 in.
    The time step holds the CFL number below ``cfl`` up to the free-fall speed from the
    column top, sqrt(2 g n2 a)."""
    if cells_per_a < 4:
        raise ValueError(f"cells_per_a = {cells_per_a}: must be >= 4")
    if a <= 0:
        raise ValueError(f"a = {a}: must be > 0 [m]")
    if not 0 < n2 < height:
        raise ValueError(f"n2 = {n2}: the column must fit below the lid, 0 < n2 < height = {height}")
    if length <= 1:
        raise ValueError(f"length = {length}: must be > 1 (in units of a)")
    dx = a / cells_per_a
    shape = (int(round(length * cells_per_a)), 1, int(round(height * cells_per_a)))
    if bed not in ("free_slip", "no_slip"):
        raise ValueError(f"bed = {bed!r}: must be 'free_slip' or 'no_slip'")
    cfg = Config(shape, boundaries=(FREE_SLIP, PERIODIC, (bed, "free_slip")), free_surface=True, vof=vof,
                 pressure_solver=pressure_solver)
    speed = np.sqrt(2 * 9.81 * n2 * a)
    params = make_params(cfg, dx=dx, dt=cfl * dx / speed, rho=1000.0, mu=1e-3, rho_g=1.2, mu_g=1.8e-5,
                         gravity=(0.0, 0.0, -9.81), dtype=dtype)
    x, _, z = cell_coordinates(cfg, dx)
    lo = lambda c: c - dx / 2
    # exact cell fractions of the rectangle [0, a] x [0, n2 a]
    fx = jnp.clip((a - lo(x)) / dx, 0.0, 1.0)
    fz = jnp.clip((n2 * a - lo(z)) / dx, 0.0, 1.0)
    return cfg, params, init_state(cfg, params, liquid=fx * fz)


def surge_front(cfg, params, state):
    """Surge-front position x [m] from the back wall: the liquid volume of the bottom row
    of cells per unit cross-section (exact for a vertical front)."""
    f = state.f[:, :, 0]
    return jnp.sum(f, axis=0).mean() * params.dx


def dam_break_front(cells_per_a: int = 16, t_end: float = 3.2, a: float = 0.05715, **kwargs):
    """Run ``dam_break`` to ``t_end`` in Martin & Moyce's time T = t sqrt(2 g / a) and return
    (T, Z, final state) with the surge front Z = x / a sampled about 100 times."""
    from ..rollout import rollout
    from ..step import make_step

    cfg, p, s = dam_break(cells_per_a=cells_per_a, a=a, **kwargs)
    scale = float(np.sqrt(2 * 9.81 / a))
    steps = int(np.ceil(t_end / scale / float(p.dt)))
    ts, zs = [0.0], [float(surge_front(cfg, p, s)) / a]

    def record(st):
        ts.append(float(st.t) * scale)
        zs.append(float(surge_front(cfg, p, st)) / a)

    out = rollout(make_step(cfg), s, p, steps, chunk=max(1, steps // 100), callback=record)
    return np.array(ts), np.array(zs), out


def best_time_shift(ts, zs, data, max_shift: float = 0.2, step: float = 0.01):
    """The time-origin shift s in [0, max_shift] (simulated Z at T - s against measured Z at
    T) that minimises the largest relative error in Z over the rows (T, Z) of ``data``;
    returns (s, relative error per row)."""
    shifts = np.arange(0.0, max_shift + step / 2, step)
    errs = [(np.interp(data[:, 0] - s, ts, zs) - data[:, 1]) / data[:, 1] for s in shifts]
    k = int(np.argmin([np.abs(e).max() for e in errs]))
    return float(shifts[k]), errs[k]


def open_channel(depth: float = 0.1, cells_per_depth: int = 10, length: float = 0.4, air: float = 0.6,
                 slope: float = 1 / 20, cfl: float = 0.3, velocity: float = 3.0, side="free_slip",
                 width_cells: int = 1, cs: float = 0.173, van_driest: bool = True, dtype=None):
    """A periodic reach of an open channel on ``slope`` (gravity tilted): water ``depth`` [m]
    on a no-slip bed, air above up to ``(1 + air) depth`` under a free-slip lid; side walls
    ``side`` ("free_slip", "no_slip" or "periodic") ``width_cells`` apart; Smagorinsky
    LES (3) with constant ``cs`` and van Driest damping at the bed. The air's hydrostatic
    pressure gradient along the reach is imposed (``Params.pressure_gradient``), so only
    the water is driven down the slope. The water starts at rest;
    ``velocity`` [m/s] sizes the time step (CFL ``cfl``) for the flow it reaches."""
    if depth <= 0:
        raise ValueError(f"depth = {depth}: must be > 0 [m]")
    if not 0 < slope < 1:
        raise ValueError(f"slope = {slope}: must be in (0, 1)")
    if cells_per_depth < 4:
        raise ValueError(f"cells_per_depth = {cells_per_depth}: must be >= 4")
    dx = depth / cells_per_depth
    nz = int(round((1 + air) * cells_per_depth))
    sides = {"free_slip": FREE_SLIP, "no_slip": WALL, "periodic": PERIODIC}
    if side not in sides:
        raise ValueError(f"side = {side!r}: must be one of {sorted(sides)}")
    cfg = Config((int(round(length / dx)), width_cells, nz), boundaries=(PERIODIC, sides[side], (WALL[0], "free_slip")),
                 free_surface=True, les=True, van_driest=van_driest)
    g = gravity_for_slope(slope)
    # the atmosphere over the reach is at rest: its hydrostatic gradient along the reach,
    # which a periodic pressure cannot hold, is imposed
    params = make_params(cfg, dx=dx, dt=cfl * dx / velocity, rho=1000.0, mu=1e-3, rho_g=1.2, mu_g=1.8e-5,
                         cs=cs, gravity=g, pressure_gradient=(1.2 * g[0], 0.0, 0.0), dtype=dtype)
    _, _, z = cell_coordinates(cfg, dx)
    f0 = jnp.clip((depth - (z - dx / 2)) / dx, 0.0, 1.0) * jnp.ones(cfg.shape)
    return cfg, params, init_state(cfg, params, liquid=f0)


def channel_depths(cfg, params, state):
    """Local water depth [m] of each (x, y) column: the column's liquid volume per area."""
    return jnp.sum(state.f, axis=2) * params.dx


def channel_discharge(cfg, params, state):
    """Discharge per unit width [m^2/s] of water through the reach: the mean over x of the
    water flux sum_z f u dz, averaged over the width."""
    from ..ops import faces_to_cells

    u = faces_to_cells(state.u, cfg.boundaries)[0]
    return jnp.mean(jnp.sum(state.f * u, axis=2)) * params.dx
