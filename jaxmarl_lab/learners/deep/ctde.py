"""Centralised training, decentralised execution (paper 001, Sec. 3.2.1, Algorithm 1).

One network is shared by every robot: each robot acts from its own observation, every
robot's transition ``(o_t^i, a_t^i, r_t^i, o_{t+1}^i, done)`` goes into one replay buffer,
and one learning step per env step updates the shared network. :class:`CTDE` is that loop;
the value-based (:mod:`.dqn`) and actor-critic (:mod:`.actor_critic`) learners supply the
networks, the exploration and the update.

A run's whole training (env steps, buffer inserts, updates) is one jitted ``lax.scan`` per
chunk, vmapped over runs by the runner; the hyperparameters of :class:`Hyper` are traced
per run, so a sweep over them is a vmap.

Choices where the thesis is silent (docs/deep_learners.md has the reasons and numbers):

* ``num_envs`` episodes run side by side in one run and all feed its buffer (default 1,
  the thesis). One learning step per *vector* step, so ``num_envs`` trades updates per
  transition for wall-clock speed.
* Only robots in use and attached store transitions. A robot that fails (detaches) ends its
  own episode there: that transition is terminal for it, since it earns nothing more. A time
  limit is not terminal: its last transition bootstraps (``info["truncated"]``).
* Learning starts once the buffer holds ``max(batch_size, learning_starts)`` transitions.
* The epsilon and noise schedules count env (vector) steps of the run.
* Model selection ("weights saved every 10 episodes, the best kept by success rate",
  Sec. 4.1). ``select_by: training`` (default): every ``save_every`` completed episodes the
  success rate of those episodes (training episodes, with exploration) is compared with
  the best so far and, if at least as good, the current weights become the best model.
  ``select_by: greedy``: after every chunk the current network runs ``eval_episodes``
  greedy episodes, the same fixed scenarios for every model, and is kept if it scores at
  least the best (:meth:`CTDE.greedy_score`); training success can be high while the greedy
  policy is poor (an epsilon-greedy team pushes better than its greedy self early on).
  ``act`` (evaluation) uses the best model; the last one stays in ``params``.
* A run stops changing when it reaches ``n_episodes``: later steps of its last chunk store
  nothing and update nothing, so the result does not depend on the chunk size.
* Discrete observations (state indices) are one-hot encoded for the network.
* A curriculum (``env.episode_params``, the transport gate's) sets the params of the
  episodes that start at each step from the run's completed-episode count (the first
  ``num_envs`` are episode 0's); greedy selection and ``evaluate`` test the task itself
  (the curriculum's last stage).
* Adam's step size is traced (``learning_rate`` per run): the optimizer is
  ``scale_by_adam`` followed by ``-learning_rate``, which is ``optax.adam`` exactly.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

import jax
import jax.numpy as jnp
import optax
from flax import struct
from pydantic import Field

from jaxmarl_lab.core.config import Options
from jaxmarl_lab.core.env import AutoReset
from jaxmarl_lab.core.errors import ConfigError
from jaxmarl_lab.core.rollout import run_episodes
from jaxmarl_lab.core.spaces import Discrete
from jaxmarl_lab.learners.deep import replay
from jaxmarl_lab.metrics.stats import SHARE


class DeepOptions(Options):
    """Options shared by the deep learners (defaults: paper 001, Sec. 4.1)."""

    steps_per_chunk: int = Field(500, ge=1, description="env (vector) steps per jitted chunk")
    n_episodes: int = Field(1000, ge=1, description="training episodes per run")
    num_envs: int = Field(1, ge=1, description="episodes run side by side, one buffer")
    learning_rate: float = Field(1e-4, gt=0, description="Adam step size")
    gamma: float = Field(0.99997, ge=0, le=1, description="discount factor")
    buffer_size: int = Field(1_000_000, ge=1, description="replay capacity, transitions")
    batch_size: int = Field(100, ge=1, description="transitions per learning step")
    learning_starts: int = Field(1000, ge=1, description="transitions stored before learning")
    updates_per_step: int = Field(1, ge=1, description="learning steps per env step")
    target_update: Literal["hard", "soft"] = Field(
        "hard", description="hard: copy every target_every learning steps; soft: Polyak tau")
    target_every: int = Field(1000, ge=1, description="learning steps between hard copies")
    tau: float = Field(0.005, gt=0, le=1, description="soft target update rate")
    reward_scale: float = Field(1.0, gt=0, description="rewards are multiplied by this")
    max_grad_norm: float | None = Field(None, gt=0, description="clip gradients (None: no)")
    save_every: int = Field(10, ge=1, description="episodes per model-selection window")
    select_by: Literal["training", "greedy"] = Field(
        "training", description="best model by its window's training success, or by greedy "
        "episodes of the current network after every chunk")
    eval_episodes: int = Field(8, ge=1, description="greedy episodes per chunk (select_by: "
                               "greedy)")


@dataclasses.dataclass(frozen=True)
class Static:
    """Options that shape the compiled program (hashable, part of the jit cache key)."""

    steps_per_chunk: int
    n_episodes: int
    num_envs: int
    hidden: tuple[int, ...]
    buffer_size: int
    batch_size: int
    learning_starts: int
    updates_per_step: int
    target_update: str
    target_every: int
    save_every: int
    select_by: str
    eval_episodes: int
    max_grad_norm: float | None
    algo: tuple  # the learner's own static options, as (name, value) pairs

    def get(self, name: str):
        return dict(self.algo)[name]


@struct.dataclass
class Hyper:
    """Traced hyperparameters of one run (vmap them for a sweep)."""

    learning_rate: jax.Array
    gamma: jax.Array
    reward_scale: jax.Array
    tau: jax.Array
    epsilon_start: jax.Array
    epsilon_decay: jax.Array  # per env step
    epsilon_min: jax.Array
    exploration_noise: jax.Array  # Gaussian sigma, in units of the action bound
    target_noise: jax.Array  # TD3 target smoothing sigma, in units of the action bound
    noise_clip: jax.Array  # in units of the action bound


HYPER_DEFAULTS = {"epsilon_start": 1.0, "epsilon_decay": 0.0, "epsilon_min": 0.0,
                  "exploration_noise": 0.0, "target_noise": 0.0, "noise_clip": 0.0}


@struct.dataclass
class DeepState:
    key: jax.Array
    step: jax.Array  # int32: env (vector) steps of this run
    updates: jax.Array  # int32: learning steps taken
    env_state: Any  # [num_envs, ...]
    env_params: Any
    obs: jax.Array  # [num_envs, num_agents, ...]
    params: Any  # the online network(s)
    target_params: Any
    opt_state: Any
    buffer: replay.Replay
    episode_return: jax.Array  # [num_envs, num_agents]: reward summed over the episode
    episode_agents: jax.Array  # bool[num_envs, num_agents]: active at some step of it
    episodes: jax.Array  # int32: completed episodes (agent-episodes for per-agent resets)
    successes: jax.Array  # f32: completed episodes that reached the goal
    window: jax.Array  # f32[3]: episodes, successes, return sum of the open window
    last_window: jax.Array  # f32[2]: success rate and mean return of the last full window
    best_score: jax.Array  # f32: best selection score so far (-1: none yet)
    best_params: Any  # the acting network that scored it (what ``act`` evaluates)
    best_episode: jax.Array  # int32: episodes completed when it was taken
    loss: jax.Array  # f32: mean loss of the last chunk's learning steps
    eval_key: jax.Array  # the fixed episodes of greedy selection (the same for every model)
    hyper: Hyper
    env: Any = struct.field(pytree_node=False)
    static: Static = struct.field(pytree_node=False)


def features(env, obs):
    """What the network reads: discrete observations one-hot, the rest as float32."""
    space = env.observation_space
    if isinstance(space, Discrete):
        return jax.nn.one_hot(obs, space.n, dtype=jnp.float32)
    return obs.astype(jnp.float32)


def optimizer(static: Static) -> optax.GradientTransformation:
    """Adam without its step size (that is traced, :func:`apply_updates`)."""
    adam = optax.scale_by_adam()
    if static.max_grad_norm is None:
        return adam
    return optax.chain(optax.clip_by_global_norm(static.max_grad_norm), adam)


def adam_step(static: Static, params, grads, opt_state, learning_rate):
    """One Adam step with a traced learning rate: ``optax.adam(learning_rate)``."""
    updates, opt_state = optimizer(static).update(grads, opt_state, params)
    params = jax.tree.map(lambda p, u: p - learning_rate * u, params, updates)
    return params, opt_state


def update_target(static: Static, hyper: Hyper, target, params, updates):
    """Hard copy every ``target_every`` learning steps, or a Polyak step every one."""
    if static.target_update == "soft":
        return jax.tree.map(lambda t, p: (1 - hyper.tau) * t + hyper.tau * p, target, params)
    copy = updates % static.target_every == 0
    return jax.tree.map(lambda t, p: jnp.where(copy, p, t), target, params)


def select(flag, new, old):
    return jax.tree.map(lambda a, b: jnp.where(flag, a, b), new, old)


def selection_score(success, steps, took_part, max_steps, per_agent: bool) -> jax.Array:
    """Greedy selection's score from ``[episodes, agents]`` results: the success rate, ties
    broken by fewer steps (+ 1e-3 x the share of the time limit left, averaged; below one
    episode's worth of success). A team episode (``reset_mode`` "team") succeeds when any
    robot does and lasts as long as its last robot; with per-agent resets every agent that
    took part scores its own episode, as the training counts do."""
    if per_agent:
        n = jnp.maximum(took_part.sum(), 1)
        left = jnp.where(took_part, (max_steps - steps) / max_steps, 0.0)
        return ((success & took_part).sum() + 1e-3 * left.sum()) / n
    team_steps = jnp.where(took_part, steps, 0).max(-1)
    return (success.any(-1).astype(jnp.float32).mean()
            + 1e-3 * ((max_steps - team_steps) / max_steps).mean())


class CTDE:
    """The shared loop. Subclasses implement the network-specific hooks below."""

    unit = "episodes"
    #: its summary numbers' ranges (core/learner.py's optional ``summary_bounds``)
    summary_bounds = {"training_success_rate": SHARE, "last_window_success_rate": SHARE}
    options_model: type[DeepOptions] = DeepOptions
    #: ``act`` reads only the shared network, so a model applies to any team size
    shared_policy = True
    #: ``report`` draws from a metrics.jsonl (the state keeps no history): the runner says
    #: which file and which of its run ids the state's rows are (``runner.draw_report``)
    reports_from_metrics = True

    # -- hooks ------------------------------------------------------------------------
    def check_env(self, env) -> None:
        raise NotImplementedError

    def static_options(self, config) -> dict:
        """The learner's own static options (beyond :class:`Static`'s)."""
        return {}

    def init_networks(self, key, env, static: Static, x) -> tuple[Any, Any, Any]:
        """(params, acting params, opt_state) for one example input ``x``."""
        raise NotImplementedError

    def acting_params(self, params):
        """The part of ``params`` that picks actions (kept as the best model)."""
        return params

    def explore(self, env, static: Static, hyper: Hyper, params, x, key, step):
        """Training actions for inputs ``x`` [..., d]."""
        raise NotImplementedError

    def greedy(self, env, static: Static, acting, x):
        """Evaluation actions for inputs ``x`` [..., d]."""
        raise NotImplementedError

    def learn(self, env, static: Static, hyper: Hyper, params, target, opt_state, batch, key,
              updates):
        """One learning step: (params, target, opt_state, loss)."""
        raise NotImplementedError

    def schedule(self, static: Static, hyper: Hyper, step):
        """The exploration level reported per chunk (epsilon, or the noise sigma)."""
        raise NotImplementedError

    # -- configuration ----------------------------------------------------------------
    def hyper(self, config) -> Hyper:
        values = {k: getattr(config, k, v) for k, v in HYPER_DEFAULTS.items()}
        return Hyper(learning_rate=jnp.float32(config.learning_rate),
                     gamma=jnp.float32(config.gamma),
                     reward_scale=jnp.float32(config.reward_scale),
                     tau=jnp.float32(config.tau),
                     **{k: jnp.float32(v) for k, v in values.items()})

    def check_options(self, env_options, options) -> None:
        n = getattr(env_options, "max_agents", getattr(env_options, "num_agents", 1))
        per_step = options.num_envs * n
        if options.buffer_size < per_step:
            raise ConfigError(
                f"learner.buffer_size = {options.buffer_size} is not allowed: one env step "
                f"stores up to num_envs x robot slots = {per_step} transitions, the buffer "
                "must hold at least that many")

    def make_static(self, config) -> Static:
        return Static(
            steps_per_chunk=config.steps_per_chunk, n_episodes=config.n_episodes,
            num_envs=config.num_envs, hidden=tuple(config.hidden),
            buffer_size=config.buffer_size, batch_size=config.batch_size,
            learning_starts=config.learning_starts, updates_per_step=config.updates_per_step,
            target_update=config.target_update, target_every=config.target_every,
            save_every=config.save_every, select_by=config.select_by,
            eval_episodes=config.eval_episodes, max_grad_norm=config.max_grad_norm,
            algo=tuple(sorted(self.static_options(config).items())))

    # -- API --------------------------------------------------------------------------
    def init(self, key, env, params, config, hyper: Hyper | None = None) -> DeepState:
        self.check_env(env)
        env = env if isinstance(env, AutoReset) else AutoReset(env)
        static = self.make_static(config)
        hyper = self.hyper(config) if hyper is None else hyper
        if static.select_by == "greedy" and not hasattr(params, "max_steps"):
            raise ConfigError(
                "learner.select_by = 'greedy' is not allowed for this env: its episodes have "
                "no time limit (max_steps) to evaluate within; use 'training'")
        key, k_reset, k_net, k_eval = jax.random.split(key, 4)
        e, n = static.num_envs, env.num_agents
        obs, env_state = jax.vmap(env.reset, (0, None))(jax.random.split(k_reset, e),
                                                         env.episode_params(params, 0))
        x = features(env, obs[0, 0])
        net, acting, opt_state = self.init_networks(k_net, env, static, x)
        action = self.greedy(env, static, acting, x)
        example = {"obs": obs[0, 0], "action": action, "reward": jnp.float32(0),
                   "next_obs": obs[0, 0], "terminal": jnp.bool_(False)}
        return DeepState(
            key=key, step=jnp.int32(0), updates=jnp.int32(0), env_state=env_state,
            env_params=params, obs=obs, params=net, target_params=net, opt_state=opt_state,
            buffer=replay.init(static.buffer_size, example),
            episode_return=jnp.zeros((e, n), jnp.float32),
            episode_agents=env_state.active, episodes=jnp.int32(0),
            successes=jnp.float32(0), window=jnp.zeros(3, jnp.float32),
            last_window=jnp.zeros(2, jnp.float32), best_score=jnp.float32(-1),
            best_params=acting, best_episode=jnp.int32(0), loss=jnp.float32(0),
            eval_key=k_eval, hyper=hyper, env=env, static=static)

    def finished_episodes(self, state: DeepState) -> jax.Array:
        """Episodes as the progress counts them (agent-episodes / agents for per-agent
        resets)."""
        if state.env.reset_mode == "agent":
            return state.episodes // state.env.num_agents
        return state.episodes

    def progress(self, state: DeepState):
        return self.finished_episodes(state), jnp.int32(state.static.n_episodes)

    def env_step(self, state: DeepState) -> tuple[DeepState, dict]:
        """One vector step: act, step every env, store the live transitions, learn once
        (``updates_per_step`` times), count episodes and select the best model."""
        env, static, hyper = state.env, state.static, state.hyper
        key, k_act, k_env, k_learn = jax.random.split(state.key, 4)
        live = self.finished_episodes(state) < static.n_episodes
        x = features(env, state.obs)
        actions = self.explore(env, static, hyper, state.params, x, k_act, state.step)
        # a curriculum stages the episodes that start now (greedy selection tests the task)
        params = env.episode_params(state.env_params, self.finished_episodes(state))
        obs, env_state, reward, done, info = jax.vmap(env.step, (0, 0, 0, None))(
            jax.random.split(k_env, static.num_envs), state.env_state, actions, params)
        active = state.env_state.active  # [E, N]: robots acting in this step
        detached = active & ~env_state.active & ~done
        items = {"obs": state.obs, "action": actions, "reward": reward,
                 "next_obs": info["final_obs"], "terminal": info["terminated"] | detached}
        flat = jax.tree.map(lambda a: a.reshape((-1, *a.shape[2:])), items)
        buffer = replay.add(state.buffer, flat, (active & live).reshape(-1))

        ready = live & (buffer.size >= max(static.batch_size, static.learning_starts))

        def one_update(carry, k):
            params, target, opt_state, updates = carry
            batch = replay.sample(buffer, k, static.batch_size)
            # TD3's target noise gets bits of its own, not the sample's (the batches, and
            # so DQN, DDQN and DDPG, are as before)
            new = self.learn(env, static, hyper, params, target, opt_state, batch,
                             jax.random.fold_in(k, 1), updates + 1)
            params, target, opt_state, loss = select(
                ready, new, (params, target, opt_state, jnp.float32(0)))
            return (params, target, opt_state, updates + ready), loss

        (params, target, opt_state, updates), losses = jax.lax.scan(
            one_update, (state.params, state.target_params, state.opt_state, state.updates),
            jax.random.split(k_learn, static.updates_per_step))

        # episodes ending now: a team episode counts once per env, an agent's own episode
        # once per agent (per-agent resets)
        ret = state.episode_return + jnp.where(active, reward, 0.0)
        took_part = state.episode_agents | active
        if env.reset_mode == "agent":
            ended = done & took_part
            count = ended.sum()
            success = (ended & info["terminated"]).sum()
            ret_sum = jnp.where(ended, ret, 0.0).sum()
        else:
            ended_env = done.any(-1)
            count = ended_env.sum()
            success = (ended_env & info["terminated"].any(-1)).sum()
            mean_ret = (ret * took_part).sum(-1) / jnp.maximum(took_part.sum(-1), 1)
            ret_sum = jnp.where(ended_env, mean_ret, 0.0).sum()
        count = jnp.where(live, count, 0)
        success = jnp.where(live, success, 0).astype(jnp.float32)
        ret_sum = jnp.where(live, ret_sum, 0.0)
        unit = env.num_agents if env.reset_mode == "agent" else 1

        window = state.window + jnp.stack([count / unit, success / unit, ret_sum / unit])
        full = window[0] >= static.save_every
        score = window[1] / jnp.maximum(window[0], 1)
        better = full & (score >= state.best_score) & (static.select_by == "training")
        episodes = state.episodes + count
        new_state = state.replace(
            key=key, step=state.step + 1, updates=updates, env_state=env_state,
            obs=obs, params=params, target_params=target, opt_state=opt_state,
            buffer=buffer, episode_return=jnp.where(done, 0.0, ret),
            episode_agents=jnp.where(done, env_state.active, took_part),
            episodes=episodes, successes=state.successes + success,
            window=jnp.where(full, 0.0, window),
            last_window=jnp.where(full, jnp.stack([score, window[2] / jnp.maximum(window[0], 1)]),
                                  state.last_window),
            best_score=jnp.where(better, score, state.best_score),
            best_params=select(better, self.acting_params(params), state.best_params),
            best_episode=jnp.where(better, episodes // unit, state.best_episode))
        learned = ready.astype(jnp.float32) * static.updates_per_step
        return new_state, {"loss_sum": losses.sum(), "learned": learned}

    def greedy_score(self, state: DeepState) -> jax.Array:
        """Greedy selection's score of the current network on the fixed ``eval_episodes``
        episodes (:func:`selection_score`)."""
        env, params = state.env.env, state.env_params
        acting = self.acting_params(state.params)
        max_steps = state.env_params.max_steps
        policy = lambda obs, k: self.greedy(env, state.static, acting, features(env, obs))  # noqa: E731
        success, steps, _, took_part = run_episodes(policy, env, params, state.eval_key,
                                                    state.static.eval_episodes, max_steps)
        return selection_score(success, steps, took_part, max_steps,
                               per_agent=env.reset_mode == "agent")

    def train_chunk(self, state: DeepState):
        start = self.finished_episodes(state)
        state, out = jax.lax.scan(lambda s, _: self.env_step(s), state, None,
                                  length=state.static.steps_per_chunk)
        if state.static.select_by == "greedy":
            score = self.greedy_score(state)
            better = (start < state.static.n_episodes) & (score >= state.best_score)
            state = state.replace(
                best_score=jnp.where(better, score, state.best_score),
                best_params=select(better, self.acting_params(state.params), state.best_params),
                best_episode=jnp.where(better, self.finished_episodes(state),
                                       state.best_episode))
        learned = out["learned"].sum()
        loss = jnp.where(learned > 0, out["loss_sum"].sum() / jnp.maximum(learned, 1),
                         state.loss)
        state = state.replace(loss=loss)
        metrics = {
            "episodes": self.finished_episodes(state),
            "success_rate": state.last_window[0],
            "return": state.last_window[1],
            "best_success": state.best_score,
            "loss": loss,
            "exploration": self.schedule(state.static, state.hyper, state.step),
            "buffer": state.buffer.size,
        }
        return state, metrics

    def report(self, state: DeepState, run_dir, runs=None, metrics=None) -> None:
        """figures/learning_curve.png: per chunk, the training success rate and mean return
        of the last full window of episodes, and the TD loss, mean over runs with a 95%
        band (from metrics.jsonl: the state keeps no per-episode history). ``metrics``: the
        file (default ``run_dir``'s), ``runs``: its run ids of the rows of ``state`` (a
        process's share, a sweep point's runs, the runs left after a drop; default 0, 1,
        ...)."""
        from pathlib import Path

        import numpy as np

        from jaxmarl_lab.core.runner import read_metrics
        from jaxmarl_lab.viz.curves import learning_curves

        num_runs = int(jax.tree.leaves(state.step)[0].shape[0])
        chunks, values = read_metrics(Path(run_dir) / "metrics.jsonl" if metrics is None
                                      else Path(metrics),
                                      ["success_rate", "return", "loss", "episodes"], num_runs,
                                      runs=runs)
        if len(chunks) == 0:
            return
        for name in ("success_rate", "return"):  # no full window yet: nothing to show
            values[name][values["episodes"] < state.static.save_every] = np.nan
        values["loss"][values["loss"] == 0.0] = np.nan  # the state's 0 before the first update
        bounds = {"success_rate": (0.0, 1.0), "loss": (0.0, None)}  # a TD loss is squared
        empty = f"no full window of {state.static.save_every} episodes yet"
        panels = [{"title": title, "ylabel": label, "curves": [(label, values[name])],
                   "bounds": bounds.get(name), "empty": empty}
                  for name, title, label in (
                      ("success_rate", f"{num_runs} runs", "training success (window)"),
                      ("return", "", "mean return (window)"), ("loss", "", "TD loss"))]
        learning_curves(panels, Path(run_dir) / "figures" / "learning_curve.png",
                        "", xlabel=f"chunk ({state.static.steps_per_chunk} env steps)",
                        sharey=False)

    def act(self, state: DeepState, obs, key):
        """Greedy actions of the best model for one team's observations ``[n, ...]``."""
        del key
        return self.greedy(state.env, state.static, state.best_params,
                           features(state.env, obs))

    # -- host side --------------------------------------------------------------------
    def finite_check_part(self, state: DeepState):
        """What the runner's NaN/inf check reads each chunk: the networks and counters, not
        the replay buffer (hundreds of MB that only ever hold env outputs)."""
        return {"params": state.params, "best_params": state.best_params,
                "loss": state.loss, "last_window": state.last_window}

    def working_set_bytes(self, state: DeepState) -> int:
        """Bytes a step touches: everything but the buffer's stored items."""
        total = sum(x.nbytes for x in jax.tree.leaves(state))
        stored = sum(x.nbytes for x in jax.tree.leaves(state.buffer.data))
        return total - stored

    def summarize(self, state: DeepState) -> dict:
        import numpy as np

        num_runs = int(np.asarray(state.step).shape[0])
        episodes = np.asarray(jax.vmap(self.finished_episodes)(state))
        success = np.asarray(state.successes) / np.maximum(
            np.asarray(state.episodes) / (state.env.num_agents
                                           if state.env.reset_mode == "agent" else 1), 1)
        return {
            "num_runs": num_runs,
            "episodes": episodes.tolist(),
            "training_success_rate": np.round(success, 4).tolist(),
            "last_window_success_rate": np.round(np.asarray(state.last_window[:, 0]),
                                                 4).tolist(),
            # the best model's selection score (select_by: training, its window's success
            # rate; greedy, its greedy episodes' with the 1e-3 tie-break to the faster model)
            "best_window_success_rate": np.round(np.asarray(state.best_score), 4).tolist(),
            "best_model_selected_by": state.static.select_by,
            "best_model_episode": np.asarray(state.best_episode).tolist(),
            "learning_steps": np.asarray(state.updates).tolist(),
            "env_steps": np.asarray(state.step).tolist(),
        }

