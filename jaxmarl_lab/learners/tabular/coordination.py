"""Two-agent tabular learners of coordination games: the machinery IQ, JAQ, IVQ and
Sarsa(lambda) share (paper 003, Sec. 5-6).

A learner here is :class:`CoordinationLearner` around an update *rule* (one module each:
``independent_q``, ``joint_action_q``, ``influence_value_q``, ``sarsa_lambda``). Per scan
step, for both agents at once (the agent axis is an array axis):

    s_i   = own cell of agent i, or the joint cell (both positions)   option ``state``
    T     = max(T0 * decay^t, T_min), t = episodes played so far       (paper 003, Sec. 5)
    v_i   = the rule's action values at s_i (Q_i(s_i, .), or JAQ's expected values)
    a_i   ~ Boltzmann: P(a) = exp(v_i(a) / T) / sum_b exp(v_i(b) / T)
    (s', r, done) = env.step(s, a);  the rule updates its tables

One play of a matrix game is one episode, so ``t`` counts plays there, as in Claus and
Boutilier (1998); in the grid game it counts episodes (the text does not say; counting
steps would make the decay depend on how long the early random walks are).

Training is ``n_episodes`` episodes; then :meth:`CoordinationLearner.evaluate` plays
``eval_episodes`` episodes with the greedy policy (ties broken at random; option
``eval_policy: softmax`` plays the Boltzmann policy at the final temperature) and reports
each episode's ``outcome`` (the env's code: 1 optimal equilibrium / centre target, 2 the
other target or a non-optimal joint action, 0 cut off) and length. "Converged to the
optimal equilibrium" is outcome 1 of that evaluation.

Every traced number (learning rate, discount, T0, decay, beta, lambda, the JAQ prior) is
a leaf of :class:`Hyper`, and every env number (k, payoffs) of the env params, so the
points of a figure are one ``vmap`` over (point, seed) (see
:func:`jaxmarl_lab.experiments.influence_value_games.run_points`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from pydantic import Field

from jaxmarl_lab.core.config import Options
from jaxmarl_lab.core.env import AutoReset
from jaxmarl_lab.core.errors import ConfigError
from jaxmarl_lab.learners.tabular.exploration import (
    MIN_TEMPERATURE,
    boltzmann_probs,
    boltzmann_sample,
    greedy_action,
    softmax_action,
    step_uniforms,
)
from jaxmarl_lab.metrics.stats import NONNEGATIVE, SHARE, wilson_interval

#: training outcomes are counted in this many equal bins of episodes (learning curves)
CURVE_BINS = 20

CACHE_LINE = 64
#: Steps whose table rows a row rule (IQ, JAQ, IVQ) counts as its cache working set (about
#: an episode of the grid game, whose rows recur within it). Measured for IVQ on the
#: joint-state grid, 1024 runs on 2 CPU devices: groups of 64 runs (the whole tables' size)
#: 0.19-0.23x env-only, 256: 0.28-0.32x, 512 (this window): 0.30-0.34x, 1024: 0.27-0.29x.
ROW_REUSE_STEPS = 16


class CoordinationOptions(Options):
    """Options every coordination learner has."""

    steps_per_chunk: int = Field(1000, ge=1, description="env steps per jitted chunk")
    n_episodes: int = Field(2000, ge=1, lt=2**31,
                            description="training episodes (plays of a matrix game)")
    alpha: float = Field(0.1, gt=0, le=1, description="learning rate")
    gamma: float = Field(0.0, ge=0, le=1, description="discount factor")
    temperature: float = Field(16.0, gt=0, description="Boltzmann temperature T0")
    temperature_decay: float = Field(0.999, gt=0, le=1, description="T = T0 * decay^episodes")
    temperature_min: float = Field(
        0.01, ge=MIN_TEMPERATURE, description="floor of the temperature, at least 1e-30 (T0 "
        "decay^t underflows to 0 and v / T to NaN; at 0.01 the policy is already greedy for "
        "value gaps above 0.1)")
    state: Literal["own", "joint"] = Field(
        "own", description="own: an agent's own cell; joint: both agents' cells")
    eval_policy: Literal["greedy", "softmax"] = Field(
        "greedy", description="policy of the evaluation episodes after training")
    eval_episodes: int = Field(1, ge=1, le=100_000, description="evaluation episodes per run")


@dataclasses.dataclass(frozen=True)
class Static:
    """Options that shape the compiled program (hashable: part of the jit cache key)."""

    steps_per_chunk: int
    n_episodes: int
    state: str
    eval_policy: str
    eval_episodes: int
    traces: str = "accumulating"


@struct.dataclass
class Hyper:
    """Traced hyperparameters of one run (vmap them for a sweep); unused ones are ignored."""

    alpha: jax.Array
    gamma: jax.Array
    temperature: jax.Array
    temperature_decay: jax.Array
    temperature_min: jax.Array
    beta: jax.Array  # IVQ influence rate
    lam: jax.Array  # Sarsa(lambda) trace decay
    prior_count: jax.Array  # JAQ pseudo-count of each of the other agent's actions


@struct.dataclass
class CoordinationState:
    key: jax.Array
    step: jax.Array  # env steps taken by this run
    env_state: object
    env_params: object
    obs: jax.Array  # int32[2] cells
    next_action: jax.Array  # int32[2] Sarsa's a', drawn at the last step
    has_next: jax.Array  # bool: next_action is the action to take (mid-episode, Sarsa)
    q: jax.Array  # [2, S, A] or, JAQ, [2, S, A, A]
    counts: jax.Array  # JAQ [2, S, A]: the other agent's actions seen in s; else [2, 1, 1]
    trace: jax.Array  # Sarsa(lambda) [2, S, A] before its decay (see trace_scale); else [2, 1, 1]
    #: Sarsa(lambda) [2]: each agent's traces are trace_scale * trace, the decay of a
    #: step applied at the next (:mod:`~jaxmarl_lab.learners.tabular.sarsa_lambda`); else 1
    trace_scale: jax.Array
    episode: jax.Array  # int32 episodes completed
    episode_length: jax.Array  # int32 steps of the running episode
    curve: jax.Array  # int32[CURVE_BINS, 3]: training episodes by outcome, per bin
    curve_steps: jax.Array  # int32[CURVE_BINS]: their summed lengths
    hyper: Hyper
    env: object = struct.field(pytree_node=False)
    static: Static = struct.field(pytree_node=False)

    @property
    def eligibility(self) -> jax.Array:
        """Sarsa(lambda)'s traces e_i as its equations define them, ``trace_scale * trace``
        (the stored ``trace`` may still wait for a step's decay)."""
        return self.trace_scale[..., None, None] * self.trace


def curve_bin_edges(n_episodes: int) -> tuple[np.ndarray, np.ndarray]:
    """First and one-past-last episode of each of the :data:`CURVE_BINS` curve bins: episode
    t is in bin floor(t * CURVE_BINS / n_episodes), written as the bins' edges
    ceil(k * n_episodes / CURVE_BINS) (Python integers, so t * CURVE_BINS cannot overflow
    int32 for any n_episodes)."""
    edges = np.array([-(-k * n_episodes // CURVE_BINS) for k in range(CURVE_BINS + 1)],
                     np.int64)
    return edges[:-1].astype(np.int32), edges[1:].astype(np.int32)


def temperature(hyper: Hyper, episode) -> jax.Array:
    """T = max(T0 * decay^t, T_min) (paper 003 Sec. 5: "T = 0.998^t * 16")."""
    t = jnp.asarray(episode, jnp.float32)
    return jnp.maximum(hyper.temperature * hyper.temperature_decay ** t, hyper.temperature_min)


def q_td(q, s, a, reward, s_next, terminal, gamma):
    """One-step Q-learning error r + gamma max_b Q_i(s', b) - Q_i(s, a) of each agent (no
    bootstrap from a terminal state); ``q[2, S, A]``."""
    agents = jnp.arange(q.shape[0])
    bootstrap = jnp.where(terminal, 0.0, gamma * q[agents, s_next].max(-1))
    return reward + bootstrap - q[agents, s, a]


class Rule:
    """An update rule; subclasses override what differs (see the four rule modules)."""

    name = "rule"
    #: the joint-action table Q[2, S, A, A] and the count model (JAQ)
    joint_actions = False
    #: Sarsa: the next action is drawn before the update and then taken
    on_policy = False
    uses_trace = False

    def values(self, state: CoordinationState, s) -> jax.Array:
        """Action values ``[2, A]`` the Boltzmann policy reads at cells ``s[2]``."""
        return state.q[jnp.arange(2), s]

    def learn(self, state: CoordinationState, s, a, reward, s_next, a_next, terminal, done,
              probs, gate):
        """``(tables, td)``: the new values of the tables the rule changes (a dict of
        :class:`CoordinationState` fields: ``q``, and ``counts`` or ``trace`` and
        ``trace_scale``) and the TD error ``[2]`` of one step. ``gate`` (1.0 or 0.0) scales
        every change, so a finished run's tables stay as they are without a select over
        whole tables at every step."""
        raise NotImplementedError


class CoordinationLearner:
    """Boltzmann-exploring tabular learner of a two-agent game around one :class:`Rule`."""

    unit = "episodes"
    #: its summary numbers' ranges (core/learner.py's optional ``summary_bounds``)
    summary_bounds = {"p_optimal": SHARE, "p_other": SHARE, "p_cut": SHARE,
                      "mean_length_optimal": NONNEGATIVE}

    def __init__(self, rule: Rule):
        self.rule = rule

    # -- configuration -----------------------------------------------------------------
    def hyper(self, options) -> Hyper:
        return Hyper(
            alpha=jnp.float32(options.alpha),
            gamma=jnp.float32(options.gamma),
            temperature=jnp.float32(options.temperature),
            temperature_decay=jnp.float32(options.temperature_decay),
            temperature_min=jnp.float32(options.temperature_min),
            beta=jnp.float32(getattr(options, "beta", 0.0)),
            lam=jnp.float32(getattr(options, "lam", 0.0)),
            prior_count=jnp.float32(getattr(options, "prior_count", 0.0)),
        )

    @staticmethod
    def num_states(env, static: Static) -> int:
        return env.num_cells if static.state == "own" else env.num_cells ** 2

    @staticmethod
    def states(env, static: Static, obs) -> jax.Array:
        """Each agent's table row: its own cell, or the joint cell ``c_1 * C + c_2``."""
        if static.state == "own":
            return obs
        return jnp.broadcast_to(obs[0] * env.num_cells + obs[1], (2,))

    # -- API ---------------------------------------------------------------------------
    def init(self, key, env, params, config, hyper: Hyper | None = None) -> CoordinationState:
        if getattr(env, "num_cells", None) is None or env.num_agents != 2:
            raise ConfigError(f"learner {self.rule.name} needs a two-agent coordination game "
                              "(matrix_game or coordination_grid)")
        env = env if isinstance(env, AutoReset) else AutoReset(env)
        static = Static(steps_per_chunk=config.steps_per_chunk, n_episodes=config.n_episodes,
                        state=config.state, eval_policy=config.eval_policy,
                        eval_episodes=config.eval_episodes,
                        traces=getattr(config, "traces", "accumulating"))
        hyper = self.hyper(config) if hyper is None else hyper
        n_s, n_a = self.num_states(env, static), env.action_space.n
        shape = (2, n_s, n_a, n_a) if self.rule.joint_actions else (2, n_s, n_a)
        key, k_reset = jax.random.split(key)
        obs, env_state = env.reset(k_reset, params)
        return CoordinationState(
            key=key, step=jnp.int32(0), env_state=env_state, env_params=params, obs=obs,
            next_action=jnp.zeros(2, jnp.int32), has_next=jnp.bool_(False),
            q=jnp.zeros(shape, jnp.float32),
            counts=jnp.zeros((2, n_s, n_a) if self.rule.joint_actions else (2, 1, 1),
                             jnp.float32),
            trace=jnp.zeros((2, n_s, n_a) if self.rule.uses_trace else (2, 1, 1), jnp.float32),
            trace_scale=jnp.ones(2, jnp.float32),
            episode=jnp.int32(0), episode_length=jnp.int32(0),
            curve=jnp.zeros((CURVE_BINS, 3), jnp.int32),
            curve_steps=jnp.zeros(CURVE_BINS, jnp.int32),
            hyper=hyper, env=env, static=static)

    def update(self, state: CoordinationState, u):
        """One env step and one update of both agents (a finished run stands still).

        ``u``: uniform numbers for this step's draws, the two agents' actions and, for an
        on-policy rule, their next actions (the chunk draws them all at once).
        The env gets ``fold_in(key, step)``: a fresh key each step for an env that draws
        (the matrix games and the grid are deterministic, so XLA drops it)."""
        env, st, hp, rule = state.env, state.static, state.hyper, self.rule
        s = self.states(env, st, state.obs)
        temp = temperature(hp, state.episode)
        values = rule.values(state, s)
        probs = boltzmann_probs(values, temp)
        a = boltzmann_sample(u[:2], probs)
        if rule.on_policy:  # mid-episode, the a' drawn at the last step
            a = jnp.where(state.has_next, state.next_action, a)
        obs, env_state, reward, done, info = env.step(
            jax.random.fold_in(state.key, state.step), state.env_state, a, state.env_params)
        s_next = self.states(env, st, info["final_obs"])
        terminal = info["terminated"]
        if rule.on_policy:  # a' from the pre-update policy at s' (Sutton and Barto Fig. 7.11)
            a_next = boltzmann_sample(u[2:], boltzmann_probs(rule.values(state, s_next), temp))
        else:
            a_next = a
        learning = state.episode < st.n_episodes
        tables, td = rule.learn(state, s, a, reward, s_next, a_next, terminal, done, probs,
                                learning.astype(jnp.float32))
        ended = done[0]
        length = state.episode_length + 1
        outcome = info["outcome"]
        small = {  # the small fields; the tables were gated inside the rule
            "step": state.step + 1, "env_state": env_state, "obs": obs,
            "next_action": a_next, "has_next": jnp.bool_(rule.on_policy) & ~ended,
            "episode": state.episode + ended,
            "episode_length": jnp.where(ended, 0, length),
        }
        small = {f: jax.tree.map(lambda old, upd: jnp.where(learning, upd, old),
                                 getattr(state, f), v) for f, v in small.items()}
        # the curves count with masks, not scatters and selects (an add of 0 changes nothing)
        first, end = curve_bin_edges(st.n_episodes)
        in_bin = (state.episode >= first) & (state.episode < end) & ended & learning
        new = state.replace(
            **tables, **small,
            curve=state.curve + (in_bin[:, None] & (jnp.arange(3) == outcome)),
            curve_steps=state.curve_steps + jnp.where(in_bin, length, 0))
        metrics = {"abs_td": jnp.where(learning, jnp.abs(td), 0.0),
                   "steps": learning.astype(jnp.int32),
                   "ended": (ended & learning).astype(jnp.int32),
                   "optimal": (ended & learning & (outcome == 1)).astype(jnp.int32)}
        return new, metrics

    def _scan_step(self, carry, u):
        state, sums = carry
        state, metrics = self.update(state, u)
        return (state, jax.tree.map(jnp.add, sums, metrics)), None

    def train_chunk(self, state: CoordinationState):
        start = state.episode
        # the actions' draws and, Sarsa, the next actions' (only what the rule reads: the
        # draws were a third of an IVQ step on the coordination grid), as functions of the
        # run's key and step count: the results do not depend on the chunk size, and a
        # finished run's step count, and with it everything else, stands still
        draws = 4 if self.rule.on_policy else 2
        noise = step_uniforms(state.key, state.step, state.static.steps_per_chunk, (draws,))
        # per-step metrics are summed in the carry: stacking them would cost more memory
        # than the tables of a matrix game
        zeros = {"abs_td": jnp.zeros(2), "steps": jnp.int32(0), "ended": jnp.int32(0),
                 "optimal": jnp.int32(0)}
        (state, sums), _ = jax.lax.scan(self._scan_step, (state, zeros), noise)
        return state, {
            "episodes": state.episode,
            "episodes_in_chunk": state.episode - start,
            "optimal_share_in_chunk": sums["optimal"] / jnp.maximum(sums["ended"], 1),
            "mean_abs_td": sums["abs_td"] / jnp.maximum(sums["steps"], 1),
            "temperature": temperature(state.hyper, state.episode),
        }

    def progress(self, state: CoordinationState):
        return jnp.minimum(state.episode, state.static.n_episodes), jnp.int32(
            state.static.n_episodes)

    def act(self, state: CoordinationState, obs, key=None):
        """Greedy actions of both agents (ties broken at random with ``key``)."""
        key = jax.random.PRNGKey(0) if key is None else key
        values = self.rule.values(state, self.states(state.env, state.static, obs))
        return greedy_action(key, values).astype(jnp.int32)

    def evaluate(self, state: CoordinationState, key=None) -> dict:
        """``eval_episodes`` episodes of the learnt policy, no learning: per episode its
        ``outcome`` (env code), ``length`` (steps) and ``return`` (agent 1's)."""
        inner, st = state.env.env, state.static
        key = jax.random.fold_in(state.key, 7) if key is None else key
        temp = temperature(state.hyper, st.n_episodes)

        def episode(_, k):
            k_reset, k_steps = jax.random.split(k)
            obs, env_state = inner.reset(k_reset, state.env_params)

            def step(carry, kk):
                obs, env_state, done, outcome, length, ret = carry
                k_act, k_env = jax.random.split(kk)
                values = self.rule.values(state, self.states(inner, st, obs))
                if st.eval_policy == "greedy":
                    a = greedy_action(k_act, values)
                else:
                    a = softmax_action(k_act, values, temp)
                obs2, env_state2, r, d, info = inner.step(k_env, env_state, a.astype(jnp.int32),
                                                          state.env_params)
                live = ~done
                outcome = jnp.where(live & d[0], info["outcome"], outcome)

                def keep(new, old):
                    return jnp.where(live, new, old)

                return (keep(obs2, obs), jax.tree.map(keep, env_state2, env_state),
                        done | d[0], outcome, length + live, ret + jnp.where(live, r[0], 0.0)
                        ), None

            init = (obs, env_state, jnp.bool_(False), jnp.int32(0), jnp.int32(0),
                    jnp.float32(0.0))
            final, _ = jax.lax.scan(step, init, jax.random.split(k_steps, inner.max_steps))
            return None, {"outcome": final[3], "length": final[4], "return": final[5]}

        _, out = jax.lax.scan(episode, None, jax.random.split(key, st.eval_episodes))
        return out

    def working_set_bytes(self, state: CoordinationState) -> int:
        """Bytes a step keeps hot in cache, over all runs of ``state``: Sarsa(lambda)'s
        whole tables (every step passes over Q and the trace); for IQ, JAQ and IVQ, which
        read and write an agent's rows at s and s' only, the cache lines of those rows over
        :data:`ROW_REUSE_STEPS` steps, or the tables where they are smaller."""
        tables = sum(x.nbytes for x in (state.q, state.counts, state.trace))
        if self.rule.uses_trace:
            return tables
        row_dims = 2 if self.rule.joint_actions else 1  # q: [..., 2, S, A(, A)]
        runs = state.q.size // math.prod(state.q.shape[-row_dims - 2:])
        row = [math.prod(state.q.shape[-row_dims:]) * state.q.itemsize]
        if self.rule.joint_actions:  # and the counts row [A] beside it
            row.append(state.counts.shape[-1] * state.counts.itemsize)
        lines = 2 * 2 * sum(-(-b // CACHE_LINE) for b in row)  # 2 agents x rows at s, s'
        return min(tables, runs * lines * CACHE_LINE * ROW_REUSE_STEPS)

    def summarize(self, state: CoordinationState) -> dict:
        """Share of evaluation episodes (over all runs) at the optimal outcome, 95% Wilson
        interval, and the mean length of those episodes."""
        ev = jax.device_get(_evaluate_runs(self)(state))
        return summarize_outcomes(ev["outcome"], ev["length"])

    def report(self, state: CoordinationState, run_dir) -> None:
        """figures/learning_curve.png: share of training episodes at the optimal outcome."""
        from jaxmarl_lab.viz.curves import learning_curves

        curve = np.asarray(state.curve, float)  # [runs, bins, 3]
        share = curve[..., 1] / np.maximum(curve.sum(-1), 1)
        width = state.static.n_episodes // CURVE_BINS
        # x: the last episode of each bin (not the bin's index, 1..20, as episodes)
        learning_curves([{"title": f"{self.rule.name}, {curve.shape[0]} runs",
                          "curves": [("optimal outcome", share)],
                          "x": width * np.arange(1, share.shape[1] + 1)}],
                        run_dir / "figures" / "learning_curve.png",
                        f"share of episodes optimal (bins of {width})",
                        xlabel="learning episode (end of bin)", bounds=(0.0, 1.0))


@functools.cache
def _evaluate_runs(learner):
    """``jit(vmap(learner.evaluate))``, one per learner per process: a sweep summarizes each
    run alone, and a fresh jit per call would compile again every time (0.5 s each)."""
    return jax.jit(jax.vmap(learner.evaluate))


def summarize_outcomes(outcome, length) -> dict:
    """Probability of the optimal outcome (code 1) with its Wilson interval, counts of each
    outcome, and the mean length of the optimal episodes (None if there are none)."""
    outcome, length = np.asarray(outcome).ravel(), np.asarray(length).ravel()
    n, hits = outcome.size, int((outcome == 1).sum())
    low, high = wilson_interval(hits, n)
    optimal_lengths = length[outcome == 1]
    return {
        "eval_episodes": int(n),  # greedy test episodes, all runs' (not training episodes)
        "p_optimal": hits / n if n else None,
        "p_optimal_ci95": [low, high],
        "p_other": float((outcome == 2).mean()) if n else None,
        "p_cut": float((outcome == 0).mean()) if n else None,
        "mean_length_optimal": float(optimal_lengths.mean()) if hits else None,
    }
