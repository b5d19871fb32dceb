"""The collective-transport studies of paper 001, Sec. 4.2: scalability (Fig. 6), resilience
(Fig. 7), cylinder obstacles (Table 1) and the gate (Table 2).

A study file (``configs/studies/*.yaml``) names the learners (a training config each), what
to change in all of them (a preset), and the studies. Every model a study needs is a
training setting of the transport env: team size, failure fraction, cylinders, gate with its
curriculum. All of these are traced env params, so **all models of one learner train as
one vmapped program** (one ``runner.train`` over models x seeds runs, each run with its own
env params) in a run directory of its own under ``models/``; a model shared by two
studies (4 robots, no failures, no obstacles) is trained once.

Evaluation (:func:`evaluate_models`) runs every test setting of a model, with the same
``scenarios`` random scenarios in each (reset keys from ``test_seed``: common random numbers
across settings and models), through :func:`~jaxmarl_lab.core.rollout.run_episode_queue`:
**one compiled program per learner** covers all team sizes (the ``num_agents`` mask of a
``max_agents`` = 10 env), failure levels and obstacles of every model. Success is the team's:
the object reaches the goal within the time limit.

Where the thesis is silent (docs/transport_studies.md): the obstacle and gate models have 4
robots; the gate opening is twice the aggregate's diameter (1.88 m), the curriculum's floor;
failures in testing are drawn as in training (Sec. 4.2.2) with the tested maximum fraction;
a model trained with ``n`` robots acts with the same shared network for any team.

Several processes ($JAXMARL_DISTRIBUTED, as for ``train``): each trains its contiguous
share of every learner's models x seeds runs in ``models/<label>-<hash>/process<I>/`` and
tests those runs; the tested episodes are gathered, so every process holds them all, and
process 0 alone writes the tables, figures, ``timings.json`` and ``summary.json``. Runs never
interact, so the numbers are one process's.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from pathlib import Path
from typing import Annotated

import jax
import jax.numpy as jnp
import numpy as np
from pydantic import AfterValidator, Field

from jaxmarl_lab.core import checkpoint
from jaxmarl_lab.core.config import (Options, Resolved, Seed, _one_directory, apply_overrides,
                                     parse_overrides, read_yaml, validate_model)
from jaxmarl_lab.core.devices import (PROCESS_SETTINGS, process_allgather_json, process_share,
                                      sync_processes)
from jaxmarl_lab.core.errors import ConfigError
from jaxmarl_lab.core.rollout import run_episode_queue
from jaxmarl_lab.core.runner import init_states, read_summary, train
from jaxmarl_lab.envs import transport as T
from jaxmarl_lab.experiments.outputs import write_csv
from jaxmarl_lab.metrics.stats import wilson_interval

STUDIES = ("scalability", "resilience", "obstacles", "gate")

#: Table 1 of the thesis: (learner, training cylinders) -> {test cylinders: success %}
THESIS_TABLE1 = {
    ("DQN", 0): {2: 64.4, 4: 48.8}, ("DQN", 2): {2: 73.2, 4: 56.2},
    ("DDQN", 0): {2: 93.6, 4: 79.8}, ("DDQN", 2): {2: 90.4, 4: 81.2},
    ("DDPG", 0): {2: 90.2, 4: 83.2}, ("DDPG", 2): {2: 91.4, 4: 86.4},
    ("TD3", 0): {2: 92.4, 4: 84.0}, ("TD3", 2): {2: 91.0, 4: 82.0},
}
#: Table 2 of the thesis: learner -> success % with the gate
THESIS_TABLE2 = {"DQN": 72.4, "DDQN": 74.4, "DDPG": 77.0, "TD3": 76.4}


def _distinct(values: list) -> list:
    """A study's list names each setting once: a repeat would be tested twice and its
    episodes counted twice in a cell (a narrower interval from the same scenarios)."""
    repeated = next((v for i, v in enumerate(values) if v in values[:i]), None)
    if repeated is not None:
        raise ValueError(f"each value may appear once, and {repeated!r} is repeated")
    return values


Settings = Annotated[list[int], AfterValidator(_distinct)]
Fractions = Annotated[list[float], AfterValidator(_distinct)]


class Scalability(Options):
    train_robots: Settings = Field([4, 8], min_length=1, description="teams trained")
    test_robots: Settings = Field([2, 4, 6, 8, 10], min_length=1, description="teams tested")


class Resilience(Options):
    train_robots: Settings = Field([4, 8], min_length=1)
    train_failures: Fractions = Field([0.0, 0.5], min_length=1,
                                      description="maximum failure fractions in training")
    test_failures: Fractions = Field([0.0, 0.25, 0.5, 0.75], min_length=1)


class Obstacles(Options):
    robots: int = Field(4, ge=2)
    train_cylinders: Settings = Field([0, 2], min_length=1)
    test_cylinders: Settings = Field([2, 4], min_length=1)


class Gate(Options):
    robots: int = Field(4, ge=2)
    opening: float | None = Field(None, gt=0, description="m; default 2 x the aggregate's "
                                  "diameter (Sec. 3.2.2)")
    curriculum_shrink: float = Field(0.5, gt=0, description="m per stage")
    curriculum_every: int = Field(50, ge=1, description="training episodes per stage")


#: a learner's label in ``study.learners``: its models go to models/<label>-<hash>
StudyLabel = Annotated[str, AfterValidator(_one_directory("models"))]

#: ``study.experiment``: the outputs go to runs/<experiment> (without --out)
StudyName = Annotated[str, AfterValidator(_one_directory("runs"))]


class StudyConfig(Options):
    """A study file (see the module docstring)."""

    experiment: StudyName = Field("collective-transport", min_length=1)
    learners: dict[StudyLabel, str] = Field(min_length=1, description="label -> training "
                                            "config, relative to the study file")
    overrides: list[str] = Field([], description="key=value for every learner's config")
    learner_overrides: dict[str, list[str]] = Field({}, description="label -> key=value")
    seeds: int = Field(1, ge=1, description="models trained per setting")
    scenarios: int = Field(500, ge=1, description="test scenarios per setting")
    test_seed: Seed = Field(12345, description="seed of the test scenarios")
    max_agents: int = Field(10, ge=2, description="robot slots of the test env")
    test_max_steps: int | None = Field(None, ge=1, description="test time limit (default: "
                                       "the training config's)")
    lanes: int = Field(512, ge=1, description="episodes run side by side in evaluation")
    scalability: Scalability | None = Scalability()
    resilience: Resilience | None = Resilience()
    obstacles: Obstacles | None = Obstacles()
    gate: Gate | None = Gate()


def load_study(path: str | Path, overrides=()) -> tuple[StudyConfig, Path]:
    """The validated study file and the folder its config paths are relative to."""
    data = apply_overrides(read_yaml(path), parse_overrides(list(overrides)))
    study = validate_model(StudyConfig, data, "study")
    for label in study.learner_overrides:
        if label not in study.learners:
            raise ConfigError(f"study.learner_overrides has {label!r}, which is not a learner "
                              f"of study.learners ({', '.join(study.learners)})")
    return study, Path(path).resolve().parent


# -- models -------------------------------------------------------------------------------

def _setting(robots: int, failures: float = 0.0, cylinders: int = 0, gate: Gate | None = None,
             curriculum: bool = False) -> dict:
    """Env options of one training or test setting."""
    options = {"num_agents": robots, "failure_fraction": failures, "num_cylinders": cylinders,
               "gate": gate is not None, "curriculum": curriculum}
    if gate is not None:
        options["gate_opening"] = gate.opening
        options["curriculum_shrink"] = gate.curriculum_shrink
        options["curriculum_every"] = gate.curriculum_every
    return options


def _key(options: dict) -> str:
    return json.dumps(options, sort_keys=True)


def plan(study: StudyConfig, only: tuple[str, ...] = STUDIES) -> dict:
    """What to train and test: ``{"models": {key: train options}, "tests": [(study, model
    key, test options, labels)]}``, every model once however many studies use it."""
    models, tests = {}, []

    def model(options):
        models.setdefault(_key(options), options)
        return _key(options)

    if "scalability" in only and study.scalability:
        for n in study.scalability.train_robots:
            m = model(_setting(n))
            for t in study.scalability.test_robots:
                tests.append(("scalability", m, _setting(t), {"train_robots": n,
                                                              "test_robots": t}))
    if "resilience" in only and study.resilience:
        r = study.resilience
        for n in r.train_robots:
            for f in r.train_failures:
                m = model(_setting(n, failures=f))
                for g in r.test_failures:
                    tests.append(("resilience", m, _setting(n, failures=g),
                                  {"train_robots": n, "train_failures": f, "test_failures": g}))
    if "obstacles" in only and study.obstacles:
        o = study.obstacles
        for c in o.train_cylinders:
            m = model(_setting(o.robots, cylinders=c))
            for t in o.test_cylinders:
                tests.append(("obstacles", m, _setting(o.robots, cylinders=t),
                              {"train_cylinders": c, "test_cylinders": t}))
    if "gate" in only and study.gate:
        g = study.gate
        m = model(_setting(g.robots, gate=g, curriculum=True))
        tests.append(("gate", m, _setting(g.robots, gate=g), {"robots": g.robots}))
    return {"models": models, "tests": tests}


def learner_config(study: StudyConfig, base_dir: Path, label: str) -> dict:
    """The label's training config with the study's overrides, as a dict."""
    path = Path(study.learners[label])
    path = path if path.is_absolute() else base_dir / path
    data = read_yaml(path)
    items = list(study.overrides) + list(study.learner_overrides.get(label, []))
    data = apply_overrides(data, parse_overrides(items))
    env_id = data.get("env", {}).get("id")
    if env_id != "transport":
        raise ConfigError(f"study.learners.{label} = {str(path)!r} is not allowed: its env.id "
                          f"is {env_id!r}; the studies need 'transport'")
    run = data.get("run", {})
    given = [key for key in ("distributed",) + PROCESS_SETTINGS  # (process_id 0 is given too)
             if run.get(key) is not None and run.get(key) is not False]
    if given:  # heatmap starts its processes before it reads any learner config
        raise ConfigError(
            f"{', '.join(f'run.{k}' for k in given)} is not allowed in study.learners.{label} "
            f"({str(path)!r}): a study's models are split over processes by "
            "$JAXMARL_DISTRIBUTED=1 and $JAX_COORDINATOR_ADDRESS, $JAX_NUM_PROCESSES, "
            "$JAX_PROCESS_ID (docs/devices.md); a learner config's would be ignored")
    if data.get("run", {}).get("on_nonfinite") == "drop_run":
        raise ConfigError(f"run.on_nonfinite = 'drop_run' is not allowed for study.learners."
                          f"{label}: every model of a study is tested, and a dropped one would "
                          "leave its cells empty; use 'stop' (the default)")
    return data


def _with_env(data: dict, options: dict, **run) -> Resolved:
    """``data`` with env ``options`` and run keys set. A gate without an opening gets the
    thesis's, twice the aggregate's diameter, with or without the curriculum (the env's own
    default without it is no wall)."""
    data = json.loads(json.dumps(data))
    env = {**data["env"], **{k: v for k, v in options.items() if v is not None}}
    if env.get("gate") and env.get("gate_opening") is None:
        body = T.params_body(T.TransportOptions(**{k: v for k, v in env.items() if k != "id"}))
        env["gate_opening"] = round(2 * float(T.aggregate_extent(body)), 6)
    data["env"] = env
    data["run"] = {**data.get("run", {}), **run}
    return Resolved(data)


def train_models(label: str, data: dict, models: dict, seeds: int, models_root: Path,
                 quiet: bool = False):
    """Train (or load, or resume) every model of one learner in one program: run
    ``m * seeds + s`` is model ``m`` (in ``models``' order), seed ``s``. Returns the batched
    state and the run directory (named by a hash of what it trains, so the same request
    finds it again). With several processes this one trains its share of the runs in
    ``process<I>/`` of that directory (whose name then holds the process count too) and
    returns their state."""
    keys = list(models)
    slots = max(o["num_agents"] for o in models.values())
    data = json.loads(json.dumps(data))
    data["env"]["max_agents"] = slots  # the largest trained team; every model uses its slots
    cfgs = [_with_env(data, models[k], num_runs=seeds) for k in keys]
    envs = {c.build_env()[0] for c in cfgs}
    if len(envs) != 1:
        raise ConfigError(f"study.learners.{label}: the models' envs differ in static "
                          "options, so they cannot train in one program")
    data["experiment"] = f"{label}: {len(keys)} models x {seeds} seeds"
    cfg = _with_env(data, {}, num_runs=len(keys) * seeds, progress=not quiet)
    env_params = jax.tree.map(lambda *xs: jnp.repeat(jnp.stack(xs), seeds, axis=0),
                              *[c.build_env()[1] for c in cfgs])
    # named by what decides the training: not the host loop's run.* keys (progress bar,
    # checkpoint period, ...), so --quiet or another output finds the same models
    processes = jax.process_count()
    what = [cfg.data["env"], cfg.data["learner"], cfg.run.seed, keys, seeds]
    what += [processes] if processes > 1 else []  # a share is of one count's split
    digest = hashlib.sha256(json.dumps(what, sort_keys=True,
                                       default=str).encode()).hexdigest()[:10]
    run_dir = models_root / f"{label}-{digest}"
    if processes > 1:
        run_dir = run_dir / f"process{jax.process_index()}"
    if read_summary(run_dir).get("finished"):
        like = init_states(cfg, run_indices=process_share(cfg.run.num_runs),
                           env_params=env_params)
        mgr = checkpoint.manager(run_dir / "checkpoints", cfg.run.max_to_keep)
        state, _ = checkpoint.restore(mgr, like)
        return state, run_dir
    ckpt = run_dir / "checkpoints"
    resume = ckpt.is_dir() and checkpoint.manager(ckpt, 1).latest_step() is not None
    if not resume and run_dir.exists():  # a start that never reached its first checkpoint
        shutil.rmtree(run_dir)
    state = train(cfg, run_dir=run_dir, resume=resume, quiet=quiet, env_params=env_params).state
    # each model's runs that this directory holds (all of them for one process)
    share = process_share(cfg.run.num_runs)
    first, end = (0, cfg.run.num_runs) if share is None else (int(share[0]), int(share[-1]) + 1)
    held = [(max(i * seeds, first), min((i + 1) * seeds, end), models[k])
            for i, k in enumerate(keys)]
    (run_dir / "models.json").write_text(json.dumps(
        [{"runs": [lo, hi], "env": env} for lo, hi, env in held if lo < hi], indent=1))
    return state, run_dir


# -- evaluation ---------------------------------------------------------------------------

def check_settings(label: str, data: dict, study: StudyConfig, todo: dict) -> None:
    """Build the env of every model and test of one learner before anything trains, so a
    setting the env refuses is an error now, not after every model has trained; the error
    names the study's setting (``study.scalability``'s test_robots = 20), not the env key."""
    limit = {} if study.test_max_steps is None else {"max_steps": study.test_max_steps}
    slots = max(o["num_agents"] for o in todo["models"].values())
    train_data = {**data, "env": {**data["env"], "max_agents": slots}}
    test_data = {**data, "env": {**data["env"], "max_agents": study.max_agents}}
    trained_by = {}
    for name, m, _, labels in todo["tests"]:
        trained_by.setdefault(m, (name, {k: v for k, v in labels.items()
                                         if k.startswith("train") or k == "robots"}))
    checks = [(train_data, todo["models"][m], trained_by[m]) for m in todo["models"]]
    checks += [(test_data, {**test, **limit}, (name, labels))
               for name, _, test, labels in todo["tests"]]
    items = list(study.overrides) + list(study.learner_overrides.get(label, []))
    for base, options, (name, labels) in checks:
        try:
            _with_env(base, options).build_env()
        except ConfigError as exc:
            # an override the error names is to blame (a typo in its key, a bad value), not
            # the setting it was found under
            item = next((o for o in items if o.split("=", 1)[0].strip() in str(exc)), None)
            if item is not None:
                where = ("study.overrides" if item in study.overrides else
                         f"study.learner_overrides.{label}")
                raise ConfigError(f"{where} has {item!r}, which is not allowed for "
                                  f"study.learners.{label}: {exc}") from None
            said = ", ".join(f"{k} = {v}" for k, v in labels.items())
            raise ConfigError(f"study.{name} ({said}) is not allowed for study.learners."
                              f"{label}: {exc}") from None


def test_env(data: dict, study: StudyConfig, settings: list[dict]):
    """The test env (``study.max_agents`` slots) and its params for each setting, stacked."""
    limit = {} if study.test_max_steps is None else {"max_steps": study.test_max_steps}
    data = json.loads(json.dumps(data))
    data["env"]["max_agents"] = study.max_agents
    built = [_with_env(data, {**s, **limit}).build_env() for s in settings]
    return built[0][0], jax.tree.map(lambda *xs: jnp.stack(xs), *[p for _, p in built])


def evaluate_models(learner, states, env, table, per_model: list[list[int]], scenarios: int,
                    test_seed: int, lanes: int, timings: dict | None = None,
                    width: int | None = None):
    """Team success and steps ``[model][setting index] -> (success[S], steps[S])`` of every
    model (a row of the batched ``states``) in each of its settings (rows of ``table``),
    ``scenarios`` episodes each, the same scenarios in every setting. One compiled program
    serves every model: a model's settings are padded to the longest list. ``timings``
    gets ``compile_s`` and ``run_s``. ``width``: the episodes of that longest list, when
    ``per_model`` is a process's share of all models (so every process runs the program
    of one process: the same pool of lanes, the same batch)."""
    width = max(len(s) for s in per_model) * scenarios if width is None else width
    keys = jnp.tile(jax.random.split(jax.random.PRNGKey(test_seed), scenarios),
                    (width // scenarios, 1))
    max_steps = table.max_steps.max()

    @jax.jit
    def run(state, setting, count):
        policy = lambda obs, k: learner.act(state, obs, k)  # noqa: E731
        success, steps, _, took_part = run_episode_queue(
            policy, env, table, setting, keys, max_steps, count, lanes=lanes)
        return success.any(-1), jnp.where(took_part, steps, 0).max(-1)

    out = []
    start = time.perf_counter()
    one_device = jax.local_devices()[0]
    for row, settings in enumerate(per_model):
        # on one device whatever the layout the states come in (split over the devices
        # after training, on one after a reload): the float sums' order follows the layout,
        # and a rerun that loads the models must give the numbers training gave
        state = jax.device_put(jax.tree.map(lambda x, r=row: x[r], states), one_device)
        setting = np.zeros(width, np.int32)
        setting[:len(settings) * scenarios] = np.repeat(settings, scenarios)
        args = (state, jnp.asarray(setting), jnp.int32(len(settings) * scenarios))
        if row == 0:
            run = run.lower(*args).compile()
            compiled = time.perf_counter()
        success, steps = jax.device_get(run(*args))
        out.append({i: (success[j * scenarios:(j + 1) * scenarios],
                        steps[j * scenarios:(j + 1) * scenarios])
                    for j, i in enumerate(settings)})
    if timings is not None:
        timings.update(compile_s=compiled - start, run_s=time.perf_counter() - compiled)
    return out


def _gather_results(results: list[dict]) -> list[dict]:
    """:func:`evaluate_models`' rows of every process, in run order (the shares are
    contiguous, in process order); the rows as they are for one process."""
    if jax.process_count() == 1:
        return results
    mine = [[[i, s.tolist(), t.tolist()] for i, (s, t) in row.items()] for row in results]
    return [{i: (np.asarray(s, bool), np.asarray(t, np.int32)) for i, s, t in row}
            for part in process_allgather_json(mine) for row in part]


def run_studies(study: StudyConfig, base_dir: Path, out: Path, only=STUDIES,
                quiet: bool = False, models_root: Path | None = None) -> list[dict]:
    """Train what ``only`` needs (models under ``models_root``, default ``out/models``),
    test it, and return one row per (learner, seed, test)."""
    models_root = out / "models" if models_root is None else models_root
    todo = plan(study, only)
    keys = list(todo["models"])
    rows, timings = [], {}
    # the test settings (each once) and, per run of the batched models, the ones it is tested in
    settings = list({_key(t[2]): t[2] for t in todo["tests"]}.values())
    index = {_key(s): i for i, s in enumerate(settings)}
    per_model = []
    for m in keys:
        mine = sorted({index[_key(t[2])] for t in todo["tests"] if t[1] == m})
        per_model += [mine] * study.seeds
    configs = {label: learner_config(study, base_dir, label) for label in study.learners}
    for label, data in configs.items():
        check_settings(label, data, study, todo)
    processes = jax.process_count()
    if len(per_model) < processes:
        raise ConfigError(f"study.seeds = {study.seeds} is not allowed with {processes} "
                          f"processes: {len(keys)} model(s) x {study.seeds} seed(s) make "
                          f"{len(per_model)} run(s), and every process needs at least one")
    share = process_share(len(per_model))
    mine = per_model if share is None else [per_model[r] for r in share]
    out.mkdir(parents=True, exist_ok=True)
    for label, data in configs.items():
        start = time.perf_counter()
        states, run_dir = train_models(label, data, todo["models"], study.seeds,
                                       models_root, quiet)
        trained = time.perf_counter()
        env, table = test_env(data, study, settings)
        learner = Resolved(data).learner_spec.learner
        results = _gather_results(evaluate_models(
            learner, states, env, table, mine, study.scenarios, study.test_seed, study.lanes,
            width=max(len(s) for s in per_model) * study.scenarios))
        # the models' training time over every session (train's own count: an interrupted
        # study that went on, or models trained by an earlier study); this one's apart
        timings[label] = {"train_s": round(read_summary(run_dir).get("wall_time_s",
                                                                     trained - start), 1),
                          "session_train_s": round(trained - start, 1),
                          "test_s": round(time.perf_counter() - trained, 1),
                          "models_dir": str(run_dir)}
        if not quiet:
            print(f"{label}: trained in {timings[label]['train_s']} s ("
                  f"{timings[label]['session_train_s']} s in this session), tested in "
                  f"{timings[label]['test_s']} s")
        for i, m in enumerate(keys):  # which trained models reach the goal at all
            for seed in range(study.seeds):
                got = results[i * study.seeds + seed]
                timings[label].setdefault("models", []).append(
                    {"train": todo["models"][m], "seed": seed,
                     "best_success": float(max(v[0].mean() for v in got.values()))})
        for name, m, test, labels in todo["tests"]:
            for seed in range(study.seeds):
                success, steps = results[keys.index(m) * study.seeds + seed][index[_key(test)]]
                low, high = wilson_interval(int(success.sum()), success.size)
                rows.append({"study": name, "learner": label, "seed": seed, **labels,
                             "success_rate": float(success.mean()), "ci95_low": low,
                             "ci95_high": high, "scenarios": int(success.size),
                             "mean_steps_to_goal": float(steps[success].mean())
                             if success.any() else None})
    if jax.process_index() == 0:
        (out / "timings.json").write_text(json.dumps(timings, indent=1))
    return rows


# -- tables and figures -------------------------------------------------------------------

#: the thesis's colours for Fig. 6: yellow (worse), light green (mediocre), green (good)
THESIS_COLOURS = ["#f7e94a", "#b9e08a", "#2b9348"]
_LABELS = {"scalability": ("train_robots", "test_robots"),
           "resilience": ("train_robots", "train_failures", "test_failures"),
           "obstacles": ("train_cylinders", "test_cylinders"), "gate": ("robots",)}


def cells(rows: list[dict], name: str) -> list[dict]:
    """One row per (learner, setting) of study ``name``: the success rate over every seed's
    scenarios (a 95% Wilson interval over them) and each seed's rate."""
    out = {}
    for r in rows:
        if r["study"] != name:
            continue
        key = (r["learner"], *(r[k] for k in _LABELS[name]))
        out.setdefault(key, []).append(r)
    table = []
    for (learner, *labels), group in out.items():
        n = sum(g["scenarios"] for g in group)
        wins = sum(round(g["success_rate"] * g["scenarios"]) for g in group)
        low, high = wilson_interval(wins, n)
        steps = [g["mean_steps_to_goal"] for g in group if g["mean_steps_to_goal"] is not None]
        table.append({"learner": learner, **dict(zip(_LABELS[name], labels)),
                      "success_rate": wins / n, "ci95_low": low, "ci95_high": high,
                      "episodes": n, "seeds": len(group),
                      "per_seed_success": ";".join(f"{g['success_rate']:.4f}" for g in group),
                      "mean_steps_to_goal": float(np.mean(steps)) if steps else None})
    return table


def _cmap():
    from matplotlib.colors import LinearSegmentedColormap

    return LinearSegmentedColormap.from_list("thesis", THESIS_COLOURS)


def scalability_figure(table: list[dict], path: Path) -> Path:
    from jaxmarl_lab.viz.heatmaps import heatmaps

    models = list(dict.fromkeys((r["learner"], r["train_robots"]) for r in table))
    tested = sorted({r["test_robots"] for r in table})
    value = {(r["learner"], r["train_robots"], r["test_robots"]): 100 * r["success_rate"]
             for r in table}
    values = [[value.get((m[0], m[1], t), np.nan) for m in models] for t in tested]
    per_cell = (f"{table[0]['episodes']} episodes per cell" if table[0]["seeds"] == 1 else
                f"{table[0]['episodes']} episodes per cell ({table[0]['seeds']} models)")
    return heatmaps([{"title": f"Scalability: success %, {per_cell}",
                      "values": values, "rows": tested, "cols": [f"{a}-{n}" for a, n in models],
                      "label": "success %", "vmin": 0, "vmax": 100, "cmap": _cmap(),
                      "fmt": "{:.1f}", "width": 1.2 + 0.75 * len(models), "rotate": 45}],
                    path, "trained model (method-robots)", "robots tested")


def resilience_figures(table: list[dict], figures: Path) -> list[Path]:
    from jaxmarl_lab.viz.heatmaps import grouped_bars, heatmaps

    teams = sorted({r["train_robots"] for r in table})
    tests = sorted({r["test_failures"] for r in table})
    value = {(r["learner"], r["train_robots"], r["train_failures"], r["test_failures"]): r
             for r in table}
    bars, maps = [], []
    for n in teams:
        models = list(dict.fromkeys((r["learner"], r["train_failures"]) for r in table
                                    if r["train_robots"] == n))
        got = [[value.get((a, n, f, t)) for t in tests] for a, f in models]

        def pick(field, scale=100.0, got=got):
            return [[scale * c[field] if c else np.nan for c in row] for row in got]

        names = [f"{a} {100 * f:.0f}%" for a, f in models]
        trained = " or ".join(f"{100 * f:.0f}%" for f in sorted({f for _, f in models}))
        bars.append({"title": f"Trained with {n} robots ({trained} maximum failures)",
                     "groups": names, "bars": [f"{100 * t:.0f}%" for t in tests],
                     "values": pick("success_rate"),
                     "errors": (pick("ci95_low"), pick("ci95_high"))})
        maps.append({"title": f"{n} robots: success %", "rows": [f"{100 * t:.0f}%" for t in tests],
                     "cols": names, "values": np.asarray(pick("success_rate")).T,
                     "label": "success %", "vmin": 0, "vmax": 100, "cmap": _cmap(),
                     "width": 1.2 + 0.75 * len(models), "rotate": 45})
    return [grouped_bars(bars, figures / "resilience_bars.png", "success %",
                         "maximum failures tested"),
            heatmaps(maps, figures / "resilience_heatmap.png",
                     "trained model (method, maximum failures in training)",
                     "maximum failures tested")]


def _pct(rate, low=None, high=None) -> str:
    text = f"{100 * rate:.1f}%"
    return text if low is None else f"{text} ({100 * low:.1f}-{100 * high:.1f})"


def obstacles_markdown(table: list[dict]) -> str:
    """Table 1 as ours beside the thesis's (ours with the 95% interval)."""
    models = list(dict.fromkeys((r["learner"], r["train_cylinders"]) for r in table))
    tests = sorted({r["test_cylinders"] for r in table})
    value = {(r["learner"], r["train_cylinders"], r["test_cylinders"]): r for r in table}
    head = "| obstacles tested | " + " | ".join(f"{a}-{c}" for a, c in models) + " |"
    lines = [head, "|" + "---|" * (len(models) + 1)]
    for t in tests:
        cells_ = []
        for a, c in models:
            r = value.get((a, c, t))
            thesis = THESIS_TABLE1.get((a, c), {}).get(t)
            ours = _pct(r["success_rate"], r["ci95_low"], r["ci95_high"]) if r else "-"
            cells_.append(f"{ours}<br>thesis {thesis:.1f}%" if thesis is not None else ours)
        lines.append(f"| {t} | " + " | ".join(cells_) + " |")
    return "\n".join(lines) + "\n"


def gate_markdown(table: list[dict]) -> str:
    lines = ["| method | ours (95% CI) | thesis |", "|---|---|---|"]
    for r in table:
        thesis = THESIS_TABLE2.get(r["learner"])
        lines.append(f"| {r['learner']} | {_pct(r['success_rate'], r['ci95_low'], r['ci95_high'])}"
                     f" | {'-' if thesis is None else f'{thesis:.1f}%'} |")
    return "\n".join(lines) + "\n"


def write_outputs(rows: list[dict], out: Path) -> dict:
    """Every table and figure the rows allow; returns ``{study: {"table", "files"}}``."""
    tables, figures = out / "tables", out / "figures"
    tables.mkdir(parents=True, exist_ok=True)
    figures.mkdir(parents=True, exist_ok=True)
    written = {}
    for name in STUDIES:
        table = cells(rows, name)
        if not table:
            continue
        files = [tables / f"{name}.csv"]
        write_csv(files[0], table)
        if name == "scalability":
            files.append(scalability_figure(table, figures / "scalability_heatmap.png"))
        elif name == "resilience":
            files += resilience_figures(table, figures)
        elif name == "obstacles":
            files.append(tables / "obstacles.md")
            files[-1].write_text(obstacles_markdown(table))
        else:
            files.append(tables / "gate.md")
            files[-1].write_text(gate_markdown(table))
        written[name] = {"table": table, "files": [str(f.relative_to(out)) for f in files]}
    return written


# -- the thesis's statements, checked -----------------------------------------------------

VALUE_BASED, ACTOR_CRITIC = ("DQN", "DDQN"), ("DDPG", "TD3")


def _mean(table, keep) -> float | None:
    xs = [r["success_rate"] for r in table if keep(r)]
    return float(np.mean(xs)) if xs else None


def claims(written: dict) -> list[dict]:
    """The thesis's statements of Sec. 4.2 that our numbers can test, with what we got."""
    out = []

    def add(section, claim, measured: str, holds: bool | None):
        out.append({"section": section, "thesis": claim, "ours": measured,
                    "holds": "n/a" if holds is None else ("yes" if holds else "no")})

    def by_learner(table, keep=lambda r: True):
        names = dict.fromkeys(r["learner"] for r in table)
        return {a: _mean(table, lambda r, a=a: r["learner"] == a and keep(r)) for a in names}

    def groups(means):
        vb = [v for a, v in means.items() if a in VALUE_BASED and v is not None]
        ac = [v for a, v in means.items() if a in ACTOR_CRITIC and v is not None]
        return (float(np.mean(vb)) if vb else None), (float(np.mean(ac)) if ac else None)

    def show(means):
        return ", ".join(f"{a} {_pct(v)}" for a, v in means.items() if v is not None)

    def lowest(means, learner="DQN"):  # below every other learner (a tie is not); n/a
        others = [v for a, v in means.items() if a != learner and v is not None]
        if means.get(learner) is None or not others:  # without it, or with nothing beside it
            return None
        return means[learner] < min(others)

    if "scalability" in written:
        t = written["scalability"]["table"]
        means = by_learner(t)
        add("Fig. 6", "DQN is inferior to the other methods", "mean over all cells: "
            + show(means), lowest(means))
        two = {r["learner"]: r for r in t if r["test_robots"] == 2 and r["train_robots"] == 4}
        own = {r["learner"]: r for r in t if r["test_robots"] == 4 and r["train_robots"] == 4}
        if "DQN" in two and "DQN" in own:
            add("Fig. 6", "DQN declines markedly when scaled down to 2 robots",
                f"DQN-4: {_pct(own['DQN']['success_rate'])} with 4, "
                f"{_pct(two['DQN']['success_rate'])} with 2",
                two["DQN"]["success_rate"] < own["DQN"]["success_rate"] - 0.05)
        vb, ac = groups(means)
        if vb is not None and ac is not None:
            add("Fig. 6", "the actor-critics (DDPG, TD3) scale more consistently than the "
                "value-based methods", f"mean success: value-based {_pct(vb)}, actor-critic "
                f"{_pct(ac)}", ac > vb)
    if "resilience" in written:
        t = written["resilience"]["table"]
        top = max(r["test_failures"] for r in t)
        vb, ac = groups(by_learner(t, lambda r: r["test_failures"] == top))
        if vb is not None and ac is not None:
            add("Fig. 7", "actor-critics outperform value-based methods, the more so the more "
                "robots fail", f"at {100 * top:.0f}% failures tested: value-based {_pct(vb)}, "
                f"actor-critic {_pct(ac)}", ac > vb)
        trained = sorted({r["train_failures"] for r in t})
        if len(trained) > 1:
            with_f = _mean(t, lambda r: r["learner"] in VALUE_BASED
                           and r["train_failures"] == trained[-1])
            without = _mean(t, lambda r: r["learner"] in VALUE_BASED
                            and r["train_failures"] == trained[0])
            if with_f is not None and without is not None:
                add("Fig. 7", "value-based models trained with failures do better than those "
                    "trained without", f"value-based mean over tests: trained with "
                    f"{100 * trained[-1]:.0f}% {_pct(with_f)}, with {100 * trained[0]:.0f}% "
                    f"{_pct(without)}", with_f > without)
    if "obstacles" in written:
        t = written["obstacles"]["table"]
        tests = sorted({r["test_cylinders"] for r in t})
        if len(tests) > 1:
            value = {(r["learner"], r["train_cylinders"], r["test_cylinders"]): r["success_rate"]
                     for r in t}
            models = list(dict.fromkeys((r["learner"], r["train_cylinders"]) for r in t))
            drops = [value[(a, c, tests[-1])] < value[(a, c, tests[0])] for a, c in models]
            add("Table 1", f"every model does worse with {tests[-1]} cylinders than with "
                f"{tests[0]}", f"{sum(drops)} of {len(drops)} models do", all(drops))
        means = by_learner(t)
        add("Table 1", "DQN underperforms the others", "mean: " + show(means), lowest(means))
        diffs = [abs(100 * r["success_rate"] - THESIS_TABLE1[(r["learner"],
                                                             r["train_cylinders"])][
            r["test_cylinders"]]) for r in t if r["test_cylinders"] in
            THESIS_TABLE1.get((r["learner"], r["train_cylinders"]), {})]
        if diffs:
            add("Table 1", "the thesis's success rates", f"mean absolute difference from the "
                f"thesis over {len(diffs)} cells: {np.mean(diffs):.1f} points (largest "
                f"{max(diffs):.1f})", None)
    if "gate" in written:
        t = written["gate"]["table"]
        vb, ac = groups(by_learner(t))
        if vb is not None and ac is not None:
            add("Table 2", "DDPG and TD3 pass the gate more often than DQN and DDQN",
                f"value-based {_pct(vb)}, actor-critic {_pct(ac)} (thesis 73.4% and 76.7%)",
                ac > vb)
        diffs = [abs(100 * r["success_rate"] - THESIS_TABLE2[r["learner"]]) for r in t
                 if r["learner"] in THESIS_TABLE2]
        if diffs:
            add("Table 2", "the thesis's success rates", f"mean absolute difference "
                f"{np.mean(diffs):.1f} points over {len(diffs)} methods", None)
    return out


def claims_markdown(rows: list[dict]) -> str:
    lines = ["| | the thesis says | we measured | holds |", "|---|---|---|---|"]
    lines += [f"| {c['section']} | {c['thesis']} | {c['ours']} | {c['holds']} |" for c in rows]
    return "\n".join(lines) + "\n"


def summarize(study: StudyConfig, written: dict, out: Path, elapsed: float) -> dict:
    """``summary.json``: every cell, the files, the checked statements and the timings."""
    timings = json.loads((out / "timings.json").read_text())
    summary = {"experiment": study.experiment, "wall_time_s": round(elapsed, 1),
               "processes": jax.process_count(), "seeds": study.seeds,
               "scenarios": study.scenarios, "timings": timings,
               "studies": {k: {"files": v["files"], "cells": v["table"]}
                           for k, v in written.items()},
               "claims": claims(written)}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def heatmap(kind: str, config: str | Path, out: str | Path | None = None, overrides=(),
            quiet: bool = False) -> Path:
    """``jaxmarl-lab heatmap {scalability,resilience} CONFIG``: train and test what the
    study needs (models found under ``OUT/models`` are reused) and write its figures."""
    if kind not in ("scalability", "resilience"):
        raise ConfigError(f"heatmap {kind!r} is not allowed; use 'scalability' or "
                          "'resilience'")
    study, base = load_study(config, overrides)
    if getattr(study, kind) is None:
        raise ConfigError(f"study.{kind} is not set in {str(config)!r}; nothing to run")
    out = Path(out) if out is not None else Path("runs") / study.experiment
    start = time.perf_counter()
    rows = run_studies(study, base, out, only=(kind,), quiet=quiet)
    if jax.process_index() == 0:  # several processes: one writes what all of them hold
        written = write_outputs(rows, out)
        summarize(study, written, out, time.perf_counter() - start)
    sync_processes("heatmap written")  # a failed write fails the others too
    return out
