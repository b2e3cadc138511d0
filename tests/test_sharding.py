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


def _run_child(code, tmp_path):
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
    env["STONEJAX_CACHE_DIR"] = "off"                  # compile afresh: no programs of earlier runs
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    script = tmp_path / "child.py"
    script.write_text(textwrap.dedent(code))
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
        rel = lambda x, y: float(jnp.max(jnp.abs(x - y)) / jnp.maximum(jnp.max(jnp.abs(x)), 1e-300))
        fields = {"u": max(rel(x, y) for x, y in zip(a.u, b.u)), "p": rel(a.p, b.p), "f": rel(a.f, b.f),
                  "stone": rel(a.stones.body.x, b.stones.body.x)}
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
