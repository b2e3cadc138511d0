"""stonejax: stones of different sizes and shapes moving in rivers, after Fukuda, Fukuoka &
Uchida, as one differentiable JAX program.

Water, air and stones form one fluid on a staggered grid (SMAC projection, Smagorinsky LES,
VOF free surface); stones are rigid clumps of spheres with DEM contacts.
"""
from . import boundaries, errors
from .config import Config
from .errors import SimulationError
from .fluid.advection import Central, Koren
from .fluid.pressure import FFTSolve, JacobiPCG, MGPCG
from .fluid.vof import PLIC, THINC, DonorAcceptor
from .params import Params, gravity_for_slope, inflow_fraction_for_depth, inflow_from_discharge, make_params
from .rollout import rollout, scan_steps
from .state import State, init_state
from .step import make_step

__version__ = "0.1.0"

__all__ = [
    "Config", "Params", "State", "make_params", "init_state", "make_step", "rollout", "scan_steps",
    "Central", "Koren", "MGPCG", "JacobiPCG", "FFTSolve", "SimulationError", "gravity_for_slope",
    "inflow_from_discharge", "inflow_fraction_for_depth", "PLIC", "THINC", "DonorAcceptor", "boundaries", "errors",
]
