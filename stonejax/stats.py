"""Statistics of stone motion, the paper's outputs: the one-stone experiment (its Figures
11-12) and the cloud of stones (its Figures 14-20).

- ``track``: a scan over fluid steps recording every stone's centre of gravity and whether it
  touches anything (a nonzero contact force (12) at the step's last DEM substep).
- ``saltations``: the number of flights that end on the bed: contact lost and regained.
- ``lateral_spread``: the standard deviation of y over the recorded path.
- ``relative_to_viewer``: positions seen from a viewer moving downstream at a given speed
  (the paper's Figure 18).
- ``sample``: a scan recording, every few steps, the stones' state and forces and the
  water's velocity and liquid-fraction profiles over a section; ``profiles`` turns a record
  into the paper's vertical profiles averaged over the section and the time window, and
  ``force_balance`` sums the forces on all stones against their weight; ``stress_shares``
  gives the shares of the shear stress near the bed that the contacts and the stones' motion
  carry, ``stone_u_by_window`` the stones' mean velocity window by window, ``transport`` the
  stones' bed-load transport beside the laws of gravel-bed rivers (Meyer-Peter & Mueller
  1948, Wong & Parker 2006), and ``cloud_summary`` a run's numbers beside the paper's
  statements.
- ``passage``: the fed channel's stones window by window (how many are in play, where they
  are, how fast they move, per size class, and the transport fed and past chosen sections),
  from a fed run's trajectory and feed record.

Forces on a stone, per record interval of k fluid steps of dt:

- fluid: (10)-(11) as the step holds it over each fluid step, averaged over the k steps;
- contact (12), all of it (stones, bed and walls): M (v_end - v_start) / (k dt) - fluid - M g.
  This is exact, not an estimate: over a fluid step the DEM's velocity Verlet substeps
  change M v by the trapezoidal sum of the contact force over the substeps plus the held
  fluid force and the weight, so this is the contact force's mean over the interval;
- collision, the stone-stone part of the contact force (the momentum exchange between
  stones): evaluated at the end of each interval (an instantaneous sample; its time mean is
  unbiased for a stationary run, but noisier than the interval means).

Sign convention: forces on the stones; z is normal to the bed (the channel's frame,
``params.gravity_for_slope``), heights are measured from the highest bed top.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np


def track(step, state, params, n_steps: int):
    """(final state, t (N,), x (N, B, 3), touching (N, B)) over ``n_steps`` calls of
    ``step(state, params)`` (a coupled step with stones)."""
    if not (isinstance(n_steps, int) and n_steps >= 1):
        raise ValueError(f"n_steps = {n_steps!r}: must be an integer >= 1")

    def run(s, p):
        def body(s, _):
            s = step(s, p)
            touching = jnp.any(s.stones.force != 0, axis=-1)
            return s, (s.t, s.stones.body.x, touching)

        return jax.lax.scan(body, s, None, length=n_steps)

    # params an argument, not a constant: XLA would fold a scene's tables into the program
    final, (t, x, touching) = jax.jit(run)(state, params)
    return final, np.asarray(t), np.asarray(x), np.asarray(touching)


def flights(touching, z=None, min_flight: int = 2) -> list:
    """The flights in a contact record ``touching`` (N, B), per stone: runs of at least
    ``min_flight`` records without contact that begin and end in contact (a flight still
    under way at the end, or the fall from the release, is not one). Each flight is
    ``(first, last)`` record of the run, and with ``z`` (N, B) the centre heights [m], its
    apex ``z.max() - (z_takeoff + z_landing) / 2`` over the flight with its two bounding
    contact records: ``(first, last, apex)``."""
    touching = np.asarray(touching, bool)
    if touching.ndim == 1:
        touching = touching[:, None]
        z = None if z is None else np.asarray(z)[:, None]
    if z is not None and np.shape(z) != touching.shape:
        raise ValueError(f"flights: z has shape {np.shape(z)}, must match touching's {touching.shape}")
    out = []
    for b in range(touching.shape[1]):
        c, mine = touching[:, b], []
        k = int(np.argmax(c)) if c.any() else len(c)
        while k < len(c):
            if c[k]:
                k += 1
                continue
            first = k
            while k < len(c) and not c[k]:
                k += 1
            if k < len(c) and k - first >= min_flight:
                if z is None:
                    mine.append((first, k - 1))
                else:
                    zb = np.asarray(z[first - 1:k + 1, b], float)
                    mine.append((first, k - 1, float(zb.max() - 0.5 * (zb[0] + zb[-1]))))
        out.append(mine)
    return out


def saltations(touching, min_flight: int = 2, z=None, min_height: float = 0.0) -> np.ndarray:
    """Saltations per stone (B,) in a contact record ``touching`` (N, B): the ``flights`` of
    at least ``min_flight`` records, and with the centre heights ``z`` (N, B) [m] only those
    whose apex rises at least ``min_height`` [m] above the mean of take-off and landing."""
    if min_height > 0 and z is None:
        raise ValueError(f"saltations: min_height = {min_height!r} needs the centre heights z")
    per = flights(touching, z, min_flight)
    return np.array([sum(1 for f in mine if z is None or f[2] >= min_height) for mine in per], int)


def lateral_spread(x) -> np.ndarray:
    """Standard deviation of y [m] over the record, per stone: x (N, B, 3) -> (B,)."""
    return np.std(np.asarray(x)[..., 1], axis=0)


def relative_to_viewer(t, x, speed: float):
    """Positions seen by a viewer moving along +x at ``speed`` [m/s] from x = 0 at t = 0."""
    x = np.array(x, float, copy=True)
    x[..., 0] -= speed * np.asarray(t, float).reshape((-1,) + (1,) * (x.ndim - 2))
    return x


# ----------------------------------------------------------------------------------------
# The cloud of stones: records, profiles, force balance (Figures 14-20)
# ----------------------------------------------------------------------------------------

def collision_forces(config, params, state):
    """(B, 3) stone-stone contact force on each stone [N] at ``state`` (no bed, no walls)."""
    import dataclasses

    from .stones import dem
    dcfg = config.stones
    if not dcfg.pairs:
        return jnp.zeros_like(state.stones.body.x)
    pairs_only = dataclasses.replace(dcfg, walls=(), bed_neighbors=0)
    dp = dataclasses.replace(params.stones, bed=None)
    f, _, _ = dem.stone_forces(pairs_only, dp, state.stones.body, state.stones.nbr, 0.0)
    return f


# the entries of a ``sample`` record that grow with it (leading axis: the record)
SERIES = ("t", "x", "v", "fluid", "contact", "collision", "water_u", "liquid")


def sample(step, config, params, state, n_records: int, every: int, section=None):
    """(final state, record) over ``n_records`` x ``every`` calls of ``step(state, params)``.

    ``section`` (x0, x1) [m]: the part of the reach the water profiles average over (x taken
    modulo the reach length; default the whole reach). ``record`` (numpy arrays, leading axis
    the record): t (R,) [s]; x, v (R, B, 3) at the end of each interval; fluid, contact
    (R, B, 3) [N], their means over it; collision (R, B, 3) [N], the stone-stone force at its
    end; water_u, liquid (R, nz): the water's mean velocity along x [m/s] and the liquid
    fraction over the section (weighted by 1 - a: the water, not the stones); and, constant
    over the record: active (B,) (stones in play, from the clumps' masks), z (nz,) cell
    heights [m], mass, volume, diameter (B,), gravity (3,), dt, every, length, width, section.
    The program is compiled once per (step, config, n_records): ``every`` and ``section`` are
    its arguments."""
    for name, v in (("n_records", n_records), ("every", every)):
        if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
            raise ValueError(f"sample: {name} = {v!r}: must be an integer >= 1")
    if config.stones is None:
        raise ValueError("sample: the scene has no stones (Config.stones is None)")
    nx, ny, nz = config.shape
    dx = float(params.dx)
    L = nx * dx
    x0, x1 = (0.0, L) if section is None else (float(section[0]), float(section[1]))
    if not (0.0 <= x0 < x1 <= L * (1 + 1e-9)):
        raise ValueError(f"sample: section = {section!r}: must be (x0, x1) with 0 <= x0 < x1 <= {L:.6g} m")
    xc = (np.arange(nx) + 0.5) * dx
    in_section = jnp.asarray((xc >= x0) & (xc < x1), params.dx.dtype)[:, None, None]
    final, out = _sampler(step, config, n_records)(params, state, in_section, every)
    rec = {k: np.asarray(v, float) for k, v in zip(SERIES, out)}
    clumps = params.stones.clumps
    rec.update(active=np.asarray(jnp.any(clumps.mask, axis=-1)), z=(np.arange(nz) + 0.5) * dx,
               mass=np.asarray(clumps.mass, float), volume=np.asarray(clumps.volume, float),
               diameter=np.asarray(clumps.diameter, float), gravity=np.asarray(params.stones.gravity, float),
               dt=float(params.dt), every=every, length=L, width=ny * dx, section=(x0, x1))
    return final, rec


@functools.lru_cache(maxsize=32)
def _sampler(step, config, n_records):
    nx = config.shape[0]

    def water_profiles(s, in_section):
        ux = s.u[0]
        uc = 0.5 * (ux + jnp.roll(ux, -1, axis=0)) if ux.shape[0] == nx else 0.5 * (ux[:-1] + ux[1:])
        f = jnp.ones_like(s.a) if s.f is None else s.f
        w = in_section * f * (1.0 - s.a)
        wz = jnp.sum(w, axis=(0, 1))
        return (jnp.sum(w * uc, axis=(0, 1)) / jnp.maximum(wz, 1e-30),
                jnp.sum(in_section * f, axis=(0, 1)) / (jnp.sum(in_section) * f.shape[1]))

    def run(params, state, in_section, every):
        mass = params.stones.clumps.mass[:, None]
        g = params.stones.gravity

        def interval(s, _):
            v0 = s.stones.body.v

            def inner(_, carry):
                c, total = carry
                c = step(c, params)
                return c, total + c.fluid_force[0]

            s, ff = jax.lax.fori_loop(0, every, inner, (s, jnp.zeros_like(v0)))
            fluid = ff / every
            contact = mass * (s.stones.body.v - v0) / (every * params.dt) - fluid - mass * g
            wu, lf = water_profiles(s, in_section)
            return s, (s.t, s.stones.body.x, s.stones.body.v, fluid, contact, collision_forces(config, params, s),
                       wu, lf)

        return jax.lax.scan(interval, state, None, length=n_records)

    return jax.jit(run)


def join(records) -> dict:
    """One record from consecutive ``sample`` records (of one run)."""
    records = list(records)
    if not records:
        raise ValueError("join: no records")
    out = dict(records[0])
    for k in SERIES:
        out[k] = np.concatenate([r[k] for r in records])
    return out


SIZE_CLASSES = ((0.03, 0.06), (0.06, 0.09), (0.09, 0.12))   # the paper's Figure 15 [m]


def profiles(rec: dict, *, bed_top: float, dz: float | None = None, top: float | None = None, start: int = 0,
             classes=SIZE_CLASSES, rho_w: float = 1000.0) -> dict:
    """The paper's vertical profiles from a ``sample`` record, averaged over its section and
    the records from ``start`` on; heights zeta from ``bed_top`` [m], bins ``dz`` [m] (default
    the cell) up to ``top`` (default the grid's top). Stones count in the bin of their centre.

    Returns a dict of (nbins,) arrays: zeta [m] (bin centres); stone_u (mean stone velocity
    along x, NaN where no stone came) and water_u [m/s] (Figure 14); existence (C, nbins),
    per size class of ``classes`` (equal-volume diameter ranges [m]), the probability of
    finding a stone of that class in each bin (each row sums to 1; NaN for a class without
    stones) (Figure 15); volume_density (stone volume per volume, Figure 16); fluid_x,
    fluid_z, contact_x, contact_z, collision_x, collision_z: forces on stones per unit volume
    [N/m^3] (Figures 17, 19); and the stresses integrated from the top down to each bin's
    lower edge [Pa] (Figure 20):
    tau_total (the weight of the mixture along the slope above each level, which the bed
    carries in uniform flow), tau_contact and sigma_contact (minus the contact force density
    integrated from the top: the shear and normal stress the stones pass down by contact),
    tau_collision (the same for the stone-stone part alone), and tau_kinetic, the momentum
    the stones carry across levels by their motion, -sum m u'w' / (records x bin volume) over
    the stones in each bin (u', w' about the bin's mean stone velocity; the kinetic stress of a
    granular flow, rho_s c <u'w'>: in a steady run it closes each bin's budget, the net force
    on the stones above a level integrated from the top); plus counts (stone samples per bin)
    and the record window (t0, t1)."""
    t = rec["t"][start:]
    if t.size < 1:
        raise ValueError(f"profiles: start = {start}: the record has {rec['t'].size} entries")
    x, v = rec["x"][start:], rec["v"][start:]
    act = rec["active"]
    x0, x1 = rec["section"]
    zg = rec["z"]
    dz = float(dz or (zg[1] - zg[0]))
    top = float(top if top is not None else zg[-1] + 0.5 * (zg[1] - zg[0]))
    edges = bed_top + np.arange(0.0, top - bed_top + 0.5 * dz, dz)
    nb_ = edges.size - 1
    if nb_ < 1:
        raise ValueError(f"profiles: dz = {dz!r} m leaves no bin between bed_top = {bed_top} and top = {top} m")
    xm = np.mod(x[..., 0], rec["length"])
    sel = act[None, :] & (xm >= x0) & (xm < x1)
    b = np.digitize(x[..., 2], edges) - 1
    sel &= (b >= 0) & (b < nb_)
    n_rec = t.size
    bin_vol = (x1 - x0) * rec["width"] * dz
    counts = np.bincount(b[sel], minlength=nb_)[:nb_].astype(float)

    def per_bin(values):                      # sum over stones and records, per bin
        return np.bincount(b[sel], weights=values[sel], minlength=nb_)[:nb_]

    with np.errstate(invalid="ignore", divide="ignore"):
        stone_u = per_bin(v[..., 0]) / counts
        stone_w = per_bin(v[..., 2]) / counts
    vol = np.broadcast_to(rec["volume"][None, :], sel.shape)
    out = {"zeta": 0.5 * (edges[:-1] + edges[1:]) - bed_top, "counts": counts, "stone_u": stone_u,
           "volume_density": per_bin(vol) / (n_rec * bin_vol), "window": (float(t[0]), float(t[-1]))}
    for name in ("fluid", "contact", "collision"):
        f = rec[name][start:]
        for a, ax in ((0, "x"), (2, "z")):
            out[f"{name}_{ax}"] = per_bin(f[..., a]) / (n_rec * bin_vol)
    # the water: cell profiles averaged over the window, onto the bins
    wb = np.digitize(zg, edges) - 1
    ok = (wb >= 0) & (wb < nb_)
    wu = np.mean(rec["water_u"][start:], axis=0)
    lf = np.mean(rec["liquid"][start:], axis=0)
    n_w = np.bincount(wb[ok], minlength=nb_)[:nb_]
    with np.errstate(invalid="ignore", divide="ignore"):
        out["water_u"] = np.bincount(wb[ok], weights=(wu * lf)[ok], minlength=nb_)[:nb_] / np.bincount(
            wb[ok], weights=lf[ok], minlength=nb_)[:nb_]
    liquid = np.bincount(wb[ok], weights=lf[ok], minlength=nb_)[:nb_] / np.maximum(n_w, 1)
    # existence probability per size class
    d = np.broadcast_to(rec["diameter"][None, :], sel.shape)
    ex = []
    for lo, hi in classes:
        c = sel & (d >= lo) & (d < hi)
        h = np.bincount(b[c], minlength=nb_)[:nb_].astype(float)
        ex.append(h / h.sum() if h.sum() > 0 else np.full(nb_, np.nan))
    out["existence"] = np.stack(ex)
    out["classes"] = tuple(classes)
    # stresses integrated from the top: tau(z) = int_z^top f dz'
    from_top = lambda f: np.cumsum((f * dz)[::-1])[::-1]
    g = rec["gravity"]
    c = out["volume_density"]
    rho_s = np.sum(rec["mass"][act]) / np.sum(rec["volume"][act])
    rho_mix = rho_w * np.clip(liquid - c, 0.0, None) + rho_s * c
    out["tau_total"] = from_top(rho_mix * g[0])
    out["tau_contact"] = -from_top(out["contact_x"])
    out["sigma_contact"] = -from_top(out["contact_z"])
    out["tau_collision"] = -from_top(out["collision_x"])
    m = np.broadcast_to(rec["mass"][None, :], sel.shape)
    bb = np.clip(b, 0, nb_ - 1)
    u_f, w_f = v[..., 0] - np.nan_to_num(stone_u)[bb], v[..., 2] - np.nan_to_num(stone_w)[bb]
    out["tau_kinetic"] = -per_bin(m * u_f * w_f) / (n_rec * bin_vol)
    return out


def force_balance(rec: dict, start: int = 0) -> dict:
    """The forces on all stones in play, summed and averaged over the records from ``start``
    on [N]: fluid (3,), contact (3,), weight (3,) (M g summed), and ``residual`` = |fluid +
    contact + weight| / |weight|, which is the stones' mean acceleration over their weight:
    near zero in a statistically steady run."""
    act = rec["active"]
    fluid = np.mean(np.sum(rec["fluid"][start:][:, act], axis=1), axis=0)
    contact = np.mean(np.sum(rec["contact"][start:][:, act], axis=1), axis=0)
    weight = np.sum(rec["mass"][act]) * rec["gravity"]
    res = float(np.linalg.norm(fluid + contact + weight) / np.linalg.norm(weight))
    return {"fluid": fluid, "contact": contact, "weight": weight, "residual": res}


def stress_shares(prof: dict, height: float = 0.06) -> dict:
    """The shares of the mixture's shear stress near the bed, from ``profiles``: for each of
    tau_contact (all the contacts: bed, walls and stones), tau_collision (the stone-stone part)
    and tau_kinetic (the stones' motion), the mean over the bins whose centre lies below
    ``height`` [m] over the bed top of its ratio to tau_total. The paper's Figure 20 reads
    about 70 % for contacts plus exchange near the bed. Returns the three shares (fractions)
    and ``bins``, the number of bins averaged."""
    near = (prof["zeta"] < height) & (prof["tau_total"] > 0)
    if not np.any(near):
        raise ValueError(f"stress_shares: height = {height!r} m holds no bin centre (the lowest at "
                         f"{float(prof['zeta'][0]):.4g} m over the bed top)")
    out = {name: float(np.mean(prof[f"tau_{name}"][near] / prof["tau_total"][near]))
           for name in ("contact", "collision", "kinetic")}
    out["bins"] = int(np.sum(near))
    return out


def _stone_flux(rec: dict) -> np.ndarray:
    """(R,) the stones' volume transport per unit width at each record [m^2/s]: sum V u over
    the stones in play over the reach's bed area L W, which in a periodic reach is the mean
    over its length of the flux through a section."""
    act = rec["active"]
    return np.sum(rec["volume"][act] * rec["v"][:, act, 0], axis=1) / (rec["length"] * rec["width"])


def stone_u_by_window(rec: dict, window: float = 0.5) -> dict:
    """The mean velocity along x of the stones in play, window by window over the whole
    record: windows [k w, (k + 1) w) of ``window`` = w [s] on the record's clock (which counts
    from the stones' release), each averaging the records whose time falls in it, from the
    window of the first record to that of the last (a window without records is NaN). It says
    whether the stones are still gathering speed or slowing, which one mean over the
    statistics window hides. Returns t0 (the windows' starts [s]), stone_u [m/s], q_s (the
    stones' volume transport per unit width in the same windows, as ``transport`` [m^2/s])
    and records (the count in each)."""
    if not (isinstance(window, (int, float)) and not isinstance(window, bool) and np.isfinite(window) and window > 0):
        raise ValueError(f"stone_u_by_window: window = {window!r}: must be a finite number > 0 [s]")
    k = np.floor(rec["t"] / window + 1e-9).astype(int)
    first = k.min()
    counts = np.bincount(k - first)
    with np.errstate(invalid="ignore", divide="ignore"):     # NaN where a window has no record
        u, q = (np.bincount(k - first, weights=w) / counts
                for w in (np.mean(rec["v"][:, rec["active"], 0], axis=1), _stone_flux(rec)))
    return {"t0": (first + np.arange(counts.size)) * window, "stone_u": u, "q_s": q, "records": counts}


# Bed-load transport laws q* = a (theta - theta_c)^1.5 for a bed of the grains themselves:
# Meyer-Peter & Mueller (1948) and its correction by Wong & Parker (2006).
BEDLOAD_LAWS = {"wong_parker": (3.97, 0.0495), "meyer_peter_mueller": (8.0, 0.047)}


def transport(rec: dict, *, bed_top: float, start: int = 0, rho_w: float = 1000.0) -> dict:
    """The stones' bed-load transport over the records from ``start`` on, beside the
    transport laws of gravel-bed rivers (``BEDLOAD_LAWS``, a plausibility check: those laws
    hold for a mobile bed of the grains themselves in equilibrium, where the paper's stones
    roll over a fixed bed of smaller spheres). Returns:

    - q_s: the stones' volume transport per unit width [m^2/s] (sum V u over the stones in
      play / (L W), the mean of the records) and q_star = q_s / ((s - 1) g D^3)^(1/2);
    - depth: the flow depth over ``bed_top`` [m], the liquid (water and stones) over the
      section, the mean of the records; u_star = (g_x depth)^(1/2), the shear velocity of
      uniform flow down the slope (g_x the gravity's component along the bed) [m/s];
    - d50: the stones' mass-median equal-volume diameter [m], s: their density over
      ``rho_w``, theta = u_star^2 / ((s - 1) g d50) (the Shields number, g = |gravity|);
    - capacity: for each law, q_star and q_s [m^2/s] at that theta (zero below theta_c);
    - u_s_over_u_star: the stones' mean velocity along x over u_star (rolling bed-load
      grains move at 2.5 to 12.5, Julien & Bounvilay 2013)."""
    t = rec["t"][start:]
    if t.size < 1:
        raise ValueError(f"transport: start = {start}: the record has {rec['t'].size} entries")
    act = rec["active"]
    if not np.any(act):
        raise ValueError("transport: the record has no stone in play (active is all False)")
    z = rec["z"]
    dz = float(z[1] - z[0])
    if not (z[0] - 0.5 * dz <= bed_top < z[-1] + 0.5 * dz):
        raise ValueError(f"transport: bed_top = {bed_top!r} m: must lie in the grid's height "
                         f"[{z[0] - 0.5 * dz:.6g}, {z[-1] + 0.5 * dz:.6g}) m")
    rho_s = float(np.sum(rec["mass"][act]) / np.sum(rec["volume"][act]))
    s = rho_s / rho_w
    if not s > 1.0:
        raise ValueError(f"transport: the stones' density {rho_s:.6g} kg/m^3 must exceed rho_w = {rho_w!r}")
    above = np.clip((z + 0.5 * dz - bed_top) / dz, 0.0, 1.0)      # each cell's part over the bed top
    depth = float(np.sum(np.mean(rec["liquid"][start:], axis=0) * above) * dz)
    g = float(np.linalg.norm(rec["gravity"]))
    u_star = float(np.sqrt(max(float(rec["gravity"][0]), 0.0) * depth))
    d, m = rec["diameter"][act], rec["mass"][act]
    order = np.argsort(d)
    d50 = float(d[order][np.searchsorted(np.cumsum(m[order]), 0.5 * np.sum(m))])
    scale = float(np.sqrt((s - 1.0) * g * d50 ** 3))
    theta = u_star ** 2 / ((s - 1.0) * g * d50)
    q_s = float(np.mean(_stone_flux(rec)[start:]))
    capacity = {}
    for name, (a, theta_c) in BEDLOAD_LAWS.items():
        q_star = a * max(theta - theta_c, 0.0) ** 1.5
        capacity[name] = {"q_star": q_star, "q_s": q_star * scale}
    return {"q_s": q_s, "q_star": q_s / scale, "depth": depth, "u_star": u_star, "d50": d50, "s": s,
            "theta": theta, "capacity": capacity,
            "u_s_over_u_star": float(np.mean(rec["v"][start:][:, act, 0])) / u_star if u_star > 0 else float("nan")}


def cloud_summary(rec: dict, prof: dict, *, bed_top: float, start: int = 0, height: float = 0.06,
                  window: float = 0.5) -> dict:
    """One cloud run's numbers to set beside the paper's statements, from its record and the
    ``profiles`` of the same window (and the same ``bed_top`` [m]): the window and the records
    in it, the stones in play, their mean velocity along x over the window (the paper: 2.65
    m/s) and over the whole record in windows of ``window`` [s] with their transport
    (``stone_u_by_window``: is it steady?), the peak stone volume density of the profile and
    the peak's height (the paper: stones at 1-2 %), the shear-stress shares near the bed
    (``stress_shares``, the paper: about 70 %), the force balance (``force_balance``: lists of
    the three components [N], and its residual), and the transport beside the bed-load laws
    (``transport``). As JSON: a window without records is null."""
    act = rec["active"]
    bal = force_balance(rec, start)
    c = prof["volume_density"]
    k = int(np.argmax(c))
    by = stone_u_by_window(rec, window)
    tr = transport(rec, bed_top=bed_top, start=start)
    listed = lambda a: [None if np.isnan(b) else float(b) for b in a]
    return {"window_s": [float(w) for w in prof["window"]], "records": int(rec["t"].size - start),
            "stones": int(np.sum(act)), "mean_stone_u_ms": float(np.mean(rec["v"][start:][:, act, 0])),
            "stone_u_by_window": {"window_s": float(window), "t0_s": [float(a) for a in by["t0"]],
                                  "u_ms": listed(by["stone_u"]), "q_s_m2s": listed(by["q_s"]),
                                  "records": [int(n) for n in by["records"]]},
            "volume_density_peak": float(c[k]), "volume_density_peak_zeta_m": float(prof["zeta"][k]),
            "stress_shares": {"height_m": float(height), **stress_shares(prof, height)},
            "force_balance": {name: [float(a) for a in bal[name]] for name in ("fluid", "contact", "weight")}
            | {"residual": bal["residual"]},
            "transport": {"q_s_m2s": tr["q_s"], "q_star": tr["q_star"], "depth_m": tr["depth"],
                          "u_star_ms": tr["u_star"], "d50_m": tr["d50"], "theta": tr["theta"],
                          "u_s_over_u_star": tr["u_s_over_u_star"],
                          "capacity_m2s": {name: law["q_s"] for name, law in tr["capacity"].items()}}}


# ----------------------------------------------------------------------------------------
# The fed channel: the passage of the fed stones down the channel
# ----------------------------------------------------------------------------------------

def passage(t, x, fed_at, retired_at, diameter, *, window: float, classes=SIZE_CLASSES, sections=(),
            width: float | None = None) -> dict:
    """How the fed stones pass down the channel, window by window, from a fed run's record:
    t (N,) record times [s], x (N, B, 3) every stone's centre at each [m] (``stonejax run``'s
    ``trajectory.csv``), and per stone fed_at, retired_at [s] (NaN while not yet) and its
    equal-volume diameter [m] (``feed.csv``). The windows are consecutive, of ``window`` [s],
    from t[0], their ends on record times, the last (shorter where the record's span is not a
    whole number of windows) at the record's end.

    A stone is in play at a record time when it was fed at or before it and not retired by
    then. Its velocity over a window is its displacement along x over the window's duration,
    counted for the stones in play at both ends (so the stones fed or retired within a window
    do not count in it). Returns a dict of (K,) arrays: t0, t1 (the window's ends), fed and
    retired (stones by t1), in_play (at t1), mean_x and front_x [m] (the mean and the largest
    x of those in play at t1, NaN where none), moving (the stones counted in the velocity),
    mean_u and median_u [m/s] (NaN where none), and class_u (C, K), the mean velocity per
    size class of ``classes`` (equal-volume diameter ranges [m]).

    With ``sections`` (x positions [m]) and the channel's ``width`` [m], the transport per
    unit width [m^2/s]: fed_q_s (K,), the volume fed in each window (the first holding those
    fed at t[0]) over its duration and the width, and through (S, K), the net volume that
    passed each section in it, likewise. A stone has passed a section when it is in play
    downstream of it or retired (it left through the outlet, downstream of every section), so
    a section at the outlet counts the retired stones alone; the volume of a stone is that of
    its equal-volume diameter."""
    t = np.asarray(t, float)
    x = np.asarray(x, float)
    fed_at, retired_at = np.asarray(fed_at, float), np.asarray(retired_at, float)
    diameter = np.asarray(diameter, float)
    if t.ndim != 1 or t.size < 2 or np.any(np.diff(t) <= 0):
        raise ValueError(f"passage: t: must be increasing record times, at least two (got shape {t.shape})")
    if x.shape != (t.size, fed_at.size, 3) or retired_at.shape != fed_at.shape or diameter.shape != fed_at.shape:
        raise ValueError(f"passage: x {x.shape}, fed_at {fed_at.shape}, retired_at {retired_at.shape}, diameter "
                         f"{diameter.shape}: must be (N, B, 3) for N = {t.size} record times and (B,) each")
    if not (np.isfinite(window) and window > 0):
        raise ValueError(f"passage: window = {window!r}: must be > 0 [s]")
    sections = np.atleast_1d(np.asarray(sections, float))
    if sections.size and not (isinstance(width, (int, float)) and not isinstance(width, bool) and width > 0):
        raise ValueError(f"passage: width = {width!r}: must be the channel's width > 0 [m] with sections")
    tol = 1e-9 * max(1.0, float(np.abs(t).max()))
    goals = t[0] + window * np.arange(1, int(np.floor((t[-1] - t[0]) / window + 1e-9)) + 1)
    ends = np.unique(np.concatenate([[0], np.searchsorted(t, goals - tol), [t.size - 1]]))

    def in_play(i):
        return (fed_at <= t[i] + tol) & ~(retired_at <= t[i] + tol)

    rows = {k: [] for k in ("t0", "t1", "fed", "retired", "in_play", "mean_x", "front_x", "moving", "mean_u",
                            "median_u")}
    class_u = []
    for i0, i1 in zip(ends[:-1], ends[1:]):
        now, both = in_play(i1), in_play(i0) & in_play(i1)
        u = (x[i1, both, 0] - x[i0, both, 0]) / (t[i1] - t[i0])
        d = diameter[both]
        rows["t0"].append(t[i0])
        rows["t1"].append(t[i1])
        rows["fed"].append(int(np.sum(fed_at <= t[i1] + tol)))
        rows["retired"].append(int(np.sum(retired_at <= t[i1] + tol)))
        rows["in_play"].append(int(now.sum()))
        rows["mean_x"].append(float(np.mean(x[i1, now, 0])) if now.any() else np.nan)
        rows["front_x"].append(float(np.max(x[i1, now, 0])) if now.any() else np.nan)
        rows["moving"].append(int(u.size))
        rows["mean_u"].append(float(np.mean(u)) if u.size else np.nan)
        rows["median_u"].append(float(np.median(u)) if u.size else np.nan)
        class_u.append([float(np.mean(u[(d >= lo) & (d < hi)])) if np.any((d >= lo) & (d < hi)) else np.nan
                        for lo, hi in classes])
    out = {k: np.asarray(v) for k, v in rows.items()}
    out["class_u"] = np.asarray(class_u, float).T.reshape(len(classes), -1)
    out["classes"] = tuple(classes)
    if sections.size:
        volume = np.pi / 6 * diameter ** 3
        fed_vol = np.array([np.sum(volume[fed_at <= t[i] + tol]) for i in ends])
        fed_vol[0] = np.sum(volume[fed_at < t[0] - tol])    # those fed at the first record count in its window

        def passed(i):                                 # (S,) the volume past each section at t[i]
            gone = retired_at <= t[i] + tol
            past = in_play(i)[None, :] & (x[i, :, 0][None, :] >= sections[:, None])
            return np.sum(volume * (past | gone[None, :]), axis=1)

        vol = np.stack([passed(i) for i in ends], axis=1)
        span = np.diff(t[ends]) * width
        out["fed_q_s"] = np.diff(fed_vol) / span
        out["through"] = np.diff(vol, axis=1) / span
        out["sections"] = tuple(float(a) for a in sections)
    return out
