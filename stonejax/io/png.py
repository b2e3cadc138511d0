"""A dependency-free PNG writer for field images (8-bit RGB, zlib-compressed).

Used by the demo so that it needs nothing beyond the package's own dependencies.
"""
from __future__ import annotations

import os
import struct
import tempfile
import zlib

import numpy as np

# a perceptually ordered blue-green-yellow colour map, sampled at 5 points
_STOPS = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], float)


def colormap(values, vmin=None, vmax=None):
    """Map a 2-D array to RGB bytes (rows first, as displayed)."""
    v = np.asarray(values, float)
    lo = np.nanmin(v) if vmin is None else vmin
    hi = np.nanmax(v) if vmax is None else vmax
    t = np.clip((v - lo) / (hi - lo if hi > lo else 1.0), 0, 1) * (len(_STOPS) - 1)
    i = np.minimum(t.astype(int), len(_STOPS) - 2)
    f = (t - i)[..., None]
    return ((1 - f) * _STOPS[i] + f * _STOPS[i + 1]).astype(np.uint8)


def write_png(path, rgb, scale=1):
    """Write an (H, W, 3) uint8 array as PNG, each pixel repeated ``scale`` times; the file
    is written to a temporary name and renamed, so it is never left half-written."""
    rgb = np.repeat(np.repeat(np.asarray(rgb, np.uint8), scale, axis=0), scale, axis=1)
    h, w, _ = rgb.shape
    raw = b"".join(b"\x00" + rgb[r].tobytes() for r in range(h))

    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    data = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=folder, suffix=".png.tmp")
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.replace(tmp, path)
