"""Neighbour lists of the DEM: forces equal an all-pairs sum, overflow detected and
recovered with identical results, tangential springs carried across rebuilds, the bed's
cell table built once."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stonejax import errors
from stonejax.stones import contact as ct
from stonejax.stones import dem, neighbors, rigid, shapes
from stonejax.stones.bed import rough_bed


def _random_clumps(n, diameter=0.05, box=0.4, seed=0):
    lib = shapes.library(diameter)
    names = sorted(lib)
    rng = np.random.default_rng(seed)
    clumps = shapes.pad_shapes([lib[names[i % len(names)]] for i in range(n)])
    x = rng.uniform(0.05, box - 0.05, size=(n, 3))
    q = rng.normal(size=(n, 4))
    body = rigid.init_body(x, v=rng.normal(size=(n, 3)), q=q, omega=rng.normal(size=(n, 3)) * 10)
    return clumps, body


def _config(clumps, n, box=0.4, k=24, cells=16, **kw):
    r_max = float(jnp.max(clumps.radii))
    return dem.DEMConfig(n_stones=n, capacity=clumps.capacity, lo=(0, 0, 0), hi=(box, box, box),
                         cell=2 * r_max + 0.004, skin=0.004, max_neighbors=k, cell_capacity=cells, **kw)


def _all_pairs(law, mat, sp, period=(None, None, None)):
    """Brute-force sum over every pair of spheres of different stones (no list), each pair at
    its nearest image along the axes of ``period``."""
    n = sp.x.shape[0]

    def row(i):
        d = neighbors.minimum_image(sp.x - sp.x[i], period)
        d2 = jnp.sum(d * d, -1)
        good = sp.valid & sp.valid[i] & (sp.stone != sp.stone[i]) & (d2 > 0)
        dist = jnp.sqrt(jnp.where(good, d2, 1.0))
        nrm = d / dist[:, None]
        delta = sp.r[i] + sp.r - dist
        a_i, a_j = sp.r[i] - 0.5 * delta, sp.r - 0.5 * delta
        vi = sp.v[i] + jnp.cross(sp.w[i], a_i[:, None] * nrm)
        vj = sp.v + jnp.cross(sp.w, -a_j[:, None] * nrm)
        f, _ = ct.pair_force(law, mat, delta, nrm, vi - vj, jnp.zeros((n, 3)), sp.r[i] * sp.r / (sp.r[i] + sp.r),
                             sp.m[i] * sp.m / (sp.m[i] + sp.m), 0.0, good & (delta > 0))
        return jnp.sum(f, 0), jnp.sum(jnp.cross(a_i[:, None] * nrm, f), 0)

    return jax.lax.map(row, jnp.arange(n))


def test_list_forces_equal_all_pairs_for_500_clumps():
    n = 500
    clumps, body = _random_clumps(n)
    p = dem.DEMParams(contact=ct.contact_params(E=1e7, h=0.3, mu=0.4), clumps=clumps, gravity=jnp.zeros(3))
    cfg = dem.fit_config(_config(clumps, n), p, body)
    st = dem.init_state(cfg, p, body, check_overlap=False)
    sp = dem.spheres_of(body, clumps)
    f, t, _ = jax.jit(dem.sphere_forces, static_argnums=0)(cfg, p, sp, st.nbr, 0.0)
    f_ref, t_ref = jax.jit(_all_pairs, static_argnums=0)(cfg.law, ct.stone_material(p.contact), sp)
    contacts = int(np.sum(np.linalg.norm(np.asarray(f_ref), axis=1) > 0))
    assert contacts > 300                                   # a dense enough scene to mean something
    scale = float(jnp.max(jnp.linalg.norm(f_ref, axis=1)))
    np.testing.assert_allclose(np.asarray(f), np.asarray(f_ref), rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(np.asarray(t), np.asarray(t_ref), rtol=0, atol=1e-12 * scale * 0.05)


@pytest.mark.slow      # 90 s of compiles; the default run keeps the overflow flag (test_cell_table_overflow_flag)
def test_overflow_detected_and_recovered_identically():
    """A gas of 343 spheres whose lists have room for two partners: collisions overflow them,
    the bit is set, the host grows the capacity and reruns the chunk; the result equals,
    bit for bit, the run started with the grown capacity."""
    n, r, box = 343, 0.01, 0.2
    g = (np.arange(7) + 0.5) * box / 7
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    rng = np.random.default_rng(5)
    body = rigid.init_body(x, v=rng.normal(size=(n, 3)))
    clumps = shapes.pad_shapes([shapes.from_spheres([((0, 0, 0), r)])] * n)
    p = dem.DEMParams(contact=ct.contact_params(E=1e6, h=0.2, mu=0.3), clumps=clumps, gravity=jnp.zeros(3))
    small = dem.DEMConfig(n_stones=n, capacity=1, lo=(0, 0, 0), hi=(box, box, box), cell=0.025, skin=0.004,
                          walls=dem.box_walls((0, 0, 0), (box, box, box), top=True), max_neighbors=2,
                          cell_capacity=4, n_sub=20)
    st = dem.init_state(small, p, body)
    dt = small.n_sub * 0.05 * float(st.dt_crit)
    raw = dem._chunk(small, st, p, jnp.asarray(dt), 40)
    assert int(raw.errors) & errors.NEIGHBOR_OVERFLOW
    cfg, s = dem.run(small, st, p, dt, 40, chunk=40)
    assert cfg.max_neighbors > small.max_neighbors
    assert int(s.errors) == 0
    st_big = dem.init_state(cfg, p, body)
    s_big = dem._chunk(cfg, st_big, p, jnp.asarray(dt), 40)
    for a, b in zip(jax.tree_util.tree_leaves(s.body), jax.tree_util.tree_leaves(s_big.body)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_springs_survive_rebuilds():
    """A sliding, rolling stone on a bed: the run that rebuilds its lists every few substeps
    (small skin) equals the one that never needs to (large skin) to round-off, and a rebuild
    carries each spring to its partner's new slot."""
    bed = rough_bed(0.6, 0.3, radius=(0.01, 0.014), top_range=0.005, z_top=0.0, seed=4)
    lib = shapes.library(0.06)
    clumps = shapes.pad_shapes([lib["blade"]])
    body = rigid.init_body(np.array([[0.1, 0.15, 0.045]]), v=np.array([[1.0, 0.2, -0.3]]),
                           omega=np.array([[0.0, 5.0, 0.0]]))
    out = {}
    for skin in (0.0005, 0.03):
        r_max = float(max(jnp.max(clumps.radii), bed.radii.max()))
        cfg = dem.DEMConfig(n_stones=1, capacity=clumps.capacity, lo=(0, 0, -0.05), hi=(0.6, 0.3, 0.2),
                            cell=2 * r_max + skin, skin=skin, bed_neighbors=24, cell_capacity=8, n_sub=40)
        table = neighbors.bed_table(cfg.grid, *bed.as_jax())
        p = dem.DEMParams(contact=ct.contact_params(E=1e7, h=0.3, mu=0.4), clumps=clumps,
                          gravity=jnp.asarray([0.0, 0.0, -9.81]), bed=table)
        st = dem.init_state(cfg, p, body)
        dt = cfg.n_sub * 0.05 * float(st.dt_crit)
        s = dem._chunk(cfg, st, p, jnp.asarray(dt), 50)
        assert int(s.errors) == 0
        out[skin] = s
    few, many = out[0.03], out[0.0005]
    assert int(many.nbr.builds) > 10 * int(few.nbr.builds)
    assert float(jnp.max(jnp.linalg.norm(few.nbr.bed_xi, axis=0))) > 0      # springs were stretched
    np.testing.assert_allclose(np.asarray(many.body.x), np.asarray(few.body.x), rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.asarray(many.body.v), np.asarray(few.body.v), rtol=0, atol=1e-8)


def test_carry_history_matches_partner_ids():
    old_idx = jnp.asarray([[3, 5, 9, 9], [0, 9, 9, 9]])
    old_xi = jnp.arange(24.0).reshape(3, 2, 4)
    new_idx = jnp.asarray([[5, 7, 3, 9], [9, 9, 9, 9]])
    xi = np.asarray(neighbors.carry_history(new_idx, old_idx, old_xi, 9))
    np.testing.assert_array_equal(xi[:, 0, 0], old_xi[:, 0, 1])
    np.testing.assert_array_equal(xi[:, 0, 1], 0.0)
    np.testing.assert_array_equal(xi[:, 0, 2], old_xi[:, 0, 0])
    np.testing.assert_array_equal(xi[:, 1], 0.0)


def test_bed_table_built_once_not_per_step():
    """The bed's cell table is data set up on the host; the compiled substep never sorts it."""
    bed = rough_bed(0.3, 0.3, radius=0.01, seed=1)
    clumps = shapes.pad_shapes([shapes.library(0.04)["compact"]])
    cfg = dem.DEMConfig(n_stones=1, capacity=clumps.capacity, lo=(0, 0, -0.05), hi=(0.3, 0.3, 0.2), cell=0.05,
                        skin=0.004, bed_neighbors=16, n_sub=1)
    table = neighbors.bed_table(cfg.grid, *bed.as_jax())
    p = dem.DEMParams(contact=ct.contact_params(E=1e7), clumps=clumps, gravity=jnp.zeros(3), bed=table)
    st = dem.init_state(cfg, p, rigid.init_body(np.array([[0.15, 0.15, 0.05]])))
    def sorts_of(cfg, p, st):
        sorts = []

        def walk(jp):
            for eqn in jp.eqns:
                if eqn.primitive.name == "sort":
                    sorts.append(eqn.invars[0].aval.shape)
                for sub in jax.core.subjaxprs(eqn) if hasattr(jax.core, "subjaxprs") else ():
                    walk(sub)
                for v in eqn.params.values():
                    for j in (v if isinstance(v, (tuple, list)) else (v,)):
                        if hasattr(j, "jaxpr") and hasattr(j.jaxpr, "eqns"):
                            walk(j.jaxpr)
                        elif hasattr(j, "eqns"):
                            walk(j)

        walk(jax.make_jaxpr(dem.make_dem_step(cfg))(st, p, 1e-5).jaxpr)
        return sorts

    # one stone: no pairs, and the bed's partners are compacted without a sort
    assert sorts_of(cfg, p, st) == []
    # two stones: the one sort is the cell table of the moving spheres; nothing sorts the bed
    cfg2 = dataclasses.replace(cfg, n_stones=2, cell_capacity=24)
    assert cfg2.pairs and not cfg.pairs
    p2 = dataclasses.replace(p, clumps=shapes.pad_shapes([shapes.library(0.04)["compact"]] * 2))
    st2 = dem.init_state(cfg2, p2, rigid.init_body(np.array([[0.1, 0.15, 0.05], [0.2, 0.15, 0.05]])))
    assert sorts_of(cfg2, p2, st2) == [(cfg2.n_spheres,)]
    assert bed.n_spheres != cfg2.n_spheres


def test_cell_table_overflow_flag():
    grid = neighbors.cell_grid((0, 0, 0), (1, 1, 1), 0.5)
    x = jnp.asarray([[0.1, 0.1, 0.1]] * 3 + [[0.9, 0.9, 0.9]])
    table, over = neighbors.cell_table(grid, x, jnp.ones(4, bool), 2)
    assert bool(over)
    table, over = neighbors.cell_table(grid, x, jnp.ones(4, bool), 3)
    assert not bool(over)
    assert sorted(np.asarray(table[0]).tolist()) == [0, 1, 2]


def _periodic_case(seed=3, n=120, box=0.4):
    """Clumps in a box periodic along x and y (bounded, wall-free along z), dense enough that
    many contacts straddle the seams."""
    clumps, body = _random_clumps(n, box=box, seed=seed)
    x = np.asarray(body.x).copy()
    x[:, :2] = np.random.default_rng(seed + 1).uniform(0.0, box, size=(n, 2))   # across the seams too
    body = dataclasses.replace(body, x=jnp.asarray(x))
    cfg = _config(clumps, n, box=box, periodic=(True, True, False))
    p = dem.DEMParams(contact=ct.contact_params(E=1e7, h=0.3, mu=0.4), clumps=clumps, gravity=jnp.zeros(3))
    return dem.fit_config(cfg, p, body), p, body


def _forces(cfg, p, body):
    st = dem.init_state(cfg, p, body, check_overlap=False)
    return dem._stone_forces_jit(cfg, p, body, st.nbr, 0.0)[:2]


def test_periodic_forces_equal_minimum_image_all_pairs():
    """Across the seams of a periodic box, the listed contact forces equal the brute-force
    sum over every pair at its nearest image, and some of them act only through a seam."""
    cfg, p, body = _periodic_case()
    box = cfg.hi[0]
    sp = dem.spheres_of(body, p.clumps)
    f_ref, _ = jax.jit(_all_pairs, static_argnums=(0, 3))(cfg.law, ct.stone_material(p.contact), sp, (box, box, None))
    st = dem.init_state(cfg, p, body, check_overlap=False)
    f, _, _ = jax.jit(dem.sphere_forces, static_argnums=0)(cfg, p, sp, st.nbr, 0.0)
    scale = float(jnp.max(jnp.linalg.norm(f_ref, axis=1)))
    np.testing.assert_allclose(np.asarray(f), np.asarray(f_ref), rtol=0, atol=1e-12 * scale)
    # the same sum without images misses forces: the seams carry contacts
    plain = _config(p.clumps, cfg.n_stones, box=box)
    f_plain, _ = _forces(dem.fit_config(plain, p, body), p, body)
    f_per, _ = _forces(cfg, p, body)
    assert float(jnp.max(jnp.abs(f_plain - f_per))) > 0.01 * scale


def test_periodic_forces_do_not_see_which_image_a_stone_is_in():
    """Moving stones by whole periods (positions are never wrapped) changes no force or
    torque beyond round-off."""
    cfg, p, body = _periodic_case()
    box = cfg.hi[0]
    f0, t0 = _forces(cfg, p, body)
    k = np.random.default_rng(9).integers(-3, 4, size=(cfg.n_stones, 2))
    shifted = np.asarray(body.x).copy()
    shifted[:, :2] += k * box
    f1, t1 = _forces(cfg, p, dataclasses.replace(body, x=jnp.asarray(shifted)))
    scale = float(jnp.max(jnp.abs(f0)))
    assert scale > 0
    np.testing.assert_allclose(np.asarray(f1), np.asarray(f0), rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(np.asarray(t1), np.asarray(t0), rtol=0, atol=1e-9 * scale)


def test_periodic_stone_rests_on_the_bed_across_the_seam():
    """A stone lying across the periodic seam of a bed feels the bed spheres on both sides:
    its contact force equals that of the same stone one period further on."""
    L, W = 0.3, 0.2
    bed = rough_bed(L, W, radius=(0.012, 0.018), top_range=0.01, z_top=0.03, seed=1)
    clumps = shapes.pad_shapes([shapes.library(0.04)["compact"]])
    r_max = float(jnp.max(clumps.radii))
    cfg = dem.DEMConfig(n_stones=1, capacity=clumps.capacity, lo=(0, 0, 0), hi=(L, W, 0.2),
                        cell=1.01 * (r_max + 0.018 + 0.002), skin=0.002, max_neighbors=0, bed_neighbors=12,
                        periodic=(True, False, False))
    table = neighbors.bed_table(cfg.grid, jnp.asarray(bed.centres), jnp.asarray(bed.radii))
    p = dem.DEMParams(contact=ct.contact_params(E=1e7, h=0.3, mu=0.4), clumps=clumps, gravity=jnp.zeros(3), bed=table)
    top = float(np.max(np.asarray(bed.centres)[:, 2] + np.asarray(bed.radii)))
    forces = []
    for x in (0.0, L, -2 * L):
        body = rigid.init_body(np.array([[x, 0.1, top + 0.004]]))
        forces.append(np.asarray(_forces(cfg, p, body)[0]))
    assert forces[0][0, 2] > 0                             # the bed pushes it up, through the seam
    for f in forces[1:]:
        np.testing.assert_allclose(f, forces[0], rtol=1e-9, atol=0)


def test_periodic_axis_needs_three_cells_and_a_periodic_fluid():
    import pytest

    from stonejax.config import Config
    with pytest.raises(ValueError, match="periodic axis x.*needs at least 3"):
        dem.DEMConfig(n_stones=1, capacity=1, lo=(0, 0, 0), hi=(0.1, 1, 1), cell=0.05, skin=0.01,
                      periodic=(True, False, False))
    with pytest.raises(ValueError, match=r"DEMConfig.periodic = .*three booleans"):
        dem.DEMConfig(n_stones=1, capacity=1, lo=(0, 0, 0), hi=(1, 1, 1), cell=0.05, skin=0.01, periodic=(1, 0))
    stones = dem.DEMConfig(n_stones=1, capacity=1, lo=(0, 0, 0), hi=(1, 1, 1), cell=0.05, skin=0.01,
                           periodic=(True, False, False))
    wall = ("no_slip", "no_slip")
    with pytest.raises(ValueError, match=r"DEMConfig.periodic\[0\] = True but Config.boundaries\[0\]"):
        Config(shape=(10, 10, 10), boundaries=(wall, wall, wall), stones=stones)


def test_row_compaction_keeps_the_first_accepted_candidates_in_order():
    """The compaction by running count and binary search picks what a stable sort of the
    rejected-first flags picks: the first k accepted ids of each row, in order, sentinel
    padded, and flags rows with more than k."""
    rng = np.random.default_rng(5)
    n, block, k, sentinel = 300, 7, 5, 10_000
    cand = jnp.asarray(rng.integers(0, 1000, (n, 27 * block)), jnp.int32)
    density = rng.uniform(0.0, 0.06, (n, 1))              # 0 to about 11 accepted per row
    ok = jnp.asarray(rng.uniform(size=(n, 27 * block)) < density)
    idx, over = neighbors._compact(cand, ok, k, sentinel)
    ref = []
    for c, o in zip(np.asarray(cand), np.asarray(ok)):
        got = c[o][:k].tolist()
        ref.append(got + [sentinel] * (k - len(got)))
    np.testing.assert_array_equal(np.asarray(idx), np.asarray(ref))
    assert bool(over) == bool((np.asarray(ok).sum(axis=1) > k).any())
    counts = neighbors._running_count(ok, block)
    np.testing.assert_array_equal(np.asarray(counts), np.cumsum(np.asarray(ok), axis=1))


def test_a_stone_overlapping_the_bed_at_the_start_is_refused():
    """init_state names the bed sphere of the largest overlap and its depth, from the bed list."""
    bed = rough_bed(0.3, 0.3, radius=0.01, seed=1)
    clumps = shapes.pad_shapes([shapes.library(0.04)["sphere"]])
    cfg = dem.DEMConfig(n_stones=1, capacity=clumps.capacity, lo=(0, 0, -0.05), hi=(0.3, 0.3, 0.2), cell=0.05,
                        skin=0.004, bed_neighbors=16, n_sub=1)
    p = dem.DEMParams(contact=ct.contact_params(E=1e7), clumps=clumps, gravity=jnp.zeros(3),
                      bed=neighbors.bed_table(cfg.grid, *bed.as_jax()))
    k = int(np.argmin(np.linalg.norm(bed.centres[:, :2] - 0.15, axis=1)))        # the bed sphere under the middle
    x = bed.centres[k] + np.array([0.0, 0.0, bed.radii[k] + 0.02 - 0.002])       # 2 mm into it
    ov = bed.radii + 0.02 - np.linalg.norm(bed.centres - x, axis=1)
    j = int(np.argmax(ov))
    assert ov[j] >= 0.002
    with pytest.raises(ValueError, match=rf"stone 0 overlaps bed sphere {j} at the start by {ov[j]:.4g} m"):
        dem.init_state(cfg, p, rigid.init_body(x[None]))
    dem.init_state(cfg, p, rigid.init_body((x + [0, 0, ov[j] + 1e-6])[None]))    # raised clear: accepted
