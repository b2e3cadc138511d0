"""Rollouts: ``lax.scan`` over steps with ``jax.checkpoint`` per step, in chunks checked on
the host.

``scan_steps`` is the pure rollout to differentiate or vmap. ``rollout`` runs chunks of it,
checks the error bits of ``stonejax.errors`` after each, and raises ``SimulationError``
naming the cause, the step and the remedy, with the state at the start of the failing
chunk attached. Reverse-mode memory of ``scan_steps`` grows with one State per step
(the checkpointed carry) plus one step's internals.
"""
from __future__ import annotations

import functools

import jax

from .errors import SimulationError


def scan_steps(step, state, params, n_steps: int, checkpoint: bool = True):
    """``n_steps`` steps of ``step`` under ``lax.scan``; each step rematerialised in reverse
    mode when ``checkpoint``."""
    f = jax.checkpoint(step) if checkpoint else step

    def body(s, _):
        return f(s, params), None

    return jax.lax.scan(body, state, None, length=n_steps)[0]


@functools.partial(jax.jit, static_argnames=("step",))
def _chunk(step, state, params, n_steps):
    # the step count is an argument, not a constant: one program for every chunk length (a
    # run's last, shorter chunk, a rerun after a dt cut), the same steps as scan_steps'
    return jax.lax.fori_loop(0, n_steps, lambda _, s: step(s, params), state)


def rollout(step, state, params, n_steps: int, chunk: int = 100, callback=None):
    """Advance ``n_steps`` steps in jitted chunks of at most ``chunk`` steps (forward only:
    differentiate ``scan_steps``). The chunks of every length run one compiled program.

    ``callback(state)``, if given, is called on the host after every chunk. Raises
    ``SimulationError`` when a chunk set an error bit.
    """
    if n_steps < 0:
        raise ValueError(f"n_steps = {n_steps}: must be >= 0")
    if chunk < 1:
        raise ValueError(f"chunk = {chunk}: must be >= 1")
    done = 0
    while done < n_steps:
        k = min(chunk, n_steps - done)
        new = _chunk(step, state, params, k)
        bits = int(new.errors)
        if bits:
            raise SimulationError.from_state(new, state, params.dx)
        state, done = new, done + k
        if callback is not None:
            callback(state)
    return state
