"""Action selection over a table row ``q[..., A]``: Boltzmann (softmax) and epsilon-greedy."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def softmax_action(key: jax.Array, q_row: jax.Array, temperature: jax.Array) -> jax.Array:
    """Sample a with probability proportional to exp(Q(s, a) / T) (Sutton and Barto, eq. 2.11).

    Sampled by the Gumbel-max trick, so no normalising sum is needed."""
    return jax.random.categorical(key, q_row / temperature, axis=-1)


def greedy_action(key: jax.Array, q_row: jax.Array) -> jax.Array:
    """argmax_a Q(s, a), ties broken uniformly at random.

    A fixed tie-break (the first maximum) would send a fresh, all-zero table north every
    time; random ties make it a random walk that walls and traces then shape."""
    noise = jax.random.uniform(key, q_row.shape)
    return jnp.argmax(jnp.where(q_row >= q_row.max(-1, keepdims=True), noise, -1.0), axis=-1)


def epsilon_greedy_action(key: jax.Array, q_row: jax.Array, epsilon: jax.Array) -> jax.Array:
    """With probability epsilon a uniform action, otherwise the greedy one."""
    k_explore, k_uniform, k_tie = jax.random.split(key, 3)
    shape = q_row.shape[:-1]
    explore = jax.random.uniform(k_explore, shape) < epsilon
    uniform = jax.random.randint(k_uniform, shape, 0, q_row.shape[-1])
    return jnp.where(explore, uniform, greedy_action(k_tie, q_row))


def select_action(kind: str, key, q_row, temperature, epsilon) -> jax.Array:
    if kind == "softmax":
        return softmax_action(key, q_row, temperature)
    if kind == "epsilon_greedy":
        return epsilon_greedy_action(key, q_row, epsilon)
    raise ValueError(f"unknown exploration {kind!r}")
