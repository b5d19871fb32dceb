"""DQN and Double DQN with CTDE (paper 001, Sec. 3.2.4-3.2.5, Fig. 3).

One Q-network ``obs -> 64 -> 128 -> |A|`` (ReLU) shared by every robot; epsilon-greedy
exploration, epsilon decreasing linearly by ``epsilon_decay`` per env step from
``epsilon_start`` to ``epsilon_min`` (1e-6 and 0.01, Sec. 4.1). Per learning step, on a
uniform batch from the shared buffer:

    DQN  target  y = r + gamma (1 - terminal) max_b Q_target(o', b)
    DDQN target  y = r + gamma (1 - terminal) Q_target(o', argmax_b Q_online(o', b))
    loss = mean huber(Q_online(o, a) - y)        (``loss: mse`` for 0.5 (Q - y)^2)

The thesis does not name the loss; Huber (PyTorch's ``smooth_l1_loss``, delta 1) is the
usual DQN choice and is the default. The target network is copied from the online one
every ``target_every`` = 1000 learning steps (or tracks it by Polyak averaging).
"""

from __future__ import annotations

from typing import Literal

import jax
import jax.numpy as jnp
import optax
from pydantic import Field

from jaxmarl_lab.core.errors import ConfigError
from jaxmarl_lab.core.registry import register_learner
from jaxmarl_lab.core.spaces import Discrete
from jaxmarl_lab.learners.deep import ctde
from jaxmarl_lab.learners.deep.networks import QNetwork


class DQNOptions(ctde.DeepOptions):
    """Options of ``dqn`` and ``ddqn``."""

    hidden: list[int] = Field([64, 128], min_length=1, description="hidden widths (Fig. 3)")
    loss: Literal["huber", "mse"] = Field("huber", description="TD loss")
    epsilon_start: float = Field(1.0, ge=0, le=1, description="epsilon at step 0")
    epsilon_decay: float = Field(1e-6, ge=0, le=1, description="epsilon decrement per step")
    epsilon_min: float = Field(0.01, ge=0, le=1, description="epsilon floor")


def td_targets(q_next_target, q_next_online, reward, terminal, gamma, double: bool):
    """The (D)DQN bootstrap target for a batch (``q_next_*: [B, A]``)."""
    if double:
        best = jnp.argmax(q_next_online, -1)
        value = jnp.take_along_axis(q_next_target, best[:, None], -1)[:, 0]
    else:
        value = q_next_target.max(-1)
    return reward + gamma * (1.0 - terminal.astype(jnp.float32)) * value


def td_loss(q_taken, targets, kind: str):
    err = q_taken - jax.lax.stop_gradient(targets)
    if kind == "huber":
        return optax.huber_loss(err, delta=1.0).mean()
    return (0.5 * err**2).mean()


def epsilon(hyper: ctde.Hyper, step):
    return jnp.maximum(hyper.epsilon_min, hyper.epsilon_start - hyper.epsilon_decay * step)


class DQN(ctde.CTDE):
    """Value-based CTDE; ``double=True`` is DDQN."""

    def __init__(self, double: bool):
        self.double = double

    def check_env(self, env) -> None:
        if not isinstance(env.action_space, Discrete):
            raise ConfigError(
                f"learner {'ddqn' if self.double else 'dqn'} needs discrete actions, and this "
                f"env's are {type(env.action_space).__name__}; use env.action_type: discrete "
                "or the ddpg/td3 learners")

    def static_options(self, config) -> dict:
        return {"loss": config.loss, "double": self.double}

    def network(self, env, static):
        return QNetwork(static.hidden, env.action_space.n)

    def init_networks(self, key, env, static, x):
        params = self.network(env, static).init(key, x)
        return params, params, ctde.optimizer(static).init(params)

    def explore(self, env, static, hyper, params, x, key, step):
        q = self.network(env, static).apply(params, x)
        k_coin, k_rand = jax.random.split(key)
        random = jax.random.randint(k_rand, q.shape[:-1], 0, q.shape[-1])
        explore = jax.random.uniform(k_coin, q.shape[:-1]) < epsilon(hyper, step)
        return jnp.where(explore, random, jnp.argmax(q, -1)).astype(jnp.int32)

    def greedy(self, env, static, acting, x):
        return jnp.argmax(self.network(env, static).apply(acting, x), -1).astype(jnp.int32)

    def learn(self, env, static, hyper, params, target, opt_state, batch, key, updates):
        net = self.network(env, static)
        x, x_next = ctde.features(env, batch["obs"]), ctde.features(env, batch["next_obs"])
        targets = td_targets(net.apply(target, x_next), net.apply(params, x_next),
                             hyper.reward_scale * batch["reward"], batch["terminal"],
                             hyper.gamma, static.get("double"))

        def loss_fn(p):
            q = net.apply(p, x)
            taken = jnp.take_along_axis(q, batch["action"][:, None], -1)[:, 0]
            return td_loss(taken, targets, static.get("loss"))

        loss, grads = jax.value_and_grad(loss_fn)(params)
        params, opt_state = ctde.adam_step(static, params, grads, opt_state,
                                           hyper.learning_rate)
        target = ctde.update_target(static, hyper, target, params, updates)
        return params, target, opt_state, loss

    def schedule(self, static, hyper, step):
        return epsilon(hyper, step)


register_learner("dqn", DQNOptions, DQN(double=False),
                 "DQN with centralised training, decentralised execution (paper 001)")
register_learner("ddqn", DQNOptions, DQN(double=True),
                 "Double DQN with centralised training, decentralised execution (paper 001)")
