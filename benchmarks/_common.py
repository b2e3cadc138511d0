"""Shared pieces of the benchmark scripts: the device record and the chart's figure."""
import os

import jax


def device():
    """The device the run used, for the JSON record."""
    dev = jax.devices()[0]
    return {"kind": dev.device_kind, "platform": dev.platform, "cpu_count": os.cpu_count()}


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
