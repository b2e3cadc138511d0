"""The paper's one-stone experiment on a reduced reach (its Figures 11-12): a shaped stone
saltates more often and spreads further across the channel than the sphere of equal volume.

An ensemble: three stones of each shape, released 1 m apart along the periodic 3 m reach and
spread across it, for 3.1 s (about 3.7 m of travel each for the compact stone); saltations
and spreads are summed and averaged over the three (slow, about 12 minutes on one core)."""
import jax.numpy as jnp
import numpy as np
import pytest

from stonejax import stats
from stonejax.scenes.channel import channel_reach
from stonejax.step import make_step


def _run(shape, length=3.0, t_end=3.1):
    r = channel_reach(length=length, shapes=(shape,) * 3, diameters=(0.06,) * 3, release_x=(0.3, 1.3, 2.3),
                      dtype=jnp.float32)
    final, t, x, touching = stats.track(make_step(r.config), r.state, r.params, int(t_end / r.dt))
    assert int(final.errors) == 0
    travel = x[-1, :, 0] - x[0, :, 0]
    return int(stats.saltations(touching).sum()), float(np.mean(stats.lateral_spread(x))), float(travel.sum())


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="measured over three releases each: compact 59 saltations over 11.1 m of "
                   "travel (5.3 a metre) and a spread of 26.2 mm, the sphere 65 over 7.9 m (8.2 a metre) and "
                   "25.2 mm: the spreads tie and the sphere saltates more")
def test_shaped_stone_saltates_and_spreads_more_than_the_sphere():
    shaped, sphere = _run("compact"), _run("sphere")
    print(f"\nthree stones each, 3 m periodic reach, 3.1 s: compact {shaped[0]} saltations over {shaped[2]:.1f} m, "
          f"lateral spread {shaped[1] * 1e3:.1f} mm; sphere {sphere[0]} saltations over {sphere[2]:.1f} m, "
          f"{sphere[1] * 1e3:.1f} mm")
    assert shaped[0] > sphere[0]
    assert shaped[1] > sphere[1]
