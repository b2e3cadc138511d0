"""A sphere settling in a closed box of still water at Re 1, 10 and 100 (slow): the terminal
velocity against Schiller-Naumann at D/dx = 8, the box's walls removed by two box widths
(6 D and 8 D) and linear extrapolation in D / W (``scenes.settling``). float32, as a
production run; 6 runs, about 21 min on 2 cores.

Measured (exchange force, two sub-cells): U_inf / U_SN = 1.09 at Re 1, 1.011 at Re 10 and
0.955 at Re 100. The drag is right where inertia and viscosity share it and errs either way
of it: at Re 1 the diffuse surface makes the sphere look smaller to the viscous flow, at
Re 100 its boundary layer (about D / sqrt(Re) = 0.8 dx thick) is not resolved (README)."""
import jax.numpy as jnp
import pytest

from stonejax.scenes.settling import settling, unbounded_velocity

pytestmark = pytest.mark.slow

CASES = {1.0: dict(height=10.0, max_steps=5000), 10.0: dict(height=12.0), 100.0: dict(height=24.0)}


def _u_inf(re):
    u = {w: settling(re, width=w, dtype=jnp.float32, **CASES[re]) for w in (6.0, 8.0)}
    for w, r in u.items():
        assert r["errors"] == 0, f"Re {re}, {w} D box: error bits {r['errors']}"
    narrow, wide = u[6.0]["u_over_usn"], u[8.0]["u_over_usn"]
    assert narrow < wide < 1.2                 # the wider box slows the sphere less
    u_inf = unbounded_velocity(narrow, wide, 6.0, 8.0)
    print(f"Re {re:g}: U/U_SN = {narrow:.4f} (6 D), {wide:.4f} (8 D) -> {u_inf:.4f} unbounded")
    return u_inf


def test_settling_at_re_10_matches_schiller_naumann():
    assert _u_inf(10.0) == pytest.approx(1.0, abs=0.04)


@pytest.mark.xfail(strict=True, reason="measured 1.09 of Schiller-Naumann at D/dx = 8: the viscous drag of the "
                                       "diffuse surface is too low at Re 1")
def test_settling_at_re_1_matches_schiller_naumann():
    assert _u_inf(1.0) == pytest.approx(1.0, abs=0.04)


@pytest.mark.xfail(strict=True, reason="measured 0.955 of Schiller-Naumann at D/dx = 8: the boundary layer is "
                                       "thinner than a cell at Re 100")
def test_settling_at_re_100_matches_schiller_naumann():
    assert _u_inf(100.0) == pytest.approx(1.0, abs=0.04)
