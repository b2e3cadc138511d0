"""A pile of 300 stones of the five library shapes dropped on the rough bed (slow): it settles
with no overlap above 1 % of the smallest sphere radius and no sphere through the bed."""
import jax.numpy as jnp
import numpy as np
import pytest

from stonejax.stones import contact as ct
from stonejax.stones import dem, neighbors, rigid, shapes
from stonejax.stones.bed import probe_floor, rough_bed

pytestmark = pytest.mark.slow


def pile(n=300, seconds=2.0, seed=0):
    lib = shapes.library(0.04)
    names = sorted(lib)
    clumps = shapes.pad_shapes([lib[names[i % 5]] for i in range(n)])
    L = 0.6
    bed = rough_bed(L, L, radius=(0.008, 0.012), top_range=0.01, z_top=0.0, seed=seed)
    g = np.arange(0.05, L - 0.04, 0.1)                 # the rods are 0.077 m long
    lattice = np.stack(np.meshgrid(g, g, np.arange(10) * 0.1 + 0.07, indexing="ij"), -1).reshape(-1, 3)[:n]
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    body = rigid.init_body(lattice + rng.uniform(-0.003, 0.003, lattice.shape), q=q)
    lo, hi = (0.0, 0.0, -0.05), (L, L, 1.1)
    r_max = float(max(jnp.max(clumps.radii), bed.radii.max()))
    floor = bed.z_top - bed.top_range - 2 * bed.radius_range[1]
    walls = (dem.Wall((0, 0, 1), floor), dem.Wall((1, 0, 0), 0.0), dem.Wall((-1, 0, 0), -L),
             dem.Wall((0, 1, 0), 0.0), dem.Wall((0, -1, 0), -L))
    cfg = dem.DEMConfig(n_stones=n, capacity=clumps.capacity, lo=lo, hi=hi, cell=2 * r_max + 0.004, skin=0.004,
                        law="hertz", walls=walls, n_sub=100, max_neighbors=16, cell_capacity=24, bed_neighbors=12,
                        impact_speed=4.0)
    table = neighbors.bed_table(cfg.grid, *bed.as_jax())
    p = dem.DEMParams(contact=ct.contact_params(E=5e8, nu=0.3, h=0.5, mu=0.5), clumps=clumps,
                      gravity=jnp.asarray([0.0, 0.0, -9.81]), bed=table)
    cfg = dem.fit_config(cfg, p, body)
    st = dem.init_state(cfg, p, body)
    dt = cfg.n_sub * 0.1 * float(st.dt_crit)
    cfg, s = dem.run(cfg, st, p, dt, int(seconds / dt), chunk=50)
    return cfg, p, bed, s


def test_pile_settles_on_the_bed_without_overlap_or_loss():
    cfg, p, bed, s = pile()
    c = p.clumps
    ke = float(jnp.sum(rigid.kinetic_energy(s.body, c.inertia, c.mass)))
    pe_scale = float(jnp.sum(c.mass)) * 9.81 * 0.04
    assert ke < 1e-3 * pe_scale                                      # at rest
    sp = dem.spheres_of(s.body, c)
    x, r, stone, valid = (np.asarray(a) for a in (sp.x, sp.r, sp.stone, sp.valid))
    x, r, stone = x[valid], r[valid], stone[valid]
    r_min = float(min(r.min(), bed.radii.min()))
    # stone-stone overlaps (all pairs of spheres of different stones)
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    ov = (r[:, None] + r[None] - d)[stone[:, None] != stone[None]]
    # stone-bed overlaps
    db = np.linalg.norm(x[:, None] - bed.centres[None], axis=-1)
    ovb = r[:, None] + bed.radii[None] - db
    print("max overlap / r_min: stones", ov.max() / r_min, "bed", ovb.max() / r_min, "KE", ke)
    assert ov.max() <= 0.01 * r_min
    assert ovb.max() <= 0.01 * r_min
    # nothing through the bed: every sphere rests above the lowest point a probe can reach
    lowest = np.array([probe_floor(bed, ri) for ri in r]) + r
    assert np.all(x[:, 2] >= lowest - 0.01 * r_min)
    assert int(s.errors) == 0
