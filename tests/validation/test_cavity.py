"""Lid-driven cavity against Ghia, Ghia & Shin (1982), 128 x 128 cells (slow)."""
import numpy as np
import pytest

import stonejax as sj
from stonejax import scenes


@pytest.mark.slow
@pytest.mark.parametrize("reynolds,t_end,limit", [(100, 15.0, 0.015), (1000, 50.0, 0.025)])
def test_cavity_against_ghia(reynolds, t_end, limit, shared_data):
    # the package ships its own copy of the table; check it is the shared reference
    assert (shared_data / "ghia1982_cavity.csv").read_text() == \
        (__import__("importlib.resources").resources.files("stonejax") / "data/ghia1982_cavity.csv").read_text()
    cfg, p, s = scenes.lid_driven_cavity(128, reynolds)
    steps = int(np.ceil(t_end / float(p.dt)))
    s = sj.rollout(sj.make_step(cfg), s, p, steps, chunk=2000)
    dev = scenes.cavity_deviation(cfg, p, s, reynolds)
    print(f"cavity Re {reynolds} at 128^2, t = {float(s.t):.1f}: max |u - Ghia| = {dev:.4f}")
    assert dev <= limit
