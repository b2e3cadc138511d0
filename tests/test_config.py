"""Bad input is refused before any compute, with the field and the valid range named."""
import pytest

import stonejax as sj

P = ("periodic", "periodic")
W = ("no_slip", "no_slip")


@pytest.mark.parametrize("field,value", [("dx", 0.0), ("dx", -1.0), ("dt", 0.0), ("rho", -1000.0), ("mu", 0.0)])
def test_non_positive_params_refused(field, value):
    cfg = sj.Config((4, 4, 4))
    kw = dict(dx=0.1, dt=1e-3)
    kw[field] = value
    name = {"rho": "rho_l", "mu": "mu_l"}.get(field, field)
    with pytest.raises(ValueError, match=rf"Params\.{name} = .*must be > 0"):
        sj.make_params(cfg, **kw)


def test_periodic_on_one_face_only_refused():
    with pytest.raises(ValueError, match=r"boundaries\[y\].*periodic must be on both faces"):
        sj.Config((8, 8, 8), boundaries=(P, ("periodic", "no_slip"), P))


def test_unknown_kind_refused():
    with pytest.raises(ValueError, match=r"boundaries\[z\] upper = 'open'.*valid kinds"):
        sj.Config((8, 8, 8), boundaries=(P, P, ("no_slip", "open")))


def test_grid_too_small_for_multigrid_depth():
    with pytest.raises(ValueError, match=r"MGPCG.levels = 5 is too deep for the grid \(8, 8, 8\).*valid range 1\.\.3"):
        sj.Config((8, 8, 8), pressure_solver=sj.MGPCG(levels=5))
    sj.Config((8, 8, 8), pressure_solver=sj.MGPCG(levels=3))  # the deepest allowed


def test_inflow_without_outlet_refused():
    with pytest.raises(ValueError, match="inflow face needs an outflow"):
        sj.Config((8, 4, 4), boundaries=(("inflow", "no_slip"), W, W))


def test_fft_needs_periodic_constant_density():
    with pytest.raises(ValueError, match="FFTSolve needs a periodic box"):
        sj.Config((8, 8, 8), boundaries=(P, W, P), pressure_solver=sj.FFTSolve())
    with pytest.raises(ValueError, match="needs a constant density"):
        sj.Config((8, 8, 8), pressure_solver=sj.FFTSolve(), solid_field=True)


def test_auto_solver_records_its_choice():
    assert isinstance(sj.Config((8, 8, 8)).pressure_solver, sj.FFTSolve)
    assert isinstance(sj.Config((8, 8, 8), solid_field=True).pressure_solver, sj.MGPCG)
    assert isinstance(sj.Config((8, 8, 8), boundaries=(P, W, P)).pressure_solver, sj.MGPCG)


def test_bad_shape_and_limits():
    with pytest.raises(ValueError, match=r"Config.shape\[y\] = 1: must be >= 2"):
        sj.Config((8, 1, 8), boundaries=(P, W, P))
    with pytest.raises(ValueError, match=r"Config.cfl_max = 3.0: must be in \(0.0, 2.0\]"):
        sj.Config((8, 8, 8), cfl_max=3.0)
    with pytest.raises(ValueError, match="Config.advection = 'weno'"):
        sj.Config((8, 8, 8), advection="weno")


def test_inflow_and_wall_velocity_checked():
    cfg = sj.Config((8, 4, 4), boundaries=(("inflow", "outflow"), W, W))
    with pytest.raises(ValueError, match=r"inflow\['x-'\].*no velocity was given"):
        sj.make_params(cfg, dx=0.1, dt=1e-3)
    with pytest.raises(ValueError, match=r"wall_velocity\['x\+'\]: face x\+ is not a wall"):
        sj.make_params(cfg, dx=0.1, dt=1e-3, inflow={"x-": 1.0}, wall_velocity={"x+": (0, 1, 0)})
    with pytest.raises(ValueError, match=r"discharge = -1.0: must be >= 0"):
        sj.inflow_from_discharge(cfg, 0.1, "x-", -1.0)
    with pytest.raises(ValueError, match=r"depth = 2.0: must be in \(0, 0.4"):
        sj.inflow_from_discharge(cfg, 0.1, "x-", 1.0, depth=2.0)


def test_initial_fields_checked():
    cfg = sj.Config((8, 8, 8), solid_field=True)
    p = sj.make_params(cfg, dx=0.1, dt=1e-3)
    import numpy as np
    with pytest.raises(ValueError, match=r"solid: values must be in \[0, 1\]"):
        sj.init_state(cfg, p, solid=np.full((8, 8, 8), 1.5))
    with pytest.raises(ValueError, match=r"velocity\[0\].shape = \(9, 8, 8\): must be \(8, 8, 8\)"):
        sj.init_state(cfg, p, velocity=(np.zeros((9, 8, 8)), np.zeros((8, 8, 8)), np.zeros((8, 8, 8))))
