"""Trajectory charts as PNG: side view (x-z) above plan view (x-y) of every stone, the
paper's Figures 11-12. With matplotlib installed the chart has axes and labels; without it a
plain raster (``io.png``) is drawn, one colour per stone, each panel scaled to the data with
equal axes, so the command line needs nothing beyond the package's dependencies.
"""
from __future__ import annotations

import numpy as np

from .png import write_png

_COLOURS = np.array([[31, 119, 180], [214, 39, 40], [44, 160, 44], [148, 103, 189], [255, 127, 14],
                     [23, 190, 207], [140, 86, 75], [227, 119, 194]], np.uint8)


def trajectory_png(path, t, stone, x, *, title=None):
    """Write the chart of positions ``x`` (N, 3) [m] of stones ``stone`` (N,) at times ``t``."""
    t, stone, x = np.asarray(t, float), np.asarray(stone, int), np.asarray(x, float)
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return _raster(path, t, stone, x)
    fig, ax = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for k in np.unique(stone):
        m = stone == k
        order = np.argsort(t[m])
        ax[0].plot(x[m, 0][order], x[m, 2][order], lw=1, label=f"stone {k}")
        ax[1].plot(x[m, 0][order], x[m, 1][order], lw=1)
    ax[0].set_ylabel("z [m]")
    ax[1].set_ylabel("y [m]")
    ax[1].set_xlabel("x [m]")
    ax[0].set_title(title or "trajectories: side view (x-z) and plan view (x-y)")
    if len(np.unique(stone)) <= 8:
        ax[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _raster(path, t, stone, x, width=900, height=300, pad=12):
    panels = []
    for a in (2, 1):
        img = np.full((height, width, 3), 255, np.uint8)
        img[[0, -1], :] = 120
        img[:, [0, -1]] = 120
        lo = np.array([x[:, 0].min(), x[:, a].min()])
        span = np.maximum(np.array([x[:, 0].max(), x[:, a].max()]) - lo, 1e-12)
        s = min((width - 2 * pad) / span[0], (height - 2 * pad) / span[1])
        for i, k in enumerate(np.unique(stone)):
            m = stone == k
            p = x[m][np.argsort(t[m])][:, [0, a]]
            for p0, p1 in zip(p[:-1], p[1:]):
                n = int(max(2, np.abs(p1 - p0).max() * s * 2))
                for w in np.linspace(0.0, 1.0, n):
                    q = (p0 + w * (p1 - p0) - lo) * s
                    c, r = int(pad + q[0]), int(height - pad - q[1])
                    img[max(r - 1, 0):r + 1, max(c - 1, 0):c + 1] = _COLOURS[i % len(_COLOURS)]
        panels.append(img)
    write_png(path, np.concatenate([panels[0], np.full((8, width, 3), 255, np.uint8), panels[1]]))
    return path


def profiles_png(path, prof: dict, *, title=None):
    """The paper's Figures 14-17, 19 and 20 from ``stats.profiles``: six panels over the
    height above the bed. Needs matplotlib; returns False (and writes nothing) without it."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    z = prof["zeta"]
    fig, ax = plt.subplots(1, 6, figsize=(18, 4.5), sharey=True)
    ax[0].plot(prof["water_u"], z, label="water")
    ax[0].plot(prof["stone_u"], z, "o-", ms=3, label="stones")
    ax[0].set_xlabel("velocity along x [m/s] (Fig. 14)")
    ax[0].set_ylabel("height above the bed top [m]")
    ax[0].legend()
    for (lo, hi), p in zip(prof["classes"], prof["existence"]):
        ax[1].plot(p, z, label=f"{lo * 1e3:.0f}-{hi * 1e3:.0f} mm")
    ax[1].set_xlabel("existence probability (Fig. 15)")
    ax[1].legend()
    ax[2].plot(100 * prof["volume_density"], z)
    ax[2].set_xlabel("stone volume density [%] (Fig. 16)")
    for name, style in (("fluid", "-"), ("contact", "--"), ("collision", ":")):
        ax[3].plot(prof[f"{name}_x"], z, style, label=name)
        ax[4].plot(prof[f"{name}_z"], z, style, label=name)
    ax[3].set_xlabel("force on stones along x [N/m3] (Figs. 17, 19)")
    ax[4].set_xlabel("force on stones along z [N/m3]")
    ax[3].legend()
    ax[5].plot(prof["tau_total"], z, label="total (mixture weight)")
    ax[5].plot(prof["tau_contact"], z, "--", label="stone contacts")
    ax[5].plot(prof["tau_collision"], z, ":", label="stone-stone")
    ax[5].plot(prof["tau_kinetic"], z, "-.", label="stones' motion (kinetic)")
    ax[5].set_xlabel("shear stress from the surface [Pa] (Fig. 20)")
    ax[5].legend()
    t0, t1 = prof["window"]
    fig.suptitle(title or f"profiles averaged over t = {t0:.2f}-{t1:.2f} s")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def passage_png(path, p: dict, *, title=None):
    """A fed run's passage from ``stats.passage``: the stones fed, in play and retired, their
    mean and leading x, their velocity (mean, median, per size class), and with the passage's
    sections the stone volume per unit width fed and past each section, over time. Needs
    matplotlib; returns False (and writes nothing) without it."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    t = 0.5 * (p["t0"] + p["t1"])
    fig, ax = plt.subplots(1, 4 if "sections" in p else 3, figsize=(20 if "sections" in p else 15, 4))
    for key in ("fed", "in_play", "retired"):
        ax[0].plot(p["t1"], p[key], label=key.replace("_", " "))
    ax[0].set_ylabel("stones")
    ax[0].legend()
    ax[1].plot(p["t1"], p["mean_x"], label="mean")
    ax[1].plot(p["t1"], p["front_x"], "--", label="leading stone")
    ax[1].set_ylabel("x of the stones in play [m]")
    ax[1].legend()
    ax[2].plot(t, p["mean_u"], "k", label="mean")
    ax[2].plot(t, p["median_u"], "k:", label="median")
    for (lo, hi), u in zip(p["classes"], p["class_u"]):
        ax[2].plot(t, u, label=f"{lo * 1e3:.0f}-{hi * 1e3:.0f} mm")
    ax[2].set_ylabel("stone velocity along x [m/s]")
    ax[2].legend()
    if "sections" in p:                           # the transport, as volume per unit width so far
        span = p["t1"] - p["t0"]
        ax[3].plot(p["t1"], np.cumsum(p["fed_q_s"] * span), "k", label="fed")
        for a, q in zip(p["sections"], p["through"]):
            ax[3].plot(p["t1"], np.cumsum(q * span), label=f"past x = {a:g} m")
        ax[3].set_ylabel("stone volume per unit width [m^3/m]")
        ax[3].legend()
    for a in ax:
        a.set_xlabel("t [s]")
    fig.suptitle(title or "the fed stones' passage down the channel")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True
