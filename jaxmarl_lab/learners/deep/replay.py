"""A uniform replay buffer as a JAX ring: O(inserted items) per insert, jit- and vmap-safe.

Why not ``brax.training.replay_buffers.UniformSamplingQueue``: once full, its ``insert``
rolls the whole data array to make room (``jnp.roll`` of ``capacity x item`` floats), so a
1e6-transition buffer copies ~260 MB per env step; its Python-side size bookkeeping
(``check_can_insert``) also cannot run inside a jitted scan. Measured by
``scripts/bench_replay.py`` (docs/deep_learners.md): 100-400x slower per insert at
capacities 1e4-1e6. This ring writes
only the new items (a scatter at ``position + offset mod capacity``) and keeps ``size`` and
``position`` as traced counters.

Items are a pytree of arrays with a leading item axis. ``add`` takes a ``valid`` mask so a
step can offer a fixed-size batch (every env and robot slot) and store only the transitions
of robots in use: invalid items are scattered out of bounds and dropped, valid ones are
packed in order.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Replay:
    data: dict  # name -> [capacity, ...]
    position: jax.Array  # int32: where the next item goes
    size: jax.Array  # int32: items stored (<= capacity)

    @property
    def capacity(self) -> int:
        return jax.tree.leaves(self.data)[0].shape[0]


def init(capacity: int, example: dict) -> Replay:
    """An empty buffer for items shaped like ``example`` (one item, no leading axis)."""
    data = jax.tree.map(lambda x: jnp.zeros((capacity, *jnp.shape(x)), jnp.asarray(x).dtype),
                        example)
    return Replay(data=data, position=jnp.int32(0), size=jnp.int32(0))


def add(buffer: Replay, items: dict, valid: jax.Array) -> Replay:
    """Store the items with ``valid`` set (``valid: bool[k]``, ``k <= capacity``), oldest
    overwritten first."""
    cap = buffer.capacity
    valid = valid.astype(bool)
    offset = jnp.cumsum(valid) - 1
    idx = jnp.where(valid, (buffer.position + offset) % cap, cap)  # cap: out of bounds
    data = jax.tree.map(lambda d, x: d.at[idx].set(x.astype(d.dtype), mode="drop"),
                        buffer.data, items)
    count = valid.sum(dtype=jnp.int32)
    return Replay(data=data, position=(buffer.position + count) % cap,
                  size=jnp.minimum(buffer.size + count, cap))


def sample(buffer: Replay, key: jax.Array, batch_size: int) -> dict:
    """``batch_size`` items drawn uniformly with replacement from the stored ones (item 0 of
    an empty buffer, which the learner never uses: it learns only once ``size`` suffices)."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree.map(lambda d: d[idx], buffer.data)
