"""Human-robot collaborative CQ(lambda) with a simulated advisor (paper 004, Sec. II-B, III-B).

Kartoun, Stern, Edan, "Human-Robot Collaborative Learning System for Inspection". Two learning
processes share one robot and one bag: the robot (process 0) and the human operator's
suggestions (process 1, the advisor). Each has its own table ``Q_i`` and traces ``e_i``
(Fig. 1, ``N = 2``) and learns by Watkins Q(lambda) (:mod:`.q_lambda`) from the trials it
runs. The robot's CQ(lambda) takes, after every update, the entrywise max of its own values
and the advisor's (eq. 4, the robot reading the advisor):

    Q_robot <- max(Q_robot, Q_advisor)      for all (s, a)

A run is the paper's protocol (Sec. III-B): ``training_trials`` autonomous trials with the
robot's original settings (the env's amplitude and speeds), ``collaboration_trials`` in which
the human may be called, ``testing_trials`` autonomous again with the original settings. Before
each collaboration trial ``t`` the robot computes (eq. 5)

    L_ave = (1 / N) sum_{i = t-N}^{t-1} N_i,   N_i = 1 if an item fell in trial i, else 0

and calls the human when ``L_ave < Lambda`` (eq. 6 and the text: "the HO is required to
intervene ... if the robot reports that its learning performance is low"). Then the advisor
process runs that trial: the human's suggested amplitude and speeds replace the original
ones, and the advisor's epsilon-greedy policy on ``Q_advisor`` picks the moves.

Choices where the paper is silent (docs/bag_shaking.md has the reasons):

* ``L_ave`` counts every earlier trial, whoever ran it, and averages over the ``N`` last (over
  all of them while fewer than ``N`` exist; with none, ``L_ave = 0``).
* The simulated human knows an expert setting (``expert_amplitude``, ``expert_speed``; the
  best of the default bag model for the range the paper allows) and is ``skill``-good: the
  suggested amplitude and fast speed are each ``expert + (1 - skill) (U - expert)`` with
  ``U`` uniform over the paper's range (10-50 mm, 100-1500 mm/s), drawn anew at each call.
  Skill 1 is the expert every time, skill 0 a uniformly random novice. The slow speed slot
  keeps the robot's ratio (1000 : 1500), so "slow" and "fast" mean the same to both
  processes and the values the robot takes over rank its own actions. (With two equal
  suggested speeds the advisor's table cannot tell the slots apart, and an expert then
  taught the robot that its slow slot is as good as the fast one: worse than a novice.)
* Both processes learn with the same gamma, lambda, alpha and epsilon; the advisor's moves
  are its own, since the paper's human sets only amplitude and speeds.
* Traces end with each trial (a trial is an episode); the robot keeps learning in the
  testing stage ("learning trials" in the paper's comparison).
"""

from __future__ import annotations

from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from pydantic import Field, model_validator

from jaxmarl_lab.core.errors import ConfigError
from jaxmarl_lab.core.registry import register_learner
from jaxmarl_lab.learners.tabular.exploration import step_uniforms
from jaxmarl_lab.learners.tabular.q_lambda import (
    QLambda,
    QLambdaOptions,
    QLambdaState,
    TableLayout,
)
from jaxmarl_lab.metrics.stats import NONNEGATIVE, SHARE, describe

ROBOT, ADVISOR = 0, 1
STAGES = ("training", "collaboration", "testing")


class HumanRobotOptions(QLambdaOptions):
    """Options of ``human_robot_cq_lambda``; the defaults are the paper's (Sec. III-B)."""

    alpha0: float = Field(0.05, gt=0, le=1, description="learning rate")
    gamma: float = Field(0.9, ge=0, le=1, description="discount factor")
    lam: float = Field(0.5, ge=0, le=1, alias="lambda", description="trace decay")
    learning_rate: Literal["adaptive", "constant"] = "constant"
    exploration: Literal["softmax", "epsilon_greedy"] = "epsilon_greedy"
    epsilon: float = Field(0.1, ge=0, le=1, description="epsilon of epsilon-greedy")
    steps_per_chunk: int = Field(500, ge=1, description="env steps per jitted chunk")
    training_trials: int = Field(10, ge=0, description="autonomous trials, original settings")
    collaboration_trials: int = Field(40, ge=0, description="trials where the human may help")
    testing_trials: int = Field(25, ge=0, description="autonomous trials, original settings")
    window: int = Field(10, ge=1, description="N of eq. (5): trials in the success average")
    threshold: float = Field(0.9, ge=0, le=1, description="Lambda: call the human below it")
    skill: float = Field(0.8, ge=0, le=1, description="advisor: 1 expert, 0 random novice")
    expert_amplitude: float = Field(50.0, gt=0, description="the expert's amplitude, mm")
    expert_speed: float = Field(1500.0, gt=0, description="the expert's speed, mm/s")
    amplitude_range: list[float] = Field([10.0, 50.0], min_length=2, max_length=2,
                                         description="the human's amplitude range, mm")
    speed_range: list[float] = Field([100.0, 1500.0], min_length=2, max_length=2,
                                     description="the human's speed range, mm/s")

    @model_validator(mode="after")
    def _check(self):
        if "n_episodes" in self.model_fields_set and self.n_episodes != self.trials:
            raise ValueError(f"n_episodes = {self.n_episodes} must equal training_trials + "
                             f"collaboration_trials + testing_trials = {self.trials} (or be "
                             "left out)")
        for name in ("amplitude_range", "speed_range"):
            low, high = getattr(self, name)
            if not 0 < low <= high:
                raise ValueError(f"{name} = {[low, high]} must be 0 < low <= high")
        if self.trials < 1:
            raise ValueError("the three stages need at least one trial in all")
        object.__setattr__(self, "n_episodes", self.trials)  # bypasses validate_assignment
        return self

    @property
    def trials(self) -> int:
        return self.training_trials + self.collaboration_trials + self.testing_trials


@struct.dataclass
class AdvisorHyper:
    """Traced: sweep the threshold and the human's skill in one program."""

    threshold: jax.Array
    skill: jax.Array
    expert: jax.Array  # f32[2]: amplitude, fast speed
    low: jax.Array  # f32[2]: the human's range
    high: jax.Array
    slow_ratio: jax.Array  # the robot's slow / fast speed


@struct.dataclass
class HumanRobotState:
    key: jax.Array
    inner: QLambdaState  # the robot's table is inner.q[0]; count[0] is the robot's c(s, a)
    # with the adaptive rate, both processes' visits with the constant one (unread there);
    # the trace is the acting process's (traces end with each trial)
    advisor_table: jax.Array  # the advisor's table, laid out as inner.q[0]
    advisor_count: jax.Array  # its c(s, a) with the adaptive rate (0 with the constant one)
    process: jax.Array  # int32: who runs the current trial
    robot_params: Any  # the env's original settings
    intervened: jax.Array  # bool[T]: the advisor ran trial t
    settings: jax.Array  # f32[T, 3]: amplitude and the two speeds of trial t
    advisor: AdvisorHyper
    stages: tuple = struct.field(pytree_node=False)  # (training, collaboration, testing)
    window: int = struct.field(pytree_node=False)

    @property
    def step(self) -> jax.Array:
        """Env steps taken (the runner's step count)."""
        return self.inner.step


def _settings(params) -> jax.Array:
    return jnp.concatenate([params.amplitude[None], params.speeds])


def success_average(returns: jax.Array, completed: jax.Array, window: int) -> jax.Array:
    """L_ave of eq. (5): the share of the last ``window`` completed trials with reward > 0.

    Reads only those ``window`` entries (it runs at every step)."""
    idx = completed - window + jnp.arange(window)
    recent = idx >= 0
    success = returns[jnp.clip(idx, 0, returns.shape[-1] - 1)] > 0
    return jnp.where(recent, success, False).sum() / jnp.maximum(recent.sum(), 1)


def suggest(u, advisor: AdvisorHyper) -> jax.Array:
    """The simulated human's (amplitude, slow speed, fast speed) from two uniforms ``u[2]``
    in [0, 1): amplitude and fast speed ``expert + (1 - skill)(U - expert)``, ``U`` uniform
    over the human's range, the slow speed in the robot's ratio to the fast (but not below
    the range)."""
    uniform = advisor.low + u * (advisor.high - advisor.low)
    amplitude, fast = advisor.expert + (1 - advisor.skill) * (uniform - advisor.expert)
    return jnp.stack([amplitude, jnp.maximum(advisor.slow_ratio * fast, advisor.low[1]), fast])


class HumanRobotCQLambda:
    """The paper's robot and human operator as two CQ(lambda) processes; see the module doc."""

    unit = "trials"
    #: its summary numbers' ranges (core/learner.py's optional ``summary_bounds``)
    summary_bounds = {"intervention_rate_mean": SHARE, "time_s_mean": NONNEGATIVE}

    def __init__(self):
        self.q = QLambda(default_collaboration=False)

    def check_options(self, env_options, options) -> None:
        if getattr(env_options, "num_agents", 1) != 1 or not hasattr(env_options, "speeds"):
            raise ConfigError("human_robot_cq_lambda needs a one-robot env with amplitude and "
                              "speed settings (env.id = bag_shaking, num_agents = 1)")
        if options.count == "episodes":
            raise ConfigError("learner.count = 'episodes' is not allowed for "
                              "human_robot_cq_lambda: only 'visits' (its per-process record)")

    def hyper(self, options, params) -> AdvisorHyper:
        f32 = jnp.float32
        return AdvisorHyper(
            threshold=f32(options.threshold),
            skill=f32(options.skill),
            expert=jnp.asarray([options.expert_amplitude, options.expert_speed], f32),
            low=jnp.asarray([options.amplitude_range[0], options.speed_range[0]], f32),
            high=jnp.asarray([options.amplitude_range[1], options.speed_range[1]], f32),
            slow_ratio=(params.speeds.min() / params.speeds.max()).astype(f32),
        )

    def init(self, key, env, params, config, hyper: AdvisorHyper | None = None):
        if env.num_agents != 1 or not hasattr(params, "speeds"):
            raise ConfigError("human_robot_cq_lambda needs the one-robot bag_shaking env")
        k_inner, key = jax.random.split(key)
        inner = self.q.init(k_inner, env, params, config)
        trials = config.n_episodes
        zeros = jnp.zeros_like(inner.q[0])
        state = HumanRobotState(
            key=key,
            inner=inner,
            advisor_table=zeros,
            advisor_count=zeros,
            process=jnp.int32(ROBOT),
            robot_params=params,
            intervened=jnp.zeros(trials, bool),
            settings=jnp.broadcast_to(_settings(params), (trials, 3)),
            advisor=self.hyper(config, params) if hyper is None else hyper,
            stages=(config.training_trials, config.collaboration_trials, config.testing_trials),
            window=config.window,
        )
        if config.training_trials == 0 and config.collaboration_trials > 0:
            # Trial 0 opens the collaboration stage: eq. (6) decides who runs it, as it does
            # at every later trial's start (no trial before it: L_ave = 0). Both tables are
            # still 0, so the first action, drawn from the robot's, is the advisor's too.
            k_first, key = jax.random.split(key)
            state = self._next_trial(state.replace(key=key), jnp.bool_(True),
                                     jax.random.uniform(k_first, (2,)))
        return state

    def update(self, state: HumanRobotState, env_key, u, u_trial):
        """One step of the acting process (``env_key`` and ``u`` as in
        :meth:`QLambda.update`) and, where its trial ended, the next trial's setup from
        ``u_trial`` (:meth:`_next_trial`), before the next action is chosen: the first
        action of a trial comes from the table of the process that runs it.

        The two tables keep their slots (the robot's in ``inner``, the advisor's beside it)
        and the acting one is selected for the step: tables that swapped places at a
        trial's end were a select of each from the other, which XLA could not write in
        place, so it copied three tables at every step."""
        robot_acts = state.process == ROBOT
        inner, pending, step_metrics = self.q.learn(self._acting(state, robot_acts), env_key)
        own = inner.q[0]  # the acting process's table after its update
        ended = inner.episode[0] > state.inner.episode[0]
        # eq. (4): the robot's values are the max of its own and the advisor's, every step.
        # The advisor's table is written first and read back: where the robot acts it is
        # the one it was, so each table is written in place. As `.at[0].max` the robot's
        # new table is a buffer that choose's row reads read. As `jnp.maximum`, XLA fused the
        # max into those reads, which then needed the tables from before their in-place
        # writes, so it kept copies of the robot's table and the trace at every step (seen in
        # the optimized HLO, docs/benchmarks.md).
        advisor = jnp.where(robot_acts, state.advisor_table, own)
        robot = jnp.where(robot_acts, inner.q, state.inner.q).at[0].max(advisor)
        count, advisor_count = inner.count, state.advisor_count
        if inner.static.learning_rate == "adaptive":  # c(s, a) is per process too
            count = jnp.where(robot_acts, inner.count, state.inner.count)
            advisor_count = jnp.where(robot_acts, state.advisor_count, inner.count[0])
        state = state.replace(inner=inner.replace(q=robot, count=count),
                              advisor_table=advisor, advisor_count=advisor_count)
        state = self._next_trial(state, ended, u_trial)
        chosen = self.q.choose(self._acting(state, state.process == ROBOT), pending, u)
        return state.replace(inner=chosen.replace(q=state.inner.q, count=state.inner.count)), \
            step_metrics

    @staticmethod
    def _acting(state: HumanRobotState, robot_acts) -> QLambdaState:
        """``state.inner`` with the table of the process that acts, and with the adaptive
        rate its counts (with the constant rate one count serves both)."""
        inner = state.inner
        inner = inner.replace(q=jnp.where(robot_acts, inner.q, state.advisor_table[None]))
        if inner.static.learning_rate == "adaptive":
            inner = inner.replace(
                count=jnp.where(robot_acts, inner.count, state.advisor_count[None]))
        return inner

    def _next_trial(self, state: HumanRobotState, ended, u):
        """At a trial's end: decide who runs the next trial (eq. 5-6) and set its settings;
        ``u``: the human's two uniforms (:func:`suggest`). (Computed every step, as a
        vmapped branch would be, and kept only where a trial ended.)"""
        inner = state.inner
        t = inner.episode[0]  # trials completed = index of the next one
        training, collaboration, _ = state.stages
        l_ave = success_average(inner.returns[0], t, state.window)
        collaborating = (t >= training) & (t < training + collaboration)
        call = ended & collaborating & (l_ave < state.advisor.threshold)
        process = jnp.where(ended, jnp.where(call, ADVISOR, ROBOT), state.process)
        settings = jnp.where(call, suggest(u[:2], state.advisor),
                             _settings(state.robot_params))
        old = _settings(inner.env_params)
        params = inner.env_params.replace(amplitude=jnp.where(ended, settings[0], old[0]),
                                          speeds=jnp.where(ended, settings[1:], old[1:]))
        trials = state.intervened.shape[0]
        slot = jnp.where(ended & (t < trials), t, trials)  # out of range: no write
        return state.replace(
            inner=inner.replace(env_params=params),
            process=process,
            intervened=state.intervened.at[slot].set(call, mode="drop"),
            settings=state.settings.at[slot].set(settings, mode="drop"),
        )

    def robot_table(self, state: HumanRobotState) -> jax.Array:
        """The robot's Q table (it already holds the max with the advisor's), laid out as
        ``inner.q[0]`` (:class:`TableLayout`)."""
        return state.inner.q[0]

    def q_table(self, state: HumanRobotState) -> jax.Array:
        """``[1, S, A]``, as :meth:`QLambda.q_table`: the robot's Q table (0 at the pairs
        the env does not allow)."""
        return TableLayout.of(state.inner.env).dense(self.robot_table(state))[None]

    def train_chunk(self, state: HumanRobotState):
        start = state.inner.episode[0]
        env_keys, u = self.q.chunk_draws(state.inner)
        # the trials' draws: 2 for the human's suggestion
        u_trial = step_uniforms(state.key, state.inner.step, u.shape[0], (2,))
        state, per_step = jax.lax.scan(lambda c, xs: self.update(c, *xs), state,
                                       (env_keys, u, u_trial))
        done = state.inner.episode[0]
        last = jnp.clip(done - 1, 0, state.intervened.shape[0] - 1)
        metrics = {
            "trials": done,
            "trials_in_chunk": done - start,
            "last_trial_reward": state.inner.returns[0, last],
            "last_trial_time": state.inner.episode_info["elapsed"][0, last],
            "interventions": (state.intervened & (jnp.arange(state.intervened.shape[0])
                                                  < done)).sum(),
            "mean_abs_td": per_step["abs_td"].sum() / jnp.maximum(
                per_step["learning_steps"].sum(), 1),
        }
        return state, metrics

    def act(self, state: HumanRobotState, obs, key=None):
        """The robot's greedy action (its table includes the advisor's values)."""
        return self.q.act(state.inner, obs, key)

    def progress(self, state: HumanRobotState):
        return self.q.progress(state.inner)

    def working_set_bytes(self, state: HumanRobotState) -> int:
        """Q(lambda)'s, the advisor's table (eq. (4)'s max and the acting table's select)
        and, with the adaptive rate, the two counts that the select passes over."""
        selected = (state.inner.count.nbytes + state.advisor_count.nbytes
                    if state.inner.static.learning_rate == "adaptive" else 0)
        return self.q.working_set_bytes(state.inner) + state.advisor_table.nbytes + selected

    def summarize(self, state: HumanRobotState) -> dict:
        return {"num_runs": int(np.asarray(state.process).shape[0]),
                "stages": stage_table(state)}

    def report(self, state: HumanRobotState, run_dir) -> None:
        from jaxmarl_lab.viz.curves import learning_curves

        rewards, _, intervened = trial_records(state)
        title = f"{rewards.shape[0]} runs"
        stages = np.cumsum(state.stages)[:-1]
        ranges = measure_ranges(state.inner.env_params)
        learning_curves([{"title": title, "curves": [("reward per trial", rewards)],
                          "vlines": stages, "vlabels": STAGES}],
                        run_dir / "figures" / "learning_curve.png", "reward per trial",
                        xlabel="trial", bounds=ranges["reward"])
        learning_curves([{"title": title, "curves": [("human called", intervened.astype(float))],
                          "vlines": stages, "vlabels": STAGES}],
                        run_dir / "figures" / "interventions.png",
                        "share of runs calling the human",
                        xlabel="trial", bounds=ranges["intervention_rate"])


def episode_records(state: QLambdaState) -> tuple[np.ndarray, np.ndarray]:
    """Host arrays ``[runs, trials]`` of a one-robot bag-shaking Q(lambda) state: reward and
    time Z(P1) in s of each trial (NaN: not run)."""
    done = np.asarray(state.lengths)[:, 0] >= 0
    rewards = np.where(done, np.asarray(state.returns)[:, 0], np.nan)
    times = np.where(done, np.asarray(state.episode_info["elapsed"])[:, 0], np.nan)
    return rewards, times


def trial_records(state: HumanRobotState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Host arrays ``[runs, trials]``: reward, time Z(P1) in s (NaN: not run), intervened."""
    rewards, times = episode_records(state.inner)
    return rewards, times, np.asarray(state.intervened) & np.isfinite(rewards)


def stage_table(state: HumanRobotState) -> list[dict]:
    """Per stage: reward and time Z(P1) (mean of run means, std over trials), Z(P2)."""
    rewards, times, intervened = trial_records(state)
    edges = np.concatenate([[0], np.cumsum(state.stages)])
    ranges = measure_ranges(state.inner.env_params)
    rows = []
    for name, lo, hi in zip(STAGES, edges[:-1], edges[1:]):
        if hi == lo:
            continue
        ran = np.isfinite(rewards[:, lo:hi])
        measures = (("reward", rewards[:, lo:hi]), ("time_s", times[:, lo:hi]),
                    ("intervention_rate", np.where(ran, intervened[:, lo:hi], np.nan)))
        rows.append({"stage": name, "trials": int(hi - lo)} | {
            f"{label}_{k}": v for label, x in measures
            for k, v in stage_stats(x, ranges[label]).items()})
    return rows


def measure_ranges(env_params) -> dict:
    """``{measure: (low, high)}``: where each trial measure's values lie, to cut t intervals
    to. Rewards are at least 0 while every reward per item is (a negative one makes them
    fall below), times at least 0, an intervention rate in [0, 1]."""
    reward_low = 0.0 if (np.asarray(env_params.reward_per_item) >= 0).all() else None
    return {"reward": (reward_low, None), "time_s": NONNEGATIVE, "intervention_rate": SHARE}


def stage_stats(x: np.ndarray, bounds=(None, None)) -> dict:
    """Over the runs that reached the stage (a stopped run may not have). The t interval
    over few runs can leave the measure's range (a rate's [0, 1]): it is cut to
    ``bounds`` (:func:`jaxmarl_lab.metrics.stats.describe`)."""
    reached = np.isfinite(x).any(axis=1)
    if not reached.any():
        return {"mean": None, "ci95_low": None, "ci95_high": None, "trial_std": None}
    d = describe(np.nanmean(x[reached], axis=1), bounds=bounds)
    return {"mean": d["mean"], "ci95_low": d["ci_low"], "ci95_high": d["ci_high"],
            "trial_std": float(np.nanstd(x, ddof=1)) if np.isfinite(x).sum() > 1 else None}


register_learner("human_robot_cq_lambda", HumanRobotOptions, HumanRobotCQLambda(),
                 "robot + simulated human advisor, CQ(lambda) with a success threshold (004)")
