"""The channel notebooks run top to bottom on small settings (``test_notebooks.run_notebook``)."""
import pytest

from test_notebooks import run_notebook


@pytest.mark.parametrize("name", ["paper_figures", "shape_sweep"])
def test_notebook_runs(name, tmp_path, monkeypatch):
    run_notebook(name, tmp_path, monkeypatch)
