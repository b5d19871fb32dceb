"""Episodes of a fixed policy, no learning: what evaluation and greedy model selection share.

Each episode starts from ``env.reset`` and runs ``policy(obs, key) -> actions`` for
``max_steps`` steps; an agent's episode ends at its first ``done`` (later steps, including
those of an auto-reset env, are ignored) and succeeds when it ends terminated, not by the
time limit.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def run_episodes(policy, env, params, key, episodes: int, max_steps):
    """Per episode and agent: success, steps, return, and whether the agent took part
    (was active at some step), each ``[episodes, num_agents]``. ``max_steps`` may be traced
    (an env param): the episodes run in a ``while_loop`` that also stops once every
    agent's episode has ended."""

    def episode(key):
        k_reset, k_run = jax.random.split(key)
        obs, env_state = env.reset(k_reset, params)
        n = env.num_agents
        zeros = jnp.zeros(n, bool)
        init = (jnp.int32(0), obs, env_state, zeros, zeros, jnp.zeros(n, jnp.int32),
                jnp.zeros(n), env_state.active)

        def running(carry):
            t, _, _, finished, *_ = carry
            return (t < max_steps) & ~finished.all()

        def step(carry):
            t, obs, env_state, finished, success, steps, ret, took_part = carry
            k_act, k_env = jax.random.split(jax.random.fold_in(k_run, t))
            action = policy(obs, k_act)
            obs, env_state, reward, done, info = env.step(k_env, env_state, action, params)
            live = ~finished & env_state.active
            return (t + 1, obs, env_state, finished | done, success | (info["terminated"] & live),
                    steps + live, ret + jnp.where(live, reward, 0.0),
                    took_part | env_state.active)

        *_, success, steps, ret, took_part = jax.lax.while_loop(running, step, init)
        return success, steps, ret, took_part

    return jax.vmap(episode)(jax.random.split(key, episodes))
