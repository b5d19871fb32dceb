"""Independent and cooperative Q-learning of La, Lim and Sheng (paper 000, Sec. IV-B).

Every robot ``i`` has its own table ``Q_i[S, A]`` (tables persist across episodes, the world
is re-randomised every episode). Each iteration of the predator phase (Algorithm 1) a robot
that has taken action ``a_i`` in state ``s_i`` and is now in ``s'_i`` with reward ``r_i``
computes

    zeta_i = Q_i(s_i, a_i) + alpha [r_i + gamma max_a' Q_i(s'_i, a') - Q_i(s_i, a_i)]   (6)

and independent learning stores ``Q_i(s_i, a_i) <- zeta_i``. Cooperative learning blends it
with the neighbours' values (eq. 7, ``j`` in ``N_i^a`` after the move):

    Q_i(s_i, a_i) <- w zeta_i + (1 - w) sum_j zeta_j(s_j, a_j)                         (7)

How to read eq. 7 is the crux, and each reading is an option (measurements in
docs/predator_flocking.md):

* ``share="own_pair"`` is the print: only robot ``i``'s entry at its own pair changes, by the
  neighbours' values at their pairs. With greedy selection and rewards >= 0 this cannot make
  robots agree: whatever a robot first picked gains value, its other actions stay at 0, and
  the neighbours' values only raise the pick further (consensus stays at the random 0.4).
* ``share="rows"`` (default) reads ``zeta_j(s_j, a_j)`` as neighbour ``j``'s value of the same
  action at its own state, for every action: ``Q_i(s_i, a) <- w Q_i(s_i, a) + (1 - w)
  mean_j Q_j(s_j, a)`` for all ``a``, with each table's own eq. 6 update applied first. This
  is the "Q-value collection based on the robot's action/state and its neighbouring
  actions/states" of Fig. 7, and it is what makes the neighbours' choices count: an action
  many neighbours value rises in robot ``i``'s row, and the robot switches to it at its next
  decision. With it the consensus reaches ~0.96 by episode 3 (one predator).
* ``aggregate``: ``"sum"`` is the printed sum; it makes ``Q`` grow with the neighbour count
  (six neighbours at ``w = 0.5`` multiply a value by 3.5 each update), so the default is
  ``"mean"``. A robot with no learning neighbour keeps its own values under ``"mean"`` and
  ``w`` times them under ``"sum"`` (literally).
* ``update_on``: ``"step"`` (default) updates every iteration, Algorithm 1's loop;
  ``"change"`` only when ``s'_i != s_i``.
* ``ties``: greedy ties go to the action a robot holds (``"keep"``, default: it "keeps
  moving" until something is better) or are broken at random (``"random"``). Before its first
  decision of an episode a robot breaks ties at random either way, Algorithm 1's "randomly
  select one action" for a fresh table.

Action selection is greedy (eq. 9) with optional epsilon exploration. The env holds each
robot's action until its discrete state changes, so the action the update credits is the one
applied (``info["action"]``). Robots learn only while safe places exist
(``info["deciding"]``). With ``w = 1`` eq. 7 is eq. 6, which is how ``independent_q`` is
built.

Running many runs: the runner calls :meth:`CooperativeQ.train_chunk_runs` on all runs of a
group at once, which steps the env on a batch-last world (the fast flocking layout) and the
tables per run; :meth:`train_chunk` is the same chunk for one run (vmappable). The two agree
to float rounding only: XLA sums the pairwise terms in an order that depends on the layout
and the batch size, and the flock is chaotic enough to grow a 1e-6 difference into another
decision within a few hundred iterations. The same config, seed and batch give the same
bits (resume included); docs/predator_flocking.md has the measurements.

Work nobody reads is skipped by branches on the whole group (``lax.cond``), with the same
bits: eq. 9's random draws where no robot that the env's ``may_decide`` lets take its
proposal can explore or has an unsettled tie, eq. 6-7 where no robot decides (before the
predators appear), the topology change T(k) outside the traced episode (only the trace
keeps it) and the connectivity C(k) outside it and the predator phase.
docs/benchmarks.md has what each saves.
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
from jaxmarl_lab.core.errors import ConfigError
from jaxmarl_lab.core.registry import register_learner
from jaxmarl_lab.learners.tabular.exploration import epsilon_greedy_action
from jaxmarl_lab.metrics import network
from jaxmarl_lab.metrics.stats import SHARE

#: per-step trace of the recorded episode, Fig. 16-20 and the consensus fraction
TRACE = ("connectivity", "topology", "global_reward", "mean_delta_q", "action_sum",
         "consensus")


class IndependentQOptions(Options):
    steps_per_chunk: int = Field(600, ge=1, description="env steps per jitted chunk")
    n_episodes: int = Field(10, ge=1, description="training episodes per run")
    alpha: float = Field(0.2, gt=0, le=1, description="learning rate")
    gamma: float = Field(0.9, ge=0, lt=1, description="discount factor")
    epsilon: float = Field(0.0, ge=0, le=1, description="exploration; 0 is eq. 9's greedy")
    update_on: Literal["step", "change"] = Field(
        "step", description="update every iteration, or only when the state changes")
    ties: Literal["keep", "random"] = Field(
        "keep", description="greedy ties: keep the held action if it is among the best")
    record_episode: int = Field(2, ge=0, description="0-based episode whose steps are traced")


class CooperativeQOptions(IndependentQOptions):
    w: float = Field(0.5, ge=0, le=1, description="weight of a robot's own value (eq. 7)")
    aggregate: Literal["mean", "sum"] = Field(
        "mean", description="how neighbours' values combine: mean, or the printed sum")
    share: Literal["rows", "own_pair"] = Field(
        "rows", description="blend every action's value with the neighbours' values of that "
        "action at their own states, or (the printed eq. 7) only the taken action's entry")


@dataclasses.dataclass(frozen=True)
class Static:
    steps_per_chunk: int
    n_episodes: int
    update_on: str
    ties: str
    aggregate: str
    share: str
    record_episode: int


@struct.dataclass
class Hyper:
    alpha: jax.Array
    gamma: jax.Array
    epsilon: jax.Array
    w: jax.Array


@struct.dataclass
class CooperativeQState:
    key: jax.Array
    step: jax.Array
    env_state: object  # one episode's world (batch-last only inside train_chunk_runs)
    env_params: object
    q: jax.Array  # [n, S, A]
    episode: jax.Array
    connected: jax.Array  # C = 1 at every predator-phase step of the running episode
    attack_reward: jax.Array  # global reward summed over the predator phase so far
    success: jax.Array  # [E] all active prey on one safe place at the end and connected
    consensus: jax.Array  # [E] consensus fraction at the episode's end
    connected_through: jax.Array  # [E] C = 1 through the predator phase
    mean_reward: jax.Array  # [E] mean global reward over the predator phase
    trace: jax.Array  # [max_steps, len(TRACE)] of episode static.record_episode
    hyper: Hyper
    env: object = struct.field(pytree_node=False)
    static: Static = struct.field(pytree_node=False)


#: the fields end_episode writes
EPISODE_FIELDS = ("success", "consensus", "connected_through", "mean_reward", "episode",
                  "connected", "attack_reward")

#: world fields a trajectory figure or animation needs
SNAPSHOT = ("px", "py", "vx", "vy", "active", "qx", "qy", "predator_on", "ox", "oy", "orad",
            "obstacle_on", "safe_x", "safe_y", "seen", "action", "t")


def _lead(tree):
    """Batch-last (world layout) to run-first (learner layout)."""
    return jax.tree.map(lambda x: jnp.moveaxis(x, -1, 0), tree)


def _last(tree):
    return jax.tree.map(lambda x: jnp.moveaxis(x, 0, -1), tree)


class CooperativeQ:
    """Eq. 6-9 and Algorithm 1; see the module docstring."""

    unit = "episodes"
    #: its summary numbers' ranges (core/learner.py's optional ``summary_bounds``)
    summary_bounds = {"success": SHARE, "consensus": SHARE, "connected": SHARE}

    def __init__(self, cooperative: bool):
        self.cooperative = cooperative

    def check_options(self, env_options, options) -> None:
        if options.record_episode >= options.n_episodes:
            given = "record_episode" in options.model_fields_set
            raise ConfigError(
                f"learner.record_episode = {options.record_episode}"
                f"{'' if given else ' (its default: the third episode, as in Fig. 16-20)'} is "
                f"not allowed: it must be below learner.n_episodes = {options.n_episodes}; "
                f"set it to the episode to trace, 0..{options.n_episodes - 1}")

    def hyper(self, options) -> Hyper:
        return Hyper(alpha=jnp.float32(options.alpha), gamma=jnp.float32(options.gamma),
                     epsilon=jnp.float32(options.epsilon),
                     w=jnp.float32(options.w if self.cooperative else 1.0))

    def init(self, key, env, params, config, hyper: Hyper | None = None) -> CooperativeQState:
        for attr in ("num_states", "network_centre", "max_steps", "may_decide"):
            if not hasattr(env, attr):
                raise ConfigError(f"{'cooperative_q' if self.cooperative else 'independent_q'}"
                                  " needs the predator_flocking env")
        static = Static(steps_per_chunk=config.steps_per_chunk, n_episodes=config.n_episodes,
                        update_on=config.update_on, ties=config.ties,
                        aggregate=getattr(config, "aggregate", "mean"),
                        share=getattr(config, "share", "own_pair"),
                        record_episode=config.record_episode)
        key, k_reset = jax.random.split(key)
        _, world = env.reset(k_reset, params)
        n, s_count, a_count = env.num_agents, env.num_states, env.action_space.n
        episodes = config.n_episodes
        return CooperativeQState(
            key=key, step=jnp.int32(0), env_state=world, env_params=params,
            q=jnp.zeros((n, s_count, a_count), jnp.float32),
            episode=jnp.int32(0), connected=jnp.bool_(True), attack_reward=jnp.float32(0),
            success=jnp.zeros(episodes, bool), consensus=jnp.zeros(episodes, jnp.float32),
            connected_through=jnp.zeros(episodes, bool),
            mean_reward=jnp.zeros(episodes, jnp.float32),
            trace=jnp.zeros((env.max_steps, len(TRACE)), jnp.float32),
            hyper=self.hyper(config) if hyper is None else hyper, env=env, static=static)

    # -- one iteration, split around the env step ----------------------------------------

    def propose(self, state: CooperativeQState, key, obs, held, holding, draw: bool = True):
        """Eq. 9 with optional epsilon, for every robot. Ties go to the action the robot
        holds (``holding``: it has decided this episode) when that is among the best (it
        "keeps moving" until something is better), else uniformly at random.

        ``draw=False`` skips the random draws and takes the first best action: the same
        proposal wherever :meth:`needs_draw` is false."""
        rows, best, held_best = self._rows(state, obs, held)
        if draw:
            pick = epsilon_greedy_action(key, rows, state.hyper.epsilon).astype(jnp.int32)
        else:
            pick = jnp.argmax(rows, axis=-1).astype(jnp.int32)
        if state.static.ties == "keep":
            greedy_pick = rows[jnp.arange(obs.shape[0]), pick] >= best
            pick = jnp.where(holding & held_best & greedy_pick, held, pick)
        return pick

    @staticmethod
    def _rows(state: CooperativeQState, obs, held):
        """Every robot's row ``Q_i(s_i, .)``, its best value, and whether the held action
        is among the best."""
        rows = state.q[jnp.arange(obs.shape[0]), obs]
        best = rows.max(-1)
        return rows, best, jnp.take_along_axis(rows, held[:, None], axis=-1)[:, 0] >= best

    def needs_draw(self, state: CooperativeQState, obs, held, holding, may_decide):
        """bool[n]: robots whose :meth:`propose` both depends on its random draws and may be
        taken (``may_decide``: the env's superset of the robots whose proposal a step takes):
        those that may explore (epsilon > 0) and those with a tie for the best action that
        the held action does not settle. Elsewhere the proposal is the one best (or the
        held) action, or is not taken."""
        rows, best, held_best = self._rows(state, obs, held)
        tie = jnp.sum(rows >= best[:, None], axis=-1) > 1
        if state.static.ties == "keep":
            tie = tie & ~(holding & held_best)
        return may_decide & (tie | (state.hyper.epsilon > 0))

    def _update(self, state: CooperativeQState, obs, next_obs, reward, action, adjacency,
                deciding):
        """Eq. 6-7: ``(entries, mean change of the updated ones)``, the entries being every
        robot's row at ``obs`` (``share: rows``) or its value at ``(obs, action)``, as
        :meth:`_write` stores them."""
        st, hp = state.static, state.hyper
        n = obs.shape[0]
        agents = jnp.arange(n)
        learning = deciding
        if st.update_on == "change":
            learning = learning & (next_obs != obs)
        q_sa = state.q[agents, obs, action]
        target = reward + hp.gamma * state.q[agents, next_obs].max(-1)
        zeta = q_sa + hp.alpha * (target - q_sa)
        peers = adjacency & learning[None, :]
        count = jnp.sum(peers, axis=1)
        if st.share == "rows":
            # [j, A]: Q_j(s_j, .) after j's own update (eq. 6); gathered rows, not a copy of
            # the tables (a table-sized copy per step was 5x slower)
            own = state.q[agents, obs].at[agents, action].set(jnp.where(learning, zeta, q_sa))
        else:  # own_pair, the printed eq. 7: zeta_j(s_j, a_j) into robot i's entry only
            own = zeta[:, None]
        # [i, A]: sum over learning neighbours j of own[j]; a product with the 0/1 peer
        # matrix is 1.4x faster per training step than a masked sum over [i, j, A] (15 robots,
        # 1024 runs, CPU), and "highest" keeps it float32 on GPUs (no TF32)
        total = jnp.matmul(peers.astype(jnp.float32), own, precision="highest")
        if st.aggregate == "mean":
            others = jnp.where(count[:, None] > 0, total / jnp.maximum(count, 1)[:, None], own)
        else:
            others = total
        blended = hp.w * own + (1.0 - hp.w) * others
        if st.share == "rows":
            entries = jnp.where(learning[:, None], blended, state.q[agents, obs])
            new = entries[agents, action]
        else:
            entries = new = jnp.where(learning, blended[:, 0], q_sa)
        n_learning = jnp.sum(learning)
        delta = jnp.sum(jnp.where(learning, new - q_sa, 0.0)) / jnp.maximum(n_learning, 1)
        return entries, delta

    @staticmethod
    def _unchanged(state: CooperativeQState, obs, action):
        """What :meth:`_update` gives where no robot learns: the entries as they are."""
        agents = jnp.arange(obs.shape[0])
        if state.static.share == "rows":
            return state.q[agents, obs], jnp.float32(0.0)
        return state.q[agents, obs, action], jnp.float32(0.0)

    @staticmethod
    def _write(state: CooperativeQState, obs, action, entries):
        agents = jnp.arange(obs.shape[0])
        if state.static.share == "rows":
            return state.q.at[agents, obs].set(entries)
        return state.q.at[agents, obs, action].set(entries)

    def learn(self, state: CooperativeQState, obs, next_obs, reward, info, topology, t,
              attack_step, connectivity, update=None):
        """Eq. 6-7 for the robots that decided, and the per-step measures (``topology`` and
        ``connectivity``: T(k) and C(k) of the new neighbour graph, which the caller computes
        in the world's layout; ``update``: what :meth:`_update` gives, if the caller has
        it)."""
        st = state.static
        action = info["action"]
        if update is None:
            update = self._update(state, obs, next_obs, reward, action, info["adjacency"],
                                  info["deciding"])
        entries, delta = update
        q = self._write(state, obs, action, entries)
        deciding = info["deciding"]
        any_deciding = jnp.any(deciding)
        consensus = jnp.where(any_deciding,
                              network.consensus_fraction(action, deciding, 4), 0.0)
        measures = jnp.stack([
            connectivity,
            topology.astype(jnp.float32),
            reward.sum(),
            delta,
            jnp.where(any_deciding, network.action_sum(action, deciding), 0).astype(jnp.float32),
            consensus,
        ])
        in_attack = t >= attack_step  # t: iterations done before this one
        state = state.replace(
            q=q,
            connected=state.connected & (~in_attack | (connectivity >= 1.0)),
            attack_reward=state.attack_reward + jnp.where(in_attack, reward.sum(), 0.0))
        record = state.episode == st.record_episode
        row = jnp.where(record, measures, state.trace[t])
        state = state.replace(trace=state.trace.at[t].set(row))
        return state, measures

    def end_episode(self, state: CooperativeQState, consensus, attack_steps):
        """Store the finished episode's records (called where the episode ended)."""
        e = jnp.minimum(state.episode, state.static.n_episodes - 1)
        agree = consensus >= 1.0
        return state.replace(
            success=state.success.at[e].set(agree & state.connected),
            consensus=state.consensus.at[e].set(consensus),
            connected_through=state.connected_through.at[e].set(state.connected),
            mean_reward=state.mean_reward.at[e].set(state.attack_reward / attack_steps),
            episode=state.episode + 1, connected=jnp.bool_(True),
            attack_reward=jnp.float32(0))

    # -- chunks --------------------------------------------------------------------------

    def _chunk(self, state: CooperativeQState, over_runs: bool, length: int | None = None,
               snapshots: bool = False):
        """``length`` (default ``steps_per_chunk``) iterations; ``over_runs``: ``state`` has a
        leading run axis and the world steps batch-last, the tables per run. ``snapshots``
        also returns the world after every iteration (before any reset), for figures."""
        env = state.env
        per_run = jax.vmap if over_runs else (lambda f: f)
        world = _last(state.env_state) if over_runs else state.env_state
        params = _last(state.env_params) if over_runs else state.env_params
        to_runs = _lead if over_runs else (lambda x: x)
        to_world = _last if over_runs else (lambda x: x)
        learner = state.replace(env_state=None, env_params=None)

        def body(carry, _):
            learner, world = carry
            keys = per_run(lambda k: jax.random.split(k, 3))(learner.key)
            if over_runs:
                key, k_act, k_reset = keys[:, 0], keys[:, 1], keys[:, 2]
            else:
                key, k_act, k_reset = keys[0], keys[1], keys[2]
            obs = to_runs(world.obs)
            held, holding = to_runs(world.action), to_runs(world.decided_in >= 0)
            # the random draws (a fifth of a training step) only where a taken proposal
            # needs them: a real branch on the batched path. No robot decides before the
            # predators appear, and after a robot's first decision of an episode a tie the
            # held action does not settle is rare.
            need = jnp.any(per_run(self.needs_draw)(learner, obs, held, holding,
                                                    to_runs(env.may_decide(world, params))))
            actions = jax.lax.cond(
                need, lambda: per_run(self.propose)(learner, k_act, obs, held, holding),
                lambda: per_run(functools.partial(self.propose, draw=False))(
                    learner, k_act, obs, held, holding))
            prev_adjacency = world.adjacency
            t = to_runs(world.t)
            next_obs, world, reward, done, info = env.step(None, world, to_world(actions),
                                                           params)
            snapshot = {k: getattr(world, k) for k in SNAPSHOT} if snapshots else None
            attack = to_runs(jnp.broadcast_to(params.attack_step, world.t.shape))
            learner = learner.replace(key=key, step=learner.step + 1)
            # T(k) and C(k) on the world's arrays as they are laid out (batch last, 1.9-3.7x
            # faster than vmapped over runs: metrics.network), each only where it is read (a
            # real branch on the batched path): T(k) for the traced episode, C(k) (log2 n
            # boolean matrix squarings) there and in the predator phase. The branch also
            # keeps XLA from fusing the env's pairwise distances into T(k)'s row counts,
            # which recomputed them in a scalar loop (10x the cost of T(k) on the matrices)
            recording = jnp.any(learner.episode == learner.static.record_episode)
            topology = jax.lax.cond(
                recording,
                lambda: network.topology(prev_adjacency, info["adjacency"], world.active),
                lambda: jnp.zeros(t.shape, jnp.int32))
            connectivity = jax.lax.cond(
                recording | jnp.any(t >= attack),
                lambda: network.connectivity(info["adjacency"], world.active),
                lambda: jnp.ones(t.shape, jnp.float32))
            adjacency = to_runs(info["adjacency"])
            next_obs, action = to_runs(next_obs), to_runs(info["action"])
            deciding, reward = to_runs(info["deciding"]), to_runs(reward)
            # no robot learns before the predators appear (two thirds of an episode): skip
            # eq. 6-7 there, a real branch on the batched path that returns only the entries
            # to write (a branch returning the tables would copy them every iteration)
            update = jax.lax.cond(
                jnp.any(deciding),
                lambda: per_run(self._update)(learner, obs, next_obs, reward, action,
                                              adjacency, deciding),
                lambda: per_run(self._unchanged)(learner, obs, action))
            learner, measures = per_run(self.learn)(
                learner, obs, next_obs, reward,
                {"action": action, "adjacency": adjacency, "deciding": deciding},
                topology, t, attack, connectivity, update)
            ended = to_runs(done[0])

            def close(learner):
                # select only what end_episode changes: a where over the tables would copy
                # them every iteration
                finished = per_run(self.end_episode)(
                    learner, measures[..., -1], (env.max_steps - attack).astype(jnp.float32))
                return learner.replace(**{
                    f: jnp.where(ended.reshape(ended.shape + (1,) * (getattr(finished, f).ndim
                                                                     - ended.ndim)),
                                 getattr(finished, f), getattr(learner, f))
                    for f in EPISODE_FIELDS})

            learner = jax.lax.cond(jnp.any(ended), close, lambda learner: learner, learner)
            world = jax.lax.cond(jnp.any(ended), lambda w: _reset(env, k_reset, params, w,
                                                                  to_world(ended)),
                                 lambda w: w, world)
            return (learner, world), (measures, snapshot)

        (learner, world), (measures, frames) = jax.lax.scan(
            body, (learner, world), None, length=length or state.static.steps_per_chunk)
        state = learner.replace(env_state=to_runs(world) if over_runs else world,
                                env_params=state.env_params)
        metrics = {  # measures: [steps, (runs,) len(TRACE)]
            "episodes": state.episode,
            "connectivity": measures[..., 0].mean(0),
            "global_reward": measures[..., 2].mean(0),
            "mean_abs_delta_q": jnp.abs(measures[..., 3]).mean(0),
            "consensus": measures[-1, ..., 5],
        }
        return (state, metrics, frames) if snapshots else (state, metrics)

    def train_chunk(self, state: CooperativeQState):
        return self._chunk(state, over_runs=False)

    def train_chunk_runs(self, state: CooperativeQState):
        return self._chunk(state, over_runs=True)

    def episode_frames(self, state: CooperativeQState):
        """One whole training episode of a batch of runs (``state`` at an episode start),
        returning ``(state, frames)``: every world field of :data:`SNAPSHOT` per iteration,
        ``[steps, ..., runs]``."""
        state, _, frames = self._chunk(state, over_runs=True, length=state.env.max_steps,
                                       snapshots=True)
        return state, frames

    def act(self, state: CooperativeQState, obs, key=None):
        return jnp.argmax(state.q[jnp.arange(obs.shape[0]), obs], axis=-1).astype(jnp.int32)

    def progress(self, state: CooperativeQState):
        return jnp.minimum(state.episode, state.static.n_episodes), \
            jnp.int32(state.static.n_episodes)

    def working_set_bytes(self, state: CooperativeQState) -> int:
        """The world and the table rows a step touches (the tables themselves are sparse
        reads: one row per robot), so groups are large enough for the batch-last layout."""
        return sum(x.nbytes for x in jax.tree.leaves(state.env_state))

    def summarize(self, state: CooperativeQState) -> dict:
        """Per finished episode, over the runs: the share of runs in consensus and connected
        (success), the mean consensus fraction and the share connected through the predator
        phase."""
        success = np.asarray(state.success)
        finished = np.arange(success.shape[1])[None, :] < np.asarray(state.episode)[:, None]
        rows = []
        for e in range(success.shape[1]):
            done = finished[:, e]
            if not done.any():
                break
            rows.append({"episode": e + 1, "runs": int(done.sum()),
                         "success": float(success[done, e].mean()),
                         "consensus": float(np.asarray(state.consensus)[done, e].mean()),
                         "connected": float(np.asarray(state.connected_through)[done, e].mean()),
                         "global_reward": float(np.asarray(state.mean_reward)[done, e].mean())})
        return {"num_runs": int(success.shape[0]), "episodes": rows}

    def report(self, state: CooperativeQState, run_dir) -> None:
        """figures/success.png: share of runs in consensus and connected, per episode."""
        from jaxmarl_lab.viz.curves import learning_curves

        success = np.asarray(state.success, float)
        learning_curves([{"title": f"{success.shape[0]} runs",
                          "curves": [("success", success)]}],
                        run_dir / "figures" / "success.png", "share of runs", logy=False)


def _reset(env, keys, params, world, ended):
    """Fresh worlds where an episode ended (every leaf carries the batch axes last)."""
    _, fresh = env.reset(keys, params)
    batch = ended.ndim

    def pick(new, old):
        mask = ended.reshape((1,) * (new.ndim - batch) + ended.shape)
        return jnp.where(mask, new, old)

    return jax.tree.map(pick, fresh, world)


register_learner("independent_q", IndependentQOptions, CooperativeQ(cooperative=False),
                 "independent Q-learning of each prey robot (paper 000, eq. 6)")
register_learner("cooperative_q", CooperativeQOptions, CooperativeQ(cooperative=True),
                 "cooperative Q-learning: blend own and neighbours' values (paper 000, eq. 7)")
