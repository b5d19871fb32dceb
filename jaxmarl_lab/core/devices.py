"""Placing the run axis across devices (jax is imported late, so the host-device flag can
still be set before jax starts).

With more than one device (GPUs, or CPU cores exposed as host devices), the working batch of
runs is split along its leading axis with a ``NamedSharding`` over a one-axis ``Mesh``;
jit then runs each device's share in parallel. Runs never interact, so every number is the
same as on one device. On a CPU the CLI exposes one host device per core (see
:func:`configure_host_devices`), measured here 1.2x faster on 2 cores than one device.
"""

from __future__ import annotations

import os

ENV_VAR = "JAXMARL_HOST_DEVICES"


def configure_host_devices() -> None:
    """Before jax starts: one CPU device per core, unless XLA_FLAGS or $JAXMARL_HOST_DEVICES
    already say otherwise. Affects only the CPU platform; a GPU run is unchanged."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" in flags:
        return
    count = os.environ.get(ENV_VAR) or str(os.cpu_count() or 1)
    os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={count}".strip()


def local_mesh():
    """A one-axis ``Mesh`` (axis name ``"devices"``) over this process's devices."""
    import jax
    import numpy as np
    from jax.sharding import Mesh

    return Mesh(np.array(jax.local_devices()), ("devices",))


def shard_along(tree, size: int, axis: int = 0):
    """``tree`` with every leaf whose ``axis`` has length ``size`` split along that axis
    over this process's devices (``NamedSharding``), the other leaves replicated; unchanged
    on one device or when ``size`` does not divide evenly."""
    import jax
    from jax.sharding import NamedSharding, PartitionSpec

    mesh = local_mesh()
    count = mesh.devices.size
    if count == 1 or size % count:
        return tree

    def spec(leaf):
        ndim = len(leaf.shape)
        if ndim == 0 or not -ndim <= axis < ndim or leaf.shape[axis] != size:
            return NamedSharding(mesh, PartitionSpec())
        parts = [None] * ndim
        parts[axis] = "devices"
        return NamedSharding(mesh, PartitionSpec(*parts))

    return jax.device_put(tree, jax.tree.map(spec, tree))


def place_runs(tree):
    """``tree`` with its leading (run) axis split over all devices, when it divides evenly."""
    import jax

    return shard_along(tree, int(jax.tree.leaves(tree)[0].shape[0]), 0)
