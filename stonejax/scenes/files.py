"""Scenes of one stone in water read from TOML files: the grid, the fluid of (2)-(4), one
stone moved by (8)-(9) and coupled by (5), (7), (10)-(11), and the run length.

A scene file has the tables [scene] (name, description), [grid] (cells, dx [m], boundaries:
"closed" for six no-slip walls or "shear" for periodic x and y between no-slip z walls that
move at -U and +U), [fluid] (density [kg/m^3], viscosity: dynamic [Pa s], gravity [m/s^2],
shear_rate [1/s] for "shear"), [stone] (shape: a library name, diameter: nominal [m],
density [kg/m^3], position [m], velocity [m/s], held: true to hold it, subcells, merge: the
relaxed merge's ``Coupling.merge_viscous``, 0 for the merge (5) once per step) and [run]
(dt [s], steps). Every value is checked before anything is built: a bad one is refused with
the file, the table, the key, the value and the valid range; an unknown key is refused too.

Built-in scenes (``builtin()``): held_stone, settling_sphere, shear_sphere.
"""
from __future__ import annotations

import dataclasses
import importlib.resources
import math
import pathlib

import jax.numpy as jnp
import numpy as np
import tomllib

_SCHEMA = {
    "scene": {"name": (str, None, ""), "description": (str, None, "")},
    "grid": {"cells": ("cells", None, None), "dx": (float, "> 0", None), "boundaries": (str, ("closed", "shear"), "closed")},
    "fluid": {"density": (float, "> 0", 1000.0), "viscosity": (float, "> 0", 8.9e-4),
              "gravity": ("vec3", None, [0.0, 0.0, -9.81]), "shear_rate": (float, ">= 0", 0.0)},
    "stone": {"shape": (str, "library", "sphere"), "diameter": (float, "> 0", None), "density": (float, "> 0", 2650.0),
              "position": ("vec3", None, None), "velocity": ("vec3", None, [0.0, 0.0, 0.0]), "held": (bool, None, False),
              "subcells": (int, ">= 1", 2),
              "merge": (float, ">= 0", 0.0)},
    "run": {"dt": (float, "> 0", None), "steps": (int, ">= 0", 100)},
}


# channel scenes (``stonejax.scenes.channel``): a file with a [channel] table
_CHANNEL_SCHEMA = {
    "scene": {"name": (str, None, ""), "description": (str, None, "")},
    "channel": {"length": (float, "> 0", 2.0), "width": (float, "> 0", 0.3), "dx": (float, "> 0", 0.02),
                "slope": (float, "(0, 1]", 0.05), "discharge": (float, "> 0", 0.5),
                "channel_width": (float, "> 0", 1.0), "air": (float, "> 0", 0.5),
                "top": (str, ("lid", "open"), "lid"), "depth": (float, ">= 0", 0.0)},
    "bed": {"radius_min": (float, "> 0", 0.015), "radius_max": (float, "> 0", 0.025),
            "top_range": (float, ">= 0", 0.02), "seed": (int, ">= 0", 0),
            "law": (str, ("resolved", "log"), "resolved"), "roughness": (float, ">= 0", 0.0)},
    "stones": {"shapes": ("shapes", None, ["compact"]), "diameters": ("positives", None, [0.06]),
               "density": (float, "> 0", 2650.0), "release_x": (float, "> 0", 0.3), "subcells": (int, ">= 1", 2),
               "force": (str, ("balanced", "volume", "exchange"), "balanced")},
    "contact": {"law": (str, ("linear", "hertz"), "linear"), "E": (float, "> 0", 5e7), "h": (float, "[0, 1)", 0.11),
                "mu": (float, ">= 0", 0.5)},
    "run": {"t_end": (float, "> 0", 1.0), "cfl": (float, "> 0", 0.3), "seed": (int, ">= 0", 0)},
}

# the cloud of stones on a periodic reach (``channel.cloud_reach``): a file with a [cloud] table
_CLOUD_SCHEMA = {
    **{k: v for k, v in _CHANNEL_SCHEMA.items() if k not in ("stones", "run")},
    "stones": {"shapes": ("shapes", None, ["compact", "disc", "blade", "rod"]), "density": (float, "> 0", 2650.0),
               "subcells": (int, ">= 1", 2), "force": _CHANNEL_SCHEMA["stones"]["force"]},
    "cloud": {"grain_sizes": ("grain_sizes", None, [[0.045, 0.25], [0.075, 0.40], [0.105, 0.35]]),
              "concentration": (float, "(0, 1)", 0.015), "mass_per_area": (float, ">= 0", 0.0)},
    "run": {"t_end": (float, "> 0", 2.0), "cfl": (float, "> 0", 0.3), "seed": (int, ">= 0", 0),
            "stats_start": (float, ">= 0", 1.0), "spin_up": (float, ">= 0", 0.0)},
}

# the whole channel fed with stones (``channel.fed_channel``): a file with a [feed] table
_FEED_SCHEMA = {
    **{k: v for k, v in _CLOUD_SCHEMA.items() if k not in ("channel", "cloud", "run")},
    "channel": {**_CHANNEL_SCHEMA["channel"], "top": (str, ("lid", "open"), "open")},
    "feed": {"grain_sizes": _CLOUD_SCHEMA["cloud"]["grain_sizes"], "mass": (float, "> 0", 360.0),
             "time": (float, "> 0", 4.0), "start": (float, ">= 0", 0.0), "x_min": (float, ">= 0", 0.1),
             "x_max": (float, "> 0", 2.0), "outlet_margin": (float, "> 0", 0.3)},
    "run": {"t_end": (float, "> 0", 10.0), "cfl": (float, "> 0", 0.3), "seed": (int, ">= 0", 0)},
}


def _schema_of(raw: dict) -> dict:
    if "feed" in raw:
        return _FEED_SCHEMA
    if "cloud" in raw:
        return _CLOUD_SCHEMA
    return _CHANNEL_SCHEMA if "channel" in raw else _SCHEMA


def builtin() -> list[str]:
    """Names of the scene files shipped with the package."""
    root = importlib.resources.files("stonejax").joinpath("scenes")
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def _text(name_or_path):
    p = pathlib.Path(str(name_or_path))
    if p.suffix == ".toml" and p.exists():
        return p.read_text(), str(p)
    if str(name_or_path) in builtin():
        res = importlib.resources.files("stonejax").joinpath(f"scenes/{name_or_path}.toml")
        return res.read_text(), f"{name_or_path}.toml"
    raise ValueError(f"scene {name_or_path!r}: neither a .toml file nor a built-in scene {builtin()}")


def _check(where, kind, rule, value):
    from ..stones import LIBRARY_NAMES
    bad = lambda valid: ValueError(f"{where} = {value!r}: {valid}")
    if kind is str:
        if not isinstance(value, str):
            raise bad("must be a string")
        if isinstance(rule, tuple) and value not in rule:
            raise bad(f"must be one of {list(rule)}")
        if rule == "library" and value not in LIBRARY_NAMES:
            raise bad(f"must be a library shape, one of {list(LIBRARY_NAMES)}")
        return value
    if kind is bool:
        if not isinstance(value, bool):
            raise bad("must be true or false")
        return value
    if kind in (float, int):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or (kind is int and not isinstance(value, int)):
            raise bad(f"must be {'an integer' if kind is int else 'a number'}")
        if not math.isfinite(value):
            raise bad("must be finite")
        if rule == "> 0" and not value > 0:
            raise bad("must be > 0")
        if rule in (">= 0", ">= 1") and not value >= float(rule[-1]):
            raise bad(f"must be {rule}")
        if rule == "(0, 1]" and not 0 < value <= 1:
            raise bad("must be in (0, 1]")
        if rule == "(0, 1)" and not 0 < value < 1:
            raise bad("must be in (0, 1)")
        if rule == "[0, 1)" and not 0 <= value < 1:
            raise bad("must be in [0, 1)")
        return kind(value)
    if kind == "shapes":
        if not (isinstance(value, list) and value and all(isinstance(v, str) and v in LIBRARY_NAMES for v in value)):
            raise bad(f"must be a non-empty list of library shapes, each one of {list(LIBRARY_NAMES)}")
        return list(value)
    if kind == "positives":
        if not (isinstance(value, list) and value and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                          and math.isfinite(v) and v > 0 for v in value)):
            raise bad("must be a non-empty list of numbers > 0")
        return [float(v) for v in value]
    if kind == "grain_sizes":
        ok = isinstance(value, list) and value and all(
            isinstance(r, list) and len(r) == 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                        and math.isfinite(v) for v in r) for r in value)
        if not ok or any(r[0] <= 0 or r[1] < 0 for r in value):
            raise bad("must be a list of [diameter [m] > 0, mass fraction >= 0] rows")
        total = sum(r[1] for r in value)
        if abs(total - 1.0) > 1e-6:
            raise bad(f"the mass fractions sum to {total:.6g}; they must sum to 1")
        return [[float(r[0]), float(r[1])] for r in value]
    if kind == "vec3":
        if not (isinstance(value, list) and len(value) == 3 and all(isinstance(v, (int, float)) and
                                                                    not isinstance(v, bool) for v in value)):
            raise bad("must be a list of three numbers")
        return [float(v) for v in value]
    if kind == "cells":
        if not (isinstance(value, list) and len(value) == 3 and all(isinstance(v, int) and not isinstance(v, bool)
                                                                    and v >= 2 for v in value)):
            raise bad("must be a list of three integers >= 2")
        return [int(v) for v in value]
    raise AssertionError(kind)


def apply_overrides(raw: dict, overrides, where: str, schema=None) -> dict:
    """``raw`` with each "table.key=value" of ``overrides`` set (the value read as a TOML
    value: 0.5, [1, 2, 3], true, "text"; a bare word is taken as a string)."""
    raw = {k: dict(v) if isinstance(v, dict) else v for k, v in raw.items()}
    for item in overrides or ():
        name, eq, value = str(item).partition("=")
        table, dot, key = name.strip().partition(".")
        if not (eq and dot and table and key):
            raise ValueError(f"--set {item!r}: must be table.key=value (e.g. run.steps=200)")
        try:
            parsed = tomllib.loads(f"v = {value.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            parsed = value.strip()
        schema = schema or _SCHEMA
        if table not in schema:
            raise ValueError(f"{where}: --set {name}: unknown table [{table}]; tables are {list(schema)}")
        raw.setdefault(table, {})[key.strip()] = parsed
    return raw


def read(name_or_path, overrides=()) -> dict:
    """The checked scene as a dict of tables (defaults filled in), with ``overrides``
    ("table.key=value", ``apply_overrides``) applied before the checks."""
    text, where = _text(name_or_path)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{where}: not valid TOML ({e})") from None
    schema = _schema_of(raw)
    raw = apply_overrides(raw, overrides, where, schema)
    for table in raw:
        if table not in schema:
            raise ValueError(f"{where}: unknown table [{table}]; tables are {list(schema)}")
    out = {}
    for table, keys in schema.items():
        got = raw.get(table, {})
        if not isinstance(got, dict):
            raise ValueError(f"{where}: [{table}] must be a table")
        for key in got:
            if key not in keys:
                raise ValueError(f"{where}: [{table}] {key}: unknown key; keys are {list(keys)}")
        out[table] = {}
        for key, (kind, rule, default) in keys.items():
            if key not in got:
                if default is None:
                    raise ValueError(f"{where}: [{table}] {key}: missing (no default)")
                out[table][key] = default
                continue
            out[table][key] = _check(f"{where}: [{table}] {key}", kind, rule, got[key])
    bed = out.get("bed")
    if bed is not None and bed["roughness"] > 0 and bed["law"] != "log":
        raise ValueError(f"{where}: [bed] roughness = {bed['roughness']!r}: must be 0 unless [bed] law = 'log' "
                         f"(the resolved bed has no roughness law)")
    return out


def cells_along_x(spec: dict) -> int:
    """The grid's cells along x of a checked scene (``read``), without building it."""
    if "channel" in spec:                       # channel.channel_reach's grid
        from .channel import cells_along
        return cells_along(spec["channel"]["length"], spec["channel"]["dx"])
    return spec["grid"]["cells"][0]


def load(name_or_path, dtype=None, overrides=(), progress=None, devices=1):
    """(config, params, state, run) of a scene: ``run`` holds dt [s] and steps.
    ``overrides``: "table.key=value" items applied before the checks (``read``).
    ``progress``: a cloud scene's spin-up reports to it; ``devices``: the slabs it runs in
    (``channel.spin_up``)."""
    from .. import coupling
    from ..config import Config
    from ..params import make_params
    from ..state import init_state
    from ..stones import contact as ct
    from ..stones import dem, library, pad_shapes, rigid

    s = read(name_or_path, overrides)
    if "feed" in s:
        from .channel import fed_from_spec
        return fed_from_spec(s, dtype)
    if "cloud" in s:
        from .channel import cloud_from_spec
        return cloud_from_spec(s, dtype, progress, devices)
    if "channel" in s:
        from .channel import from_spec
        return from_spec(s, dtype)
    g, fl, st, run = s["grid"], s["fluid"], s["stone"], s["run"]
    dtype = dtype or jnp.result_type(float)
    dx = g["dx"]
    n = g["cells"]
    size = [c * dx for c in n]
    shape = library(st["diameter"])[st["shape"]]
    clumps = pad_shapes([shape], rho_s=st["density"])
    dcfg = dem.DEMConfig(n_stones=1, capacity=clumps.capacity, lo=(0.0, 0.0, 0.0), hi=tuple(size),
                         cell=max(size) / 2, skin=0.1 * dx, max_neighbors=0)
    wall, per = ("no_slip", "no_slip"), ("periodic", "periodic")
    boundaries = (wall, wall, wall) if g["boundaries"] == "closed" else (per, per, wall)
    cfg = Config(shape=tuple(n), boundaries=boundaries, stones=dcfg, move_stones=not st["held"],
                 coupling=coupling.Coupling(subcells=st["subcells"], window=coupling.window_for(clumps, dx),
                                            merge_viscous=st["merge"]))
    dp = dem.DEMParams(contact=ct.contact_params(dtype=dtype), clumps=clumps, gravity=jnp.asarray(fl["gravity"], dtype))
    extra = {}
    velocity = None
    if g["boundaries"] == "shear":
        u = fl["shear_rate"] * size[2] / 2
        extra["wall_velocity"] = {"z+": (u, 0.0, 0.0), "z-": (-u, 0.0, 0.0)}
        rate, mid = fl["shear_rate"], size[2] / 2
        velocity = lambda x, y, z: (rate * (z - mid), 0 * x, 0 * x)
    if not st["held"]:
        # DEM substeps for the stiffest contact, the box's walls (which Config adds) included
        cfg = dataclasses.replace(cfg, stones=dataclasses.replace(cfg.stones,
                                                                  n_sub=dem.substeps_for(cfg.stones, dp, run["dt"])))
    params = make_params(cfg, dx=dx, dt=run["dt"], rho=fl["density"], mu=fl["viscosity"], rho_s=st["density"],
                         gravity=tuple(fl["gravity"]), stones=dp, dtype=dtype, **extra)
    body = rigid.init_body(np.asarray([st["position"]]), v=np.asarray([st["velocity"]]), dtype=dtype)
    ds = dem.init_state(dcfg, dp, body)
    # the water starts in hydrostatic balance (no start-up transient)
    z = (np.arange(n[2]) + 0.5) * dx
    gz = fl["gravity"][2]
    pressure = np.broadcast_to(fl["density"] * gz * (z - size[2]), tuple(n))
    state = init_state(cfg, params, velocity=velocity, pressure=pressure, stones=ds)
    return cfg, params, state, run
