"""The CPU compile flag is added only where XLA knows it and nobody chose otherwise; the
compilation cache hands a second process the program the first compiled."""
import json
import os
import stat
import subprocess
import sys

from stonejax.xla_flags import (CACHE, CACHE_MIN_COMPILE_SECS, FAST_CPU_COMPILE, OPT_OUT, cache_dir, trim_cache,
                                use_compilation_cache, use_fast_cpu_compile, xla_accepts)


def test_a_child_process_accepts_known_flags_and_refuses_an_unknown_one():
    assert not xla_accepts("--xla_no_such_flag_in_any_release=1")
    assert xla_accepts("")


def test_the_flag_is_added_once_where_accepted_and_a_user_choice_is_kept():
    env = {"XLA_FLAGS": "--xla_force_host_platform_device_count=1"}
    on = use_fast_cpu_compile(env)
    assert on == xla_accepts(f"--xla_force_host_platform_device_count=1 {FAST_CPU_COMPILE}")
    assert env["XLA_FLAGS"].split() == ["--xla_force_host_platform_device_count=1"] + [FAST_CPU_COMPILE] * on
    before = env["XLA_FLAGS"]
    assert use_fast_cpu_compile(env) == on and env["XLA_FLAGS"] == before      # a second call adds nothing
    mine = {"XLA_FLAGS": "--xla_cpu_use_fusion_emitters=true"}
    assert not use_fast_cpu_compile(mine) and mine == {"XLA_FLAGS": "--xla_cpu_use_fusion_emitters=true"}
    out = {OPT_OUT: "1"}
    assert not use_fast_cpu_compile(out) and out == {OPT_OUT: "1"}


def test_the_cache_folder_is_per_cpu_private_and_a_user_choice_is_kept(tmp_path):
    assert cache_dir({CACHE: "off"}) is None and cache_dir({CACHE: ""}) is None
    default = cache_dir({"XDG_CACHE_HOME": str(tmp_path)})
    assert default.parent == tmp_path / "stonejax" / "jax" and default.name.startswith("cpu-")
    env = {CACHE: str(tmp_path / "c")}
    path = use_compilation_cache(env)
    assert path == tmp_path / "c" / default.name and path.is_dir()
    assert stat.S_IMODE(path.stat().st_mode) == 0o700
    assert env["JAX_COMPILATION_CACHE_DIR"] == str(path)
    assert float(env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]) == CACHE_MIN_COMPILE_SECS
    own = {CACHE: str(tmp_path / "c"), "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "2"}
    assert use_compilation_cache(own) == path and own["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] == "2"
    mine = {"JAX_COMPILATION_CACHE_DIR": str(tmp_path / "mine")}
    assert use_compilation_cache(mine) == tmp_path / "mine" and mine == {"JAX_COMPILATION_CACHE_DIR": str(tmp_path / "mine")}
    off = {CACHE: "off"}
    assert use_compilation_cache(off) is None and off == {CACHE: "off"}


def test_trimming_removes_the_oldest_entries_down_to_three_quarters(tmp_path):
    for k in range(10):
        f = tmp_path / f"e{k}"
        f.write_bytes(b"x" * 100)
        os.utime(f, (1000 + k, 1000 + k))
    assert trim_cache(tmp_path, max_bytes=2000) == 0 and len(list(tmp_path.iterdir())) == 10
    assert trim_cache(tmp_path, max_bytes=800) == 400                  # 1000 bytes down to <= 600
    assert sorted(f.name for f in tmp_path.iterdir()) == [f"e{k}" for k in range(4, 10)]


_CHILD = """
import json, jax, jax.numpy as jnp
from stonejax.xla_flags import use_compilation_cache
events = []
jax.monitoring.register_event_listener(lambda name, **kw: events.append(name))
use_compilation_cache()                  # after jax is imported, before anything compiles
y = jax.jit(lambda x: jnp.sin(x) * 3.0 + x ** 2)(jnp.arange(7.0))
print(json.dumps({"hit": "/jax/compilation_cache/cache_hits" in events, "y": [float(v) for v in y]}))
"""


def test_a_second_process_reads_the_program_the_first_compiled(tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    env.update({CACHE: str(tmp_path), "JAX_PLATFORMS": "cpu"})
    runs = [json.loads(subprocess.run([sys.executable, "-c", _CHILD], env=env, capture_output=True, text=True,
                                      check=True).stdout) for _ in range(2)]
    assert [r["hit"] for r in runs] == [False, True]
    assert runs[0]["y"] == runs[1]["y"]                                # bitwise the same program
