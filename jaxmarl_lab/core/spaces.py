"""Per-agent observation and action spaces (the agent axis is implicit and leading)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class Discrete:
    """Integers 0..n-1."""

    n: int
    shape: tuple[int, ...] = ()
    dtype: str = "int32"

    def sample(self, key: jax.Array, num_agents: int) -> jax.Array:
        return jax.random.randint(key, (num_agents, *self.shape), 0, self.n, dtype=self.dtype)

    def contains(self, x: jax.Array) -> jax.Array:
        return jnp.all((x >= 0) & (x < self.n))


@dataclasses.dataclass(frozen=True)
class Box:
    """Real vectors in [low, high] per component."""

    low: float
    high: float
    shape: tuple[int, ...]
    dtype: str = "float32"

    def sample(self, key: jax.Array, num_agents: int) -> jax.Array:
        return jax.random.uniform(
            key, (num_agents, *self.shape), self.dtype, minval=self.low, maxval=self.high
        )

    def contains(self, x: jax.Array) -> jax.Array:
        return jnp.all((x >= self.low) & (x <= self.high))
