"""Error bits carried as data inside jit, and their host-side messages.

A step never raises inside a compiled program: it sets bits of ``State.errors`` and
records the first step at which a bit was set (``State.error_step``) together with the
time step that would have been stable there (``State.dt_stable``). The host checks the
bits between chunks of a rollout (``stonejax.rollout``) and raises
:class:`SimulationError` with the cause, the step and the remedy.

No equation of the paper lives here; the bits guard the explicit scheme of (2) (CFL and
viscous limits), the SMAC pressure solve, the free surface of (6) against an open top, and the
DEM of (8)-(15).
"""
from __future__ import annotations

import numpy as np

CFL = 1 << 0
VISCOUS = 1 << 1
PRESSURE_NOT_CONVERGED = 1 << 2
NAN = 1 << 3
DEM_DT = 1 << 4
NEIGHBOR_OVERFLOW = 1 << 5
STONE_LEFT_DOMAIN = 1 << 6
LIGHT_STONE = 1 << 7
POROUS_STONE = 1 << 8
SURFACE_AT_TOP = 1 << 9

_MESSAGES = {
    CFL: ("advective CFL number above the configured limit (Config.cfl_max)",
          "reduce dt to at most {dt_stable:.4g} s"),
    VISCOUS: ("viscous stability number nu dt / dx^2 above the configured limit "
              "(Config.viscous_max)",
              "reduce dt to at most {dt_stable:.4g} s"),
    PRESSURE_NOT_CONVERGED: ("pressure solve did not reach its tolerance within max_iter",
                             "raise max_iter, loosen rtol, or use the multigrid-preconditioned CG"),
    NAN: ("NaN or Inf in the velocity field",
          "the run diverged; reduce dt (stable estimate {dt_stable:.4g} s)"),
    DEM_DT: ("DEM substep above the configured fraction of the critical contact time step",
             "raise DEMConfig.n_sub (stones.dem.substeps_for gives the count) or lower E"),
    NEIGHBOR_OVERFLOW: ("neighbour list overflow (more partners than DEMConfig.max_neighbors or "
                        "bed_neighbors, or more spheres in a cell than cell_capacity)",
                        "stones.dem.run and stonejax run grow the capacities and rerun the chunk (up to 8 "
                        "times); or size them with stones.dem.fit_config"),
    STONE_LEFT_DOMAIN: ("a stone left the domain", "enlarge the domain or retire stones at the outlet"),
    LIGHT_STONE: ("a stone lighter than Coupling.min_density_ratio times the water: the explicit fluid "
                  "force makes its velocity oscillate after release (README, light stones)",
                  "model it as a heavier stone, or lower Coupling.min_density_ratio knowingly"),
    POROUS_STONE: ("the flow relative to a stone crosses more than Coupling.max_merge_cells cells in the relaxed merge's time "
                   "c dx^2 / nu (c = Coupling.merge_viscous): the stones' diffuse surface turns porous and the "
                   "drag falls (README, settling)",
                   "refine dx, or use the merge (5) once per step (Coupling.merge_viscous = 0)"),
    SURFACE_AT_TOP: ("the free surface reached the open top of the domain (a cell of its top layer more than "
                     "half water): the top face holds the atmosphere's pressure, so water leaves through it and "
                     "the air left over the surface is squeezed into jets",
                     "raise the domain over the water (a channel scene's [channel] air, the depth of air as a "
                     "fraction of the water's)"),
}


def describe(bits: int) -> list[str]:
    """Names of the causes set in ``bits``."""
    return [msg for bit, (msg, _) in _MESSAGES.items() if bits & bit]


def speed_peaks(state, dx) -> str:
    """Where each velocity component of ``state`` peaks, on the host: its largest |u_c| [m/s],
    the face's position [m] and, with a free surface, the liquid fraction there (the mean of
    the two cells beside the face), so a CFL error says whether the water or the air above it
    set the limit. An empty string where the field is not finite (the NaN bit says so)."""
    dx = float(dx)
    f = None if state.f is None else np.asarray(state.f, float)
    parts = []
    for c, name in enumerate("uvw"):
        u = np.abs(np.asarray(state.u[c], float))
        if not np.all(np.isfinite(u)):
            return ""
        idx = np.unravel_index(int(np.argmax(u)), u.shape)
        pos = [(i + (0.0 if d == c else 0.5)) * dx for d, i in enumerate(idx)]
        text = f"|{name}| {u[idx]:.3g} m/s at ({pos[0]:.3g}, {pos[1]:.3g}, {pos[2]:.3g}) m"
        if f is not None:
            n = f.shape[c]             # n faces on a periodic axis (face 0 wraps), n + 1 otherwise
            if u.shape[c] == n:
                cells = [(idx[c] - 1) % n, idx[c]]
            else:
                cells = [max(idx[c] - 1, 0), min(idx[c], n - 1)]
            liquid = np.mean([f[tuple(k if d == c else idx[d] for d in range(3))] for k in cells])
            text += f" in {'water' if liquid >= 0.5 else 'air'} (liquid fraction {liquid:.2f})"
        parts.append(text)
    return "; ".join(parts)


def water_at_top(state, dx) -> str:
    """How many cells of the top layer of ``state`` are more than half water, and where the
    fullest lies (its centre's x and y [m]), on the host: the SURFACE_AT_TOP check's finding."""
    top = np.asarray(state.f, float)[:, :, -1]
    i, j = np.unravel_index(int(np.argmax(top)), top.shape)
    return (f"at step {int(state.step)}: {int((top > 0.5).sum())} of {top.size} top cells more than half water, "
            f"the fullest ({top[i, j]:.2f}) at x = {(i + 0.5) * float(dx):.3g} m, y = {(j + 0.5) * float(dx):.3g} m")


class SimulationError(RuntimeError):
    """Raised on the host when a rollout chunk set an error bit.

    Attributes:
      bits: the error bitmask.
      step: the first step at which an error bit was set.
      dt_stable: the largest time step that the stability limits allowed at that step [s].
      last_good_state: the state at the start of the chunk in which the error occurred.
      where: for the CFL bit, where the velocity components peaked at the end of the failing
        chunk, or at its start where the field was no longer finite at its end
        (``speed_peaks``); empty otherwise.
      top: for the SURFACE_AT_TOP bit, how many top cells hold water at the chunk's end and
        where the fullest is (``water_at_top``); empty otherwise.
    """

    def __init__(self, bits: int, step: int, dt_stable: float, last_good_state=None, where: str = "",
                 top: str = ""):
        self.bits, self.step, self.dt_stable = int(bits), int(step), float(dt_stable)
        self.last_good_state, self.where, self.top = last_good_state, where, top
        lines = []
        for bit, (msg, remedy) in _MESSAGES.items():
            if bits & bit:
                lines.append(f"{msg}; remedy: {remedy.format(dt_stable=dt_stable)}")
        tail = (f" (velocity peaks {where})" if where else "") + (f" ({top})" if top else "")
        super().__init__(f"simulation stopped at step {self.step}: " + "; ".join(lines) + tail)

    @classmethod
    def from_state(cls, new, last_good_state, dx):
        """The error of a chunk that ended in ``new`` after starting from ``last_good_state``."""
        bits = int(new.errors)
        where = ""
        if bits & CFL:       # at the chunk's end; at its start where the field ran to NaN by then
            for state in (new, last_good_state):
                text = "" if state is None else speed_peaks(state, dx)
                if text:
                    where = f"at step {int(state.step)}: {text}"
                    break
        top = water_at_top(new, dx) if bits & SURFACE_AT_TOP else ""
        return cls(bits, int(new.error_step), float(new.dt_stable), last_good_state=last_good_state, where=where,
                   top=top)
