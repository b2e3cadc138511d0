import os
import pathlib

import jax
import pytest

from stonejax.xla_flags import use_fast_cpu_compile

use_fast_cpu_compile()          # before any array: the many small programs of the tests compile faster on the CPU
jax.config.update("jax_enable_x64", True)

SHARED = pathlib.Path(__file__).resolve().parents[1].parent / "shared"


@pytest.fixture
def shared_data():
    """Path to ../shared/data; skips the test where the folder is absent."""
    d = pathlib.Path(os.environ.get("STONEJAX_SHARED", SHARED)) / "data"
    if not d.is_dir():
        pytest.skip(f"reference data folder {d} is absent")
    return d
