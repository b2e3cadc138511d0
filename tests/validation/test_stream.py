"""A sphere held in a stream at the channel's Reynolds number, Re 1.5e5 (slow): the drag that the
coupling gives the stone, and the momentum that the water loses, against the standard drag
curve (``stonejax.scenes.stream``; float32, as a production run; about 4 minutes on one core).

The stone's drag with the volume integral (10)-(11), the channel's force, is within 20 % of the
curve at the resolutions of the channel's stones. The water loses more than twice that: the
merge (5) takes the momentum of the water that enters the stone's diffuse surface, which no
pressure or viscous force on the stone carries (README, Known limits); the exchange force is
that momentum, so with it the stone and the water agree and both are too large. The balanced
force (the channel's) gives the stone the volume integral and hands the water's excess back
to it, over the clear water of the stone's window: at D/dx = 3.75 and the scene's CFL 0.25
the stone's drag is within 5 % of the curve (measured: 1.8 %) and the water loses what the
stone gains. Returned to the viscous shell instead (``Coupling.return_region = "shell"``), the
momentum sped the flow past the sphere over the CFL limit at 0.25 in the impulsive start.
"""
import jax.numpy as jnp
import pytest

from stonejax.scenes.stream import held_drag

pytestmark = pytest.mark.slow


def _run(d_over_dx, force="volume", cfl=0.25):
    r = held_drag(d_over_dx, force=force, cfl=cfl, dtype=jnp.float32)
    assert r["errors"] == 0, f"D/dx {d_over_dx}: error bits {r['errors']}"
    print(f"D/dx {d_over_dx:g}, {force} force: C_D on the stone {r['cd_stone']:.3f}, on the water "
          f"{r['cd_water']:.3f}, standard {r['cd_standard']:.3f} ({r['wall_s']:.0f} s)")
    return r


@pytest.fixture(scope="module")
def coarse():
    return _run(3.75)


@pytest.mark.parametrize("d_over_dx", [3.75, 5.25])
def test_stone_feels_the_standard_drag_with_the_volume_force(d_over_dx, coarse):
    r = coarse if d_over_dx == 3.75 else _run(d_over_dx)
    assert r["cd_stone"] == pytest.approx(r["cd_standard"], rel=0.2)


def test_exchange_force_is_the_water_s_loss_of_momentum():
    r = _run(3.75, "exchange")
    assert r["cd_stone"] == pytest.approx(r["cd_water"], rel=0.01)
    assert r["cd_water"] > 1.5 * r["cd_standard"]


@pytest.mark.xfail(strict=True, reason="the merge (5) takes from the water the momentum that enters the diffuse "
                                       "surface: the water loses 2.2 times the stone's drag (README, Known limits)")
def test_water_loses_what_the_stone_gains_with_the_volume_force(coarse):
    assert coarse["cd_water"] == pytest.approx(coarse["cd_stone"], rel=0.2)


def test_balanced_force_gives_the_water_s_loss_to_the_stone_at_the_standard_drag():
    r = _run(3.75, "balanced")
    assert r["cd_water"] == pytest.approx(r["cd_stone"], rel=0.01)
    assert r["cd_stone"] == pytest.approx(r["cd_standard"], rel=0.05)
