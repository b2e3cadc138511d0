"""The CPU compile flag is added only where XLA knows it and nobody chose otherwise."""
from stonejax.xla_flags import FAST_CPU_COMPILE, OPT_OUT, use_fast_cpu_compile, xla_accepts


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
