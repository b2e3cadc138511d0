"""The paper's one-stone experiment on a reduced reach (its Figures 11-12): a shaped stone
saltates more often and spreads further across the channel than the sphere of equal volume."""
import jax.numpy as jnp
import pytest

from stonejax import stats
from stonejax.scenes.channel import channel_reach
from stonejax.step import make_step


def _run(shape, length=3.0, t_end=1.6):
    r = channel_reach(length=length, shapes=(shape,), dtype=jnp.float32)
    final, t, x, touching = stats.track(make_step(r.config), r.state, r.params, int(t_end / r.dt))
    assert int(final.errors) == 0
    keep = x[:, 0, 0] < length - 0.12                 # until the stone nears the downstream end
    return stats.saltations(touching[keep])[0], stats.lateral_spread(x[keep])[0], x[keep][-1, 0, 0] - x[0, 0, 0]


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="one release each is dominated by chance: measured compact 12 saltations "
                   "and 21.6 mm spread against the sphere's 13 and 34.6 mm (a start carrying 10 % more water gave "
                   "11 / 11.5 mm against 9 / 7.3 mm); the comparison needs an ensemble of releases")
def test_shaped_stone_saltates_and_spreads_more_than_the_sphere():
    shaped, sphere = _run("compact"), _run("sphere")
    print(f"\none stone, 3 m reach, 1.6 s: compact {shaped[0]} saltations, lateral spread {shaped[1] * 1e3:.1f} mm, "
          f"travel {shaped[2]:.2f} m; sphere {sphere[0]} saltations, {sphere[1] * 1e3:.1f} mm, {sphere[2]:.2f} m")
    assert shaped[0] > sphere[0]
    assert shaped[1] > sphere[1]
