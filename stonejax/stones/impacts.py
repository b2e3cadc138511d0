"""Reference impacts for the contact laws (13)-(15) and Hertz-Mindlin: one sphere against a
wall at an oblique angle (the experiment of Kharaz, Gorham & Salman 2001, Powder Technol.
120, 281-291), run with the DEM of ``dem`` and reduced to the rebound quantities.

No new equation: a sphere of one piece is a stone of capacity 1, the wall a ``dem.Wall``,
and the rebound is read once the contact has ended.
"""
from __future__ import annotations

import functools
import importlib.resources

import jax
import jax.numpy as jnp
import numpy as np

from . import contact as ct
from . import dem, rigid, shapes

# Kharaz, Gorham & Salman (2001): alumina sphere on a thick glass anvil
KHARAZ = {"diameter": 5e-3, "density": 4000.0, "E": 380e9, "nu": 0.23, "E_wall": 70e9, "nu_wall": 0.25,
          "speed": 3.9, "mu": 0.092, "restitution": 0.98}


def kharaz_data() -> dict:
    """The measured points of Kharaz et al. (2001), copied into the package: quantity ->
    (angles [deg], values) for e_t, rebound_angle_deg and omega_rad_s."""
    text = importlib.resources.files("stonejax").joinpath("data/kharaz2001_oblique_impact.csv").read_text()
    rows = [line.split(",") for line in text.splitlines() if line and not line.startswith("#")][1:]
    out = {}
    for q, a, v in rows:
        out.setdefault(q, ([], []))
        out[q][0].append(float(a))
        out[q][1].append(float(v))
    return {q: (np.asarray(a), np.asarray(v)) for q, (a, v) in out.items()}


@functools.partial(jax.jit, static_argnums=(0, 4))
def _bounce(cfg, p, body, dt, n_steps):
    adv = dem.make_dem_step(cfg)
    st = dem.DEMState(body=body, force=jnp.zeros((1, 3), body.x.dtype), torque=jnp.zeros((1, 3), body.x.dtype),
                      nbr=dem.nb.empty_list(1, 0, 0, 1, 0, body.x.dtype), t=jnp.zeros((), body.x.dtype),
                      step=jnp.zeros((), jnp.int32), errors=jnp.zeros((), jnp.int32), error_step=jnp.int32(-1),
                      dt_crit=dem.critical_time_step(cfg, p))
    st = jax.lax.scan(lambda s, _: (adv(s, p, dt), None), st, None, length=n_steps)[0]
    return st.body, st.errors


def oblique_wall_impact(angles_deg, *, law="hertz", diameter=KHARAZ["diameter"], density=KHARAZ["density"],
                        speed=KHARAZ["speed"], E=KHARAZ["E"], nu=KHARAZ["nu"], E_wall=KHARAZ["E_wall"],
                        nu_wall=KHARAZ["nu_wall"], mu=KHARAZ["mu"], restitution=KHARAZ["restitution"],
                        e_n=None, steps_per_contact=200):
    """A sphere hits the floor z = 0 at ``speed`` [m/s] and the given angles from the wall
    normal [deg], without spin or gravity. Returns a dict of arrays over the angles:
    e_t = |v_t out| / |v_t in| of the centre, e_n = |v_n out| / |v_n in|, rebound_angle_deg
    (from the normal), omega_rad_s (spin after the impact), contact_time_s.

    ``e_n`` (the linear law's force scale [N]) defaults to the peak Hertz force of the
    normal impact, so that both laws share the contact's stiffness."""
    angles = np.atleast_1d(np.asarray(angles_deg, float))
    r = 0.5 * diameter
    sphere = shapes.make_clump(shapes.from_spheres([((0.0, 0.0, 0.0), r)]), rho_s=density)
    clumps = jax.tree_util.tree_map(lambda a: a[None], sphere)
    m = float(sphere.mass)
    e_star = 1.0 / ((1 - nu ** 2) / E + (1 - nu_wall ** 2) / E_wall)
    vn = speed * np.cos(np.radians(angles))
    t_c = float(ct.hertz_contact_time(r, m, e_star, speed))
    if e_n is None:  # peak Hertz force at the normal speed: (4/3) E* sqrt(R) delta_max^(3/2)
        dmax = float(ct.hertz_max_overlap(r, m, e_star, speed))
        e_n = (4.0 / 3.0) * e_star * np.sqrt(r) * dmax ** 1.5
    cfg = dem.DEMConfig(n_stones=1, capacity=1, lo=(-1, -1, -1), hi=(1, 1, 1), cell=1.0, skin=r, law=law,
                        walls=(dem.Wall((0, 0, 1), 0.0),), max_neighbors=0, dt_fraction=1.0, impact_speed=speed)
    p = dem.DEMParams(contact=ct.contact_params(E=E, nu=nu, h=float(ct.h_from_restitution(restitution)), mu=mu,
                                                e_n=e_n, E_wall=E_wall, nu_wall=nu_wall, mu_wall=mu),
                      clumps=clumps, gravity=jnp.zeros(3))
    dt = t_c / steps_per_contact
    rows = {"e_t": [], "e_n": [], "rebound_angle_deg": [], "omega_rad_s": []}
    for a, v_n in zip(angles, vn):
        v_t = speed * np.sin(np.radians(a))
        gap = 0.5 * v_n * dt  # contact begins within the first step
        body = rigid.init_body(np.array([[0.0, 0.0, r + gap]]), v=np.array([[v_t, 0.0, -v_n]]))
        n_steps = int(3 * steps_per_contact) + 2
        out, err = _bounce(cfg, p, body, jnp.asarray(dt), n_steps)
        if int(err):
            raise RuntimeError(f"oblique impact at {a} deg set error bits {int(err)}")
        v = np.asarray(out.v[0])
        w = np.asarray(rigid.quat_rotate(out.q, out.omega)[0])
        rows["e_t"].append(abs(v[0]) / v_t if v_t > 0 else np.nan)
        rows["e_n"].append(v[2] / v_n)
        rows["rebound_angle_deg"].append(np.degrees(np.arctan2(abs(v[0]), v[2])))
        rows["omega_rad_s"].append(abs(w[1]))
    out = {k: np.asarray(v) for k, v in rows.items()}
    out["angle_deg"] = angles
    out["contact_time_s"] = t_c
    return out
