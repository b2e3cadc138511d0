"""The command line: the one-stone demo's outputs (XDMF naming datasets that exist, the
trajectory and its chart), bitwise restart of a channel run, and bad input refused in one
line before anything is written."""
import importlib
import json
import pathlib
import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest

from stonejax import cli, stats

SHORT = ["channel.length=1.0", "run.t_end=0.04"]       # 31 steps of the one-stone reach


def _datasets_named_by(xdmf):
    root = ET.parse(xdmf).getroot()
    out = []
    for item in root.iter("DataItem"):
        if item.get("Format") == "HDF":
            name, path = item.text.strip().split(":")
            dims = tuple(int(d) for d in item.get("Dimensions").split())
            out.append((xdmf.parent / name, path, dims))
    return out


def test_one_stone_demo_writes_outputs_that_parse(tmp_path):
    out = tmp_path / "demo"
    summary = cli.run_scene("one_stone", out, overrides=SHORT, float32=True, every=10, progress=False)
    assert summary["errors"] == 0 and summary["steps"] == 31
    named = _datasets_named_by(out / "fields.xdmf")
    assert len({n for n, _, _ in named}) == 5            # steps 0, 10, 20, 30 and the last, 31
    for name, path, dims in named:
        with h5py.File(name, "r") as f:
            assert f[path].shape == dims, (name, path)
    rows = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=2, ndmin=2)
    assert rows.shape == (1 + 31 // 10 + 1, 9)            # the start, a record per 10 steps and the last
    assert np.all(np.diff(rows[:, 0]) > 0) and rows[-1, 2] > rows[0, 2]    # carried downstream
    # the files hold the run's state: the last trajectory row is the last snapshot's stone, and
    # the viewer's fields are the State's arrays in (z, y, x) order, the velocity its cell means
    with h5py.File(out / "snap_00000031.h5", "r") as f:
        assert f.attrs["step"] == 31 and rows[-1, 0] == f.attrs["time"]
        np.testing.assert_array_equal(rows[-1, 2:5], f["state/stones/body/x"][0])
        np.testing.assert_array_equal(rows[-1, 5:9], f["state/stones/body/q"][0])
        np.testing.assert_array_equal(f["stones/x"][:], f["state/stones/body/x"][:])
        p = f["state/p"][:]
        np.testing.assert_array_equal(f["fields/p"][:], np.transpose(p, (2, 1, 0)))
        np.testing.assert_array_equal(f["fields/f"][:], np.transpose(f["state/f"][:], (2, 1, 0)))
        u, w = f["state/u/0"][:], f["state/u/2"][:]              # x periodic: face 0 closes the last cell
        i, j, k = 3, 5, 7
        assert f["fields/velocity"][k, j, i, 0] == np.float32(0.5) * (u[i, j, k] + u[i + 1, j, k])
        assert f["fields/velocity"][k, j, i, 2] == np.float32(0.5) * (w[i, j, k] + w[i, j, k + 1])
    (png,) = cli.plot_run(out)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((out / "run.json").read_text())["steps"] == 31


def test_restart_is_bitwise_and_a_cfl_error_cuts_dt_and_reruns_the_chunk(tmp_path):
    """The one-stone reach at run.cfl = 1.2, four times the scene's step: the first chunk
    sets the CFL bit. The run cuts dt to 0.8 of the stable step the error reports, reruns the
    chunk from its start and reaches t_end within a step, with the cut in run.json and in
    each snapshot; a run stopped before t_end and restarted from its snapshot goes on at the
    cut step and ends bitwise where the uninterrupted run does, with the programs it compiled
    (about a minute)."""
    fast = ["channel.length=1.0", "run.cfl=1.2"]
    whole, part = tmp_path / "whole", tmp_path / "part"
    kw = dict(overrides=fast, every=10, float32=True, progress=False)
    summary = cli.run_scene("one_stone", whole, t_end=0.04, **kw)
    cuts = summary["dt_cuts"]
    print("\ncuts:", [(c["step"], round(c["t"], 5), c["dt"]) for c in cuts])
    assert summary["error"] is None and summary["errors"] == 0
    assert len(cuts) >= 1 and cuts[0]["step"] == 0 and "CFL" in cuts[0]["after"]
    dt0 = 1.2 * 0.02 / (2 * 2.30)                     # cfl dx / (2 u_mean), the scene's dt
    assert all(c["dt"] < 0.8 * dt0 for c in cuts) and summary["dt"] == cuts[-1]["dt"]
    assert 0.04 - 1e-6 <= summary["t"] < 0.04 + summary["dt"]
    cli.run_scene("one_stone", part, steps=10, **kw)            # stopped after the cut
    chunk = importlib.import_module("stonejax.rollout")._chunk     # the module (the package exports its function)
    programs = chunk._cache_size()
    cli.run_scene("one_stone", part, t_end=0.04, restart=True, **kw)
    assert chunk._cache_size() == programs                         # the restart compiles no step
    last = f"snap_{summary['steps']:08d}.h5"
    with h5py.File(whole / last, "r") as a, h5py.File(part / last, "r") as b:
        assert json.loads(a.attrs["dt_cuts"]) == cuts
        names = []
        a["state"].visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
        for n in names:
            assert np.array_equal(a["state"][n][()], b["state"][n][()], equal_nan=True), n
    assert (whole / "trajectory.csv").read_text() == (part / "trajectory.csv").read_text()


def test_restart_from_a_run_s_last_snapshot_keeps_the_snapshot_steps(tmp_path):
    """A run that ended between two snapshots (step 15 of every 10) and is carried on from
    its last one writes its snapshots at the steps the uninterrupted run does (20, 30), each
    bitwise equal to that run's."""
    kw = dict(overrides=["channel.length=1.0"], every=10, float32=True, progress=False)
    whole, part = tmp_path / "whole", tmp_path / "part"
    cli.run_scene("one_stone", whole, steps=30, **kw)
    cli.run_scene("one_stone", part, steps=15, **kw)
    cli.run_scene("one_stone", part, steps=30, restart=True, **kw)
    steps = sorted(int(p.stem.split("_")[1]) for p in part.glob("snap_*.h5"))
    assert steps == [0, 10, 15, 20, 30]
    for k in (20, 30):
        with h5py.File(whole / f"snap_{k:08d}.h5", "r") as a, h5py.File(part / f"snap_{k:08d}.h5", "r") as b:
            names = []
            a["state"].visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
            assert len(names) > 10
            for n in names:
                assert np.array_equal(a["state"][n][()], b["state"][n][()], equal_nan=True), (k, n)


@pytest.mark.parametrize("args, needle", [
    (["--set", "channel.foo=1"], "[channel] foo: unknown key"),
    (["--set", "channel.dx=fine"], "[channel] dx = 'fine': must be a number"),
    (["--set", "channel.discharge=-0.5"], "[channel] discharge = -0.5: must be > 0"),
    (["--set", "channel.slope=1.5"], "[channel] slope = 1.5: must be in (0, 1]"),
    (["--set", "channel.depth=-0.2"], "[channel] depth = -0.2: must be >= 0"),
    (["--set", "stones.diameters=[0.06, 0.08]"], "[stones] diameters = [0.06, 0.08]: must have one entry per shape"),
    (["--set", "stones.force=drag"], "[stones] force = 'drag': must be one of ['balanced', 'volume', 'exchange']"),
    (["--set", "nonsense"], "must be table.key=value"),
])
def test_bad_scene_input_is_one_line_and_writes_nothing(tmp_path, capsys, args, needle):
    out = tmp_path / "out"
    rc = cli.main(["run", "one_stone", "--out", str(out), *args])
    err = capsys.readouterr().err
    assert rc == 2
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()


def test_output_folder_that_is_a_file_is_refused(tmp_path, capsys):
    f = tmp_path / "taken"
    f.write_text("keep me")
    assert cli.main(["run", "one_stone", "--out", str(f)]) == 2
    assert "exists and is not a folder" in capsys.readouterr().err
    assert f.read_text() == "keep me"


@pytest.mark.parametrize("window", ["0", "-0.1", "nan"])
def test_plot_window_out_of_range_is_one_line_and_writes_nothing(tmp_path, capsys, window):
    (tmp_path / "trajectory.csv").write_text("# units: t=s, x=m\nt,stone,x,y,z,qw,qx,qy,qz\n"
                                             "0,0,0.1,0.1,0.1,1,0,0,0\n0.1,0,0.2,0.1,0.1,1,0,0,0\n")
    assert cli.main(["plot", str(tmp_path), "--window", window]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"--window {float(window)!r}: must be a duration > 0 [s]" in err
    assert [f.name for f in tmp_path.iterdir()] == ["trajectory.csv"]
    with pytest.raises(ValueError, match=r"--window True: must be a duration > 0"):   # a flag is not a duration
        cli.plot_run(tmp_path, window=True)
    assert [f.name for f in tmp_path.iterdir()] == ["trajectory.csv"]


def test_restart_from_another_scene_is_refused(tmp_path, capsys):
    out = tmp_path / "run"
    cli.run_scene("one_stone", out, overrides=SHORT, steps=10, every=10, float32=True, progress=False)
    before = sorted(p.name for p in out.iterdir())
    rc = cli.main(["run", "one_stone", "--out", str(out), "--float32", "--restart",
                   *sum((["--set", s] for s in SHORT + ["stones.density=2000"]), [])])
    err = capsys.readouterr().err
    assert rc == 2 and "snapshot from another scene: [stones] density is 2650.0 there, 2000.0 here" in err
    assert sorted(p.name for p in pathlib.Path(out).iterdir()) == before


CLOUD = ["channel.dx=0.03", "channel.width=0.3", "channel.length=0.6", "run.t_end=0.1", "run.stats_start=0.015",
         "run.cfl=0.2"]


@pytest.mark.slow              # about a minute: a channel program of its own to compile
def test_cloud_run_records_statistics_and_restarts_them_bitwise(tmp_path, capsys):
    """The cloud reach writes one statistics record per 10 steps, each snapshot interval's
    records to a part file of its own (the output grows by the new records only); a run taken
    to step 30, then restarted from its snapshot at step 10 and run to step 20, ends with the
    same records as the uninterrupted 20 steps (the abandoned records dropped); a restart from
    the abandoned snapshot at step 30, past the records' end, is refused; and ``plot`` draws
    the profiles and writes them with the run's summary. The water is spun up first
    (``run.spin_up``): a restart loads the snapshot without spinning it up again, and still
    ends bitwise the same."""
    whole, part = tmp_path / "whole", tmp_path / "part"
    kw = dict(overrides=CLOUD + ["run.spin_up=0.02"], every=10, float32=True, progress=False)
    assert cli.run_scene("stone_cloud_reach", whole, steps=20, **kw)["errors"] == 0
    cli.run_scene("stone_cloud_reach", part, steps=30, **kw)
    assert [p.name for p in sorted((part / "stats").iterdir())] == [f"part_000000{k}0.h5" for k in (1, 2, 3)]
    assert cli.read_stats(part / "stats")["t"].shape == (3,)                # one record in each part
    assert "runs 0.02 s alone" in capsys.readouterr().err
    cli.run_scene("stone_cloud_reach", part, steps=20, restart=part / "snap_00000010.h5", **kw)
    assert "alone" not in capsys.readouterr().err                  # the restart does not spin up again
    a, b = cli.read_stats(whole), cli.read_stats(part)
    assert a["t"].shape == (2,) and a["x"].shape[1] == 5         # two records of the cloud's five stones
    for k in stats.SERIES:
        assert np.array_equal(a[k], b[k]), k
    with pytest.raises(ValueError, match="records in .* end at t"):    # the abandoned snapshot at 30: records end at 20
        cli.run_scene("stone_cloud_reach", part, steps=40, restart=True, **kw)
    assert np.array_equal(cli.read_stats(part)["t"], a["t"])
    assert np.all(np.isfinite(a["contact"])) and a["bed_top"] > 0
    written = cli.plot_run(whole)
    assert [p.name for p in written] == ["trajectory.png", cli.PROFILES, cli.SUMMARY, "profiles.png"]


@pytest.mark.parametrize("args, needle", [
    (["--set", "cloud.grain_sizes=[[0.05, 0.5], [0.1, 0.4]]"], "the mass fractions sum to 0.9; they must sum to 1"),
    (["--set", "cloud.concentration=1.5"], "[cloud] concentration = 1.5: must be in (0, 1)"),
    (["--set", "run.stats_start=9"], "[run] stats_start = 9.0: must be < t_end"),
    (["--set", "run.spin_up=-1"], "[run] spin_up = -1"),
    (["--set", "bed.law=resolved", "--set", "bed.roughness=0.04"], "[bed] roughness = 0.04: must be 0 unless [bed] law = 'log'"),
    (["--set", "bed.law=smooth"], "[bed] law = 'smooth': must be one of ['resolved', 'log']"),
    (["--set", "stones.diameters=[0.06]"], "[stones] diameters: unknown key"),
])
def test_bad_cloud_input_is_one_line_and_writes_nothing(tmp_path, capsys, args, needle):
    out = tmp_path / "out"
    rc = cli.main(["run", "stone_cloud_reach", "--out", str(out), *sum((["--set", c] for c in CLOUD), []), *args])
    err = capsys.readouterr().err
    assert rc == 2
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()


FED = ["channel.length=1.5", "channel.dx=0.03", "channel.width=0.3", "feed.mass=3.0", "feed.time=0.1",
       "feed.x_max=0.6", "run.t_end=0.15"]


@pytest.mark.slow              # about two minutes: a channel program of its own to compile, run 1.5 times
def test_fed_channel_feeds_its_mass_reports_it_and_restarts_bitwise(tmp_path):
    """The whole channel with its feed, reduced: water in at x = 0, out downstream, 3 kg of
    stones fed in 0.1 s at the upstream section; after 0.15 s (77 steps) the fed mass equals
    3 kg within one stone, every stone was fed no earlier than its turn, and feed.csv says
    when. A run stopped at step 40 (some of the five stones fed) and restarted from its
    snapshot ends bitwise where the uninterrupted run does: the feed's record travels in the
    snapshot. ``plot`` tables the passage with the feed record's counts."""
    import h5py
    out, part = tmp_path / "fed", tmp_path / "part"
    kw = dict(overrides=FED, every=20, float32=True, progress=False)
    summary = cli.run_scene("stone_cloud", out, **kw)
    assert summary["errors"] == 0 and summary["steps"] == 77
    rows = np.atleast_2d(np.genfromtxt(out / "feed.csv", delimiter=",", skip_header=1))    # empty: not yet
    mass, due, fed_at = rows[:, 2], rows[:, 3], rows[:, 4]
    assert summary["feed"]["fed"] == len(rows) and np.all(np.isfinite(fed_at))
    assert abs(summary["feed"]["fed_mass"] - 3.0) <= mass.max()
    turn = np.argsort(due)                                      # the rows are in the stones' order, by size
    np.testing.assert_allclose(due[turn], (np.cumsum(mass[turn]) - mass[turn]) / (3.0 / 0.1), atol=1e-6)
    assert np.all(fed_at >= due)                                # the schedule: the mass before it at the rate
    assert cli.PASSAGE in [p.name for p in cli.plot_run(out)]
    passage = np.atleast_1d(np.genfromtxt(out / cli.PASSAGE, delimiter=",", names=True))
    assert passage["fed"][-1] == summary["feed"]["fed"]          # the passage counts what the feed record says
    np.testing.assert_array_equal(passage["in_play"] + passage["retired"], passage["fed"])
    span = passage["t1_s"] - passage["t0_s"]                     # the fed transport holds the fed volume
    fed_volume = np.sum(np.pi / 6 * rows[:, 1] ** 3)
    assert np.sum(passage["fed_q_s_m2s"] * span) * 0.3 == pytest.approx(fed_volume, rel=1e-5)
    retired = rows[np.isfinite(rows[:, 5])]                      # the outlet's transport holds the retired
    assert np.sum(passage["q_s_x1500mm_m2s"] * span) * 0.3 == pytest.approx(np.sum(np.pi / 6 * retired[:, 1] ** 3),
                                                                          rel=1e-5, abs=1e-12)
    assert "q_s_x750mm_m2s" in passage.dtype.names                # and the channel's middle
    before = (out / cli.PASSAGE).read_bytes()
    assert cli.main(["plot", str(out), "--window", "0"]) == 2     # refused before anything is written
    assert (out / cli.PASSAGE).read_bytes() == before
    cli.plot_run(out, window=0.05)                              # halved windows tile the default ones
    half = np.atleast_1d(np.genfromtxt(out / cli.PASSAGE, delimiter=",", names=True))
    assert half.size > passage.size and set(passage["t1_s"]) <= set(half["t1_s"])
    for k in range(passage.size):
        inside = (half["t0_s"] >= passage["t0_s"][k]) & (half["t1_s"] <= passage["t1_s"][k])
        for key in ("fed_q_s_m2s", "q_s_x750mm_m2s", "q_s_x1500mm_m2s"):
            vol_half = np.sum((half[key] * (half["t1_s"] - half["t0_s"]))[inside])
            assert vol_half == pytest.approx(passage[key][k] * span[k], rel=1e-5, abs=1e-12), (key, k)
    first = cli.run_scene("stone_cloud", part, steps=40, **kw)["feed"]
    assert 0 < first["fed"] < summary["feed"]["fed"]           # the restart has stones still to feed
    cli.run_scene("stone_cloud", part, restart=True, **kw)
    for name in ("feed.csv", "trajectory.csv"):
        assert (part / name).read_bytes() == (out / name).read_bytes(), name
    with h5py.File(out / "snap_00000077.h5") as a, h5py.File(part / "snap_00000077.h5") as b:
        names = []
        a["state"].visit(lambda k: names.append(k) if isinstance(a["state"][k], h5py.Dataset) else None)
        assert len(names) > 10
        for k in names:
            assert np.array_equal(a["state"][k][()], b["state"][k][()], equal_nan=True), k


@pytest.mark.slow              # about four minutes: three runs, each compiling the enlarged lists
def test_fed_channel_enlarges_overflowing_lists_and_restarts_bitwise(tmp_path, monkeypatch):
    """The fed channel built with neighbour lists too small for its stones: the overflow
    bit stops a chunk, the run enlarges the lists (by 1.5, ``stones.dem.regrow``), reruns the
    chunk and goes on with the fed mass unchanged. The count of enlargements is stored in each
    snapshot, so a restart from one written after them builds lists of the same shapes and
    ends bitwise where the uninterrupted run does."""
    import h5py

    from stonejax.scenes import channel
    fed_channel = channel.fed_channel
    monkeypatch.setattr(channel, "fed_channel", lambda **kw: fed_channel(**{**kw, "capacities": (8, 4, 8)}))
    out, part = tmp_path / "fed", tmp_path / "part"
    kw = dict(overrides=FED, every=10, float32=True, progress=False)
    summary = cli.run_scene("stone_cloud", out, **kw)
    print("\nlists:", summary["dem_lists"], "feed:", summary["feed"])
    assert summary["errors"] == 0 and summary["steps"] == 77 and summary["error"] is None
    assert summary["dem_lists"]["grown"] >= 1
    assert summary["dem_lists"]["bed_neighbors"] > 4 and summary["dem_lists"]["max_neighbors"] > 8
    assert abs(summary["feed"]["fed_mass"] - 3.0) <= 1.0 and summary["feed"]["fed"] == 5
    grown = {}
    for snap in sorted(out.glob("snap_*.h5")):
        with h5py.File(snap) as f:
            grown[int(f.attrs["step"])] = int(f.attrs["dem_grown"])
    after = min(k for k, g in grown.items() if g >= 1)       # the first snapshot with enlarged lists
    print("enlargements by snapshot:", grown)
    assert after < 77                                      # the restart has to enlarge its lists too
    cli.run_scene("stone_cloud", part, steps=after, **kw)
    again = cli.run_scene("stone_cloud", part, restart=True, **kw)
    assert again["dem_lists"] == summary["dem_lists"]
    for name in ("feed.csv", "trajectory.csv"):
        assert (part / name).read_bytes() == (out / name).read_bytes(), name
    with h5py.File(out / "snap_00000077.h5") as a, h5py.File(part / "snap_00000077.h5") as b:
        names = []
        a["state"].visit(lambda k: names.append(k) if isinstance(a["state"][k], h5py.Dataset) else None)
        for k in names:
            assert np.array_equal(a["state"][k][()], b["state"][k][()], equal_nan=True), k
