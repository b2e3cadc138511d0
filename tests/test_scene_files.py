"""Scene files (TOML): the built-in scenes load into checked Config / Params / State, the
held stone feels its buoyancy, and bad files are refused naming the key."""
import jax
import numpy as np
import pytest

from stonejax.scenes import files
from stonejax.step import make_step


def test_builtin_scenes_are_listed_and_load():
    assert files.builtin() == ["held_stone", "one_stone", "settling_sphere", "shear_sphere", "stone_cloud",
                               "stone_cloud_reach"]
    for name in files.builtin():
        if name.startswith("stone_cloud"):       # GPU-sized; tests/test_cli.py runs them reduced
            assert files.read(name)["channel"]["dx"] == 0.01
            continue
        cfg, params, state, run = files.load(name)
        assert cfg.stones is not None and state.stones is not None
        assert run["steps"] > 0 and float(params.dt) == run["dt"]
    cfg, params, state, run = files.load("shear_sphere")
    wv = np.asarray(params.wall_velocity)
    assert wv[2, 1, 0] == pytest.approx(2.0 * 0.16 / 2) and wv[2, 0, 0] == pytest.approx(-0.16)
    assert float(params.mu_l) == 2.0 and cfg.boundaries[0] == ("periodic", "periodic")


@pytest.mark.parametrize("name", ["held_stone", "settling_sphere", "shear_sphere"])
def test_a_box_scene_loads_the_values_its_file_gives(name):
    """Each value of the file, read apart with tomllib, where the loaded scene holds it: the
    cells, the cell size, the fluid, the time step, and the stone's centre, volume pi D^3 / 6
    (the sub-cell volume: exact for a shaped stone, 0.03 % above for the sphere at n = 96) and
    mass rho_s V."""
    import importlib.resources
    import tomllib
    spec = tomllib.loads(importlib.resources.files("stonejax.scenes").joinpath(f"{name}.toml").read_text())
    cfg, params, state, run = files.load(name)
    grid, fluid, stone = spec["grid"], spec["fluid"], spec["stone"]
    assert cfg.shape == tuple(grid["cells"]) and float(params.dx) == grid["dx"]
    assert float(params.rho_l) == fluid["density"] and float(params.mu_l) == fluid["viscosity"]
    np.testing.assert_array_equal(np.asarray(params.gravity), fluid["gravity"])
    assert float(params.dt) == spec["run"]["dt"] and run["steps"] == spec["run"]["steps"]
    np.testing.assert_array_equal(np.asarray(state.stones.body.x[0]), stone["position"])
    clumps = params.stones.clumps
    V = float(clumps.volume[0])
    assert V == pytest.approx(np.pi / 6 * stone["diameter"] ** 3, rel=4e-4 if stone["shape"] == "sphere" else 1e-12)
    assert float(clumps.mass[0]) == pytest.approx(stone["density"] * V, rel=1e-14)


def test_held_stone_scene_feels_its_buoyancy():
    cfg, params, state, run = files.load("held_stone")
    assert not cfg.move_stones
    step = jax.jit(make_step(cfg))
    for _ in range(run["steps"]):
        state = step(state, params)
    V = float(params.stones.clumps.volume[0])
    F = np.asarray(state.fluid_force[0][0])
    assert F[2] == pytest.approx(1000.0 * 9.81 * V, rel=1e-9)
    assert np.all(np.abs(F[:2]) <= 1e-12 * F[2])


@pytest.mark.parametrize("text, message", [
    ("[grid]\ncells = [8, 8, 8]\ndx = -0.01\n[stone]\ndiameter = 0.01\nposition = [0.04, 0.04, 0.04]\n[run]\ndt = 0.001\n",
     r"\[grid\] dx = -0.01: must be > 0"),
    ("[grid]\ncells = [8, 8, 8]\ndx = 0.01\n[stone]\ndiameter = 0.01\nposition = [0.04, 0.04, 0.04]\nshape = 'cube'\n"
     "[run]\ndt = 0.001\n", r"\[stone\] shape = 'cube': must be a library shape"),
    ("[grid]\ncells = [8, 8, 8]\ndx = 0.01\ncolour = 'red'\n", r"\[grid\] colour: unknown key"),
    ("[grid]\ncells = [8, 8, 8]\ndx = 0.01\n[stone]\nposition = [0.04, 0.04, 0.04]\n[run]\ndt = 0.001\n",
     r"\[stone\] diameter: missing"),
    ("[grid]\ncells = [8, 8, 1]\ndx = 0.01\n", r"\[grid\] cells = \[8, 8, 1\]: must be a list of three integers >= 2"),
    ("[grid\ncells = 3\n", r"not valid TOML"),
])
def test_bad_scene_files_are_refused(tmp_path, text, message):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ValueError, match=message):
        files.load(str(f))


def test_stone_outside_the_box_is_refused(tmp_path):
    f = tmp_path / "out.toml"
    f.write_text("[grid]\ncells = [16, 16, 16]\ndx = 0.005\n[stone]\ndiameter = 0.02\nposition = [0.004, 0.04, 0.04]\n"
                 "[run]\ndt = 0.001\n")
    with pytest.raises(ValueError, match=r"stone 0: reaches x"):
        files.load(str(f))


@pytest.mark.parametrize("overrides, message", [
    (["bed.law='resolved'", "bed.roughness=0.04"], r"\[bed\] roughness = 0.04: must be 0 unless \[bed\] law = 'log'"),
    (["bed.law='smooth'"], r"\[bed\] law = 'smooth': must be one of"),
    (["bed.law='log'", "bed.roughness=-0.01"], r"\[bed\] roughness = -0.01: must be >= 0"),
])
def test_bad_bed_laws_are_refused_before_any_compute(overrides, message):
    with pytest.raises(ValueError, match=message):
        files.read("stone_cloud_reach", overrides)


@pytest.mark.parametrize("scene, law", [("one_stone", "resolved"), ("stone_cloud_reach", "log"),
                                        ("stone_cloud", "resolved")])
def test_every_channel_scene_hands_its_bed_law_to_the_reach(scene, law, monkeypatch):
    from stonejax.scenes import channel

    class Built(Exception):
        pass

    def reach(**kw):
        raise Built(kw)

    monkeypatch.setattr(channel, "channel_reach", reach)
    with pytest.raises(Built) as got:
        files.load(scene, overrides=["bed.law='log'", "bed.roughness=0.03"])
    assert got.value.args[0]["bed_law"] == "log" and got.value.args[0]["bed_roughness"] == 0.03
    with pytest.raises(Built) as got:
        files.load(scene, overrides=["bed.law='resolved'"])
    assert got.value.args[0]["bed_law"] == "resolved" and got.value.args[0]["bed_roughness"] is None
    with pytest.raises(Built) as got:
        files.load(scene)
    assert got.value.args[0]["bed_law"] == law
