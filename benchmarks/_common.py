"""Shared pieces of the benchmark scripts: the device record, the scan of a step and its
timing, and the chart's figure."""
import os
import time

import jax


def device():
    """The device the run used and the XLA flags it compiled under, for the JSON record."""
    dev = jax.devices()[0]
    return {"kind": dev.device_kind, "platform": dev.platform, "cpu_count": os.cpu_count(),
            "xla_flags": os.environ.get("XLA_FLAGS", "")}


def scan_of(step, steps):
    """``run(state, params)``: a jitted scan of ``steps`` calls of ``step``."""
    # params an argument, not a constant of the program: XLA would fold a scene's tables into it
    return jax.jit(lambda s, p: jax.lax.scan(lambda c, _: (step(c, p), None), s, None, length=steps)[0])


def time_scan(step, state, params, steps, repeats=1):
    """(compile s, run s, final state) of a jitted scan of ``steps`` calls of ``step``: the
    first call's time less the second's (compilation), and the best of ``repeats`` further
    calls (the run), each timed to ``block_until_ready``; each call starts from the last's
    state."""
    run = scan_of(step, steps)
    t0 = time.perf_counter()
    out = run(state, params)
    jax.block_until_ready(out)
    first = time.perf_counter() - t0
    walls = []
    for _ in range(max(int(repeats), 1)):
        t0 = time.perf_counter()
        out = run(out, params)
        jax.block_until_ready(out)
        walls.append(time.perf_counter() - t0)
    return first - walls[0], min(walls), out


def figure():
    """A matplotlib (figure, axes) for a chart, or None where matplotlib is not installed."""
    try:
        import matplotlib
    except ImportError:
        print("matplotlib not installed: no chart (pip install '.[bench]')")
        return None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt.subplots(figsize=(6, 4.5))


def save(fig, ax, out, name):
    """Legend, layout, and the PNG ``name`` in the folder ``out``."""
    ax.legend()
    fig.tight_layout()
    os.makedirs(out, exist_ok=True)
    fig.savefig(os.path.join(out, name), dpi=120)
