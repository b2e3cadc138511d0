"""Config: the static half of a scene (shapes, boundary kinds, schemes, switches).

Changing a Config recompiles; it is hashable and checked on construction, before any
compute. The physics it switches: the momentum equation (2) with advection scheme
``advection``, the Smagorinsky model (3) (``les``, optional van Driest damping), the SMAC
projection of (1) with ``pressure_solver``, and the stability limits of the explicit
scheme (``cfl_max``, ``viscous_max``).
"""
from __future__ import annotations

import dataclasses

from .boundaries import INFLOW, KINDS, OUTFLOW, PERIODIC, WALLS
from .fluid.advection import AdvectionScheme, Central, Koren
from .fluid.pressure import FFTSolve, MGPCG, PressureSolver
from .fluid.vof import PLIC, THINC, DonorAcceptor, VOFScheme

_ADVECTION = {"central": Central, "koren": Koren}
_VOF = {"plic": PLIC, "thinc": THINC, "donor_acceptor": DonorAcceptor}
_AXES = "xyz"


@dataclasses.dataclass(frozen=True)
class Config:
    """Static description of a scene.

    Fields:
      shape: cells along x, y, z.
      boundaries: per axis, the (lower, upper) boundary kinds, from
        ``periodic, no_slip, free_slip, inflow, outflow``.
      advection: ``"central"``, ``"koren"``, an ``AdvectionScheme``, or ``"auto"``: Koren
        with a free surface (central advection is unstable across the water-air density
        jump: tests/test_vof.py), central elsewhere. The choice is recorded in the field.
      pressure_solver: a ``PressureSolver``, or ``"auto"``: the FFT solve where the density
        is constant and the box periodic, multigrid-preconditioned CG elsewhere. The choice
        is recorded in the field after construction.
      les: Smagorinsky eddy viscosity (3) on or off.
      van_driest: damp nu_t near no-slip walls.
      mixing_length: with ``les``, nu_t = max((Cs dx)^2 sqrt(2 S_ij S_ij), kappa u* d (1 - d
        / h)), the open channel's mixing-length eddy viscosity over a rough bed (``fluid.les``;
        it needs ``Params.bed_fraction`` and ``Params.bed_roughness``, whose wall law gives
        u*): Smagorinsky's where the grid resolves the eddies that carry the stress, the
        developed flow's where it does not.
      solid_field: the State carries a solid fraction ``a`` in (4) (held fixed until the
        stones are coupled), which makes the density variable.
      free_surface: the State carries the liquid fraction ``f`` of (4), transported by the
        VOF equation (6); water and air then form one fluid. A scene full of water leaves
        it off and pays nothing for it (constant density, no transport).
      vof: ``"plic"`` (geometric, the sharpest; default), ``"thinc"`` (THINC/WLIC,
        algebraic and smooth), ``"donor_acceptor"`` (Hirt & Nichols, the paper's) or a
        ``VOFScheme``.
      cfl_max: largest advective CFL number dt sum_c max|u_c| / dx allowed.
      viscous_max: largest viscous number dt max(nu + nu_t) / dx^2 allowed.
      stones: a ``stones.dem.DEMConfig``: stones coupled to the fluid (``coupling``); it
        turns ``solid_field`` on, the solid fraction then following the stones. Every face
        of the fluid's box that water cannot cross (no-slip, free-slip, inflow) becomes a
        contact wall of the stones: at 0 on a lower face, at ``DEMConfig.hi`` on an upper
        one (which must then be the fluid's n dx).
      coupling: a ``coupling.Coupling`` (sub-cells per cell edge, stone window); default
        ``Coupling()`` when there are stones.
      move_stones: False holds the stones where they are (the fluid force is still computed).
    """

    shape: tuple
    boundaries: tuple = ((PERIODIC, PERIODIC),) * 3
    advection: object = "auto"
    pressure_solver: object = "auto"
    les: bool = False
    van_driest: bool = False
    mixing_length: bool = False
    solid_field: bool = False
    free_surface: bool = False
    vof: object = "plic"
    cfl_max: float = 0.5
    viscous_max: float = 0.075
    stones: object = None
    coupling: object = None
    move_stones: bool = True

    def __post_init__(self):
        if self.stones is not None:
            from .coupling import Coupling
            from .stones.dem import DEMConfig
            if not isinstance(self.stones, DEMConfig):
                raise ValueError(f"Config.stones = {self.stones!r}: must be a stones.dem.DEMConfig or None")
            object.__setattr__(self, "solid_field", True)
            if self.coupling is None:
                object.__setattr__(self, "coupling", Coupling())
            if not isinstance(self.coupling, Coupling):
                raise ValueError(f"Config.coupling = {self.coupling!r}: must be a coupling.Coupling")
        shape = tuple(int(n) for n in self.shape) if _is_seq(self.shape) else None
        if shape is None or len(shape) != 3:
            raise ValueError(f"Config.shape = {self.shape!r}: must be three cell counts (nx, ny, nz)")
        object.__setattr__(self, "shape", shape)
        b = self.boundaries
        if not _is_seq(b) or len(b) != 3 or any(not _is_seq(p) or len(p) != 2 for p in b):
            raise ValueError(f"Config.boundaries = {b!r}: must be three (lower, upper) pairs of kinds")
        b = tuple(tuple(str(k) for k in p) for p in b)
        object.__setattr__(self, "boundaries", b)
        for axis, (lo, hi) in enumerate(b):
            for side, k in (("lower", lo), ("upper", hi)):
                if k not in KINDS:
                    raise ValueError(f"Config.boundaries[{_AXES[axis]}] {side} = {k!r}: valid kinds are {KINDS}")
            if (lo == PERIODIC) != (hi == PERIODIC):
                raise ValueError(
                    f"Config.boundaries[{_AXES[axis]}] = ({lo!r}, {hi!r}): periodic must be on both "
                    f"faces of an axis or on neither")
        for axis, n in enumerate(shape):
            minimum = 1 if b[axis][0] == PERIODIC else 2
            if n < minimum:
                raise ValueError(f"Config.shape[{_AXES[axis]}] = {n}: must be >= {minimum} "
                                 f"({'periodic' if minimum == 1 else 'bounded'} axis)")
        kinds = [k for p in b for k in p]
        if INFLOW in kinds and OUTFLOW not in kinds:
            raise ValueError("Config.boundaries: an inflow face needs an outflow face for the "
                             "water to leave (the pressure equation has no solution otherwise)")
        adv = self.advection
        if adv == "auto":
            adv = "koren" if self.free_surface else "central"
        object.__setattr__(self, "advection", _resolve("advection", adv, _ADVECTION, AdvectionScheme))
        object.__setattr__(self, "vof", _resolve("vof", self.vof, _VOF, VOFScheme))
        ps = self.pressure_solver
        if isinstance(ps, str):
            if ps != "auto":
                raise ValueError(f"Config.pressure_solver = {ps!r}: must be 'auto' or a PressureSolver")
            periodic = all(p == (PERIODIC, PERIODIC) for p in b)
            ps = FFTSolve() if periodic and self.constant_density else MGPCG()
        if not isinstance(ps, PressureSolver):
            raise ValueError(f"Config.pressure_solver = {ps!r}: must be 'auto' or a PressureSolver")
        if isinstance(ps, FFTSolve) and not self.constant_density:
            raise ValueError("Config.pressure_solver = FFTSolve() needs a constant density; this "
                             "scene has a variable density (solid_field or free_surface)")
        ps.check_grid(shape, b)
        object.__setattr__(self, "pressure_solver", ps)
        if self.stones is not None:
            object.__setattr__(self, "stones", _with_fluid_walls(self.stones, b))
        for name, lo, hi in (("cfl_max", 0.0, 2.0), ("viscous_max", 0.0, 1.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and lo < v <= hi):
                raise ValueError(f"Config.{name} = {v!r}: must be in ({lo}, {hi}]")

    @property
    def constant_density(self) -> bool:
        """True when rho is one number over the whole domain (no solid, no free surface)."""
        return not (self.solid_field or self.free_surface)

    @property
    def uniform_viscosity(self) -> bool:
        return self.constant_density and not self.les

    @property
    def width(self) -> int:
        """Ghost layers the momentum stencils need."""
        return max(1, self.advection.width)

    def face_shape(self, comp: int) -> tuple:
        s = list(self.shape)
        if self.boundaries[comp][0] != PERIODIC:
            s[comp] += 1
        return tuple(s)

    @property
    def face_shapes(self) -> tuple:
        return tuple(self.face_shape(c) for c in range(3))

    @property
    def inflow_faces(self) -> tuple:
        from .boundaries import FACE_NAMES
        return tuple(FACE_NAMES[a][s] for a in range(3) for s in range(2) if self.boundaries[a][s] == INFLOW)

    @property
    def wall_faces(self) -> tuple:
        return tuple((a, s) for a in range(3) for s in range(2) if self.boundaries[a][s] in WALLS)


def _with_fluid_walls(stones, boundaries):
    """The DEM config with a contact wall on every face of the fluid's box that water cannot
    cross (no-slip, free-slip and inflow faces): a lower face at 0 (the grid's origin), an
    upper face at the DEM box's upper bound (which must be the fluid's n dx there:
    ``coupling.check_stones_in_domain``); walls already given are not doubled."""
    from .stones.dem import Wall
    for axis, pair in enumerate(boundaries):
        if stones.periodic[axis] and pair != (PERIODIC, PERIODIC):
            raise ValueError(f"DEMConfig.periodic[{axis}] = True but Config.boundaries[{axis}] = {pair}: the "
                             f"stones can wrap only along an axis that is periodic for the water too")
    walls = list(stones.walls)
    for axis, pair in enumerate(boundaries):
        for side, kind in enumerate(pair):
            if kind in WALLS or kind == INFLOW:
                normal = [0.0, 0.0, 0.0]
                normal[axis] = 1.0 if side == 0 else -1.0
                wall = Wall(tuple(normal), 0.0 if side == 0 else -stones.hi[axis])
                if wall not in walls:
                    walls.append(wall)
    return dataclasses.replace(stones, walls=tuple(walls))


def _resolve(field, value, table, base):
    """A scheme given by name (a key of ``table``) or as an instance of ``base``."""
    if isinstance(value, str):
        if value not in table:
            raise ValueError(f"Config.{field} = {value!r}: valid schemes are {tuple(table)}")
        value = table[value]()
    if not isinstance(value, base):
        raise ValueError(f"Config.{field} = {value!r}: must be a scheme name or a {base.__name__}")
    return value


def _is_seq(x):
    return isinstance(x, (tuple, list))
