"""Per-agent observation and action spaces (the agent axis is implicit and leading).

An action space also says how an env reads an action array (:meth:`Discrete.coerce`,
:meth:`Box.coerce`): a policy's output must not crash a batch mid-run, so bad values are
mapped to valid ones, while a wrong shape or dtype, which is known at trace time, is an
error (:meth:`jaxmarl_lab.core.env.Env.check_step`).
"""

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
    #: the action a NaN stands for (float actions are accepted: a policy may emit them)
    nan_action: int = 0

    def sample(self, key: jax.Array, num_agents: int) -> jax.Array:
        return jax.random.randint(key, (num_agents, *self.shape), 0, self.n, dtype=self.dtype)

    def contains(self, x: jax.Array) -> jax.Array:
        return jnp.all((x >= 0) & (x < self.n))

    def describe(self) -> str:
        return f"an index 0..{self.n - 1} per agent, integer or real"

    def coerce(self, x: jax.Array) -> jax.Array:
        """``int32`` indices in ``0..n-1``: values outside are clipped into it, real values
        are rounded, NaN is :attr:`nan_action`."""
        if jnp.issubdtype(x.dtype, jnp.floating):
            x = jnp.where(jnp.isnan(x), self.nan_action, jnp.round(jnp.clip(x, 0, self.n - 1)))
        return jnp.clip(x, 0, self.n - 1).astype(jnp.int32)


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

    def describe(self) -> str:
        return f"{self.shape} real values per agent in [{self.low}, {self.high}]"

    def coerce(self, x: jax.Array) -> jax.Array:
        """``float32`` with NaN as 0; the env clips to its bounds (they may be traced)."""
        x = x.astype(jnp.float32)
        return jnp.where(jnp.isnan(x), 0.0, x)
