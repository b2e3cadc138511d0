"""Statistics of stone motion, the paper's outputs for the one-stone experiment (its
Figures 11-12): trajectories with the contact state, saltations, lateral spread.

- ``track``: a scan over fluid steps recording every stone's centre of gravity and whether it
  touches anything (a nonzero contact force (12) at the step's last DEM substep).
- ``saltations``: the number of flights that end on the bed: contact lost and regained.
- ``lateral_spread``: the standard deviation of y over the recorded path.
- ``relative_to_viewer``: positions seen from a viewer moving downstream at a given speed
  (the paper's Figure 18).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def track(step, state, params, n_steps: int):
    """(final state, t (N,), x (N, B, 3), touching (N, B)) over ``n_steps`` calls of
    ``step(state, params)`` (a coupled step with stones)."""
    if not (isinstance(n_steps, int) and n_steps >= 1):
        raise ValueError(f"n_steps = {n_steps!r}: must be an integer >= 1")

    def body(s, _):
        s = step(s, params)
        touching = jnp.any(s.stones.force != 0, axis=-1)
        return s, (s.t, s.stones.body.x, touching)

    final, (t, x, touching) = jax.jit(lambda s: jax.lax.scan(body, s, None, length=n_steps))(state)
    return final, np.asarray(t), np.asarray(x), np.asarray(touching)


def saltations(touching, min_flight: int = 2) -> np.ndarray:
    """Saltations per stone (B,) in a contact record ``touching`` (N, B): flights of at least
    ``min_flight`` records without contact that begin and end in contact (a flight still
    under way at the end, or the fall from the release, is not counted)."""
    touching = np.asarray(touching, bool)
    if touching.ndim == 1:
        touching = touching[:, None]
    out = np.zeros(touching.shape[1], int)
    for b in range(touching.shape[1]):
        c = touching[:, b]
        first = np.argmax(c) if c.any() else len(c)
        run = 0
        for k in range(first, len(c)):
            if not c[k]:
                run += 1
            else:
                if run >= min_flight:
                    out[b] += 1
                run = 0
    return out


def lateral_spread(x) -> np.ndarray:
    """Standard deviation of y [m] over the record, per stone: x (N, B, 3) -> (B,)."""
    return np.std(np.asarray(x)[..., 1], axis=0)


def relative_to_viewer(t, x, speed: float):
    """Positions seen by a viewer moving along +x at ``speed`` [m/s] from x = 0 at t = 0."""
    x = np.array(x, float, copy=True)
    x[..., 0] -= speed * np.asarray(t, float).reshape((-1,) + (1,) * (x.ndim - 2))
    return x
