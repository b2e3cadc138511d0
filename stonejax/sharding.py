"""A grid shared out along the channel over several devices (no equation of its own: the step
(1)-(15) runs unchanged, and its results equal the single device's to round-off).

``shard_grid(tree, config, devices)`` places every grid-shaped leaf of a State or Params
(cell and face arrays: leading axes within one of ``config.shape``) in slabs along x, one
slab per device, and every other leaf (the stones, scalars, the bed's tables) whole on each.
The jitted step then runs as one SPMD program: XLA's partitioner turns each stencil's
neighbour reads into halo exchanges of one to four planes between neighbouring slabs (the
multigrid's coarse levels too), each dot product of the CG into a partial sum and an
all-reduce, and leaves the stones' small arrays replicated. In the periodic reach no field
is gathered whole (only an integer table of the 32 columns along x, in the compiled
program of a 32 x 10 x 19 reach with one stone); the fed channel, whose x faces stay whole
(below), gathers three fields a step, two of them the new x faces computed in slabs and
made whole again.
The slabs survive the step, the rollout's loop and a restart (``io.read_snapshot`` puts the
leaves back on the template's devices), so a run compiles one program.

A face array along x is one longer than the cells where x is not periodic (the fed channel):
where that length does not divide among the devices the array is kept whole on each, at the
cost of its memory, as XLA only shards evenly. The cells along x must divide among the
devices: ``check_devices`` says so before a run.

On the CPU the devices are cores, simulated with
``XLA_FLAGS=--xla_force_host_platform_device_count=N`` (tests/test_sharding.py); a real run
shards over GPUs (README, GPU).
"""
from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec


def check_devices(nx: int, n_devices: int) -> None:
    """Raise ValueError unless ``n_devices`` devices exist and the ``nx`` cells along x
    divide among them."""
    have = len(jax.devices())
    if not (isinstance(n_devices, int) and 1 <= n_devices <= have):
        raise ValueError(f"devices = {n_devices!r}: must be an integer in [1, {have}] (the "
                         f"{jax.devices()[0].platform} devices JAX sees)")
    if nx % n_devices:
        fits = [k for k in range(1, have + 1) if nx % k == 0]
        raise ValueError(f"devices = {n_devices}: the {nx} cells along x do not divide among {n_devices} devices; "
                         f"use one of {fits}, or a length that does")


def grid_mesh(n_devices: int) -> Mesh:
    """A one-axis mesh, ``"x"``, over the first ``n_devices`` devices."""
    return Mesh(np.array(jax.devices()[:n_devices]), ("x",))


def _is_grid(leaf, shape) -> bool:
    return leaf.ndim >= 3 and all(0 <= leaf.shape[d] - shape[d] <= 1 for d in range(3))


def shard_grid(tree, config, n_devices: int):
    """``tree`` (a State, Params or any pytree of arrays) with its grid-shaped leaves in slabs
    along x over ``n_devices`` devices and the rest replicated (module docstring). With one
    device the tree is returned as it is."""
    check_devices(config.shape[0], n_devices)
    if n_devices == 1:
        return tree
    mesh = grid_mesh(n_devices)
    slabs, whole = NamedSharding(mesh, PartitionSpec("x")), NamedSharding(mesh, PartitionSpec())

    def place(leaf):
        if not isinstance(leaf, jax.Array):            # host arrays stay on the host
            return leaf
        split = _is_grid(leaf, config.shape) and leaf.shape[0] % n_devices == 0
        return jax.device_put(leaf, slabs if split else whole)

    return jax.tree_util.tree_map(place, tree)


def is_sharded(leaf) -> bool:
    """Whether ``leaf`` lies in slabs over several devices."""
    s = getattr(leaf, "sharding", None)
    return s is not None and len(s.device_set) > 1 and not s.is_fully_replicated
