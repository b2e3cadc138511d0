"""The notebooks run top to bottom on small settings (STONEJAX_NOTEBOOK_QUICK=1) through
nbclient, in a scratch folder; a cell that raises fails the test, and a last cell checks what
each computed (``CHECKS``). (The other two notebooks
are in test_notebooks_channel.py, so that parallel workers share the load.)"""
import os
import pathlib
import shutil

import pytest

nbformat = pytest.importorskip("nbformat", reason="nbclient is not installed (pip install '.[test]')")
nbclient = pytest.importorskip("nbclient", reason="nbclient is not installed (pip install '.[test]')")

NOTEBOOKS = pathlib.Path(__file__).resolve().parents[1] / "notebooks"


# What each notebook computed, checked inside its kernel by a cell appended to the copy run
# here: values the notebook's own figures and prints come from, against what they must be.
CHECKS = {
    "stone_shapes": """
for r in st.describe(lib):                      # every library stone: D = 0.1 m, rho_s 2650
    assert abs(r["volume"] / (np.pi / 6 * 0.1 ** 3) - 1) < 4e-4, r
    assert abs(r["mass"] / (2650.0 * r["volume"]) - 1) < 1e-12, r
L0 = np.asarray(batch.inertia) * np.array([0.5, 10.0, 0.5])          # |I omega| in the body frame
L1 = np.asarray(batch.inertia) * np.asarray(out.omega)
np.testing.assert_allclose(np.linalg.norm(L1, axis=1), np.linalg.norm(L0, axis=1), rtol=1e-10)
np.testing.assert_allclose(np.asarray(out.x)[:, 2], -0.5 * 9.81 * 1.0 ** 2, rtol=1e-12)   # free fall, 1 s
""",
    "shape_sweep": """
assert first >= 1 and diff[:first].max() <= 1e-12         # the vmapped runs equal the loop's
tr = np.asarray(t[0])
pre = tr <= 0.03                                          # before any stone meets the bed: free flight
gv = np.asarray(b.params.gravity)[:, None, :]             # down the 1:20 slope; thrown at 0.4 m/s along x
np.testing.assert_allclose(z[:, pre], z[:, :1] + 0.5 * gv[..., 2] * tr[pre] ** 2, rtol=0, atol=1e-12)
np.testing.assert_allclose(xx[:, pre], xx[:, :1] + 0.4 * tr[pre] + 0.5 * gv[..., 0] * tr[pre] ** 2, rtol=0, atol=1e-12)
held = np.all(np.isfinite(res[..., 0]), axis=1)           # the shapes whose first rebound the records hold
assert QUICK or held.all()
for k in np.nonzero(held)[0]:                             # more damping, a lower first rebound
    assert np.all(np.diff(res[k, :, 0]) < 0), (shapes[k], res[k, :, 0])
""",
    "paper_figures": """
assert int(final.errors) == 0 and int(state.errors) == 0
for shape, run in runs.items():                            # both stones carried downstream
    assert run["x"][-1, 0, 0] > run["x"][0, 0, 0] + 0.01, shape
# Figure 16's profile holds every stone in play: its sum over the bins is their volume
dz = float(rec["z"][1] - rec["z"][0])
area = (rec["section"][1] - rec["section"][0]) * rec["width"]
stones = rec["volume"][rec["active"]].sum()
assert abs(np.sum(prof["volume_density"]) * area * dz / stones - 1) < 1e-12
assert s["stones"] == int(np.sum(rec["active"])) and np.isfinite(bal["residual"])
""",
    "calibrate_dem": """
t_tr, x_tr, _ = jax.jit(roll_dry)(dry.state, dry.params)             # the truth, without noise
noise = obs_dry.x - np.asarray(x_tr[1:, 0])
loss = np.asarray(fit_dry.loss)
if QUICK:   # 30 ms of free flight: h and E leave it alone, the loss is the noise's and Adam stays put
    np.testing.assert_allclose(loss, np.mean(np.sum(noise ** 2, axis=1)) / 0.04 ** 2, rtol=1e-9)
    assert all(abs(fit_dry.values[k] / START[k] - 1) < 1e-12 for k in START), fit_dry.values
else:
    assert loss[-1] < loss[0]                                 # Adam went down the loss
assert 0.5 < np.sqrt(np.mean(noise ** 2)) / NOISE < 1.5
assert 0.0 < g["h"] < 1.0 and len(g["contacts_fit"]) >= 1
assert abs(g["contacts_fit"][0] - g["contacts"][0]) < 2e-4            # the first contact's time [s]
assert abs(g["apex_fit"] / g["apex"] - 1) < 0.2 and g["rms"] < 5e-4   # quick: +13.7 %, 0.28 mm
""",
}


def run_notebook(name, tmp_path, monkeypatch):
    src = NOTEBOOKS / f"{name}.ipynb"
    shutil.copy(src, tmp_path / src.name)
    monkeypatch.setenv("STONEJAX_NOTEBOOK_QUICK", "1")
    monkeypatch.setenv("JAX_PLATFORMS", os.environ.get("JAX_PLATFORMS", "cpu"))
    nb = nbformat.read(tmp_path / src.name, as_version=4)
    nb.cells.append(nbformat.v4.new_code_cell(CHECKS[name]))
    client = nbclient.NotebookClient(nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    errors = [o for o in outputs if o.get("output_type") == "error"]
    assert not errors, "\n".join(f"{o['ename']}: {o['evalue']}" for o in errors)
    assert list(tmp_path.glob("*.png")), "the notebook saves its figure"


# the calibration notebook's quick run (2 minutes, the fits' compiles) is in the slow run
@pytest.mark.parametrize("name", [pytest.param("calibrate_dem", marks=pytest.mark.slow), "stone_shapes"])
def test_notebook_runs(name, tmp_path, monkeypatch):
    run_notebook(name, tmp_path, monkeypatch)
