"""How XLA compiles for the CPU: a shorter compile where the installed XLA allows it.

No equation of the paper lives here; this is the build of the program, not its physics.

XLA's CPU backend emits its fused loops through MLIR fusion emitters by default. Its older
elemental emitters, which ``--xla_cpu_use_fusion_emitters=false`` selects, compile this
project's programs faster (2-core AMD EPYC, jaxlib 0.10.2, ``benchmarks/compile_time.py``: a
scene's set-up, many small programs, 1.3 times; the coupled step 1.1 to 1.2 times; six of the
heaviest tests 151-164 s against 108-112 s), run the DEM faster (the LIGGGHTS box 1.4 times)
and a channel step at 0.02 m cells as fast, but the cloud reach at 0.01 m cells about 15 %
slower a step (README, Benchmarks; ``STONEJAX_XLA_DEFAULT=1`` opts out), and give
results that differ from the default's at round-off only (float32 fields after 40 channel
steps: 2.6e-6 m/s of 3.5 m/s). XLA aborts a process whose ``XLA_FLAGS``
names a flag it does not know, and newer XLA releases retire the older emitters, so the flag
is tried in a child process first and added only where that child starts.

The flag only acts where it is in ``XLA_FLAGS`` before JAX starts its backend (the first
array or compile of the process); set afterwards it still reaches child processes (notebook
kernels, subprocesses). It concerns the CPU compiler alone: programs for a GPU are unchanged.

XLA's CPU multi-output fusion (``--xla_backend_extra_options=xla_cpu_use_multi_output_fusion``)
is not set: it makes the DEM alone 1.2-2.3 times faster but the coupled step 4 times slower
and its compile 5.6 times longer (README, Benchmarks).

``use_compilation_cache`` turns on JAX's persistent compilation cache: each compiled program
is stored on disk and the next process that needs the same program (the same scene's grid,
dtype, flags and JAX version; parameter values are arguments, not part of it) loads it instead
of compiling it. The cache is per user, one folder per CPU (its feature flags): XLA's CPU code
is built for the host's instruction set. A program read from it is the program that was
compiled, so results are bitwise those of a fresh compile. JAX trusts what it reads there:
the folder is created private to the user. Filling an empty cache slows the compiles that
fill it (the demo 55 s against 51-53 s; the default test run 1261 s against 981 s, so the
tests do not use it); a filled one spares most of them (the demo 18 s against 24-25 s).
"""
from __future__ import annotations

import hashlib
import os
import pathlib
import platform
import subprocess
import sys

FAST_CPU_COMPILE = "--xla_cpu_use_fusion_emitters=false"
_NAME = FAST_CPU_COMPILE.split("=")[0]
OPT_OUT = "STONEJAX_XLA_DEFAULT"        # set to 1 to keep XLA's own default emitters
CACHE = "STONEJAX_CACHE_DIR"            # the compilation cache's folder; empty or "off": no cache
CACHE_MAX_BYTES = 2 << 30               # above this the oldest entries are removed, down to 3/4 of it
CACHE_MIN_COMPILE_SECS = 0.0            # programs that compiled in less are not stored


def xla_accepts(flags: str, environ=None, timeout: float = 120.0) -> bool:
    """Whether a Python process with ``XLA_FLAGS=flags`` (and otherwise ``environ``, default
    ``os.environ``) starts JAX's CPU backend."""
    env = dict(os.environ if environ is None else environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu")
    try:
        done = subprocess.run([sys.executable, "-c", "import jax; jax.devices()"], env=env,
                              capture_output=True, timeout=timeout)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return done.returncode == 0


def use_fast_cpu_compile(environ=None) -> bool:
    """Add ``FAST_CPU_COMPILE`` to ``XLA_FLAGS`` in ``environ`` (default ``os.environ``) where
    XLA accepts it. Leaves ``XLA_FLAGS`` as it is where it already names the flag (the user's
    choice, or an earlier call) or where ``STONEJAX_XLA_DEFAULT=1``. Returns whether the flag
    is in ``XLA_FLAGS`` on return."""
    environ = os.environ if environ is None else environ
    flags = environ.get("XLA_FLAGS", "")
    if _NAME in flags:
        return FAST_CPU_COMPILE in flags.split()
    if environ.get(OPT_OUT) == "1":
        return False
    joined = f"{flags} {FAST_CPU_COMPILE}".strip()
    if not xla_accepts(joined, environ):
        return False
    environ["XLA_FLAGS"] = joined
    return True


def _cpu_tag() -> str:
    """A short hash of the host CPU's model and feature flags (Linux: /proc/cpuinfo)."""
    text = f"{platform.machine()} {platform.processor()}"
    try:
        lines = pathlib.Path("/proc/cpuinfo").read_text().splitlines()
        text += "".join(sorted({ln for ln in lines if ln.startswith(("model name", "flags", "Features"))}))
    except OSError:
        pass
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def cache_dir(environ=None) -> pathlib.Path | None:
    """The compilation cache's folder for this CPU: ``STONEJAX_CACHE_DIR`` (None where it is
    empty or "off"), else ``$XDG_CACHE_HOME/stonejax/jax`` (``~/.cache`` without it), each
    with a sub-folder ``cpu-<hash>``."""
    environ = os.environ if environ is None else environ
    root = environ.get(CACHE)
    if root is not None and root.strip().lower() in ("", "off"):
        return None
    if root is None:
        base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        root = os.path.join(base, "stonejax", "jax")
    return pathlib.Path(root) / f"cpu-{_cpu_tag()}"


def trim_cache(path, max_bytes: int = CACHE_MAX_BYTES) -> int:
    """Remove the oldest files of the cache folder ``path`` (by modification time) while it
    holds more than ``max_bytes``, down to 3/4 of it. Returns the bytes removed."""
    files = []
    for f in pathlib.Path(path).iterdir():
        try:
            st = f.stat()
        except OSError:
            continue
        if f.is_file():
            files.append((st.st_mtime, st.st_size, f))
    total = sum(size for _, size, _ in files)
    removed = 0
    if total <= max_bytes:
        return 0
    for _, size, f in sorted(files, key=lambda e: e[0]):
        if total - removed <= 0.75 * max_bytes:
            break
        try:
            f.unlink()
            removed += size
        except OSError:
            pass
    return removed


def use_compilation_cache(environ=None) -> pathlib.Path | None:
    """Turn on JAX's persistent compilation cache in ``cache_dir(environ)`` for this process
    and its children (``environ``, default ``os.environ``: ``JAX_COMPILATION_CACHE_DIR``, and
    the programs that compiled in ``CACHE_MIN_COMPILE_SECS`` or more stored, unless the user's
    ``JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS`` says otherwise); where JAX is already imported its
    config is set too, which acts where nothing has been compiled yet. Leaves a cache the
    user set (``JAX_COMPILATION_CACHE_DIR``) as it is, and turns none on where
    ``STONEJAX_CACHE_DIR`` is empty or "off" or the folder cannot be made. Trims the folder
    to ``CACHE_MAX_BYTES``. Returns the folder in use (None: none)."""
    environ = os.environ if environ is None else environ
    if environ.get("JAX_COMPILATION_CACHE_DIR"):
        return pathlib.Path(environ["JAX_COMPILATION_CACHE_DIR"])
    path = cache_dir(environ)
    if path is None:
        return None
    try:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        if not os.access(path, os.W_OK | os.X_OK):
            return None
        trim_cache(path)
    except OSError:
        return None
    environ["JAX_COMPILATION_CACHE_DIR"] = str(path)
    environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", str(CACHE_MIN_COMPILE_SECS))
    environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "-1")
    if environ is os.environ and "jax" in sys.modules:
        import jax

        jax.config.update("jax_compilation_cache_dir", str(path))
        jax.config.update("jax_persistent_cache_min_compile_time_secs",
                          float(environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))
        jax.config.update("jax_persistent_cache_min_entry_size_bytes",
                          int(environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"]))
    return path
