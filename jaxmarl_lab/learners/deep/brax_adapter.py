"""Train the package's multi-robot envs with brax's PPO and SAC (docs/brax.md).

Three parts:

* :func:`to_brax` presents an env of the package (agents on the leading axis, a continuous
  ``Box`` action space, ``reset_mode == "team"``) as a brax ``envs.Env``: observations
  flattened robot-major to ``n * (d + 1)`` (each robot's ``d`` values, then its ``active``
  flag), actions ``n * a`` in brax's ``[-1, 1]`` rescaled to the env's bounds, the team
  reward the mean over the robots active after the step, ``done`` the env's termination.
  The env's state is the brax state's ``pipeline_state`` (so brax's ``AutoResetWrapper``
  restores it, as it does a physics state) and the RNG rides in ``state.info["rng"]``.
* :func:`make_ppo_networks` and :func:`make_sac_networks`: brax network factories (same
  signatures as brax's, so ``ppo.train(network_factory=...)`` and ``sac.train`` take them
  unchanged) that apply ONE per-robot MLP to every robot's own observation (decentralised
  execution) and reassemble its outputs into the layout brax's ``NormalTanhDistribution``
  splits; the value (PPO) and the Q-function (SAC) are the same kind of shared per-robot
  network, averaged over the active robots.
* :class:`BraxConfig` and :func:`train`: a validated config file (env, network and brax's
  train keyword arguments) and the ``jaxmarl-lab train-brax`` run: progress per eval,
  ``metrics.jsonl``, brax's checkpoint of the final parameters and ``summary.json``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
import json
import math
import time
from pathlib import Path
from typing import Any, Literal, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import linen
from pydantic import Field, PositiveInt

# brax imports mujoco, whose optional GPU backend (warp, unused here) prints "Failed to import
# warp" twice to stdout when it is missing, before every message of train-brax
with contextlib.redirect_stdout(io.StringIO()):
    from brax.envs.base import Env as BraxEnv
    from brax.envs.base import State
    from brax.training import distribution, networks, types
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.sac import networks as sac_networks

from jaxmarl_lab.core.config import (ExperimentName, Options, RunName, Seed, apply_overrides,
                                     dump_yaml, parse_overrides, read_yaml, validate_model)
from jaxmarl_lab.core.errors import ConfigError, did_you_mean
from jaxmarl_lab.core.spaces import Box

# -- the env adapter ---------------------------------------------------------------------


class BraxAdapter(BraxEnv):
    """A multi-robot env of the package as a brax ``Env``; build it with :func:`to_brax`.

    Layout. ``obs[i * D:(i + 1) * D]`` is robot ``i``'s block, ``D = d + 1``: its ``d``
    observation values then ``1.0`` if it is active (0.0 if its slot is unused or it
    failed; the env's own observation of an inactive robot is zeros). The flag lets the
    networks average value and Q over the active robots only and give inactive robots a
    constant action distribution. ``action[i * a:(i + 1) * a]`` is robot ``i``'s action.

    Semantics of one step (``env.step`` once; brax's ``action_repeat`` repeats it):

    * reward: the mean over the robots active after the step of the env's per-robot
      reward (0 when none is); inactive robots earn 0 in the env, so they are left out of
      the mean rather than dragging it towards 0.
    * done: 1.0 when the env's episode terminated (any robot's ``info["terminated"]``,
      e.g. transport's success). The env's own time limit (``truncated``) is NOT a done:
      brax's ``EpisodeWrapper`` is the time limit (``episode_length``), and only for that
      one does it mark ``truncation`` so PPO and SAC bootstrap through it; an env timeout
      reported as done would be learnt as a terminal state. Keep
      ``episode_length <= max_steps`` (the config checks it) so the env is never stepped
      past its own limit; ``info["env_truncated"]`` reports it anyway.
    * metrics (summed per episode by brax's evaluator, so ``eval/episode_success`` is the
      success rate): ``success`` (1.0 on the step the episode ends with
      ``info["success"]``, or with ``terminated`` for an env without a success flag),
      ``terminated``, and ``active_robots_per_step`` (the evaluator divides ``*_per_step``
      sums by the episode length in env steps, so with ``action_repeat`` k it reads k
      times too small).
    """

    def __init__(self, env, params):
        space = env.action_space
        if not isinstance(space, Box):
            hint = (" (set env.action_type: continuous)"
                    if hasattr(env, "action_type") else "")
            raise ConfigError(f"{type(env).__name__} has a discrete action space ({space}); "
                              f"brax's PPO and SAC need a continuous Box{hint}")
        if not (math.isfinite(space.low) and math.isfinite(space.high)):
            raise ConfigError(f"{type(env).__name__}'s action bounds [{space.low}, "
                              f"{space.high}] must be finite to rescale brax's [-1, 1]")
        if env.reset_mode != "team":
            raise ConfigError(f"{type(env).__name__} resets robots one by one "
                              "(reset_mode 'agent'); a brax env has one episode per env")
        self.env, self.params = env, params
        self.num_agents = int(env.num_agents)
        self.obs_dim = int(math.prod(env.observation_shape))
        self.act_dim = int(math.prod(space.shape))
        self.low, self.high = float(space.low), float(space.high)

    # -- sizes ----------------------------------------------------------------------------

    @property
    def robot_obs_size(self) -> int:
        """``D``: one robot's block of the flat observation (its values and its flag)."""
        return self.obs_dim + 1

    @property
    def observation_size(self) -> int:
        return self.num_agents * self.robot_obs_size

    @property
    def action_size(self) -> int:
        return self.num_agents * self.act_dim

    @property
    def backend(self) -> str:
        return "jaxmarl_lab"

    # -- conversions ----------------------------------------------------------------------

    def flat_obs(self, obs, active):
        """``[n, *obs_shape]`` and ``active[n]`` -> ``[n * D]``."""
        obs = jnp.asarray(obs, jnp.float32).reshape(self.num_agents, self.obs_dim)
        return jnp.concatenate([obs, active.astype(jnp.float32)[:, None]], -1).reshape(-1)

    def env_actions(self, action):
        """brax's ``[n * a]`` in [-1, 1] (clipped) -> the env's ``[n, *shape]`` in its bounds."""
        a = jnp.clip(jnp.asarray(action, jnp.float32), -1.0, 1.0)
        a = self.low + 0.5 * (a + 1.0) * (self.high - self.low)
        return a.reshape((self.num_agents, *self.env.action_space.shape))

    # -- brax API -------------------------------------------------------------------------

    def reset(self, rng: jax.Array) -> State:
        key_reset, key_next = jax.random.split(rng)
        obs, state = self.env.reset(key_reset, self.params)
        zero = jnp.zeros((), jnp.float32)
        metrics = {"success": zero, "terminated": zero,
                   "active_robots_per_step": zero}
        info = {"rng": key_next, "env_truncated": zero}
        return State(pipeline_state=state, obs=self.flat_obs(obs, state.active),
                     reward=zero, done=zero, metrics=metrics, info=info)

    def step(self, state: State, action: jax.Array) -> State:
        key_step, key_next = jax.random.split(state.info["rng"])
        obs, env_state, reward, _, info = self.env.step(
            key_step, state.pipeline_state, self.env_actions(action), self.params)
        active = env_state.active
        count = active.sum()
        team = jnp.where(active, reward, 0.0).sum() / jnp.maximum(count, 1)
        terminated = jnp.any(info["terminated"])
        success = jnp.any(info.get("success", info["terminated"])) & terminated
        f32 = jnp.float32
        metrics = {"success": success.astype(f32), "terminated": terminated.astype(f32),
                   "active_robots_per_step": count.astype(f32)}
        # new dicts: the input state stays as it was (brax's wrappers keep their own keys)
        info = {**state.info, "rng": key_next,
                "env_truncated": jnp.any(info["truncated"]).astype(f32)}
        return state.replace(pipeline_state=env_state, obs=self.flat_obs(obs, active),
                             reward=team.astype(f32), done=terminated.astype(f32),
                             metrics={**state.metrics, **metrics}, info=info)


def to_brax(env, params) -> BraxAdapter:
    """``env`` (an env of the package with a continuous Box action space) and its
    ``params`` as a brax ``Env``; see :class:`BraxAdapter` for the layout and semantics."""
    return BraxAdapter(env, params)


# -- shared per-robot networks -----------------------------------------------------------


def _flat_size(observation_size) -> int:
    """brax passes an int (SAC) or the observation's shape tuple (PPO)."""
    if isinstance(observation_size, dict):
        raise ConfigError("the shared per-robot networks take flat observations, not a dict")
    size = jax.tree_util.tree_leaves(observation_size)
    return int(size[-1])


def _split_sizes(observation_size, action_size, num_agents):
    obs, act = _flat_size(observation_size), int(action_size)
    if num_agents < 1 or obs % num_agents or act % num_agents:
        raise ConfigError(f"observation size {obs} and action size {act} must both divide "
                          f"into num_agents = {num_agents} robot blocks")
    return obs // num_agents, act // num_agents


def _pooled(processor_params, n: int, block: int):
    """The normaliser's statistics pooled over the robot slots: every slot gets the mean and
    the std of all slots' values together (equal counts per slot), so one network sees
    every robot's observation through the same transform. A state without statistics
    (brax's identity preprocessor ignores it) passes through."""
    mean, std = getattr(processor_params, "mean", None), getattr(processor_params, "std", None)
    if not isinstance(mean, jax.Array) or mean.shape[-1:] != (n * block,):
        return processor_params
    m, s = mean.reshape(n, block), std.reshape(n, block)
    pooled_mean = m.mean(0)
    pooled_std = jnp.sqrt((s * s + (m - pooled_mean) ** 2).mean(0))
    return processor_params.replace(mean=jnp.tile(pooled_mean, n), std=jnp.tile(pooled_std, n))


class _Robots:
    """Splits a flat observation ``[..., n * D]`` into the preprocessed per-robot inputs
    ``[..., n, D - 1]`` and the active mask ``[..., n]`` (read from the raw flag)."""

    def __init__(self, n: int, block: int, preprocess, pool_normalizer: bool):
        self.n, self.block, self.preprocess, self.pool = n, block, preprocess, pool_normalizer

    def __call__(self, processor_params, obs):
        if self.pool:
            processor_params = _pooled(processor_params, self.n, self.block)
        shape = obs.shape[:-1] + (self.n, self.block)
        mask = obs.reshape(shape)[..., -1] > 0.5
        x = self.preprocess(obs, processor_params).reshape(shape)[..., :-1]
        return x, mask

    def dummy(self):
        return jnp.zeros((1, self.n, self.block - 1))


def _masked_mean(values, mask):
    """Mean over the robot axis (-2 of ``values [..., n, k]``) of the active robots."""
    w = mask.astype(values.dtype)[..., None]
    return (values * w).sum(-2) / jnp.maximum(w.sum(-2), 1.0)


class _Critics(linen.Module):
    """``n_critics`` per-robot MLPs -> ``[..., n, n_critics]``."""

    hidden_layer_sizes: Sequence[int]
    activation: Any
    n_critics: int

    @linen.compact
    def __call__(self, x):
        return jnp.concatenate([
            networks.MLP(layer_sizes=list(self.hidden_layer_sizes) + [1],
                         activation=self.activation)(x)
            for _ in range(self.n_critics)], -1)


def _shared_policy(robots: _Robots, act: int, hidden, activation):
    """One per-robot MLP ``[D - 1] -> [2 a]`` (loc, raw scale), reassembled as
    ``[loc of robot 0..n-1 | raw scale of robot 0..n-1]``: NormalTanhDistribution splits the
    last axis into halves, and the env adapter reads action ``i * a:(i + 1) * a`` as robot
    ``i``'s. Inactive robots get loc 0 and raw scale 0, constants with no gradient."""
    module = networks.MLP(layer_sizes=list(hidden) + [2 * act], activation=activation)

    def apply(processor_params, policy_params, obs):
        x, mask = robots(processor_params, obs)
        out = jnp.where(mask[..., None], module.apply(policy_params, x), 0.0)
        loc, scale = out[..., :act], out[..., act:]
        lead = obs.shape[:-1]
        return jnp.concatenate([loc.reshape(lead + (-1,)), scale.reshape(lead + (-1,))], -1)

    return networks.FeedForwardNetwork(init=lambda key: module.init(key, robots.dummy()),
                                       apply=apply)


def _shared_parts(observation_size, action_size, preprocess, num_agents, policy_hidden,
                  activation, distribution_type, pool_normalizer):
    """What both factories build: ``(activation fn, robots splitter, a, policy, brax
    distribution)``."""
    if distribution_type != "tanh_normal":
        raise ConfigError(f"distribution_type = {distribution_type!r} is not allowed: the "
                          "shared per-robot networks build brax's 'tanh_normal' only")
    activation = _activation(activation)
    block, act = _split_sizes(observation_size, action_size, num_agents)
    robots = _Robots(num_agents, block, preprocess, pool_normalizer)
    policy = _shared_policy(robots, act, policy_hidden, activation)
    dist = distribution.NormalTanhDistribution(event_size=action_size)
    return activation, robots, act, policy, dist


def _activation(activation):
    if isinstance(activation, str):
        if activation not in networks.ACTIVATION:
            raise ConfigError(f"activation {activation!r} is not one of brax's: "
                              + ", ".join(sorted(networks.ACTIVATION)))
        return networks.ACTIVATION[activation]
    return activation


def make_ppo_networks(
    observation_size: types.ObservationSize,
    action_size: int,
    preprocess_observations_fn: types.PreprocessObservationFn = types.identity_observation_preprocessor,  # noqa: E501
    *,
    num_agents: int,
    policy_hidden_layer_sizes: Sequence[int] = (64, 64),
    value_hidden_layer_sizes: Sequence[int] = (64, 64),
    activation: Any = linen.swish,
    distribution_type: Literal["tanh_normal"] = "tanh_normal",
    pool_normalizer: bool = True,
) -> ppo_networks.PPONetworks:
    """brax's PPO ``network_factory`` with one shared per-robot policy and value network.

    The team value is the mean of the per-robot values ``V(o_i)`` over the active robots
    (the same average as the team reward): a decomposition in the style of VDN, trained on
    brax's team return. ``pool_normalizer``: normalise every robot's observation with the
    statistics pooled over all slots (else slot ``i`` uses its own, and the "one network"
    would see each robot through a different input transform). Use
    ``functools.partial(make_ppo_networks, num_agents=n, ...)`` or
    :func:`ppo_network_factory`."""
    activation, robots, _, policy, dist = _shared_parts(
        observation_size, action_size, preprocess_observations_fn, num_agents,
        policy_hidden_layer_sizes, activation, distribution_type, pool_normalizer)
    value_module = _Critics(value_hidden_layer_sizes, activation, n_critics=1)

    def value_apply(processor_params, value_params, obs):
        x, mask = robots(processor_params, obs)
        return _masked_mean(value_module.apply(value_params, x), mask)[..., 0]

    value = networks.FeedForwardNetwork(
        init=lambda key: value_module.init(key, robots.dummy()), apply=value_apply)
    return ppo_networks.PPONetworks(policy_network=policy, value_network=value,
                                    parametric_action_distribution=dist)


def make_sac_networks(
    observation_size: int,
    action_size: int,
    preprocess_observations_fn: types.PreprocessObservationFn = types.identity_observation_preprocessor,  # noqa: E501
    *,
    num_agents: int,
    hidden_layer_sizes: Sequence[int] = (256, 256),
    activation: Any = linen.relu,
    distribution_type: Literal["tanh_normal"] = "tanh_normal",
    pool_normalizer: bool = True,
) -> sac_networks.SACNetworks:
    """brax's SAC ``network_factory``: the shared per-robot policy of
    :func:`make_ppo_networks`, and two per-robot Q-networks ``Q_k(o_i, a_i)`` whose team
    value is their mean over the active robots (so the actor's gradient for robot ``i``'s
    action flows through ``Q_k(o_i, a_i)`` only). brax's losses take the min over the two."""
    activation, robots, act, policy, dist = _shared_parts(
        observation_size, action_size, preprocess_observations_fn, num_agents,
        hidden_layer_sizes, activation, distribution_type, pool_normalizer)
    q_module = _Critics(hidden_layer_sizes, activation, n_critics=2)

    def q_apply(processor_params, q_params, obs, actions):
        x, mask = robots(processor_params, obs)
        a = actions.reshape(actions.shape[:-1] + (num_agents, act))
        return _masked_mean(q_module.apply(q_params, jnp.concatenate([x, a], -1)), mask)

    def q_init(key):
        return q_module.init(key, jnp.zeros((1, num_agents, robots.block - 1 + act)))

    q = networks.FeedForwardNetwork(init=q_init, apply=q_apply)
    return sac_networks.SACNetworks(policy_network=policy, q_network=q,
                                    parametric_action_distribution=dist)


def ppo_network_factory(env: BraxAdapter, **kwargs):
    """``make_ppo_networks`` bound to ``env``'s team size (and any of its keywords)."""
    return functools.partial(make_ppo_networks, num_agents=env.num_agents, **kwargs)


def sac_network_factory(env: BraxAdapter, **kwargs):
    """``make_sac_networks`` bound to ``env``'s team size (and any of its keywords)."""
    return functools.partial(make_sac_networks, num_agents=env.num_agents, **kwargs)


# -- brax 0.14.2 on jax 0.10 ---------------------------------------------------------------


def _device_put_replicated(x, devices):
    """What ``jax.device_put_replicated`` did (jax removed it in 0.10; brax 0.14.2, the
    newest, still calls it in ``ppo.train`` and ``sac.train``): every leaf stacked on a new
    leading axis of ``len(devices)``, one slice per device (the replacement of jax's pmap
    migration guide)."""
    devices = list(devices)
    # brax's pmap axis name, and no weak types: then the arrays brax's pmapped epoch gives
    # back have the same avals and shardings, and nothing compiles twice
    sharding = jax.sharding.NamedSharding(jax.sharding.Mesh(np.asarray(devices), ("i",)),
                                          jax.sharding.PartitionSpec("i"))

    def put(leaf):
        leaf = jnp.asarray(leaf)
        leaf = jnp.astype(leaf, leaf.dtype)
        return jax.device_put(jnp.broadcast_to(leaf[None], (len(devices), *leaf.shape)),
                              sharding)

    return jax.tree.map(put, x)


@contextlib.contextmanager
def brax_compat():
    """Provide ``jax.device_put_replicated`` while brax trains, if this jax lacks it."""
    try:
        jax.device_put_replicated  # noqa: B018
        missing = False
    except AttributeError:
        missing = True
    if missing:
        jax.device_put_replicated = _device_put_replicated
    try:
        yield
    finally:
        if missing:
            del jax.device_put_replicated


# -- configs -------------------------------------------------------------------------------


class PPONetworkOptions(Options):
    """Keywords of :func:`make_ppo_networks` (besides the team size, taken from the env)."""

    policy_hidden_layer_sizes: list[PositiveInt] = Field([64, 64], min_length=1)
    value_hidden_layer_sizes: list[PositiveInt] = Field([64, 64], min_length=1)
    activation: str = Field("swish", description="a name in brax.training.networks.ACTIVATION")
    pool_normalizer: bool = Field(True, description="normalise with statistics pooled over "
                                  "the robots (one input transform for the shared network)")


class SACNetworkOptions(Options):
    """Keywords of :func:`make_sac_networks` (besides the team size, taken from the env)."""

    hidden_layer_sizes: list[PositiveInt] = Field([256, 256], min_length=1)
    activation: str = Field("relu", description="a name in brax.training.networks.ACTIVATION")
    pool_normalizer: bool = True


class _TrainOptions(Options):
    """brax's train keywords both algorithms share; defaults are brax's (tested)."""

    num_timesteps: int = Field(ge=1, description="env steps to train (brax rounds up)")
    episode_length: int = Field(ge=1, description="brax's time limit, in env steps")
    action_repeat: int = Field(1, ge=1, description="env steps per brax step, same action")
    num_envs: int = Field(1, ge=1)
    num_eval_envs: int = Field(128, ge=1)
    num_evals: int = Field(1, ge=1, description="evals, the first before training if > 1")
    learning_rate: float = Field(1e-4, gt=0)
    discounting: float = Field(0.9, gt=0, le=1)
    normalize_observations: bool = False
    reward_scaling: float = Field(1.0, gt=0)
    deterministic_eval: bool = False
    max_devices_per_host: int | None = Field(None, ge=1)

    def devices(self) -> int:
        """The devices brax splits the envs over: this host's, at most max_devices_per_host."""
        return min(jax.local_device_count(), self.max_devices_per_host or 1 << 30)

    def check(self) -> None:
        """Cross-key checks, as one-sentence ConfigErrors naming the key, of what brax would
        otherwise assert (or fail to reshape) after compiling."""
        if self.episode_length % self.action_repeat:
            raise ConfigError(f"train.episode_length = {self.episode_length} is not allowed: "
                              f"it must be a multiple of train.action_repeat = "
                              f"{self.action_repeat} (brax's evaluator runs episode_length "
                              "// action_repeat steps)")

    def check_devices(self) -> None:
        """The checks that depend on this host's devices, before training (not when a saved
        run's config is read, :func:`load_policy`, which may be on another host)."""
        devices = self.devices()
        if self.num_envs % devices:
            raise ConfigError(f"train.num_envs = {self.num_envs} is not allowed: brax "
                              f"splits the envs over {devices} devices, so it must be a "
                              f"multiple of {devices} (or set train.max_devices_per_host)")


class PPOTrainOptions(_TrainOptions):
    """Keyword arguments of ``brax.training.agents.ppo.train`` (the scalar ones)."""

    entropy_cost: float = Field(1e-4, ge=0)
    unroll_length: int = Field(10, ge=1)
    batch_size: int = Field(32, ge=1)
    num_minibatches: int = Field(16, ge=1)
    num_updates_per_batch: int = Field(2, ge=1)
    num_resets_per_eval: int = Field(0, ge=0)
    clipping_epsilon: float = Field(0.3, gt=0)
    gae_lambda: float = Field(0.95, ge=0, le=1)
    max_grad_norm: float | None = Field(None, gt=0)
    normalize_advantage: bool = True
    vf_loss_coefficient: float = Field(0.5, ge=0)

    def check(self) -> None:
        super().check()
        if (self.batch_size * self.num_minibatches) % self.num_envs:
            raise ConfigError(f"train.num_envs = {self.num_envs} is not allowed: "
                              f"batch_size * num_minibatches = "
                              f"{self.batch_size * self.num_minibatches} must be a multiple of "
                              "it (brax's ppo.train asserts it)")

    def check_devices(self) -> None:
        super().check_devices()
        devices = self.devices()
        if self.batch_size % devices:  # each device cuts its share into num_minibatches
            raise ConfigError(f"train.batch_size = {self.batch_size} is not allowed: brax "
                              f"splits each batch over {devices} devices, so it must be a "
                              f"multiple of {devices} (or set train.max_devices_per_host)")


class SACTrainOptions(_TrainOptions):
    """Keyword arguments of ``brax.training.agents.sac.train`` (the scalar ones)."""

    batch_size: int = Field(256, ge=1)
    tau: float = Field(0.005, gt=0, le=1)
    min_replay_size: int = Field(0, ge=0)
    max_replay_size: int | None = Field(None, ge=1)
    grad_updates_per_step: int = Field(1, ge=1)

    def check(self) -> None:
        super().check()
        if self.min_replay_size >= self.num_timesteps:
            raise ConfigError(f"train.min_replay_size = {self.min_replay_size} is not "
                              f"allowed: it must be below train.num_timesteps = "
                              f"{self.num_timesteps} (else nothing trains)")
        # brax's prefill steps every env until min_replay_size is reached, action_repeat
        # env steps a step, and counts them against num_timesteps
        prefill = -(-self.min_replay_size // self.num_envs) * self.num_envs * self.action_repeat
        if prefill > self.num_timesteps:
            raise ConfigError(f"train.num_timesteps = {self.num_timesteps} is not allowed: "
                              f"filling the replay buffer to min_replay_size = "
                              f"{self.min_replay_size} takes {prefill} env steps "
                              f"({self.num_envs} envs x action_repeat {self.action_repeat}), "
                              "so it must be at least that")

    def check_devices(self) -> None:
        super().check_devices()
        devices = self.devices()
        per_device = (self.max_replay_size or self.num_timesteps) // devices
        # brax's buffer holds max_replay_size // devices a device, and each step inserts
        # num_envs // devices there; after the prefill it asserts min_replay_size is held
        if per_device < max(self.num_envs // devices, -(-self.min_replay_size // devices)):
            raise ConfigError(f"train.max_replay_size = {self.max_replay_size} is not "
                              f"allowed: a device's buffer ({per_device} transitions, over "
                              f"{devices} device(s)) must take one step of its "
                              f"{self.num_envs // devices} envs and hold its share of "
                              f"min_replay_size = {self.min_replay_size}")


class BraxRunOptions(Options):
    seed: Seed = Field(0, description="brax's seed")
    out_dir: str = Field("runs", min_length=1, description="root of run directories")
    name: RunName = Field(None, min_length=1, description="run directory name (default: time)")
    progress: bool = Field(True, description="show a progress bar")


class BraxExperiment(Options):
    experiment: ExperimentName = Field(min_length=1)
    algorithm: Literal["ppo", "sac"]
    env: dict[str, Any]
    network: dict[str, Any] = Field(default_factory=dict)
    train: dict[str, Any]
    run: BraxRunOptions = Field(default_factory=BraxRunOptions)


ALGORITHMS = {"ppo": (PPONetworkOptions, PPOTrainOptions),
              "sac": (SACNetworkOptions, SACTrainOptions)}


class BraxConfig:
    """A validated brax experiment: the env (as in every config), the network keywords,
    brax's train keywords and the run options; ``data`` is the resolved dict."""

    def __init__(self, data: dict):
        from jaxmarl_lab.core.registry import env_spec

        top = validate_model(BraxExperiment, data)
        env_data = dict(top.env)
        if "id" not in env_data:
            raise ConfigError("missing required key 'env.id'")
        self.experiment, self.algorithm, self.run = top.experiment, top.algorithm, top.run
        self.env_spec = env_spec(str(env_data.pop("id")))
        self.env_options = validate_model(self.env_spec.options, env_data, "env")
        network_model, train_model = ALGORITHMS[self.algorithm]
        self.network = validate_model(network_model, top.network, "network")
        self.train = validate_model(train_model, top.train, "train")
        if self.network.activation not in networks.ACTIVATION:
            raise ConfigError(f"network.activation = {self.network.activation!r} is not "
                              f"allowed: it must be one of brax's activations; "
                              + did_you_mean(self.network.activation, networks.ACTIVATION))
        self.data = {
            "experiment": self.experiment, "algorithm": self.algorithm,
            "env": {"id": self.env_spec.id, **self.env_options.model_dump(by_alias=True)},
            "network": self.network.model_dump(), "train": self.train.model_dump(),
            "run": self.run.model_dump()}
        self.train.check()
        env = self.brax_env()  # the adapter's checks (continuous actions, team resets)
        max_steps = getattr(env.params, "max_steps", None)
        if max_steps is not None and self.train.episode_length > int(max_steps):
            raise ConfigError(
                f"train.episode_length = {self.train.episode_length} is not allowed: it must "
                f"be at most the env's max_steps = {int(max_steps)} (brax's time limit must "
                "end an episode no later than the env's own; docs/brax.md)")

    def build_env(self):
        return self.env_spec.build(self.env_options)

    def brax_env(self) -> BraxAdapter:
        return to_brax(*self.build_env())

    def network_factory(self, env: BraxAdapter):
        make = make_ppo_networks if self.algorithm == "ppo" else make_sac_networks
        kwargs = self.network.model_dump()
        kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in kwargs.items()}
        return functools.partial(make, num_agents=env.num_agents, **kwargs)


def load_config(path, overrides=()) -> BraxConfig:
    """A brax config file with ``a.b=value`` overrides, validated."""
    return BraxConfig(apply_overrides(read_yaml(path), parse_overrides(list(overrides))))


# -- training ------------------------------------------------------------------------------


def _algorithm(name: str):
    if name == "ppo":
        from brax.training.agents.ppo import checkpoint as ckpt
        from brax.training.agents.ppo import train as module
    else:
        from brax.training.agents.sac import checkpoint as ckpt
        from brax.training.agents.sac import train as module
    return module, ckpt


def _scalars(metrics: dict) -> dict:
    out = {}
    for name, value in metrics.items():
        arr = np.asarray(value)
        if arr.size == 1:
            out[name] = float(arr.reshape(()))
    return out


def _line(step: int, metrics: dict) -> str:
    parts = [f"env step {step:,}"]
    if "eval/episode_reward" in metrics:
        parts.append(f"eval reward {metrics['eval/episode_reward']:.2f} "
                     f"± {metrics.get('eval/episode_reward_std', float('nan')):.2f}")
    if "eval/episode_success" in metrics:
        parts.append(f"success {metrics['eval/episode_success']:.3f}")
    if "training/sps" in metrics:
        parts.append(f"{metrics['training/sps']:,.0f} steps/s")
    return "  ".join(parts)


@dataclasses.dataclass
class BraxResult:
    summary: dict
    evals: list[dict]  # every eval's metrics, in order (the lines of metrics.jsonl)
    make_policy: Any  # brax's make_policy(params, deterministic=False)
    params: Any  # brax's final parameters (normalizer, policy[, value])


def train(cfg: BraxConfig, run_dir: Path | None = None, quiet: bool = False) -> BraxResult:
    """Train ``cfg`` with brax; with ``run_dir``, write config.yaml, metrics.jsonl (one line
    per eval), ``params/<step>/`` (brax's checkpoint of the final parameters) and
    summary.json."""
    from jaxmarl_lab.core.progress import Progress
    from jaxmarl_lab.core.runner import check_new_run_dir, write_summary

    cfg.train.check_devices()  # here, not in the config: a saved run loads on any host
    module, ckpt = _algorithm(cfg.algorithm)
    env = cfg.brax_env()
    factory = cfg.network_factory(env)
    kwargs = cfg.train.model_dump()
    metrics_file = None
    if run_dir is not None:
        run_dir = Path(run_dir)
        check_new_run_dir(cfg, run_dir)
        (run_dir / "config.yaml").write_text(dump_yaml(cfg.data))
        metrics_file = open(run_dir / "metrics.jsonl", "w")
    evals: list[dict] = []
    start = time.perf_counter()
    bar = Progress(total=cfg.train.num_timesteps, unit="env steps",
                   description=cfg.experiment, enabled=cfg.run.progress and not quiet)

    def progress_fn(step, metrics):
        row = {"eval": len(evals), "env_steps": int(step),
               "wall_time": round(time.perf_counter() - start, 3), **_scalars(metrics)}
        evals.append(row)
        if metrics_file is not None:
            metrics_file.write(json.dumps(row) + "\n")
            metrics_file.flush()
        bar.update(min(int(step), cfg.train.num_timesteps))
        if not quiet:
            bar.note(_line(int(step), row))

    try:
        with bar, brax_compat():
            make_policy, params, _ = module.train(environment=env, network_factory=factory,
                                        progress_fn=progress_fn, seed=cfg.run.seed, **kwargs)
    finally:
        if metrics_file is not None:
            metrics_file.close()
    elapsed = time.perf_counter() - start
    final = evals[-1] if evals else {}
    steps = final.get("env_steps", 0)
    summary = {
        "experiment": cfg.experiment, "algorithm": cfg.algorithm, "env": cfg.env_spec.id,
        "finished": True, "env_steps": steps, "wall_time_s": round(elapsed, 3),
        "num_evals": len(evals),
        "eval_reward_first": evals[0].get("eval/episode_reward") if evals else None,
        "eval_reward_final": final.get("eval/episode_reward"),
        "eval_reward_final_std": final.get("eval/episode_reward_std"),
        "success_rate_final": final.get("eval/episode_success"),
        "eval_episode_length_final": final.get("eval/avg_episode_length"),
    }
    if run_dir is not None:
        config = ckpt.network_config(observation_size=env.observation_size,
                                     action_size=env.action_size,
                                     normalize_observations=cfg.train.normalize_observations,
                                     network_factory=factory)
        ckpt.save(run_dir / "params", steps, params, config)
        summary["params"] = str(Path("params") / f"{steps:012d}")
        write_summary(run_dir, summary, replace=True)
    return BraxResult(summary=summary, evals=evals, make_policy=make_policy, params=params)


def load_policy(run_dir, deterministic: bool = True):
    """``(brax env, policy)`` of a ``train-brax`` run: brax's ``load_policy`` on the saved
    parameters; ``policy(obs[..., n * D], key) -> (action[..., n * a], extras)``."""
    run_dir = Path(run_dir)
    summary_path = run_dir / "summary.json"
    if not (run_dir / "config.yaml").is_file() or not summary_path.is_file():
        raise ConfigError(f"run directory {str(run_dir)!r} is not a train-brax run: it needs "
                          "config.yaml and summary.json")
    cfg = BraxConfig(read_yaml(run_dir / "config.yaml", written=True))
    _, ckpt = _algorithm(cfg.algorithm)
    make = make_ppo_networks if cfg.algorithm == "ppo" else make_sac_networks
    path = run_dir / json.loads(summary_path.read_text())["params"]
    return cfg.brax_env(), ckpt.load_policy(path, network_factory=make,
                                            deterministic=deterministic)
