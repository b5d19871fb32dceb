"""``jaxmarl-lab bench``: throughput, compile time apart from run time, peak memory.

Five kinds of entry, each printed as it finishes and kept in ``--json FILE``:

* **env** (:data:`ENV_CASES`, :func:`bench_env`): an env stepped with uniformly random
  actions at a batch of B parallel episodes, in its own fastest batched layout
  (:func:`jaxmarl_lab.experiments.bench_kernels.rollout`), beside a bare reference kernel
  of its core computation at the same B, their timed calls interleaved; ``ratio`` is env
  rate / bare rate, the median over rounds.
* **train** (:data:`TRAIN_CASES`, :func:`bench_training`): one chunk of training in the
  runner's cache-sized groups (or one vmapped call), beside the env alone stepped at
  B = runs x num_envs with random actions, interleaved; ``ratio`` is training env-steps/s over
  env-only env-steps/s, held to :data:`TRAIN_TARGETS` by learner family.
* **config** (:func:`bench_config`): compile time of every shipped ``configs/*.yaml``
  (init and chunk), held to :data:`COMPILE_TARGET_S`. :data:`TRAINED_CONFIGS` are also
  timed training (:func:`bench_config_training`, entries ``config NAME.yaml train``): a
  chunk of the file's own runs, envs and groups beside the env alone, a **train** row
  beside the config row, from the same build and compile.
* **eval** (:func:`bench_scalability_eval`): one scalability evaluation (paper 001,
  Fig. 6) of the shipped DQN model, 5 team sizes x 500 scenarios (``--quick``: 100), held
  to :data:`EVAL_TARGET_S`.
* **devices** (:func:`bench_devices_env`, :func:`bench_devices_training`, with more than
  one device): the same env or training call with its batch on one device and split over
  all of them, interleaved.

Figures are agent-steps/s (one robot's step; training: one robot's learning update) and
env-steps/s, the median of ``repeats`` timed rounds after a warm-up call (which comes after
the compile, timed apart), with the spread (min - max). A timed round repeats a call until
it has run ``min_seconds``, so short calls are not timer noise; calls of more than
:data:`LONG_CALL_S` get :data:`LONG_CALL_ROUNDS` rounds (the deep learners' chunks of
seconds each are not timer noise either, and five rounds of them only made the full run
longer). Peak RSS is per entry: the process's high-water mark is reset before the entry
where Linux allows it (``/proc/self/clear_refs``), so ``peak_rss_mb`` is the most the
process held during that entry (its baseline, jax and earlier compiled programs, included:
an upper bound of what the entry needs alone), with ``rss_before_mb`` beside it; elsewhere
it is the process's peak so far (``getrusage``).

``--scaling`` runs the curves of :func:`scaling_entries` instead: env throughput against B
and team size, and the deep learners' training against runs.
"""

from __future__ import annotations

import ctypes
import dataclasses
import gc
import json
import math
import platform
import resource
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import jax

from jaxmarl_lab.core.config import Resolved, check_out_dir, configs_root, load_config
from jaxmarl_lab.core.devices import place_runs, shard_along
from jaxmarl_lab.core.errors import ConfigError
from jaxmarl_lab.core.learner import CHUNK_DONATE, chunk_over_runs
from jaxmarl_lab.core.runner import group_size, init_states
from jaxmarl_lab.experiments import bench_kernels as K

#: the batch sizes of the env entries; ``--quick`` runs :data:`QUICK_BATCHES`
BATCHES = (1, 64, 1024, 4096, 16384)
QUICK_BATCHES = (4096,)
#: training throughput over env-only throughput, at least, by learner family
TRAIN_TARGETS = {"tabular": 0.3, "deep": 0.1}
#: seconds, at most, to compile (init and chunk) any shipped config
COMPILE_TARGET_S = 30.0
#: predator_flocking env step / bare flocking kernel at B = 4096, at least
FLOCKING_TARGET = 0.5
#: MB, at most, of peak RSS for B = 4096 predator_flocking
FLOCKING_RSS_TARGET_MB = 1024.0


# -- measuring ---------------------------------------------------------------------------


def reset_peak_rss() -> bool:
    """Reset the process's RSS high-water mark to its current RSS (Linux >= 4.0)."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def rss_mb(field: str = "VmHWM") -> float:
    """``VmHWM`` (peak) or ``VmRSS`` (now) of this process in MB; ``getrusage``'s peak where
    /proc is not there."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


@dataclasses.dataclass
class Job:
    """One thing to time: ``fn(*args)`` returns a tuple whose first ``len(args)`` items are
    the next args (anything after, such as metrics, is waited for and dropped). A call runs
    ``fn`` once on each args tuple of ``states`` (the runner's groups, one after another)
    and counts ``units``."""

    fn: Callable
    states: list
    units: float
    compiled: object = None  # set by the first time_interleaved that compiles it
    donate_argnums: tuple = ()  # a training chunk's: its state, as the runner's (CHUNK_DONATE)

    @classmethod
    def of(cls, fn_args, units: float) -> Job:
        fn, args = fn_args
        return cls(fn, [tuple(args)], units)


#: a call this long (the slowest warm-up of an entry's jobs, seconds) is timed in
#: :data:`LONG_CALL_ROUNDS` rounds when ``repeats`` asks for more
LONG_CALL_S = 1.0
LONG_CALL_ROUNDS = 3


def time_interleaved(jobs: list[Job], repeats: int, min_seconds: float = 0.0):
    """``(compile seconds, seconds per call of each timed round)`` for every job, their
    rounds interleaved (a, b, a, b, ...) so each round of every job sees the same machine
    load: ratios of one round's times are far steadier than ratios of separate runs on a
    shared machine. Per job: compile (timed), one warm-up call, then ``repeats`` rounds of
    as many calls as the warm-up says last ``min_seconds`` (at most
    :data:`LONG_CALL_ROUNDS` rounds when a warm-up took over :data:`LONG_CALL_S`). A job
    compiled before (an env-only comparator shared by entries) reports a compile time of 0."""
    compiled, compile_s, inner, warm_up = [], [], [], []
    for job in jobs:
        t0 = time.perf_counter()
        if job.compiled is None:
            job.compiled = jax.jit(job.fn, donate_argnums=job.donate_argnums).lower(
                *job.states[0]).compile()
            compile_s.append(time.perf_counter() - t0)
        else:
            compile_s.append(0.0)  # compiled by an earlier entry
        c = job.compiled
        compiled.append(c)
        t0 = time.perf_counter()
        job.states = _call(c, job.states)  # warm-up, which also sizes the rounds
        warm_up.append(time.perf_counter() - t0)
        inner.append(max(1, math.ceil(min_seconds / max(warm_up[-1], 1e-9))))
    if max(warm_up) > LONG_CALL_S:
        repeats = min(repeats, LONG_CALL_ROUNDS)
    times = [[] for _ in jobs]
    for _ in range(repeats):
        for k, (job, c) in enumerate(zip(jobs, compiled)):
            t0 = time.perf_counter()
            for _ in range(inner[k]):
                job.states = _call(c, job.states)
            times[k].append((time.perf_counter() - t0) / inner[k])
    return compile_s, times


def _call(compiled, states):
    outs = [compiled(*args) for args in states]  # dispatch every group, then wait
    jax.block_until_ready(outs)
    return [tuple(out[:len(args)]) for out, args in zip(outs, states)]


def rate_entry(name: str, units: float, unit: str, compile_s: float, times: list[float],
               **extra) -> dict:
    """One result row: median ``unit``/s over the timed rounds, with the min-max spread."""
    rates = sorted(units / t for t in times)
    return {"name": name, "compile_s": round(compile_s, 3),
            f"{unit}_per_s": round(statistics.median(rates)),
            f"{unit}_per_s_min": round(rates[0]), f"{unit}_per_s_max": round(rates[-1]),
            **extra}


def ratio_of(num_times: list[float], den_times: list[float]) -> float:
    """Median over rounds of rate(num) / rate(den) (= time(den) / time(num): both jobs count
    the same units per call)."""
    return round(statistics.median(d / n for n, d in zip(num_times, den_times)), 3)


def steps_for(batch: int) -> int:
    """Scan length of one env call: about 64 k env-steps, 4 to 1000 steps."""
    return max(4, min(1000, (1 << 16) // batch))


# -- env entries -------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class EnvCase:
    """An env entry: ``make`` options (with ``id``), its bare kernel ``(batch, steps) ->
    (fn, args)``, the robots counted (default: all of the env's agents) and its batches."""

    env: dict
    kernel: Callable
    agents_in_use: int | None = None
    batches: tuple = BATCHES
    quick_batches: tuple = QUICK_BATCHES


#: name -> case; one entry per env configuration (``--only`` matches these names)
ENV_CASES = {
    "gridworld, 2 robots": EnvCase(
        {"id": "gridworld", "num_agents": 2},
        lambda b, s: K.gridworld_bare_kernel(2, b, s)),
    "predator_flocking, 15 robots": EnvCase(
        {"id": "predator_flocking"}, lambda b, s: K.flocking_bare_kernel(15, b, s)),
    "transport, 4 robots, 2 cylinders": EnvCase(
        {"id": "transport", "num_agents": 4, "max_agents": 4, "num_cylinders": 2},
        lambda b, s: K.transport_bare_kernel(4, 2, b, s), quick_batches=(1024,)),
    "transport, 4 robots in 10 slots, 2 cylinders": EnvCase(
        {"id": "transport", "num_agents": 4, "max_agents": 10, "num_cylinders": 2},
        lambda b, s: K.transport_bare_kernel(4, 2, b, s), agents_in_use=4,
        batches=(4096,), quick_batches=()),
    "transport, 10 robots, 2 cylinders": EnvCase(
        {"id": "transport", "num_agents": 10, "max_agents": 10, "num_cylinders": 2},
        lambda b, s: K.transport_bare_kernel(10, 2, b, s), quick_batches=()),
}


def make_env(options: dict):
    from jaxmarl_lab.core.registry import make

    options = dict(options)
    return make(options.pop("id"), **options)


def bench_env(name: str, batch: int, repeats: int, min_seconds: float = 0.0,
              steps: int | None = None, case: EnvCase | None = None) -> dict:
    """The env of ``ENV_CASES[name]`` (or ``case``) at ``batch`` beside its bare kernel,
    interleaved."""
    case = case or ENV_CASES[name]
    env, params = make_env(case.env)
    n = case.agents_in_use or env.num_agents
    steps = steps or steps_for(batch)
    units = batch * steps * n
    before = _start_entry()
    (c_env, c_bare), (t_env, t_bare) = time_interleaved(
        [Job.of(K.rollout(env, params, batch, steps), units),
         Job.of(case.kernel(batch, steps), units)], repeats, min_seconds)
    row = rate_entry(f"{name}, B={batch}", units, "agent_steps", c_env, t_env, kind="env",
                     case=name, batch=batch, steps=steps, agents=n)
    row["env_steps_per_s"] = round(row["agent_steps_per_s"] / n)
    bare = rate_entry("bare", units, "agent_steps", c_bare, t_bare)
    row.update(bare_agent_steps_per_s=bare["agent_steps_per_s"],
               bare_compile_s=bare["compile_s"], ratio=ratio_of(t_env, t_bare))
    return _end_entry(row, before)


def _start_entry() -> float:
    """Free what earlier entries left (garbage, jit caches, the allocator's free pages),
    reset the RSS high-water mark; the RSS now."""
    gc.collect()
    jax.clear_caches()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass
    reset_peak_rss()
    return rss_mb("VmRSS")


def _end_entry(row: dict, rss_before: float) -> dict:
    row["peak_rss_mb"] = round(rss_mb(), 1)
    row["rss_before_mb"] = round(rss_before, 1)
    return row


# -- training entries --------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class TrainCase:
    """A training entry: the config's ``env`` and ``learner`` sections (long enough not to
    finish), how many runs, the scan steps of one chunk, and whether the runs go in the
    runner's cache-sized groups (else one vmapped call). ``quick``: in ``--quick`` too."""

    env: dict
    learner: dict
    runs: int = 1024
    steps: int = 500
    grouped: bool = True
    quick: bool = True
    scaling_only: bool = False


#: The deep learners' entries: the thesis's task, networks, batch and one episode per run
#: (num_envs 1), at 1, 8 and 64 runs; a buffer of 1e5 transitions (the ring's insert does
#: not copy the buffer; 1e6 x 64 runs would need 16 GB). The warm-up call fills the buffer
#: past its 100-transition start (25 steps), so every timed step learns. DDPG and TD3 steps
#: cost about 10x DQN's, so their chunks are shorter (a chunk still takes over a second), and
#: they have no 64-run entry (45-50 s each, at 0.001-0.002 no news beside 8 runs' 0.002-0.004).
#: The full run times each at 1 run; the 8- and 64-run points (about 200 s together, each
#: a compile of 10-15 s) are the runs curve of ``--scaling`` (``scaling_only``), which keeps
#: the full run within its 15 minutes.
DEEP_BENCH_BUFFER = 100_000

#: name -> case of the deep learners' entries (a part of :data:`TRAIN_CASES`), the points
#: of the scaling run's curve against runs
DEEP_TRAIN_CASES = {
    f"transport {algo}, {runs} run{'s' if runs > 1 else ''}": TrainCase(
        {"id": "transport", "num_agents": 4, "max_agents": 4, "num_cylinders": 0,
         "action_type": "discrete" if algo in ("dqn", "ddqn") else "continuous"},
        {"id": algo, "buffer_size": DEEP_BENCH_BUFFER, "learning_starts": 100},
        runs=runs, steps=steps, grouped=False, quick=(algo, runs) == ("dqn", 1),
        scaling_only=runs > 1)
    for algo in ("dqn", "ddqn", "ddpg", "td3")
    for runs, steps in (((1, 200), (8, 100)) if algo in ("ddpg", "td3")
                        else ((1, 400), (8, 200), (64, 100)))}

#: name -> case: one entry per learner and env it is shipped with (every registered learner
#: has one, tests/test_bench.py checks); a new learner family adds its entries here
TRAIN_CASES = {
    "gridworld q_lambda": TrainCase(
        {"id": "gridworld", "num_agents": 1, "max_steps": 5000},
        {"id": "q_lambda", "n_episodes": 10_000}, quick=False),
    "gridworld cq_lambda": TrainCase(
        {"id": "gridworld", "num_agents": 2, "max_steps": 5000},
        {"id": "cq_lambda", "n_episodes": 10_000}),
    "gridworld cq_lambda, 1 run": TrainCase(
        {"id": "gridworld", "num_agents": 2, "max_steps": 5000},
        {"id": "cq_lambda", "n_episodes": 10_000}, runs=1, steps=2000, grouped=False,
        quick=False),
    "gridworld cq_lambda, 64 runs": TrainCase(
        {"id": "gridworld", "num_agents": 2, "max_steps": 5000},
        {"id": "cq_lambda", "n_episodes": 10_000}, runs=64, steps=2000, grouped=False,
        quick=False),
    "gridworld cq_lambda, 1024 runs in one call": TrainCase(
        {"id": "gridworld", "num_agents": 2, "max_steps": 5000},
        {"id": "cq_lambda", "n_episodes": 10_000}, grouped=False, quick=False),
    "bag_shaking q_lambda": TrainCase(
        {"id": "bag_shaking"},
        {"id": "q_lambda", "n_episodes": 10_000, "alpha0": 0.05, "gamma": 0.9,
         "learning_rate": "constant", "exploration": "epsilon_greedy", "epsilon": 0.1},
        quick=False),
    "bag_shaking human_robot_cq_lambda": TrainCase(
        {"id": "bag_shaking"}, {"id": "human_robot_cq_lambda", "collaboration_trials": 10_000}),
    "matrix_game (climbing) iq": TrainCase(
        {"id": "matrix_game", "game": "climbing"}, {"id": "iq", "n_episodes": 1_000_000}),
    "matrix_game (climbing) jaq": TrainCase(
        {"id": "matrix_game", "game": "climbing"}, {"id": "jaq", "n_episodes": 1_000_000},
        quick=False),
    "matrix_game (climbing) ivq": TrainCase(
        {"id": "matrix_game", "game": "climbing"}, {"id": "ivq", "n_episodes": 1_000_000},
        quick=False),
    "coordination_grid ivq": TrainCase(
        {"id": "coordination_grid", "k": -10.0, "max_steps": 20},
        {"id": "ivq", "state": "joint", "n_episodes": 1_000_000}, quick=False),
    "coordination_grid sarsa_lambda": TrainCase(
        {"id": "coordination_grid", "k": -10.0, "max_steps": 20},
        {"id": "sarsa_lambda", "n_episodes": 1_000_000}),
    "predator_flocking independent_q": TrainCase(
        {"id": "predator_flocking"},
        {"id": "independent_q", "n_episodes": 1000, "record_episode": 0}, steps=100,
        quick=False),
    "predator_flocking cooperative_q": TrainCase(
        {"id": "predator_flocking"},
        {"id": "cooperative_q", "n_episodes": 1000, "record_episode": 0}, steps=100),
    **DEEP_TRAIN_CASES,
}


def learner_family(learner) -> str:
    """The subpackage of ``jaxmarl_lab.learners`` a learner lives in (tabular, deep)."""
    parts = type(learner).__module__.split(".")
    return parts[2] if parts[:2] == ["jaxmarl_lab", "learners"] and len(parts) > 2 else "other"


def case_config(case: TrainCase) -> Resolved:
    return Resolved({"experiment": "bench", "env": case.env,
                     "learner": {**case.learner, "steps_per_chunk": case.steps},
                     "run": {"num_runs": case.runs, "progress": False}})


def train_groups(cfg: Resolved, grouped: bool = True, shard: bool = True):
    """The runs of ``cfg`` as the runner packs them: cache-sized groups (or one), each split
    over the devices (``shard``) or left on the default device."""
    state = init_states(cfg)
    runs = cfg.run.num_runs
    size = group_size(cfg, state) if grouped else runs
    put = place_runs if shard else (lambda tree: tree)
    return [(put(jax.tree.map(lambda x, k=k: x[k:k + size], state)),)
            for k in range(0, runs, size)], size


#: env-only comparators by (env section, batch, steps, split), shared by training entries
_ENV_ONLY: dict = {}


def env_only_job(env, params, key, batch: int, steps: int, split: bool) -> Job:
    """The env alone at ``batch`` (its own layout, random actions), its batch split over the
    devices like the training groups it is compared with (``split``); built and compiled
    once per ``key``."""
    cache_key = (key, batch, steps, split)
    if cache_key not in _ENV_ONLY:
        fn, args = K.rollout(env, params, batch, steps)
        if split:
            args = shard_along(args, batch, -1 if getattr(env, "batch_last", False) else 0)
        _ENV_ONLY[cache_key] = Job(fn, [args], batch * steps * env.num_agents)
    return _ENV_ONLY[cache_key]


def bench_training(name: str, repeats: int, min_seconds: float = 0.0,
                   runs: int | None = None, steps: int | None = None,
                   case: TrainCase | None = None) -> dict:
    """Training throughput of ``TRAIN_CASES[name]`` (or ``case``; with ``runs`` and
    ``steps`` in place of the case's, where given) beside its env alone at B = the episodes
    a chunk steps side by side: runs x ``learner.num_envs`` (1 for a learner without)."""
    case = case or TRAIN_CASES[name]
    case = dataclasses.replace(case, runs=runs or case.runs, steps=steps or case.steps)
    before = _start_entry()
    row = _time_training(case_config(case), case.grouped, repeats, min_seconds)
    row.update(name=f"{name} train, {row.pop('what')}", case=name)
    return _end_entry(row, before)


def bench_config_training(path: Path, repeats: int, min_seconds: float = 0.0) -> list[dict]:
    """Training throughput of a config file: its runs, envs and chunk (with whatever the
    chunk does besides learning, such as greedy model selection) in the runner's groups,
    beside its env alone; and, from the same states and compile, its **config** row (as
    :func:`bench_config`'s, whose work it would repeat). Not timed: the runner's host work
    between chunks (metrics line, finite check, checkpoints)."""
    before = _start_entry()
    row = _time_training(load_config(path, ["run.progress=false"]), True, repeats, min_seconds)
    row.update(name=f"{path.name} train, {row.pop('what')}", case=path.name)
    _end_entry(row, before)
    compiled = _config_row(path, row.pop("init_s"), row["compile_s"], row["group_size"])
    compiled.update(peak_rss_mb=row["peak_rss_mb"], rss_before_mb=row["rss_before_mb"])
    return [compiled, row]


def _time_training(cfg: Resolved, grouped: bool, repeats: int, min_seconds: float) -> dict:
    """One chunk of ``cfg``'s runs (in the runner's groups, or one call) and its env alone
    at B = runs x num_envs, interleaved: the row of a training entry, less its name."""
    learner = cfg.learner_spec.learner
    env, params = cfg.build_env()
    n, runs = env.num_agents, cfg.run.num_runs
    envs = int(getattr(cfg.learner_options, "num_envs", 1))
    steps = cfg.learner_options.steps_per_chunk
    t0 = time.perf_counter()
    groups, size = train_groups(cfg, grouped)
    jax.block_until_ready(groups)
    init_s = time.perf_counter() - t0
    units = runs * envs * steps * n
    split = len(jax.local_devices()) > 1 and size % len(jax.local_devices()) == 0
    env_only = env_only_job(env, params, json.dumps(cfg.data["env"], sort_keys=True),
                            runs * envs, steps, split)
    (c_train, c_env), (t_train, t_env) = time_interleaved(
        [Job(chunk_over_runs(learner), groups, units, donate_argnums=CHUNK_DONATE), env_only],
        repeats, min_seconds)
    how = f"in groups of {size}" if grouped else "one call"
    family = learner_family(learner)
    each = f" x {envs} envs" if envs > 1 else ""
    row = rate_entry("", units, "updates", c_train, t_train, kind="train", runs=runs,
                     envs=envs, group_size=size, agents=n, family=family)
    row["what"] = f"{runs} runs{each} x {n} ({how})"
    row["init_s"] = round(init_s, 3)
    row["env_steps_per_s"] = round(row["updates_per_s"] / n)
    env_row = rate_entry("env", units, "agent_steps", c_env, t_env)
    row.update(env_only_env_steps_per_s=round(env_row["agent_steps_per_s"] / n),
               env_only_compile_s=env_row["compile_s"], ratio=ratio_of(t_train, t_env))
    if family in TRAIN_TARGETS:
        row["target"] = TRAIN_TARGETS[family]
        row["holds"] = row["ratio"] >= row["target"]
    return row


# -- configs -----------------------------------------------------------------------------

#: shipped configs whose training is timed as ``jaxmarl-lab train`` runs them: the deep
#: learners', which step 8 episodes side by side into one buffer (``num_envs: 8``, one
#: learning step per 8 env steps) where the thesis, and the deep TRAIN_CASES, step one
TRAINED_CONFIGS = ("transport_dqn.yaml", "transport_ddqn.yaml", "transport_ddpg.yaml",
                   "transport_td3.yaml")


def shipped_configs() -> list[Path]:
    """``configs/*.yaml`` of the checkout this package runs from, else of the cwd."""
    root = configs_root()
    return sorted(root.glob("*.yaml")) if root is not None else []


def bench_config(path: Path) -> dict:
    """Seconds to build every run's state (``init``, compile included) and to compile one
    chunk of its first group, as ``jaxmarl-lab train`` does."""
    before = _start_entry()
    cfg = load_config(path, ["run.progress=false"])
    t0 = time.perf_counter()
    groups, size = train_groups(cfg)
    jax.block_until_ready(groups)
    init_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.jit(chunk_over_runs(cfg.learner_spec.learner),
            donate_argnums=CHUNK_DONATE).lower(*groups[0]).compile()
    return _end_entry(_config_row(path, init_s, time.perf_counter() - t0, size), before)


def _config_row(path: Path, init_s: float, compile_s: float, group: int) -> dict:
    row = {"name": f"config {path.name}: compile", "kind": "config", "case": path.name,
           "init_s": round(init_s, 3), "compile_s": round(compile_s, 3),
           "total_s": round(init_s + compile_s, 3), "group_size": group,
           "target": COMPILE_TARGET_S}
    row["holds"] = row["total_s"] < COMPILE_TARGET_S
    return row


# -- the scalability evaluation -------------------------------------------------------------

#: seconds, at most, for one scalability evaluation of a trained model (issue 6)
EVAL_TARGET_S = 60.0
#: the greedy DQN model of docs/deep_learners.md (4 robots, 0.1 s, 99.2% over 500 episodes)
REFERENCE_MODEL = Path(__file__).resolve().parents[1] / "data" / "transport_dqn_4robots.msgpack"


def reference_dqn():
    """The DQN state whose best model is :data:`REFERENCE_MODEL` (its training config's
    network and env), for benchmarks and tests of evaluation."""
    import flax.serialization

    cfg = Resolved({"experiment": "reference_dqn",
                    "env": {"id": "transport", "num_agents": 4, "max_agents": 4},
                    "learner": {"id": "dqn", "buffer_size": 1000},
                    "run": {"num_runs": 1, "progress": False}})
    state = jax.tree.map(lambda x: x[0], init_states(cfg))
    best = flax.serialization.from_bytes(state.best_params, REFERENCE_MODEL.read_bytes())
    return cfg, state.replace(best_params=best)


def bench_scalability_eval(scenarios: int = 500, max_steps: int = 4500) -> dict:
    """One scalability evaluation (Fig. 6) of :data:`REFERENCE_MODEL`: 2, 4, 6, 8, 10
    robots x ``scenarios`` scenarios, up to ``max_steps`` steps each, timed once, its
    compile apart (one call is long enough not to need repeats)."""
    from jaxmarl_lab.experiments import transport_studies as S

    before = _start_entry()
    cfg, state = reference_dqn()
    study = S.StudyConfig(learners={"DQN": "-"}, scenarios=scenarios, test_max_steps=max_steps)
    teams = list(TRANSPORT_TEAMS)
    env, table = S.test_env(cfg.data, study, [S._setting(n) for n in teams])
    states = jax.tree.map(lambda x: x[None], state)
    learner = cfg.learner_spec.learner
    per_model = [list(range(len(teams)))]
    timings = {}
    out = S.evaluate_models(learner, states, env, table, per_model, scenarios,
                            study.test_seed, study.lanes, timings)[0]
    compile_s, total = timings["compile_s"], timings["run_s"]
    steps = sum(int(s.sum()) for _, s in out.values())
    row = {"name": f"transport scalability evaluation: DQN, {len(teams)} teams x {scenarios} "
                   f"scenarios, <= {max_steps} steps", "kind": "eval", "case": "scalability",
           "compile_s": round(compile_s, 3), "total_s": round(total, 2),
           "env_steps_per_s": round(steps / total), "env_steps": steps,
           "success": {n: round(float(s.mean()), 3) for n, (s, _) in zip(teams, out.values())},
           "target": EVAL_TARGET_S}
    if scenarios == 500:  # the case; --quick's smaller one is not held to it
        row["holds"] = total < EVAL_TARGET_S
    return _end_entry(row, before)


# -- devices -----------------------------------------------------------------------------

#: one env entry per env for the devices section (the three transport cases split alike:
#: 0.61-0.67x in docs/benchmarks.md, so one of them stands for all)
DEVICE_ENV_CASES = ("gridworld, 2 robots", "predator_flocking, 15 robots",
                    "transport, 4 robots, 2 cylinders")


def bench_devices_env(name: str, batch: int, repeats: int, min_seconds: float = 0.0) -> dict:
    """The env of ``ENV_CASES[name]`` at ``batch`` with its batch on one device and split
    over all devices (the env axis), interleaved: ``ratio`` = split rate / one-device rate."""
    case = ENV_CASES[name]
    env, params = make_env(case.env)
    n = case.agents_in_use or env.num_agents
    steps = steps_for(batch)
    units = batch * steps * n
    fn, args = K.rollout(env, params, batch, steps)
    axis = -1 if getattr(env, "batch_last", False) else 0
    split = shard_along(args, batch, axis)
    before = _start_entry()
    (c_one, c_all), (t_one, t_all) = time_interleaved(
        [Job(fn, [args], units), Job(fn, [split], units)], repeats, min_seconds)
    row = rate_entry(f"devices: {name}, B={batch}, split over {len(jax.local_devices())}",
                     units, "agent_steps", c_all, t_all, kind="devices", case=name,
                     batch=batch)
    one = rate_entry("one", units, "agent_steps", c_one, t_one)
    row.update(one_device_agent_steps_per_s=one["agent_steps_per_s"],
               ratio=ratio_of(t_all, t_one))
    return _end_entry(row, before)


def bench_devices_training(name: str, repeats: int, min_seconds: float = 0.0) -> dict:
    """``TRAIN_CASES[name]`` with each group on one device and split over all of them."""
    case = TRAIN_CASES[name]
    before = _start_entry()
    cfg = case_config(case)
    learner = cfg.learner_spec.learner
    n = cfg.build_env()[0].num_agents
    one, size = train_groups(cfg, case.grouped, shard=False)
    split, _ = train_groups(cfg, case.grouped, shard=True)
    units = case.runs * case.steps * n
    chunk = chunk_over_runs(learner)
    (c_one, c_all), (t_one, t_all) = time_interleaved(
        [Job(chunk, one, units, donate_argnums=CHUNK_DONATE),
         Job(chunk, split, units, donate_argnums=CHUNK_DONATE)], repeats, min_seconds)
    row = rate_entry(f"devices: {name} train, groups of {size} split over "
                     f"{len(jax.local_devices())}", units, "updates", c_all, t_all,
                     kind="devices", case=name, runs=case.runs)
    row.update(one_device_updates_per_s=rate_entry("one", units, "updates", c_one,
                                                   t_one)["updates_per_s"],
               ratio=ratio_of(t_all, t_one))
    return _end_entry(row, before)


# -- scaling -----------------------------------------------------------------------------

#: team sizes of the scaling curves (predator_flocking needs at least 2 prey)
FLOCK_TEAMS = (2, 5, 15, 50, 100)
TRANSPORT_TEAMS = (2, 4, 6, 8, 10)
#: the batch of the team-size curves
SCALING_BATCH = 256
#: the neighbour-limited flocking kernel's team sizes (up to the env's 200 robots) and
#: neighbours: 6, the first shell of an alpha-lattice (r_a = 1.2 d)
NEIGHBOUR_TEAMS = (15, 50, 100, 200)
NEIGHBOUR_LIMIT = 6


def team_case(env_id: str, n: int) -> EnvCase:
    if env_id == "predator_flocking":
        return EnvCase({"id": "predator_flocking", "max_agents": n},
                       lambda b, s: K.flocking_bare_kernel(n, b, s))
    return EnvCase({"id": "transport", "num_agents": n, "max_agents": n, "num_cylinders": 2},
                   lambda b, s: K.transport_bare_kernel(n, 2, b, s))


def bench_neighbour_limit(n: int, repeats: int, min_seconds: float, steps: int) -> dict:
    """The flocking bare kernel with each robot's :data:`NEIGHBOUR_LIMIT` nearest
    neighbours (``bench_kernels.nearest_flocking_step``) beside the all-pairs one at B =
    :data:`SCALING_BATCH`, interleaved: ratio > 1 where the limit pays."""
    units = SCALING_BATCH * steps * n
    before = _start_entry()
    (c_near, c_all), (t_near, t_all) = time_interleaved(
        [Job.of(K.flocking_bare_kernel(n, SCALING_BATCH, steps, NEIGHBOUR_LIMIT), units),
         Job.of(K.flocking_bare_kernel(n, SCALING_BATCH, steps), units)], repeats, min_seconds)
    case = f"predator_flocking kernel, {NEIGHBOUR_LIMIT} nearest"
    row = rate_entry(f"{case}, {n} robots", units, "agent_steps", c_near, t_near,
                     kind="kernel", case=case, batch=SCALING_BATCH, steps=steps, agents=n,
                     curve="neighbours")
    every = rate_entry("all pairs", units, "agent_steps", c_all, t_all)
    row.update(bare_agent_steps_per_s=every["agent_steps_per_s"],
               bare_compile_s=every["compile_s"], ratio=ratio_of(t_near, t_all))
    return _end_entry(row, before)


def scaling_entries(quick: bool) -> list[tuple[str, Callable]]:
    """Throughput against B (predator_flocking, 15 robots, and gridworld) and against team
    size at B = :data:`SCALING_BATCH`, each beside its bare kernel, about 2**20 agent-steps a
    call (``--quick``: 2**18, and fewer points); the neighbour-limited flocking kernel
    beside the all-pairs one against team size (:func:`bench_neighbour_limit`); and the deep
    learners' training against runs (:data:`DEEP_TRAIN_CASES`, each beside its env alone;
    ``--quick``: DQN's)."""
    repeats, min_s = (3, 0.05) if quick else (5, 0.2)
    budget = 1 << (18 if quick else 20)
    out = []
    for name in ("predator_flocking, 15 robots", "gridworld, 2 robots"):
        n = 15 if name.startswith("predator") else 2
        for b in (BATCHES[::2] if quick else BATCHES):
            steps = max(4, min(1000, budget // (b * n)))
            out.append((f"scaling B: {name}, B={b}", lambda nm=name, b=b, s=steps: dict(
                bench_env(nm, b, repeats, min_s, s), curve="batch")))
    for env_id, teams in (("predator_flocking", FLOCK_TEAMS), ("transport", TRANSPORT_TEAMS)):
        for n in (teams[::2] if quick else teams):
            steps = max(4, min(1000, budget // (SCALING_BATCH * n)))
            out.append((f"scaling n: {env_id}, {n} robots", lambda e=env_id, n=n, s=steps: dict(
                bench_env(f"{e}, {n} robots", SCALING_BATCH, repeats, min_s, s,
                          team_case(e, n)), curve="team", env=e)))
    for n in (NEIGHBOUR_TEAMS[::2] if quick else NEIGHBOUR_TEAMS):
        steps = max(4, min(1000, budget // (SCALING_BATCH * n)))
        out.append((f"scaling neighbours: predator_flocking kernel, {n} robots",
                    lambda n=n, s=steps: bench_neighbour_limit(n, repeats, min_s, s)))
    for name, case in DEEP_TRAIN_CASES.items():
        if not quick or case.learner["id"] == "dqn":
            out.append((f"scaling runs: {name}", lambda nm=name: dict(
                bench_training(nm, repeats, min_s), curve="runs",
                learner=DEEP_TRAIN_CASES[nm].learner["id"])))
    return out


def plot_scaling(results: list[dict], path: Path) -> None:
    """Agent-steps/s against B and against team size, env and bare kernel, to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trained = [r for r in results if r.get("curve") == "runs"]
    fig, axes = plt.subplots(1, 3 if trained else 2, figsize=(16 if trained else 11, 4.2))
    ax_b, ax_n = axes[:2]
    for case in dict.fromkeys(r["case"] for r in results if r.get("curve") == "batch"):
        rows = [r for r in results if r.get("curve") == "batch" and r["case"] == case]
        x = [r["batch"] for r in rows]
        (line,) = ax_b.plot(x, [r["agent_steps_per_s"] for r in rows], "o-", label=case)
        ax_b.plot(x, [r["bare_agent_steps_per_s"] for r in rows], "--",
                  color=line.get_color(), label=f"{case}: bare kernel")
    ax_b.set(xscale="log", yscale="log", xlabel="batch B (parallel episodes)",
             ylabel="agent-steps/s", title="throughput against batch")
    for env_id in ("predator_flocking", "transport"):
        rows = [r for r in results if r.get("curve") == "team" and r["env"] == env_id]
        if not rows:
            continue
        x = [r["agents"] for r in rows]
        (line,) = ax_n.plot(x, [r["agent_steps_per_s"] for r in rows], "o-", label=env_id)
        ax_n.plot(x, [r["bare_agent_steps_per_s"] for r in rows], "--",
                  color=line.get_color(), label=f"{env_id}: bare kernel")
    limited = [r for r in results if r.get("curve") == "neighbours"]
    if limited:
        x = [r["agents"] for r in limited]
        (line,) = ax_n.plot(x, [r["agent_steps_per_s"] for r in limited], "s:",
                            label=f"flocking kernel, {NEIGHBOUR_LIMIT} nearest")
        ax_n.plot(x, [r["bare_agent_steps_per_s"] for r in limited], "x:",
                  color=line.get_color(), label="flocking kernel, all pairs")
    ax_n.set(xscale="log", yscale="log", xlabel="robots per team",
             ylabel="agent-steps/s", title=f"throughput against team size (B={SCALING_BATCH})")
    if trained:
        ax_r = axes[2]
        for learner in dict.fromkeys(r["learner"] for r in trained):
            rows = [r for r in trained if r["learner"] == learner]
            x = [r["runs"] for r in rows]
            (line,) = ax_r.plot(x, [r["updates_per_s"] for r in rows], "o-", label=learner)
            ax_r.plot(x, [r["env_only_env_steps_per_s"] * r["agents"] for r in rows], "--",
                      color=line.get_color(), label=f"{learner}: env alone")
        ax_r.set(xscale="log", yscale="log", xlabel="runs (one episode each)",
                 ylabel="updates/s (env alone: agent-steps/s)",
                 title="deep training against runs (transport, 4 robots)")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def scaling_markdown(results: list[dict]) -> str:
    """The scaling numbers as markdown tables (for docs/benchmarks.md): the env curves, the
    neighbour-limited flocking kernel, then the deep learners' training against runs."""
    lines = ["| curve | entry | B | robots | agent-steps/s | spread | bare kernel | env / bare |",
             "|---|---|---|---|---|---|---|---|"]
    for r in results:
        if r["curve"] in ("batch", "team"):
            lines.append(f"| {r['curve']} | {r['case']} | {r['batch']} | {r['agents']} | "
                         f"{r['agent_steps_per_s']:,} | {r['agent_steps_per_s_min']:,} - "
                         f"{r['agent_steps_per_s_max']:,} | {r['bare_agent_steps_per_s']:,} | "
                         f"{r['ratio']:.2f} |")
    limited = [r for r in results if r["curve"] == "neighbours"]
    if limited:
        lines += ["", f"| robots | B | {NEIGHBOUR_LIMIT} nearest: agent-steps/s | spread | "
                      "all pairs | nearest / all pairs |", "|---|---|---|---|---|---|"]
        lines += [f"| {r['agents']} | {r['batch']} | {r['agent_steps_per_s']:,} | "
                  f"{r['agent_steps_per_s_min']:,} - {r['agent_steps_per_s_max']:,} | "
                  f"{r['bare_agent_steps_per_s']:,} | {r['ratio']:.2f} |" for r in limited]
    trained = [r for r in results if r["curve"] == "runs"]
    if trained:
        lines += ["", "| learner | runs | updates/s | spread | env-only env-steps/s | "
                      "training / env-only |", "|---|---|---|---|---|---|"]
        lines += [f"| {r['learner']} | {r['runs']} | {r['updates_per_s']:,} | "
                  f"{r['updates_per_s_min']:,} - {r['updates_per_s_max']:,} | "
                  f"{r['env_only_env_steps_per_s']:,} | {r['ratio']:.3f} |" for r in trained]
    return "\n".join(lines)


# -- the command -------------------------------------------------------------------------


def entries(quick: bool) -> list[tuple[str, Callable]]:
    """``(name, thunk)`` of every entry of a run, in order."""
    # the full run: 4 timed rounds an entry, the 3 and one to spare (with 5 it took
    # 920 s on a quiet machine; docs/benchmarks.md has both runs)
    repeats, min_s = (3, 0.1) if quick else (4, 0.25)
    out = []
    for name, case in ENV_CASES.items():
        for b in case.quick_batches if quick else case.batches:
            out.append((f"{name}, B={b}",
                        lambda n=name, b=b: bench_env(n, b, repeats, min_s)))
    for name, case in TRAIN_CASES.items():
        if case.quick if quick else not case.scaling_only:
            # --quick: a quarter of the runs, at most 100 steps a chunk
            runs, steps = ((max(1, case.runs // 4), min(case.steps, 100)) if quick
                           else (None, None))
            out.append((f"{name} train",
                        lambda n=name, r=runs, s=steps: bench_training(n, repeats, min_s, r,
                                                                       s)))
    out.append(("transport scalability evaluation",
                lambda: bench_scalability_eval(100 if quick else 500)))
    if not quick:
        # a trained config's compile is timed by its training entry, which builds and
        # compiles the same chunk
        out += [(f"config {p.name}", lambda p=p: bench_config(p)) for p in shipped_configs()
                if p.name not in TRAINED_CONFIGS]
        out += [(f"config {p.name} train", lambda p=p: bench_config_training(p, repeats, min_s))
                for p in shipped_configs() if p.name in TRAINED_CONFIGS]
    if len(jax.local_devices()) > 1 and not quick:
        out += [(f"devices: {name}, B=4096",
                 lambda n=name: bench_devices_env(n, 4096, repeats, min_s))
                for name in DEVICE_ENV_CASES]
        out += [(f"devices: {name} train",
                 lambda n=name: bench_devices_training(n, repeats, min_s))
                for name in ("gridworld cq_lambda", "predator_flocking cooperative_q",
                             "transport dqn, 8 runs")]
    return out


def _fmt_row(r: dict) -> str:
    if r["kind"] == "eval":
        held = (f" (target < {r['target']:.0f} s: {'holds' if r['holds'] else 'FAILS'})"
                if "holds" in r else "")
        return (f"{r['name']:72s} {r['total_s']:6.1f} s, {r['env_steps_per_s']:,} env-steps/s"
                f"{held}, compile {r['compile_s']:.1f} s, "
                f"success by team {r['success']}  peak RSS {r['peak_rss_mb']:.0f} MB"
                f"  ({r['wall_s']:.0f} s)")
    if r["kind"] == "config":
        return (f"{r['name']:72s} init {r['init_s']:6.2f} s  chunk {r['compile_s']:6.2f} s  "
                f"total {r['total_s']:6.2f} s (target < {r['target']:.0f} s: "
                f"{'holds' if r['holds'] else 'FAILS'})  peak RSS {r['peak_rss_mb']:.0f} MB"
                f"  ({r['wall_s']:.0f} s)")
    unit = "updates" if "updates_per_s" in r else "agent_steps"
    label = unit.replace("_", "-")
    extra = f"  ratio {r['ratio']:.2f}" if "ratio" in r else ""
    if "holds" in r:
        extra += f" (target >= {r['target']}: {'holds' if r['holds'] else 'FAILS'})"
    return (f"{r['name']:72s} {r[unit + '_per_s']:>12,} {label}/s "
            f"[{r[unit + '_per_s_min']:,} - {r[unit + '_per_s_max']:,}]  "
            f"compile {r['compile_s']:.2f} s{extra}  peak RSS {r['peak_rss_mb']:.0f} MB"
            f"  ({r['wall_s']:.0f} s)")


def targets(results: list[dict]) -> list[dict]:
    """The issue's targets, each with the numbers that decide it (from this run)."""
    out = []
    flock = [r for r in results if r["kind"] == "env" and r["batch"] == 4096
             and r["case"].startswith("predator_flocking")]
    for r in flock:
        out.append({"target": f"predator_flocking env / bare kernel at B=4096 >= "
                              f"{FLOCKING_TARGET}", "value": r["ratio"],
                    "holds": r["ratio"] >= FLOCKING_TARGET})
        out.append({"target": f"predator_flocking B=4096 peak RSS < "
                              f"{FLOCKING_RSS_TARGET_MB:.0f} MB", "value": r["peak_rss_mb"],
                    "holds": r["peak_rss_mb"] < FLOCKING_RSS_TARGET_MB})
    for r in results:
        if r["kind"] == "eval" and "holds" in r:
            out.append({"target": f"one scalability evaluation < {r['target']:.0f} s",
                        "value": r["total_s"], "holds": r["holds"]})
        if r["kind"] in ("train", "config") and "holds" in r:
            what = (f"{r['case']}: training / env-only >= {r['target']}" if r["kind"] == "train"
                    else f"{r['case']}: compile < {r['target']:.0f} s")
            out.append({"target": what,
                        "value": r["ratio"] if r["kind"] == "train" else r["total_s"],
                        "holds": r["holds"]})
    return out


def _check_output_file(option: str, path: str | None) -> None:
    """A ConfigError now for an output file that could not be written at the end: a
    directory, or a path whose parent cannot be a directory (a missing one is made when the
    file is written)."""
    if path is None:
        return
    if Path(path).is_dir():
        raise ConfigError(f"{option} = {path!r} is not allowed: it is a directory; give a "
                          "file name")
    try:
        check_out_dir(option, Path(path).parent)
    except ConfigError:
        raise ConfigError(f"{option} = {path!r} is not allowed: its directory cannot be made "
                          "(a file is in the way)") from None


def run_bench(quick: bool = False, json_path: str | None = None,
              only: str | None = None, scaling: str | None = None) -> list[dict]:
    """Every entry (or those whose name contains ``only``), printed as it finishes; with
    ``scaling`` (a PNG path) the scaling curves instead, plotted there. jax's persistent
    compilation cache is turned off for the bench, which times compiles."""
    start = time.perf_counter()
    for option, path in (("--json", json_path), ("--scaling", scaling)):
        _check_output_file(option, path)  # before a run of many minutes, not after
    if jax.config.jax_compilation_cache_dir and jax.config.jax_enable_compilation_cache:
        print("note: jax's persistent compilation cache (JAX_COMPILATION_CACHE_DIR) is off "
              "for the bench: it times compiles", file=sys.stderr, flush=True)
        jax.config.update("jax_enable_compilation_cache", False)
    _ENV_ONLY.clear()
    listed = scaling_entries(quick) if scaling else entries(quick)
    todo = [e for e in listed if not only or only in e[0]]
    if not todo:
        names = "; ".join(name for name, _ in listed)
        raise ConfigError(f"--only {only!r} matches no entry{' of --quick' if quick else ''}; "
                          f"the entries are: {names}")
    results = []
    for _, thunk in todo:
        t0 = time.perf_counter()
        rows = thunk()
        rows = rows if isinstance(rows, list) else [rows]
        wall = round(time.perf_counter() - t0, 1)
        for r in rows:  # an entry's rows share its wall time
            r["wall_s"] = wall
            results.append(r)
            print(_fmt_row(r), flush=True)
    if scaling:
        plot_scaling(results, Path(scaling))
        print(scaling_markdown(results))
        print(f"plotted to {scaling}")
    checks = targets(results)
    for c in checks:
        print(f"target: {c['target']}: {c['value']} {'holds' if c['holds'] else 'FAILS'}")
    meta = {"devices": [str(d) for d in jax.devices()], "platform": jax.default_backend(),
            "jax": jax.__version__, "machine": platform.machine(),
            "processor": platform.processor(), "quick": quick,
            "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
            "wall_s": round(time.perf_counter() - start, 1)}
    print(f"devices: {len(meta['devices'])} x {meta['platform']}; wall {meta['wall_s']} s; "
          f"process peak RSS {meta['peak_rss_mb']} MB")
    if json_path:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        with open(json_path, "w") as f:
            json.dump({"meta": meta, "results": results, "targets": checks}, f, indent=2)
    return results
