"""How XLA compiles for the CPU: a shorter compile where the installed XLA allows it.

No equation of the paper lives here; this is the build of the program, not its physics.

XLA's CPU backend emits its fused loops through MLIR fusion emitters by default. Its older
elemental emitters, which ``--xla_cpu_use_fusion_emitters=false`` selects, compile this
project's programs faster at the same run time (2-core AMD EPYC, jaxlib 0.10.2,
``benchmarks/compile_time.py``: a scene's set-up, many small programs, 1.3 times; the coupled
step 1.1 to 1.2 times; six of the heaviest tests 151-164 s against 108-112 s), and give
results that differ from the default's at round-off only (float32 fields after 40 channel
steps: 2.6e-6 m/s of 3.5 m/s). XLA aborts a process whose ``XLA_FLAGS``
names a flag it does not know, and newer XLA releases retire the older emitters, so the flag
is tried in a child process first and added only where that child starts.

The flag only acts where it is in ``XLA_FLAGS`` before JAX starts its backend (the first
array or compile of the process); set afterwards it still reaches child processes (notebook
kernels, subprocesses). It concerns the CPU compiler alone: programs for a GPU are unchanged.
"""
from __future__ import annotations

import os
import subprocess
import sys

FAST_CPU_COMPILE = "--xla_cpu_use_fusion_emitters=false"
_NAME = FAST_CPU_COMPILE.split("=")[0]
OPT_OUT = "STONEJAX_XLA_DEFAULT"        # set to 1 to keep XLA's own default emitters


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
