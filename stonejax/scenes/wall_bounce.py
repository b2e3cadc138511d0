"""A sphere bouncing on a horizontal wall in a viscous liquid: the experiment of Gondret,
Lance & Petit (2002, Phys. Fluids 14, 643), case St = 152, for fitting the contact
parameters h and E to a real measurement (``stonejax.calibrate.least_squares``).

The sphere falls at its measured approach speed onto the floor of a closed box of liquid;
the water sees it through the solid fraction and the blend (5), (7), it feels the water by
the momentum-exchange form of (10)-(11) (``coupling.exchange_force``), and the floor
contact follows Hertz-Mindlin or the linear law (12)-(15). No lubrication force is added:
the flow in a gap thinner than about one cell is not resolved, so the losses of the film
squeezed out under the sphere are carried by the fitted dashpot coefficient h. The h found
here is therefore a *wet* coefficient, tied to this Stokes number and to the resolution
D/dx (the README's calibration section and the notebook discuss what that means).

Units: SI. The data clock has t = 0 near the first contact; the simulation starts at
``T_START`` on that clock, with the sphere where the first two measured points put it.
"""
from __future__ import annotations

import csv
import dataclasses
import importlib.resources
import math

import jax.numpy as jnp
import numpy as np

from . import check_above
from .bounce import Bounce

#: The case's numbers from the data file's header (Biegert, Vowinckel & Meiburg 2017, Table 1).
GONDRET = {"diameter": 3.0e-3, "speed": 0.585, "ratio": 8.342, "nu": 1.070e-5, "rho_f": 935.0, "g": 9.81}
#: Start of the simulation on the data clock [s]: one sample before the first measured point.
T_START = -0.0176


def load_gondret(path=None):
    """(t [s], gap [m]) of the digitised St = 152 trajectory (the packaged copy by default)."""
    if path is None:
        path = importlib.resources.files("stonejax") / "data" / "gondret2002_bounce_st152.csv"
    with open(path, newline="") as fh:
        rows = [r for r in csv.reader(line for line in fh if not line.startswith("#"))]
    if not rows or rows[0] != ["t_s", "gap_m"]:
        raise ValueError(f"{path}: expected a header 't_s,gap_m', got {rows[0] if rows else 'nothing'}")
    data = np.asarray(rows[1:], float)
    return data[:, 0], data[:, 1]


def contact_times(t, gap, threshold=None):
    """Times [s] of the contacts in a sampled gap(t): for each local minimum below
    ``threshold`` (default 10 % of the largest gap), the crossing of the straight lines through
    the two samples before it and the two after it (the falling and the rising flight). The same
    rule is applied to measured and simulated trajectories, sampled at the same times."""
    t, gap = np.asarray(t, float), np.asarray(gap, float)
    threshold = 0.1 * gap.max() if threshold is None else threshold
    out = []
    for i in range(2, len(t) - 2):
        if gap[i] <= gap[i - 1] and gap[i] < gap[i + 1] and gap[i] < threshold:
            s1 = (gap[i - 1] - gap[i - 2]) / (t[i - 1] - t[i - 2])
            s2 = (gap[i + 2] - gap[i + 1]) / (t[i + 2] - t[i + 1])
            if s1 < 0 < s2:
                # gap[i-1] + s1 (tc - t[i-1]) = gap[i+1] + s2 (tc - t[i+1])
                out.append((gap[i + 1] - gap[i - 1] + s1 * t[i - 1] - s2 * t[i + 1]) / (s1 - s2))
    return np.asarray(out)


def start_position(t, gap):
    """Gap [m] and approach speed [m/s] at T_START, from the first two measured points."""
    v = (gap[0] - gap[1]) / (t[1] - t[0])
    return gap[0] + v * (t[0] - T_START), v


def wall_bounce(*, h: float = 0.5, E: float = 2e7, law: str = "hertz", velocity: float | None = None,
                d_over_dx: float = 4.0, width: float = 5.0, height: float = 5.5, subcells: int = 2,
                cfl: float = 0.25, force: str = "volume", E_max: float | None = None, dtype=None,
                **case) -> Bounce:
    """The Gondret sphere released at ``T_START`` at the measured gap, moving down at
    ``velocity`` [m/s] (default the measured approach speed), in a closed box ``width`` x
    ``width`` x ``height`` diameters of liquid. The floor's material (E_wall) is ``E`` and the
    damping ratio ``h``; fit them with ``gap_model`` (or ``calibrate.with_contact``). The DEM
    substeps are chosen for a floor as stiff as ``E_max`` (default ``E``). ``force``: the
    fluid force of ``coupling.Coupling`` ("volume", (10)-(11), by default: the exchange force
    over-damps the reversal at impact, see the module docstring). ``case`` overrides entries
    of ``GONDRET``. dt = cfl dx / (the approach speed)."""
    from .. import coupling
    from ..config import Config
    from ..params import make_params
    from ..state import init_state
    from ..step import make_step
    from ..stones import contact as ct
    from ..stones import dem, rigid, shapes

    unknown = set(case) - set(GONDRET)
    if unknown:
        raise ValueError(f"wall_bounce: unknown case keys {sorted(unknown)}; valid: {sorted(GONDRET)}")
    c = {**GONDRET, **case}
    check_above("wall_bounce", (("d_over_dx", d_over_dx, 1.0), ("width", width, 2.0), ("height", height, 2.0),
                ("cfl", cfl, 0.0)))
    dtype = dtype or jnp.result_type(float)
    D = c["diameter"]
    t, gap = load_gondret()
    gap0, v_meas = start_position(t, gap)
    velocity = v_meas if velocity is None else float(velocity)
    dx = D / d_over_dx
    nw, nh = round(width * d_over_dx), round(height * d_over_dx)
    Lx, Lz = nw * dx, nh * dx
    if gap0 + D > Lz - dx:
        raise ValueError(f"wall_bounce: height = {height} diameters leaves no room above the start "
                         f"(gap {gap0:.4g} m + D); must be > {(gap0 + D + dx) / D:.3g}")
    rho_s = c["ratio"] * c["rho_f"]
    clumps = shapes.pad_shapes([shapes.from_spheres([((0.0, 0.0, 0.0), D / 2)])], rho_s=rho_s, dtype=dtype)
    dcfg = dem.DEMConfig(n_stones=1, capacity=1, lo=(0.0, 0.0, 0.0), hi=(Lx, Lx, Lz), cell=Lx / 2,
                         skin=0.1 * dx, max_neighbors=0, law=law,
                         impact_speed=1.2 * c["speed"])
    wall = ("no_slip", "no_slip")
    cfg = Config(shape=(nw, nw, nh), boundaries=(wall, wall, wall), stones=dcfg,
                 coupling=coupling.Coupling(subcells=subcells, window=coupling.window_for(clumps, dx), force=force))
    dp = dem.DEMParams(contact=ct.contact_params(E=E, E_wall=E, h=h, mu=0.0, dtype=dtype),
                       clumps=clumps, gravity=jnp.asarray([0.0, 0.0, -c["g"]], dtype))
    dt = cfl * dx / c["speed"]
    stiffest = dataclasses.replace(dp, contact=dataclasses.replace(dp.contact, E_wall=jnp.asarray(E_max or E, dtype)))
    cfg = dataclasses.replace(cfg, stones=dataclasses.replace(cfg.stones,
                                                              n_sub=dem.substeps_for(cfg.stones, stiffest, dt)))
    params = make_params(cfg, dx=dx, dt=dt, rho=c["rho_f"], mu=c["rho_f"] * c["nu"], rho_s=rho_s,
                         gravity=(0.0, 0.0, -c["g"]), stones=dp, dtype=dtype)
    x0 = np.array([[Lx / 2, Lx / 2, gap0 + D / 2]])
    body = rigid.init_body(x0, v=np.array([[0.0, 0.0, -velocity]]), dtype=dtype)
    ds = dem.init_state(cfg.stones, dp, body)
    z = (np.arange(nh) + 0.5) * dx
    p = c["rho_f"] * c["g"] * (Lz - z)
    state = init_state(cfg, params, pressure=np.broadcast_to(p, cfg.shape), stones=ds)
    return Bounce(step=make_step(cfg), state=state, params=params, dt=dt, config=cfg)



def gap_model(bounce: Bounce, t_obs, t_end: float | None = None):
    """``model(values) -> gap (T,)`` [m]: the simulated gap at the observation times ``t_obs``
    (data clock) up to ``t_end``, for {"h", "E_wall", "velocity"} (any subset; the others stay
    at the scene's values). Differentiable in all three, forward or reverse."""
    from ..calibrate import trajectory_rollout, with_contact

    t_obs = np.asarray(t_obs, float)
    t_end = float(t_obs.max()) if t_end is None else t_end
    n = int(math.ceil((t_end - T_START) / bounce.dt)) + 1
    roll = trajectory_rollout(bounce.step, n, checkpoint=None)
    radius = float(bounce.params.stones.clumps.radii[0, 0])
    ts = jnp.asarray(t_obs - T_START)

    def model(values):
        values = dict(values)
        state, params = bounce.state, bounce.params
        if "velocity" in values:
            body = state.stones.body
            v = body.v.at[0, 2].set(-values.pop("velocity"))
            state = dataclasses.replace(state, stones=dataclasses.replace(state.stones,
                                                                          body=dataclasses.replace(body, v=v)))
        if values:
            params = with_contact(params, values)
        t, x, _ = roll(state, params)
        j = jnp.clip(jnp.searchsorted(t, ts, side="right") - 1, 0, t.shape[0] - 2)
        w = jnp.clip((ts - t[j]) / (t[j + 1] - t[j]), 0.0, 1.0)
        z = (1.0 - w) * x[j, 0, 2] + w * x[j + 1, 0, 2]
        return z - radius

    return model


def fit_gondret(*, d_over_dx: float = 4.0, E_values=(1e7, 2e7, 4e7), h0: float = 0.05,
                t_end: float = 0.145, steps: int = 6, scale: float = 1e-3, spread=(0.02, 0.02),
                grid: int = 5, **kw) -> dict:
    """Fit h and the approach speed to the measured gap up to ``t_end`` [s], for each floor
    stiffness in ``E_values`` [Pa], and take the E of least cost.

    The approach speed is a nuisance parameter (the release leaves the sphere's wake unformed,
    so the measured 0.585 m/s is not the right start). E sets the contact's duration, about
    one fluid step, which the data's 2 ms sampling cannot resolve; its effect on the loss is
    mostly which fluid step the contact falls in, a rugged landscape on which Gauss-Newton
    steps mislead, so E is profiled over ``E_values`` instead of fitted. At each E,
    ``calibrate.least_squares`` (Levenberg-Marquardt, forward-mode Jacobians) fits (h, v).
    The standard errors come from the curvature of the loss over a ``grid`` x ``grid`` patch
    of +-``spread`` in (h, v) around the optimum (a quadratic fitted by least squares): the
    curvature over that patch, unlike J^T J at one point, is not thrown off by the ruggedness.
    ``E_range``: the E values whose cost is within s^2 / 2 of the least (one standard error).

    Returns the fitted h, velocity, E with their standard errors, the profile, and the
    measured and fitted gaps, contact times and first-rebound apex heights."""
    import jax

    from .. import calibrate as cal

    t, gap = load_gondret()
    keep = t <= t_end
    t, gap = t[keep], gap[keep]
    _, v_meas = start_position(t, gap)
    obs = jnp.asarray(gap)
    profile = []
    for E in E_values:
        b = wall_bounce(d_over_dx=d_over_dx, h=h0, E=E, **kw)
        model = gap_model(b, t)
        r = cal.least_squares(lambda v, model=model, E=E: (model({**v, "E_wall": E}) - obs) / scale,
                              {"h": h0, "velocity": v_meas}, transforms={"velocity": cal.Affine()}, steps=steps)
        profile.append({"E": E, "fit": r, "cost": float(r.cost[-1]), "model": model})
    best = min(profile, key=lambda p: p["cost"])
    h, v = best["fit"].values["h"], best["fit"].values["velocity"]
    gap_fit = np.asarray(best["model"]({"h": h, "velocity": v, "E_wall": best["E"]}))
    n_free = len(t) - 2
    s2 = 2.0 * best["cost"] / n_free
    # the loss's curvature over a patch around the optimum
    cost = jax.jit(lambda hv: 0.5 * jnp.sum(((best["model"]({"h": hv[0], "velocity": hv[1], "E_wall": best["E"]})
                                               - obs) / scale) ** 2))
    dh, dv = (np.linspace(-1.0, 1.0, grid) * sp for sp in spread)
    pts = [(a, c) for a in dh for c in dv if 0.0 < h + a < 1.0]
    costs = np.asarray([float(cost(jnp.asarray([h + a, v + c]))) for a, c in pts])
    A = np.asarray([[1.0, a, c, a * a, a * c, c * c] for a, c in pts])
    coef = np.linalg.lstsq(A, costs, rcond=None)[0]
    hess = np.array([[2 * coef[3], coef[4]], [coef[4], 2 * coef[5]]])      # d2 cost / d(h, v)2
    cov = s2 * np.linalg.inv(hess) if np.all(np.linalg.eigvalsh(hess) > 0) else np.full((2, 2), np.nan)
    between = (t > 0.005) & (t < 0.07)
    return {"E": best["E"], "E_range": [p["E"] for p in profile if p["cost"] <= best["cost"] + 0.5 * s2],
            "h": h, "h_std": float(np.sqrt(cov[0, 0])), "velocity": v, "velocity_std": float(np.sqrt(cov[1, 1])),
            "hv_correlation": float(cov[0, 1] / np.sqrt(cov[0, 0] * cov[1, 1])),
            "profile": [{k: p[k] for k in ("E", "fit", "cost")} for p in profile],
            "patch": {"points": np.asarray(pts) + [h, v], "cost": costs},
            "t": t, "gap": gap, "gap_fit": gap_fit,
            "contacts": contact_times(t, gap), "contacts_fit": contact_times(t, gap_fit),
            "apex": float(gap[between].max()), "apex_fit": float(gap_fit[between].max()),
            "rms": float(np.sqrt(np.mean((gap_fit - gap) ** 2)))}
