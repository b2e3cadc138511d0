"""A sphere settling in a closed box of still water at Re 1, 10 and 100 (slow): the terminal
velocity against Schiller-Naumann at D/dx = 8 with the relaxed merge of the settling scenes
(``scenes.settling.MERGE``), float32, as a production run.

The walls: the run in a box 8 D wide is divided by the wall factor f = U(8 D) / U(16 D)
measured at D/dx = 4 with the merge (5) (``wall_factor``; it agrees between D/dx = 4 and 8
within 0.4 %, and 16 D is within 0.3 % of 24 D, ``benchmarks/settling_walls.py``). A linear extrapolation in
D / W from two narrow boxes overshoots U_inf by 3 to 17 % here.
About 25 min on 2 cores.
"""
import jax.numpy as jnp
import pytest

from stonejax.scenes.settling import HEIGHT, MERGE, settling, wall_factor

pytestmark = pytest.mark.slow

WIDTH = 8.0


def _u_inf(re):
    r = settling(re, width=WIDTH, height=HEIGHT[re], merge=MERGE, dtype=jnp.float32)
    assert r["errors"] == 0, f"Re {re}: error bits {r['errors']}"
    f = wall_factor(re, WIDTH, height=HEIGHT[re], dtype=jnp.float32)
    assert 0.85 < f < 1.0                      # the walls slow the sphere, less in the wider box
    print(f"Re {re:g}: U/U_SN = {r['u_over_usn']:.4f} in {WIDTH:g} D, wall factor {f:.4f} "
          f"-> {r['u_over_usn'] / f:.4f} unbounded")
    return r["u_over_usn"] / f


@pytest.mark.parametrize("re", [1.0, 10.0, 100.0])
def test_settling_matches_schiller_naumann(re):
    assert _u_inf(re) == pytest.approx(1.0, abs=0.04)


def test_relaxed_merge_makes_the_terminal_velocity_independent_of_dt():
    """Re 10, D/dx = 4, box 6 D: halving dt moves U by under 1 % with the relaxed merge, by
    4 % with the merge (5) once per step (``benchmarks/settling_timestep.py``)."""
    def u(merge, s):
        r = settling(10.0, d_over_dx=4, width=6.0, height=HEIGHT[10.0], merge=merge, dt_scale=s, dtype=jnp.float32)
        assert r["errors"] == 0
        return r["u_over_usn"]

    relaxed = [u(MERGE, s) for s in (1.0, 0.5)]
    paper = [u(0.0, s) for s in (1.0, 0.5)]
    print(f"U/U_SN at dt, dt/2: relaxed {relaxed}, merge (5) {paper}")
    assert abs(relaxed[1] / relaxed[0] - 1) < 0.01
    assert abs(paper[1] / paper[0] - 1) > 0.03
