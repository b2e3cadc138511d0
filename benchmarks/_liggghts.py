"""The LIGGGHTS peer of the DEM throughput benchmark: run it, time it, parse its loop time.

What it measures: LIGGGHTS (3.8.0, Debian's package ``liggghts``) on the peer input
``shared/peers/liggghts_box_settle.in`` beside the project: 11,913 spheres settling in a box
with five planar walls, Hertz normal law with tangential history, dt = 1e-5 s, ``run 2000``
of warm-up then ``run 10000`` timed. Throughput is spheres x timed steps / loop time, in
sphere-steps/s, where the loop time is LIGGGHTS's own "Loop time of T on P procs for S steps
with N atoms" line of the timed run (the last such line; the first is the warm-up). Start-up,
lattice creation and the warm-up are not in it; ``wall_s`` is the whole process, for reference.

How: the input is copied into a temporary directory (LIGGGHTS may write files there), where
``liggghts -in INPUT -log none`` runs, under ``mpirun -np N`` when ``nprocs > 1`` (with
``--oversubscribe``, and ``--allow-run-as-root`` as root, when the runner is Open MPI).
``steps`` shortens the timed run by rewriting the input's last ``run`` line in that copy.
The number of spheres is the atom count of that line (checked against "Created N atoms").

When the executable (``liggghts`` or one of the ``lmp_*`` names), ``mpirun`` (for more than
one process) or the input is missing, ``run_liggghts`` returns ``{"available": False,
"reason": ...}`` instead of raising, so the benchmark can print the reason and go on; a run
that fails or prints no loop time comes back the same way, with its return code and the end
of its output.

Install (Debian 12): ``apt-get install -y --no-install-recommends liggghts`` (it brings
``openmpi-bin`` for ``mpirun`` through ``mpi-default-bin``).

Run:  python benchmarks/_liggghts.py [--nprocs 1,2] [--steps 10000]
prints one JSON object per process count.
"""
import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DEFAULT_INPUT = Path(__file__).resolve().parents[2] / "shared" / "peers" / "liggghts_box_settle.in"
EXECUTABLES = ("liggghts", "lmp_debian", "lmp_mpi", "lmp_serial", "lmp_auto", "lmp")

_LOOP = re.compile(r"Loop time of\s+(\S+)\s+on\s+(\d+)\s+procs?\s+for\s+(\d+)\s+steps"
                   r"\s+with\s+(\d+)\s+atoms")
_CREATED = re.compile(r"Created\s+(\d+)\s+atoms")
_VERSION = re.compile(r"LIGGGHTS\s*\(Version\s+(?:LIGGGHTS-\w+\s+)?([0-9][0-9.]*)")
_RUN = re.compile(r"^(\s*run\s+)(\d+)(.*)$", re.MULTILINE)


def find_executable():
    """The path of the LIGGGHTS executable on PATH, or None."""
    for name in EXECUTABLES:
        path = shutil.which(name)
        if path:
            return path
    return None


def mpirun_command(nprocs, mpirun=None):
    """``[mpirun, -np, N, ...]`` with Open MPI's root and oversubscription flags where they
    apply, or None where no ``mpirun`` is on PATH."""
    mpirun = mpirun or shutil.which("mpirun") or shutil.which("mpiexec")
    if mpirun is None:
        return None
    cmd = [mpirun, "-np", str(nprocs)]
    try:
        info = subprocess.run([mpirun, "--version"], check=False, capture_output=True,
                              text=True, timeout=30, stdin=subprocess.DEVNULL)
        open_mpi = "open mpi" in (info.stdout + info.stderr).lower()
    except (OSError, subprocess.SubprocessError):
        open_mpi = False
    if open_mpi:
        if hasattr(os, "geteuid") and os.geteuid() == 0:
            cmd.append("--allow-run-as-root")
        cmd.append("--oversubscribe")
    return cmd


def with_timed_steps(text, steps):
    """The input ``text`` with its last ``run N`` line made ``run steps``."""
    runs = list(_RUN.finditer(text))
    if not runs:
        raise ValueError("the input has no 'run N' line")
    last = runs[-1]
    return text[:last.start(2)] + str(int(steps)) + text[last.end(2):]


def parse_output(out):
    """Version, atom count and the warm-up and timed loops of a LIGGGHTS screen output.

    Returns a dict, without the timed loop's fields where no "Loop time" line was printed."""
    res = {}
    m = _VERSION.search(out)
    if m:
        res["version"] = m.group(1).rstrip(".")
    created = _CREATED.findall(out)
    if created:
        res["created_atoms"] = int(created[-1])
    loops = _LOOP.findall(out)
    if loops:
        t, procs, steps, atoms = loops[-1]
        res.update(loop_time_s=float(t), procs=int(procs), timed_steps=int(steps),
                   spheres=int(atoms))
        if len(loops) > 1:
            res.update(warmup_steps=int(loops[0][2]), warmup_loop_time_s=float(loops[0][0]))
    return res


def run_liggghts(nprocs: int = 1, *, input_path=None, steps: int | None = None,
                 timeout: float = 900.0, executable=None) -> dict:
    """Run the LIGGGHTS peer input on ``nprocs`` MPI processes and return its throughput.

    ``input_path`` defaults to ``DEFAULT_INPUT``; ``steps`` replaces the timed run's length
    (its last ``run`` line); ``timeout`` bounds the whole process in seconds. Returns
    ``{"available": True, "version", "nprocs", "spheres", "timed_steps", "loop_time_s",
    "sphere_steps_per_s", "warmup_steps", "warmup_loop_time_s", "wall_s", "command",
    "input"}`` or ``{"available": False, "reason": ...}``."""
    nprocs = int(nprocs)
    if nprocs < 1:
        raise ValueError(f"nprocs must be at least 1, not {nprocs}")
    input_path = Path(input_path) if input_path is not None else DEFAULT_INPUT
    if not input_path.is_file():
        return {"available": False, "reason": f"peer input {input_path} not found"}
    exe = executable or find_executable()
    if exe is None:
        return {"available": False,
                "reason": "no LIGGGHTS executable on PATH (looked for " + ", ".join(EXECUTABLES)
                + "); install it with: apt-get install -y --no-install-recommends liggghts"}
    cmd = []
    if nprocs > 1:
        cmd = mpirun_command(nprocs)
        if cmd is None:
            return {"available": False,
                    "reason": f"mpirun not found: needed for {nprocs} processes "
                              "(apt-get install -y openmpi-bin)"}
    text = input_path.read_text()
    if steps is not None:
        text = with_timed_steps(text, steps)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    with tempfile.TemporaryDirectory(prefix="liggghts_") as tmp:
        local = Path(tmp) / input_path.name
        local.write_text(text)
        cmd = cmd + [exe, "-in", local.name, "-log", "none"]
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(cmd, check=False, cwd=tmp, capture_output=True, text=True,
                                  timeout=timeout, stdin=subprocess.DEVNULL, env=env)
        except subprocess.TimeoutExpired:
            return {"available": False, "reason": f"LIGGGHTS ran past its {timeout} s timeout",
                    "command": cmd}
        except OSError as e:
            return {"available": False, "reason": f"could not start LIGGGHTS: {e}",
                    "command": cmd}
        wall = time.perf_counter() - t0
    out = proc.stdout + proc.stderr
    parsed = parse_output(out)
    if proc.returncode != 0 or "loop_time_s" not in parsed:
        why = (f"LIGGGHTS exited with {proc.returncode}" if proc.returncode != 0
               else "LIGGGHTS printed no 'Loop time of ...' line")
        return {"available": False, "reason": why, "returncode": proc.returncode,
                "command": cmd, "output_tail": out[-2000:]}
    created = parsed.pop("created_atoms", parsed["spheres"])
    procs = parsed.pop("procs")
    if created != parsed["spheres"] or procs != nprocs:
        return {"available": False, "command": cmd, "output_tail": out[-2000:],
                "reason": f"unexpected run: {created} atoms created, {parsed['spheres']} in the "
                          f"loop, {procs} procs for nprocs={nprocs}"}
    res = {"available": True, "version": parsed.get("version"), "nprocs": nprocs,
           "spheres": parsed["spheres"], "timed_steps": parsed["timed_steps"],
           "loop_time_s": parsed["loop_time_s"]}
    res["sphere_steps_per_s"] = res["spheres"] * res["timed_steps"] / res["loop_time_s"]
    res.update({k: parsed[k] for k in ("warmup_steps", "warmup_loop_time_s") if k in parsed})
    res.update(wall_s=wall, command=cmd, input=str(input_path))
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nprocs", default="1,2", help="comma-separated process counts")
    ap.add_argument("--steps", type=int, default=None, help="timed steps (default: the input's)")
    ap.add_argument("--input", default=None, help=f"peer input (default: {DEFAULT_INPUT})")
    args = ap.parse_args(argv)
    ok = True
    for n in (int(s) for s in args.nprocs.split(",") if s.strip()):
        res = run_liggghts(n, input_path=args.input, steps=args.steps)
        print(json.dumps(res), flush=True)
        ok = ok and res["available"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
