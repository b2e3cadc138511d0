"""The grid in slabs along x over several devices (``stonejax.sharding``): the sharded step
equals the single device's, the slabs survive the rollout without a new compile, and the
command line's ``--devices`` runs a scene to the same trajectory. JAX fixes its device count
when it starts, so these run in a child process with two simulated CPU devices
(``--xla_force_host_platform_device_count=2``)."""
import json
import os
import subprocess
import sys
import textwrap

import pytest

from stonejax import cli
from stonejax.sharding import check_devices


# the children's comparison: the largest difference over the largest value of a list of
# fields (the velocity's three components share one scale: u_y and u_z may be nearly nil)
_REL = """
import jax.numpy as _jnp
def top(xs):
    return max(float(_jnp.max(_jnp.abs(x))) for x in xs)
def rel(x, y):
    return top([p - q for p, q in zip(x, y)]) / top(x)
"""


def _run_child(code, tmp_path):
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
    env["STONEJAX_CACHE_DIR"] = "off"                  # compile afresh: no programs of earlier runs
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    script = tmp_path / "child.py"
    script.write_text(_REL + textwrap.dedent(code))
    done = subprocess.run([sys.executable, str(script)], env=env, cwd=tmp_path, capture_output=True, text=True,
                          timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_the_fed_channel_in_two_slabs_equals_one_device(tmp_path):
    """The fed channel (inflow, outflow, the open top, a stone), float64, 10 steps: every
    field equal to 1e-12 of its scale (round-off); the x faces (33 of them) stay whole on each device, the
    rest in slabs, after the rollout too; a second rollout compiles nothing; 33 cells along
    x are refused for two devices."""
    out = _run_child("""
        import json
        import jax, jax.numpy as jnp
        jax.config.update("jax_enable_x64", True)
        from stonejax import sharding
        from stonejax.rollout import _chunk, rollout
        from stonejax.scenes.channel import channel_reach
        from stonejax.step import make_step
        assert len(jax.devices()) == 2
        r = channel_reach(length=0.64, width=0.2, dx=0.02, open_ends=True, top="open")
        step = make_step(r.config)
        ss, ps = sharding.shard_grid(r.state, r.config, 2), sharding.shard_grid(r.params, r.config, 2)
        a = rollout(step, r.state, r.params, 10, chunk=10)
        b = rollout(step, ss, ps, 10, chunk=10)
        fields = {"u": rel(a.u, b.u), "p": rel([a.p], [b.p]), "f": rel([a.f], [b.f]),
                  "stone": rel([a.stones.body.x], [b.stones.body.x])}
        n = _chunk._cache_size()
        c = rollout(step, b, ps, 7, chunk=7)
        try:
            sharding.check_devices(33, 2)
            refused = ""
        except ValueError as e:
            refused = str(e)
        print(json.dumps({"shape": r.config.shape, "fields": fields, "steps": int(a.step), "errors": [int(a.errors), int(b.errors)],
                          "slabs": [sharding.is_sharded(x) for x in (b.p, b.f, b.u[0], b.u[1], b.u[2], c.p)],
                          "stones_whole": b.stones.body.x.sharding.is_fully_replicated,
                          "new_compiles": _chunk._cache_size() - n, "refused": refused}))
    """, tmp_path)
    print("\n", out)
    assert out["shape"][0] == 32 and out["steps"] == 10 and out["errors"] == [0, 0]
    assert all(v < 1e-12 for v in out["fields"].values()), out["fields"]
    assert out["slabs"] == [True, True, False, True, True, True] and out["stones_whole"]
    assert out["new_compiles"] == 0
    assert "33 cells along x do not divide among 2 devices" in out["refused"] and "[1]" in out["refused"]


def test_stonejax_run_on_two_devices_follows_the_one_device_trajectory(tmp_path):
    """``run_scene(devices=2)``, the one-stone reach in float32 (the CG's sums then taken in
    slabs), 30 steps: no error bit, the stone's trajectory within 1e-5 m of the single
    device's, and run.json records the devices; the two-device run restarted from its
    snapshot at step 10 ends bitwise where it did."""
    out = _run_child("""
        import json, shutil
        import h5py
        import numpy as np
        from stonejax import cli
        kw = dict(overrides=["channel.length=0.64", "channel.width=0.2"], steps=30, every=10, float32=True, progress=False)
        one = cli.run_scene("one_stone", "one", devices=1, **kw)
        two = cli.run_scene("one_stone", "two", devices=2, **kw)
        rows = [np.loadtxt(f"{d}/trajectory.csv", delimiter=",", skiprows=2, ndmin=2) for d in ("one", "two")]
        shutil.copytree("two", "again")
        cli.run_scene("one_stone", "again", devices=2, restart="again/snap_00000010.h5", **kw)
        names = []
        with h5py.File("two/snap_00000030.h5") as a, h5py.File("again/snap_00000030.h5") as b:
            a["state"].visititems(lambda n, d: names.append(n) if isinstance(d, h5py.Dataset) else None)
            bitwise = all(np.array_equal(a["state"][n][()], b["state"][n][()]) for n in names)
        print(json.dumps({"errors": [one["errors"], two["errors"]], "devices": [one["devices"], two["devices"]],
                          "steps": two["steps"], "rows": rows[0].shape[0],
                          "gap": float(np.abs(rows[0][:, 2:5] - rows[1][:, 2:5]).max()),
                          "moved": float(np.abs(rows[0][-1, 2:5] - rows[0][0, 2:5]).max()),
                          "leaves": len(names), "restart_bitwise": bitwise}))
    """, tmp_path)
    print("\n", out)
    assert out["errors"] == [0, 0] and out["devices"] == [1, 2] and out["steps"] == 30
    assert out["rows"] == 4 and out["moved"] > 1e-3 and out["gap"] < 1e-5
    assert out["leaves"] > 10 and out["restart_bitwise"]


def test_devices_are_refused_before_any_compute(tmp_path, capsys):
    out = tmp_path / "run"
    with pytest.raises(ValueError, match=r"^--devices = 2: must be an integer in \[1, 1\]"):
        cli.run_scene("one_stone", out, devices=2, steps=1, progress=False)
    assert not out.exists()
    assert cli.main(["run", "one_stone", "--out", str(out), "--devices", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--devices = 0: must be an integer in [1, 1]" in err[0]
    assert not out.exists()
    with pytest.raises(ValueError, match="devices = 1.5"):
        check_devices(10, 1.5)


@pytest.mark.slow              # two reverse-mode programs of a coupled rollout: about 70 s
def test_the_gradient_through_two_slabs_equals_one_device(tmp_path):
    """d v_z / d rho_s of a stone settling in a walled box (16^3 cells, float64, 10 coupled
    steps, reverse mode through the projection's implicit solve): the two-slab value and
    gradient equal the single device's to 1e-13."""
    out = _run_child("""
        import dataclasses, json
        import jax, jax.numpy as jnp, numpy as np
        jax.config.update("jax_enable_x64", True)
        import stonejax as sj
        from stonejax import coupling, sharding
        from stonejax.state import init_state
        from stonejax.stones import contact as ct, dem, rigid, shapes
        n, dx, dt, rho, g = 16, 0.005, 1e-3, 1000.0, 9.81
        unit = shapes.pad_shapes([shapes.from_spheres([((0.0, 0.0, 0.0), 0.02)])], rho_s=1.0)
        L = n * dx
        dcfg = dem.DEMConfig(n_stones=1, capacity=1, lo=(0, 0, 0), hi=(L, L, L), cell=L / 2, skin=0.002, max_neighbors=0)
        cfg = sj.Config(shape=(n, n, n), boundaries=(("no_slip", "no_slip"),) * 3, stones=dcfg,
                        pressure_solver=sj.MGPCG(rtol=1e-10, max_iter=400),
                        coupling=coupling.Coupling(subcells=2, window=coupling.window_for(unit, dx)))
        z = (np.arange(n) + 0.5) * dx
        dp0 = dem.DEMParams(contact=ct.contact_params(), clumps=unit, gravity=jnp.array([0.0, 0.0, -g]))
        base = sj.make_params(cfg, dx=dx, dt=dt, rho=rho, rho_s=2000.0, stones=dp0)
        ds = dem.init_state(dcfg, dp0, rigid.init_body(np.array([[0.0401, 0.0397, 0.0412]])))
        st0 = init_state(cfg, base, pressure=np.broadcast_to(rho * g * (L - z), (n, n, n)), stones=ds)
        step = sj.make_step(cfg)

        def vz(rho_s, st, base):
            clumps = dataclasses.replace(unit, mass=rho_s * unit.mass, inertia=rho_s * unit.inertia)
            p = dataclasses.replace(base, rho_s=rho_s, stones=dataclasses.replace(dp0, clumps=clumps))
            return sj.scan_steps(step, st, p, 10).stones.body.v[0, 2]

        f = jax.jit(jax.value_and_grad(vz))
        one = f(jnp.asarray(2000.0), st0, base)
        two = f(jnp.asarray(2000.0), sharding.shard_grid(st0, cfg, 2), sharding.shard_grid(base, cfg, 2))
        print(json.dumps({"one": [float(v) for v in one], "two": [float(v) for v in two]}))
    """, tmp_path)
    print("\n", out)
    (v1, g1), (v2, g2) = out["one"], out["two"]
    assert v1 < 0 and g1 != 0
    assert abs(v2 - v1) <= 1e-13 * abs(v1) and abs(g2 - g1) <= 1e-13 * abs(g1)


@pytest.mark.slow              # two spin-ups of a small cloud reach: about a minute
def test_a_spin_up_in_two_slabs_equals_one_device(tmp_path):
    """``channel.spin_up(devices=2)`` of a 0.64 m cloud reach under the log bed law, float64,
    0.03 s of water alone: the water's velocity and pressure equal the single device's to
    1e-12 of their scale (the largest of the velocity's three components: u_y and u_z are
    nearly nil here), and the stones come back at their starting poses."""
    out = _run_child("""
        import json
        import jax, jax.numpy as jnp
        jax.config.update("jax_enable_x64", True)
        from stonejax.scenes.channel import cloud_reach, spin_up
        r = cloud_reach(length=0.64, width=0.2, dx=0.02, bed_law="log")
        a, b = spin_up(r, 0.03), spin_up(r, 0.03, devices=2)
        print(json.dumps({"u": rel(a.state.u, b.state.u), "p": rel([a.state.p], [b.state.p]),
                          "moved": rel(r.state.u, a.state.u),
                          "stones_back": bool(jnp.all(b.state.stones.body.x == r.state.stones.body.x))}))
    """, tmp_path)
    print("\n", out)
    assert out["moved"] > 1e-6 and out["stones_back"]
    assert out["u"] < 1e-12 and out["p"] < 1e-12
