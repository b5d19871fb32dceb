"""Watkins Q(lambda) and collaborative CQ(lambda).

Sources: Kartoun et al., "Collaborative Q(lambda) Reinforcement Learning Algorithm" (RA 2005,
paper 002, Sec. 2.2, Fig. 1-2) and Kartoun, Stern, Edan, "Human-Robot Collaborative
Learning System for Inspection" (paper 004, Sec. II-A, Fig. 1, eq. 4). The Q(lambda) of
Fig. 1 is the tabular Watkins Q(lambda) of Sutton and Barto (1998), Fig. 7.14.

Every agent on the env's agent axis is one learning process i with its own tables
``Q_i, e_i, c_i``. All agents act and learn in lockstep, one env step per scan step. Per
step, for each learning agent (paper 004 Fig. 1, with ``a'`` chosen before the update):

    a'    ~ policy(Q_i(s', .))                        softmax or epsilon-greedy
    a*    = argmax_b Q_i(s', b)                        (a' counts as a* when it ties)
    delta = r + gamma Q_i(s', a*) - Q_i(s, a)          (no bootstrap when s' is terminal)
    e_i(s, a) += 1                                     accumulating (or = 1, replacing)
    alpha_i(s, a) = alpha0 / (1 + c_i(s, a))           adaptive rate, paper 002 Sec. 2.2
    c_i(s, a) += 1
    Q'_i  = Q_i + alpha_i delta e_i                    for all (s, a)
    Q_i  <- max_{j in C_i + {i}} Q'_j                  CQ(lambda), paper 004 eq. (4)
    e_i  <- gamma lambda e_i if a' = a* else 0         Watkins' cut on exploratory actions

``C_i`` (``collaborators``) lists the learners whose tables agent i reads; an empty list
gives plain Q(lambda). The paper's model sets: robot 1 reads robots 2 (and 3), which learn
plain Q(lambda): ``collaborators: [[1], []]`` or ``[[1, 2], [], []]`` (0-based agents).

Choices where the papers are silent (docs/gridworld.md has the reasons):

* ``c_i(s, a)`` counts visits of (s, a), the times it was the updated pair, not every trace
  update (with traces, "updated" would count almost every recent pair at every step).
  Option ``count: episodes``: the earlier episodes in which (s, a) was visited.
* The max of eq. (4) is taken over the whole table after each step ("for all (s, a)" in
  Fig. 1); entries nobody changed already satisfy it, so this equals taking it over the
  updated pairs only.
* Training of an agent stops after ``n_episodes`` episodes; its tables freeze and stay
  readable by its collaborators. A run is finished when all its active agents are.
* A truncated episode (env time limit) counts as an episode; its last update bootstraps.
* Traces are cleared when an episode ends (paper 004 Fig. 1 sets e = 0 only once, before
  its episode loop): a trace carried over would credit the last episode's pairs with the
  next episode's first errors, across a reset that no action caused.
* The softmax samples a with probability proportional to exp(Q(s, a) / T). Paper 002 writes
  it with tau as an inverse temperature ("as tau increases, the highest valued actions are
  more likely to be chosen"); a falling T is its rising tau.
* The papers give no softmax temperature. T = max(T0 decay^k, T_min) after k episodes,
  T0 = 0.2, decay = 0.95, T_min = 0.02: a fixed low T traps the agent in loops of slightly
  negative values (the -1 of wall hits spreads along the traces), a fixed high T never
  lets the behaviour settle.
* Envs whose action set depends on the state declare ``action_mask: bool[S, A]``; invalid
  actions are never chosen and never enter ``max_b Q(s', b)``. Their entries are not stored
  and read as 0 (:class:`TableLayout`).
* Envs may name ``episode_info_keys``: ``info`` values recorded at each episode's end (the
  bag-shaking trial time), next to each episode's length and return.
* Traces are dense arrays over the table, exact, stored as ``alpha(s, a) e(s, a)`` so an
  update reads two dense tables and touches the counts only at the visited pair. A list of
  the last K visited pairs was measured no faster in the runner's cache-sized groups (the
  gathers, the greedy check and the random draws cost as much), so the exact form stays.
* With an ``action_mask`` every table holds only the allowed pairs (:class:`TableLayout`),
  the same values in fewer bytes; :meth:`QLambda.q_table` gives ``[N, S, A]``.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from pydantic import Field

from jaxmarl_lab.core.config import Options
from jaxmarl_lab.core.env import AutoReset
from jaxmarl_lab.core.errors import ConfigError
from jaxmarl_lab.core.registry import register_learner
from jaxmarl_lab.core.spaces import Discrete
from jaxmarl_lab.learners.tabular.exploration import (
    MIN_TEMPERATURE,
    draws_per_action,
    mask_invalid,
    select_action,
    step_uniforms,
)
from jaxmarl_lab.metrics import convergence
from jaxmarl_lab.metrics.stats import NONNEGATIVE, SHARE


class QLambdaOptions(Options):
    """Options of ``q_lambda`` (no collaboration)."""

    steps_per_chunk: int = Field(1000, ge=1, description="env steps per jitted chunk")
    n_episodes: int = Field(100, ge=1, description="training episodes per agent")
    alpha0: float = Field(0.95, gt=0, le=1, description="initial learning rate")
    gamma: float = Field(0.99, ge=0, le=1, description="discount factor")
    lam: float = Field(0.5, ge=0, le=1, alias="lambda", description="trace decay")
    learning_rate: Literal["adaptive", "constant"] = "adaptive"
    count: Literal["visits", "episodes"] = Field(
        "visits", description="c(s, a) of the adaptive rate: visits, or episodes with a visit")
    traces: Literal["accumulating", "replacing"] = "accumulating"
    exploration: Literal["softmax", "epsilon_greedy"] = "softmax"
    temperature: float = Field(0.2, gt=0, description="Boltzmann temperature T0")
    temperature_decay: float = Field(
        0.95, gt=0, le=1, description="T = T0 * decay^episodes (per agent); 1 keeps T fixed")
    temperature_min: float = Field(
        0.02, ge=MIN_TEMPERATURE, description="floor of the decaying temperature, at least "
        "1e-30 (at 0, T0 decay^episodes underflows to 0 and Q / T to NaN)")
    epsilon: float = Field(0.1, ge=0, le=1, description="epsilon of epsilon-greedy")
    near_window: int = Field(10, ge=1, description="N_t: episodes in near-optimality mean")


class CQLambdaOptions(QLambdaOptions):
    """Options of ``cq_lambda``; by default agent 0 reads every other agent (the paper)."""

    collaborators: list[list[int]] | None = Field(
        None, description="per agent, the 0-based agents whose Q tables it reads"
    )


@dataclasses.dataclass(frozen=True)
class Static:
    """Options that shape the compiled program (hashable: part of the jit cache key)."""

    steps_per_chunk: int
    n_episodes: int
    learning_rate: str
    count: str
    traces: str
    exploration: str
    near_window: int
    # per agent, the other agents whose tables eq. (4) reads (the config's collaborators):
    # static, so a step reads and rewrites only those agents' tables (Hyper.share gates them)
    readers: tuple[tuple[int, ...], ...]


@struct.dataclass
class Hyper:
    """Traced hyperparameters of one run (vmap them for a sweep)."""

    alpha0: jax.Array
    gamma: jax.Array
    lam: jax.Array
    temperature: jax.Array
    temperature_decay: jax.Array
    temperature_min: jax.Array
    epsilon: jax.Array
    share: jax.Array  # bool[N, N]: share[i, j] = agent i takes the max with agent j (i = j:
    # always); within Static.readers, the only pairs the step reads


@struct.dataclass
class QLambdaState:
    key: jax.Array
    step: jax.Array  # env steps taken by this run
    env_state: object
    env_params: object
    obs: jax.Array  # [N] current state index
    action: jax.Array  # [N] the action chosen for obs (a of the next update)
    # The tables are [N, *TableLayout.shape]: [N, S, A], or [N, P + 1] for an env with an
    # action mask (QLambda.q_table gives [N, S, A]). Inside train_chunk's scan only, the
    # 2-tuple of CarriedTables (learn and choose take both forms).
    q: jax.Array | tuple[jax.Array, jax.Array]
    trace: jax.Array  # rate-weighted eligibility alpha(s, a) e(s, a)
    count: jax.Array  # c(s, a) of the adaptive learning rate
    last_episode: jax.Array  # 1 + last episode that visited (s, a) (0: never)
    episode: jax.Array  # [N] episodes completed
    episode_length: jax.Array  # [N] steps in the running episode
    lengths: jax.Array  # [N, n_episodes] steps of each completed episode (-1: not yet)
    episode_return: jax.Array  # [N] reward summed over the running episode
    returns: jax.Array  # [N, n_episodes] return of each completed episode (0 until then)
    episode_info: dict  # key -> [N, n_episodes]: env.episode_info_keys at each episode's end
    greedy_optimal: jax.Array  # [N, n_episodes] greedy path optimal after that episode
    hyper: Hyper
    env: object = struct.field(pytree_node=False)
    static: Static = struct.field(pytree_node=False)


@dataclasses.dataclass(frozen=True, eq=False)
class TableLayout:
    """Where an agent's ``Q(s, a)``, trace and counts live: ``[S, A]`` for envs that allow
    every action everywhere; with an ``action_mask``, the allowed pairs in row-major order
    and one more slot for all the others, ``[P + 1]``.

    Why: a pair that is never allowed is never visited, so its entries stay 0 and every dense
    pass of a step (``Q + delta alpha e``, the trace's decay, eq. (4)'s max) spent most of its
    time on them: the bag-shaking task allows 108 of its 19 x 38 pairs. The extra slot is
    never written and stays 0, so a row read through :meth:`rows` holds what the ``[S, A]``
    table held, and the results are the same bits. :meth:`dense` gives the ``[S, A]`` view."""

    num_states: int
    num_actions: int
    index: np.ndarray | None  # int32[S, A]: the slot of (s, a), P where not allowed; None: dense

    @classmethod
    def of(cls, env) -> TableLayout:
        s_count, a_count = env.observation_space.n, env.action_space.n
        mask = getattr(env, "action_mask", None)
        if mask is None:
            return cls(s_count, a_count, None)
        mask = np.asarray(mask, bool)
        index = np.full(mask.shape, mask.sum(), np.int32)
        index[mask] = np.arange(mask.sum(), dtype=np.int32)
        return cls(s_count, a_count, index)

    @property
    def shape(self) -> tuple[int, ...]:
        """An agent's table: ``(S, A)``, or ``(P + 1,)``."""
        if self.index is None:
            return (self.num_states, self.num_actions)
        return (int(self.index.max()) + 1,)

    def rows(self, table: jax.Array, s: jax.Array) -> jax.Array:
        """``[N, A]``: each agent's row at its state ``s[N]`` of ``table[N, ...]``."""
        agents = jnp.arange(table.shape[0])
        if self.index is None:
            return table[agents, s]
        return table[agents[:, None], jnp.asarray(self.index)[s]]

    def at(self, table: jax.Array, s: jax.Array, a: jax.Array):
        """``table.at[...]`` of each agent's entry at ``(s[N], a[N])``."""
        agents = jnp.arange(table.shape[0])
        if self.index is None:
            return table.at[agents, s, a]
        return table.at[agents, jnp.asarray(self.index)[s, a]]

    def per_entry(self, x: jax.Array) -> jax.Array:
        """``x`` with one axis of size 1 per table axis: ``[N] -> [N, 1, ...]``, broadcast
        against the agents' tables."""
        return x[(...,) + (None,) * len(self.shape)]

    def dense(self, table: jax.Array) -> jax.Array:
        """``[..., S, A]`` (0 at the pairs that are not allowed)."""
        return table if self.index is None else table[..., jnp.asarray(self.index)]


@dataclasses.dataclass(frozen=True)
class CarriedTables:
    """The Q tables as a chunk's scan carries them: two buffers, the tables of the agents that
    read others through eq. (4) (``Static.readers``) and those of the rest.

    Why: in one ``[N, ...]`` buffer a reader's new table reads other agents' entries of the
    buffer being written, so XLA could not write the step's update in place: it wrote a new
    table and copied all N back into the carry at every step (grid-world CQ(lambda) is
    1.33-1.58x faster without, docs/benchmarks.md). Split, a reader reads the other buffer
    and both are written in place. A reader that reads another reader still reads its own
    buffer, which XLA then copies (the readers' tables only, seen in the optimized HLO).
    :meth:`QLambda.train_chunk` splits before its scan and joins after it;
    :meth:`QLambda.learn` and :meth:`QLambda.choose` take either form and return the one
    they were given."""

    groups: tuple[tuple[int, ...], tuple[int, ...]]  # (readers, rest), agents ascending

    @classmethod
    def of(cls, static: Static) -> CarriedTables:
        readers = tuple(i for i, others in enumerate(static.readers) if others)
        return cls((readers, tuple(i for i in range(len(static.readers)) if i not in readers)))

    @staticmethod
    def take(x: jax.Array, agents: tuple[int, ...]) -> jax.Array:
        """``x[agents]`` along the leading axis, a slice where the agents are consecutive."""
        first = agents[0] if agents else 0
        if agents == tuple(range(first, first + len(agents))):
            return x[first:first + len(agents)]
        return x[np.asarray(agents)]

    def split(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
        return tuple(self.take(x, g) for g in self.groups)

    def parts(self, q) -> tuple[jax.Array, jax.Array]:
        """``QLambdaState.q`` in either form, split."""
        return q if isinstance(q, tuple) else self.split(q)

    def join(self, parts) -> jax.Array:
        """``[N, ...]`` in agent order."""
        order = np.argsort(np.concatenate([np.asarray(g, int) for g in self.groups]))
        joined = jnp.concatenate(parts)
        return joined if (order == np.arange(len(order))).all() else joined[order]

    def slot(self, agent: int) -> tuple[int, int]:
        """(buffer, position in it) of an agent's table."""
        group = 0 if agent in self.groups[0] else 1
        return group, self.groups[group].index(agent)

    def rows(self, layout: TableLayout, parts, s: jax.Array) -> jax.Array:
        """``[N, A]``: :meth:`TableLayout.rows` of the split tables."""
        return self.join([layout.rows(p, self.take(s, g)) for p, g in zip(parts, self.groups)])

    def entries(self, layout: TableLayout, parts, s: jax.Array, a: jax.Array) -> jax.Array:
        """``[N]``: each agent's entry at ``(s, a)`` of the split tables."""
        return self.join([layout.at(p, self.take(s, g), self.take(a, g)).get()
                          for p, g in zip(parts, self.groups)])


@struct.dataclass
class Pending:
    """What :meth:`QLambda.choose` needs of the step :meth:`QLambda.learn` took."""

    next_rows: jax.Array  # [N, A] Q_i(s', .) before the update
    best_next: jax.Array  # [N] max over the valid actions of next_rows
    done: jax.Array  # [N] the episode ended (state.obs is the next one's start)
    learning: jax.Array  # [N] the agents that learned
    s: jax.Array  # [N] the updated pair (s, a)
    a: jax.Array
    c_before: jax.Array  # [N] c(s, a) before the update, and the rate it gave
    alpha: jax.Array


def share_matrix(collaborators) -> np.ndarray:
    """``share[i, j]``: agent i takes the max with agent j (the diagonal included)."""
    share = np.eye(len(collaborators), dtype=bool)
    for i, others in enumerate(collaborators):
        share[i, others] = True
    return share


class QLambda:
    """Watkins Q(lambda); with collaborators, CQ(lambda). See the module docstring."""

    unit = "episodes"
    #: its summary numbers' ranges (core/learner.py's optional ``summary_bounds``)
    summary_bounds = {"greedy_optimal_at_end": SHARE, "steps_to_optimality_mean": NONNEGATIVE,
                      "steps_to_near_optimality_mean": NONNEGATIVE,
                      "episodes_completed_mean": NONNEGATIVE}

    def __init__(self, default_collaboration: bool):
        self.default_collaboration = default_collaboration

    # -- configuration -----------------------------------------------------------------
    def collaborators(self, options, num_agents: int) -> list[list[int]]:
        given = getattr(options, "collaborators", None)
        if given is not None:
            return given
        if self.default_collaboration:
            return [list(range(1, num_agents))] + [[] for _ in range(num_agents - 1)]
        return [[] for _ in range(num_agents)]

    def check_options(self, env_options, options) -> None:
        """Cross-checks that need the env (called while the config is validated)."""
        n = getattr(env_options, "num_agents", 1)
        given = getattr(options, "collaborators", None)
        if given is None:
            return
        if len(given) != n:
            raise ConfigError(
                f"learner.collaborators = {given!r} is not allowed: it needs one list per "
                f"agent, {n} in all (env.num_agents)"
            )
        for i, others in enumerate(given):
            if i in others:
                raise ConfigError(
                    f"learner.collaborators[{i}] = {others!r} is not allowed: agent {i} lists "
                    "itself (it always reads its own table; list only the other agents)")
            bad = [j for j in others if not 0 <= j < n]
            if bad:
                raise ConfigError(
                    f"learner.collaborators[{i}] = {others!r} is not allowed: entries must be "
                    f"other agents' indices in 0..{n - 1}"
                )

    def hyper(self, options, num_agents: int) -> Hyper:
        return Hyper(
            alpha0=jnp.float32(options.alpha0),
            gamma=jnp.float32(options.gamma),
            lam=jnp.float32(options.lam),
            temperature=jnp.float32(options.temperature),
            temperature_decay=jnp.float32(options.temperature_decay),
            temperature_min=jnp.float32(options.temperature_min),
            epsilon=jnp.float32(options.epsilon),
            share=jnp.asarray(share_matrix(self.collaborators(options, num_agents))),
        )

    # -- API ---------------------------------------------------------------------------
    def init(self, key, env, params, config, hyper: Hyper | None = None) -> QLambdaState:
        if not (isinstance(env.observation_space, Discrete)
                and isinstance(env.action_space, Discrete)):
            raise ConfigError("q_lambda needs an env with discrete observations and actions")
        env = env if isinstance(env, AutoReset) else AutoReset(env)
        n, layout = env.num_agents, TableLayout.of(env)
        static = Static(
            steps_per_chunk=config.steps_per_chunk,
            n_episodes=config.n_episodes,
            learning_rate=config.learning_rate,
            count=config.count,
            traces=config.traces,
            exploration=config.exploration,
            near_window=config.near_window,
            readers=tuple(tuple(others) for others in self.collaborators(config, n)),
        )
        hyper = self.hyper(config, n) if hyper is None else hyper
        if not isinstance(hyper.share, jax.core.Tracer):  # a traced share is not checked
            self._check_share(np.asarray(hyper.share), static.readers)
        key, k_reset, k_act = jax.random.split(key, 3)
        obs, env_state = env.reset(k_reset, params)
        zeros = jnp.zeros((n, *layout.shape), jnp.float32)
        u = jax.random.uniform(k_act, (n, draws_per_action(static.exploration)))
        action = self._select(static, u, layout.rows(zeros, obs), hyper,
                              jnp.zeros(n, jnp.int32), self.valid_actions(env, obs))
        unfinished = jnp.zeros((n, config.n_episodes), jnp.float32)  # lengths say which are
        return QLambdaState(
            key=key,
            step=jnp.int32(0),
            env_state=env_state,
            env_params=params,
            obs=obs,
            action=action,
            q=zeros,
            trace=zeros,
            count=zeros,
            # only the "episodes" count reads it; a 1x1 stub per agent otherwise
            last_episode=jnp.zeros(
                zeros.shape if config.count == "episodes" else (n,) + (1,) * len(layout.shape),
                jnp.int32),
            episode=jnp.zeros(n, jnp.int32),
            episode_length=jnp.zeros(n, jnp.int32),
            lengths=jnp.full((n, config.n_episodes), -1, jnp.int32),
            episode_return=jnp.zeros(n, jnp.float32),
            returns=unfinished,
            episode_info={k: unfinished for k in getattr(env, "episode_info_keys", ())},
            greedy_optimal=jnp.zeros((n, config.n_episodes), bool),
            hyper=hyper,
            env=env,
            static=static,
        )

    @staticmethod
    def _check_share(share: np.ndarray, readers) -> None:
        """A hand-made ``hyper.share`` must lie within the configured collaborators, whose
        tables are all the compiled step reads, and keep its diagonal (an agent's own
        updated table is always in its max)."""
        allowed = share_matrix(readers)
        unread = share & ~allowed
        if unread.any():
            raise ConfigError(
                f"hyper.share names pairs (i, j) = {np.argwhere(unread).tolist()} outside the "
                f"configured collaborators {[list(r) for r in readers]} (learner.collaborators; "
                "none for q_lambda): the compiled step reads only those agents' tables")
        if not np.diagonal(share).all():
            raise ConfigError(
                f"hyper.share's diagonal = {np.diagonal(share).tolist()} must be all True: an "
                "agent always takes the max with its own updated table")

    @staticmethod
    def _select(static: Static, u, q_rows, hyper: Hyper, episode, valid=None):
        """Each row's action from its uniforms ``u[..., draws_per_action]``."""
        temperature = jnp.maximum(hyper.temperature * hyper.temperature_decay ** episode,
                                  hyper.temperature_min)
        return select_action(static.exploration, u, q_rows, temperature,
                             hyper.epsilon, valid).astype(jnp.int32)

    @staticmethod
    def valid_actions(env, obs) -> jax.Array | None:
        """bool[N, A]: the actions allowed in each agent's state; None if all always are."""
        mask = getattr(env, "action_mask", None)
        return None if mask is None else jnp.asarray(mask)[obs]

    @staticmethod
    def _rate(static: Static, hyper: Hyper, count):
        """alpha(s, a) = alpha0 / (1 + c(s, a)) (paper 002 Sec. 2.2), or alpha0 if constant."""
        if static.learning_rate == "adaptive":
            return hyper.alpha0 / (1.0 + count)
        return jnp.broadcast_to(hyper.alpha0, jnp.shape(count))

    def learning(self, state: QLambdaState) -> jax.Array:
        """bool[N]: agents that are active and still have episodes to learn."""
        return state.env_state.active & (state.episode < state.static.n_episodes)

    def update(self, state: QLambdaState, env_key, u):
        """One env step and one CQ(lambda) update of every learning agent, the env stepped
        with ``env_key`` and the next actions drawn from ``u[N, draws_per_action]`` (both
        from :meth:`chunk_draws`): :meth:`learn`, then :meth:`choose`."""
        new, pending, step_metrics = self.learn(state, env_key)
        return self.choose(new, pending, u), step_metrics

    def learn(self, state: QLambdaState, env_key):
        """The env step and the update of the tables and records, all but the next action
        and the trace's decay (:meth:`choose`, which needs the returned ``Pending``). Apart
        so a wrapper can change the tables an episode's first action is chosen from (the
        human-robot learner selects the table of the process that runs the next trial).
        ``state.q`` may be split (:class:`CarriedTables`); the new state's is split alike."""
        env, st, hp = state.env, state.static, state.hyper
        agents, layout = jnp.arange(env.num_agents), TableLayout.of(env)
        carried = CarriedTables.of(st)
        parts = carried.parts(state.q)
        learning = self.learning(state)
        s, a = state.obs, state.action
        obs, env_state, reward, done, info = env.step(env_key, state.env_state, a,
                                                      state.env_params)
        s_next = info["final_obs"]
        next_rows = carried.rows(layout, parts, s_next)  # Q_i(s', .) before the update
        best_next = mask_invalid(next_rows, self.valid_actions(env, s_next)).max(-1)
        bootstrap = jnp.where(info["terminated"], 0.0, hp.gamma * best_next)
        delta = reward + bootstrap - carried.entries(layout, parts, s, a)
        delta = jnp.where(learning, delta, 0.0)

        # Traces are kept rate-weighted, w = alpha(s, a) e(s, a), so an update reads two dense
        # tables (Q, w) and the counts are touched only at the visited pair.
        count, last_episode, w = state.count, state.last_episode, state.trace
        if st.count == "visits":
            # Added, then read back less the addition (exact: small integers): a read of the
            # table before its in-place scatter made XLA copy the whole table at every step.
            count = layout.at(count, s, a).add(learning)
            c_before = c_used = layout.at(count, s, a).get() - learning
        else:  # c = episodes before this one in which (s, a) was visited
            c_before = layout.at(count, s, a).get()
            seen = layout.at(last_episode, s, a).get()
            first = seen != state.episode + 1
            c_used = c_before - ~first
            count = layout.at(count, s, a).add(learning & first)
            last_episode = layout.at(last_episode, s, a).set(
                jnp.where(learning, state.episode + 1, seen))
        alpha = self._rate(st, hp, c_used)
        if st.traces == "replacing":
            w = layout.at(w, s, a).set(jnp.where(learning, alpha, layout.at(w, s, a).get()))
        else:
            w = layout.at(w, s, a).add(jnp.where(learning, alpha, 0.0))
        # Q + delta alpha e, per buffer of CarriedTables (= Q for agents not learning: delta 0)
        own = [p + layout.per_entry(carried.take(delta, g)) * carried.take(w, g)
               for p, g in zip(parts, carried.groups)]
        readers, rest = carried.groups
        new_rest = jnp.where(layout.per_entry(carried.take(learning, rest)), own[1], parts[1])

        def updated(j):
            """Agent j's table after its own update (the values eq. (4) reads)."""
            buffer, k = carried.slot(j)
            return own[0][k] if buffer == 0 else new_rest[k]

        # eq. (4): agent i takes, entry by entry, the max over itself and its collaborators
        # (inactive agents, off the team mask, have no table worth reading), all from the
        # tables after their own updates. As `.at[k].max`, XLA writes the readers' buffer in
        # place and the greedy check below reads it. As a new array of maxima, XLA fused the
        # max into the check's row reads, which then needed the tables from before their
        # in-place writes, so it kept copies of Q and the trace at every step (seen in the
        # optimized HLO, docs/benchmarks.md).
        share = hp.share & state.env_state.active[None, :]
        new_read = jnp.where(layout.per_entry(carried.take(learning, readers)), own[0], parts[0])
        for k, i in enumerate(readers):
            new_read = new_read.at[k].max(functools.reduce(jnp.maximum, [
                jnp.where(learning[i] & share[i, j], updated(j), -jnp.inf)
                for j in st.readers[i]]))
        new_parts = (new_read, new_rest)

        # Episode bookkeeping for agents whose episode just ended.
        episode_length = state.episode_length + learning
        episode_return = state.episode_return + jnp.where(learning, reward, 0.0)
        ended = done & learning
        # The slot of each ended episode, an out-of-range one (no write) elsewhere: a
        # record is read and written only where an episode ended, not at every step. With
        # the bench's 10 000 episodes a run, that read-and-write-back at every step touched
        # a cache line per table and agent far from the last one: 15% of a bag-shaking step.
        slot = jnp.where(ended, state.episode, st.n_episodes)

        def record(table, value):
            return table.at[agents, slot].set(value, mode="drop")

        lengths = record(state.lengths, episode_length)
        returns = record(state.returns, episode_return)
        episode_info = {k: record(v, info[k]) for k, v in state.episode_info.items()}
        greedy_optimal = record(state.greedy_optimal, carried.join(
            [self._greedy_optimal(env, layout.dense(p)) for p in new_parts]))

        new = state.replace(
            step=state.step + 1,
            env_state=env_state,
            obs=obs,
            q=new_parts if isinstance(state.q, tuple) else carried.join(new_parts),
            trace=w,
            count=count,
            last_episode=last_episode,
            episode=state.episode + ended,
            episode_length=jnp.where(ended, 0, episode_length),
            episode_return=jnp.where(ended, 0.0, episode_return),
            lengths=lengths,
            returns=returns,
            episode_info=episode_info,
            greedy_optimal=greedy_optimal,
        )
        # A finished run stands still (so run i alone equals run i in a batch, step for step).
        finished = ~learning.any()
        new = new.replace(**{
            f: jax.tree.map(lambda old, upd: jnp.where(finished, old, upd),
                            getattr(state, f), getattr(new, f))
            for f in ("step", "env_state", "obs", "episode_length", "episode_return")
        })
        step_metrics = {
            "abs_td": jnp.abs(delta),
            "learning_steps": learning.astype(jnp.int32),
            "collisions": (info.get("collision", False) & learning).astype(jnp.int32),
        }
        pending = Pending(next_rows=next_rows, best_next=best_next, done=done,
                          learning=learning, s=s, a=a, c_before=c_before, alpha=alpha)
        return new, pending, step_metrics

    def choose(self, state: QLambdaState, pending: Pending, u) -> QLambdaState:
        """The second half of :meth:`update`: each agent's next action a' from
        ``u[N, draws_per_action]``, then Watkins' trace decay or cut."""
        env, st, hp = state.env, state.static, state.hyper
        agents, layout = jnp.arange(env.num_agents), TableLayout.of(env)
        p = pending
        # a' for the next state: pre-update Q at s' (Fig. 1); at an episode end, the start
        # (state.obs is s' if not done), from the tables as they are now.
        carried = CarriedTables.of(st)
        rows = jnp.where(p.done[:, None], carried.rows(layout, carried.parts(state.q), state.obs),
                         p.next_rows)
        action = self._select(st, u, rows, hp, state.episode, self.valid_actions(env, state.obs))
        greedy_next = p.next_rows[agents, action] >= p.best_next
        keep = p.learning & ~p.done & greedy_next
        w = jnp.where(layout.per_entry(keep), hp.gamma * hp.lam * state.trace, 0.0)
        if st.count == "visits":  # the visited pair's rate drops for the steps to come
            ratio = self._rate(st, hp, p.c_before + 1) / p.alpha
            w = layout.at(w, p.s, p.a).multiply(jnp.where(p.learning, ratio, 1.0))
        finished = ~p.learning.any()  # a finished run stands still (see learn)
        return state.replace(action=jnp.where(finished, state.action, action), trace=w)

    @staticmethod
    def _greedy_optimal(env, q):
        check = getattr(env, "greedy_is_optimal", None)
        if check is None:
            return jnp.zeros(q.shape[0], bool)
        return jax.vmap(check)(q)

    def chunk_draws(self, state: QLambdaState, steps: int | None = None):
        """``(env keys [steps], uniforms [steps, N, draws_per_action])``: the random inputs
        of the next ``steps`` steps (default ``steps_per_chunk``), drawn in two calls.

        Why here and not in :meth:`update`: a key split and an A-wide draw per agent at
        every scan step were most of a bag-shaking step's time (38 actions) on XLA's CPU
        backend; the uniforms now come two from each Threefry block, 1 (softmax) or 2
        (epsilon-greedy) per agent and step (docs/benchmarks.md). Both are functions of the
        run's key and its step count alone (:func:`step_uniforms`, ``fold_in``), so a run's
        results do not depend on the chunk size, and a finished run, whose step count
        stands still, stands still."""
        steps = state.static.steps_per_chunk if steps is None else steps
        k_env, k_act = jax.random.split(state.key)
        shape = (state.env.num_agents, draws_per_action(state.static.exploration))
        t = state.step.astype(jnp.uint32) + jnp.arange(steps, dtype=jnp.uint32)
        env_keys = jax.vmap(jax.random.fold_in, (None, 0))(k_env, t)
        return env_keys, step_uniforms(k_act, state.step, steps, shape)

    def train_chunk(self, state: QLambdaState):
        start_episode = state.episode
        carried = CarriedTables.of(state.static)
        draws = self.chunk_draws(state)
        state, per_step = jax.lax.scan(lambda carry, xs: self.update(carry, *xs),
                                       state.replace(q=carried.split(state.q)), draws)
        state = state.replace(q=carried.join(state.q))
        steps = per_step["learning_steps"].sum(0)
        last = jnp.clip(state.episode - 1, 0, state.static.n_episodes - 1)
        agents = jnp.arange(state.q.shape[0])
        metrics = {
            "episodes": state.episode,
            "episodes_in_chunk": state.episode - start_episode,
            "last_episode_length": state.lengths[agents, last],
            "greedy_optimal": state.greedy_optimal[agents, last],
            "mean_abs_td": per_step["abs_td"].sum(0) / jnp.maximum(steps, 1),
            "collisions": per_step["collisions"].sum(0),
        }
        return state, metrics

    def report(self, state: QLambdaState, run_dir) -> None:
        """figures/learning_curve.png: steps per episode per agent, mean and 95% band."""
        from jaxmarl_lab.viz.curves import learning_curves

        lengths = np.asarray(state.lengths, float)
        lengths[lengths < 0] = np.nan
        active = np.asarray(state.env_state.active).any(0)
        curves = [(f"agent {i}", lengths[:, i]) for i in range(lengths.shape[1]) if active[i]]
        optimum = getattr(state.env, "shortest_path_length", None)
        learning_curves([{"title": f"{lengths.shape[0]} runs", "curves": curves}],
                        run_dir / "figures" / "learning_curve.png", "steps per episode",
                        logy=True, hline=optimum,  # no episode is shorter than the optimum
                        bounds=None if optimum is None else (optimum, None))

    def working_set_bytes(self, state: QLambdaState) -> int:
        """Bytes every step passes over: Q and the trace (``Q + delta alpha e``, eq. (4)'s
        max, the decay). The counts are read and written at one entry a step and the episode
        records at an episode's end, so they do not size the runner's groups: counted, they
        halved the groups of the bag's human-robot learner, whose small tables' steps are
        bound by the fixed cost of their kernels (0.30 -> 0.32x env-only at 512 -> 1024 runs
        a group, docs/benchmarks.md)."""
        return state.q.nbytes + state.trace.nbytes

    @staticmethod
    def q_table(state: QLambdaState) -> jax.Array:
        """``[N, S, A]``: every agent's Q table (0 at pairs the env's mask does not allow)."""
        return TableLayout.of(state.env).dense(state.q)

    def act(self, state: QLambdaState, obs, key=None):
        rows = mask_invalid(TableLayout.of(state.env).rows(state.q, obs),
                            self.valid_actions(state.env, obs))
        return jnp.argmax(rows, axis=-1).astype(jnp.int32)

    def progress(self, state: QLambdaState):
        active = state.env_state.active
        done = jnp.where(active, jnp.minimum(state.episode, state.static.n_episodes), 0).sum()
        return done, active.sum() * state.static.n_episodes

    def summarize(self, state: QLambdaState) -> dict:
        """Per agent: steps to optimality / near optimality (means, std) over the runs."""
        greedy = np.asarray(state.greedy_optimal)
        lengths = np.asarray(state.lengths)
        active = np.asarray(state.env_state.active)
        opt = convergence.episodes_to_optimality(greedy)
        near = convergence.near_optimality(lengths, state.static.near_window)
        out = {"num_runs": int(greedy.shape[0]), "agents": [], "units": {
            # the papers' names; the two count different things
            "steps_to_optimality": f"episodes (a run that never got there counts "
                                   f"n_episodes + 1 = {greedy.shape[2] + 1})",
            "steps_to_near_optimality": f"env steps per episode (the mean of the last "
                                        f"{state.static.near_window} episodes)"}}

        def stat(x, fn):
            x = x[np.isfinite(x)]
            return float(fn(x)) if len(x) > 1 or (len(x) == 1 and fn is np.mean) else None

        def std(x):
            return x.std(ddof=1)

        for i in range(greedy.shape[1]):
            if not active[:, i].any():
                continue
            converged = opt[:, i] <= greedy.shape[2]
            out["agents"].append({
                "agent": i,
                "episodes_completed_mean": float(np.asarray(state.episode)[:, i].mean()),
                "steps_to_optimality_mean": stat(opt[:, i].astype(float), np.mean),
                "steps_to_optimality_std": stat(opt[:, i].astype(float), std),
                "steps_to_near_optimality_mean": stat(near[:, i], np.mean),
                "steps_to_near_optimality_std": stat(near[:, i], std),
                "greedy_optimal_at_end": float(greedy[:, i, -1].mean()),
                "runs_never_converged": int((~converged).sum()),
            })
        return out


_Q_DOC = "Watkins Q(lambda), tabular, softmax or epsilon-greedy (paper 002)"
_CQ_DOC = "collaborative CQ(lambda): each agent takes the max Q of its collaborators (002, 004)"
register_learner("q_lambda", QLambdaOptions, QLambda(default_collaboration=False), _Q_DOC)
register_learner("cq_lambda", CQLambdaOptions, QLambda(default_collaboration=True), _CQ_DOC)
