"""LIGGGHTS on the oblique wall impact of Kharaz, Gorham & Salman (2001): the peer's Hertz-Mindlin.

Why: ``stonejax`` has its own Hertz-Mindlin contact; this runs LIGGGHTS (3.8.0, Debian's
package ``liggghts``) on the same single-sphere experiment, so that our rebound numbers can be
set beside the peer's and beside the measurements in ``stonejax/data/kharaz2001_oblique_impact.csv``.

The case: one alumina sphere (D = 5 mm, density 4000 kg/m^3, E = 380 GPa, Poisson 0.23) hits a
flat glass wall (E = 70 GPa, Poisson 0.25) at 3.9 m/s, ``theta`` degrees from the wall normal;
friction 0.092, coefficient of restitution 0.98, no gravity, no initial spin.

What LIGGGHTS runs, per angle (one process each, in its own temporary directory, as
``liggghts -in impact.in -log none``): ``pair_style gran model hertz tangential T`` and
``fix wall/gran model hertz tangential T primitive type 2 zplane 0.0`` with ``T`` the
``tangential`` argument (``history``: Mindlin's elastic tangential spring capped by Coulomb;
``no_history``: viscous tangential damping capped by Coulomb). Two atom types hold the two
materials (type 1 the sphere, type 2 the wall) in the ``peratomtype`` properties; restitution and
friction are ``peratomtypepair 2`` with every entry 0.98 and 0.092. ``hard_particles yes`` lets
E exceed LIGGGHTS's 1 GPa guard in SI units. The sphere starts with its centre at z = r + 0.1 um,
velocity (3.9 sin theta, 0, -3.9 cos theta), and ``fix nve/sphere`` integrates it for
3 t_c (plus the time to close the gap), where t_c = 2.868 (m^2 / (R E*^2 v))^(1/5) is Hertz's
contact time (R = r, m the sphere's mass, 1/E* = (1 - nu1^2)/E1 + (1 - nu2^2)/E2; about
12.8 us here). The default step is t_c / 200 (about 6.4e-8 s). The final vx, vz, omega_y and
the gap z - r come back through ``print``.

Results: e_t = |vx_out| / vx_in, e_n = -vz_out / vz_in (positive for a rebound), rebound angle =
atan(|vx_out| / vz_out) in degrees, omega = |omega_y| in rad/s; the signed vx_out and omega_y
are kept too (``vx_out`` < 0 would be a reversal of the tangential velocity). A run whose sphere
is still touching the wall or moving towards it at the end raises.

When no LIGGGHTS executable is found, ``liggghts_oblique_impact`` returns ``{"available":
False, "reason": ...}``; a run that fails (error, no result line) raises ``RuntimeError``
with the end of its output.

Run:  python benchmarks/_liggghts_impact.py [--tangential history|no_history] [--dt 6e-8]
      [--angles 2.0275,3.9282]
prints a table, with the experiment's value beside where the CSV holds one within 0.6 degree.
"""
import argparse
import math
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
from _liggghts import _VERSION, EXECUTABLES, find_executable

# Kharaz, Gorham & Salman (2001): the CSV's angles, then those of its omega curve.
ANGLES_DEG = (2.0275, 3.9282, 9.6304, 20.0845, 30.2218, 39.3031, 49.5459, 59.8416,
              6.0, 11.0, 21.0, 31.0, 39.0, 50.0, 60.0)
DIAMETER = 0.005
DENSITY = 4000.0
E_SPHERE, NU_SPHERE = 380e9, 0.23
E_WALL, NU_WALL = 70e9, 0.25
SPEED = 3.9
FRICTION = 0.092
RESTITUTION = 0.98
GAP = 1e-7
CSV = Path(__file__).resolve().parents[1] / "stonejax" / "data" / "kharaz2001_oblique_impact.csv"

_RESULT = re.compile(r"^IMPACT_RESULT\s+(\S+)\s+(\S+)\s+(\S+)\s+(\S+)\s*$", re.MULTILINE)

_INPUT = """\
atom_style granular
atom_modify map array
boundary f f f
newton off
communicate single vel yes
units si
hard_particles yes
region reg block -0.02 0.02 -0.02 0.02 -0.01 0.03 units box
create_box 2 reg
neighbor 0.001 bin
neigh_modify delay 0
fix m1 all property/global youngsModulus peratomtype {e1:.10g} {e2:.10g}
fix m2 all property/global poissonsRatio peratomtype {nu1:.10g} {nu2:.10g}
fix m3 all property/global coefficientRestitution peratomtypepair 2 {e:.10g} {e:.10g} {e:.10g} {e:.10g}
fix m4 all property/global coefficientFriction peratomtypepair 2 {mu:.10g} {mu:.10g} {mu:.10g} {mu:.10g}
pair_style gran model hertz tangential {tangential}
pair_coeff * *
timestep {dt:.10g}
fix wall all wall/gran model hertz tangential {tangential} primitive type 2 zplane 0.0
create_atoms 1 single 0.0 0.0 {z0:.12g} units box
set atom 1 type 1 diameter {d:.10g} density {rho:.10g}
velocity all set {vx:.15g} 0.0 {vz:.15g} units box
fix integr all nve/sphere
variable vxo equal vx[1]
variable vzo equal vz[1]
variable wyo equal omegay[1]
variable gap equal z[1]-{r:.12g}
thermo {steps}
thermo_style custom step atoms ke
run {steps}
print "IMPACT_RESULT ${{vxo}} ${{vzo}} ${{wyo}} ${{gap}}"
"""


def sphere_mass():
    return DENSITY * math.pi / 6.0 * DIAMETER ** 3


def effective_modulus():
    """E* of the sphere-wall pair: 1/E* = (1 - nu1^2)/E1 + (1 - nu2^2)/E2."""
    return 1.0 / ((1.0 - NU_SPHERE ** 2) / E_SPHERE + (1.0 - NU_WALL ** 2) / E_WALL)


def contact_time(speed=SPEED):
    """Hertz's contact time 2.868 (m^2 / (R E*^2 v))^(1/5), R = r, v the normal speed."""
    m, r, e_star = sphere_mass(), DIAMETER / 2.0, effective_modulus()
    return 2.868 * (m ** 2 / (r * e_star ** 2 * speed)) ** 0.2


def impact_input(angle_deg, dt, steps, tangential="history"):
    """The LIGGGHTS input for one impact at ``angle_deg`` from the wall normal."""
    th = math.radians(angle_deg)
    r = DIAMETER / 2.0
    return _INPUT.format(
        e1=E_SPHERE, e2=E_WALL, nu1=NU_SPHERE, nu2=NU_WALL, e=RESTITUTION, mu=FRICTION,
        tangential=tangential, dt=dt, z0=r + GAP, d=DIAMETER, rho=DENSITY,
        vx=SPEED * math.sin(th), vz=-SPEED * math.cos(th), r=r, steps=steps)


def _run_one(executable, text, timeout):
    with tempfile.TemporaryDirectory(prefix="liggghts_impact_") as tmp:
        path = Path(tmp) / "impact.in"
        path.write_text(text)
        proc = subprocess.run([executable, "-in", path.name, "-log", "none"], cwd=tmp,
                              check=False, capture_output=True, text=True, timeout=timeout,
                              stdin=subprocess.DEVNULL)
    out = proc.stdout + proc.stderr
    found = _RESULT.findall(out)
    if proc.returncode != 0 or not found or "ERROR" in out:
        raise RuntimeError(f"LIGGGHTS run failed (return code {proc.returncode}):\n{out[-3000:]}")
    version = _VERSION.search(out)
    return [float(x) for x in found[-1]], version.group(1) if version else None


def liggghts_oblique_impact(angles_deg, *, dt=None, tangential="history", executable=None,
                            timeout=300):
    """Run LIGGGHTS on Kharaz's oblique impact at each angle (degrees from the wall normal).

    ``dt`` defaults to t_c / 200; ``tangential`` is LIGGGHTS's tangential model (``history``
    or ``no_history``); ``executable`` defaults to the first of ``EXECUTABLES`` on PATH.
    Returns a dict of numpy arrays ``angle_deg, e_t, e_n, rebound_angle_deg, omega_rad_s``
    (plus the signed ``vx_out, vz_out, omega_y`` and the run's ``dt, steps, t_c,
    tangential, version``), or ``{"available": False, "reason": ...}`` without LIGGGHTS.
    """
    executable = executable or find_executable()
    if executable is None or shutil.which(executable) is None:
        return {"available": False,
                "reason": f"no LIGGGHTS executable found (tried {executable or EXECUTABLES})"}
    t_c = contact_time(SPEED)
    dt = float(dt) if dt is not None else t_c / 200.0
    steps = math.ceil((3.0 * t_c + GAP / SPEED) / dt)
    angles = np.asarray(angles_deg, dtype=float).reshape(-1)
    rows, version = [], None
    for angle in angles:
        (vx, vz, wy, gap), version = _run_one(
            executable, impact_input(angle, dt, steps, tangential), timeout)
        if not (gap > 0.0 and vz > 0.0):
            raise RuntimeError(f"contact not over after {steps} steps at {angle} deg "
                               f"(gap {gap:.3g} m, vz {vz:.3g} m/s)")
        rows.append((vx, vz, wy))
    vx_out, vz_out, omega_y = (np.array(c, dtype=float) for c in zip(*rows)) if rows else (
        np.zeros(0), np.zeros(0), np.zeros(0))
    th = np.radians(angles)
    vx_in, vz_in = SPEED * np.sin(th), -SPEED * np.cos(th)
    with np.errstate(divide="ignore", invalid="ignore"):
        e_t = np.where(vx_in > 0.0, np.abs(vx_out) / vx_in, np.nan)
    return {
        "available": True,
        "angle_deg": angles,
        "e_t": e_t,
        "e_n": -vz_out / vz_in,
        "rebound_angle_deg": np.degrees(np.arctan2(np.abs(vx_out), vz_out)),
        "omega_rad_s": np.abs(omega_y),
        "vx_out": vx_out, "vz_out": vz_out, "omega_y": omega_y,
        "dt": dt, "steps": steps, "t_c": t_c, "tangential": tangential,
        "executable": executable, "version": version,
    }


def experiment(path=CSV):
    """The CSV's rows as {quantity: [(angle_deg, value), ...]}."""
    data = {}
    if not Path(path).exists():
        return data
    for line in Path(path).read_text().splitlines():
        if line.startswith(("#", "quantity")) or not line.strip():
            continue
        q, a, v = line.split(",")
        data.setdefault(q, []).append((float(a), float(v)))
    return data


def _nearest(data, quantity, angle, tol=0.6):
    best = min(data.get(quantity, []), key=lambda av: abs(av[0] - angle), default=None)
    return best[1] if best is not None and abs(best[0] - angle) <= tol else None


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tangential", default="history", help="history or no_history")
    ap.add_argument("--dt", type=float, default=None, help="time step in s (default t_c/200)")
    ap.add_argument("--angles", default=None, help="comma-separated angles in degrees")
    ap.add_argument("--executable", default=None)
    args = ap.parse_args()
    angles = ([float(a) for a in args.angles.split(",")] if args.angles
              else sorted(ANGLES_DEG))
    res = liggghts_oblique_impact(angles, dt=args.dt, tangential=args.tangential,
                                  executable=args.executable)
    if not res["available"]:
        print("LIGGGHTS not available:", res["reason"])
        return
    exp = experiment()
    print(f"LIGGGHTS {res['version']}  tangential {res['tangential']}  t_c = {res['t_c']:.4g} s"
          f"  dt = {res['dt']:.4g} s  steps = {res['steps']}")
    print("(exp) = Kharaz et al. 2001, nearest CSV angle within 0.6 deg")

    def cell(val, quantity, angle, fmt):
        ref = _nearest(exp, quantity, angle)
        return f"{val:{fmt}} ({'-' if ref is None else format(ref, fmt)})"

    print(f"{'angle':>8} {'e_t (exp)':>17} {'rebound deg (exp)':>19} {'omega rad/s (exp)':>19}"
          f" {'e_n':>7} {'vx_out':>9}")
    for i, a in enumerate(res["angle_deg"]):
        print(f"{a:8.4f} {cell(res['e_t'][i], 'e_t', a, '.4f'):>17}"
              f" {cell(res['rebound_angle_deg'][i], 'rebound_angle_deg', a, '.3f'):>19}"
              f" {cell(res['omega_rad_s'][i], 'omega_rad_s', a, '.1f'):>19}"
              f" {res['e_n'][i]:7.4f} {res['vx_out'][i]:9.5f}")


if __name__ == "__main__":
    main()
