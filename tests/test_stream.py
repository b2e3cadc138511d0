"""The held-sphere scene's pieces that need no run: the standard drag curve and the checks on
the scene's input (the runs themselves are in tests/validation/test_stream.py, slow)."""
import math

import pytest

from stonejax.scenes.stream import _CGW, standard_drag, stream_scene


def test_standard_drag_joins_the_low_reynolds_correlation_and_is_continuous():
    # at Re = 260 the table's first range meets Clift, Grace & Weber's 24/Re (1 + 0.1935 Re^0.6305)
    low = 24.0 / 260.0 * (1.0 + 0.1935 * 260.0 ** 0.6305)
    assert standard_drag(260.0 * (1 + 1e-9)) == pytest.approx(low, rel=2e-3)
    for (_, hi, _), _next in zip(_CGW[:-1], _CGW[1:]):
        assert standard_drag(hi * (1 - 1e-9)) == pytest.approx(standard_drag(hi * (1 + 1e-9)), rel=3e-3)
    # below the drag crisis the curve has its minimum near Re 5e3 and rises to about 0.5
    assert 0.38 < standard_drag(5e3) < standard_drag(1e3) < standard_drag(300.0)
    assert standard_drag(5e3) < standard_drag(1.5e5) < 0.55


@pytest.mark.parametrize("re", [100.0, 260.0, 4e5, math.nan])
def test_standard_drag_refuses_reynolds_numbers_outside_its_range(re):
    with pytest.raises(ValueError, match="Re = "):
        standard_drag(re)


@pytest.mark.parametrize("field, value", [("d_over_dx", 0.5), ("speed", -1.0), ("nu", 0.0), ("length", 2.0),
                                          ("cfl", math.inf)])
def test_stream_scene_names_the_bad_field(field, value):
    kw = {"d_over_dx": 3.0, field: value}
    with pytest.raises(ValueError, match=f"{field} = "):
        stream_scene(**kw)


def test_the_other_sphere_scenes_check_their_numbers_the_same_way():
    from stonejax.scenes.settling import settling_scene
    from stonejax.scenes.wall_bounce import wall_bounce

    with pytest.raises(ValueError, match=r"settling_scene: re = -1.0: must be a number > 0.0"):
        settling_scene(-1.0)
    with pytest.raises(ValueError, match=r"wall_bounce: width = 1.5: must be a number > 2.0"):
        wall_bounce(width=1.5)
