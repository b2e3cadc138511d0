"""Built-in scenes of the fluid core: the lid-driven cavity and the Taylor-Green vortex.

Each builder returns ``(config, params, state)`` ready for ``make_step`` and ``rollout``.
They exercise the SMAC solution of (1)-(2) with and without walls.
"""
from __future__ import annotations

import csv
import importlib.resources

import jax.numpy as jnp
import numpy as np

from ..config import Config
from ..grid import face_coordinates
from ..params import make_params
from ..state import init_state

WALL = ("no_slip", "no_slip")
PERIODIC = ("periodic", "periodic")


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
