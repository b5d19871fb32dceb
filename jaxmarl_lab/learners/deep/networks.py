"""The networks of paper 001 (Fig. 3 and 4), widths configurable.

One network is shared by every robot (CTDE, Algorithm 1): it maps one robot's observation
to that robot's values or action, so it applies unchanged to any team size, and a batch of
robots is just a leading axis.
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax.numpy as jnp


class MLP(nn.Module):
    """Dense layers with ReLU between them; the last layer is linear."""

    hidden: Sequence[int]
    out: int

    @nn.compact
    def __call__(self, x):
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        return nn.Dense(self.out)(x)


class QNetwork(nn.Module):
    """Fig. 3: obs -> 64 -> 128 -> one value per discrete action (ReLU)."""

    hidden: Sequence[int]
    num_actions: int

    @nn.compact
    def __call__(self, obs):
        return MLP(self.hidden, self.num_actions)(obs)


class Actor(nn.Module):
    """Fig. 4: obs -> 400 -> 300 -> tanh, scaled to the action bounds ``[-bound, bound]``."""

    hidden: Sequence[int]
    action_size: int
    bound: float

    @nn.compact
    def __call__(self, obs):
        return self.bound * jnp.tanh(MLP(self.hidden, self.action_size)(obs))


class Critic(nn.Module):
    """Fig. 4's critic: (obs, action / bound) -> 400 -> 300 -> Q. The action enters scaled
    to [-1, 1] so its inputs are on the observation's scale whatever the env's units."""

    hidden: Sequence[int]
    bound: float

    @nn.compact
    def __call__(self, obs, action):
        x = jnp.concatenate([obs, action / self.bound], axis=-1)
        return MLP(self.hidden, 1)(x)[..., 0]


class TwinCritic(nn.Module):
    """TD3's two critics, one call: ``(q1, q2)``."""

    hidden: Sequence[int]
    bound: float

    @nn.compact
    def __call__(self, obs, action):
        return (Critic(self.hidden, self.bound, name="q1")(obs, action),
                Critic(self.hidden, self.bound, name="q2")(obs, action))
